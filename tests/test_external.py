"""Every external QP adapter against an independent high-accuracy reference.

The reference is cvxpy + Clarabel at 1e-10 tolerances, modelled here directly in cvxpy (not through
solvers/external.py), so an adapter's conversion bug cannot hide in the reference.
"""

import cvxpy as cp
import numpy as np
import pytest
from references import clarabel_solve

from problems.ca_sets import random_allocation_problem, random_cases
from solvers import external
from workbench.errors import DimensionError, SolverUnavailableError, UnknownOptionError
from workbench.qp import QP, Capabilities, QPSolver, ResolveSession, Status, get_backend, solve_qp

SOLVERS = ["osqp", "piqp", "qpoases", "daqp", "proxqp", "quadprog", "clarabel", "cvxpy"]
TOL = 1e-6

#: The declared capabilities, asserted (and checked in behaviour by the tests below).
EXPECTED_CAPABILITIES = {
    "osqp": dict(sparse=True, warm_start=True, hot_start=True, data_update=True, infeasibility_detection=True),
    "piqp": dict(sparse=False, warm_start=False, hot_start=False, data_update=True, infeasibility_detection=True),
    "qpoases": dict(sparse=False, warm_start=False, hot_start=True, data_update=True, infeasibility_detection=True),
    "daqp": dict(sparse=False, warm_start=True, hot_start=True, data_update=True, infeasibility_detection=True),
    "proxqp": dict(sparse=False, warm_start=True, hot_start=False, data_update=True, infeasibility_detection=True),
    "quadprog": dict(sparse=False, warm_start=False, hot_start=False, data_update=False,
                     infeasibility_detection=True),
    "clarabel": dict(sparse=True, warm_start=False, hot_start=False, data_update=True,
                     infeasibility_detection=True),
    "cvxpy": dict(sparse=True, warm_start=False, hot_start=False, data_update=False, infeasibility_detection=True),
}


def reference(qp: QP) -> tuple[np.ndarray, float]:
    """(x*, objective) by cvxpy + Clarabel with tight tolerances."""
    status, x, objective = clarabel_solve(qp, gap=1e-12, feas=1e-11)
    assert status == "optimal"
    return x, objective

def random_qp(rng, n, n_eq, n_in, *, infinite=False) -> QP:
    """A feasible, well-conditioned, strictly convex QP whose solution has active constraints:
    H = M M'/n + I (cond <= ~5), constraints through a point x0 strictly inside the box, slack >= 0
    (some zero: active at x0), and a large g that pushes the minimiser onto the boundary."""
    M = rng.standard_normal((n, n))
    H = M @ M.T / n + np.eye(n)
    x0 = rng.uniform(-0.5, 0.5, n)
    A_eq = rng.standard_normal((n_eq, n))
    A_in = rng.standard_normal((n_in, n))
    slack = np.where(rng.random(n_in) < 0.3, 0.0, rng.uniform(0.0, 1.0, n_in))
    b_in = A_in @ x0 + slack
    lb, ub = -np.ones(n), np.ones(n)
    if infinite:  # some absent bounds and inequality rows
        lb[rng.random(n) < 0.3] = -np.inf
        ub[rng.random(n) < 0.3] = np.inf
        b_in[rng.random(n_in) < 0.3] = np.inf
    g = 3.0 * rng.standard_normal(n)
    return QP(H, g, A_eq, A_eq @ x0, A_in, b_in, lb, ub)


def assert_agrees(sol, x_ref, f_ref, tol=TOL):
    assert sol.status is Status.SOLVED, sol
    scale = max(1.0, float(np.abs(x_ref).max()))
    assert np.abs(sol.x - x_ref).max() <= tol * scale
    assert abs(sol.objective - f_ref) <= tol * max(1.0, abs(f_ref))
    assert sol.primal_residual <= tol * scale


CASES = [(5, 1, 3, False), (12, 3, 8, True), (40, 10, 30, False), (80, 0, 60, True), (150, 20, 100, False),
         (30, 0, 0, False), (25, 5, 0, True)]


@pytest.fixture(scope="module")
def random_problems():
    rng = np.random.default_rng(7)
    problems = [random_qp(rng, *case[:3], infinite=case[3]) for case in CASES]
    return [(qp, *reference(qp)) for qp in problems]


