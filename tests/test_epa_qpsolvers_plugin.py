"""EPA through qpsolvers (solvers.epa.qpsolvers_plugin): qpsolvers' conventions, residuals, Clarabel."""

from __future__ import annotations

import numpy as np
import pytest

qpsolvers = pytest.importorskip("qpsolvers")
pytest.importorskip("numba")
import solvers.epa.qpsolvers_plugin  # noqa: E402,F401  (registers "epa")


def _problem(rng, n=8, k=3, p=5):
    R = rng.standard_normal((n, n))
    P = R @ R.T + n * np.eye(n)
    q = rng.standard_normal(n)
    G, A = rng.standard_normal((p, n)), rng.standard_normal((k, n))
    lb, ub = -rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    x_feasible = rng.uniform(0.3 * lb, 0.3 * ub)
    h = G @ x_feasible + rng.uniform(0.0, 0.5, p)  # x_feasible satisfies G x <= h: the QP is feasible
    return P, q, G, h, A, A @ x_feasible, lb, ub


def test_epa_is_registered():
    assert "epa" in qpsolvers.available_solvers
    assert "epa" in qpsolvers.dense_solvers


@pytest.mark.parametrize("seed", range(8))
def test_solve_qp_residuals_and_clarabel(seed):
    P, q, G, h, A, b, lb, ub = _problem(np.random.default_rng(seed))
    x = qpsolvers.solve_qp(P, q, G, h, A, b, lb, ub, solver="epa")
    assert x is not None
    assert (G @ x - h).max() <= 1e-8
    assert np.abs(A @ x - b).max() <= 1e-8
    assert (lb - x).max() <= 1e-12 and (x - ub).max() <= 1e-12
    reference = qpsolvers.solve_qp(P, q, G, h, A, b, lb, ub, solver="clarabel")
    def cost(z):
        return 0.5 * z @ P @ z + q @ z
    assert cost(x) == pytest.approx(cost(reference), rel=1e-7, abs=1e-9)
    np.testing.assert_allclose(x, reference, atol=1e-6)


def test_partial_problems_and_sparse_input():
    import scipy.sparse as sp

    P, q, G, h, A, b, lb, ub = _problem(np.random.default_rng(11))
    only_ineq = qpsolvers.solve_qp(sp.csc_matrix(P), q, sp.csc_matrix(G), h, solver="epa")
    assert only_ineq is not None and (G @ only_ineq - h).max() <= 1e-8
    np.testing.assert_allclose(only_ineq, qpsolvers.solve_qp(P, q, G, h, solver="clarabel"), atol=1e-6)
    only_box = qpsolvers.solve_qp(P, q, lb=lb, ub=ub, solver="epa")
    np.testing.assert_allclose(only_box, qpsolvers.solve_qp(P, q, lb=lb, ub=ub, solver="clarabel"), atol=1e-6)


def test_unattainable_equalities_are_not_found():
    P, q, G, h, A, b, lb, ub = _problem(np.random.default_rng(12))
    problem = qpsolvers.Problem(P, q, None, None, A, 50.0 * b + 50.0, lb, ub)
    solution = qpsolvers.solve_problem(problem, solver="epa")
    assert not solution.found and solution.x is None
    assert solution.extras["status"] in ("infeasible", "max_iter")
    compromise = solution.extras["x_compromise"]
    assert (lb - compromise).max() <= 0 and (compromise - ub).max() <= 0
