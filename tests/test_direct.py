"""Direct allocation (2.22)-(2.25) and its nullspace modification (7.8)-(7.11)."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from problems.ca_sets import random_allocation_problem
from solvers.direct import da_nullspace, direct_allocation, direct_allocation_lp
from solvers.pinv import wpinv
from workbench.allocation import AllocationProblem, attainable, direction_error
from workbench.errors import DimensionError, RankError
from workbench.factorization import transform_effectiveness, transform_virtual

SEEDS = st.integers(0, 2**31 - 1)
FAST = settings(max_examples=25, deadline=None)
SHAPES = st.sampled_from([(3, 2), (5, 2), (6, 3), (7, 4)])


def _problem(seed, shape, feasible):
    m, k = shape
    return random_allocation_problem(np.random.default_rng(seed), m, k, feasible=feasible)


def _brute_force_scale(B, umin, umax, v):
    """max{t : t v in Phi} from the convex hull of all 2^m projected box corners (independent)."""
    corners = np.array(list(itertools.product(*zip(umin, umax)))) @ B.T
    hull = ConvexHull(corners)
    n, c = hull.equations[:, :-1], hull.equations[:, -1]  # n x + c <= 0
    nv = n @ v
    return float(np.min(-c[nv > 1e-12] / nv[nv > 1e-12]))


@FAST
@given(seed=SEEDS, shape=SHAPES)
def test_attainable_v_is_allocated_exactly_inside_the_box(seed, shape):
    prob, v = _problem(seed, shape, True)
    assert attainable(prob, v)
    for fn in (direct_allocation, direct_allocation_lp):
        res = fn(prob, v)
        assert prob.box_violation(res.u) == 0.0
        assert np.allclose(prob.B @ res.u, v, atol=1e-7 * max(1, np.linalg.norm(v)))
        assert res.status == "solved" and res.info["scale"] >= 1 - 1e-9


@FAST
@given(seed=SEEDS, shape=SHAPES)
def test_unattainable_v_lands_on_the_boundary_with_its_direction(seed, shape):
    prob, v = _problem(seed, shape, False)
    assert not attainable(prob, v)
    res = direct_allocation(prob, v)
    t = res.info["scale"]
    assert t < 1 and res.status == "infeasible"
    assert prob.box_violation(res.u) == 0.0
    assert direction_error(prob.B, res.u, v) < 1e-8
    assert np.allclose(prob.B @ res.u, t * v, atol=1e-9 * np.linalg.norm(v))
    # on the boundary of Omega: in general position at least m - k + 1 actuators saturate
    assert np.count_nonzero(res.saturation) >= prob.m - prob.k + 1
    assert np.isclose(t, _brute_force_scale(prob.B, prob.umin, prob.umax, v), rtol=1e-9)


@FAST
@given(seed=SEEDS, shape=SHAPES, feasible=st.booleans())
def test_geometric_and_lp_forms_agree(seed, shape, feasible):
    prob, v = _problem(seed, shape, feasible)
    g, lp = direct_allocation(prob, v), direct_allocation_lp(prob, v)
    assert np.isclose(g.info["scale"], lp.info["scale"], rtol=1e-7)
    assert np.allclose(g.u, lp.u, atol=1e-6)
    assert g.status == lp.status


@FAST
@given(seed=SEEDS, feasible=st.booleans())
def test_da_is_invariant_under_factorization(seed, feasible):
    """Theorem 3.4.1: B2 = T^-1 B1, v2 = T^-1 v1 give the same u."""
    prob, v = _problem(seed, (6, 3), feasible)
    rng = np.random.default_rng(seed)
    T = rng.standard_normal((3, 3)) + 3 * np.eye(3)
    p2 = AllocationProblem(transform_effectiveness(T, prob.B), prob.umin, prob.umax)
    assert np.allclose(direct_allocation(prob, v).u, direct_allocation(p2, transform_virtual(T, v)).u, atol=1e-9)


def test_box_without_the_origin_uses_the_centre_shift_8_47():
    rng = np.random.default_rng(3)
    B = rng.standard_normal((2, 4))
    umin, umax = np.array([1.0, 0.5, 2.0, 1.0]), np.array([3.0, 2.0, 4.0, 2.5])
    prob = AllocationProblem(B, umin, umax)
    centre = 0.5 * (umin + umax)
    v_in = B @ (centre + 0.3 * (umax - centre))
    for fn in (direct_allocation, direct_allocation_lp):
        res = fn(prob, v_in)
        assert np.allclose(B @ res.u, v_in) and prob.box_violation(res.u) == 0.0
    v_out = B @ centre + 10 * rng.standard_normal(2)
    res = direct_allocation(prob, v_out)
    assert res.status == "infeasible" and prob.box_violation(res.u) == 0.0
    assert direction_error(np.eye(2), B @ (res.u - centre), v_out - B @ centre) < 1e-8


def test_zero_demand():
    prob, _ = random_allocation_problem(np.random.default_rng(0), 5, 2)
    for fn in (direct_allocation, direct_allocation_lp, da_nullspace):
        res = fn(prob, np.zeros(2))
        assert np.allclose(res.u, 0.0) and res.status == "solved"


def test_da_rejects_rank_deficient_b_naming_the_method_and_rank():
    B = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0]])
    prob = AllocationProblem(B, -np.ones(3), np.ones(3))
    for fn, name in ((direct_allocation, "da"), (direct_allocation_lp, "da_lp")):
        with pytest.raises(RankError, match=rf"{name}: .*rank 1"):
            fn(prob, np.ones(2))


def test_da_rejects_k_ge_m():
    prob = AllocationProblem(np.eye(2), -np.ones(2), np.ones(2))
    with pytest.raises(DimensionError, match="k < m"):
        direct_allocation(prob, np.ones(2))


# --- (7.8)-(7.11) -------------------------------------------------------------------------------------


@FAST
@given(seed=SEEDS, feasible=st.booleans())
def test_nullspace_modification_keeps_v_and_box_and_lowers_the_cost(seed, feasible):
    prob, v = _problem(seed, (6, 3), feasible)
    rng = np.random.default_rng(seed)
    W = np.diag(rng.uniform(0.2, 5.0, 6))
    res = da_nullspace(prob, v, W=W)
    u_da = res.info["u_da"]
    assert prob.box_violation(res.u) == 0.0
    assert np.allclose(prob.B @ res.u, prob.B @ u_da, atol=1e-9)
    assert res.u @ W @ res.u <= u_da @ W @ u_da + 1e-12
    assert 0.0 <= res.info["alpha"] <= 1.0


def test_full_nullspace_step_is_the_weighted_pseudoinverse(rng):
    """With alpha = 1 and v attainable, u minimises u'Wu over B u = v: WPINV's answer (2.8)."""
    prob, v = random_allocation_problem(rng, 6, 3)
    v = 0.05 * v  # small: WPINV's solution is deep inside the box
    W = np.diag(rng.uniform(0.5, 2.0, 6))
    res = da_nullspace(prob, v, W=W)
    assert res.info["alpha"] == 1.0
    assert np.allclose(res.u, wpinv(prob, v, W=W).u, atol=1e-9)


def test_alpha_is_the_largest_feasible_step():
    """(7.11) against a bisection on alpha (the thesis' line search, run to high accuracy)."""
    from scipy.linalg import null_space

    short = 0
    for seed in range(20):
        prob, v = random_allocation_problem(np.random.default_rng(seed), 5, 2)
        W = np.diag([10.0, 1.0, 1.0, 1.0, 0.1])
        res = da_nullspace(prob, v, W=W)
        d = null_space(prob.B) @ res.info["x"]
        lo, hi = 0.0, 1.0
        if prob.box_violation(res.info["u_da"] + d) > 0:
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if prob.box_violation(res.info["u_da"] + mid * d) == 0 else (lo, mid)
            short += 1
        else:
            lo = 1.0
        assert np.isclose(res.info["alpha"], lo, atol=1e-9)
    assert short > 0
