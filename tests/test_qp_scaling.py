"""Jacobi scaling of a badly scaled H in the DAQP, proxqp and quadprog adapters: the optimum is reached, one-shot
and in sessions after updates. References: the corpus' exactly mapped references, and Clarabel
(through cvxpy, tight tolerances) on a well-scaled problem mapped exactly to the badly scaled one."""

import cvxpy as cp
import numpy as np
import pytest

from solvers.qp._base import jacobi_scaling
from workbench.qp import QP, QPSolver, Status, solve_qp

#: Corpus items (seed 0, max_n = 60) on which DAQP stopped "solved" 3e-3 and 1.6e-3 (relative)
#: above the optimum unscaled.
BADLY_SCALED_ITEMS = (103, 328)


@pytest.mark.parametrize("index", BADLY_SCALED_ITEMS)
def test_daqp_reaches_the_optimum_of_badly_scaled_corpus_qps(index):
    from problems.qp_corpus import qp_item

    item = qp_item(0, index, max_n=60)
    qp, truth = QP(**item.fields()), item.truth
    assert item.cls.startswith("badly_scaled") and truth["feasible"]
    for sol in (solve_qp(qp, "daqp"), QPSolver("daqp", qp).solve()):
        assert sol.status is Status.SOLVED
        assert abs(qp.objective(sol.x) - truth["objective"]) <= 1e-9 * truth["objective_scale"]


@pytest.mark.parametrize("index", (103, 328))
def test_proxqp_neither_claims_infeasible_nor_stops_early_on_badly_scaled_corpus_qps(index):
    """Unscaled, proxqp said "infeasible" on item 103 (rows scaled from 1e0 to 1e6) after 2 iterations
    and stopped "solved" 1.5e-3 (relative) above the optimum of item 328."""
    from problems.qp_corpus import qp_item

    item = qp_item(0, index, max_n=60)
    qp, truth = QP(**item.fields()), item.truth
    for sol in (solve_qp(qp, "proxqp"), QPSolver("proxqp", qp).solve()):
        assert sol.status is Status.SOLVED
        assert abs(qp.objective(sol.x) - truth["objective"]) <= 1e-5 * truth["objective_scale"]


def _well_scaled(seed=1, n=12, k=3):
    """A well-scaled QP in y as a dict of fields (cond(H) ~ 10, equalities, inequalities, a box)."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    return {"H": M @ M.T / n + np.eye(n), "g": rng.standard_normal(n), "A_eq": rng.standard_normal((k, n)),
            "b_eq": rng.uniform(-0.3, 0.3, k), "A_in": rng.standard_normal((2, n)), "b_in": np.full(2, 0.5),
            "lb": -np.ones(n), "ub": np.ones(n)}


def _in_x(y: dict, D: np.ndarray) -> dict:
    """The same QP in x = D y: its optimum is D y*, its objective the same."""
    Dinv = 1.0 / D
    H = Dinv[:, None] * y["H"] * Dinv
    return {**y, "H": 0.5 * (H + H.T), "g": Dinv * y["g"], "A_eq": y["A_eq"] * Dinv, "A_in": y["A_in"] * Dinv,
            "lb": D * y["lb"], "ub": D * y["ub"]}


def _clarabel_objective(f: dict) -> float:
    x = cp.Variable(len(f["g"]))
    cons = [f["lb"] <= x, x <= f["ub"], f["A_eq"] @ x == f["b_eq"], f["A_in"] @ x <= f["b_in"]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(f["H"])) + f["g"] @ x), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status == "optimal"
    return prob.value


@pytest.mark.parametrize(("solver", "tolerance"), [("daqp", 1e-8), ("quadprog", 1e-8), ("proxqp", 1e-6)])
def test_sessions_of_a_badly_scaled_qp_stay_optimal_through_updates(solver, tolerance):
    y = _well_scaled()
    D = 10.0 ** np.linspace(-3, 3, len(y["g"]))  # diag(H) spread 1e12
    rng = np.random.default_rng(2)
    steps = [{"g": rng.standard_normal(12)}, {"b_eq": rng.uniform(-0.3, 0.3, 3)},
             {"lb": np.full(12, -0.8), "ub": np.full(12, 0.9)}, {"b_in": np.full(2, 0.2)},
             {"A_in": rng.standard_normal((2, 12))}]
    session = QPSolver(solver, QP(**_in_x(y, D)))
    for change in [{}, *steps]:
        y = {**y, **change}
        x_fields = _in_x(y, D)
        if change:
            session.update(**{name: x_fields[name] for name in change})
        sol, reference = session.solve(), _clarabel_objective(y)
        assert sol.status is Status.SOLVED
        assert abs(QP(**x_fields).objective(sol.x) - reference) <= tolerance * max(1.0, abs(reference)), change


@pytest.mark.parametrize("solver", ["daqp", "proxqp"])
def test_a_session_decides_the_scaling_again_when_h_changes(solver):
    y = _well_scaled()
    D = 10.0 ** np.linspace(-3, 3, len(y["g"]))
    bad, good = _in_x(y, D), y
    session = QPSolver(solver, QP(**good))
    for fields in (bad, good, bad):
        session.update(**{name: fields[name] for name in ("H", "g", "A_eq", "A_in", "lb", "ub")})
        sol = session.solve()
        assert sol.status is Status.SOLVED
        assert abs(QP(**fields).objective(sol.x) - _clarabel_objective(good)) <= 1e-7


def test_jacobi_scaling_only_for_a_positive_widely_spread_diagonal():
    assert jacobi_scaling(np.diag([1.0, 2.0, 1e3])) is None  # well scaled
    assert jacobi_scaling(np.diag([0.0, 1.0, 1e9])) is None  # semidefinite: no scaling
    np.testing.assert_allclose(jacobi_scaling(np.diag([1e-6, 1.0, 1e6])), [1e3, 1.0, 1e-3])
