"""Dynamic allocation (section 2.1.7, (2.30)-(2.33); chapter 7's allocator (7.27)-(7.30)).

The dynamic allocator (2.30) adds integral action in the nullspace of B,

    dw/dt = -K N' W u,    u = y_c + N w,                                    (2.30)

and converges, for a constant controller output y_c, to the minimiser (2.32) of (2.33)
(u'Wu over the solutions of B u = B y_c). Two discrete-time forms are provided:

:class:`DynamicAllocator` (``alloc(v)``, the form of the allocator interface). Each call solves

    min_u ||W1 (u - us)||^2 + ||W2 (u - u(t - T))||^2 + gamma ||Wv (B u - v)||^2,  umin <= u <= umax,

with us = S v (or the problem's up when S is not given) and u(t - T) the previous result. Without
saturation this is the backward-Euler step of (2.30) with W = W1'W1, y_c = B^+ v and
K = (T N'W2'W2 N)^{-1}: in nullspace coordinates w = N'u (N orthonormal) its stationarity
condition is N'W u + (K T)^{-1} (w - w(t - T)) = 0. Pass ``K`` and ``T`` to get exactly that
W2 (W2 = (K T)^{-1/2} N'), or any W2 (p x m) directly. The steady state for constant v is
argmin ||W1 (u - us)|| s.t. B u = v, i.e. (2.32)-(2.33); W2 -> 0 gives the static solution.
Actuator bounds are enforced as hard constraints (the QP is solved by the WLS active set of
:mod:`solvers.wls`, hot-started), B u = v through the gamma term of (6.1) as for WLS - or with
exact priority (``priority="exact"``, the SLS method). Statuses as for WLS and SLS
(``AllocationProblem.checked_status``: "solved", "infeasible" with a certificate, else "inexact").

:class:`NullspaceAllocator` (``alloc(y_c)``, the form of chapter 7): the controller supplies the
whole input vector y_c (7.22), (7.26); the allocator state w follows (2.30a)/(7.29) exactly
(zero-order hold over the sample time T: w+ = e^{-MT} (w - w_inf) + w_inf with M = K N'W N and
w_inf = -(N'WN)^{-1} N'W y_c) and u = y_c + N w (7.27), clipped to the box. The weight W (7.30)
and the nullspace basis N (7.28) may change from call to call.
"""

from __future__ import annotations

import copy
import time

import numpy as np
from scipy.linalg import cho_factor, cho_solve, expm, null_space

from solvers._common import (
    certified_unattainable,
    check_problem,
    iteration_limit,
    positive_number,
    start_point,
    take_options,
)
from solvers.wls import active_set_lsq, min_norm_lsq, sls_phase2
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError, NonFiniteError, NotConvexError
from workbench.qp import Status

__all__ = ["DynamicAllocator", "dynamic_allocate", "NullspaceAllocator"]


def _matrix(name: str, value, rows: int | None, cols: int) -> np.ndarray:
    M = np.asarray(value, dtype=float)
    if M.ndim == 1 and rows in (None, cols):
        M = np.diag(M)
    if M.ndim != 2 or M.shape[1] != cols or (rows is not None and M.shape[0] != rows):
        expected = f"({rows}, {cols})" if rows is not None else f"(p, {cols})"
        raise DimensionError(f"{name}: expected shape {expected}, got {M.shape}")
    if not np.isfinite(M).all():
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    return M


def _gain(name: str, K, size: int) -> np.ndarray:
    """K > 0 as a (size, size) matrix (a scalar means K I)."""
    K = np.asarray(K, dtype=float)
    K = K * np.eye(size) if K.ndim == 0 else _matrix(name, K, size, size)
    if not np.isfinite(K).all():
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    if not np.allclose(K, K.T) or np.linalg.eigvalsh(0.5 * (K + K.T))[0] <= 0:
        raise NotConvexError(f"{name}: expected a symmetric positive definite gain")
    return 0.5 * (K + K.T)


def nullspace_basis(B: np.ndarray) -> np.ndarray:
    """Orthonormal N with span(N) = Nr(B) (definition (1.2))."""
    return null_space(B)


_OPTIONS = {"W1": None, "W2": None, "S": None, "K": None, "T": None, "u0": None, "gamma": None,
            "max_iter": 100, "priority": "weighted", "hot_start": True}


