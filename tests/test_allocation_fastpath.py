"""The compiled result of workbench.allocation_fastpath (checked_result, clean_array) against the plain
AllocationResult.build and the plain input checks, on hover-size problems; and the stateful EPA allocator,
whose loop results it builds, against results built by the plain path from the same u."""

import numpy as np
import pytest
from hover_cases import random_hover_box

from problems.hover import Hover
from solvers import make_allocator
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.allocation_fastpath import checked_result, clean_array, fast_results_apply
from workbench.errors import DimensionError, NonFiniteError
from workbench.qp import Status

N_PROBLEMS = 2000


@pytest.fixture(scope="module")
def hover_cases():
    """(B, umin, umax, v, u) at hover size: B_u(x) (D.1) at random states (every fourth perturbed off its row
    space), the offset box (8.37) of a random u0, v about half unattainable, and u of four kinds: random in
    the box, with entries exactly at or just inside a bound (the saturation thresholds), and B u + a residual
    about the "solved" tolerance (1e-6 of the scale) so both sides of it are met."""
    hover = Hover(variant="small_angle_drift")
    rng = np.random.default_rng(11)
    cases = []
    for i in range(N_PROBLEMS):
        B, umin, umax = random_hover_box(hover, rng, perturbed=i % 4 == 0)
        u = rng.uniform(umin, umax)
        kind = i % 4
        if kind == 1:  # entries at a bound, or within / beyond the saturation tolerance of one
            near = rng.choice([0.0, 1e-12, 1e-9, 1e-8], size=4) * np.maximum(1.0, np.abs(umax))
            u = np.where(rng.random(4) < 0.5, umin + near, umax - near)
        v = B @ rng.uniform(umin, umax) * rng.choice([0.3, 1.0, 1.6, 3.0])
        if kind == 2:  # residual about the solved tolerance
            scale = max(np.abs(v).max(), np.abs(np.abs(B) @ np.maximum(np.abs(umin), np.abs(umax))).max())
            v = B @ u + rng.choice([0.3, 0.99, 1.01, 3.0]) * 1e-6 * scale * rng.uniform(-1, 1, 3)
        cases.append((B, umin, umax, v, u))
    return cases


def _assert_same_result(res, ref):
    assert res.status is ref.status
    assert res.info == ref.info
    np.testing.assert_array_equal(res.u, ref.u)
    np.testing.assert_array_equal(res.saturation, ref.saturation)
    assert res.saturation.dtype == ref.saturation.dtype
    np.testing.assert_array_equal(res.achieved, ref.achieved)
    np.testing.assert_array_equal(res.unallocated, ref.unallocated)
    assert (res.method, res.iterations, res.solve_time) == (ref.method, ref.iterations, ref.solve_time)


def test_checked_result_equals_the_plain_build_for_every_claim(hover_cases):
    seen = set()
    for B, umin, umax, v, u in hover_cases:
        prob = AllocationProblem(B, umin, umax)
        assert fast_results_apply(prob)
        for claim in Status:
            res = checked_result(prob, v, u, "epa", claim, 3, 1e-6, {"x": 1})
            ref = AllocationResult.build(prob, v, u, method="epa", status=claim, iterations=3, solve_time=1e-6,
                                         info={"x": 1})
            _assert_same_result(res, ref)
            seen.add((claim, res.status))
    # every rule was exercised: solved, certified infeasible, undecided (inexact / numerical error), max_iter kept
    assert {(Status.SOLVED, Status.SOLVED), (Status.INEXACT, Status.INFEASIBLE), (Status.INEXACT, Status.INEXACT),
            (Status.SOLVED, Status.NUMERICAL_ERROR), (Status.MAX_ITER, Status.MAX_ITER),
            (Status.INFEASIBLE, Status.SOLVED)} <= seen


def test_a_non_finite_u_gets_the_plain_builds_replacement():
    prob = AllocationProblem(np.arange(12.0).reshape(3, 4) + 1.0, -1.0, 2.0, up=np.full(4, 5.0))
    v = np.array([1.0, 2.0, 3.0])
    for bad in (np.nan, np.inf):
        u = np.array([0.1, bad, 0.3, 0.4])
        res = checked_result(prob, v, u, "epa", Status.SOLVED, 1, 0.0, {})
        ref = AllocationResult.build(prob, v, u, method="epa", status=Status.SOLVED, iterations=1, info={})
        _assert_same_result(res, ref)
        assert res.status is Status.NUMERICAL_ERROR and np.all(res.u == 2.0)  # up clipped into the box


def test_an_overflowing_residual_is_decided_as_by_the_plain_build():
    prob = AllocationProblem(np.arange(12.0).reshape(3, 4) + 1.0, -1.0, 2.0)
    u = np.array([0.1, 0.2, 0.3, 0.4])
    for v in (np.array([1e300, -1e300, 1.0]), np.array([1.7e308, -1.7e308, 0.0])):
        for claim in (Status.SOLVED, Status.INEXACT, Status.INFEASIBLE):
            res = checked_result(prob, v, u, "epa", claim, 1, 0.0, {})
            ref = AllocationResult.build(prob, v, u, method="epa", status=claim, iterations=1, info={})
            assert res.status is ref.status is Status.INFEASIBLE and res.info == ref.info


