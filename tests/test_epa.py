"""EPA (thesis chapter 6) against independent references: the thesis example (6.64), random sets of
6.5 solved by the 6.5.1 criterion against Clarabel, the reference/core agreement, hot start,
properties and bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import closed_loop_example_666, random_cases, random_inequality_qp, thesis_example_664
from solvers import allocate, make_allocator
from solvers.epa.engine import EPAEngine, core_available
from solvers.epa.options import EPAOptions
from solvers.epa.reference import solve_reference
from workbench.allocation import AllocationProblem
from workbench.errors import (
    BoundsError,
    DimensionError,
    NonFiniteError,
    NotConvexError,
    RankError,
    UnknownOptionError,
)
from workbench.qp import QP, QPSolver, solve_qp

REL = 1e-4  # the 0.01 % of section 6.5.1


def clarabel(qp: QP) -> np.ndarray:
    """High-accuracy reference solution through cvxpy + Clarabel (independent of the workbench adapters)."""
    import cvxpy as cp

    x = cp.Variable(qp.n)
    cons = []
    if qp.n_eq:
        cons.append(qp.A_eq @ x == qp.b_eq)
    if qp.n_in:
        cons.append(qp.A_in @ x <= qp.b_in)
    lo, hi = np.isfinite(qp.lb), np.isfinite(qp.ub)
    if lo.any():
        cons.append(x[lo] >= qp.lb[lo])
    if hi.any():
        cons.append(x[hi] <= qp.ub[hi])
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(qp.H)) + qp.g @ x), cons)
    problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert problem.status == "optimal", problem.status
    return np.asarray(x.value)


def best_virtual_error(prob, v) -> float:
    """min over the box of d(u, v) = ||Wv (B u - v)||^2 (6.3), by Clarabel."""
    WB = prob.Wv @ prob.B
    H = 2.0 * WB.T @ WB + 1e-12 * np.eye(prob.m)
    qp = QP(0.5 * (H + H.T), -2.0 * WB.T @ (prob.Wv @ v), lb=prob.umin, ub=prob.umax, check_convexity=False)
    u = np.clip(clarabel(qp), prob.umin, prob.umax)
    return prob.virtual_error(u, v)


def solved_feasible(prob, v, u) -> bool:
    """6.5.1, feasible v: violation of (6.2b)/(6.2c) below 0.01 % and cost within 0.01 % of the best."""
    u_ref = clarabel(prob.to_qp(v, form="equality"))
    scale = 1.0 + np.abs(v).max()
    violation = max(prob.box_violation(u), np.abs(prob.B @ u - v).max() / scale)
    best = min(prob.cost(u_ref), prob.cost(u))
    return violation <= REL and prob.cost(u) <= best + REL * max(abs(best), 1.0)


def solved_infeasible(prob, v, u) -> bool:
    """6.5.1, infeasible v: box violation below 0.01 % and d(u, v) at most 0.01 % above the best."""
    return prob.box_violation(u) <= REL and prob.virtual_error(u, v) <= best_virtual_error(prob, v) * (1 + REL) + 1e-9


# --- the thesis example (6.64), Tables 6.1-6.3 -------------------------------------------------------------


#: Exterior (gradient-projection) iterations the thesis reports: Tables 6.1-6.3 and the EPA rows of
#: Table 6.4 (infeasible, Wv = I, per Wu kind). Our counts follow from our tolerances (EPAOptions):
#: we require the (6.64) counts within +-1 and the random averages within [0.6, 1.1] x the thesis'.
THESIS_664 = {"fea": (6, 0), "inf": (11, 0), "inf_wv": (11, 2)}
THESIS_TABLE_64_INFEASIBLE = {"identity": 12.6, "diagonal": 12.7, "dense": 17.5}
THESIS_TABLE_64_FEASIBLE = {"identity": 5.2, "diagonal": 5.0, "dense": 7.5}


def test_664_feasible_matches_high_accuracy_qp():
    prob, v_fea, _ = thesis_example_664()
    res = allocate(prob, v_fea, method="epa")
    u_ref = clarabel(prob.to_qp(v_fea, form="equality"))
    assert res.status == "solved"
    np.testing.assert_allclose(res.u, u_ref, atol=1e-7)
    np.testing.assert_allclose(prob.B @ res.u, v_fea, atol=1e-9)
    assert res.info["gp_iterations"] == 0
    assert abs(res.info["exterior_iterations"] - THESIS_664["fea"][0]) <= 1


def test_664_infeasible_projection_is_wls_optimal_because_singular_values_are_equal():
    """Theorem 6.2.1: Wv = I and equal singular values of B, so proj(u*_E) minimises d(u, v) and the
    default ("auto") skips the gradient projection, as in Table 6.2."""
    prob, _, v_inf = thesis_example_664()
    assert np.ptp(np.linalg.svd(prob.B, compute_uv=False)) < 1e-3 * np.linalg.norm(prob.B, 2)
    res = allocate(prob, v_inf, method="epa", preset="thesis")
    assert res.status == "infeasible" and res.info["gp_iterations"] == 0
    assert abs(res.info["exterior_iterations"] - THESIS_664["inf"][0]) <= 1
    assert prob.virtual_error(res.u, v_inf) <= best_virtual_error(prob, v_inf) * (1 + 1e-6)


def test_664_weighted_wv_needs_gradient_projection():
    """Table 6.3: Wv = diag(100, 3, 52) makes the singular values of Wv B unequal, so "auto" runs the
    gradient projection after the projection; it is what "gradient_projection" gives."""
    prob, _, v_inf = thesis_example_664(Wv=np.diag([100.0, 3.0, 52.0]))
    projected = allocate(prob, v_inf, method="epa", infeasible="projection", preset="thesis")
    res = allocate(prob, v_inf, method="epa", preset="thesis")
    forced = allocate(prob, v_inf, method="epa", infeasible="gradient_projection", preset="thesis")
    best = best_virtual_error(prob, v_inf)
    assert res.status == "infeasible" and res.info["gp_iterations"] >= 1
    assert abs(res.info["exterior_iterations"] - THESIS_664["inf_wv"][0]) <= 1
    assert abs(res.info["gp_iterations"] - THESIS_664["inf_wv"][1]) <= 1
    np.testing.assert_array_equal(res.u, forced.u)
    assert prob.virtual_error(res.u, v_inf) <= best * (1 + 1e-8)
    assert prob.virtual_error(projected.u, v_inf) > best * (1 + 1e-3)  # projection alone is not enough here


@pytest.mark.parametrize("wu", ["identity", "diagonal", "dense"])
def test_random_infeasible_iterations_near_table_64(wu):
    """Mean exterior iterations of 40 random (10, 5) infeasible cells (Wv = I) against Table 6.4."""
    its = [allocate(c.problem, c.v, method="epa", preset="thesis").info["exterior_iterations"]
           for c in random_cases(7, 10, 5, 40, feasible=False, wu=wu)]
    thesis = THESIS_TABLE_64_INFEASIBLE[wu]
    assert 0.6 * thesis <= np.mean(its) <= 1.1 * thesis, np.mean(its)


@pytest.mark.parametrize("wu", ["identity", "diagonal", "dense"])
def test_random_boundary_iterations_near_table_64(wu):
    """A feasible v near the boundary of the AMS (placement "boundary") takes the thesis' exterior
    iterations (Table 6.4, feasible rows); the interior placement takes far fewer (u0 mostly feasible)."""
    boundary = [allocate(c.problem, c.v, method="epa").info["exterior_iterations"]
                for c in random_cases(7, 10, 5, 40, wu=wu, placement="boundary")]
    interior = [allocate(c.problem, c.v, method="epa").info["exterior_iterations"]
                for c in random_cases(7, 10, 5, 40, wu=wu)]
    thesis = THESIS_TABLE_64_FEASIBLE[wu]
    assert 0.6 * thesis <= np.mean(boundary) <= 1.2 * thesis, np.mean(boundary)
    assert np.mean(interior) < 0.5 * thesis, np.mean(interior)


# --- random sets of section 6.5 -------------------------------------------------------------------------


@pytest.mark.parametrize("m, k, count", [(10, 5, 6), (50, 25, 2), (100, 50, 1)])
@pytest.mark.parametrize("wu", ["identity", "diagonal", "dense"])
@pytest.mark.parametrize("feasible, placement", [(True, "interior"), (True, "boundary"), (False, "interior")])
def test_random_sets_solved_by_the_651_criterion(m, k, count, wu, feasible, placement):
    wv = "identity" if feasible else "diagonal"
    for case in random_cases(7, m, k, count, feasible=feasible, wu=wu, wv=wv, placement=placement):
        res = allocate(case.problem, case.v, method="epa")  # "auto": B's singular values differ, so (6.33) runs
        if feasible:
            assert res.status == "solved" and solved_feasible(case.problem, case.v, res.u), case.index
        else:
            assert res.status == "infeasible" and solved_infeasible(case.problem, case.v, res.u), case.index


@pytest.mark.parametrize("n", [60, 500])
def test_general_inequalities_table_67_kind_against_clarabel(n):
    qp = random_inequality_qp(np.random.default_rng(3), n=n, n_in=n)
    sol = solve_qp(qp, solver="epa")
    x_ref = clarabel(qp)
    assert sol.status == "solved"
    assert sol.primal_residual <= 1e-8
    assert sol.objective <= qp.objective(x_ref) + REL * abs(qp.objective(x_ref))


def test_progress_criterion_ignores_failed_iterations():
    """Regression: with the progress window counting failed iterations (x unchanged), a success right
    after a failure (alpha by (6.44) close to alpha_ok, a tiny step) stopped this feasible Table 6.7
    problem as "infeasible" with newton_steps = 6."""
    qp = random_inequality_qp(np.random.default_rng(1), n=500, n_in=500)
    sol = solve_qp(qp, solver="epa", newton_steps=6)
    assert sol.status == "solved" and sol.primal_residual <= 1e-8
    best = solve_qp(qp, solver="daqp").objective
    assert sol.objective <= best + REL * abs(best)


@pytest.mark.slow
@pytest.mark.parametrize("w", ["identity", "diagonal", "dense"])
def test_general_inequalities_m500(w):
    for seed in range(3):
        qp = random_inequality_qp(np.random.default_rng(seed), n=500, n_in=500, w=w)
        sol = solve_qp(qp, solver="epa")
        best = qp.objective(clarabel(qp))
        assert sol.status == "solved" and sol.primal_residual <= 1e-7
        assert sol.objective <= best + REL * abs(best)


@pytest.mark.slow
@pytest.mark.parametrize("m, k, count", [(10, 5, 300), (50, 25, 60), (100, 50, 20)])
def test_random_sets_large(m, k, count):
    failures = 0
    for wu in ("identity", "diagonal", "dense"):
        for feasible, placement in ((True, "interior"), (True, "boundary"), (False, "interior")):
            for case in random_cases(11, m, k, count, feasible=feasible, wu=wu, wv="identity" if feasible else "dense",
                                     placement=placement):
                res = allocate(case.problem, case.v, method="epa", infeasible="gradient_projection")
                check = solved_feasible if feasible else solved_infeasible
                failures += not check(case.problem, case.v, res.u)
    assert failures <= 0.002 * 9 * count


# --- the compiled core runs the reference's steps -----------------------------------------------------------


def _agreement(cases):
    assert core_available()[0], core_available()[1]
    opts = EPAOptions()
    for case in cases:
        prob, v = case.problem, case.v
        ref = solve_reference(prob.W, -2 * prob.W @ prob.up, prob.B, v, prob.umin, prob.umax, G_B=prob.Wv @ prob.B,
                              G_v=prob.Wv @ v, infeasible="gradient_projection", options=opts)
        fast = allocate(prob, v, method="epa", infeasible="gradient_projection")
        assert fast.status == ref.status, case
        assert fast.info["exterior_iterations"] == ref.exterior_iterations, case
        assert abs(fast.info["gp_iterations"] - ref.gp_iterations) <= 1, case  # (6.54) may tip at rounding level
        np.testing.assert_allclose(fast.u, ref.u, atol=1e-8 * (1 + np.abs(ref.u).max()))
        np.testing.assert_allclose(fast.info["x"], ref.x, atol=1e-7 * (1 + np.abs(ref.x).max()))


def _mixed_cases(seed, count):
    for feasible in (True, False):
        for wu in ("identity", "diagonal", "dense"):
            yield from random_cases(seed, 10, 5, count, feasible=feasible, wu=wu, wv="diagonal")
            yield from random_cases(seed, 12, 3, count // 3 + 1, feasible=feasible, wu=wu, wv="dense", up="random")


def test_core_agrees_with_reference():
    _agreement(_mixed_cases(5, 12))


def test_core_agrees_with_reference_lazy_nullspace_and_low_rank_newton():
    """From LAZY_FROM variables on the core never forms N whole and most Newton points come from the
    violated rows alone; the reference forms N and takes the same Newton points: same iterates."""
    from solvers.epa.core import LAZY_FROM

    assert LAZY_FROM <= 30
    cases = []
    for feasible in (True, False):
        for wu in ("identity", "dense"):
            cases += random_cases(8, 30, 10, 3, feasible=feasible, wu=wu, wv="diagonal", up="random")
            cases += random_cases(8, 50, 25, 2, feasible=feasible, wu=wu)
    _agreement(cases)


@pytest.mark.slow
def test_core_agrees_with_reference_thousands():
    _agreement(_mixed_cases(6, 400))


@pytest.mark.parametrize("m", [15, 16, 17, 64, 100, 131])
@pytest.mark.parametrize("ncols", [0, 1, 7, 50])
def test_blocked_triangular_solves_of_the_core_match_scipy(m, ncols):
    """The core's triangular solves with a dense W's factor (blocked with dgemm from TRSM_FROM rows on)
    against scipy's solve_triangular."""
    import scipy.linalg as sla

    from solvers.epa.core import _lower_solve, _upper_solve

    rng = np.random.default_rng(m + ncols)
    M = rng.standard_normal((m, m))
    L = np.linalg.cholesky(M @ M.T + m * np.eye(m))
    X = rng.standard_normal((m, ncols))
    lower, upper = X.copy(), X.copy()
    _lower_solve(L, lower)
    _upper_solve(L, upper)
    np.testing.assert_allclose(lower, sla.solve_triangular(L, X, lower=True), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(upper, sla.solve_triangular(L.T, X, lower=False), rtol=1e-10, atol=1e-12)


def test_memory_layout_of_the_data_does_not_matter():
    """The core passes some products to BLAS through raw pointers: Fortran-ordered H and A_eq must give
    the same result as C-ordered ones (the gradient projection included)."""
    for case in random_cases(7, 50, 25, 2, feasible=False):
        qp = case.problem.to_qp(case.v, form="equality")
        fortran = QP(np.asfortranarray(qp.H), qp.g, A_eq=np.asfortranarray(qp.A_eq), b_eq=qp.b_eq, lb=qp.lb, ub=qp.ub)
        a, b = solve_qp(qp, solver="epa"), solve_qp(fortran, solver="epa")
        assert a.info["gp_iterations"] > 0
        np.testing.assert_allclose(b.x, a.x, atol=1e-12)


def test_fallback_to_reference_gives_the_same_result():
    prob, v_fea, _ = thesis_example_664()
    args = (prob.W, 1.0, np.zeros(5), prob.B, v_fea, prob.umin, prob.umax, np.zeros((0, 5)), np.zeros(0), prob.B, v_fea)
    fast = EPAEngine(5, 3, 0, EPAOptions()).solve(*args)
    slow = EPAEngine(5, 3, 0, EPAOptions(), use_core=False).solve(*args)
    np.testing.assert_allclose(fast.u, slow.u, atol=1e-10)
    assert fast.exterior_iterations == slow.exterior_iterations


def test_qp_backend_and_session_without_the_compiled_core(monkeypatch):
    """When the core cannot be loaded, the QP backend's one-shot path and a session (whose fast path
    needs the core) run the reference and give the core's results."""
    import solvers.epa.engine as engine_module
    from solvers.epa.backend import EPABackend, EPASession

    case = next(iter(random_cases(2, 10, 5, 1, feasible=True)))
    qp = case.problem.to_qp(case.v, form="equality")
    with_core = [solve_qp(qp, solver="epa"), solve_qp(qp.replace(b_eq=2 * qp.b_eq), solver="epa")]
    monkeypatch.setattr(engine_module, "_CORE", None)
    monkeypatch.setattr(engine_module, "_CORE_ERROR", "disabled by the test")
    backend, session = EPABackend(), EPASession(qp, hot_start=False)
    assert session.engine.core is None
    one_shot = backend.solve(qp)
    first = session.solve()
    session.update(qp.replace(b_eq=2 * qp.b_eq), frozenset({"b_eq"}))
    second = session.solve()
    for a, b in ((one_shot, with_core[0]), (first, with_core[0]), (second, with_core[1])):
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        assert a.status == b.status


# --- hot start ---------------------------------------------------------------------------------------------


def test_hot_start_keeps_the_solution_and_saves_iterations_on_the_666_loop():
    ex = closed_loop_example_666()
    prob = ex.allocation_problem()
    hot, cold = make_allocator("epa", prob, hot_start=True), make_allocator("epa", prob, hot_start=False)
    rng = np.random.default_rng(1)
    v = ex.Bv @ (0.5 * ex.B @ rng.uniform(-ex.umax, ex.umax))
    v = np.linalg.solve(ex.Bv, ex.Bv @ (ex.B @ np.clip(rng.uniform(-1, 1, 5) * ex.umax, -ex.umax, ex.umax)))
    hot_its = cold_its = 0
    for step in range(40):
        v_step = v * (1 + 0.01 * np.sin(0.3 * step))
        a, b = hot(v_step), cold(v_step)
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        hot_its += a.iterations
        cold_its += b.iterations
    assert hot_its <= cold_its


def test_hot_start_along_the_666_closed_loop_equals_cold_solves():
    """The loop of (6.66) with cold EPA; a hot-started allocator fed the same v sequence must agree:
    exactly (1e-7) where v is attainable; where it is not, hot and cold approach x* from different
    alpha and stop by the progress criterion (options.progress_tol): they agree to the 0.01 % of
    6.5.1 in d(u, v) and to 1e-2 in u (|u| <= 14 here; measured 3.5e-3 between them and up to 6.6e-3
    from the fully converged u of progress_tol = 1e-12: the price of the thesis' iteration counts)."""
    from studies.epa_hotstart import run_task

    ex = closed_loop_example_666()
    prob = ex.allocation_problem()
    cold = run_task({"id": "epa", "method": "epa", "duration": 0.4, "dt": 0.002})
    hot = make_allocator("epa", prob, hot_start=True)
    hot_its, infeasible_steps = 0, 0
    for x, u in zip(cold["x"], cold["u"]):
        v = -ex.K @ np.array(x)
        res = hot(v)
        if res.status == "infeasible":
            infeasible_steps += 1
            np.testing.assert_allclose(res.u, u, atol=1e-2)
            assert abs(prob.virtual_error(res.u, v) - prob.virtual_error(u, v)) <= REL * prob.virtual_error(u, v)
        else:
            np.testing.assert_allclose(res.u, u, atol=1e-7)
        hot_its += res.iterations
    assert 0 < infeasible_steps < len(cold["u"])
    assert hot_its < 0.7 * sum(cold["iterations"])


def _hot_against_cold(seed: int, feasible: bool, scale: float):
    rng = np.random.default_rng(seed)
    prob, v = __import__("problems.ca_sets", fromlist=["x"]).random_allocation_problem(
        rng, 8, 3, feasible=feasible, wu="dense", wv="diagonal")
    alloc = make_allocator("epa", prob, hot_start=True, infeasible="gradient_projection")
    first = alloc(v)
    for v_step in (v, scale * v):
        hot = alloc(v_step)
        cold = allocate(prob, v_step, method="epa", infeasible="gradient_projection")
        for res in (hot, cold):
            assert np.all(res.u >= prob.umin) and np.all(res.u <= prob.umax)
            if res.status == "solved":
                np.testing.assert_allclose(prob.B @ res.u, v_step, atol=1e-8 * (1 + np.abs(v_step).max()))
        assert hot.status == cold.status
        np.testing.assert_allclose(hot.u, cold.u, atol=1e-6 * (1 + np.abs(cold.u).max()))
    assert first.status in ("solved", "infeasible")


# derandomized: CI runs the same examples every time (a fresh random draw found the case below once)
@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), feasible=st.booleans(), scale=st.floats(0.05, 1.5))
def test_properties_box_equality_and_hot_start(seed, feasible, scale):
    _hot_against_cold(seed, feasible, scale)


