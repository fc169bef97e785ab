"""Active-set WLS and SLS (solvers.wls) against high-accuracy QP references (cvxpy + Clarabel)."""

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import random_cases, thesis_example_664
from solvers import allocate, make_allocator
from solvers.ip import ip
from solvers.wls import WLSAllocator, sls, wls
from workbench.allocation import AllocationProblem
from workbench.errors import DimensionError, NonFiniteError, UnknownOptionError

CLARABEL = {"solver": "CLARABEL", "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 400}


def qp_reference_wls(prob: AllocationProblem, v, gamma=None) -> np.ndarray:
    """(6.1) solved by Clarabel through cvxpy."""
    gamma = prob.gamma if gamma is None else gamma
    u = cp.Variable(prob.m)
    cost = cp.sum_squares(prob.Wu @ (u - prob.up)) + gamma * cp.sum_squares(prob.Wv @ (prob.B @ u - v))
    cp.Problem(cp.Minimize(cost), [u >= prob.umin, u <= prob.umax]).solve(**CLARABEL)
    return u.value


def wls_cost(prob, u, v, gamma=None):
    gamma = prob.gamma if gamma is None else gamma
    e = prob.Wu @ (u - prob.up)
    return float(e @ e + gamma * prob.virtual_error(u, v))


def reference_min_error(prob, v) -> float:
    """min over the box of ||Wv (B u - v)||^2 (phase 1 of SLS)."""
    u = cp.Variable(prob.m)
    p = cp.Problem(cp.Minimize(cp.sum_squares(prob.Wv @ (prob.B @ u - v))), [u >= prob.umin, u <= prob.umax])
    p.solve(**CLARABEL)
    return float(p.value)


def reference_equality_qp(prob, y) -> np.ndarray:
    """min ||Wu (u - up)||^2 s.t. B u = y, u in the box ((6.2) for y = v)."""
    u = cp.Variable(prob.m)
    cp.Problem(cp.Minimize(cp.sum_squares(prob.Wu @ (u - prob.up))),
               [u >= prob.umin, u <= prob.umax, prob.B @ u == y]).solve(**CLARABEL)
    return u.value


def in_box(prob, u) -> bool:
    return bool(np.all(u >= prob.umin) and np.all(u <= prob.umax))


# --- (6.64): Tables 6.1-6.3 ----------------------------------------------------------------------------

THESIS_CASES = [  # (Wv, which v, WLA iterations of Tables 6.1, 6.2, 6.3)
    (None, 0, 3),
    (None, 1, 4),
    (np.diag([100.0, 3.0, 52.0]), 1, 6),
]


@pytest.mark.parametrize("Wv, which, iterations", THESIS_CASES)
def test_wls_on_example_664_matches_qp_and_table_iterations(Wv, which, iterations):
    prob, v_fea, v_inf = thesis_example_664(Wv)
    v = (v_fea, v_inf)[which]
    res = wls(prob, v)
    ref = qp_reference_wls(prob, v)
    assert res.iterations == iterations  # QCAT's count, cold start from the box centre
    assert np.abs(res.u - ref).max() < 1e-7
    assert wls_cost(prob, res.u, v) <= wls_cost(prob, ref, v) * (1 + 1e-10) + 1e-12
    assert res.status == ("solved" if which == 0 else "infeasible")
    assert in_box(prob, res.u)


def test_wls_result_fields_on_example_664():
    prob, v_fea, _ = thesis_example_664()
    res = wls(prob, v_fea)
    np.testing.assert_allclose(res.achieved, prob.B @ res.u)
    np.testing.assert_allclose(res.unallocated, v_fea - prob.B @ res.u)
    assert res.method == "wls" and res.solve_time > 0
    ws = res.info["working_set"]
    np.testing.assert_array_equal(res.u[ws > 0], prob.umax[ws > 0])
    np.testing.assert_array_equal(res.u[ws < 0], prob.umin[ws < 0])
    assert np.linalg.norm(res.unallocated) < 1e-5  # attainable: only the gamma-induced error


# --- random sets of section 6.5 ------------------------------------------------------------------------

CELLS = [(feasible, wu, wv) for feasible in (True, False) for wu in ("identity", "diagonal", "dense")
         for wv in ("identity", "dense")]


@pytest.mark.parametrize("feasible, wu, wv", CELLS)
def test_wls_matches_qp_reference_on_random_sets(feasible, wu, wv):
    for case in random_cases(7, 10, 5, 6, feasible=feasible, wu=wu, wv=wv, up="random"):
        prob, v = case.problem, case.v
        res = wls(prob, v)
        ref = qp_reference_wls(prob, v)
        assert res.status == ("solved" if feasible else "infeasible")
        assert in_box(prob, res.u)
        assert wls_cost(prob, res.u, v) <= wls_cost(prob, ref, v) * (1 + 1e-9) + 1e-9
        assert np.abs(res.u - ref).max() < 1e-5


@pytest.mark.parametrize("feasible, wu, wv", CELLS)
def test_sls_has_exact_priority_on_random_sets(feasible, wu, wv):
    for case in random_cases(8, 10, 5, 6, feasible=feasible, wu=wu, wv=wv, up="random"):
        prob, v = case.problem, case.v
        res = sls(prob, v)
        assert in_box(prob, res.u)
        # phase 1: the weighted allocation error is the smallest the box allows
        err = prob.virtual_error(res.u, v)
        assert err <= reference_min_error(prob, v) + 1e-9 * max(1.0, float(v @ v))
        # phase 2: among controls with the same B u, the control cost is minimal
        ref = reference_equality_qp(prob, v if feasible else prob.B @ res.u)
        assert np.abs(res.u - ref).max() < 1e-6
        assert res.status == ("solved" if feasible else "infeasible")


def test_sls_on_example_664_exact_allocation_for_attainable_v():
    prob, v_fea, v_inf = thesis_example_664()
    res = sls(prob, v_fea)
    np.testing.assert_allclose(prob.B @ res.u, v_fea, atol=1e-12)
    np.testing.assert_allclose(res.u, reference_equality_qp(prob, v_fea), atol=1e-7)
    res = sls(prob, v_inf)
    assert res.status == "infeasible"
    assert prob.virtual_error(res.u, v_inf) <= reference_min_error(prob, v_inf) + 1e-9


def test_wls_tends_to_sls_for_large_gamma():
    for case in random_cases(9, 8, 3, 5, feasible=False, wu="diagonal", wv="dense"):
        prob, v = case.problem, case.v
        exact = sls(prob, v).u
        assert np.abs(wls(prob, v, gamma=1e10).u - exact).max() < 1e-4


# --- hot start -------------------------------------------------------------------------------------------


def test_hot_start_same_solution_no_more_iterations():
    prob, v_fea, v_inf = thesis_example_664(np.diag([100.0, 3.0, 52.0]))
    alloc = WLSAllocator(prob)
    cold = WLSAllocator(prob, hot_start=False)
    total_hot = total_cold = 0
    for t in np.linspace(0.0, 1.0, 25):
        v = (1 - t) * v_fea + t * v_inf
        r_hot, r_cold = alloc(v), cold(v)
        np.testing.assert_allclose(r_hot.u, r_cold.u, atol=1e-9)
        np.testing.assert_allclose(r_cold.u, wls(prob, v).u, atol=1e-12)
        total_hot += r_hot.iterations
        total_cold += r_cold.iterations
    assert total_hot < total_cold
    assert alloc(v).iterations == 1  # the same v again: the stored working set is optimal


def test_hot_start_explicit_initial_point_and_working_set():
    prob, _, v_inf = thesis_example_664()
    first = wls(prob, v_inf)
    again = wls(prob, v_inf, u0=first.u, ws0=first.info["working_set"])
    assert again.iterations == 1
    np.testing.assert_allclose(again.u, first.u, atol=1e-12)


def test_allocator_with_new_plant_data_equals_one_shot():
    prob, v_fea, _ = thesis_example_664()
    alloc = make_allocator("wls", prob)
    assert isinstance(alloc, WLSAllocator)
    alloc(v_fea)
    B2 = prob.B * 1.1
    umax2 = prob.umax * 0.5
    res = alloc(v_fea, B=B2, umax=umax2)
    changed = AllocationProblem(B2, prob.umin, umax2)
    ref = wls(changed, v_fea)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-9)
    assert in_box(changed, res.u)
    np.testing.assert_allclose(res.achieved, B2 @ res.u)