@pytest.mark.parametrize("solver", SOLVERS)
def test_random_strictly_convex_qps_match_the_reference(solver, random_problems):
    for qp, x_ref, f_ref in random_problems:
        sol = solve_qp(qp, solver=solver)
        assert sol.solver == solver
        assert_agrees(sol, x_ref, f_ref)
        assert sol.iterations >= 0 or solver == "cvxpy"
        assert sol.solve_time > 0.0 and sol.setup_time >= 0.0


@pytest.fixture(scope="module")
def allocation_problems():
    """(6.1) and (6.2) of random allocation problems. gamma = 10 keeps (6.1) well-conditioned
    (cond(H) ~ 1e2); at QCAT's gamma = 1e6 cond(H) ~ 1e7 and first-order solvers (OSQP) miss 1e-6."""
    out = []
    for i, (m, k, wu, wv, up) in enumerate([(10, 5, "identity", "identity", "zero"), (20, 8, "dense", "diagonal",
                                                                                       "random"),
                                            (30, 15, "diagonal", "dense", "zero")]):
        rng = np.random.default_rng(100 + i)
        prob, v = random_allocation_problem(rng, m, k, wu=wu, wv=wv, up=up, gamma=10.0)
        for form in ("wls", "equality"):
            qp = prob.to_qp(v, form=form)
            out.append((form, qp, *reference(qp)))
    return out


@pytest.mark.parametrize("solver", SOLVERS)
def test_allocation_forms_6_1_and_6_2_match_the_reference(solver, allocation_problems):
    for form, qp, x_ref, f_ref in allocation_problems:
        sol = solve_qp(qp, solver=solver)
        assert_agrees(sol, x_ref, f_ref), form


def infeasible_qps():
    rng = np.random.default_rng(3)
    prob, v = random_allocation_problem(rng, 10, 5, feasible=False)
    n = 6
    A = np.vstack([np.ones(n), -np.ones(n)])
    return [
        prob.to_qp(v, form="equality"),  # (6.2) with v outside the attainable set
        QP(np.eye(n), np.zeros(n), A_in=A, b_in=[-1.0, -1.0]),  # sum x <= -1 and sum x >= 1
        QP(np.eye(n), np.zeros(n), A_eq=A[:1], b_eq=[10.0], lb=-np.ones(n), ub=np.ones(n)),
    ]


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_problems_report_infeasible_without_raising(solver):
    assert get_backend(solver).capabilities.infeasibility_detection
    for qp in infeasible_qps():
        sol = solve_qp(qp, solver=solver)
        assert sol.status is Status.INFEASIBLE, (solver, qp, sol)


@pytest.mark.parametrize("solver", SOLVERS)
def test_capabilities_are_declared_as_data(solver):
    backend = get_backend(solver)
    assert backend.name == solver
    assert isinstance(backend.capabilities, Capabilities)
    assert backend.capabilities == Capabilities(dense=True, general_inequalities=True,
                                                **EXPECTED_CAPABILITIES[solver])
    session = backend.session(random_qp(np.random.default_rng(0), 4, 1, 1))
    # data_update <=> the session drives the solver's own update path; the others re-solve from
    # scratch, through ResolveSession or (quadprog: no solver state to keep) a session that keeps
    # only the solver's input arrays built
    resolves = isinstance(session, ResolveSession) or type(session).__name__ == "QuadprogSession"
    assert resolves != backend.capabilities.data_update
    assert backend.available() == (True, "")
    assert backend.version()


FIELD_CHANGES = ["g", "H", "b_eq", "A_eq", "b_in", "A_in", "lb", "ub"]


def _changed(qp: QP, field: str, rng) -> np.ndarray:
    value = getattr(qp, field)
    if field == "H":
        M = rng.standard_normal(value.shape)
        return value + 0.1 * (M @ M.T) / qp.n
    if field == "lb":
        return value - rng.uniform(0.0, 0.2, value.shape)
    if field == "ub":
        return value - rng.uniform(0.0, 0.2, value.shape)  # stays above lb = -1
    if field in ("b_eq", "A_eq", "A_in"):
        return value + 0.05 * rng.standard_normal(value.shape)
    return value + rng.uniform(0.0, 0.3, value.shape) if field == "b_in" else value + rng.standard_normal(value.shape)