def test_hot_start_resolve_reaches_the_cold_solution_on_a_flat_case():
    """The hot-start re-solve of the same v whose exterior path stopped 'solved' 2e-4 from the optimum in u
    (the gradient test met at a small hot-start alpha): the optimality certificate of step 5 moves it to
    the optimum (1 of 6000 random cases of this set)."""
    _hot_against_cold(2662, True, 1.0)


def test_allocator_accepts_changing_b_and_bounds():
    prob, v_fea, _ = thesis_example_664()
    alloc = make_allocator("epa", prob)
    alloc(v_fea)
    B2 = prob.B * 1.1
    res = alloc(v_fea, B=B2, umin=prob.umin * 0.9)
    ref = allocate(AllocationProblem(B2, prob.umin * 0.9, prob.umax), v_fea, method="epa")
    np.testing.assert_allclose(res.u, ref.u, atol=1e-8)
    assert np.all(res.u >= prob.umin * 0.9 - 1e-15)
    cold = make_allocator("epa", AllocationProblem(B2, prob.umin * 0.9, prob.umax), hot_start=False)
    cold(v_fea)
    for umax in (prob.umax * 0.5, prob.umax * 0.3):  # bounds alone: the direct core path, with the new box
        res = cold(v_fea, umax=umax)
        ref = allocate(AllocationProblem(B2, prob.umin * 0.9, umax), v_fea, method="epa")
        np.testing.assert_allclose(res.u, ref.u, atol=1e-7)
        assert np.all(res.u <= umax + 1e-15) and res.status == ref.status


