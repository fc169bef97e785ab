"""Readable NumPy reference of the Exterior Point Algorithm, step by step as in thesis chapter 6.

Problem (6.2) generalised by the inequalities (6.65)::

    min_u  u'W u + c_u'u   s.t.  B u = v,  umin <= u <= umax,  A_in u <= b_in

with W positive definite. Without equalities (k = 0) B has no rows; infinite bounds and +inf
entries of b_in are rows that can never be violated and are left out of (6.9).

This module is the specification the compiled core (:mod:`solvers.epa.core`) is tested against:
both run exactly the same steps, so they produce the same iterates up to rounding. It is slow
(it builds the 2m + p rows of (6.9c) explicitly) and meant for reading and testing.

Choices where the thesis gives no detail (documented in :class:`solvers.epa.options.EPAOptions`):
the SPD systems (6.41) and (6.51) are solved by Cholesky instead of Gaussian elimination; kappa in
(6.42) is estimated from the Cholesky diagonal; an iteration tries up to ``newton_steps`` Newton
steps (section 6.4); besides the progress criterion EPA stops when x violates (6.9b) by at most
``violation_tol * scale``; the gradient-projection step length is the largest feasible one <= 1.

Two facts of the construction (6.35)-(6.40) that the core exploits: with N = What^-1 Qbar (6.38),
``Q = N'WN = Qbar'Qbar = I`` and ``c = N'(2 W u0 + c_u) = 0`` (u0 minimises f_u on B u = v), so the
unconstrained minimum of f(x) lies at x = 0, "the center of nullspace" (Fig. 6.3). This reference
still computes Q and c by their definitions (6.9).

The thesis forms N with u0 from the same QR "at no extra cost"; this reference does so too. The core
defers N (and A_in N): it keeps the QR as Householder reflectors, obtains u0 from Rhat and the
reflectors applied to [y; 0], and forms N only when u0 is not feasible and the iterations start (the
same iterates: the feasibility test of u0 is the penalty at x = 0, which does not depend on N).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from solvers.epa.options import (
    POLISH_PASSES,
    POLISH_ROUNDING,
    POLISH_SHIFT,
    POLISH_SIGN_TOL,
    POLISH_TOL,
    EPAOptions,
    check_infeasible_mode,
)
from workbench.errors import NotConvexError, RankError

__all__ = ["EPAResult", "NullspaceQP", "initial_solution", "nullspace_qp", "solve_reference",
           "gradient_projection", "equal_singular_values", "penalty", "penalty_gradient", "penalty_hessian"]


@dataclass
class EPAResult:
    """Outcome of EPA.

    u : the result, always inside [umin, umax] (projected where needed).
    status : "solved", "infeasible" (v unattainable / constraints inconsistent: u is the compromise),
        "max_iter" (a limit was reached: u is the last iterate projected into the box),
        "numerical_error".
    exterior_iterations, gp_iterations, newton_steps : iterations of Algorithm 1, of the gradient
        projection (6.3.6) and the total number of Newton solves (6.41).
    alpha, x : the final penalty parameter (the last one whose minimiser was found) and nullspace
        point, the state a hot start (6.3.5) continues from; alpha = 0 when u0 was already feasible.
    u_E : u0 + N x (6.6), before infeasibility handling.
    path : with ``record_path``, one dict per iteration (alpha, x, success) for the figures.
    """

    u: np.ndarray
    status: str
    exterior_iterations: int
    gp_iterations: int
    newton_steps: int
    alpha: float
    x: np.ndarray
    u_E: np.ndarray
    path: list = field(default_factory=list)


# --- 6.3.2: initial solution and nullspace matrix ---------------------------------------------------


def initial_solution(W, c_u, B, v, rank_tol: float = 1e-12):
    """u0 (6.36)-(6.40) and the nullspace matrix N (6.38) from the Cholesky factor of W and a QR
    factorisation of B_W' (6.37). Returns (u0, N). W counts as not positive definite when its
    Cholesky factorisation fails or (min L_ii / max L_ii)^2 <= rank_tol (numerically singular)."""
    try:
        L = np.linalg.cholesky(W)  # W = L L' = What' What with What = L' upper triangular
    except np.linalg.LinAlgError:
        L = None
    d = None if L is None else np.diag(L)
    if d is None or (d.min() / d.max()) ** 2 <= rank_tol:  # failed, or numerically singular
        raise NotConvexError("W (= H/2): expected a positive definite matrix; EPA needs a strictly convex QP")
    W_inv_cu = sla.cho_solve((L, True), c_u)
    m, k = W.shape[0], B.shape[0]
    if k == 0:
        return -0.5 * W_inv_cu, sla.solve_triangular(L.T, np.eye(m), lower=False)
    B_W_T = sla.solve_triangular(L, B.T, lower=True)  # B_W' = What^-T B' (6.35)
    Qfull, R = np.linalg.qr(B_W_T, mode="complete")  # B_W' = Q [Rhat; 0] (6.37)
    Rhat = R[:k, :k]
    diag = np.abs(np.diag(Rhat))
    if diag.min() <= rank_tol * max(diag.max(), np.finfo(float).tiny):
        raise RankError(f"B (A_eq): expected full row rank {k}; the equality constraints are linearly dependent")
    Qhat, Qbar = Qfull[:, :k], Qfull[:, k:]
    y = sla.solve_triangular(Rhat.T, v + 0.5 * B @ W_inv_cu, lower=True)  # (6.39)
    u0 = -0.5 * W_inv_cu + sla.solve_triangular(L.T, Qhat @ y, lower=False)  # (6.40)
    N = sla.solve_triangular(L.T, Qbar, lower=False)  # (6.38)
    return u0, N


# --- 6.2.2: the problem in nullspace (6.9) ------------------------------------------------------------


@dataclass
class NullspaceQP:
    """min x'Qx + x'c + c0 s.t. A x <= b (6.9); rows with infinite b are left out."""

    Q: np.ndarray
    c: np.ndarray
    c0: float
    A: np.ndarray
    b: np.ndarray
    #: the kept rows' indices in [upper bounds (m), lower bounds (m), A_in], and m
    kept: np.ndarray | None = None
    m: int = 0

    def f(self, x) -> float:
        return float(x @ self.Q @ x + self.c @ x + self.c0)


def nullspace_qp(W, c_u, u0, N, umin, umax, A_in, b_in) -> NullspaceQP:
    """(6.9): A' = [N' -N' (A_in N)'], b' = [(umax - u0)' (u0 - umin)' (b_in - A_in u0)']."""
    A = np.vstack([N, -N, A_in @ N])
    b = np.concatenate([umax - u0, u0 - umin, b_in - A_in @ u0])
    keep = np.isfinite(b)
    Q = N.T @ W @ N
    c = N.T @ (2.0 * W @ u0 + c_u)
    c0 = float((u0 @ W + c_u) @ u0)
    return NullspaceQP(Q, c, c0, A[keep], b[keep], np.flatnonzero(keep), len(u0))


# --- 6.2.3: penalty function and its derivatives (6.10)-(6.12), (6.58), (6.60) -------------------------


def violated(qp: NullspaceQP, x) -> np.ndarray:
    """The diagonal of V(x) (6.11) as a boolean mask."""
    return qp.A @ x - qp.b > 0


def penalty(qp: NullspaceQP, x) -> float:
    """v(x) = (Ax - b)' V(x) (Ax - b) (6.10)."""
    r = qp.A @ x - qp.b
    return float(np.sum(np.where(r > 0, r, 0.0) ** 2))


