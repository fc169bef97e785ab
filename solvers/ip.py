"""Primal-dual interior-point allocation (QCAT ``ip_alloc``, Petersen and Bodson [35]) for (6.1).

(6.1) is the box-constrained QP  min 1/2 u'Hu + g'u,  lb <= u <= ub  with
H = 2 (W + gamma B'Wv'Wv B) and g = -2 (W up + gamma B'Wv'Wv v). With slacks s_l = u - lb,
s_u = ub - u and multipliers z_l, z_u >= 0 its KKT conditions are

    H u + g - z_l + z_u = 0,    s_l z_l = 0,    s_u z_u = 0,

which the method follows along the central path (s z = mu) with Mehrotra's predictor-corrector
steps; the Newton system reduces to (H + Z_l/S_l + Z_u/S_u) du = rhs, factored once per iteration
(Cholesky, LAPACK potrf) and used for both the predictor and the corrector. Iterates stay strictly inside the box
(fraction to the boundary 0.995), so u is always feasible.

Choices (documented deviations from QCAT):

* general Wu, Wv (QCAT's ip_alloc handles identity weights only, hence the gaps in Tables 6.3-6.5);
* gamma defaults to the problem's gamma (1e6) so that every method solves the same (6.1); QCAT's
  standalone default is 1e4;
* the objective is scaled by 1 / max|H_ii| before solving (the central path of the ill-conditioned
  gamma = 1e6 problem is then followed with tolerances that mean something);
* stopping: on the central path u - u* is about rd / lambda_min(H) (dual residual
  rd = H u + g - z_l + z_u) and mu / (s lambda_min(H)), so the method stops when mean complementarity
  mu and ||rd||_inf are below tol * lambda_min(H) * min(umax - umin) (rd: or its rounding floor) and
  the last step (the estimate of the distance left once Newton converges fast) is below
  tol * min(umax - umin) (or the rounding floor rd_floor / lambda_min(H)); ``tol`` (default 1e-9)
  is then about the error in u relative to the box, also for gamma = 1e6 where H is ill-conditioned
  (measured: <= 2e-8 against WLS on (10, 5) random sets, rounding-limited). QCAT stops on
  mu < 1e-4 alone, which is why its result depends so much on gamma (section 6.5.1).
  ``max_iter`` = 100 (QCAT's imax) gives status "max_iter"; a converged u is the (6.1) optimum,
  reported "solved", "infeasible" or "inexact" by ``AllocationProblem.checked_status`` (as for WLS);
* actuators with umin = umax are fixed beforehand (they have no interior).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import get_lapack_funcs

from solvers._common import (
    certified_unattainable,
    check_problem,
    iteration_limit,
    positive_number,
    take_options,
)
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.qp import Status

__all__ = ["ip"]

DEFAULT_MAX_ITER = 100
_OPTIONS = {"gamma": None, "tol": 1e-9, "max_iter": DEFAULT_MAX_ITER}
_FRACTION_TO_BOUNDARY = 0.995
_potrf, _potrs = get_lapack_funcs(("potrf", "potrs"), dtype=np.float64)


def _max_step(x: np.ndarray, dx: np.ndarray) -> float:
    """Largest alpha in (0, 1] with x + alpha dx >= 0 (x > 0)."""
    neg = dx < 0
    return min(1.0, float((-x[neg] / dx[neg]).min(initial=np.inf)))


def _newton(factor, rd, s, ratio, c):
    """(du, ds, dz) for the complementarity targets c, with the Cholesky factor of the reduced system."""
    n = rd.size
    cs = c / s
    du = _potrs(factor, -rd + cs[:n] - cs[n:], lower=1)[0]
    ds = np.concatenate([du, -du])
    return du, ds, cs - ratio * ds


def _box_qp_interior_point(H, g, lb, ub, tol, max_iter):
    """Mehrotra predictor-corrector for min 1/2 u'Hu + g'u, lb < ub elementwise.

    Slacks s = [u - lb; ub - u] and multipliers z = [z_l; z_u] are stacked; a step du moves the
    slacks by ds = [du; -du]. For complementarity targets c (s dz + z ds = c) the Newton system
    H du - dz_l + dz_u = -rd reduces to (H + Z_l/S_l + Z_u/S_u) du = -rd + c_l/s_l - c_u/s_u.
    Stops when the distance to the minimiser implied by the residuals is below ``tol`` times the
    smallest box width (see ``ip``). Returns (u, iterations, converged, mu)."""
    n = g.size
    width = ub - lb
    lam_min = float(np.linalg.eigvalsh(H)[0])
    # u - u* ~ rd / lam_min and ~ mu / (s lam_min) on the central path; rounding floors rd at ~eps |g|.
    mu_tol = tol * lam_min * float(width.min())
    scale = float(np.abs(g).max()) + float(np.abs(H).sum(axis=1).max()) * float(np.abs(np.concatenate([lb, ub])).max())
    rd_floor = 2.0 * np.finfo(float).eps * scale
    rd_tol = max(tol * lam_min * float(width.min()), rd_floor)
    step_tol = max(tol * float(width.min()), 10.0 * rd_floor / lam_min)  # steps are noise below that
    last_step = np.inf  # the last step: the best estimate of the distance left once Newton is fast

    u = lb + 0.5 * width
    s = np.concatenate([u - lb, ub - u])
    z = np.ones(2 * n)
    diag = np.arange(n)
    for it in range(1, max_iter + 1):
        rd = H @ u + g - z[:n] + z[n:]
        mu = float(s @ z) / (2 * n)
        if mu <= mu_tol and float(np.abs(rd).max()) <= rd_tol and last_step <= step_tol:
            return u, it - 1, True, mu
        ratio = z / s
        M = H.copy()
        M[diag, diag] += ratio[:n] + ratio[n:]
        factor, info = _potrf(M, lower=1)
        if info != 0:
            return u, it - 1, False, mu
        du, ds, dz = _newton(factor, rd, s, ratio, -s * z)  # predictor (affine scaling)
        a_p, a_d = _max_step(s, ds), _max_step(z, dz)
        mu_aff = float((s + a_p * ds) @ (z + a_d * dz)) / (2 * n)
        sigma = (mu_aff / mu) ** 3
        du, ds, dz = _newton(factor, rd, s, ratio, sigma * mu - s * z - ds * dz)  # corrector
        a_p = _FRACTION_TO_BOUNDARY * _max_step(s, ds)
        a_d = _FRACTION_TO_BOUNDARY * _max_step(z, dz)
        # slacks are updated, not recomputed from u: u - lb would round to 0 at an active bound
        u, s, z = u + a_p * du, s + a_p * ds, z + a_d * dz
        last_step = a_p * float(np.abs(du).max())
    rd = H @ u + g - z[:n] + z[n:]
    mu = float(s @ z) / (2 * n)
    converged = mu <= mu_tol and float(np.abs(rd).max()) <= rd_tol and last_step <= step_tol
    return u, max_iter, converged, mu


def _scaled_objective(H, prob: AllocationProblem, gamma_BtQ, v) -> tuple[np.ndarray, np.ndarray]:
    """(H, g) of (6.1) divided by max(max diag H, ||g||_inf): the same minimiser, with entries at most 1.
    g = -2 (W up + gamma B'Wv'Wv v) is formed as c (g / c) with c = max(1, ||v||_inf), so that a v near
    the float range overflows neither g nor the duals and complementarity products to inf/NaN."""
    c = max(1.0, float(np.abs(v).max()))
    g_c = -2.0 * (prob.W @ (prob.up / c) + gamma_BtQ @ (v / c))
    d, g_c_max = float(np.max(np.diag(H))), float(np.abs(g_c).max())
    if d >= c * g_c_max:
        return H / d, (c / d) * g_c
    return H / c / g_c_max, g_c / g_c_max


def ip(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Primal-dual interior-point solution of (6.1) [35] (module docstring).

    Parameters
    ----------
    prob : the allocation problem (B, box, Wu, Wv, up, gamma).
    v : (k,) demanded virtual control.
    gamma : override of ``prob.gamma``.
    tol : stopping tolerance, roughly the error in u relative to the smallest box width (default 1e-9).
    max_iter : iteration limit (default 100, QCAT's imax).

    Returns
    -------
    AllocationResult; ``info["mu"]`` is the final complementarity.
    """
    check_problem("ip", prob)
    opts = take_options("ip", options, _OPTIONS)
    v = prob.check_v(v)
    gamma = prob.gamma if opts["gamma"] is None else positive_number("gamma", opts["gamma"])
    tol = positive_number("tol", opts["tol"])
    max_iter = iteration_limit(opts["max_iter"])

    t0 = time.perf_counter()
    BtQ = prob.B.T @ (prob.Wv.T @ prob.Wv)
    H = 2.0 * (prob.W + gamma * BtQ @ prob.B)
    H, g = _scaled_objective(0.5 * (H + H.T), prob, gamma * BtQ, v)
    u = prob.umin.copy()
    movable = prob.umax > prob.umin
    iterations, converged, mu = 0, True, 0.0
    if movable.any():
        idx, fixed = np.flatnonzero(movable), np.flatnonzero(~movable)
        g_red = g[idx] + H[np.ix_(idx, fixed)] @ u[fixed]
        u_red, iterations, converged, mu = _box_qp_interior_point(
            H[np.ix_(idx, idx)], g_red, prob.umin[idx], prob.umax[idx], tol, max_iter)
        u[idx] = u_red
    u = np.clip(u, prob.umin, prob.umax)
    elapsed = time.perf_counter() - t0

    if not converged:
        status = Status.MAX_ITER
    elif certified_unattainable(prob, u, v, gamma):
        status = Status.INFEASIBLE
    else:
        status = Status.INEXACT  # the (6.1) optimum: B u = v only up to the finite gamma's miss
    return AllocationResult.build(prob, v, u, method="ip", status=status, iterations=iterations,
                                  solve_time=elapsed, info={"mu": mu, "gamma": gamma})