def test_qp_session_hot_start_matches_fresh_solves():
    cases = list(random_cases(3, 10, 5, 5, feasible=True, wu="dense"))
    prob = cases[0].problem
    session = QPSolver("epa", prob.to_qp(cases[0].v, form="equality"))
    for case in cases[:1]:
        for s in (1.0, 0.9, 1.05):
            qp = prob.to_qp(s * case.v, form="equality")
            session.update(b_eq=qp.b_eq)
            a, b = session.solve(), solve_qp(qp, solver="epa")
            assert a.status == b.status
            np.testing.assert_allclose(a.x, b.x, atol=1e-8)
            assert set(a.info) >= {"exterior_iterations", "gp_iterations", "alpha"}


@pytest.mark.parametrize("m, k", [(10, 5), (50, 25)])
def test_session_forms_the_deferred_nullspace_when_the_iterations_first_need_it(m, k):
    """The core forms N (6.38) and A_in N only when u0 is infeasible. A session whose first solves end
    at u0 (no N formed) and whose later ones iterate, with A_in replaced in between, must give the fresh
    solves exactly (cold sessions: the same iterates), on both QR paths (loops at m = 10, LAPACK at 50)."""
    rng = np.random.default_rng(11)
    p = 3
    M, A_eq = rng.standard_normal((m, m)), rng.standard_normal((k, m))
    x0 = rng.uniform(-0.05, 0.05, m)  # u0 of b_eq = A_eq x0 is well inside the box for the first solve
    qp = QP(M @ M.T + m * np.eye(m), np.zeros(m), A_eq=A_eq, b_eq=A_eq @ x0, A_in=rng.standard_normal((p, m)),
            b_in=np.full(p, 10.0), lb=-np.ones(m), ub=np.ones(m))
    session = QPSolver("epa", qp, hot_start=False)
    iterating = 0
    for step, scale in enumerate((1.0, 2.0, 40.0, 1.0, 60.0, 80.0)):
        if step == 3:  # new A_in while N is current; the next solves are feasible at u0 or iterate
            qp = qp.replace(A_in=rng.standard_normal((p, m)), b_in=np.full(p, 0.5))
            session.update(A_in=qp.A_in, b_in=qp.b_in)
        qp = qp.replace(b_eq=scale * (A_eq @ x0))
        session.update(b_eq=qp.b_eq)
        a, b = session.solve(), solve_qp(qp, solver="epa")
        assert a.status == b.status
        assert a.info["exterior_iterations"] == b.info["exterior_iterations"]
        iterating += a.info["exterior_iterations"] > 0
        np.testing.assert_allclose(a.x, b.x, atol=1e-12)  # S = 2 A'VA carried across calls: rounding only
    assert 0 < iterating < 6  # both kinds of solve occurred