def penalty_gradient(qp: NullspaceQP, x, alpha: float) -> np.ndarray:
    """grad P_alpha(x) = 2 A'V(Ax - b) + alpha (2 Q x + c) (6.58)."""
    r = qp.A @ x - qp.b
    return 2.0 * qp.A.T @ np.where(r > 0, r, 0.0) + alpha * (2.0 * qp.Q @ x + qp.c)


def penalty_hessian(qp: NullspaceQP, x, alpha: float) -> np.ndarray:
    """H_P(x, alpha) = 2 (A'V A + alpha Q) (6.60)."""
    Av = qp.A[violated(qp, x)]
    return 2.0 * (Av.T @ Av + alpha * qp.Q)


def modified_cholesky(H, kappa_max: float):
    """Cholesky factor of H or, when its condition estimate reaches kappa_max (6.42), of
    H + gamma_H I with gamma_H = max_i H_ii / kappa_max. Returns None if both fail."""
    try:
        L = np.linalg.cholesky(H)
        d = np.abs(np.diag(L))
        if (d.max() / d.min()) ** 2 < kappa_max:
            return L
    except np.linalg.LinAlgError:
        pass
    gamma_H = np.diag(H).max() / kappa_max
    try:
        return np.linalg.cholesky(H + gamma_H * np.eye(H.shape[0]))
    except np.linalg.LinAlgError:
        return None


