"""Generalised-inverse methods of solvers/pinv.py against closed forms and literal formulas."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import random_allocation_problem, random_weight
from solvers import allocate
from solvers.pinv import _free_inverse, _inverse_sqrt, daisy_chain, ganging, rpinv, traditional, wpinv
from workbench.allocation import SOLVED_RTOL, AllocationProblem
from workbench.errors import DimensionError, NotConvexError, RankError

SEEDS = st.integers(0, 2**31 - 1)
FAST = settings(max_examples=25, deadline=None)


def _problem(seed, m=6, k=3, wu="diagonal", up="zero", feasible=True):
    return random_allocation_problem(np.random.default_rng(seed), m, k, feasible=feasible, wu=wu, up=up)


def _wpinv_closed_form(B, W, up, v):
    """(2.8) written out: u = up + W^-1 B'(B W^-1 B')^-1 (v - B up)."""
    Wi_Bt = np.linalg.solve(W, B.T)
    return up + Wi_Bt @ np.linalg.solve(B @ Wi_Bt, v - B @ up)


# --- WPINV ------------------------------------------------------------------------------------------


@FAST
@given(seed=SEEDS, wu=st.sampled_from(["identity", "diagonal", "dense"]), up=st.sampled_from(["zero", "random"]))
def test_wpinv_matches_closed_form_when_unsaturated(seed, wu, up):
    prob, v = _problem(seed, wu=wu, up=up)
    v = prob.B @ prob.up + 1e-3 * (v - prob.B @ prob.up)  # small demand around up: nothing saturates
    res = wpinv(prob, v)
    ref = _wpinv_closed_form(prob.B, prob.W, prob.up, v)
    assert np.allclose(res.u, ref, atol=1e-12 * max(1.0, np.abs(ref).max()))
    assert res.status == "solved"
    assert np.allclose(prob.B @ res.u, v)


def test_wpinv_is_the_kkt_solution_of_the_equality_problem(rng):
    """Independent reference: the KKT system of min (u-up)'W(u-up) s.t. B u = v."""
    prob, v = random_allocation_problem(rng, 7, 3, wu="dense", up="random")
    v = 0.01 * v
    k, m = prob.k, prob.m
    K = np.block([[2 * prob.W, prob.B.T], [prob.B, np.zeros((k, k))]])
    sol = np.linalg.solve(K, np.concatenate([2 * prob.W @ prob.up, v]))
    res = wpinv(prob, v)
    assert np.allclose(res.info["unsaturated"], sol[:m], atol=1e-10)
    assert np.allclose(res.u, prob.clip(sol[:m]), atol=1e-10)


def test_wpinv_saturates_and_reports_infeasible(rng):
    prob, v = random_allocation_problem(rng, 6, 3, feasible=False)
    res = wpinv(prob, v)
    assert prob.box_violation(res.u) == 0.0
    assert res.status == "infeasible"
    assert np.allclose(res.u, prob.clip(res.info["unsaturated"]))


def test_wpinv_regularized_is_formula_2_9(rng):
    prob, v = random_allocation_problem(rng, 6, 3, wu="dense")
    v = 1e-3 * v
    eps = 0.3
    Wi = np.linalg.inv(prob.W)
    ref = Wi @ prob.B.T @ np.linalg.solve(prob.B @ Wi @ prob.B.T + eps * np.eye(3), v)
    assert np.allclose(wpinv(prob, v, variant="regularized", eps=eps).u, ref, atol=1e-12)


def test_wpinv_rank_deficient_svd_variant_is_min_norm_least_squares(rng):
    B = rng.standard_normal((1, 5))
    B = np.vstack([B, 2 * B, rng.standard_normal((1, 5))])  # rank 2 < k = 3
    prob = AllocationProblem(B, -10 * np.ones(5), 10 * np.ones(5))
    v = np.array([1.0, -0.5, 0.3])
    res = wpinv(prob, v, variant="svd")
    assert np.allclose(res.u, np.linalg.lstsq(B, v, rcond=None)[0], atol=1e-12)
    assert res.info["rank"] == 2 and res.status == "infeasible"
    with pytest.raises(RankError, match=r"wpinv.*rank 2"):
        wpinv(prob, v)


