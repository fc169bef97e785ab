"""The QP presolve (workbench.presolve) and its use by solve_qp / QPSolver, against Clarabel through
cvxpy on the original (unreduced) problem; proxqp's time limit and its warm-started sessions."""

import numpy as np
import pytest
from references import clarabel_solve

from workbench import presolve
from workbench.errors import ArgumentTypeError
from workbench.qp import QP, QPSolver, Status, solve_qp


def _reference(qp: QP) -> tuple[str, np.ndarray | None, float]:
    """(cvxpy status, x, objective) by Clarabel at tight tolerances on the QP as given."""
    status, value, _ = clarabel_solve(qp, gap=1e-11, feas=1e-11)
    return status, value, (np.nan if value is None else qp.objective(value))

def _degenerate(rng, n=8):
    """Duplicate and parallel inequality rows (one active at the optimum), a dependent consistent
    equality row, a fixed variable and a badly scaled diagonal."""
    x0 = rng.uniform(-1, 1, n)
    A = rng.standard_normal((2, n))
    A_eq = np.vstack([A, A[0] - 2 * A[1], A[1]])
    A_in = rng.standard_normal((3, n))
    A_in = np.vstack([A_in, 3 * A_in[0], A_in[1]])
    b_in = A_in @ x0
    b_in[[2, 4]] += 0.5  # rows 0, 3 and 5 active at x0; row 4 (= row 1) the same bound
    lb, ub = x0 - 1, x0 + 1
    lb[3] = ub[3] = x0[3]
    H = np.diag(10.0 ** np.linspace(-3, 3, n))
    g = -H @ (x0 + 2 * rng.standard_normal(n))
    return QP(H, g, A_eq, A_eq @ x0, A_in, b_in, lb, ub)


def test_the_reduction_finds_each_kind(rng):
    qp = _degenerate(rng)
    red = presolve.reduction(qp)
    assert not red.trivial and list(red.fixed) == [3]
    assert red.eq_dropped.size == 2  # A[0] - 2 A[1] and the repeated A[1]
    assert red.in_kept.size == 3  # of rows 0 and 3 (parallel) one, of 1 and 4 (equal) one, row 2
    assert red.d is not None  # the diagonal spreads over 1e6
    assert red.template.n == qp.n - 1 and red.template.n_eq == 2


def test_a_well_posed_qp_is_left_alone(rng):
    n = 6
    qp = QP(np.eye(n), rng.standard_normal(n), rng.standard_normal((2, n)), np.zeros(2),
            rng.standard_normal((3, n)), np.ones(3), -np.ones(n), np.ones(n))
    assert presolve.reduction(qp).trivial
    assert "presolve" not in solve_qp(qp, "quadprog").info


@pytest.mark.parametrize("solver", ["quadprog", "daqp", "clarabel", "osqp", "piqp", "proxqp", "qpoases"])
def test_presolved_solutions_are_the_original_optimum(rng, solver):
    qp = _degenerate(rng)
    status, x_ref, f_ref = _reference(qp)
    assert status == "optimal"
    sol = solve_qp(qp, solver, presolve=True)
    assert sol.status is Status.SOLVED, sol.info
    assert "fixed variable" in sol.info["presolve"]
    assert sol.x.shape == (qp.n,) and sol.x[3] == qp.lb[3]
    assert qp.primal_residual(sol.x) <= 1e-7 * (1 + np.abs(qp.b_in).max())
    assert abs(sol.objective - f_ref) <= 1e-6 * (1 + abs(f_ref))


def test_quadprog_needs_the_presolve_for_parallel_active_rows(rng):
    qp = _degenerate(rng)
    assert solve_qp(qp, "quadprog", presolve=False).status is not Status.SOLVED  # the failure the presolve removes
    assert solve_qp(qp, "quadprog").status is Status.SOLVED  # on by default for quadprog


def test_inconsistent_dependent_equalities_are_infeasible_without_a_backend(rng):
    n = 5
    a = rng.standard_normal((2, n))
    A_eq = np.vstack([a, a[0] + a[1]])
    b_eq = np.array([1.0, 2.0, 3.5])  # the third should be 3
    qp = QP(np.eye(n), np.zeros(n), A_eq, b_eq, lb=-10 * np.ones(n), ub=10 * np.ones(n))
    assert _reference(qp)[0] == "infeasible"
    sol = solve_qp(qp, "quadprog", presolve=True)
    assert sol.status is Status.INFEASIBLE and "inconsistent" in sol.info["presolve"] and sol.x is None
    consistent = qp.replace(b_eq=np.array([1.0, 2.0, 3.0]))  # shares the reduction: only b_eq is new
    assert solve_qp(consistent, "quadprog", presolve=True).status is Status.SOLVED
    assert consistent._rest.reduction is qp._rest.reduction


def test_every_variable_fixed():
    H, g = np.eye(2), np.ones(2)
    point = np.array([0.5, -1.0])
    feasible = QP(H, g, A_in=np.array([[1.0, 1.0]]), b_in=np.array([0.0]), lb=point, ub=point)
    sol = solve_qp(feasible, "daqp", presolve=True)
    assert sol.status is Status.SOLVED and np.array_equal(sol.x, point)
    infeasible = QP(H, g, A_in=np.array([[1.0, 1.0]]), b_in=np.array([-1.0]), lb=point, ub=point)
    sol = solve_qp(infeasible, "daqp", presolve=True)  # the row becomes 0 <= -0.5 once x is substituted
    assert sol.status is Status.INFEASIBLE and "infeasible inequality row" in sol.info["presolve"]