def test_allocate_dispatch():
    prob, v_fea, _ = thesis_example_664()
    np.testing.assert_array_equal(allocate(prob, v_fea, method="wls").u, wls(prob, v_fea).u)
    np.testing.assert_array_equal(allocate(prob, v_fea, method="sls").u, sls(prob, v_fea).u)


def test_iteration_limit_keeps_u_in_box():
    prob, _, v_inf = thesis_example_664()
    res = wls(prob, v_inf, max_iter=1)
    # v_inf is certified unattainable, which the status says first; the method's own claim is kept
    assert res.status == "infeasible" and res.info["method_status"] == "max_iter" and res.iterations == 1
    assert in_box(prob, res.u)
    res = sls(prob, v_inf, max_iter=1)
    assert res.info.get("method_status", res.status) == "max_iter" and in_box(prob, res.u)
    _, v_fea, _ = thesis_example_664()
    stopped = wls(prob, v_fea, max_iter=1)
    assert stopped.status == "max_iter" and in_box(prob, stopped.u)


# --- PX4-style quad-x ---------------------------------------------------------------------------------

# roll, pitch, yaw effectiveness of a quad-x (motor order front-right, rear-left, front-left,
# rear-right; PX4's quad_x geometry with unit arm and yaw coefficient), thrust normalised to [0, 1].
QUAD_X = np.array([
    [-0.7071, 0.7071, 0.7071, -0.7071],
    [0.7071, -0.7071, 0.7071, -0.7071],
    [1.0, 1.0, -1.0, -1.0],
])


