"""EPA's optimality certificate (step 5): "solved" only at a certified optimum; badly scaled QPs with
inequalities are solved after scaling instead of raising NotConvexError. References: Clarabel at tight
tolerances and the corpus' ground truth (problems.qp_corpus, never EPA)."""

import numpy as np
import pytest

from problems.qp_corpus import qp_item
from solvers.epa.options import EPAOptions
from solvers.epa.reference import solve_reference
from workbench.qp import QP, solve_qp

#: Medium-corpus QPs (seed 0) on which EPA claimed "solved" 1e-4 to 0.7 (relative) above the optimum:
#: the exterior path ended at a point of Psi that is not the minimiser (small n only, to stay fast).
FORMERLY_WRONG = (210, 242, 258, 914, 567, 135)
#: Badly scaled QPs with general inequalities on which EPA raised NotConvexError.
BADLY_SCALED = (151, 823, 423, 615)


def _judged(index: int, sol) -> tuple[float, float]:
    """(relative violation, relative objective error) of sol.x against the corpus' truth."""
    item = qp_item(0, index)
    truth = item.truth
    violation = item.violation(sol.x) / max(truth["constraint_scale"], 1e-300)
    error = (item.objective(sol.x) - truth["objective"]) / max(truth["objective_scale"], 1e-300)
    return violation, error


@pytest.mark.parametrize("index", FORMERLY_WRONG)
def test_solved_means_the_optimum_on_qps_where_the_exterior_path_stopped_short(index):
    qp = QP(**qp_item(0, index, truth=False).fields())
    sol = solve_qp(qp, "epa", presolve=False)
    assert sol.status in ("solved", "numerical_error", "max_iter")
    if sol.status == "solved":
        violation, error = _judged(index, sol)
        assert violation <= 1e-6 and abs(error) <= 1e-6


@pytest.mark.parametrize("index", BADLY_SCALED)
def test_badly_scaled_qps_with_inequalities_are_solved_not_rejected(index):
    qp = QP(**qp_item(0, index, truth=False).fields())
    sol = solve_qp(qp, "epa", presolve=False)
    assert sol.status == "solved"
    violation, error = _judged(index, sol)
    assert violation <= 1e-6 and abs(error) <= 1e-4


def test_the_certificate_moves_a_far_end_of_the_path_to_the_optimum():
    """A coarse progress stop ends the exterior path early; the certified point is the optimum of
    Clarabel, and the reference (NumPy) and the compiled core agree on it."""
    rng = np.random.default_rng(5)
    n = 8
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = 5 * rng.standard_normal(n)
    A_in, b_in = rng.standard_normal((4, n)), rng.uniform(0, 1, 4)
    qp = QP(H, g, A_in=A_in, b_in=b_in, lb=-np.ones(n), ub=np.ones(n))
    ref = solve_qp(qp, "clarabel")
    sol = solve_qp(qp, "epa", presolve=False, progress_tol=1e-3)
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-6)
    res = solve_reference(0.5 * H, g, np.zeros((0, n)), np.zeros(0), qp.lb, qp.ub, A_in, b_in,
                          options=EPAOptions.build(progress_tol=1e-3))
    assert res.status == "solved"
    np.testing.assert_allclose(res.u, sol.x, atol=1e-9)


def test_fixed_variables_are_one_equality_row_of_the_certificate():
    """lb = ub for some variables: both box sides are active; the certificate treats them as one
    equality row (a multiplier of either sign) and certifies the optimum."""
    rng = np.random.default_rng(7)
    n = 10
    H = np.diag(10.0 ** rng.uniform(-1, 1, n))
    g = 3 * rng.standard_normal(n)
    lb, ub = -np.ones(n), np.ones(n)
    lb[:3] = ub[:3] = rng.uniform(-0.5, 0.5, 3)
    A_in, b_in = rng.standard_normal((3, n)), rng.uniform(0, 0.5, 3)
    qp = QP(H, g, A_in=A_in, b_in=b_in, lb=lb, ub=ub)
    sol, ref = solve_qp(qp, "epa", presolve=False), solve_qp(qp, "clarabel")
    assert sol.status == "solved"
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-6)