def test_fast_results_apply_only_where_they_decide_as_the_plain_build():
    B = np.arange(12.0).reshape(3, 4) + 1.0
    assert fast_results_apply(AllocationProblem(B, -1.0, 1.0, Wv=[1.0, 1.0, 1.0]))
    assert not fast_results_apply(AllocationProblem(B, -1.0, 1.0, Wv=[1.0, 2.0, 1.0]))  # also tries Wv'Wv r
    assert not fast_results_apply(AllocationProblem(B, -1.0, 1.0, certify_with_lp=True))


@pytest.mark.parametrize("value, shape, clean", [
    (np.array([1.0, 2.0, 3.0]), (3,), True),
    (np.array([1.0, 2.0, 3.0])[::-1], (3,), True),  # strided: the plain check returns it unchanged too
    (np.ones((3, 4)), (3, 4), True),
    ([1.0, 2.0, 3.0], (3,), False),
    (np.array([1, 2, 3]), (3,), False),
    (np.array([1.0, 2.0]), (3,), False),
    (np.ones((4, 3)), (3, 4), False),
    (np.array([1.0, np.nan, 3.0]), (3,), False),
    (np.array([1.0, -np.inf, 3.0]), (3,), False),
    (np.array([1e305, 3.0, 1.0]), (3,), True),  # finite beyond the byte test's range: the exact test decides
    (np.array([1.0, 2.0, 3.0], dtype=np.float32), (3,), False),
    (np.array(2.0), (3,), False),
])
def test_clean_array_accepts_only_what_the_plain_check_returns_unchanged(value, shape, clean):
    assert clean_array(value, shape) is clean
    if clean:
        prob = AllocationProblem(np.ones((3, 4)) + np.eye(3, 4), -1.0, 1.0)
        checked = prob.check_v(value) if len(shape) == 1 else prob.check_B(value)
        assert checked is value


def test_stateful_epa_names_bad_input_as_the_plain_checks_do():
    hover = Hover(variant="small_angle_drift")
    B = hover.input_matrix(hover.x_equilibrium)
    alloc = make_allocator("epa", AllocationProblem(B, -4.0, 12.0))
    v = B @ np.full(4, 1.0)
    alloc(v, B=B)
    alloc(v, B=B)  # from here on, the loop's path
    with pytest.raises(NonFiniteError, match="^B:"):
        alloc(v, B=np.where(np.eye(3, 4) > 0, np.nan, B))
    with pytest.raises(DimensionError, match="^B:"):
        alloc(v, B=B[:, :3])
    with pytest.raises(NonFiniteError, match="^v:"):
        alloc(np.array([np.inf, 0.0, 0.0]), B=B)
    with pytest.raises(DimensionError, match="^v:"):
        alloc(v[:2], B=B)
    res = alloc(v.tolist(), B=B.tolist())  # lists are converted by the plain checks
    assert res.status is Status.SOLVED and np.allclose(B @ res.u, v)


def test_stateful_epa_loop_results_equal_the_plain_build_of_the_same_u(hover_cases, monkeypatch):
    """Every loop result (the compiled pass) against AllocationResult.build of the allocator's own u and the
    core's claim, recorded on the way, over a few hundred changing B."""
    import solvers.epa.allocator as epa_allocator

    calls = []

    def recording(prob, v, u, method, claim, iterations, solve_time, info):
        calls.append((prob.with_data(B=prob.B.copy()), v, u, claim, iterations, solve_time, dict(info)))
        return checked_result(prob, v, u, method, claim, iterations, solve_time, info)

    monkeypatch.setattr(epa_allocator, "checked_result", recording)
    B, umin, umax = hover_cases[0][:3]
    alloc = make_allocator("epa", AllocationProblem(B, umin, umax))
    statuses = set()
    for B, _, _, v, _ in hover_cases[:400]:
        res = alloc(v, B=B)
        if not calls:
            continue  # the first call: EPAEngine.solve and the plain build
        step, v_seen, u, claim, iterations, solve_time, info = calls.pop()
        assert v_seen is v and u is res.u
        ref = AllocationResult.build(step, v, u, method="epa", status=claim, iterations=iterations,
                                     solve_time=solve_time, info=info)
        _assert_same_result(res, ref)
        statuses.add(res.status)
    assert {Status.SOLVED, Status.INFEASIBLE} <= statuses


@pytest.mark.parametrize("wv, lp", [([1.0, 3.0, 0.5], False), (None, True)])
def test_stateful_epa_takes_the_plain_build_where_the_fast_one_does_not_apply(hover_cases, monkeypatch, wv, lp):
    import solvers.epa.allocator as epa_allocator

    def refuse(*args):
        raise AssertionError("the compiled result pass was used")

    monkeypatch.setattr(epa_allocator, "checked_result", refuse)
    B, umin, umax = hover_cases[0][:3]
    alloc = make_allocator("epa", AllocationProblem(B, umin, umax, Wv=wv, certify_with_lp=lp))
    for B, _, _, v, _ in hover_cases[:5]:
        assert alloc(v, B=B).status in (Status.SOLVED, Status.INFEASIBLE, Status.INEXACT)