def test_quad_x_closed_form_without_saturation():
    hover = np.full(4, 0.5)
    prob = AllocationProblem(QUAD_X, np.zeros(4), np.ones(4), up=hover)
    v = np.array([0.1, -0.05, 0.08])
    closed_form = hover + np.linalg.pinv(QUAD_X) @ (v - QUAD_X @ hover)  # min ||u - up|| s.t. Bu = v
    np.testing.assert_allclose(sls(prob, v).u, closed_form, atol=1e-12)
    np.testing.assert_allclose(wls(prob, v).u, closed_form, atol=1e-6)
    np.testing.assert_allclose(wls(prob, v, gamma=1e12).u, closed_form, atol=1e-10)


def test_quad_x_yaw_saturation_keeps_roll_pitch_with_weighting():
    hover = np.full(4, 0.5)
    Wv = np.diag([100.0, 100.0, 1.0])  # roll/pitch before yaw, as PX4's airmode-less mixer
    prob = AllocationProblem(QUAD_X, np.zeros(4), np.ones(4), Wv=Wv, up=hover)
    v = np.array([0.2, 0.1, 2.5])  # yaw far beyond what the motors can give
    res = wls(prob, v)
    assert res.status == "infeasible" and in_box(prob, res.u)
    np.testing.assert_allclose(res.u, qp_reference_wls(prob, v), atol=1e-7)
    np.testing.assert_allclose(res.achieved[:2], v[:2], atol=1e-3)
    assert res.achieved[2] < v[2]
    s = sls(prob, v)
    assert prob.virtual_error(s.u, v) <= reference_min_error(prob, v) + 1e-9


def test_small_change_of_v_changes_u_continuously():
    prob, v_fea, v_inf = thesis_example_664()
    for v in (v_fea, v_inf):
        u = wls(prob, v).u
        u2 = wls(prob, 1.01 * v).u
        assert np.linalg.norm(u2 - u) <= 2.0 * np.linalg.norm(0.01 * v)


# --- properties ------------------------------------------------------------------------------------------


@st.composite
def attainable_problems(draw):
    k = draw(st.integers(1, 4))
    m = draw(st.integers(k + 1, 7))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umin, umax = -rng.uniform(0.1, 3.0, m), rng.uniform(0.1, 3.0, m)
    u_star = rng.uniform(umin, umax)
    scale = draw(st.sampled_from([0.5, 1.0, 3.0]))  # 3.0: usually outside the AMS
    return B, umin, umax, u_star, scale


