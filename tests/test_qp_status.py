"""The status contract of the QP interface, for every backend: a "solved" is checked (x finite,
constraints within RESIDUAL_TOL of the data's scale) before it is returned, "infeasible" comes with
x = None, malformed input gets a named error. References: Clarabel at tight tolerances through
cvxpy, closed forms."""

import math

import numpy as np
import pytest
from references import clarabel_solve

from solvers.qp.osqp import certificate_holds
from workbench.errors import ArgumentTypeError, InvalidValueError
from workbench.qp import (
    QP,
    RESIDUAL_TOL,
    QPSolver,
    Solution,
    Status,
    available_solvers,
    register_solver,
    solve_qp,
)
from workbench.qp_fastpath import check_pack, relative_violation

SOLVERS = [s for s in available_solvers() if s != "cvxpy"]


def _equality_box_qp(seed=0, n=6, k=3):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, n))
    M = rng.standard_normal((n, n))
    return QP(M @ M.T + np.eye(n), rng.standard_normal(n), B, B @ rng.uniform(-0.5, 0.5, n),
              A_in=rng.standard_normal((2, n)), b_in=np.full(2, 1.0), lb=-np.ones(n), ub=np.ones(n))


def _clarabel_reference(qp: QP):
    """(status, x) of a tight Clarabel solve through cvxpy: an independent reference."""
    status, x, _ = clarabel_solve(qp, gap=1e-12, feas=1e-12)
    return status, x

class _LyingBackend:
    """A backend that reports a fixed status with a fixed x, whatever the problem."""

    def __init__(self, status, x):
        self.name, self.status, self.x = "liar", status, x
        from workbench.qp import Capabilities

        self.capabilities = Capabilities()

    def version(self):
        return "0"

    def available(self):
        return True, ""

    def solve(self, qp, warm_start=None, **options):
        return Solution(None if self.x is None else np.array(self.x, dtype=float), self.status, 1, solver="liar",
                        qp=qp)

    def session(self, qp, **options):
        backend = self

        class _Session:
            def update(self, qp, changed):
                self.qp = qp

            def solve(self):
                return backend.solve(self.qp)

        session = _Session()
        session.qp = qp
        return session


def _liar(status, x):
    register_solver("liar", _LyingBackend(status, x), replace=True)
    return "liar"


BOX = QP(np.eye(2), np.array([-1.0, 1.0]), A_eq=np.array([[1.0, 1.0]]), b_eq=np.array([0.5]), lb=-np.ones(2),
         ub=np.ones(2))


@pytest.mark.parametrize("x", [[3.0, -2.5], [0.25, 0.25 + 1e-3], [np.nan, 0.0], [np.inf, -np.inf]])
def test_a_solved_that_violates_the_constraints_becomes_numerical_error(x):
    name = _liar("solved", x)
    for sol in (solve_qp(BOX, name), QPSolver(name, BOX).solve()):
        assert sol.status is Status.NUMERICAL_ERROR
        assert sol.info["backend_status"] == "solved"
        assert sol.info["relative_violation"] > RESIDUAL_TOL
        if np.isfinite(x).all():
            assert sol.info["primal_residual"] == pytest.approx(BOX.primal_residual(np.array(x)))
            assert np.array_equal(sol.x, x)
        else:
            assert sol.x is None


def test_a_session_checks_every_step_after_updates():
    name = _liar("solved", [0.25, 0.25])  # feasible for b_eq = 0.5 only
    session = QPSolver(name, BOX)
    assert session.solve().status is Status.SOLVED
    session.update(b_eq=np.array([0.7]))
    sol = session.solve()
    assert sol.status is Status.NUMERICAL_ERROR and sol.info["relative_violation"] == pytest.approx(0.2 / 1.0)
    session.update(b_eq=np.array([0.5]))
    assert session.solve().status is Status.SOLVED


def test_a_solved_within_the_tolerance_stays_solved():
    name = _liar("solved", [0.25, 0.25 + 1e-9])
    assert solve_qp(BOX, name).status is Status.SOLVED