def test_session_with_the_lazy_nullspace_matches_fresh_solves():
    """Without A_in (m >= LAZY_FROM) a session keeps the rows of N it formed, or N whole once a long path
    formed it, across calls; both must give what fresh solves give, whichever order the calls come in
    (feasible u0, few violated bounds, many, then few again)."""
    case = next(iter(random_cases(3, 50, 25, 1, feasible=False)))
    qp = case.problem.to_qp(case.v, form="equality")
    session = QPSolver("epa", qp, hot_start=False)
    kinds = set()
    for scale in (0.01, 0.3, 1.0, 0.3, 0.6, 1.0, 0.01, 0.4):
        qp = qp.replace(b_eq=scale * case.v)
        session.update(b_eq=qp.b_eq)
        a, b = session.solve(), solve_qp(qp, solver="epa")
        assert (a.status, a.info["exterior_iterations"]) == (b.status, b.info["exterior_iterations"])
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        kinds.add((a.info["exterior_iterations"] > 0, a.status))
    assert len(kinds) >= 3  # u0 feasible, iterating to a feasible end, and unattainable all occurred


@pytest.mark.parametrize("m, k", [(12, 4), (30, 10)])
def test_session_fast_path_sees_every_vector_update(m, k):
    """After the first solve a session calls the core directly (from SESSION_U0_FROM variables on with u0
    from the kept M and c_u parts); updates of g, b_eq, lb, ub and b_in (no refactorisation) must reach
    it: each solve equals a fresh one, and ``info`` (built lazily there) holds the same counts."""
    rng = np.random.default_rng(4)
    p = 2
    M, A_eq, A_in = rng.standard_normal((m, m)), rng.standard_normal((k, m)), rng.standard_normal((p, m))
    qp = QP(M @ M.T + m * np.eye(m), rng.standard_normal(m), A_eq=A_eq, b_eq=rng.standard_normal(k), A_in=A_in,
            b_in=np.ones(p), lb=-np.ones(m), ub=np.ones(m))
    session = QPSolver("epa", qp, hot_start=False)
    session.solve()
    for field, value in [("g", 3 * rng.standard_normal(m)), ("b_eq", 2 * rng.standard_normal(k)),
                         ("lb", -0.3 * np.ones(m)), ("ub", 0.4 * np.ones(m)), ("b_in", np.full(p, 0.1)),
                         ("g", rng.standard_normal(m))]:
        qp = qp.replace(**{field: value})
        session.update(**{field: value})
        a, b = session.solve(), solve_qp(qp, solver="epa")
        np.testing.assert_allclose(a.x, b.x, atol=1e-12, err_msg=field)
        assert (a.status, a.iterations) == (b.status, b.iterations), field
        alpha_a, alpha_b = a.info.pop("alpha"), b.info.pop("alpha")  # u0 by another formula: rounding
        assert a.info == b.info and alpha_a == pytest.approx(alpha_b, rel=1e-8), field