class DynamicAllocator:
    """Dynamic allocation (2.30)-(2.33) as a stateful allocator keeping u(t - T) (module docstring).

    Parameters
    ----------
    prob : the allocation problem (B, box, Wv, gamma; Wu is the default W1, up the default us).
    W1 : (m, m) weight of the distance to the static target us (W = W1'W1 in (2.30), (2.33)).
    W2 : (p, m) weight of the change u - u(t - T). Default identity, unless K and T are given.
    S : (m, k) static target map us = S v; default: us = prob.up.
    K, T : gain (scalar or (m-k, m-k), K > 0) and sample time of (2.30); they set
        W2 = (K T)^{-1/2} N' with N = scipy.linalg.null_space(B) (orthonormal; recomputed when B
        changes). Mutually exclusive with W2.
    u0 : initial u(t - T); default none: the first call is the static allocation (no W2 term).
    gamma : override of prob.gamma. max_iter : active-set limit.
    priority : "weighted" (the gamma term of (6.1)) or "exact" (B u = v first, as SLS).
    hot_start : start the active set from the previous u and working set.
    """

    def __init__(self, prob: AllocationProblem, **options) -> None:
        check_problem("DynamicAllocator", prob)
        opts = take_options("DynamicAllocator", options, _OPTIONS)
        m, k = prob.m, prob.k
        if opts["priority"] not in ("weighted", "exact"):
            raise InvalidValueError(f"priority: expected 'weighted' or 'exact', got {opts['priority']!r}")
        self.priority = opts["priority"]
        self.hot_start = bool(opts["hot_start"])
        self.gamma = prob.gamma if opts["gamma"] is None else positive_number("gamma", opts["gamma"])
        self.max_iter = iteration_limit(opts["max_iter"])
        self.W1 = prob.Wu if opts["W1"] is None else _matrix("W1", opts["W1"], m, m)
        if np.linalg.matrix_rank(self.W1) < m:
            raise NotConvexError("W1: expected a full-rank weighting matrix")
        if opts["K"] is not None or opts["T"] is not None:
            if opts["W2"] is not None:
                raise ArgumentTypeError("DynamicAllocator: give either W2 or (K, T), not both")
            if opts["K"] is None or opts["T"] is None:
                raise ArgumentTypeError("DynamicAllocator: K and T must be given together")
            T = positive_number("T", opts["T"])
            K = _gain("K", opts["K"], m - np.linalg.matrix_rank(prob.B))
            vals, vecs = np.linalg.eigh(K * T)
            self._gain_root = (vecs / np.sqrt(vals)) @ vecs.T  # (K T)^(-1/2); W2 follows B's nullspace
        else:
            self._gain_root = None
            self.W2 = np.eye(m) if opts["W2"] is None else _matrix("W2", opts["W2"], None, m)
        self.S = None if opts["S"] is None else _matrix("S", opts["S"], m, k)
        self.u_prev = None if opts["u0"] is None else start_point(prob, opts["u0"], None)[0]
        self._ws = np.zeros(m)
        self._set_problem(prob)

    def _set_problem(self, prob: AllocationProblem) -> None:
        self.prob = prob
        if self._gain_root is not None:
            N = nullspace_basis(prob.B)
            if N.shape[1] != self._gain_root.shape[0]:
                raise DimensionError(f"B: the nullspace dimension changed to {N.shape[1]}; K is "
                                     f"{self._gain_root.shape[0]} x {self._gain_root.shape[0]}")
            self.W2 = self._gain_root @ N.T
        Q1 = self.W1.T @ self.W1
        self._Q1 = Q1
        self._Q2 = self.W2.T @ self.W2
        # ||W1(u-us)||^2 + ||W2(u-up)||^2 = ||L'(u - c)||^2 + const with Q = L L', c = Q^-1 (Q1 us + Q2 up)
        self._L = {False: np.linalg.cholesky(Q1), True: np.linalg.cholesky(Q1 + self._Q2)}
        sg = np.sqrt(self.gamma)
        self._top = sg * (prob.Wv @ prob.B)
        self._A = {memory: np.vstack([self._top, L.T]) for memory, L in self._L.items()}
        self._sWv = sg * prob.Wv

    def reset(self, u0=None) -> None:
        """Set u(t - T) (None: the next call is static) and clear the working set."""
        self.u_prev = None if u0 is None else start_point(self.prob, u0, None)[0]
        self._ws = np.zeros(self.prob.m)

    def target(self, v: np.ndarray) -> np.ndarray:
        """us = S v, or up."""
        return self.prob.up if self.S is None else self.S @ v

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        if B is not None or umin is not None or umax is not None:
            self._set_problem(self.prob.with_data(B, umin, umax))
        prob = self.prob
        v = prob.check_v(v)
        memory = self.u_prev is not None
        t0 = time.perf_counter()
        us = self.target(v)
        L = self._L[memory]
        centre = cho_solve((L, True), self._Q1 @ us + (self._Q2 @ self.u_prev if memory else 0.0),
                           check_finite=False)
        if self.hot_start and memory:
            u, ws = start_point(prob, self.u_prev, self._ws)
        else:
            u, ws = start_point(prob, None, None)
        if self.priority == "weighted":
            b = np.concatenate([self._sWv @ v, L.T @ centre])
            iterations, converged = active_set_lsq(self._A[memory], b, prob.umin, prob.umax, u, ws, self.max_iter)
        else:
            iterations, converged = self._exact(prob, v, L, centre, u, ws)
        elapsed = time.perf_counter() - t0
        self.u_prev, self._ws = u.copy(), ws.copy()
        if not converged:
            status = Status.MAX_ITER
        elif self.priority == "weighted" and certified_unattainable(prob, u, v, self.gamma,
                                                                    _max_cost(L, centre, prob)):
            status = Status.INFEASIBLE
        else:  # the residual decides (AllocationResult.build): a finite gamma, or the exact priority's phase 1
            status = Status.INEXACT
        return AllocationResult.build(prob, v, u, method="dynamic", status=status, iterations=iterations,
                                      solve_time=elapsed, info={"target": us, "working_set": ws.astype(int)})

    def _exact(self, prob, v, L, centre, u, ws):
        """Exact priority: phase 1 min ||Wv(Bu - v)|| over the box, phase 2 the combined cost
        ||L'(u - centre)||^2 on its minimisers (the SLS method of solvers.wls)."""
        A, b = prob.Wv @ prob.B, prob.Wv @ v
        it1, ok1 = active_set_lsq(A, b, prob.umin, prob.umax, u, ws, self.max_iter,
                                  lsq=min_norm_lsq)
        if not ok1:
            return it1, False
        proxy = copy.copy(prob)
        proxy.W = L @ L.T
        proxy.up = centre
        it2, ok2 = sls_phase2(proxy, u, ws, A @ u - b, self.max_iter)
        return it1 + it2, ok2