def low_rank_newton_point(Av, bv, x, alpha: float, kappa_max: float):
    """x + p of (6.41)-(6.42) from the nv violated rows Av, bv of (6.9c), with Q = I and c = 0 (true by
    construction, see the module docstring); None if both factorisations fail.

    P_alpha is quadratic on the piece of the current V(x), so Newton's point is the minimiser of
    alpha ||x||^2 + ||Av x - bv||^2: x + p = Av' (alpha I + Av Av')^-1 bv (push-through identity), an
    nv x nv system instead of the (m - k) x (m - k) one, and without the cancellation of a
    Sherman-Morrison-Woodbury solve at small alpha. With (6.42) H + gamma_H I, H = 2 (alpha I + Av'Av):
    alpha' = alpha + gamma_H / 2, s = gamma_H / (2 alpha') and x + p = s x + Av' (alpha' I + Av Av')^-1
    (bv - s Av x). Our kappa estimate on this path: (alpha + max_i (Av Av')_ii) / alpha (the exact
    condition number is (alpha + lambda_max(Av Av')) / alpha, alpha being an eigenvalue of H / 2 when
    nv < m - k); gamma_H = max_j H_jj / kappa_max as in :func:`modified_cholesky`."""
    K = Av @ Av.T
    eye = np.eye(K.shape[0])
    if alpha + np.diag(K).max(initial=0.0) < kappa_max * alpha:
        try:
            return Av.T @ sla.cho_solve((np.linalg.cholesky(K + alpha * eye), True), bv)
        except np.linalg.LinAlgError:
            pass
    gamma_H = 2.0 * (alpha + (Av * Av).sum(axis=0).max(initial=0.0)) / kappa_max
    shift = alpha + 0.5 * gamma_H
    s = 0.5 * gamma_H / shift
    try:
        L = np.linalg.cholesky(K + shift * eye)
    except np.linalg.LinAlgError:
        return None
    return s * x + Av.T @ sla.cho_solve((L, True), bv - s * (Av @ x))


def newton_direction(qp: NullspaceQP, x, alpha: float, kappa_max: float):
    """p solving H p = -grad P_alpha (6.41) with the modified Hessian (6.42); None on failure. When at
    most half as many rows are violated as x has entries, the same point from the violated rows
    (:func:`low_rank_newton_point`, the core's choice too: O(nv^2 (m - k)) instead of O((m - k)^3))."""
    mask = violated(qp, x)
    if 2 * np.count_nonzero(mask) <= x.size:
        point = low_rank_newton_point(qp.A[mask], qp.b[mask], x, alpha, kappa_max)
        return None if point is None else point - x
    L = modified_cholesky(penalty_hessian(qp, x, alpha), kappa_max)
    if L is None:
        return None
    return -sla.cho_solve((L, True), penalty_gradient(qp, x, alpha))


# --- 6.3.6: gradient projection for the weighted virtual-control error (6.33) --------------------------


def cauchy_point(G, cG, u, umin, umax):
    """First local minimiser of J_G along the projected path u(l) = proj[u - l g(u)] (6.45)-(6.46)."""
    g = G @ u + cG
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(g > 0, (u - umin) / g, np.where(g < 0, (u - umax) / g, np.inf))
    t = np.where(np.isnan(t), np.inf, t)
    d = np.where(t > 0, -g, 0.0)
    uc = u.copy()
    t_prev = 0.0
    for t_next in [*np.unique(t[(t > 0) & np.isfinite(t)]), np.inf]:
        slope = (G @ uc + cG) @ d
        if slope >= 0:
            break
        curvature = d @ G @ d
        step = t_next - t_prev
        if curvature > 0 and -slope / curvature < step:
            return uc + (-slope / curvature) * d
        if not np.isfinite(step):
            break
        uc = uc + step * d
        hit = t == t_next
        uc[hit] = np.where(g[hit] > 0, umin[hit], umax[hit])
        d[hit] = 0.0
        t_prev = t_next
    return uc


