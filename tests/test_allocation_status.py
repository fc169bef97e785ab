"""The allocation status rule (AllocationProblem.checked_status) and its certificates, against independent
references: the attainability LP solved by cvxpy/Clarabel, points of the box (attainable by construction) and
the support function in closed form.

"solved" <=> ||B u - v||_inf <= SOLVED_RTOL * scale; "infeasible" only with a verified certificate that v is
unattainable; "inexact" when a method's u misses v without one. Every method returns a finite u in the box.
"""

import warnings
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import solvers.qp as backends
from solvers import ALLOCATORS, allocate
from workbench.allocation import SOLVED_RTOL, AllocationProblem, AllocationResult
from workbench.errors import WorkbenchError
from workbench.qp import Status

#: ganging needs its gang matrix; NINV / TINV search combinations (kept to small sizes below).
METHODS = [name for name in ALLOCATORS if name != "ganging"]
#: Methods exact for attainable v that must never call an attainable v "infeasible".
OPTIMAL = ("da", "da_lp", "da_nullspace", "epa", "wls", "ip", "sls")
SEEDS = st.integers(0, 2**32 - 1)


def _reference_gap(prob: AllocationProblem, v) -> float:
    """min over the box of ||B u - v||_inf by cvxpy / Clarabel (not the workbench's HiGHS LP)."""
    u = cp.Variable(prob.m)
    scale = prob.status_scale(v)
    problem = cp.Problem(cp.Minimize(cp.norm((prob.B / scale) @ u - v / scale, "inf")),
                         [u >= prob.umin, u <= prob.umax])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        problem.solve(solver="CLARABEL")
    return float(problem.value) * scale


def _problem(seed: int, k: int, m: int, offset: float = 0.0):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umin, umax = -rng.uniform(0.5, 2.0, m) + offset, rng.uniform(0.5, 2.0, m) + offset
    return rng, AllocationProblem(B, umin, umax, Wu=np.diag(10.0 ** rng.uniform(-1, 1, m)))


def _support(prob: AllocationProblem, c) -> float:
    w = c @ prob.B
    return float(np.maximum(w * prob.umin, w * prob.umax).sum())


# --- the certificates ---------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(seed=SEEDS, k=st.integers(1, 5), extra=st.integers(1, 5), offset=st.sampled_from([0.0, 4.0]))
def test_no_certificate_is_ever_found_for_a_point_of_the_attainable_set(seed, k, extra, offset):
    rng, prob = _problem(seed, k, k + extra, offset)
    u = rng.uniform(prob.umin, prob.umax)
    corner = np.where(rng.random(prob.m) < 0.5, prob.umin, prob.umax)  # vertices lie on the boundary
    for point in (u, corner):
        v = prob.B @ point
        for c in (rng.standard_normal(k), v, prob.B @ (corner - point)):
            assert not prob.separates(c, v)
        assert not prob.certified_unattainable(v, rng.standard_normal(k), rng.standard_normal((3, k)), lp=True)
        assert prob.attainable(v)


@settings(max_examples=40, deadline=None)
@given(seed=SEEDS, k=st.integers(1, 5), extra=st.integers(1, 5), beyond=st.floats(1e-4, 2.0))
def test_a_v_beyond_its_supporting_hyperplane_is_certified(seed, k, extra, beyond):
    rng, prob = _problem(seed, k, k + extra)
    c = rng.standard_normal(k)
    c /= np.linalg.norm(c)
    v = (_support(prob, c) + beyond) * c  # c'v = h(c) + beyond: outside
    assert prob.separates(c, v) and prob.separates(v, v)
    assert prob.certified_unattainable(v, np.zeros(k))  # the direction of v itself
    assert not prob.attainable(v)
    assert prob.attainability_gap(v) == pytest.approx(_reference_gap(prob, v), rel=1e-5, abs=1e-7)


def test_the_lp_decides_where_the_cheap_tests_cannot():
    # v just outside a corner region: beyond the attainable set, inside every row range, and its own
    # direction and the residual given do not separate it
    prob = AllocationProblem(np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]), -1.0, 1.0)
    v = np.array([1.5, -0.6])  # the hexagon's facet v_1 - v_2 <= 2 is crossed; |v_i| <= 2; v'v < h(v)
    assert not prob._outside_rows(v)
    assert not prob.certified_unattainable(v, np.zeros(2), lp=False)
    assert prob.certified_unattainable(v, np.zeros(2), lp=True)
    assert not prob.attainable(v)
    assert _reference_gap(prob, v) == pytest.approx(0.05, abs=1e-6)