def test_wpinv_rejects_bad_weights_and_options(rng):
    prob, v = random_allocation_problem(rng, 5, 2)
    with pytest.raises(NotConvexError):
        wpinv(prob, v, W=-np.ones(5))
    with pytest.raises(DimensionError):
        wpinv(prob, v, W=np.eye(4))
    with pytest.raises(ValueError, match="variant"):
        wpinv(prob, v, variant="magic")
    with pytest.raises(TypeError, match="bogus"):
        allocate(prob, v, method="wpinv", bogus=1)


# --- ganging (2.3)-(2.4) ----------------------------------------------------------------------------


def test_ganging_closed_form_and_errors(rng):
    prob, v = random_allocation_problem(rng, 6, 3)
    G = rng.standard_normal((6, 3))
    v = 1e-3 * v
    res = ganging(prob, v, G=G)
    assert np.allclose(res.u, G @ np.linalg.solve(prob.B @ G, v))
    assert np.allclose(prob.B @ res.u, v)
    with pytest.raises(TypeError, match="gang matrix G"):
        ganging(prob, v)
    G_bad = np.column_stack([G[:, 0], G[:, 0], G[:, 1]])
    with pytest.raises(RankError, match=r"ganging.*rank 2"):
        ganging(prob, v, G=G_bad)
    with pytest.raises(DimensionError):
        ganging(prob, v, G=G.T)


# --- daisy chaining (2.10)-(2.14) ---------------------------------------------------------------------


def test_daisy_first_group_alone_when_it_suffices(rng):
    prob, v = random_allocation_problem(rng, 6, 3)
    v = 1e-3 * v
    res = daisy_chain(prob, v)
    u_ref = np.concatenate([np.linalg.solve(prob.B[:, :3], v), np.zeros(3)])
    assert np.allclose(res.u, u_ref) and res.iterations == 1


def test_daisy_passes_the_remainder_on():
    B = np.array([[1.0, 0.0, 2.0, 0.0], [0.0, 1.0, 0.0, 2.0]])
    prob = AllocationProblem(B, -np.ones(4), np.ones(4))
    v = np.array([3.0, -0.5])
    res = daisy_chain(prob, v, groups=[[0, 1], [2, 3]])
    # group 1: u~ = (3, -0.5) -> (1, -0.5); remainder (2, 0) -> group 2: (1, 0)
    assert np.allclose(res.u, [1.0, -0.5, 1.0, 0.0])
    assert res.status == "solved"


@FAST
@given(seed=SEEDS, feasible=st.booleans())
def test_daisy_stays_in_the_box(seed, feasible):
    prob, v = _problem(seed, m=7, k=3, feasible=feasible)
    res = daisy_chain(prob, v, groups=[[0, 1], [2, 3, 4], [5, 6]])
    assert prob.box_violation(res.u) == 0.0
    assert (res.status == "solved") == bool(np.allclose(prob.B @ res.u, v, atol=1e-8 * max(1, np.linalg.norm(v))))


def test_daisy_rejects_bad_groups(rng):
    prob, v = random_allocation_problem(rng, 5, 2)
    with pytest.raises(ValueError, match="groups"):
        daisy_chain(prob, v, groups=[[0, 1], [1, 2, 3, 4]])


# --- RPINV (2.15)-(2.21), (3.49)-(3.51) ---------------------------------------------------------------


def _rpinv_literal(B0, W, umin, umax, v):
    """RPINV written literally with R (2.17), B^N (2.18), (2.21) and (2.19), for j >= k throughout."""
    k, m = B0.shape
    c = np.zeros(m)
    Wi = np.linalg.inv(W)
    u = np.zeros(m)
    for _ in range(m):
        free = np.flatnonzero(c == 0)
        R = np.eye(m)[:, free]
        RRt = R @ R.T
        Bsharp = RRt @ Wi @ RRt @ B0.T @ np.linalg.inv(B0 @ RRt @ Wi @ RRt @ B0.T)
        u = -c + Bsharp @ (v + B0 @ c)
        c_new = np.where(u >= umax, -umax, np.where(u <= umin, -umin, 0.0))
        c_new[c != 0] = c[c != 0]
        if np.array_equal(c_new != 0, c != 0):
            return u, len(free)
        c = c_new
        if (c != 0).sum() > m - k:
            return None, None
    return u, None


