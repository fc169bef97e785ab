"""Active-set weighted least squares (WLS, section 2.1.6 and (6.1)) and sequential least squares.

``wls`` solves problem (6.1) (the mixed optimisation problem (2.28) with 2-norms)

    min_u ||Wu (u - up)||^2 + gamma ||Wv (B u - v)||^2   s.t.  umin <= u <= umax

with the active-set method of QCAT's ``wls_alloc`` (Haerkegaard [6]): the problem is written as a
bounded least-squares problem min ||A u - b|| with A = [sqrt(gamma) Wv B; Wu] and
b = [sqrt(gamma) Wv v; Wu up]; each iteration solves the least-squares problem of the free
variables, either takes the full step (and then frees the bound with the most negative Lagrange
multiplier, or stops when none is negative) or moves to the first bound it meets and adds it to the
working set. Iterates stay in the box, so a result stopped by the iteration limit (status
``"max_iter"``) is still a feasible u. Working-set syntax as in QCAT: ``-1`` at umin, ``+1`` at umax,
``0`` free. The iteration count is QCAT's (number of working-set changes + 1).

``sls`` solves the sequential problem of QCAT's ``sls_alloc`` - (2.26) then (2.27) with exact
priority of the allocation error over the control effort:

    phase 1:  M = argmin_{u in box} ||Wv (B u - v)||
    phase 2:  min_{u in M} ||Wu (u - up)||,   i.e.  min ||Wu (u - up)|| s.t. B u = B u1, u in box,

since every minimiser of phase 1 produces the same B u (Wv has full rank). Phase 1 is a bounded
least-squares active set with minimum-norm steps (rank-revealing, so coplanar columns are fine).
Phase 2 keeps the actuators whose phase-1 multiplier is non-zero on their bounds (they are fixed on
all of M) and runs a primal active set for the equality-constrained problem of the others, whose
working set is kept linearly independent (the free columns of B keep full row rank; a bound met by
a step is always independent of the working set), so its multipliers are unique even where QCAT's
would be ambiguous (more than m - k saturated actuators, the usual case for unattainable v).

Multipliers count as negative below minus a rounding-error bound of A'(b - A u)
(8 eps |A|'(|b| + |A| max|u|)); QCAT's absolute -eps is below the rounding noise once gamma is
large, and with a hot start a too-large relative tolerance stopped early in a test, so the bound is
derived rather than tuned.

Statuses (``AllocationProblem.checked_status``): WLS minimises a penalty, so B u = v only up to the
gamma-induced miss. The converged result is "solved" when ||B u - v||_inf is within SOLVED_RTOL of
the scale, "infeasible" when v is shown outside the AMS, and "inexact" otherwise (the finite gamma's
miss on a v that may be attainable: at gamma = 1e6 about 1e-4 of the scale on the hover's B).
WLS's own certificate enters as its claim: if gamma ||Wv (B u - v)||^2 exceeds the largest control
cost ||Wu (u - up)||^2 over the box (bounded by ||Wu||_F^2 max ||u - up||^2), no u in the box can
reach v (the WLS optimum is at most the cost of any exact solution); the check then confirms it with
a separating direction (the residual of a WLS optimum at large gamma is nearly the least-squares
compromise's, the exact one). SLS's phase 1 is that compromise, so its "infeasible" is certified by
its residual; a miss the check cannot certify is "inexact".
"""

from __future__ import annotations

import copy
import time

import numpy as np
from scipy.linalg import get_lapack_funcs

from solvers._common import (
    certified_unattainable,
    check_problem,
    iteration_limit,
    max_control_cost,
    positive_number,
    start_point,
    take_options,
)
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.qp import Status

__all__ = ["wls", "sls", "WLSAllocator", "active_set_lsq"]

#: QCAT's default iteration limit (imax) of wls_alloc and sls_alloc.
DEFAULT_MAX_ITER = 100

_gels, _gelsy, _gelsy_lwork = get_lapack_funcs(("gels", "gelsy", "gelsy_lwork"), dtype=np.float64)
_GELSY_LWORK: dict[tuple[int, int], int] = {}
_EPS = float(np.finfo(float).eps)