def test_huge_and_tiny_directions_do_not_overflow():
    prob = AllocationProblem(np.array([[1.0, 2.0, 0.5], [0.0, 1.0, -1.0]]), -1.0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning either
        assert prob.separates(np.array([1e308, 0.0]), np.array([1e300, 0.0]))
        assert prob.separates(np.array([1e-320, 0.0]), np.array([4.0, 0.0]))
        assert not prob.separates(np.zeros(2), np.array([4.0, 0.0]))
        assert not prob.separates(np.array([np.inf, 0.0]), np.array([4.0, 0.0]))


# --- the rule ----------------------------------------------------------------------------------------------


@pytest.fixture
def prob():
    return AllocationProblem(np.array([[1.0, 0.5, -0.3, 0.2], [0.1, 1.0, 0.4, -0.6]]), -1.0, 1.0)


CLAIMS = [Status.SOLVED, Status.INEXACT, Status.INFEASIBLE, Status.MAX_ITER, Status.NUMERICAL_ERROR]
#: (claim) -> status for: u within the tolerance / missing an attainable v / missing an unattainable v
RULE = {Status.SOLVED: (Status.SOLVED, Status.NUMERICAL_ERROR, Status.INFEASIBLE),
        Status.INEXACT: (Status.SOLVED, Status.INEXACT, Status.INFEASIBLE),
        Status.INFEASIBLE: (Status.SOLVED, Status.INEXACT, Status.INFEASIBLE),
        Status.MAX_ITER: (Status.MAX_ITER, Status.MAX_ITER, Status.INFEASIBLE),
        Status.NUMERICAL_ERROR: (Status.NUMERICAL_ERROR,) * 3}


@pytest.mark.parametrize("claim", CLAIMS)
def test_the_status_rule(prob, claim):
    u = np.array([0.3, -0.2, 0.1, 0.4])
    attainable = prob.B @ u
    scale = prob.status_scale(attainable)
    near = u + np.array([0.5, 0.0, 0.0, 0.0]) * SOLVED_RTOL * scale  # misses by half the tolerance
    far = np.array([10.0, 0.0])  # beyond the row ranges
    cases = [(attainable, near), (attainable + np.array([0.05, 0.0]), u), (far, u)]
    for (v, point), expected in zip(cases, RULE[claim]):
        res = AllocationResult.build(prob, v, point, method="test", status=claim)
        assert res.status is expected, (claim, v, res.status)
        assert ("method_status" in res.info) == (res.status is not claim and claim is not Status.INEXACT)


def test_solved_tolerance_is_relative_to_the_scale(prob):
    u = np.array([0.3, -0.2, 0.1, 0.4])
    for size in (1e-6, 1.0, 1e6):
        big = AllocationProblem(size * prob.B, -1.0, 1.0)
        v = big.B @ u
        limit = SOLVED_RTOL * big.status_scale(v)
        inside = AllocationResult.build(big, v + np.array([0.9 * limit, 0.0]), u, method="t", status="inexact")
        outside = AllocationResult.build(big, v + np.array([1.1 * limit, 0.0]), u, method="t", status="inexact")
        assert inside.status is Status.SOLVED and outside.status is Status.INEXACT


def test_inexact_is_an_allocation_status_only():
    assert Status("inexact") is Status.INEXACT and str(Status.INEXACT) == "inexact"
    for path in Path(backends.__file__).parent.glob("*.py"):  # the backends' status maps: none says "inexact"
        assert "INEXACT" not in path.read_text() and '"inexact"' not in path.read_text(), path


def test_regularized_wpinv_is_inexact_not_infeasible_on_an_attainable_v():
    rng = np.random.default_rng(5)
    B = rng.standard_normal((3, 6))
    prob = AllocationProblem(B, -1.0, 1.0)
    v = B @ rng.uniform(-0.3, 0.3, 6)
    res = allocate(prob, v, method="wpinv", variant="regularized", eps=1e-3)
    assert res.status is Status.INEXACT and np.abs(res.unallocated).max() > 1e-5
    assert prob.attainable(v)
    assert allocate(prob, v, method="wpinv").status is Status.SOLVED


def test_wls_at_a_small_gamma_is_inexact_and_at_the_default_solved():
    rng = np.random.default_rng(6)
    B = rng.standard_normal((3, 6))
    prob = AllocationProblem(B, -1.0, 1.0)
    v = B @ rng.uniform(-0.3, 0.3, 6)
    for method in ("wls", "ip", "fxp"):
        options = {"max_iter": 20000} if method == "fxp" else {}
        assert allocate(prob, v, method=method, gamma=10.0, **options).status is Status.INEXACT
    assert allocate(prob, v, method="wls").status is Status.SOLVED  # gamma = 1e6: a miss within 1e-6


def test_certify_with_lp_settles_inexact_against_infeasible():
    B = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    v = np.array([1.5, -0.6])  # unattainable, inside the row ranges (see above)
    cheap = allocate(AllocationProblem(B, -1.0, 1.0, up=[0.0, 0.0, 0.9]), v, method="wpinv")
    exact = allocate(AllocationProblem(B, -1.0, 1.0, up=[0.0, 0.0, 0.9], certify_with_lp=True), v, method="wpinv")
    assert exact.status is Status.INFEASIBLE
    assert cheap.status in (Status.INEXACT, Status.INFEASIBLE)
    np.testing.assert_array_equal(cheap.u, exact.u)


# --- every method: the invariants -------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=SEEDS, k=st.integers(1, 3), extra=st.integers(1, 3), inside=st.booleans(),
       offset=st.sampled_from([0.0, 4.0]))