@pytest.mark.parametrize("solver", SOLVERS)
def test_session_updates_of_every_field_match_a_fresh_reference(solver):
    rng = np.random.default_rng(11)
    qp = random_qp(rng, 15, 3, 10)
    session = QPSolver(solver, qp)
    assert session.setup_time > 0.0
    assert_agrees(session.solve(), *reference(qp))
    for field in FIELD_CHANGES + [("g", "b_eq", "ub")]:
        fields = field if isinstance(field, tuple) else (field,)
        changes = {f: _changed(session.qp, f, rng) for f in fields}
        session.update(**changes)
        try:
            assert_agrees(session.solve(), *reference(session.qp))
        except AssertionError as exc:
            raise AssertionError(f"{solver} after update of {fields}") from exc


@pytest.mark.parametrize("solver", SOLVERS)
def test_session_updates_that_change_the_sparsity_pattern(solver):
    """A diagonal H and a sparse A become dense (sparse solvers must rebuild, not mis-update)."""
    rng = np.random.default_rng(12)
    n = 10
    A_in = np.where(rng.random((4, n)) < 0.5, rng.standard_normal((4, n)), 0.0)
    qp = QP(np.diag(rng.uniform(1.0, 2.0, n)), 3.0 * rng.standard_normal(n), A_eq=np.eye(1, n), b_eq=[0.1],
            A_in=A_in, b_in=np.full(4, 0.5), lb=-np.ones(n), ub=np.ones(n))
    session = QPSolver(solver, qp)
    assert_agrees(session.solve(), *reference(qp))
    M = rng.standard_normal((n, n))
    session.update(H=qp.H + M @ M.T / n, A_in=A_in + 0.3 * rng.standard_normal((4, n)),
                   A_eq=np.ones((1, n)) / n)
    assert_agrees(session.solve(), *reference(session.qp))


@pytest.mark.parametrize("solver", [s for s in SOLVERS if EXPECTED_CAPABILITIES[s]["warm_start"]
                                    or EXPECTED_CAPABILITIES[s]["hot_start"]])
def test_warm_started_session_needs_no_more_iterations_than_a_cold_solve(solver):
    for seed in range(3):
        rng = np.random.default_rng(seed)
        qp = random_qp(rng, 30, 4, 20)
        session = QPSolver(solver, qp)
        session.solve()
        g = qp.g + 1e-3 * rng.standard_normal(qp.n)
        session.update(g=g)
        warm = session.solve()
        cold = solve_qp(qp.replace(g=g), solver=solver)
        assert warm.status is Status.SOLVED and cold.status is Status.SOLVED
        assert warm.iterations <= cold.iterations, (seed, warm.iterations, cold.iterations)
        assert np.abs(warm.x - cold.x).max() <= TOL


@pytest.mark.parametrize("solver", [s for s in SOLVERS if EXPECTED_CAPABILITIES[s]["warm_start"]])
def test_one_shot_warm_start_from_the_solution_is_accepted(solver):
    qp = random_qp(np.random.default_rng(5), 20, 2, 10)
    x_ref, f_ref = reference(qp)
    assert_agrees(solve_qp(qp, solver=solver, warm_start=x_ref), x_ref, f_ref)


#: An option that stops the solver early, to show options pass through and MAX_ITER is mapped.
ITERATION_LIMITS = {"osqp": {"max_iter": 1, "polishing": False}, "piqp": {"max_iter": 1},
                    "qpoases": {"nWSR": 1}, "daqp": {"iter_limit": 1}, "proxqp": {"max_iter": 1},
                    "clarabel": {"max_iter": 1}, "cvxpy": {"max_iter": 1, "polishing": False}}


@pytest.mark.parametrize("solver", sorted(ITERATION_LIMITS))
@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")  # cvxpy warns besides the status
def test_options_pass_through_and_iteration_limit_maps_to_max_iter(solver):
    qp = random_qp(np.random.default_rng(2), 40, 5, 30)
    sol = solve_qp(qp, solver=solver, **ITERATION_LIMITS[solver])
    assert sol.status is Status.MAX_ITER, sol