@settings(max_examples=60, deadline=None)
@given(attainable_problems())
def test_property_box_and_gamma_tolerance(data):
    B, umin, umax, u_star, scale = data
    prob = AllocationProblem(B, umin, umax, gamma=1e8)
    v = B @ u_star * scale
    for fn in (wls, sls):
        res = fn(prob, v)
        assert res.status != "max_iter"
        assert in_box(prob, res.u)
    if scale <= 1.0:  # v = B (scale u*) with scale u* in the box: attainable
        # gamma ||Bu - v||^2 <= ||u_att||^2 for the WLS optimum u (Wu = Wv = I, up = 0)
        u_att = scale * u_star
        assert np.linalg.norm(wls(prob, v).u @ B.T - v) <= np.linalg.norm(u_att) / np.sqrt(prob.gamma) * (1 + 1e-6)
        np.testing.assert_allclose(B @ sls(prob, v).u, v, atol=1e-9 * max(1.0, np.abs(v).max()))


# --- bad input -------------------------------------------------------------------------------------------


def test_bad_input():
    prob, v_fea, _ = thesis_example_664()
    for fn in (wls, sls):
        with pytest.raises(DimensionError, match="v"):
            fn(prob, np.ones(4))
        with pytest.raises(NonFiniteError, match="v"):
            fn(prob, np.array([1.0, np.nan, 0.0]))
        with pytest.raises(UnknownOptionError, match="bogus"):
            fn(prob, v_fea, bogus=1)
        with pytest.raises(TypeError, match="AllocationProblem"):
            fn("not a problem", v_fea)
        with pytest.raises(DimensionError, match="u0"):
            fn(prob, v_fea, u0=np.zeros(3))
        with pytest.raises(ValueError, match="ws0"):
            fn(prob, v_fea, ws0=np.full(5, 2.0))
        with pytest.raises(ValueError, match="max_iter"):
            fn(prob, v_fea, max_iter=0)
    with pytest.raises(ValueError, match="gamma"):
        wls(prob, v_fea, gamma=-1.0)
    with pytest.raises(UnknownOptionError, match="bogus"):
        WLSAllocator(prob, bogus=True)
    alloc = WLSAllocator(prob)
    with pytest.raises(DimensionError, match="B"):
        alloc(v_fea, B=np.ones((3, 4)))
    with pytest.raises(ValueError, match="umin"):
        alloc(v_fea, umin=prob.umax + 1.0)
    with pytest.raises(NonFiniteError, match="umax"):
        alloc(v_fea, umax=np.full(5, np.inf))


def test_coplanar_columns_and_fixed_actuators(rng):
    B = rng.standard_normal((3, 6))
    B[:, 5] = B[:, 4]  # two identical actuators
    B[:, 2] = B[:, 0] + B[:, 1]  # a coplanar one
    umin, umax = -np.ones(6), np.ones(6)
    umin[3] = umax[3] = 0.3  # a stuck actuator
    prob = AllocationProblem(B, umin, umax)
    for v in (B @ rng.uniform(-0.8, 0.8, 6), 5.0 * rng.standard_normal(3)):
        res = wls(prob, v)
        assert res.u[3] == 0.3 and in_box(prob, res.u)
        # at costs ~1e7 Clarabel stops ~1e-5 away in u; its cost and a tight interior point agree
        ref = qp_reference_wls(prob, v)
        assert wls_cost(prob, res.u, v) <= wls_cost(prob, ref, v) * (1 + 1e-12) + 1e-9
        np.testing.assert_allclose(res.u, ip(prob, v, tol=1e-12).u, atol=1e-8)
        s = sls(prob, v)
        assert s.u[3] == 0.3 and in_box(prob, s.u)
        assert prob.virtual_error(s.u, v) <= reference_min_error(prob, v) + 1e-9
        np.testing.assert_allclose(s.u, reference_equality_qp(prob, prob.B @ s.u), atol=1e-6)