def test_every_method_statuses_tell_the_truth(seed, k, extra, inside, offset):
    """u finite and in the box; "solved" within the tolerance; "infeasible" only on an unattainable v (the
    Clarabel gap); "inexact" only with a miss; never "infeasible" on an attainable v from the optimal methods."""
    rng, prob = _problem(seed, k, k + extra, offset)
    v = prob.B @ rng.uniform(prob.umin, prob.umax) * (1.0 if inside else rng.uniform(1.0, 3.0))
    gap = _reference_gap(prob, v)
    scale = prob.status_scale(v)
    for method in METHODS:
        try:
            res = allocate(prob, v, method=method)
        except Exception as exc:  # noqa: BLE001 - only the package's named errors are acceptable
            assert isinstance(exc, WorkbenchError), (method, exc)
            continue
        assert np.isfinite(res.u).all() and prob.box_violation(res.u) == 0.0, method
        miss = float(np.abs(prob.B @ res.u - v).max())
        if res.status is Status.SOLVED:
            assert miss <= SOLVED_RTOL * scale, method
        if res.status is Status.INEXACT:
            assert miss > SOLVED_RTOL * scale, method
        if res.status is Status.INFEASIBLE:
            assert gap > 1e-9 * scale, (method, gap)
        if method in OPTIMAL and gap <= 1e-9 * scale:
            assert res.status is not Status.INFEASIBLE, method


@settings(max_examples=80, deadline=None)
@given(seed=SEEDS, k=st.integers(1, 5), extra=st.integers(1, 6), offset=st.sampled_from([0.0, 3.0]),
       stretch=st.sampled_from([0.5, 1.0, 1.0001, 1.5, 4.0]), wv=st.booleans())
def test_the_compiled_check_decides_as_the_plain_rules(seed, k, extra, offset, stretch, wv):
    """checked_status (one compiled pass) against status_scale / certified_unattainable (plain NumPy)."""
    rng, prob = _problem(seed, k, k + extra, offset)
    if wv:
        prob = AllocationProblem(prob.B, prob.umin, prob.umax, Wv=np.diag(rng.uniform(0.5, 2.0, k)))
    v = stretch * (prob.B @ rng.uniform(prob.umin, prob.umax))
    u = np.clip(rng.uniform(prob.umin, prob.umax) * rng.choice([0.0, 1.0]), prob.umin, prob.umax)
    certificate = rng.standard_normal((2, k))
    for point in (u, np.clip(np.linalg.lstsq(prob.B, v, rcond=None)[0], prob.umin, prob.umax)):
        r = v - prob.B @ point
        within = np.abs(r).max() <= SOLVED_RTOL * prob.status_scale(v)
        certified = prob.certified_unattainable(v, r, certificate, lp=False)
        expected = Status.SOLVED if within else (Status.INFEASIBLE if certified else Status.INEXACT)
        assert prob.checked_status(v, r, Status.INEXACT, certificate, lp=False) is expected