@pytest.mark.parametrize("solver", SOLVERS)
def test_unknown_option_is_a_type_error_naming_it(solver):
    qp = random_qp(np.random.default_rng(0), 4, 1, 1)
    with pytest.raises(TypeError, match="no_such_option"):
        solve_qp(qp, solver=solver, no_such_option=1)
    with pytest.raises(UnknownOptionError, match="no_such_option"):
        QPSolver(solver, qp, no_such_option=1).solve()


def test_cvxpy_variants_name_any_installed_solver():
    qp = random_qp(np.random.default_rng(4), 10, 2, 5)
    x_ref, f_ref = reference(qp)
    for name in ("CLARABEL", "PIQP", "DAQP"):
        sol = solve_qp(qp, solver=f"cvxpy:{name}")
        assert sol.solver == f"cvxpy:{name}"
        assert_agrees(sol, x_ref, f_ref)
    assert get_backend("cvxpy").solver_name in cp.installed_solvers()
    with pytest.raises(SolverUnavailableError, match="NOSUCH"):
        get_backend("cvxpy:nosuch")


def test_quadprog_reports_a_semidefinite_hessian_as_numerical_error():
    qp = QP(np.diag([1.0, 0.0]), np.array([0.0, 1.0]), lb=-np.ones(2), ub=np.ones(2))
    assert solve_qp(qp, solver="quadprog").status is Status.NUMERICAL_ERROR


@pytest.mark.parametrize("solver", ["osqp", "piqp", "qpoases", "daqp", "proxqp", "clarabel"])
def test_semidefinite_hessian_is_solved_by_solvers_that_allow_it(solver):
    qp = QP(np.diag([1.0, 0.0]), np.array([-3.0, 1.0]), lb=-np.ones(2), ub=np.ones(2))
    options = {"enableRegularisation": True} if solver == "qpoases" else {}
    sol = solve_qp(qp, solver=solver, **options)
    assert sol.status is Status.SOLVED
    assert np.allclose(sol.x, [1.0, -1.0], atol=TOL)


def test_qpoases_banner_is_not_printed(capfd):
    qp = random_qp(np.random.default_rng(0), 6, 1, 2)
    session = QPSolver("qpoases", qp)
    session.solve()
    session.update(g=-qp.g)
    session.solve()
    solve_qp(qp, solver="qpoases")
    assert "qpOASES" not in capfd.readouterr().out


def test_session_rejects_shape_changes():
    qp = random_qp(np.random.default_rng(0), 5, 1, 2)
    session = QPSolver("daqp", qp)
    with pytest.raises(DimensionError, match="g"):
        session.update(g=np.zeros(6))
    with pytest.raises(TypeError, match="bogus"):
        session.update(bogus=1.0)


def test_backends_are_the_registered_entry_points():
    for solver, cls in [("osqp", external.OSQPBackend), ("piqp", external.PIQPBackend),
                        ("qpoases", external.QPOASESBackend), ("daqp", external.DAQPBackend),
                        ("proxqp", external.ProxQPBackend), ("quadprog", external.QuadprogBackend),
                        ("clarabel", external.ClarabelBackend), ("cvxpy", external.CvxpyBackend)]:
        assert type(get_backend(solver)) is cls


def test_qcat_weighted_least_squares_6_1_is_solved_by_every_backend():
    """(6.1) at QCAT's gamma = 1e6 (cond(H) ~ 1e7): every backend ends "solved" with its defaults
    (none runs into its iteration limit); DAQP, qpOASES (active set) and proxqp agree with quadprog
    to 1e-6.
    Measured, not asserted: OSQP (and cvxpy's default, OSQP) is off by up to ~0.3 and PIQP /
    Clarabel by ~1e-4 there; compare first-order and interior-point solvers on (6.2) instead."""
    for case in random_cases(1, 10, 5, 3):
        qp = case.problem.to_qp(case.v, form="wls")
        x_ref = solve_qp(qp, solver="quadprog").x
        for solver in SOLVERS:
            sol = solve_qp(qp, solver=solver)
            assert sol.status is Status.SOLVED, (solver, sol)
            if solver in ("daqp", "qpoases", "proxqp"):
                assert np.abs(sol.x - x_ref).max() <= TOL, solver