def test_an_infeasible_claim_with_a_feasible_x_is_refuted_and_x_outside_the_bounds_dropped():
    sol = solve_qp(BOX, _liar("infeasible", [0.25, 0.25]))
    assert sol.status is Status.NUMERICAL_ERROR and sol.info["backend_status"] == "infeasible"
    sol = solve_qp(BOX, _liar("infeasible", [3.0, 3.0]))
    assert sol.status is Status.INFEASIBLE and sol.x is None
    sol = QPSolver(_liar("infeasible", [1.0, 1.0]), BOX).solve()  # inside the bounds: the compromise is kept
    assert sol.status is Status.INFEASIBLE and np.array_equal(sol.x, [1.0, 1.0])


def test_the_violation_is_relative_to_the_data_scale():
    qp = _equality_box_qp()
    x = np.linspace(-0.9, 0.9, qp.n)
    base = relative_violation(check_pack(qp), qp.b_eq, x)
    assert base == pytest.approx(qp.primal_residual(x) / max(
        np.abs(qp.b_eq).max(), np.abs(qp.b_in).max(), 1.0, (np.abs(qp.A_eq) @ np.abs(x)).max(),
        (np.abs(qp.A_in) @ np.abs(x)).max()), rel=1e-12)
    for s in (1e-9, 1e12):  # x in other units (x -> s x, right-hand sides and bounds with it): the same value
        scaled = QP(qp.H, qp.g, qp.A_eq, qp.b_eq * s, qp.A_in, qp.b_in * s, qp.lb * s, qp.ub * s)
        assert relative_violation(check_pack(scaled), scaled.b_eq, x * s) == pytest.approx(base, rel=1e-9)