@pytest.mark.parametrize("fields", [("H",), ("A_eq",), ("A_in",), ("H", "g"), ("A_eq", "b_eq", "lb")])
def test_qp_session_structural_updates_refactorise(fields):
    """A session update of H, A_eq or A_in (alone, with vectors, or spread over two update calls before
    one solve) gives the fresh solve of the new problem: the factorisations are redone."""
    rng = np.random.default_rng(7)
    n, k, p = 8, 3, 4

    def random_qp():  # x0 is feasible, with the inequalities nearly active there
        M, A_eq, A_in = rng.standard_normal((n, n)), rng.standard_normal((k, n)), rng.standard_normal((p, n))
        x0 = rng.uniform(-0.3, 0.3, n)
        return QP(M @ M.T + n * np.eye(n), 10 * rng.standard_normal(n), A_eq=A_eq, b_eq=A_eq @ x0, A_in=A_in,
                  b_in=A_in @ x0 + rng.uniform(0.0, 0.05, p), lb=-np.ones(n), ub=np.ones(n))

    first, second = random_qp(), random_qp()
    session = QPSolver("epa", first)
    session.solve()
    structural = [f for f in fields if f in ("H", "A_eq", "A_in")]
    vectors = [f for f in fields if f not in structural]
    session.update(**{f: getattr(second, f) for f in structural})
    if vectors:
        session.update(**{f: getattr(second, f) for f in vectors})
    target = first.replace(**{f: getattr(second, f) for f in fields})
    a, b = session.solve(), solve_qp(target, solver="epa")
    assert a.status == b.status == "solved"
    np.testing.assert_allclose(a.x, b.x, atol=1e-8)
    np.testing.assert_allclose(a.x, clarabel(target), atol=1e-6)