def subspace_step(G, cG, uc, umin, umax, k: int, shift: float):
    """Stage two (6.47)-(6.53): one (modified) Newton step on the free variables, shortened to stay
    in the box (the largest feasible step length l_H <= 1, our reading of "reduced until feasible")."""
    free = (uc > umin) & (uc < umax)
    if not free.any():
        return uc
    GH = G[np.ix_(free, free)]
    cH = (G @ uc + cG)[free]
    eye = np.eye(GH.shape[0])
    try:
        L = np.linalg.cholesky(GH if free.sum() <= k else GH + shift * eye)  # (6.52)
    except np.linalg.LinAlgError:  # G_H singular although N_f <= k (B_F rank deficient): shift it too
        try:
            L = np.linalg.cholesky(GH + shift * eye)
        except np.linalg.LinAlgError:
            return uc
    pH = -sla.cho_solve((L, True), cH)  # (6.51)
    lo, hi = (umin - uc)[free], (umax - uc)[free]
    with np.errstate(divide="ignore", invalid="ignore"):
        limits = np.where(pH > 0, hi / pH, np.where(pH < 0, lo / pH, np.inf))
    lH = min(1.0, float(limits.min()))
    uH = uc.copy()
    uH[free] = uc[free] + lH * pH  # (6.53)
    return np.clip(uH, umin, umax)


def gradient_projection(G, cG, u_start, umin, umax, k: int, options: EPAOptions):
    """min_{u in Omega} 1/2 u'Gu + cG'u (6.33) from u_start = proj(u_E); returns (u, iterations, converged)."""
    shift = options.gp_shift * max(float(np.diag(G).max()), np.finfo(float).tiny)
    u = u_start.copy()
    for j in range(1, options.gp_max_iter + 1):
        uH = subspace_step(G, cG, cauchy_point(G, cG, u, umin, umax), umin, umax, k, shift)
        done = np.abs(uH - u).max() < options.gp_tol * (1.0 + np.abs(uH).max())  # (6.54)
        u = uH
        if done:
            return u, j, True
    return u, options.gp_max_iter, False


def equal_singular_values(G_B, tol: float) -> bool:
    """True when G_B G_B' = s I up to tol * s (all singular values of G_B = Wv B equal): then the
    projection (6.15) already minimises d(u, v) (Theorem 6.2.1 in the factorisation (6.32))."""
    K = G_B @ G_B.T
    s = np.trace(K) / K.shape[0]
    return bool(np.abs(K - s * np.eye(K.shape[0])).max() <= tol * s)


# --- Algorithm 1 ---------------------------------------------------------------------------------------