INFEASIBLE = QP(np.eye(3), -np.ones(3), A_eq=np.array([[1.0, 1.0, 1.0]]), b_eq=np.array([5.0]), lb=-np.ones(3),
                ub=np.ones(3))


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_backend_returns_none_or_a_point_in_the_bounds_on_an_infeasible_qp(solver):
    assert _clarabel_reference(INFEASIBLE)[0] == "infeasible"
    for sol in (solve_qp(INFEASIBLE, solver), QPSolver(solver, INFEASIBLE).solve()):
        assert sol.status is Status.INFEASIBLE
        assert sol.x is None or (np.isfinite(sol.x).all() and np.all(np.abs(sol.x) <= 1 + 1e-9))
    if solver == "epa":  # EPA's compromise of (6.2): the point of the box closest to A_eq x = b_eq, x = (1, 1, 1)
        np.testing.assert_allclose(solve_qp(INFEASIBLE, solver).x, np.ones(3), atol=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_solved_answers_of_every_backend_agree_with_clarabel(solver):
    for seed in range(3):
        qp = _equality_box_qp(seed)
        status, ref = _clarabel_reference(qp)
        assert status == "optimal"
        sol = solve_qp(qp, solver)
        assert sol.status is Status.SOLVED
        assert np.abs(sol.x - ref).max() < 1e-4


def test_quadprog_solves_a_qp_without_any_constraint():
    H, g = np.array([[4.0, 1.0], [1.0, 3.0]]), np.array([1.0, -2.0])
    for sol in (solve_qp(QP(H, g), "quadprog"), QPSolver("quadprog", QP(H, g)).solve()):
        assert sol.status is Status.SOLVED
        np.testing.assert_allclose(sol.x, np.linalg.solve(H, -g), atol=1e-12)


def test_osqp_prints_nothing_by_default(capsys):
    qp = QP(np.eye(2), np.array([-0.1, 0.1]), lb=-np.ones(2), ub=np.ones(2))  # no active bound
    assert solve_qp(qp, "osqp").status is Status.SOLVED
    session = QPSolver("osqp", qp)
    session.solve()
    assert capsys.readouterr().out == ""


def test_osqp_certificates_are_tested_against_the_data():
    A = np.array([[1.0, 1.0], [1.0, 1.0]])
    l, u = np.array([-np.inf, 2.0]), np.array([1.0, np.inf])  # x1 + x2 <= 1 and >= 2: infeasible
    assert certificate_holds(np.array([1.0, -1.0]), A, l, u, np.inf)
    assert not certificate_holds(np.array([1.0, -0.99]), A, l, u, np.inf)  # A'y != 0
    assert not certificate_holds(np.array([1.0, -1.0]), A, np.array([-np.inf, 0.5]), u, np.inf)  # feasible


def test_backends_have_a_default_time_limit():
    from workbench.qp import get_backend

    for solver, option in (("osqp", "time_limit"), ("daqp", "time_limit"), ("clarabel", "time_limit"),
                           ("qpoases", "CPUtime")):
        assert 0 < get_backend(solver).defaults[option] < math.inf


@pytest.mark.parametrize("field", ["H", "g", "A_eq", "b_eq"])
def test_complex_data_is_refused(field):
    data = {"H": np.eye(2), "g": np.ones(2), "A_eq": np.ones((1, 2)), "b_eq": np.ones(1)}
    data[field] = data[field] + 1j
    with pytest.raises(ArgumentTypeError, match=field):
        QP(**data)
    with pytest.raises(ArgumentTypeError, match=field):
        QP(np.eye(2), np.ones(2), np.ones((1, 2)), np.ones(1)).replace(**{field: data[field]})


def test_a_solver_that_is_not_a_name_is_refused():
    with pytest.raises(ArgumentTypeError, match="solver"):
        solve_qp(BOX, 42)
    with pytest.raises(ArgumentTypeError, match="qp"):
        solve_qp(42, "daqp")


@pytest.mark.parametrize("solver, options", [
    ("osqp", {"max_iter": -5}), ("osqp", {"eps_abs": math.nan}), ("piqp", {"eps_abs": -1.0}),
    ("proxqp", {"eps_abs": math.nan}), ("qpoases", {"nWSR": "x"}), ("daqp", {"iter_limit": 2.5}),
    ("clarabel", {"time_limit": -1.0})])
def test_invalid_option_values_get_a_named_error(solver, options):
    with pytest.raises(InvalidValueError, match=next(iter(options))):
        solve_qp(BOX, solver, **options)
    with pytest.raises(InvalidValueError):
        QPSolver(solver, BOX, **options)


def test_osqp_keeps_a_true_infeasibility_claim_on_a_corpus_problem():
    from problems.qp_corpus import qp_item

    item = qp_item(0, 27, max_n=16, truth=False)  # infeasible equalities; OSQP's certificate has |A'y| ~ 1e-4
    qp = QP(item.H, item.g, item.A_eq, item.b_eq, item.A_in, item.b_in, item.lb, item.ub)
    assert item.cls == "infeasible_equalities" and _clarabel_reference(qp)[0] == "infeasible"
    sol = solve_qp(qp, "osqp")
    assert sol.status is Status.INFEASIBLE and sol.x is None


def test_quadprog_reaches_the_optimum_of_a_badly_scaled_qp():
    from problems.qp_corpus import qp_item

    item = qp_item(0, 23, max_n=16)  # cond(H) ~ 8e12; reference: the well-scaled problem's, mapped exactly
    qp, truth = QP(**item.fields()), item.truth
    assert item.cls == "badly_scaled" and truth["feasible"]
    for sol in (solve_qp(qp, "quadprog"), QPSolver("quadprog", qp).solve()):
        assert sol.status is Status.SOLVED
        assert qp.objective(sol.x) - truth["objective"] <= 1e-9 * truth["objective_scale"]


def test_quadprog_solves_corpus_qps_with_a_zero_width_box():
    from problems.qp_corpus import qp_item

    for index in (36, 612):  # zero-width boxes with equalities and inequalities; exact references
        item = qp_item(0, index, max_n=60)
        qp, truth = QP(**item.fields()), item.truth
        assert item.cls == "zero_width_box" and truth["feasible"]
        for sol in (solve_qp(qp, "quadprog"), QPSolver("quadprog", qp).solve()):
            assert sol.status is Status.SOLVED
            assert abs(qp.objective(sol.x) - truth["objective"]) <= 1e-6 * truth["objective_scale"]
