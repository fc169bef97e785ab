"""Compiled kernels of the stateful allocators at hover size (k = 3 virtual controls, a few actuators).

In a 1 kHz loop with a new B_u(x) every step, the Python of the readable one-shot methods
(:mod:`solvers.pinv`, :mod:`solvers.wls`) costs more than their arithmetic: a 3 x 4 pseudoinverse is a
few hundred flops, its NumPy calls tens of microseconds. This module does the whole numerical part of
one step in one numba call each:

* :func:`redistribute` - WPINV (2.8b), RPINV (2.15)-(2.21) and ERPINV (section 5.2.1 steps 1-7) with
  diagonal W, by the same closed forms as :mod:`solvers.pinv` (the 3 x 3 cofactor solve of B_W B_W',
  the 1 x 1 / 2 x 2 Gram solves of (3.48), the priority transformation (5.16), (5.20));
* :func:`wls_active_set` - the active set of QCAT's wls_alloc on A = [sqrt(gamma) Wv B; Wu] with
  Householder least-squares steps (the plain path calls LAPACK gels, also Householder QR).

What stays outside: input checks and the result. The stateful allocators build their results with
the one-shot methods' own builders (``solvers.pinv._finish``, ``solvers.wls._wls_result``), so the
status rule has one home and the statuses are the plain path's by construction.

The kernels return a ``fallback`` code where the plain method would leave its closed forms (a nearly
singular Gram matrix, the SVD path, an iteration limit); the allocator then calls the plain method, so
those rare steps are the plain path's exactly. Elsewhere the results equal the plain path's up to
rounding (the summation order of BLAS against these loops; tests/test_allocator_kernels.py checks
1e-12 on thousands of hover-like problems).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["redistribute", "problem_data", "priority_tables", "wls_active_set", "OK", "FALLBACK", "RANK_DEFICIENT"]

#: Kernel return codes: the result is complete, or the plain method must decide this step.
OK, FALLBACK = 0, 1

#: solvers.pinv.RANK_RTOL: singular values below it (relative) count as zero; cond > 1 / RANK_RTOL is singular.
_RANK_RTOL = 1e-10


# --- pseudoinverse family ----------------------------------------------------------------------------------


@njit(cache=True)
def _solve3(M, r, out) -> bool:
    """out = M^-1 r for a symmetric 3 x 3 M by its cofactors (solvers.pinv._solve3, the same operations in
    the same order); False when det <= 1e-12 times the product of the diagonal (or NaN)."""
    a, b, c = M[0, 0], M[0, 1], M[0, 2]
    d, e, f = M[1, 1], M[1, 2], M[2, 2]
    r0, r1, r2 = r[0], r[1], r[2]
    ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * ca + b * cb + c * cc
    if not det > 1e-12 * a * d * f:
        return False
    cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
    out[0] = (ca * r0 + cb * r1 + cc * r2) / det
    out[1] = (cb * r0 + cd * r1 + ce * r2) / det
    out[2] = (cc * r0 + ce * r1 + cf * r2) / det
    return True


@njit(cache=True)
def _free_step(B, d, idx, n, target, delta) -> bool:
    """delta[:n] = W^-1/2 B_W^+ target on the n free columns idx[:n] (B_W = B[:, idx] W^-1/2, diagonal W):
    (2.8b) for n >= 3 (pinv._free_step3), the 1 x 1 / 2 x 2 Gram closed forms of (3.48) for n = 1, 2
    (pinv._free_step_few). False where the plain path would go to its SVD."""
    BW = np.empty((3, n))
    for j in range(n):
        for i in range(3):
            BW[i, j] = B[i, idx[j]] * d[idx[j]]
    if n >= 3:
        M = np.zeros((3, 3))
        for i in range(3):
            for l in range(3):
                s = 0.0
                for j in range(n):
                    s += BW[i, j] * BW[l, j]
                M[i, l] = s
        y = np.empty(3)
        if not _solve3(M, target, y):
            return False
        for j in range(n):
            delta[j] = d[idx[j]] * (BW[0, j] * y[0] + BW[1, j] * y[1] + BW[2, j] * y[2])
        return True
    r = np.empty(n)
    for j in range(n):
        r[j] = BW[0, j] * target[0] + BW[1, j] * target[1] + BW[2, j] * target[2]
    if n == 1:
        g = BW[0, 0] * BW[0, 0] + BW[1, 0] * BW[1, 0] + BW[2, 0] * BW[2, 0]
        if not g > 0:
            return False
        delta[0] = d[idx[0]] * (r[0] / g)
        return True
    a = BW[0, 0] * BW[0, 0] + BW[1, 0] * BW[1, 0] + BW[2, 0] * BW[2, 0]
    b = BW[0, 0] * BW[0, 1] + BW[1, 0] * BW[1, 1] + BW[2, 0] * BW[2, 1]
    c = BW[0, 1] * BW[0, 1] + BW[1, 1] * BW[1, 1] + BW[2, 1] * BW[2, 1]
    det = a * c - b * b
    if not det > 1e-12 * a * c:
        return False
    delta[0] = d[idx[0]] * ((c * r[0] - b * r[1]) / det)
    delta[1] = d[idx[1]] * ((a * r[1] - b * r[0]) / det)
    return True


@njit(cache=True)
def _condition(Bj, j) -> float:
    """2-norm condition number of the j x j B~_j, j = 1, 2 (pinv._condition's closed forms)."""
    if j == 1:
        return 1.0 if Bj[0, 0] != 0.0 else math.inf
    a, b, c, dd = Bj[0, 0], Bj[0, 1], Bj[1, 0], Bj[1, 1]
    det = abs(a * dd - b * c)
    if det == 0.0:
        return math.inf
    f = a * a + b * b + c * c + dd * dd
    s1_squared = 0.5 * (f + math.sqrt(max(f * f - 4.0 * det * det, 0.0)))
    return s1_squared / det


@njit(cache=True)
def _priority_step(B, idx, j, target, rows, rest, T_rest, N_T, delta, T_inv) -> bool:
    """ERPINV steps 2-5 for j = 1, 2 free actuators (pinv._priority_step): delta[:j] = N_T T^-1 target with
    T^-1 = [T_j T_{k-j}] of (5.16), T_j = (N_T - B~_{k-j}' T_{k-j}')' B~_j^-1; False when B~_j is singular
    (step 2: the RPINV step instead). rows/rest: the prioritised and the other components; T_rest (3, 3-j),
    N_T (j, 3) from pinv._priority_basis."""
    Bj = np.empty((j, j))
    for a in range(j):
        for b in range(j):
            Bj[a, b] = B[rows[a], idx[b]]
    if _condition(Bj, j) > 1.0 / _RANK_RTOL:
        return False
    rhs = np.empty((j, 3))  # N_T - B~_{k-j}' T_{k-j}'
    for a in range(j):
        for c in range(3):
            s = 0.0
            for q in range(3 - j):
                s += B[rest[q], idx[a]] * T_rest[c, q]
            rhs[a, c] = N_T[a, c] - s
    X = np.empty((j, 3))  # solves B~_j' X = rhs (LU with partial pivoting for j = 2, as LAPACK gesv)
    if j == 1:
        for c in range(3):
            X[0, c] = rhs[0, c] / Bj[0, 0]
    else:
        a11, a12, a21, a22 = Bj[0, 0], Bj[1, 0], Bj[0, 1], Bj[1, 1]  # entries of B~_j'
        swap = abs(a21) > abs(a11)
        if swap:
            a11, a12, a21, a22 = a21, a22, a11, a12
        factor = a21 / a11
        u22 = a22 - factor * a12
        for c in range(3):
            b1, b2 = (rhs[1, c], rhs[0, c]) if swap else (rhs[0, c], rhs[1, c])
            x2 = (b2 - factor * b1) / u22
            X[1, c] = x2
            X[0, c] = (b1 - a12 * x2) / a11
    for c in range(3):
        for q in range(3 - j):
            T_inv[c, rest[q]] = T_rest[c, q]
        for a in range(j):
            T_inv[c, rows[a]] = X[a, c]
    t = np.empty(3)
    for i in range(3):
        t[i] = T_inv[i, 0] * target[0] + T_inv[i, 1] * target[1] + T_inv[i, 2] * target[2]
    for a in range(j):
        delta[a] = N_T[a, 0] * t[0] + N_T[a, 1] * t[1] + N_T[a, 2] * t[2]
    return True


@njit(cache=True)
def redistribute(B, v, data, zero_up, limit, n_priority, p_index, p_basis, out):
    """The RPINV iteration (2.15)-(2.19) of solvers.pinv._redistribute on its closed-form path (k = 3,
    diagonal W with W^-1/2 = diag(d)); with n_priority > 0 the ERPINV steps for j <= n_priority free
    actuators; ``limit`` caps the pseudoinverses (m + 1 by default), and ``limit = 0`` stops after the
    first one: WPINV (2.8b), unsaturated.

    data (6, m): the rows d, up, umin, umax and the violation limits lower, upper (:func:`problem_data`);
    p_index, p_basis: the priority tables of :func:`priority_tables`. Writes u (saturated where fixed)
    into out[:m] and the last transformation T^-1 into out[m:m + 9] (row by row). Few arguments on
    purpose: numba's dispatch costs about 0.05-0.1 us per array argument, a tenth of the whole step.
    Returns (code, iterations, transformed steps, free actuators at the end as a bit mask); code
    FALLBACK where the plain path leaves the closed forms (a nearly singular Gram matrix) or stops at its
    iteration limit.
    """
    d, up, umin, umax, lower, upper = data[0], data[1], data[2], data[3], data[4], data[5]
    m = B.shape[1]
    u = out[:m]
    T_inv = out[m:m + 9].reshape((3, 3))
    free = np.ones(m, dtype=np.bool_)
    idx = np.empty(m, dtype=np.int64)
    delta = np.empty(m)
    target = np.empty(3)
    for i in range(m):
        idx[i] = i
    for i in range(3):  # the first step, all actuators free: the WPINV (2.8b)
        target[i] = v[i]
        if not zero_up:
            s = 0.0
            for l in range(m):
                s += B[i, l] * up[l]
            target[i] -= s
    if not _free_step(B, d, idx, m, target, delta):
        return FALLBACK, 0, 0, 0
    for i in range(m):
        u[i] = delta[i] if zero_up else up[i] + delta[i]
    if limit == 0:  # WPINV: the unsaturated (2.8b)
        return OK, 1, 0, (1 << m) - 1
    iterations, transforms = 1, 0
    while True:
        changed = False
        for i in range(m):
            if free[i] and u[i] > upper[i]:
                u[i], free[i], changed = umax[i], False, True
            elif free[i] and u[i] < lower[i]:
                u[i], free[i], changed = umin[i], False, True
        n, mask = 0, 0
        for i in range(m):
            if free[i]:
                idx[n] = i
                n += 1
                mask |= 1 << i
        if not changed or n == 0:
            return OK, iterations, transforms, mask
        if iterations == limit:
            return FALLBACK, iterations, transforms, mask  # the plain path reports its iteration limit
        iterations += 1
        for i in range(3):  # c of (2.15): the saturated actuators at their bounds, the free ones at up
            s = 0.0
            for l in range(m):
                if not free[l]:
                    s += B[i, l] * u[l]
            target[i] = v[i] - s
            if not zero_up:
                s = 0.0
                for q in range(n):
                    s += B[i, idx[q]] * up[idx[q]]
                target[i] -= s
        done = False
        if 0 < n <= n_priority and n < 3:
            done = _priority_step(B, idx, n, target, p_index[0, n], p_index[1, n], p_basis[0, n], p_basis[1, n],
                                  delta, T_inv)
            transforms += done
        if not done and not _free_step(B, d, idx, n, target, delta):
            return FALLBACK, iterations, transforms, mask
        for q in range(n):
            i = idx[q]
            u[i] = delta[q] if zero_up else up[i] + delta[q]


def problem_data(d: np.ndarray, up: np.ndarray, umin: np.ndarray, umax: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> np.ndarray:
    """The (6, m) ``data`` of :func:`redistribute`: W^-1/2's diagonal, up, the box and RPINV's violation
    limits (solvers.pinv._violation_limits), one array per box."""
    return np.ascontiguousarray(np.vstack([d, up, umin, umax, lower, upper]))


def priority_tables(bases: dict[int, tuple]) -> tuple[np.ndarray, np.ndarray]:
    """The priority bases (rows, rest, T_{k-j}, N_T) of pinv._priority_basis for j = 1, 2 packed into
    fixed-shape arrays for :func:`redistribute`: p_index[0 | 1, j] the rows / rest, p_basis[0 | 1, j]
    T_{k-j} (3, 3 - j) / N_T (j, 3), zero-padded (unused entries zero)."""
    index, basis = np.zeros((2, 3, 3), dtype=np.int64), np.zeros((2, 3, 3, 3))
    for j, (rows, rest, T_rest, N_T) in bases.items():
        index[0, j, :j], index[1, j, :3 - j] = rows, rest
        basis[0, j, :, :3 - j], basis[1, j, :j, :] = T_rest, N_T
    return index, basis


# --- WLS active set ----------------------------------------------------------------------------------------

#: Machine epsilon, for the multiplier tolerance of solvers.wls._MultiplierTolerance.
_EPS = float(np.finfo(float).eps)

#: Kernel return code: a least-squares step met a rank-deficient free block (the plain path raises).
RANK_DEFICIENT = 2


@njit(cache=True)
def _householder_lsq(A, idx, n, rhs, p) -> bool:
    """p[idx[:n]] = argmin ||A[:, idx[:n]] x - rhs|| by Householder QR (as LAPACK gels: full column rank);
    False when a diagonal entry of R is exactly zero (gels' info > 0)."""
    rows = A.shape[0]
    R = np.empty((rows, n))
    for j in range(n):
        for i in range(rows):
            R[i, j] = A[i, idx[j]]
    y = rhs.copy()
    for j in range(n):
        norm = 0.0
        for i in range(j, rows):
            norm += R[i, j] * R[i, j]
        norm = math.sqrt(norm)
        if norm == 0.0:
            return False
        alpha = R[j, j]
        beta = -norm if alpha >= 0.0 else norm
        # reflector H = I - tau w w' with w = [1, R[j+1:, j] / (alpha - beta)], tau = (beta - alpha) / beta
        scale = 1.0 / (alpha - beta)
        for i in range(j + 1, rows):
            R[i, j] *= scale
        tau = (beta - alpha) / beta
        R[j, j] = beta
        for c in range(j + 1, n):
            s = R[j, c]
            for i in range(j + 1, rows):
                s += R[i, j] * R[i, c]
            s *= tau
            R[j, c] -= s
            for i in range(j + 1, rows):
                R[i, c] -= s * R[i, j]
        s = y[j]
        for i in range(j + 1, rows):
            s += R[i, j] * y[i]
        s *= tau
        y[j] -= s
        for i in range(j + 1, rows):
            y[i] -= s * R[i, j]
    for j in range(n - 1, -1, -1):
        s = y[j]
        for c in range(j + 1, n):
            s -= R[j, c] * p[idx[c]]
        p[idx[j]] = s / R[j, j]
    return True


@njit(cache=True)
def _residual(A, b, u, d) -> None:
    """d = b - A u."""
    for i in range(A.shape[0]):
        s = 0.0
        for l in range(u.size):
            s += A[i, l] * u[l]
        d[i] = b[i] - s


@njit(cache=True)
def wls_active_set(WvT, B, Wu, b_low, v, lb, ub, u, ws, max_iter, ptol, A):
    """solvers.wls.active_set_lsq for (6.1): A = [sqrt(gamma) Wv B; Wu] (written into ``A``),
    b = [sqrt(gamma) Wv v; Wu up], from the feasible u with working set ws (both updated in place), with
    the multiplier tolerance of solvers.wls._MultiplierTolerance and Bland's rule after two zero steps.
    Returns (code, iterations, converged); code RANK_DEFICIENT where a least-squares step is rank
    deficient (the plain path raises there)."""
    k, m = B.shape
    rows = k + m
    b = np.empty(rows)
    for i in range(k):
        s = 0.0
        for l in range(k):
            s += WvT[i, l] * v[l]
        b[i] = s
        for j in range(m):
            s = 0.0
            for l in range(k):
                s += WvT[i, l] * B[l, j]
            A[i, j] = s
    for i in range(m):
        b[k + i] = b_low[i]
        for j in range(m):
            A[k + i, j] = Wu[i, j]
    # tolerance 8 eps max(|A|'|b| + |A|'|A| max(|lb|, |ub|))
    bound_image = np.empty(rows)
    for i in range(rows):
        s = 0.0
        for l in range(m):
            s += abs(A[i, l]) * max(abs(lb[l]), abs(ub[l]))
        bound_image[i] = s
    largest = -math.inf
    for l in range(m):
        s = 0.0
        for i in range(rows):
            s += abs(A[i, l]) * (abs(b[i]) + bound_image[i])
        largest = max(largest, s)
    tol = 8.0 * _EPS * largest
    d = np.empty(rows)
    _residual(A, b, u, d)
    p = np.empty(m)
    idx = np.empty(m, dtype=np.int64)
    zero_steps = 0
    for it in range(1, max_iter + 1):
        n = 0
        for i in range(m):
            p[i] = 0.0
            if ws[i] == 0.0:
                idx[n] = i
                n += 1
        if n and not _householder_lsq(A, idx, n, d, p):
            return RANK_DEFICIENT, it, False
        outside = False
        for i in range(m):
            x = u[i] + p[i]
            outside = outside or x < lb[i] or x > ub[i]
        if outside:
            alpha, j, side = 1.0, -1, 0.0  # ratio test over the free variables
            for q in range(n):
                i = idx[q]
                if p[i] < -ptol:
                    step, s = (lb[i] - u[i]) / p[i], -1.0
                elif p[i] > ptol:
                    step, s = (ub[i] - u[i]) / p[i], 1.0
                else:
                    continue
                if step < alpha:
                    alpha, j, side = step, i, s
            alpha = max(alpha, 0.0)
            if j >= 0:  # move to the first bound met and add it to the working set
                zero_steps += alpha == 0.0
                for i in range(m):
                    u[i] = min(max(u[i] + alpha * p[i], lb[i]), ub[i])
                ws[j] = side
                u[j] = ub[j] if side > 0 else lb[j]
                _residual(A, b, u, d)
                continue
        for i in range(m):
            x = u[i] + p[i]
            u[i] = min(max(x, lb[i]), ub[i]) if outside else x
        _residual(A, b, u, d)
        leaving, lowest = -1, 0.0
        for i in range(m):
            if lb[i] == ub[i]:
                continue  # stuck: never freed
            s = 0.0
            for r in range(rows):
                s += A[r, i] * d[r]
            lam = ws[i] * s
            if zero_steps >= 2:  # Bland: the lowest index below -tol
                if lam < -tol:
                    leaving = i
                    break
            elif leaving < 0 or lam < lowest:
                leaving, lowest = i, lam
        if leaving >= 0 and zero_steps < 2 and not lowest < -tol:
            leaving = -1
        if leaving < 0:
            return OK, it, True
        ws[leaving] = 0.0
    return OK, max_iter, False