def test_badly_scaled_box_only_qp_is_scaled_and_solved(rng):
    # the box-only QP on which EPA and DAQP once claimed wrong results
    H = np.diag([118409156.76618442, 4.705426855747666])
    g = np.array([-16325525.549543396, -209.72743718464244])
    lb = np.array([-0.017315586082917812, -142.07291668030362])
    ub = np.array([-0.0006729801112368305, 360.7701035482235])
    qp = QP(H, g, lb=lb, ub=ub)
    assert presolve.reduction(qp).d is not None
    x_ref = np.clip(-g / np.diag(H), lb, ub)  # closed form: diagonal H, box only
    for solver in ("daqp", "osqp", "clarabel", "quadprog"):
        sol = solve_qp(qp, solver, presolve=True)
        assert sol.status is Status.SOLVED and np.allclose(sol.x, x_ref, rtol=1e-6, atol=1e-9), solver


def test_warm_start_is_mapped_into_the_reduced_variables(rng):
    qp = _degenerate(rng)
    x = solve_qp(qp, "clarabel", presolve=True).x
    sol = solve_qp(qp, "osqp", presolve=True, warm_start=x)
    assert sol.status is Status.SOLVED and np.allclose(sol.x, x, atol=1e-5)


@pytest.mark.parametrize("solver", ["quadprog", "daqp", "osqp"])
def test_presolved_sessions_follow_updates(rng, solver):
    qp = _degenerate(rng)
    session = QPSolver(solver, qp, presolve=True)
    assert session.solve().status is Status.SOLVED
    for step in range(3):
        g = qp.g + rng.standard_normal(qp.n)
        session.update(g=g)  # the closed loop's update: the same reduction
        lb, ub = session.qp.lb - 0.1 * step, session.qp.ub + 0.1 * step
        lb[3] = ub[3] = session.qp.lb[3] + 0.01 * step  # the fixed variable moves: reduced anew
        session.update(lb=lb, ub=ub)
        sol = session.solve()
        _, _, f_ref = _reference(session.qp)
        assert sol.status is Status.SOLVED and abs(sol.objective - f_ref) <= 1e-6 * (1 + abs(f_ref)), step
        assert sol.x[3] == lb[3]


def test_presolve_argument_is_checked(rng):
    qp = _degenerate(rng)
    with pytest.raises(ArgumentTypeError, match="presolve"):
        solve_qp(qp, "daqp", presolve="yes")
    with pytest.raises(ArgumentTypeError, match="presolve"):
        QPSolver("daqp", qp, presolve=1)


def test_proxqp_stops_at_its_time_limit():
    from problems.qp_corpus import qp_item

    qp = QP(**qp_item(0, 2, max_n=60, truth=False).fields())
    # a tolerance it cannot reach: only the time limit (or max_iter) can end the solve
    sol = solve_qp(qp, "proxqp", presolve=False, eps_abs=1e-300, check_duality_gap=False, max_iter=10**9,
                   time_limit=0.05)
    assert sol.status is Status.MAX_ITER and 0 < sol.iterations < 10**9
    with pytest.raises(ValueError, match="time_limit"):
        solve_qp(qp, "proxqp", time_limit=-1.0)


def test_proxqp_sessions_recover_after_an_infeasible_step():
    from problems.qp_corpus import qp_sequence

    sequence = qp_sequence(0, 1, 6, max_n=60)  # step 1 infeasible; warm starts from it claimed infeasible later
    session = None
    for item in sequence:
        if session is None:
            session = QPSolver("proxqp", QP(**item.fields()))
        else:
            session.update(**{k: v for k, v in item.fields().items() if k in ("g", "b_in", "lb", "ub")})
        sol = session.solve()
        if item.truth["feasible"]:
            assert sol.status is Status.SOLVED, item.id
            assert item.objective(sol.x) <= item.truth["objective"] + 1e-4 * item.truth["objective_scale"]
        else:
            assert sol.status is not Status.SOLVED, item.id


class _RawBackend:
    """A backend whose sessions return "solved" with the x object given (not converted)."""

    name = "raw-x"

    def __init__(self):
        from workbench.qp import Capabilities

        self.capabilities, self.x = Capabilities(), None

    def version(self):
        return "0"

    def available(self):
        return True, ""

    def solve(self, qp, warm_start=None, **options):
        from workbench.qp import Solution

        return Solution(self.x, "solved", 1, solver=self.name, qp=qp)

    def session(self, qp, **options):
        backend = self

        class _Session:
            def update(self, qp, changed):
                pass

            def solve(self):
                return backend.solve(qp)

        return _Session()


@pytest.mark.parametrize("x, passes", [
    (np.array([0.25, 0.25]), True),
    (np.array([[0.25], [0.25]]), False),  # 2-D: not a solution vector
    (np.array([0.25, 9.0, 0.25, 9.0])[::2], True),  # strided view of a feasible x
    (np.array([0.25, 0.25], dtype=np.float32), True),
    (np.array([0, 1]), False),  # integers, infeasible for b_eq = 0.5
    ([0.25, 0.25], True),
    (np.array([0.25]), False),  # wrong length
])
def test_the_closed_loop_check_takes_any_x_a_backend_returns(x, passes):
    """QPSolver.solve calls the compiled check without numba's type checks: every x that is not a
    1-D float64 ndarray must take the general path (and none may crash the process)."""
    from workbench.qp import register_solver

    backend = _RawBackend()
    register_solver("raw-x", backend, replace=True)
    qp = QP(np.eye(2), np.array([-1.0, 1.0]), A_eq=np.array([[1.0, 1.0]]), b_eq=np.array([0.5]),
            lb=-np.ones(2), ub=np.ones(2))
    session = QPSolver("raw-x", qp)
    backend.x = np.array([0.25, 0.25])
    assert session.solve().status is Status.SOLVED  # the first check packs the constraints
    backend.x = x
    status = session.solve().status
    assert (status is Status.SOLVED) == passes, status
