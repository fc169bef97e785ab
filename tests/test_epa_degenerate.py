"""EPA on inputs its core rejects: dependent equality rows and badly scaled positive Hessians,
judged against Clarabel and closed forms."""

import numpy as np
import pytest

from solvers.epa.backend import independent_rows
from workbench.errors import NotConvexError
from workbench.qp import QP, solve_qp


def _random_qp(rng, n=8, k=3, p=4):
    M = rng.standard_normal((n, n))
    H = M @ M.T + n * np.eye(n)
    A_eq = rng.standard_normal((k, n))
    x0 = rng.uniform(-0.5, 0.5, n)
    A_in = rng.standard_normal((p, n))
    return H, rng.standard_normal(n), A_eq, A_eq @ x0, A_in, A_in @ x0 + 0.1, -np.ones(n), np.ones(n)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e6])
def test_consistent_dependent_rows_are_dropped(seed, scale):
    H, g, A_eq, b_eq, A_in, b_in, lb, ub = _random_qp(np.random.default_rng(seed))
    combination = np.array([[1.0, -2.0, 0.5]])
    A_eq = np.vstack([A_eq, A_eq[:1], combination @ A_eq]) * scale  # a duplicate and a combination
    b_eq = np.concatenate([b_eq, b_eq[:1], combination @ b_eq]) * scale
    qp = QP(H, g, A_eq, b_eq, A_in, b_in, lb, ub)
    sol, ref = solve_qp(qp, "epa"), solve_qp(qp, "clarabel")
    assert sol.status == "solved" and ref.status == "solved"
    assert sol.info["dropped_equality_rows"] == 2
    assert qp.objective(sol.x) <= qp.objective(ref.x) + 1e-8 * max(1.0, abs(qp.objective(ref.x)))
    assert qp.primal_residual(sol.x) <= 1e-8 * max(1.0, scale)


@pytest.mark.parametrize("seed", range(3))
def test_inconsistent_dependent_rows_are_infeasible(seed):
    H, g, A_eq, b_eq, A_in, b_in, lb, ub = _random_qp(np.random.default_rng(seed), p=0)
    qp = QP(H, g, np.vstack([A_eq, A_eq[:1]]), np.concatenate([b_eq, b_eq[:1] + 1e-3]), lb=lb, ub=ub)
    assert solve_qp(qp, "clarabel").status == "infeasible"
    sol = solve_qp(qp, "epa")
    assert sol.status == "infeasible"
    assert sol.x is None or (np.all(sol.x >= lb) and np.all(sol.x <= ub))


def test_independent_rows_tells_rounding_from_inconsistency():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((3, 6)) * 1e5
    b = rng.standard_normal(3) * 1e5
    combination = np.array([0.3, -1.7, 2.0])
    keep, consistent = independent_rows(np.vstack([A, combination @ A]), np.append(b, combination @ b))
    assert keep.size == 3 and consistent
    keep, consistent = independent_rows(np.vstack([A, combination @ A]), np.append(b, combination @ b + 1.0))
    assert keep.size == 3 and not consistent
    keep, consistent = independent_rows(A, b)
    assert keep.tolist() == [0, 1, 2] and consistent


def test_badly_scaled_box_only_qp_is_solved_after_jacobi_scaling():
    rng = np.random.default_rng(0)
    h = 10.0 ** rng.uniform(-6, 9, 12)  # cond 1e15: the core's Cholesky counts it as singular
    g = -h * rng.uniform(-3, 3, 12)
    lb, ub = -np.ones(12) * 2, np.ones(12) * 2
    sol = solve_qp(QP(np.diag(h), g, lb=lb, ub=ub), "epa")
    assert sol.status == "solved" and sol.info["jacobi_scaled"]
    np.testing.assert_allclose(sol.x, np.clip(-g / h, lb, ub), rtol=1e-9, atol=1e-12)


def test_issue_example_box_only_qp_is_solved():
    H = np.diag([118409156.76618442, 4.705426855747666])
    g = np.array([-16325525.549543396, -209.72743718464244])
    lb = np.array([-0.017315586082917812, -142.07291668030362])
    ub = np.array([-0.0006729801112368305, 360.7701035482235])
    sol = solve_qp(QP(H, g, lb=lb, ub=ub), "epa")
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, np.clip(-g / np.diag(H), lb, ub), rtol=1e-9)


def test_semidefinite_h_stays_a_named_error():
    qp = QP(np.diag([1.0, 0.0, 1e6]), [0.0, 1.0, 0.0], lb=-np.ones(3), ub=np.ones(3))
    with pytest.raises(NotConvexError, match="positive definite"):
        solve_qp(qp, "epa")


def test_an_infeasible_claim_on_a_feasible_ill_conditioned_qp_is_resolved_at_a_tighter_progress_stop():
    """Corpus QP 274 (ill-conditioned H, equalities and an inequality, feasible): the core's minimum-
    progress stop ends short of feasibility and claims "infeasible"; the backend's confirming re-solve
    refutes the claim and reaches the optimum of an independent solver. Its end is not certified optimal
    by step 5 (the active set at the path's end is not the optimum's), so the status is the honest
    "numerical_error" (a "solved" would have to pass the certificate), with x at the optimum."""
    from problems.qp_corpus import qp_item

    qp = QP(**qp_item(0, 274, truth=False).fields())
    sol = solve_qp(qp, "epa", presolve=False)
    assert sol.status in ("solved", "numerical_error") and sol.info["first_status"] == "infeasible"
    ref = solve_qp(qp, "clarabel")
    assert ref.status == "solved"
    assert abs(qp.objective(sol.x) - qp.objective(ref.x)) <= 1e-6 * max(1.0, abs(qp.objective(ref.x)))


def test_a_truly_infeasible_qp_keeps_its_claim_after_the_confirming_resolve():
    qp = QP(np.eye(2), np.zeros(2), A_in=np.array([[1.0, 1.0], [-1.0, -1.0]]), b_in=np.array([-1.0, -1.0]),
            lb=-5 * np.ones(2), ub=5 * np.ones(2))
    sol = solve_qp(qp, "epa")
    assert sol.status == "infeasible" and "first_status" not in sol.info