@FAST
@given(seed=SEEDS, wu=st.sampled_from(["identity", "diagonal", "dense"]))
def test_rpinv_matches_the_literal_algorithm_while_j_ge_k(seed, wu):
    prob, v = _problem(seed, m=7, k=3, wu=wu)
    v = 1.5 * v  # some saturation, often still attainable
    ref, j = _rpinv_literal(prob.B, prob.W, prob.umin, prob.umax, v)
    if ref is None:
        return
    res = rpinv(prob, v)
    assert np.allclose(res.u, np.clip(ref, prob.umin, prob.umax), atol=1e-9)


def test_rpinv_unsaturated_is_wpinv(rng):
    prob, v = random_allocation_problem(rng, 8, 4, wu="dense", up="random")
    v = prob.B @ prob.up + 1e-3 * (v - prob.B @ prob.up)
    assert np.allclose(rpinv(prob, v).u, wpinv(prob, v).u)
    assert rpinv(prob, v).iterations == 1


def test_general_w_inverse_3_51_equals_2_21_and_is_w_free_below_k(rng):
    B = rng.standard_normal((3, 6))
    W1, W2 = (random_weight(rng, 6, "dense") @ random_weight(rng, 6, "dense") for _ in range(2))
    W1, W2 = W1 @ W1.T, W2 @ W2.T
    free = np.array([0, 2, 3, 5])
    R = np.eye(6)[:, free]
    RRt = R @ R.T
    Wi = np.linalg.inv(W1)
    ref = (RRt @ Wi @ RRt @ B.T @ np.linalg.inv(B @ RRt @ Wi @ RRt @ B.T))[free]
    assert np.allclose(_free_inverse(B, _inverse_sqrt(W1), free), ref)
    few = np.array([1, 4])  # j = 2 < k = 3: Lemma 3.6.1 and (3.48)
    P1 = _free_inverse(B, _inverse_sqrt(W1), few)
    assert np.allclose(P1, _free_inverse(B, _inverse_sqrt(W2), few))
    assert np.allclose(P1, np.linalg.pinv(B[:, few]))


@FAST
@given(seed=SEEDS, feasible=st.booleans())
def test_rpinv_stays_in_the_box_and_reports_status(seed, feasible):
    prob, v = _problem(seed, m=8, k=4, wu="dense", feasible=feasible)
    res = rpinv(prob, v)
    assert prob.box_violation(res.u) == 0.0
    ok = np.linalg.norm(prob.B @ res.u - v) <= 1e-8 * max(1.0, np.linalg.norm(v))
    assert (res.status == "solved") == ok
    assert res.iterations <= prob.m


