"""Statuses on inputs where a backend or method once lied: OSQP's primal infeasibility claims on
feasible MPC QPs, DAQP on box-only QPs scaled by 1e12, ganging on a demand near the float range.
References: an LP feasibility test (HiGHS), Clarabel through cvxpy at tight tolerances, closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from references import clarabel_solve

from solvers import allocate
from studies.qp_overhead import _NativeOSQP
from workbench.allocation import AllocationProblem
from workbench.qp import QP, QPSolver, Status, get_backend, solve_qp


def _condensed_mpc_qp(rng) -> QP:
    """An MPC QP of the public set's shape: 16 inputs of a random 3-state plant (spectral radius
    0.9-1.15), its 16 outputs bounded, |y_k| <= y_max (32 inequalities), H = M'M + r I with the
    smallest eigenvalue 1e-3. The prediction matrix M (lower triangular, Markov parameters) is
    invertible, so y = 0 is reachable and the QP feasible; plants with cond(M) > 1e6 are drawn
    again (their feasible inputs reach 1e6-1e10, beyond any actuator)."""
    n, states = 16, 3
    while True:
        A = rng.standard_normal((states, states))
        A *= rng.uniform(0.9, 1.15) / np.abs(np.linalg.eigvals(A)).max()
        B, C = rng.standard_normal((states, 1)), rng.standard_normal((1, states))
        powers = [np.linalg.matrix_power(A, i) for i in range(n + 1)]
        markov = [(C @ powers[i] @ B).item() for i in range(n)]
        M = np.array([[markov[k - j] if j <= k else 0.0 for j in range(n)] for k in range(n)])
        if np.linalg.cond(M) <= 1e6:
            break
    phi = np.array([(C @ powers[k + 1]).ravel() for k in range(n)]) @ rng.standard_normal(states)
    H = M.T @ M
    H += (1e-3 - np.linalg.eigvalsh(H).min()) * np.eye(n)
    g = M.T @ phi + 0.1 * rng.standard_normal(n)
    y_max = rng.uniform(0.01, 1.0) * max(1.0, float(np.abs(phi).max()))
    return QP(H, g, A_in=np.vstack([M, -M]), b_in=np.concatenate([y_max - phi, y_max + phi]))


def _reference_objective(qp: QP) -> float:
    status, _, objective = clarabel_solve(qp, gap=1e-10, feas=1e-10)
    assert status == "optimal"
    return float(objective)

@pytest.fixture(scope="module")
def mpc_qps():
    """Four sets of 30, of seeds 0, 3, 8 and 9: OSQP at the adapter's settings claims primal
    infeasibility once in each of the last three (4 times in the 16 sets of seeds 0-15)."""
    return [_condensed_mpc_qp(rng) for rng in map(np.random.default_rng, (0, 3, 8, 9)) for _ in range(30)]


def test_osqp_claims_no_infeasibility_on_feasible_mpc_qps(mpc_qps):
    """At the adapter's defaults (eps 1e-7) OSQP itself claims primal infeasibility on 3 of these
    120 feasible QPs; the adapter's confirming re-solve (eps_prim_inf 1e-9) solves them. An honest
    "max_iter" (at 100 000 iterations) remains possible."""
    options = {k: v for k, v in get_backend("osqp").defaults.items() if k != "time_limit"}
    native_claims = solved = 0
    for qp in mpc_qps:
        lp = scipy.optimize.linprog(np.zeros(qp.n), A_ub=qp.A_in, b_ub=qp.b_in, bounds=(None, None), method="highs")
        assert lp.status == 0  # feasible
        native = _NativeOSQP(options)
        native.start(qp)
        native_claims += native.solve().info.status == "primal infeasible"
        reference = _reference_objective(qp)
        for sol in (solve_qp(qp, "osqp"), solve_qp(qp, "osqp", presolve=False), QPSolver("osqp", qp).solve()):
            assert sol.status in (Status.SOLVED, Status.MAX_ITER)  # never "infeasible"
            if sol.status is Status.SOLVED:
                solved += 1
                assert abs(qp.objective(sol.x) - reference) <= 1e-6 * max(1.0, abs(reference))
    assert native_claims == 3  # OSQP itself, at the same settings, claims infeasibility on this set
    assert solved >= 0.97 * 3 * len(mpc_qps)


def test_osqp_still_claims_a_true_infeasibility_after_confirming_it():
    qp = QP(np.eye(2), np.zeros(2), A_in=np.array([[1.0, 1.0], [-1.0, -1.0]]), b_in=np.array([-1.0, -1.0]))
    for sol in (solve_qp(qp, "osqp", presolve=False), QPSolver("osqp", qp).solve()):
        assert sol.status is Status.INFEASIBLE
        assert "re-solved" in sol.info["infeasibility_claim"]
    trusted = solve_qp(qp, "osqp", presolve=False, eps_prim_inf=1e-10)  # the user's own tolerance: no re-solve
    assert trusted.status is Status.INFEASIBLE and "infeasibility_claim" not in trusted.info


def test_an_osqp_session_keeps_its_settings_after_a_confirmation():
    """The re-solve's eps_prim_inf is the session's own again afterwards, and the next step solves."""
    A = np.array([[1.0, 1.0], [-1.0, -1.0]])
    session = QPSolver("osqp", QP(np.eye(2), np.zeros(2), A_in=A, b_in=np.array([-1.0, -1.0])))
    sol = session.solve()
    assert sol.status is Status.INFEASIBLE and "infeasibility_claim" in sol.info
    assert session._session.solver.settings.eps_prim_inf == pytest.approx(1e-4)
    session.update(b_in=np.array([-1.0, 2.0]))
    sol = session.solve()
    assert sol.status is Status.SOLVED and "infeasibility_claim" not in sol.info
    np.testing.assert_allclose(sol.x, [-0.5, -0.5], atol=1e-6)


@pytest.mark.parametrize("scale", [1e12, 1e-12])
def test_daqp_solves_box_only_qps_scaled_far_from_one(scale):
    rng = np.random.default_rng(3)
    h = rng.uniform(0.5, 2.0, 4)
    g = rng.standard_normal(4) * 3
    lb, ub = -np.ones(4), np.ones(4)
    x_ref = np.clip(-g / h, lb, ub)  # closed form: diagonal H, box only
    spread = np.array([1e6, 1.0, 1e-6, 1.0])  # and a diagonal spread of 1e12
    for H, grad in ((scale * np.diag(h), scale * g), (np.diag(h * spread), g * spread)):
        x_ref = np.clip(-grad / np.diag(H), lb, ub)
        qp = QP(H, grad, lb=lb, ub=ub)
        session = QPSolver("daqp", qp)
        for sol in (solve_qp(qp, "daqp"), session.solve()):
            assert sol.status is Status.SOLVED
            np.testing.assert_allclose(sol.x, x_ref, rtol=1e-9, atol=1e-12)
        session.update(g=-grad)
        sol = session.solve()
        assert sol.status is Status.SOLVED
        np.testing.assert_allclose(sol.x, np.clip(grad / np.diag(H), lb, ub), rtol=1e-9, atol=1e-12)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("v", [[1e300, -1e300], [-1e307, 1e307], [1e300, 0.0]])
def test_ganging_is_infeasible_with_a_u_in_the_box_on_a_huge_v(v):
    """Ganging needs its gang matrix G, so the every-method test of huge v leaves it out."""
    prob = AllocationProblem(np.random.default_rng(7).standard_normal((2, 5)), -1.0, 1.0)
    G = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    res = allocate(prob, np.array(v), method="ganging", G=G)
    assert res.status is Status.INFEASIBLE
    assert np.isfinite(res.u).all() and prob.box_violation(res.u) == 0.0
    exact = prob.B @ (G @ np.array([0.2, -0.1]))
    assert allocate(prob, exact, method="ganging", G=G).status is Status.SOLVED