def solve_reference(
    W, c_u, B, v, umin, umax, A_in=None, b_in=None, *, G_B=None, G_v=None, infeasible: str = "auto",
    x_start=None, alpha_start: float = 0.0, options: EPAOptions | None = None, record_path: bool = False,
) -> EPAResult:
    """EPA, Algorithm 1, for min u'Wu + c_u'u s.t. Bu = v, umin <= u <= umax, A_in u <= b_in.

    Parameters
    ----------
    G_B, G_v : the weighted data Wv B and Wv v of the gradient-projection cost (6.33)
        (G = G_B'G_B, c_G = -G_B'G_v); default B and v (Wv = I).
    infeasible : "projection" (6.15), "gradient_projection" (6.15) then (6.33)-(6.54), or "auto":
        the gradient projection only when the singular values of G_B are not all equal (6.32).
    x_start, alpha_start : hot start (6.3.5) from the final x and alpha of a previous solve;
        x_1 = delta_1 x_start, alpha_1 = max(delta_2 alpha_start, hot_alpha_min). alpha_start <= 0 means a cold start.
    """
    opts = options or EPAOptions()
    check_infeasible_mode(infeasible)
    W, c_u, B, v = (np.asarray(a, dtype=float) for a in (W, c_u, B, v))
    m = W.shape[0]
    A_in = np.zeros((0, m)) if A_in is None else np.asarray(A_in, dtype=float)
    b_in = np.zeros(0) if b_in is None else np.asarray(b_in, dtype=float)
    k = B.shape[0]

    u0, N = initial_solution(W, c_u, B, v, opts.rank_tol)  # steps 1) and 2)
    qp = nullspace_qp(W, c_u, u0, N, umin, umax, A_in, b_in)
    scale = 1.0 + (np.abs(qp.b).max() if qp.b.size else 0.0)
    nk = N.shape[1]
    if penalty(qp, np.zeros(nk)) == 0.0:  # u0 in the feasible set: done (6.2.1)
        return EPAResult(np.clip(u0, umin, umax), "solved", 0, 0, 0, 0.0, np.zeros(nk), u0)

    f_offset = max(0.0, -qp.c0) + opts.f_offset  # f+ = f + f_offset >= opts.f_offset > 0 since f >= c0

    def f_plus(x):
        return qp.f(x) + f_offset

    # step 3): initial x and alpha (6.3.5)
    if alpha_start > 0 and x_start is not None and np.shape(x_start) == (nk,):
        x = opts.hot_shrink * np.asarray(x_start, dtype=float)
        alpha = max(opts.hot_alpha_factor * alpha_start, opts.hot_alpha_min)
        alpha_ok = max(opts.alpha_init, 2.0 * alpha)
    else:
        x = np.zeros(nk)
        alpha_ok = opts.alpha_init
        alpha = min(0.5 * alpha_ok, penalty(qp, x) / f_plus(x))  # (6.43) evaluated at x_alpha0 = 0
    history = [x]
    path = []
    newton_total, converged, iterations = 0, False, 0
    while iterations < opts.max_iter:  # step 4)
        iterations += 1
        xn, success = x, False
        for _ in range(opts.newton_steps):  # 4.1) Newton steps for the current alpha
            p = newton_direction(qp, xn, alpha, opts.kappa_max)
            newton_total += 1
            if p is None:
                break
            xn = xn + p
            if np.linalg.norm(penalty_gradient(qp, xn, alpha)) < opts.grad_tol * scale:
                success = True
                break
        if record_path:
            path.append({"alpha": alpha, "x": xn.copy(), "success": success})
        if success:  # 4.2) reduce alpha (6.43)
            x, alpha_ok = xn, alpha
            alpha = max(min(0.5 * alpha, penalty(qp, x) / f_plus(x)), np.finfo(float).tiny)
        else:  # 4.2) increase alpha towards the last successful value (6.44)
            alpha = 0.5 * (alpha_ok + alpha)
        # 4.3) stopping criteria: the exterior path has reached Psi, or minimum progress over the last N
        # successful iterations (a failed one leaves x unchanged and says nothing about progress)
        if success:
            history.append(x)
        if success and _converged(qp, x, history, opts, scale):
            converged = True
            break
    return _finish(qp, u0, N, x, alpha_ok, iterations, newton_total, converged, scale, W, B, v, G_B, G_v, umin, umax,
                   A_in, b_in, k, infeasible, opts, path)


def _converged(qp: NullspaceQP, x, history, opts: EPAOptions, scale: float) -> bool:
    """Stopping test after a successful iteration (6.3.1). Besides the minimum progress over the last
    N iterations we stop when x violates (6.9b) by at most violation_tol * scale: a minimiser of
    P_alpha that is feasible to this accuracy is x*_Q to the same accuracy, and continuing would only
    drive alpha below rounding level where V(x) is decided by rounding noise."""
    if (qp.A @ x - qp.b).max(initial=0.0) <= opts.violation_tol * scale:
        return True
    if len(history) <= opts.progress_window:
        return False
    return bool(np.abs(x - history[-1 - opts.progress_window]).max() <= opts.progress_tol * scale)



def _fixed_box_rows(qp: NullspaceQP, S, fixed) -> None:
    """A box row with both sides N_i x <= b_i and -N_i x <= b_j in S (lb = ub) becomes one equality row
    (the upper side, marked in ``fixed``: its multiplier may have either sign)."""
    m = qp.m
    side = np.full(2 * m, -1)
    box = qp.kept < 2 * m
    side[qp.kept[box]] = np.flatnonzero(box)
    both = (side[:m] >= 0) & (side[m:] >= 0)
    both[both] = S[side[:m][both]] & S[side[m:][both]]
    S[side[m:][both]] = False
    fixed[side[:m][both]] = True

def _least_norm_factor(A_S):
    """Cholesky factor of A_S A_S', or of A_S A_S' + POLISH_SHIFT max_i (A_S A_S')_ii I when the active rows
    are dependent (the plain factorisation fails); None if both fail."""
    K = A_S @ A_S.T
    try:
        return np.linalg.cholesky(K)
    except np.linalg.LinAlgError:
        pass
    shift = POLISH_SHIFT * max(float(np.diag(K).max(initial=0.0)), np.finfo(float).tiny)
    try:
        return np.linalg.cholesky(K + shift * np.eye(K.shape[0]))
    except np.linalg.LinAlgError:
        return None