def test_backend_declares_its_capabilities():
    from solvers.epa.backend import EPABackend

    backend = EPABackend()
    assert backend.name == "epa" and backend.available() == (True, "")
    caps = backend.capabilities
    assert caps.hot_start and caps.data_update and caps.general_inequalities and not caps.sparse
    qp = QP(2 * np.eye(2), [-2.0, -2.0], A_eq=[[1.0, 1.0]], b_eq=[3.0], lb=[0, 0], ub=[1, 1])
    sol = backend.solve(qp)
    assert sol.status == "infeasible" and np.all(sol.x <= 1) and np.all(sol.x >= 0)


def test_no_equalities_and_no_constraints():
    qp = QP(np.diag([2.0, 4.0]), [-2.0, 4.0])
    np.testing.assert_allclose(solve_qp(qp, solver="epa").x, [1.0, -1.0])
    qp = QP(np.diag([2.0, 4.0]), [-2.0, 4.0], lb=[0, 0], ub=[2, 2])
    np.testing.assert_allclose(solve_qp(qp, solver="epa").x, [1.0, 0.0], atol=1e-9)


# --- bad input and limits ------------------------------------------------------------------------------------


def test_not_positive_definite_h_is_a_clear_error():
    qp = QP(np.diag([1.0, 0.0]), [0.0, 1.0], lb=[-1, -1], ub=[1, 1])
    with pytest.raises(NotConvexError, match="positive definite"):
        solve_qp(qp, solver="epa")
    A = np.random.default_rng(0).standard_normal((59, 60))  # PSD of rank 59: Cholesky may pass by rounding
    qp = QP(A.T @ A, np.ones(60), lb=-np.ones(60), ub=np.ones(60))
    with pytest.raises(NotConvexError, match="positive definite"):
        solve_qp(qp, solver="epa")
    with pytest.raises(NotConvexError, match="positive definite"):
        solve_reference(qp.H / 2, qp.g, qp.A_eq, qp.b_eq, qp.lb, qp.ub)