def test_rpinv_rejects_k_ge_m_and_bad_v():
    prob = AllocationProblem(np.eye(3), -np.ones(3), np.ones(3))
    with pytest.raises(DimensionError, match="k < m"):
        rpinv(prob, np.zeros(3))
    prob = AllocationProblem(np.ones((2, 4)) + np.eye(2, 4), -np.ones(4), np.ones(4))
    with pytest.raises(DimensionError, match="v"):
        rpinv(prob, np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        rpinv(prob, [np.nan, 0.0])


# --- PX4-style quad-x closed forms -------------------------------------------------------------------

# quad-x mixer geometry (motor order front-right, rear-left, front-left, rear-right)
ROLL = np.array([-1.0, 1.0, 1.0, -1.0])
PITCH = np.array([1.0, -1.0, 1.0, -1.0])
YAW = np.array([1.0, 1.0, -1.0, -1.0])
THRUST = np.ones(4)


def test_quad_x_wpinv_is_scaled_transpose():
    B = np.vstack([ROLL, PITCH, YAW])  # orthogonal rows of squared norm 4: B^+ = B'/4
    prob = AllocationProblem(B, -np.ones(4), np.ones(4))
    v = np.array([0.3, -0.2, 0.1])
    assert np.allclose(wpinv(prob, v).u, B.T @ v / 4)
    assert np.allclose(rpinv(prob, v).u, B.T @ v / 4)


def test_quad_x_traditional_8_50():
    B = np.vstack([ROLL, PITCH, YAW])
    prob = AllocationProblem(B, np.zeros(4), np.ones(4))
    v, F = np.array([0.2, -0.1, 0.05]), 2.0
    res = traditional(prob, v, extra_rows=THRUST[None, :], extra_v=[F])
    M = np.vstack([B, THRUST])
    assert np.allclose(res.u, M.T @ np.concatenate([v, [F]]) / 4)
    assert res.status == "solved" and np.isclose(res.info["extra_achieved"][0], F)
    # a demand beyond the box: cut off (the thesis' "unattainable negative thrusts"), flagged
    res = traditional(prob, np.array([3.0, 0.0, 0.0]), extra_rows=THRUST[None, :], extra_v=[0.5])
    assert prob.box_violation(res.u) == 0.0 and res.status == "infeasible"
    with pytest.raises(TypeError, match="extra_rows"):
        traditional(prob, v, extra_rows=THRUST[None, :])


def test_traditional_default_completes_b_by_its_nullspace():
    """Without extra rows (8.50) is completed by N' u = N' up: the pseudo-inverse about up."""
    B = np.vstack([ROLL, PITCH, YAW])
    up = np.full(4, 0.5)
    prob = AllocationProblem(B, np.zeros(4), np.ones(4), up=up)
    v = np.array([0.2, -0.1, 0.05])
    res = traditional(prob, v)
    assert np.allclose(res.u, up + np.linalg.pinv(B) @ (v - B @ up))
    assert res.status == "solved"
    with pytest.raises(RankError, match=r"traditional.*rank 3"):
        traditional(prob, v, extra_rows=ROLL[None, :], extra_v=[0.0])


def test_quad_x_rpinv_redistributes_one_saturated_motor():
    B = np.vstack([ROLL, PITCH, YAW])
    prob = AllocationProblem(B, -np.ones(4), np.ones(4))
    v = np.array([-1.5, 1.5, 1.5])  # WPINV gives motor 0 = 1.125 above 1
    u1 = B.T @ v / 4
    assert u1.max() > 1
    res = rpinv(prob, v)
    i = int(np.argmax(u1))
    free = [j for j in range(4) if j != i]
    u_ref = np.zeros(4)
    u_ref[i] = 1.0
    u_ref[free] = np.linalg.solve(B[:, free], v - B[:, i])  # 3 free = k: the square inverse
    assert prob.box_violation(u_ref) == 0
    assert np.allclose(res.u, u_ref) and res.status == "solved" and res.iterations == 2


# --- continuity under a 1 % perturbation of v ------------------------------------------------------------


@FAST
@given(seed=SEEDS, feasible=st.booleans(), method=st.sampled_from(["wpinv", "da", "da_lp", "da_nullspace"]))
def test_continuous_methods_change_u_continuously(seed, feasible, method):
    prob, v = _problem(seed, m=6, k=3, feasible=feasible)
    rng = np.random.default_rng(seed)
    d = rng.standard_normal(3)
    d *= 0.01 * np.linalg.norm(v) / np.linalg.norm(d)
    u0 = allocate(prob, v, method=method).u
    du_big = np.linalg.norm(allocate(prob, v + d, method=method).u - u0)
    du_small = np.linalg.norm(allocate(prob, v + 1e-3 * d, method=method).u - u0)
    span = np.linalg.norm(prob.umax - prob.umin)
    assert du_big <= 0.2 * span
    assert du_small <= 1e-3 * span + 1e-6


# --- bad input across the methods -----------------------------------------------------------------------

METHODS = ["wpinv", "daisy", "rpinv", "erpinv", "da", "da_lp", "da_nullspace"]
FULL_RANK = ["wpinv", "rpinv", "erpinv", "da", "da_lp", "da_nullspace"]


@pytest.mark.parametrize("method", FULL_RANK)
def test_rank_deficient_b_is_named_with_method_and_rank(method):
    B = np.array([[1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0]])
    prob = AllocationProblem(B, -np.ones(4), np.ones(4))
    with pytest.raises(RankError, match=rf"{method}: .*rank 1"):
        allocate(prob, np.ones(2), method=method)


@pytest.mark.parametrize("method", METHODS)
def test_common_bad_input(method):
    square = AllocationProblem(np.eye(3), -np.ones(3), np.ones(3))
    with pytest.raises(DimensionError, match="k < m"):
        allocate(square, np.zeros(3), method=method)
    prob = AllocationProblem(np.array([[1.0, 0.5, -1.0], [0.2, 1.0, 0.7]]), -np.ones(3), np.ones(3))
    with pytest.raises(DimensionError, match="v"):
        allocate(prob, np.zeros(4), method=method)
    with pytest.raises(ValueError, match="finite"):
        allocate(prob, [np.inf, 0.0], method=method)
    with pytest.raises(TypeError, match="nonsense"):
        allocate(prob, np.zeros(2), method=method, nonsense=True)
    with pytest.raises(ValueError, match="umin"):
        AllocationProblem(prob.B, np.ones(3), -np.ones(3))


@settings(max_examples=30, deadline=None)
@given(seed=SEEDS, method=st.sampled_from(METHODS), feasible=st.booleans(), offset=st.sampled_from([0.0, 2.5]))
def test_every_method_stays_in_the_box_and_flags_misses(seed, method, feasible, offset):
    """Also with boxes that exclude u = 0 (offset): never outside, "solved" exactly when B u = v."""
    prob, v = _problem(seed, m=6, k=3, feasible=feasible)
    if offset:
        prob = AllocationProblem(prob.B, prob.umin + offset, prob.umax + offset)
        v = v + prob.B @ np.full(6, offset)
    res = allocate(prob, v, method=method)
    assert prob.box_violation(res.u) == 0.0
    miss = np.abs(prob.B @ res.u - v).max() > SOLVED_RTOL * prob.status_scale(v)
    assert res.status in (("inexact", "infeasible") if miss else ("solved",))
    if res.status == "infeasible":  # only with a proof: the LP agrees
        assert not prob.attainable(v)


# --- the closed-form path for k = 3 against the general path ------------------------------------------


@FAST
@given(seed=SEEDS, m=st.integers(4, 8), up=st.sampled_from(["zero", "random"]),
       feasible=st.booleans(), method=st.sampled_from(["wpinv", "rpinv", "erpinv"]))
def test_closed_form_path_equals_general_path(seed, m, up, feasible, method):
    """k = 3 with a diagonal W takes the cofactor path (_solve3); passing the same W as an override takes
    the general one (Cholesky / SVD). Same u, status, iterations and free set."""
    prob, v = _problem(seed, m=m, k=3, wu="diagonal", up=up, feasible=feasible)
    v = 1.5 * v
    options = {"priority": [2, 0]} if method == "erpinv" else {}
    fast = allocate(prob, v, method=method, **options)
    general = allocate(prob, v, method=method, W=prob.W.copy(), **options)
    assert prob._pinv_closed_form[2] is not None            # the fast path was eligible
    np.testing.assert_allclose(fast.u, general.u, rtol=1e-9, atol=1e-10)
    assert fast.status == general.status and fast.iterations == general.iterations
    assert fast.info.get("free") == general.info.get("free")


def test_closed_form_path_in_a_loop_with_a_new_B_each_call():
    from problems.hover import Hover
    from solvers import make_allocator

    hv = Hover(variant="small_angle_drift")
    rng = np.random.default_rng(7)
    prob = AllocationProblem(hv.input_matrix(hv.x_equilibrium), -4.0, 12.0)
    fast = make_allocator("rpinv", prob)
    general = make_allocator("rpinv", prob, W=np.eye(4))
    few_free = 0
    for _ in range(50):
        B = hv.input_matrix(hv.x_equilibrium + np.r_[0.3 * rng.standard_normal(3), 0, 0, 0])
        v = rng.normal(0, 1.0, 3)
        a, b = fast(v, B=B), general(v, B=B)
        np.testing.assert_allclose(a.u, b.u, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(a.achieved, B @ a.u)
        assert a.status == b.status and a.info["free"] == b.info["free"]
        few_free += len(a.info["free"]) < 3
    assert few_free > 0                                       # the j < k closed form was exercised


def test_closed_form_solve_falls_back_on_a_singular_gram():
    from solvers.pinv import _solve3

    M = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [3.0, 6.0, 9.0 + 1e-14]])
    assert _solve3(M, np.ones(3)) is None
    B = np.array([[1.0, 0, 0, 1], [0, 1.0, 0, 1], [1.0, 1.0, 0, 2]])   # rank 2
    with pytest.raises(RankError):
        wpinv(AllocationProblem(B, -1, 1), np.zeros(3))