def _full_rank_lsq(A: np.ndarray, d: np.ndarray) -> np.ndarray:
    """argmin ||A p - d|| for A of full column rank (LAPACK gels: Householder QR)."""
    _, x, info = _gels(A, d)
    if info != 0:
        raise np.linalg.LinAlgError("least-squares matrix is rank deficient")
    return x[: A.shape[1]]


def min_norm_lsq(A: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares solution of any rank (LAPACK gelsy: QR with column pivoting and
    a complete orthogonal factorisation; rank cut at 1e-12 relative), as QCAT's coplanar-safe SLS."""
    k, n = A.shape
    lwork = _GELSY_LWORK.get((k, n))
    if lwork is None:
        lwork = _GELSY_LWORK[(k, n)] = int(_gelsy_lwork(k, n, 1, 1e-12)[0])
    rhs = np.zeros((max(k, n), 1))
    rhs[:k, 0] = d
    x, info = _gelsy(A, rhs, np.zeros(n, dtype=np.int32), 1e-12, lwork)[1::3]
    if info != 0:
        raise np.linalg.LinAlgError(f"gelsy failed with info = {info}")
    return x[:n, 0]


def _step_tolerance(lb, ub) -> float:
    """Step components below this are rounding noise (they would make degenerate zero steps)."""
    return 1e-13 * max(1.0, float(np.max(ub - lb)))


def _ratio_test(u, p, lb, ub, idx, ptol):
    """Largest step alpha <= 1 along p keeping the free variables ``idx`` in [lb, ub]; returns
    (alpha, blocking index or -1, side +1/-1). Components |p_i| <= ptol are rounding noise.
    Plain floats: for the handful of actuators this beats vectorised NumPy by a wide margin."""
    alpha, j, side = 1.0, -1, 0.0
    ul, pl, lbl, ubl = u.tolist(), p.tolist(), lb.tolist(), ub.tolist()
    for i in idx.tolist():
        pi = pl[i]
        if pi < -ptol:
            step, s = (lbl[i] - ul[i]) / pi, -1.0
        elif pi > ptol:
            step, s = (ubl[i] - ul[i]) / pi, 1.0
        else:
            continue
        if step < alpha:
            alpha, j, side = step, i, s
    return max(alpha, 0.0), j, side


class _MultiplierTolerance:
    """Rounding-error bound 8 eps |A|'(|b| + |A| max|u|) of the multipliers A'(b - A u) over the box
    (QCAT: eps, absolute, which is below the rounding noise once gamma is large and would let noise
    drop bounds). The part that does not depend on b is computed once per A and box."""

    def __init__(self, A, lb, ub) -> None:
        self.bound = np.maximum(np.abs(lb), np.abs(ub))
        self.absAT = np.abs(A).T
        self.fixed = self.absAT @ (self.absAT.T @ self.bound)

    def refresh(self, A) -> None:
        """The same bound for a new A of the same shape and the same box (in place)."""
        np.abs(A.T, out=self.absAT)
        self.fixed = self.absAT @ (self.absAT.T @ self.bound)

    def __call__(self, b) -> float:
        return 8.0 * _EPS * float((self.absAT @ np.abs(b) + self.fixed).max())


def _leaving_bound(lam: np.ndarray, tol: float, bland: bool) -> int:
    """The bound to free: the most negative multiplier (QCAT), or once zero-length steps have
    occurred the lowest-index negative one (Bland's rule, against cycling at degenerate points);
    -1 when none is below -tol."""
    if bland:
        negative = (lam < -tol).nonzero()[0]
        return int(negative[0]) if negative.size else -1
    i = int(lam.argmin())
    return i if lam[i] < -tol else -1


def active_set_lsq(A, b, lb, ub, u, ws, max_iter, lsq=_full_rank_lsq, ptol=None, tolerance=None):
    """Bounded least squares min ||A u - b|| s.t. lb <= u <= ub by the active set of wls_alloc.

    ``u`` (feasible, consistent with the working set ``ws``) and ``ws`` are updated in place.
    Returns (iterations, converged). ``lsq(A_free, d)`` solves the free variables' subproblem;
    ``ptol`` (default from the box) is the step size treated as rounding noise; ``tolerance`` a
    cached :class:`_MultiplierTolerance` of (A, lb, ub).
    """
    m = u.size
    d = b - A @ u
    free = ws == 0
    if ptol is None:
        ptol = _step_tolerance(lb, ub)
    tol = (tolerance or _MultiplierTolerance(A, lb, ub))(b)
    stuck = lb == ub  # never freed: they cannot move either way
    zero_steps = 0
    for it in range(1, max_iter + 1):
        idx = free.nonzero()[0]
        p = np.zeros(m)
        if idx.size:
            p[idx] = lsq(A[:, idx], d)
        u_new = u + p  # fixed variables sit exactly on their bounds with p = 0
        if np.count_nonzero(u_new < lb) or np.count_nonzero(u_new > ub):  # cheaper than (... | ...).any() at m = 4
            alpha, j, side = _ratio_test(u, p, lb, ub, idx, ptol)
            if j >= 0:  # move to the first bound met and add it to the working set
                zero_steps += alpha == 0.0
                u += alpha * p
                np.clip(u, lb, ub, out=u)  # rounding in u + alpha p may overshoot other bounds by an ulp
                ws[j] = side
                free[j] = False
                u[j] = ub[j] if side > 0 else lb[j]  # exactly on the bound, no drift
                d = b - A @ u
                continue
            np.clip(u_new, lb, ub, out=u_new)  # the violations were rounding noise
        u[:] = u_new
        d = b - A @ u
        lam = ws * (A.T @ d)
        lam[stuck] = 0.0
        i = _leaving_bound(lam, tol, zero_steps >= 2)
        if i < 0:
            return it, True
        ws[i] = 0.0
        free[i] = True
    return max_iter, False


# --- WLS -------------------------------------------------------------------------------------------------


def _wls_matrices(prob: AllocationProblem, gamma: float):
    """A = [sqrt(gamma) Wv B; Wu] and the constant lower part Wu up of b."""
    sg = np.sqrt(gamma)
    A = np.vstack([sg * (prob.Wv @ prob.B), prob.Wu])
    return A, prob.Wu @ prob.up, sg


def _wls_result(prob, v, u, ws, iterations, converged, elapsed, gamma, control_bound):
    """The result of (6.1): "max_iter" unless converged; else the status of the residual (module
    docstring), with the gamma certificate of :func:`solvers._common.certified_unattainable`."""
    if not converged:
        status = Status.MAX_ITER
    elif certified_unattainable(prob, u, v, gamma, control_bound):
        status = Status.INFEASIBLE
    else:
        status = Status.INEXACT
    return AllocationResult.build(prob, v, u, method="wls", status=status, iterations=iterations,
                                  solve_time=elapsed, info={"working_set": ws.astype(int), "gamma": gamma})


_WLS_OPTIONS = {"gamma": None, "u0": None, "ws0": None, "max_iter": DEFAULT_MAX_ITER}


def wls(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Active-set WLS allocation of (6.1) with QCAT ``wls_alloc`` semantics (module docstring).

    Parameters
    ----------
    prob : the allocation problem; its ``gamma`` (default 1e6, QCAT's) weights the Wv term.
    v : (k,) demanded virtual control.
    gamma : optional override of ``prob.gamma``.
    u0 : (m,) initial point (clipped into the box); default the box centre (QCAT).
    ws0 : (m,) initial working set (-1 at umin, +1 at umax, 0 free); default empty.
    max_iter : iteration limit (QCAT's imax, default 100); reaching it gives status ``"max_iter"``.

    Returns
    -------
    AllocationResult with ``info["working_set"]`` (for a hot start) and ``info["gamma"]``.
    """
    check_problem("wls", prob)
    opts = take_options("wls", options, _WLS_OPTIONS)
    v = prob.check_v(v)
    gamma = prob.gamma if opts["gamma"] is None else positive_number("gamma", opts["gamma"])
    max_iter = iteration_limit(opts["max_iter"])
    u, ws = start_point(prob, opts["u0"], opts["ws0"])
    t0 = time.perf_counter()
    A, b_low, sg = _wls_matrices(prob, gamma)
    b = np.concatenate([sg * (prob.Wv @ v), b_low])
    iterations, converged = active_set_lsq(A, b, prob.umin, prob.umax, u, ws, max_iter)
    elapsed = time.perf_counter() - t0
    return _wls_result(prob, v, u, ws, iterations, converged, elapsed, gamma, None)


class WLSAllocator:
    """Stateful WLS allocator: ``alloc(v, B=None, umin=None, umax=None)``.

    With ``hot_start=True`` each call starts from the previous u and working set (QCAT's u0, W0),
    which in a closed loop usually needs one or two iterations. A new B or new bounds keep the
    working set; the previous u is clipped into the new box and working-set members are put on
    their new bounds. Options as for :func:`wls` (``gamma``, ``max_iter``, and ``u0``/``ws0`` for
    the first call).

    At the hover's size (k = 3, m <= 8) the active set runs as one compiled kernel
    (:func:`solvers.allocator_kernels.wls_active_set`, Householder steps where :func:`wls` calls
    LAPACK gels); the result is built by :func:`wls`'s own ``_wls_result`` (status included). The
    iterates equal those of :func:`active_set_lsq` up to rounding (tests/test_allocator_kernels.py).
    """

    def __init__(self, prob: AllocationProblem, hot_start: bool = True, **options) -> None:
        check_problem("WLSAllocator", prob)
        opts = take_options("WLSAllocator", options, _WLS_OPTIONS)
        self.hot_start = bool(hot_start)
        self.gamma = prob.gamma if opts["gamma"] is None else positive_number("gamma", opts["gamma"])
        self.max_iter = iteration_limit(opts["max_iter"])
        self._start = (opts["u0"], opts["ws0"])
        self._kernel = _wls_kernel(prob)
        self._set_problem(copy.copy(prob))  # its own copy: a new B replaces the copy's B in place
        self.u, self.ws = start_point(prob, *self._start)

    def _set_problem(self, prob: AllocationProblem, bounds_changed: bool = True) -> None:
        self.prob = prob
        if not bounds_changed and getattr(self, "_A", None) is not None:
            # only B changed: rewrite the top block of A (and the multiplier tolerance) in place
            if self._kernel is not None:  # the kernel writes A and computes its tolerance itself
                return
            np.matmul(self._WvT, prob.B, out=self._A[: prob.k])
            self._tolerance.refresh(self._A)
            return
        self._A, self._b_low, self._sg = _wls_matrices(prob, self.gamma)
        self._WvT = self._sg * prob.Wv
        self._tolerance = _MultiplierTolerance(self._A, prob.umin, prob.umax)
        if bounds_changed:
            self._control_bound = max_control_cost(prob)
            self._ptol = _step_tolerance(prob.umin, prob.umax)
            self._consistent = False  # the stored u, ws must be re-fitted to the new box

    def reset(self) -> None:
        """Forget the previous solution (the next call is a cold start)."""
        self.u, self.ws = start_point(self.prob, *self._start)
        self._consistent = True

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        if umin is not None or umax is not None:
            self._set_problem(self.prob.with_data(B, umin, umax))
        elif B is not None:  # only B: replaced in the allocator's own problem, no new problem each call
            self.prob.B = self.prob.check_B(B)
            self._set_problem(self.prob, bounds_changed=False)
        prob = self.prob
        v = prob.check_v(v)
        if not self.hot_start:
            u, ws = start_point(prob, *self._start)
        elif self._consistent:
            u, ws = self.u.copy(), self.ws.copy()
        else:
            u, ws = start_point(prob, self.u, self.ws)
        t0 = time.perf_counter()
        if self._kernel is not None:
            code, iterations, converged = self._kernel.wls_active_set(
                self._WvT, prob.B, prob.Wu, self._b_low, v, prob.umin, prob.umax, u, ws, self.max_iter, self._ptol,
                self._A)
            if code == self._kernel.RANK_DEFICIENT:
                raise np.linalg.LinAlgError("least-squares matrix is rank deficient")
        else:
            b = np.concatenate([self._WvT @ v, self._b_low])
            iterations, converged = active_set_lsq(self._A, b, prob.umin, prob.umax, u, ws, self.max_iter,
                                                   ptol=self._ptol, tolerance=self._tolerance)
        elapsed = time.perf_counter() - t0
        self.u, self.ws, self._consistent = u.copy(), ws.copy(), True
        return _wls_result(prob, v, u, ws, iterations, converged, elapsed, self.gamma, self._control_bound)


def _wls_kernel(prob: AllocationProblem):
    """The compiled-kernel module for problems of the hover's size (k = 3, m <= 8), None otherwise or
    without numba."""
    if prob.k != 3 or prob.m > 8:
        return None
    try:
        from solvers import allocator_kernels
    except ImportError:
        return None
    return allocator_kernels


# --- SLS -------------------------------------------------------------------------------------------------


def _row_basis(M: np.ndarray) -> np.ndarray:
    """Orthonormal rows spanning the row space of M (numerical rank by the SVD)."""
    if M.size == 0:
        return np.zeros((0, M.shape[1]))
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    rank = int(np.sum(sv > 1e-10 * sv[0])) if sv.size and sv[0] > 0 else 0
    return Vt[:rank]


def _independent_working_set(C: np.ndarray, ws: np.ndarray) -> None:
    """Free bounds from ``ws`` (in place) until the free columns of C have full row rank, so the
    working set of phase 2 (C x = c plus the bounds) is linearly independent."""
    r = C.shape[0]
    free = ws == 0
    rank = np.linalg.matrix_rank(C[:, free]) if free.any() else 0
    for i in np.flatnonzero(~free):
        if rank == r:
            return
        trial = free.copy()
        trial[i] = True
        new_rank = np.linalg.matrix_rank(C[:, trial])
        if new_rank > rank:
            free, rank = trial, new_rank
            ws[i] = 0.0


def _kkt_step(H, C, grad, idx):
    """Step p (on idx) and multipliers mu of min 1/2 p'Hp + grad'p s.t. C p = 0, p = 0 off idx."""
    nf, r = idx.size, C.shape[0]
    if nf <= r:  # C restricted to idx is square and regular: no room to move, p = 0 exactly
        Cf = C[:, idx]
        return np.zeros(nf), np.linalg.lstsq(Cf.T, -grad[idx], rcond=None)[0]
    kkt = np.zeros((nf + r, nf + r))
    kkt[:nf, :nf] = H[np.ix_(idx, idx)]
    kkt[:nf, nf:] = C[:, idx].T
    kkt[nf:, :nf] = C[:, idx]
    rhs = np.concatenate([-grad[idx], np.zeros(r)])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:  # rank lost to rounding: the minimum-norm KKT solution still works
        sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    return sol[:nf], sol[nf:]


def _equality_active_set(H, lin, C, lb, ub, x, ws, max_iter):
    """min 1/2 x'Hx + lin'x s.t. C x = C x(start), lb <= x <= ub: primal active set whose working set
    stays linearly independent (N&W-style; C has orthonormal rows). ``x``, ``ws`` updated in place;
    returns (iterations, converged)."""
    _independent_working_set(C, ws)
    ptol = _step_tolerance(lb, ub)
    grad = H @ x + lin
    tol = 1e-11 * max(1.0, float(np.abs(grad).max(initial=0.0)), float(np.abs(lin).max(initial=0.0)))
    zero_steps = 0
    for it in range(1, max_iter + 1):
        idx = (ws == 0).nonzero()[0]
        p = np.zeros_like(x)
        pf, mu = _kkt_step(H, C, grad, idx)
        p[idx] = pf
        x_new = x + p
        if ((x_new < lb) | (x_new > ub)).any():
            alpha, j, side = _ratio_test(x, p, lb, ub, idx, ptol)
            if j >= 0:
                zero_steps += alpha == 0.0
                x += alpha * p
                np.clip(x, lb, ub, out=x)
                ws[j] = side
                x[j] = ub[j] if side > 0 else lb[j]
                grad = H @ x + lin
                continue
            np.clip(x_new, lb, ub, out=x_new)
        x[:] = x_new
        grad = H @ x + lin
        lam = -ws * (grad + C.T @ mu)
        i = _leaving_bound(lam, tol, zero_steps >= 2)
        if i < 0:
            return it, True
        ws[i] = 0.0
    return max_iter, False


def sls_phase2(prob: AllocationProblem, u, ws, residual, max_iter):
    """Phase 2 of SLS on the minimiser set M of phase 1 (updates u, ws in place).

    A bound with a non-zero phase-1 multiplier holds for every point of M (for u' in M the phase-1
    gradient g satisfies g'(u' - u) = 0, and every term of that sum has the same sign), so those
    actuators stay fixed; the others move in the nullspace of their columns of B.
    """
    g = prob.B.T @ (prob.Wv.T @ residual)  # phase-1 gradient (halved) at u
    tol = 1e-9 * max(1.0, float(np.abs(prob.Wv @ prob.B).max()) * float(np.linalg.norm(residual)))
    movable = ~((ws != 0) & (np.abs(g) > tol)) & (prob.umin < prob.umax)
    R = np.flatnonzero(movable)
    if R.size == 0:
        return 1, True
    S = np.flatnonzero(~movable)
    W = prob.W
    H = W[np.ix_(R, R)]
    lin = W[np.ix_(R, S)] @ (u[S] - prob.up[S]) - H @ prob.up[R]
    C = _row_basis(prob.B[:, R])
    x, wsR = u[R].copy(), ws[R].copy()
    iterations, converged = _equality_active_set(H, lin, C, prob.umin[R], prob.umax[R], x, wsR, max_iter)
    u[R], ws[R] = x, wsR
    return iterations, converged


_SLS_OPTIONS = {"u0": None, "ws0": None, "max_iter": DEFAULT_MAX_ITER, "tol": 1e-9}


def sls(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Sequential least squares (QCAT ``sls_alloc``): (2.26) over the box, then (2.27) among its
    minimisers - the allocation error has exact priority over the control effort (module docstring).

    Parameters
    ----------
    prob : the allocation problem (``gamma`` is not used: the priority is exact).
    v : (k,) demanded virtual control.
    u0, ws0 : phase-1 start and working set (default: box centre, empty; QCAT).
    max_iter : iteration limit of each phase (default 100).
    tol : SLS claims "solved" when the phase-1 error ||Wv (B u - v)|| <= tol * max(1, ||Wv v||), else
        "infeasible"; the check decides (``AllocationProblem.checked_status``: "solved" within its
        tolerance, "infeasible" with a certificate - the phase-1 residual is one - else "inexact").

    Returns
    -------
    AllocationResult; ``iterations`` = phase 1 + phase 2, ``info`` has both and the working set.
    """
    check_problem("sls", prob)
    opts = take_options("sls", options, _SLS_OPTIONS)
    v = prob.check_v(v)
    max_iter = iteration_limit(opts["max_iter"])
    tol = positive_number("tol", opts["tol"])
    u, ws = start_point(prob, opts["u0"], opts["ws0"])
    t0 = time.perf_counter()
    A, b = prob.Wv @ prob.B, prob.Wv @ v
    it1, ok1 = active_set_lsq(A, b, prob.umin, prob.umax, u, ws, max_iter, lsq=min_norm_lsq)
    it2, ok2 = sls_phase2(prob, u, ws, A @ u - b, max_iter) if ok1 else (0, False)
    elapsed = time.perf_counter() - t0
    error = float(np.linalg.norm(A @ u - b))
    if not (ok1 and ok2):
        status = Status.MAX_ITER
    elif error > tol * max(1.0, float(np.linalg.norm(b))):
        status = Status.INFEASIBLE
    else:
        status = Status.SOLVED
    return AllocationResult.build(prob, v, u, method="sls", status=status, iterations=it1 + it2,
                                  solve_time=elapsed,
                                  info={"phase1_iterations": it1, "phase2_iterations": it2,
                                        "working_set": ws.astype(int), "weighted_error": error})