def test_rank_deficient_b_is_a_clear_error():
    B = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0]])
    with pytest.raises(RankError, match="full row rank"):
        allocate(AllocationProblem(B, -np.ones(3), np.ones(3)), [1.0, 2.0], method="epa")


@pytest.mark.parametrize("v, error", [([np.nan, 1.0, 1.0], NonFiniteError), ([1.0, np.inf, 1.0], NonFiniteError),
                                      ([1.0, 2.0], DimensionError)])
def test_bad_v(v, error):
    prob, _, _ = thesis_example_664()
    with pytest.raises(error, match="v"):
        allocate(prob, v, method="epa")


def test_bad_bounds_and_options():
    prob, v, _ = thesis_example_664()
    alloc = make_allocator("epa", prob)
    with pytest.raises(BoundsError, match="umin"):
        alloc(v, umin=prob.umax + 1)
    with pytest.raises(UnknownOptionError, match="bogus"):
        allocate(prob, v, method="epa", bogus=1)
    with pytest.raises(ValueError, match="infeasible"):
        allocate(prob, v, method="epa", infeasible="clip")
    with pytest.raises(ValueError, match="max_iter"):
        allocate(prob, v, method="epa", max_iter=0)


def test_iteration_limit_gives_max_iter_and_u_in_the_box():
    prob, v_fea, v_inf = thesis_example_664(Wv=np.diag([100.0, 3.0, 52.0]))
    for v in (v_fea, v_inf):
        res = allocate(prob, v, method="epa", max_iter=1, infeasible="gradient_projection")
        # a certified unattainable v is "infeasible" first; EPA's own "max_iter" is kept in info
        assert res.info.get("method_status", res.status) == "max_iter"
        assert res.status in ("max_iter", "infeasible")
        assert np.all(res.u >= prob.umin) and np.all(res.u <= prob.umax)
    res = allocate(prob, v_inf, method="epa", gp_max_iter=1, infeasible="gradient_projection")
    assert res.info.get("method_status", res.status) == "max_iter"
    assert np.all(res.u >= prob.umin) and np.all(res.u <= prob.umax)