def certificate_threshold(opts: EPAOptions, scale: float, umin, umax, b_in) -> float:
    """Largest violation of (6.9c) the certificate accepts: POLISH_TOL times the scale of the data
    (1 + max |umin|, |umax|, |b_in| over the finite entries: the problem's own units, not the distance of
    u0 from the constraints that ``scale`` measures), plus the rounding of r = A x - b, POLISH_ROUNDING
    eps scale (u = u0 + N x loses the digits of |u0| when u0 lies far outside the box)."""
    data = [np.abs(a[np.isfinite(a)]) for a in (np.asarray(umin), np.asarray(umax), np.asarray(b_in))]
    data_scale = 1.0 + max((float(a.max()) for a in data if a.size), default=0.0)
    return POLISH_TOL * data_scale + POLISH_ROUNDING * np.finfo(float).eps * scale


def certified_optimum(qp: NullspaceQP, x, threshold: float):
    """x*_Q certified from the end x of a "solved" exterior path, or None (our addition to step 5).
    x_alpha only tends to x*_Q as alpha -> 0, and the stop tests, made in the nullspace coordinates, can
    end the path at a point of Psi away from x*_Q (a small alpha passes the gradient test of step 4.2
    far from the minimiser of P_alpha). The alpha -> 0 limit of the Newton point on the rows S violated
    or active to ``threshold`` at x (:func:`low_rank_newton_point`), x_S = A_S' w with (A_S A_S') w =
    b_S, minimises f = x'x + c0 (Q = I, c = 0) on A_S x = b_S with multipliers -2 w; it is x*_Q when
    the KKT conditions hold: w <= 0 (multipliers >= 0, to POLISH_SIGN_TOL of max |w|) and
    A x_S <= b + threshold. Rows whose multiplier has the wrong sign leave S and rows violated at x_S
    join it, for up to POLISH_PASSES; a box row with both sides in S (lb = ub) is one equality row."""
    S = qp.A @ x - qp.b > -threshold
    fixed = np.zeros_like(S)
    for _ in range(POLISH_PASSES):
        _fixed_box_rows(qp, S, fixed)
        A_S, b_S = qp.A[S], qp.b[S]
        L = _least_norm_factor(A_S)
        if L is None:
            return None
        w = sla.cho_solve((L, True), b_S)
        x_S = A_S.T @ w
        r = qp.A @ x_S - qp.b
        if r.max(initial=0.0) > threshold:  # one step of iterative refinement (rounding in A_S A_S')
            w += sla.cho_solve((L, True), b_S - A_S @ x_S)
            x_S = A_S.T @ w
            r = qp.A @ x_S - qp.b
        wrong_sign = (w > POLISH_SIGN_TOL * np.abs(w).max(initial=0.0)) & ~fixed[S]
        if not wrong_sign.any() and r.max(initial=0.0) <= threshold:
            return x_S
        S[np.flatnonzero(S)[wrong_sign]] = False
        S |= r > threshold
    return None


def _finish(qp, u0, N, x, alpha_ok, iterations, newton_total, converged, scale, W, B, v, G_B, G_v, umin, umax,
            A_in, b_in, k, infeasible, opts, path) -> EPAResult:
    """Step 5): result and infeasibility handling."""
    u_E = u0 + N @ x  # (6.6)
    violation = max(0.0, float((qp.A @ x - qp.b).max(initial=0.0)))
    u = np.clip(u_E, umin, umax)  # (6.15)
    gp_iterations = 0
    if violation <= opts.feas_tol * scale:
        status = "solved" if converged else "max_iter"
        if converged:
            x_S = certified_optimum(qp, x, certificate_threshold(opts, scale, umin, umax, b_in))
            if x_S is None:
                status = "numerical_error"
            else:
                u_E = u0 + N @ x_S
                u = np.clip(u_E, umin, umax)
    else:
        status = "infeasible" if converged else "max_iter"
        G_B = B if G_B is None else np.asarray(G_B, dtype=float)
        if k > 0 and (infeasible == "gradient_projection"
                      or (infeasible == "auto" and not equal_singular_values(G_B, opts.equal_sv_tol))):
            G_v = v if G_v is None else np.asarray(G_v, dtype=float)
            u, gp_iterations, gp_converged = gradient_projection(G_B.T @ G_B, -G_B.T @ G_v, u, umin, umax, k, opts)
            if not gp_converged:
                status = "max_iter"
    return EPAResult(u, status, iterations, gp_iterations, newton_total, alpha_ok, x, u_E, path)