def test_hot_start_with_changing_plant_in_a_loop(rng):
    prob, v_fea, _ = thesis_example_664()
    alloc = WLSAllocator(prob)
    for step in range(30):
        B = prob.B * (1.0 + 0.05 * np.sin(0.3 * step)) + 0.01 * rng.standard_normal(prob.B.shape)
        umax = prob.umax * (0.6 if step >= 15 else 1.0)  # a rate/position limit tightens mid-way
        v = v_fea * (1.0 + 0.2 * np.cos(0.2 * step))
        res = alloc(v, B=B, umax=umax if step in (0, 15) else None)
        ref = wls(AllocationProblem(B, prob.umin, umax), v)
        np.testing.assert_allclose(res.u, ref.u, atol=1e-9)
        assert np.all(res.u <= umax) and np.all(res.u >= prob.umin)


def degenerate_cases(seed: int, count: int):
    """Integer B, integer boxes (some actuators stuck at umin = umax) and v at or near AMS vertices:
    the primal-degenerate problems where active sets cycle without anti-cycling."""
    rng = np.random.default_rng(seed)
    while count:
        k = int(rng.integers(1, 5))
        m = k + int(rng.integers(1, 6))
        B = rng.integers(-2, 3, (k, m)).astype(float)
        if np.linalg.matrix_rank(B) < k:
            continue
        umin, umax = -rng.integers(0, 3, m).astype(float), rng.integers(0, 3, m).astype(float)
        corner = np.where(rng.random(m) < 0.5, umin, umax)
        v = B @ corner * rng.choice([0.5, 1.0, 1.5])
        count -= 1
        yield AllocationProblem(B, umin, umax, Wu=np.diag(rng.uniform(0.5, 2, m)), up=rng.uniform(umin, umax),
                                gamma=1e4), v


def test_degenerate_vertices_terminate_and_agree():
    for prob, v in degenerate_cases(11, 300):
        res, s = wls(prob, v), sls(prob, v)
        assert res.status != "max_iter" and s.status != "max_iter"
        assert in_box(prob, res.u) and in_box(prob, s.u)
        np.testing.assert_allclose(res.u, ip(prob, v, tol=1e-12).u, atol=1e-7)
    for prob, v in degenerate_cases(12, 15):
        s = sls(prob, v)
        assert prob.virtual_error(s.u, v) <= reference_min_error(prob, v) + 1e-9
        ref = reference_equality_qp(prob, prob.B @ s.u)
        e_ours, e_ref = prob.Wu @ (s.u - prob.up), prob.Wu @ (ref - prob.up)
        assert e_ours @ e_ours <= e_ref @ e_ref + 1e-9


def test_sls_does_not_cycle_at_a_degenerate_vertex():
    """A case where noise-sized steps used to break the working set's independence (phase 2 cycled)."""
    B = np.array([[0.35044758, -2.80026124, 0.02363558, 0.43392725, 0.68250657, -0.05044206, 0.69898784],
                  [1.39882787, 0.47906461, 0.6951352, 1.99559273, 1.06456227, 1.36072723, 0.12715344],
                  [-0.05051971, -0.78520036, -0.04533195, 0.82427675, 0.00454281, 0.30765459, -0.9517904]])
    umin, umax = -np.array([0, 1, 0, 1, 1, 2, 2.0]), np.array([1, 0, 1, 1, 0, 0, 1.0])
    vertex = np.array([0, 0, 1, -1, 0, -2, 1.0])
    prob = AllocationProblem(B, umin, umax)
    res = sls(prob, B @ vertex)
    assert res.status == "solved"
    np.testing.assert_allclose(res.u, reference_equality_qp(prob, B @ vertex), atol=1e-7)


def test_reset_gives_a_cold_start_again():
    prob, v_fea, v_inf = thesis_example_664()
    alloc = WLSAllocator(prob)
    alloc(v_inf)
    alloc.reset()
    res = alloc(v_fea)
    assert res.iterations == 3  # as the cold start of Table 6.1
    np.testing.assert_allclose(res.u, wls(prob, v_fea).u, atol=1e-14)


def test_sls_hot_start_from_its_own_solution():
    prob, _, v_inf = thesis_example_664(np.diag([100.0, 3.0, 52.0]))
    first = sls(prob, v_inf)
    again = sls(prob, v_inf, u0=first.u, ws0=first.info["working_set"])
    assert again.iterations <= 2 < first.iterations
    np.testing.assert_allclose(again.u, first.u, atol=1e-12)