def test_one_shot_allocations_sharing_an_engine_equal_fresh_allocators():
    """allocate(method="epa") reuses one cold engine per shape: interleaved problems of the same shape
    (feasible and not, other Wv) must give exactly what an allocator of their own gives."""
    from solvers.epa.allocator import EPAAllocator

    cases = [*random_cases(21, 10, 5, 3), *random_cases(21, 10, 5, 3, feasible=False, wv="dense")]
    cases = [cases[i] for i in (0, 3, 1, 4, 2, 5)]
    for case in cases + cases[::-1]:
        shared = allocate(case.problem, case.v, method="epa")
        fresh = EPAAllocator(case.problem, hot_start=False)(case.v)
        assert shared.status == fresh.status and shared.iterations == fresh.iterations
        assert np.array_equal(shared.u, fresh.u)
    assert EPAOptions.build() is EPAOptions.build()


def test_accurate_default_and_thesis_preset_on_unattainable_v():
    """The default stops where u is accurate (the (6.3) optimum of the projection to 1e-6 relative,
    against the thesis preset's coarser stop); the preset reproduces the thesis' 11 iterations on (6.64)."""
    prob, _, v_inf = thesis_example_664()
    accurate = allocate(prob, v_inf, method="epa")
    thesis = allocate(prob, v_inf, method="epa", preset="thesis")
    tight = allocate(prob, v_inf, method="epa", progress_tol=1e-13)
    assert abs(thesis.info["exterior_iterations"] - THESIS_664["inf"][0]) <= 1
    assert accurate.info["exterior_iterations"] > thesis.info["exterior_iterations"]
    scale = max(1.0, np.abs(tight.u).max())
    assert np.abs(accurate.u - tight.u).max() <= 1e-6 * scale < np.abs(thesis.u - tight.u).max()
    with pytest.raises(ValueError, match="preset"):
        allocate(prob, v_inf, method="epa", preset="fast")