def _max_cost(L: np.ndarray, centre: np.ndarray, prob: AllocationProblem) -> float:
    """Upper bound of ||L'(u - centre)||^2 over the box (for the attainability certificate)."""
    far = np.maximum(np.abs(prob.umin - centre), np.abs(prob.umax - centre))
    return float(np.sum(L * L) * (far @ far))


def dynamic_allocate(prob: AllocationProblem, v, u_prev=None, **options) -> AllocationResult:
    """One step of :class:`DynamicAllocator` from the previous command ``u_prev`` (None: static)."""
    check_problem("dynamic_allocate", prob)
    return DynamicAllocator(prob, u0=u_prev, **options)(v)


class NullspaceAllocator:
    """The dynamic allocator of (2.30) and chapter 7 ((7.27)-(7.29)), fed the controller's y_c.

    Parameters
    ----------
    prob : gives the box and the default B whose nullspace N spans (for chapter 7: the dc gain P*).
    T : sample time (> 0) of the exact zero-order-hold discretisation.
    K : gain, scalar or (r, r), K > 0 (Table 7.3: K = 1).
    W : (m, m) weight (or its diagonal) of (2.30); default prob.W. May be given per call ((7.30)).
    N : (m, r) nullspace basis; default the orthonormal basis of Nr(prob.B). May change per call (7.28).
    """

    def __init__(self, prob: AllocationProblem, T, K=1.0, W=None, N=None) -> None:
        check_problem("NullspaceAllocator", prob)
        self.prob = prob
        self.T = positive_number("T", T)
        self.N = nullspace_basis(prob.B) if N is None else _matrix("N", N, prob.m, np.shape(N)[-1])
        self.K = _gain("K", K, self.N.shape[1])
        self.W = prob.W if W is None else _matrix("W", W, prob.m, prob.m)
        self.w = np.zeros(self.N.shape[1])

    def reset(self, w=None) -> None:
        """Set the allocator state (default: zero), e.g. when the nullspace basis N changes meaning."""
        w = np.zeros(self.w.size) if w is None else np.asarray(w, dtype=float).reshape(-1)
        if w.shape != self.w.shape:
            raise DimensionError(f"w: expected shape {self.w.shape}, got {w.shape}")
        if not np.isfinite(w).all():
            raise NonFiniteError("w: expected finite entries, found NaN or inf")
        self.w = w.copy()

    def __call__(self, yc, *, W=None, N=None) -> AllocationResult:
        m = self.prob.m
        yc = np.asarray(yc, dtype=float)
        if yc.shape != (m,):
            raise DimensionError(f"yc: expected shape ({m},), got {yc.shape}")
        if not np.isfinite(yc).all():
            raise NonFiniteError("yc: expected finite entries, found NaN or inf")
        if W is not None:
            self.W = _matrix("W", W, m, m)
        if N is not None:
            N = _matrix("N", N, m, np.shape(N)[-1])
            if N.shape[1] != self.w.size:
                raise DimensionError(f"N: expected {self.w.size} columns (the allocator state), got {N.shape[1]}")
            self.N = N
        t0 = time.perf_counter()
        NtWN = self.N.T @ self.W @ self.N
        # one nullspace direction (chapter 7): the matrix exponential is a scalar one
        E = np.exp(-(self.K * NtWN) * self.T) if NtWN.size == 1 else expm(-(self.K @ NtWN) * self.T)
        # dw/dt = -K N'W (N w + yc) = -K N'WN (w - w_inf): exact over a sample with yc held constant;
        # w_inf gives the steady state (2.32) for this yc.
        w_inf = -cho_solve(cho_factor(NtWN), self.N.T @ (self.W @ yc))
        self.w = E @ (self.w - w_inf) + w_inf
        u_free = yc + self.N @ self.w
        u = np.clip(u_free, self.prob.umin, self.prob.umax)
        elapsed = time.perf_counter() - t0
        status = Status.SOLVED if np.array_equal(u, u_free) else Status.INEXACT  # clipped: the check decides
        return AllocationResult.build(self.prob, self.prob.B @ yc, u, method="dynamic_nullspace", status=status,
                                      solve_time=elapsed, info={"w": self.w.copy(), "unsaturated_u": u_free})
