"""Compiled EPA core (numba): the same steps as :mod:`solvers.epa.reference`, in preallocated memory.

Why numba and not a C99 extension: numba is a binary wheel (no compiler needed on the user's
machine, nothing to build at install time) and ``cache=True`` keeps the one-time compilation
(about 20 s) out of every later process (about 0.5 s to load). Measured here: the dispatch of a
jitted call costs about 60 ns an argument (0.35 us with 6, 0.69 with 12, 1.06 with 18; epa_core takes
13); the whole ``solve_qp`` call of a new (10, 5) problem is about 8-9 us, so a
C core (whose ctypes/CPython call would also cost about a microsecond) was not needed; it was not
built or measured.

Memory: one flat float64 workspace per problem size holds every matrix and vector (views are
sliced inside the compiled function). From ``BLAS_FROM`` / ``QR_LAPACK_FROM`` / ``GEMV_FROM`` /
``CHOL_LAPACK_FROM`` on, dgemm, dgeqrf and dpotrf (numba's bindings) work in that workspace; the only
allocation left is dgeqrf's work array (once per factorisation).

Exploited structure: with N from (6.38), Q = N'WN = I and c = 0 in (6.9) (see the reference), so
H_P = 2 (A'VA + alpha I), grad P = 2 A'V(Ax - b) + 2 alpha x and f(x) = x'x + c0.

Deferred setup (see epa_core): N, A_in N and the scale are formed only when u0 is infeasible, so a
problem solved by its initial solution pays only for the Cholesky factor of W, the QR of B_W' and
u0. In a session the factorisations are kept while W, B (and A_in, for A_in N) do not change: an
update of v (b_eq), c_u (g) or the bounds costs u0 (O(m^2)) plus the iterations, never a refactorisation.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, types
from numba.np.linalg import _BLAS, _LAPACK

from solvers.epa.options import (
    F_ALPHA_INIT,
    F_EQUAL_SV_TOL,
    F_F_OFFSET,
    F_FEAS_TOL,
    F_GP_SHIFT,
    F_GP_TOL,
    F_GRAD_TOL,
    F_HOT_ALPHA_FACTOR,
    F_HOT_ALPHA_MIN,
    F_HOT_SHRINK,
    F_KAPPA_MAX,
    F_PROGRESS_TOL,
    F_RANK_TOL,
    F_VIOLATION_TOL,
    HEAD,
    I_C_VALID,
    I_DIAGONAL,
    I_FACTOR_GIVEN,
    I_GP_MAX_ITER,
    I_GP_MODE,
    I_HOT,
    I_M_VALID,
    I_MAX_ITER,
    I_N_VALID,
    I_NEWTON_STEPS,
    I_REFACTOR,
    I_S_VALID,
    I_WINDOW,
    INFEASIBLE,
    INFO,
    INFO_ALPHA,
    INFO_EXTERIOR,
    INFO_GP,
    INFO_LEN,
    INFO_NEWTON,
    INFO_STATUS,
    IOPT_LEN,
    MAX_ITER,
    NOT_POSITIVE_DEFINITE,
    NUMERICAL_ERROR,
    POLISH_PASSES,
    POLISH_ROUNDING,
    POLISH_SHIFT,
    POLISH_SIGN_TOL,
    POLISH_TOL,
    RANK_DEFICIENT,
    REFACTOR_INEQUALITIES,
    SOLVED,
    WSCALE,
)

#: Nullspace dimension from which Hessian products and Cholesky factorisations go through BLAS/LAPACK
#: (measured at (50, 25) infeasible: 268, 261 us with 24 against 287, 310 us with 48).
BLAS_FROM = 24
#: Order from which Cholesky factorisations go through LAPACK dpotrf; below, the loops of _cholesky
#: with vectorised dot products (REASSOC) are faster: measured 1.36 / 1.39 us at n = 25, 5.2 / 7.9 at
#: n = 50, 28.5 / 30.8 at n = 100 (loops / copy + dpotrf, min of 15 medians).
CHOL_LAPACK_FROM = 128
#: Number of variables m from which the QR factorisation (6.37) and Qbar go through LAPACK
#: (dgeqrf + compact WY, blocked); measured (QR + Qbar, then with dorgqr): 23 us instead of 56 at
#: m = 50, 135 instead of 443 at m = 100, break-even near m = 18 (with the WY form now 17 and 98 us).
QR_LAPACK_FROM = 20

# numba's own LAPACK bindings (the ones behind np.linalg.qr): linked by symbol, so cache=True works
_KIND = np.int8(ord("d"))
_geqrf = _LAPACK().numba_ez_geqrf(types.float64)
_potrf = _LAPACK().numba_xxpotrf(types.float64)
_gemm = _BLAS().numba_xxgemm(types.float64)
_UPPER, _NOTRANS, _TRANS = np.int8(ord("U")), np.int8(ord("N")), np.int8(ord("T"))
#: alpha and beta of the BLAS products, passed by pointer into this constant (compiled in: no
#: allocation per product), at these indices.
_COEFS = np.array([0.0, 1.0, 2.0, -1.0])
_ZERO, _ONE, _TWO, _MINUS_ONE = 0, 1, 2, 3
#: Rows from which the triangular solves with a dense W's factor over many columns (B_W' = L^-1 B'
#: (6.35), N = L'^-1 Qbar (6.38)) go by blocks of TRSM_BLOCK rows, the part off the diagonal blocks
#: through dgemm (numba binds no trsm). Measured at (100, 50) dense: B_W' and N 108 + 101 us by rows,
#: 79 + 68 us in blocks of 8 (32: 88 + 75); at (30, 15) 8.3 + 5.9 us by rows, 7.4 + 4.6 blocked.
TRSM_FROM = 16
TRSM_BLOCK = 8
#: Floating-point flags of the loops whose dot products may be reassociated (so that LLVM vectorises
#: them; rounding changes only): without them a dot product runs at about 1 flop per cycle.
REASSOC = {"reassoc", "contract"}
#: Column block of the symmetric products G'G: only the blocks on and above the diagonal are formed.
GRAM_BLOCK = 64
#: Columns from which matrix-vector products go through BLAS (see _matvec); measured at m = 100:
#: G u 8.4 us in loops.
GEMV_FROM = 32


#: Number of variables from which a problem without general inequalities never forms N (6.38): the
#: iterations read N only through the rows of violated bounds, formed one by one when first violated
#: (_nullspace_row), and u0 + N x is applied through the QR's reflectors (_residuals_lazy).
LAZY_FROM = 20
#: Number of variables from which a call that reuses the factorisation (a session) computes u0 (6.40) as
#: u0 = -W^-1 c_u / 2 + M y with M = What^-1 Qhat kept (formed once per factorisation) and the parts that
#: depend on c_u kept while it stays: one m x k product instead of the reflectors and triangular solves.
SESSION_U0_FROM = 20
#: The lazy nullspace forms N whole once more than LAZY_ROWS k + 1 of its rows would be needed (a row
#: costs about 4 m k flops in loops, N whole about 10 k^3 at m = 2k through BLAS; measured on the
#: infeasible cells, where most bounds get violated on the way).
LAZY_ROWS = 0.25


#: Where each array of the float workspace starts (the head's slots are in solvers.epa.options: fopt,
#: wscale, info, then x at HEAD); ``size`` is its length. Three regions follow the head: what the setup
#: (steps 1-2) and the state kept between calls use, from ``L`` to ``zz``; the iterations' arrays from
#: ``iterations`` (also the setup's scratch for N) on; the gradient projection's (6.33) from ``free``
#: (also the iterations' scratch) on, whose G shares ``gather`` with the iterations.
Layout = namedtuple("Layout", [
    "L", "Qf", "BWT", "RVt", "tau", "N", "AinN", "winvc", "u0", "u", "tmp", "y", "bnull", "r", "x", "Mt", "zc",
    "csave", "qz", "bw", "zz", "iterations", "xn", "grad", "step", "Hp", "Lh", "hist", "S", "violated", "gather",
    "free", "Gs", "Ls", "cG", "uc", "uH", "g", "gd", "gt", "gc", "cs", "ps", "size"])
#: The int64 workspace: iopt (IOPT_LEN slots), the gradient projection's 2 m + 2, the lazy N's m row marks.
IntLayout = namedtuple("IntLayout", ["gp", "rowok", "size"])


@njit(cache=True)
def workspace_layout(m, k, p, window):
    """The :data:`Layout` of the float workspace for m variables, k equalities, p inequalities and a
    progress window of ``window`` iterates: one function sizes the workspace and carves it."""
    nk = m - k
    rows = 2 * m + p
    L = HEAD + nk
    Qf = L + m * m
    BWT = Qf + m * m
    RVt = BWT + m * k  # BWT' after the QR: Rhat's columns and the reflectors as rows
    tau = RVt + m * k
    N = tau + k
    AinN = N + m * nk
    winvc = AinN + p * nk
    u0 = winvc + m
    u = u0 + m
    tmp = u + m
    y = tmp + m
    bnull = y + k
    r = bnull + p
    x = r + rows
    Mt = x + nk  # the session's u0 (see SESSION_U0_FROM), kept across calls
    zc = Mt + m * k
    csave = zc + m
    qz = csave + m
    bw = qz + k
    zz = bw + k
    iterations = zz + 1
    xn = iterations
    grad = xn + nk
    step = grad + nk
    Hp = step + nk
    Lh = Hp + nk * nk
    hist = Lh + nk * nk  # ring buffer of the last window + 1 iterates, row-major
    S = hist + (window + 1) * nk  # 2 A'VA for the violated set marked in `violated` (1.0)
    violated = S + nk * nk
    gather = violated + rows  # violated rows for the BLAS path; Av of _low_rank_point; G of (6.33)
    free = gather + max(m * m, (m + p) * nk)
    Gs = free
    Ls = Gs + m * m
    cG = Ls + m * m
    uc = cG + m
    uH = uc + m
    g = uH + m
    gd = g + m
    gt = gd + m
    gc = gt + m
    cs = gc + m
    ps = cs + m
    return Layout(L, Qf, BWT, RVt, tau, N, AinN, winvc, u0, u, tmp, y, bnull, r, x, Mt, zc, csave, qz, bw, zz,
                  iterations, xn, grad, step, Hp, Lh, hist, S, violated, gather, free, Gs, Ls, cG, uc, uH, g, gd, gt,
                  gc, cs, ps, ps + m)


@njit(cache=True)
def int_workspace_layout(m):
    """The :data:`IntLayout` of the int64 workspace for m variables."""
    gp = IOPT_LEN
    rowok = gp + 2 * m + 2
    return IntLayout(gp, rowok, rowok + m)


def workspace_size(m: int, k: int, p: int, window: int) -> int:
    """Length of the flat float workspace (see :func:`workspace_layout`)."""
    return int(workspace_layout(m, k, p, window).size)


def int_workspace_size(m: int) -> int:
    """Length of the int64 workspace (see :func:`int_workspace_layout`)."""
    return int(int_workspace_layout(m).size)


@njit(cache=True, fastmath=REASSOC)
def _cholesky(A, L, n):
    """L L' = A[:n, :n] (lower); False if a pivot is not positive."""
    for j in range(n):
        s = A[j, j]
        for q in range(j):
            s -= L[j, q] * L[j, q]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            L[i, j] = s / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True, fastmath=REASSOC)
def _chol_solve(L, b, out, n):
    """out = (L L')^-1 b."""
    for i in range(n):
        s = b[i]
        for q in range(i):
            s -= L[i, q] * out[q]
        out[i] = s / L[i, i]
    _back_substitute(L, out, n)


@njit(cache=True)
def _back_substitute(L, z, n):
    """z = L'^-1 z, by rows of L (axpy form: contiguous and vectorised, 4-5x faster than columns of L)."""
    for i in range(n - 1, -1, -1):
        z[i] /= L[i, i]
        zi = z[i]
        for q in range(i):
            z[q] -= L[i, q] * zi


@njit(cache=True)
def _triangular_back(L, diagonal, z, n):
    """z = L'^-1 z; O(n) for a diagonal L (the same numbers: the skipped products are zeros)."""
    if diagonal:
        for i in range(n):
            z[i] /= L[i, i]
    else:
        _back_substitute(L, z, n)


@njit(cache=True)
def _factor(H, n, L, kappa_max):
    """Cholesky factor of H, or of H + gamma_H I when the estimate (max L_ii / min L_ii)^2 reaches
    kappa_max or the factorisation fails (6.42); False if both fail. Overwrites nothing but L."""
    ok = _factor_plain(H, n, L)
    if ok:
        dmax, dmin = 0.0, np.inf
        for i in range(n):
            d = abs(L[i, i])
            dmax = max(dmax, d)
            dmin = min(dmin, d)
        if (dmax / dmin) ** 2 < kappa_max:
            return True
    hmax = -np.inf
    for i in range(n):
        hmax = max(hmax, H[i, i])
    gamma = hmax / kappa_max
    for i in range(n):
        H[i, i] += gamma
    ok = _factor_plain(H, n, L)
    for i in range(n):
        H[i, i] -= gamma
    return ok


@njit(cache=True)
def _factor_plain(H, n, L):
    if n < CHOL_LAPACK_FROM:
        return _cholesky(H, L, n)
    # LAPACK dpotrf in place: the row-major lower triangle is the column-major upper one ("U")
    for i in range(n):
        for j in range(i + 1):
            L[i, j] = H[i, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    if _potrf(_KIND, _UPPER, n, L.ctypes, L.shape[1]) != 0:
        return False
    for i in range(n):
        if not np.isfinite(L[i, i]):
            return False
    return True


@njit(cache=True, inline="always")
def _coef_at(value):
    """Index of ``value`` in _COEFS (0, 1 or 2: the scales and betas the products use)."""
    return _TWO if value == 2.0 else (_ONE if value == 1.0 else _ZERO)


@njit(cache=True)
def _gram(Y, Z, rows, nk, scale, beta, S):
    """S = beta S + scale Z'Y for the first ``rows`` rows of Y and Z (row-major, nk columns; Z'Y
    symmetric), through BLAS dgemm on the column blocks on and above the diagonal, then mirrored."""
    alpha_at, beta_at = _coef_at(scale), _coef_at(beta)
    y, z, sf = Y.reshape(Y.size), Z.reshape(Z.size), S.reshape(S.size)
    for a0 in range(0, nk, GRAM_BLOCK):
        a1 = min(a0 + GRAM_BLOCK, nk)
        # column-major: S[a0:a1, a0:] is the (nk - a0) x (a1 - a0) block Y[:, a0:]' Z[:, a0:a1]
        _gemm(_KIND, _NOTRANS, _TRANS, nk - a0, a1 - a0, rows, _COEFS[alpha_at:].ctypes, y[a0:].ctypes, nk,
              z[a0:].ctypes, nk, _COEFS[beta_at:].ctypes, sf[a0 * nk + a0:].ctypes, nk)
    for a in range(nk):
        for b in range(a):
            S[a, b] = S[b, a]


@njit(cache=True, fastmath=REASSOC)
def _matvec(A, x, y, y0):
    """y = y0 + A x for a row-major A (y0 may be y itself): loops (vectorised reductions, fastmath
    reassoc) below GEMV_FROM columns, BLAS dgemm with one column from there on."""
    rows, cols = A.shape
    if cols >= GEMV_FROM and rows > 0:
        _matvec_blas(A, x, y, y0)
        return
    for i in range(rows):
        s = y0[i]
        for j in range(cols):
            s += A[i, j] * x[j]
        y[i] = s


@njit(cache=True)
def _matvec_blas(A, x, y, y0):
    """y = y0 + A x through dgemm with one column (A row-major, in the workspace)."""
    rows, cols = A.shape
    for i in range(rows):
        y[i] = y0[i]
    # column-major, A is the cols x rows matrix A': y = (A')' x + 1 y
    _gemm(_KIND, _TRANS, _NOTRANS, rows, 1, cols, _COEFS[_ONE:].ctypes, A.ctypes, cols, x.ctypes, cols,
          _COEFS[_ONE:].ctypes, y.ctypes, rows)


# --- 6.3.2: initial solution and nullspace matrix --------------------------------------------------------


@njit(cache=True)
def _qr_loops(BWT, rank_tol, tau, w):
    """Householder QR of B_W' (6.37) in place (R above, reflectors below the diagonal, tau their
    factors); False if B_W' is rank deficient. For small m, where a LAPACK call costs more than it saves."""
    m, k = BWT.shape
    # Householder QR, H_j = I - tau_j v_j v_j' with v_j[j] = 1 (dgeqrf / dlarfg)
    rmax, rmin = 0.0, np.inf
    for j in range(k):
        alpha = BWT[j, j]
        xnorm = 0.0
        for i in range(j + 1, m):
            xnorm += BWT[i, j] * BWT[i, j]
        xnorm = np.sqrt(xnorm)
        if xnorm == 0.0:
            tau[j] = 0.0
            beta = alpha
        else:
            beta = -np.copysign(np.hypot(alpha, xnorm), alpha)
            tau[j] = (beta - alpha) / beta
            scal = 1.0 / (alpha - beta)
            for i in range(j + 1, m):
                BWT[i, j] *= scal
        BWT[j, j] = beta
        if tau[j] != 0.0 and j + 1 < k:  # apply H_j to the remaining columns: w = v'A, A -= tau v w
            for c in range(j + 1, k):
                w[c] = BWT[j, c]
            for i in range(j + 1, m):
                vi = BWT[i, j]
                for c in range(j + 1, k):
                    w[c] += vi * BWT[i, c]
            for c in range(j + 1, k):
                BWT[j, c] -= tau[j] * w[c]
            for i in range(j + 1, m):
                f = tau[j] * BWT[i, j]
                for c in range(j + 1, k):
                    BWT[i, c] -= f * w[c]
        rmax = max(rmax, abs(beta))
        rmin = min(rmin, abs(beta))
    return not (k > 0 and rmin <= rank_tol * max(rmax, 1e-300))


@njit(cache=True)
def _qbar_loops(BWT, tau, Qf, w):
    """Qbar = H_0 H_1 ... H_{k-1} [0; I] (the last m - k columns of dorgqr's Q) in Qf[:, k:], from the
    reflectors _qr_loops left in BWT, row-oriented. Qhat is never formed: Qhat y is applied with the
    reflectors in _initial_solution."""
    m, k = BWT.shape
    for i in range(m):
        for c in range(k, m):
            Qf[i, c] = 1.0 if i == c else 0.0
    for j in range(k - 1, -1, -1):
        if tau[j] == 0.0:
            continue
        for c in range(k, m):
            w[c] = Qf[j, c]
        for i in range(j + 1, m):
            vi = BWT[i, j]
            for c in range(k, m):
                w[c] += vi * Qf[i, c]
        for c in range(k, m):
            Qf[j, c] -= tau[j] * w[c]
        for i in range(j + 1, m):
            f = tau[j] * BWT[i, j]
            for c in range(k, m):
                Qf[i, c] -= f * w[c]


@njit(cache=True)
def _qr_lapack(RVt, rank_tol, tau):
    """As _qr_loops, through LAPACK dgeqrf in place on RVt (k x m row-major: B_W' in Fortran order), which
    then holds Rhat's columns and the reflectors as rows, the layout _initial_solution reads."""
    k, m = RVt.shape
    if k == 0:
        return True
    _geqrf(_KIND, m, k, RVt.ctypes, m, tau.ctypes)
    rmax, rmin = 0.0, np.inf
    for c in range(k):
        rmax = max(rmax, abs(RVt[c, c]))
        rmin = min(rmin, abs(RVt[c, c]))
    return not rmin <= rank_tol * max(rmax, 1e-300)


@njit(cache=True)
def _qbar_lapack(RVt, tau, Qf, N, scratch):
    """Qbar (as _qbar_loops) written to N through BLAS, from the reflectors in RVt (_qr_lapack): Qbar = Q [0; I] from
    the compact WY form Q = I - V T V' (T upper triangular, as LAPACK's dlarft builds it): Qbar =
    [0; I] - V (T V2'), V2 the last m - k rows of V, by two dgemm. The same Q as dorgqr's, whose full
    m x m Q cost 1.2e6 flops at (100, 50) against 0.6e6 here. scratch: at least 2 k^2 + k (m - k) floats."""
    k, m = RVt.shape
    nk = m - k
    if k == 0:
        for i in range(m):
            for c in range(nk):
                N[i, c] = 1.0 if i == c else 0.0
        return
    mem = Qf.reshape(Qf.size)
    for c in range(k):  # V: unit lower trapezoidal (column-major, ld m)
        for i in range(c):
            mem[c * m + i] = 0.0
        mem[c * m + c] = 1.0
        for i in range(c + 1, m):
            mem[c * m + i] = RVt[c, i]
    gram, T, W1 = scratch[:k * k], scratch[k * k:2 * k * k], scratch[2 * k * k:2 * k * k + k * nk]
    _gemm(_KIND, _TRANS, _NOTRANS, k, k, m, _COEFS[_ONE:].ctypes, mem.ctypes, m, mem.ctypes, m, _COEFS[_ZERO:].ctypes,
          gram.ctypes, k)  # V'V
    for j in range(k):  # T[:j, j] = -tau_j T[:j, :j] (V'V)[:j, j], T[j, j] = tau_j (column-major)
        for i in range(j):
            acc = 0.0
            for q in range(i, j):
                acc += T[q * k + i] * gram[j * k + q]
            T[j * k + i] = -tau[j] * acc
        T[j * k + j] = tau[j]
        for i in range(j + 1, k):
            T[j * k + i] = 0.0
    _gemm(_KIND, _NOTRANS, _TRANS, k, nk, k, _COEFS[_ONE:].ctypes, T.ctypes, k, mem[k:].ctypes, m,
          _COEFS[_ZERO:].ctypes, W1.ctypes, k)  # W1 = T V2' (k x nk)
    for i in range(m):  # N (row-major m x nk = column-major Qbar') = [0 I]' ...
        for c in range(nk):
            N[i, c] = 1.0 if i == k + c else 0.0
    _gemm(_KIND, _TRANS, _TRANS, nk, m, k, _COEFS[_MINUS_ONE:].ctypes, W1.ctypes, k, mem.ctypes, m,
          _COEFS[_ONE:].ctypes, N.ctypes, nk)  # ... - W1' V'


@njit(cache=True)
def _forward_rows(L, X, i0, i1):
    """X[i0:i1] = L[i0:i1, i0:i1]^-1 X[i0:i1] in place (the rows above already eliminated), by rows."""
    ncols = X.shape[1]
    for i in range(i0, i1):
        for q in range(i0, i):
            a = L[i, q]
            if a != 0.0:
                for c in range(ncols):
                    X[i, c] -= a * X[q, c]
        d = 1.0 / L[i, i]
        for c in range(ncols):
            X[i, c] *= d


@njit(cache=True)
def _back_rows(L, X, i0, i1):
    """X[i0:i1] = L[i0:i1, i0:i1]'^-1 X[i0:i1] in place (the rows below already eliminated), by rows."""
    ncols = X.shape[1]
    for i in range(i1 - 1, i0 - 1, -1):
        for q in range(i + 1, i1):
            a = L[q, i]
            if a != 0.0:
                for c in range(ncols):
                    X[i, c] -= a * X[q, c]
        d = 1.0 / L[i, i]
        for c in range(ncols):
            X[i, c] *= d


@njit(cache=True)
def _lower_solve(L, X):
    """X = L^-1 X for a lower-triangular L and a row-major X (m x ncols), in place: by blocks of
    TRSM_BLOCK rows from TRSM_FROM rows on, X[i0:i1] -= L[i0:i1, :i0] X[:i0] through dgemm (in
    column-major terms X'[:, i0:i1] -= X'[:, :i0] L'[:i0, i0:i1]), then the diagonal block by rows."""
    m, ncols = X.shape
    if m < TRSM_FROM or ncols == 0:
        _forward_rows(L, X, 0, m)
        return
    lf, xf = L.reshape(L.size), X.reshape(X.size)
    for i0 in range(0, m, TRSM_BLOCK):
        i1 = min(i0 + TRSM_BLOCK, m)
        if i0 > 0:
            _gemm(_KIND, _NOTRANS, _NOTRANS, ncols, i1 - i0, i0, _COEFS[_MINUS_ONE:].ctypes, xf.ctypes, ncols,
                  lf[i0 * m:].ctypes, m, _COEFS[_ONE:].ctypes, xf[i0 * ncols:].ctypes, ncols)
        _forward_rows(L, X, i0, i1)


@njit(cache=True)
def _upper_solve(L, X):
    """X = L'^-1 X (L lower-triangular, X row-major m x ncols), in place: by blocks from the bottom as
    _lower_solve, X[i0:i1] -= L[i1:, i0:i1]' X[i1:] through dgemm (X'[:, i0:i1] -= X'[:, i1:] L[i1:, i0:i1])."""
    m, ncols = X.shape
    if m < TRSM_FROM or ncols == 0:
        _back_rows(L, X, 0, m)
        return
    lf, xf = L.reshape(L.size), X.reshape(X.size)
    for b in range((m + TRSM_BLOCK - 1) // TRSM_BLOCK - 1, -1, -1):
        i0 = b * TRSM_BLOCK
        i1 = min(i0 + TRSM_BLOCK, m)
        if i1 < m:
            _gemm(_KIND, _NOTRANS, _TRANS, ncols, i1 - i0, m - i1, _COEFS[_MINUS_ONE:].ctypes,
                  xf[i1 * ncols:].ctypes, ncols, lf[i1 * m + i0:].ctypes, m, _COEFS[_ONE:].ctypes,
                  xf[i0 * ncols:].ctypes, ncols)
        _back_rows(L, X, i0, i1)


@njit(cache=True)
def _is_diagonal(H):
    """True if no off-diagonal entry of H is nonzero (or NaN). Counts the nonzeros of each row through a
    1-D view, a branch-free loop that vectorises: 1.2 us at m = 100 against 8.2 for the early-exit test
    of each entry (measured, identity H)."""
    m = H.shape[0]
    for i in range(m):
        row = H[i]
        nonzero = 0
        for j in range(m):
            nonzero += row[j] != 0.0
        if nonzero > (row[i] != 0.0):
            return False
    return True


@njit(cache=True)
def _factor_problem(H, wscale, Aeq, L, BWT, RVt, tau, Qf, rank_tol, w, given):
    """Cholesky of W = wscale H (or, with ``given``, L = sqrt(wscale) H for a lower-triangular factor H
    with a positive diagonal, W = wscale H H': the allocator's R' of the QR of Wu, so W = Wu'Wu is never
    formed and its condition number never squared) and the Householder QR of B_W' (6.37) in LAPACK's
    convention (R and the reflectors in RVt, rows = columns of B_W', their factors in tau): all that u0
    (6.40) needs. N (6.38) is formed later (_nullspace_matrix or row by row), only when the iterations
    start. BWT (m x k, B_W' by rows) is the loops' layout below QR_LAPACK_FROM (then copied to RVt) and
    is left untouched from it on, where B_W' is written to RVt directly. w: scratch of length m. Returns
    0 (W dense), 1 (W diagonal: L diagonal too; only L's diagonal is written), or 10 (W not positive
    definite, or L numerically singular: min L_ii / max L_ii, squared for a Cholesky factor of the
    given W, at most rank_tol), 11 (B rank deficient)."""
    m = H.shape[0]
    k = Aeq.shape[0]
    diagonal = _is_diagonal(H)
    root = np.sqrt(wscale)
    if diagonal:  # identity / diagonal weights: L = W^1/2 exactly what Cholesky gives, at O(m)
        for i in range(m):
            wii = root * H[i, i] if given else wscale * H[i, i]
            if not wii > 0.0:
                return NOT_POSITIVE_DEFINITE
            L[i, i] = wii if given else np.sqrt(wii)
    elif given:
        for i in range(m):
            if not H[i, i] > 0.0:
                return NOT_POSITIVE_DEFINITE
            for j in range(m):
                L[i, j] = root * H[i, j] if j <= i else 0.0
    else:
        for i in range(m):
            for j in range(m):
                Qf[i, j] = wscale * H[i, j]  # W, temporarily
        if not _factor_plain(Qf, m, L):
            return NOT_POSITIVE_DEFINITE
    dmax, dmin = 0.0, np.inf
    for i in range(m):
        dmax = max(dmax, L[i, i])
        dmin = min(dmin, L[i, i])
    if (dmin / dmax if given else (dmin / dmax) ** 2) <= rank_tol:  # numerically singular
        return NOT_POSITIVE_DEFINITE
    if diagonal and m >= QR_LAPACK_FROM:  # B_W' = L^-1 B' straight into LAPACK's layout
        for c in range(k):
            row, a = RVt[c], Aeq[c]
            for i in range(m):
                row[i] = a[i] / L[i, i]
        return 1 if _qr_lapack(RVt, rank_tol, tau) else 11
    # B_W' = L^-1 B' (6.35), by rows (inner loops run along contiguous rows), blocked for large m
    for i in range(m):
        for c in range(k):
            BWT[i, c] = Aeq[c, i]
    if diagonal:
        for i in range(m):
            d = 1.0 / L[i, i]
            for c in range(k):
                BWT[i, c] *= d
    else:
        _lower_solve(L, BWT)
    if m >= QR_LAPACK_FROM:
        for c in range(k):
            for i in range(m):
                RVt[c, i] = BWT[i, c]
        ok = _qr_lapack(RVt, rank_tol, tau)
    else:
        ok = _qr_loops(BWT, rank_tol, tau, w)
        for c in range(k):
            for i in range(m):
                RVt[c, i] = BWT[i, c]
    if not ok:
        return RANK_DEFICIENT
    return 1 if diagonal else 0


@njit(cache=True)
def _nullspace_matrix(L, diagonal, BWT, RVt, tau, Qf, N, w, scratch):
    """N = What^-1 Qbar (6.38) from the factors _factor_problem left; w, scratch as in _qbar_loops and
    _qbar_lapack."""
    m, k = BWT.shape
    nk = m - k
    if m >= QR_LAPACK_FROM:
        _qbar_lapack(RVt, tau, Qf, N, scratch)
    else:
        _qbar_loops(BWT, tau, Qf, w)
        for i in range(m):
            for c in range(nk):
                N[i, c] = Qf[i, k + c]
    # N = L'^-1 Qbar in place: back substitution by rows (blocked for large m)
    if diagonal:
        for i in range(m):
            d = 1.0 / L[i, i]
            for c in range(nk):
                N[i, c] *= d
    else:
        _upper_solve(L, N)


@njit(cache=True, inline="always")
def _reflect(RVt, tau, j, z):
    """z[j:] = H_j z[j:], H_j = I - tau_j w w' with w = [1; RVt[j, j+1:]] (dgeqrf's reflector j), through
    1-D views (vectorised in the callers' REASSOC loops; 2-D indexing measured 3.5x slower)."""
    m = z.shape[0]
    v, t = RVt[j, j + 1:], z[j + 1:]
    acc = z[j]
    for q in range(m - j - 1):
        acc += v[q] * t[q]
    acc *= tau[j]
    z[j] -= acc
    for q in range(m - j - 1):
        t[q] -= acc * v[q]


@njit(cache=True, inline="always")
def _winv_c(cu, L, diagonal, z, winvc):
    """z = L^-1 c_u and W^-1 c_u = L'^-1 z (into winvc), the first step of (6.39)-(6.40)."""
    m = L.shape[0]
    for i in range(m):
        s = cu[i]
        if not diagonal:
            for q in range(i):
                s -= L[i, q] * z[q]
        z[i] = s / L[i, i]
        winvc[i] = z[i]
    _triangular_back(L, diagonal, winvc, m)


@njit(cache=True, fastmath=REASSOC)
def _session_basis(L, diagonal, RVt, tau, Mt, w):
    """Mt (k x m, row c = column c of M): M = What^-1 Qhat = L'^-1 Q [I; 0] (B# = M Rhat^-T, 6.37), so
    that u0 (6.40) is -W^-1 c_u / 2 + M y. Q e_c = H_0 ... H_c e_c (H_j e_c = e_c for j > c). w: scratch (m)."""
    k, m = RVt.shape
    for c in range(k):
        for i in range(m):
            w[i] = 0.0
        w[c] = 1.0
        for j in range(c, -1, -1):
            _reflect(RVt, tau, j, w)
        _triangular_back(L, diagonal, w, m)
        for i in range(m):
            Mt[c, i] = w[i]


@njit(cache=True, fastmath=REASSOC)
def _session_c(cu, Aeq, L, diagonal, RVt, tau, winvc, z, qz, bw, csave, w):
    """What u0 (6.39)-(6.40) and c0 need of c_u alone, for the calls that keep it: W^-1 c_u (winvc),
    z = L^-1 c_u, Qhat' z (qz), B W^-1 c_u / 2 (bw), a copy of c_u (csave); returns ||z||^2. w: scratch (m)."""
    m = L.shape[0]
    k = Aeq.shape[0]
    _winv_c(cu, L, diagonal, z, winvc)
    for i in range(m):
        csave[i] = cu[i]
    for c in range(k):
        s = 0.0
        for i in range(m):
            s += Aeq[c, i] * winvc[i]
        bw[c] = 0.5 * s
    zz = 0.0
    for i in range(m):
        w[i] = z[i]
        zz += z[i] * z[i]
    for j in range(k):  # Q' z = H_{k-1} ... H_0 z; its first k entries are Qhat' z
        _reflect(RVt, tau, j, w)
    for c in range(k):
        qz[c] = w[c]
    return zz


@njit(cache=True, fastmath=REASSOC)
def _session_u0(cu, beq, RVt, Mt, winvc, qz, bw, zz, y, u0):
    """u0 (6.39)-(6.40) from the kept M (_session_basis) and c_u parts (_session_c): y from Rhat' y =
    v + B W^-1 c_u / 2, u0 = -W^-1 c_u / 2 + M y; returns c0 = ||Qhat y - z/2||^2 + c_u'u0 (as
    _initial_solution), ||Qhat y - z/2||^2 = ||y||^2 - (Qhat'z)'y + ||z||^2 / 4."""
    k, m = RVt.shape
    for c in range(k):
        s = beq[c] + bw[c]
        for q in range(c):
            s -= RVt[c, q] * y[q]
        y[c] = s / RVt[c, c]
    for i in range(m):
        u0[i] = -0.5 * winvc[i]
    yy, yq = 0.0, 0.0
    for c in range(k):
        yc, row = y[c], Mt[c]
        for i in range(m):
            u0[i] += yc * row[i]
        yy += yc * yc
        yq += qz[c] * yc
    c0 = yy - yq + 0.25 * zz
    for i in range(m):
        c0 += cu[i] * u0[i]
    return c0


@njit(cache=True)
def _same(a, b):
    """a == b entrywise (the kept c_u still the caller's)."""
    for i in range(a.shape[0]):
        if a[i] != b[i]:
            return False
    return True


@njit(cache=True, fastmath=REASSOC)
def _initial_solution(cu, Aeq, beq, L, diagonal, RVt, tau, winvc, y, u0, tmp, z):
    """u0 from (6.39)-(6.40); RVt is B_W' after the QR, transposed (k x m: row c holds Rhat's column c
    above the diagonal and reflector c below it), so that every loop runs along contiguous memory.
    Returns c0 = f_u(u0) = ||What u0||^2 + c_u'u0 with What u0 = Qhat y - z/2, z = L^-1 c_u (scratch),
    in O(m) from the pieces of u0 instead of the O(m^2) product L'u0. A diagonal L skips the
    triangular solves' zero products: the same numbers at O(m)."""
    m = L.shape[0]
    k = Aeq.shape[0]
    _winv_c(cu, L, diagonal, z, winvc)  # z = L^-1 c_u kept
    for c in range(k):  # rhs of (6.39): v + 1/2 B W^-1 c_u, then forward substitution with Rhat'
        s = beq[c]
        for i in range(m):
            s += 0.5 * Aeq[c, i] * winvc[i]
        for q in range(c):
            s -= RVt[c, q] * y[q]
        y[c] = s / RVt[c, c]
    for i in range(m):  # Qhat y = H_0 ... H_{k-1} [y; 0]
        tmp[i] = y[i] if i < k else 0.0
    for j in range(k - 1, -1, -1):
        _reflect(RVt, tau, j, tmp)
    c0 = 0.0
    for i in range(m):
        s = tmp[i] - 0.5 * z[i]
        c0 += s * s
    _triangular_back(L, diagonal, tmp, m)  # What^-1 Qhat y
    for i in range(m):
        u0[i] = tmp[i] - 0.5 * winvc[i]
        c0 += cu[i] * u0[i]
    return c0


# --- 6.2.3: penalty function --------------------------------------------------------------------------------


@njit(cache=True, fastmath=REASSOC)
def _residuals(x, u0, N, lb, ub, AinN, bnull, u, r):
    """r = A x - b for the rows of (6.9c) in the order [upper bounds, lower bounds, A_in] (-inf for
    rows that do not exist); u = u0 + N x. Returns v(x) (6.10). Plain loops in one function (split
    or with a BLAS call it cost the (10, 5) cells about 0.4 us a Newton step, measured): large
    nullspaces call _residuals_blas instead."""
    m, nk = N.shape
    for i in range(m):
        s = u0[i]
        for j in range(nk):
            s += N[i, j] * x[j]
        u[i] = s
    return _violations(x, u, lb, ub, AinN, bnull, r)


@njit(cache=True, inline="always")
def _box_violations(u, lb, ub, r):
    """r[:2m] = (u - ub, lb - u) of (6.9b) and their part of v(x) (6.10)."""
    m = u.shape[0]
    pen = 0.0
    for i in range(m):
        ri = u[i] - ub[i]
        r[i] = ri
        if ri > 0.0:
            pen += ri * ri
        ri = lb[i] - u[i]
        r[m + i] = ri
        if ri > 0.0:
            pen += ri * ri
    return pen


@njit(cache=True, inline="always")
def _violations(x, u, lb, ub, AinN, bnull, r):
    m = u.shape[0]
    p, nk = AinN.shape
    pen = _box_violations(u, lb, ub, r)
    for q in range(p):
        s = -bnull[q]
        for j in range(nk):
            s += AinN[q, j] * x[j]
        r[2 * m + q] = s
        if s > 0.0:
            pen += s * s
    return pen


@njit(cache=True)
def _violations_at_u0(u0, lb, ub, bnull, u, r):
    """_residuals at x = 0 without N: u = u0, r and v(0) (6.10); the same numbers (N 0 adds zeros)."""
    m = u0.shape[0]
    u[:] = u0
    pen = _box_violations(u, lb, ub, r)
    for q in range(bnull.shape[0]):
        s = -bnull[q]
        r[2 * m + q] = s
        if s > 0.0:
            pen += s * s
    return pen


@njit(cache=True)
def _nullspace(L, BWT, RVt, tau, Qf, N, Ain, AinN, w, scratch, iopt):
    """Form what only the iterations use and the last factorisation has not yet given: N (6.38) and
    A_in N (the rows of (6.9c) for (6.65)); iopt[I_N_VALID] marks them current (bits 1 and 2)."""
    m, nk = N.shape
    p = Ain.shape[0]
    if not iopt[I_N_VALID] & 1:
        _nullspace_matrix(L, iopt[I_DIAGONAL] == 1, BWT, RVt, tau, Qf, N, w, scratch)
        iopt[I_N_VALID] = iopt[I_N_VALID] | 1
    for q in range(p):
        for j in range(nk):
            AinN[q, j] = 0.0
        for i in range(m):
            a = Ain[q, i]
            if a != 0.0:
                for j in range(nk):
                    AinN[q, j] += a * N[i, j]
    iopt[I_N_VALID] = 3


@njit(cache=True, fastmath=REASSOC)
def _nullspace_row(i, L, diagonal, RVt, tau, N, z):
    """Row i of N = What^-1 Qbar (6.38), alone: (Q' L^-1 e_i)[k:] (e_i' L'^-1 Qbar = (L^-1 e_i)' Q [0; I]),
    the forward substitution from row i on and the k reflectors, O(m k) for a diagonal W (O(m^2)
    dense) instead of the whole of N. z: scratch of length m."""
    m, nk = N.shape
    k = m - nk
    for q in range(m):
        z[q] = 0.0
    z[i] = 1.0 / L[i, i]
    if not diagonal:
        for q in range(i + 1, m):
            row = L[q]
            acc = 0.0
            for c in range(i, q):
                acc += row[c] * z[c]
            z[q] = -acc / L[q, q]
    for j in range(k):  # Q' z = H_{k-1} ... H_0 z
        _reflect(RVt, tau, j, z)
    for c in range(nk):
        N[i, c] = z[k + c]


@njit(cache=True)
def _lazy_rows(r, L, diagonal, RVt, tau, N, rowok, z, rows_max):
    """Form the rows of N (6.38) of the box rows violated at r that ``rowok`` does not mark formed (the
    lazy nullspace: the iterations read N only through violated rows); False, forming none, if that
    would make more than rows_max rows (then N is cheaper whole, through BLAS)."""
    m = N.shape[0]
    formed, needed = 0, 0
    for i in range(m):
        if rowok[i] != 0:
            formed += 1
        elif r[i] > 0.0 or r[m + i] > 0.0:
            needed += 1
    if needed == 0:
        return True
    if formed + needed > rows_max:
        return False
    for i in range(m):
        if rowok[i] == 0 and (r[i] > 0.0 or r[m + i] > 0.0):
            _nullspace_row(i, L, diagonal, RVt, tau, N, z)
            rowok[i] = 1
    return True


@njit(cache=True)
def _rows_or_whole(explicit, r, L, diagonal, RVt, tau, N, rowok, rows_max, BWT, Qf, Ain, AinN, w, scratch, iopt):
    """The lazy N (mode 2) after new violations at r: 2 with the rows it needs formed, or, when
    _lazy_rows declines, N formed whole (_nullspace) and ``explicit`` returned. Called in the lazy mode
    only, the callers testing it: the call itself, with its 17 array arguments, cost about 0.2 us a
    Newton step at (10, 5), where it always returned at once (measured); an inlined wrapper holding the
    test measured 10 % slower at (10, 5) than the test written at the call sites."""
    if _lazy_rows(r, L, diagonal, RVt, tau, N, rowok, w, rows_max):
        return 2
    _nullspace(L, BWT, RVt, tau, Qf, N, Ain, AinN, w, scratch, iopt)
    return explicit


@njit(cache=True, fastmath=REASSOC)
def _residuals_lazy(x, u0, N, lb, ub, L, diagonal, RVt, tau, u, r):
    """_residuals without N: u = u0 + N x = u0 + L'^-1 Q [0; x] through the k reflectors (O(m k), plus
    O(m^2) for a dense W); the rows of N the next Newton step reads are _lazy_rows'. Box rows only
    (the lazy nullspace is used when there are no general inequalities)."""
    m, nk = N.shape
    k = m - nk
    for i in range(k):
        u[i] = 0.0
    for c in range(nk):
        u[k + c] = x[c]
    for j in range(k - 1, -1, -1):  # Q t = H_0 ... H_{k-1} t
        _reflect(RVt, tau, j, u)
    _triangular_back(L, diagonal, u, m)
    for i in range(m):
        u[i] += u0[i]
    return _box_violations(u, lb, ub, r)


@njit(cache=True, inline="always")
def _residuals_of(mode, x, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau):
    """r, u and v(x) by the nullspace's representation: 0 explicit N in loops, 1 explicit N through
    BLAS, 2 lazy N (see LAZY_FROM)."""
    if mode == 2:
        return _residuals_lazy(x, u0, N, lb, ub, L, diagonal, RVt, tau, u, r)
    if mode == 1:
        return _residuals_blas(x, u0, N, lb, ub, AinN, bnull, u, r)
    return _residuals(x, u0, N, lb, ub, AinN, bnull, u, r)


@njit(cache=True)
def _residuals_blas(x, u0, N, lb, ub, AinN, bnull, u, r):
    """_residuals with u0 + N x through BLAS (nk >= GEMV_FROM)."""
    _matvec_blas(N, x, u, u0)
    return _violations(x, u, lb, ub, AinN, bnull, r)


@njit(cache=True, fastmath=REASSOC)
def _gradient(x, alpha, N, AinN, r, grad):
    """grad P_alpha = 2 A'V(Ax - b) + 2 alpha x (6.58) with Q = I, c = 0; returns its 2-norm."""
    m, nk = N.shape
    p = AinN.shape[0]
    for j in range(nk):
        grad[j] = 2.0 * alpha * x[j]
    for i in range(m):
        if r[i] > 0.0:  # row N_i
            for j in range(nk):
                grad[j] += 2.0 * r[i] * N[i, j]
        if r[m + i] > 0.0:  # row -N_i
            for j in range(nk):
                grad[j] -= 2.0 * r[m + i] * N[i, j]
    for q in range(p):
        if r[2 * m + q] > 0.0:
            for j in range(nk):
                grad[j] += 2.0 * r[2 * m + q] * AinN[q, j]
    s = 0.0
    for j in range(nk):
        s += grad[j] * grad[j]
    return np.sqrt(s)


@njit(cache=True)
def _add_outer(Hp, M, i, nk, scale):
    """Upper triangle of Hp += scale M_i M_i' for row i of M (indexed in place: a row view costs ~20 ns)."""
    for a in range(nk):
        ra = scale * M[i, a]
        if ra != 0.0:
            for b in range(a, nk):
                Hp[a, b] += ra * M[i, b]


@njit(cache=True)
def _hessian(alpha, N, AinN, r, Hp, gather):
    """H_P = 2 (A'VA + alpha I) (6.60), from the violated rows."""
    m, nk = N.shape
    p = AinN.shape[0]
    if nk >= BLAS_FROM:
        nv = 0
        for i in range(m):
            if r[i] > 0.0 or r[m + i] > 0.0:
                for j in range(nk):
                    gather[nv, j] = N[i, j]
                nv += 1
        for q in range(p):
            if r[2 * m + q] > 0.0:
                for j in range(nk):
                    gather[nv, j] = AinN[q, j]
                nv += 1
        _gram(gather, gather, nv, nk, 2.0, 0.0, Hp)
        for a in range(nk):
            Hp[a, a] += 2.0 * alpha
        return
    for a in range(nk):
        for b in range(a, nk):
            Hp[a, b] = 0.0
        Hp[a, a] = 2.0 * alpha
    for i in range(m):
        if r[i] > 0.0 or r[m + i] > 0.0:
            _add_outer(Hp, N, i, nk, 2.0)
    for q in range(p):
        if r[2 * m + q] > 0.0:
            _add_outer(Hp, AinN, q, nk, 2.0)
    for a in range(nk):
        for b in range(a):
            Hp[a, b] = Hp[b, a]


@njit(cache=True)
def _penalty_curvature(N, AinN, r, violated, valid, S, gather):
    """S = 2 A'VA for the rows violated at r (r > 0), kept up to date across Newton steps.

    A'VA depends on x only through the violated set, marked in ``violated`` (1.0) for the S held
    when ``valid``. Unchanged set: S is reused; a few changed rows (fewer than half the violated
    ones): S += 2 (sum over new rows a a' - sum over dropped rows a a'); else S is formed anew."""
    m, nk = N.shape
    rows = r.shape[0]
    changed, nviol = 0, 0
    for i in range(rows):
        now = r[i] > 0.0
        if now:
            nviol += 1
        if now != (violated[i] > 0.0):
            changed += 1
    if valid and changed == 0:
        return
    if not valid or 2 * changed >= nviol:
        for i in range(rows):
            violated[i] = 1.0 if r[i] > 0.0 else 0.0
        _hessian(0.0, N, AinN, r, S, gather)
        return
    blas = nk >= BLAS_FROM
    c = 0
    for i in range(rows):
        now = r[i] > 0.0
        if now == (violated[i] > 0.0):
            continue
        violated[i] = 1.0 if now else 0.0
        M, row = (N, i % m) if i < 2 * m else (AinN, i - 2 * m)
        sign = 1.0 if now else -1.0
        if blas:  # Y = changed rows in gather[:changed], Z = signed rows below them: S += 2 Z'Y
            for j in range(nk):
                gather[c, j] = M[row, j]
                gather[changed + c, j] = sign * M[row, j]
            c += 1
        else:
            _add_outer(S, M, row, nk, 2.0 * sign)
    if blas:
        _gram(gather[:changed], gather[changed:2 * changed], changed, nk, 2.0, 1.0, S)
    else:
        for a in range(nk):
            for b in range(a):
                S[a, b] = S[b, a]


@njit(cache=True, inline="always")
def _violated_count(r):
    """Number of rows of (6.9c) violated at r (r > 0): the rank of A'VA's factor Av."""
    nv = 0
    for i in range(r.shape[0]):
        if r[i] > 0.0:
            nv += 1
    return nv


@njit(cache=True, fastmath=REASSOC)
def _low_rank_point(x, alpha, N, AinN, u0, lb, ub, bnull, r, kappa_max, Av, K, LK, c):
    """x + p of (6.41)-(6.42) when few rows are violated (see reference.low_rank_newton_point): P_alpha
    is quadratic on the piece of the current V, so the Newton point is the minimiser of
    alpha ||x||^2 + ||Av x - bv||^2, x = Av' (alpha I + Av Av')^-1 bv, an nv x nv system instead of
    the (m - k) x (m - k) Hessian. (6.42) adds gamma_H I to H = 2 (alpha I + Av'Av): alpha' = alpha +
    gamma_H / 2 and x + p = s x + Av' (alpha' I + Av Av')^-1 (bv - s Av x), s = gamma_H / (2 alpha').
    The condition number is (alpha + lambda_max(Av Av')) / alpha exactly (alpha is an eigenvalue of
    H / 2 when nv < m - k), estimated by max_i (Av Av')_ii. Writes x + p to x; False if both
    factorisations fail. Av, K, LK, c: scratch of nv x (m - k), nv x nv (twice) and nv."""
    m, nk = N.shape
    p = AinN.shape[0]
    nv = 0
    for i in range(m):  # the violated rows of (6.9c), signed, and their b
        if r[i] > 0.0:
            for j in range(nk):
                Av[nv, j] = N[i, j]
            c[nv] = ub[i] - u0[i]
            nv += 1
        if r[m + i] > 0.0:
            for j in range(nk):
                Av[nv, j] = -N[i, j]
            c[nv] = u0[i] - lb[i]
            nv += 1
    for q in range(p):
        if r[2 * m + q] > 0.0:
            for j in range(nk):
                Av[nv, j] = AinN[q, j]
            c[nv] = bnull[q]
            nv += 1
    kmax = 0.0
    for a in range(nv):  # K = Av Av' (lower triangle read by _cholesky)
        ra = Av[a]
        for b in range(a + 1):
            rb = Av[b]
            acc = 0.0
            for j in range(nk):
                acc += ra[j] * rb[j]
            K[a, b] = acc
        kmax = max(kmax, K[a, a])
    shift, s = alpha, 0.0
    ok = False
    if alpha + kmax < kappa_max * alpha:
        ok = _cholesky_shifted(K, nv, shift, LK)
    if not ok:  # (6.42): gamma_H = max_j H_jj / kappa_max, H_jj = 2 (alpha + sum_v Av_vj^2)
        hmax = 0.0
        for j in range(nk):
            acc = 0.0
            for a in range(nv):
                acc += Av[a, j] * Av[a, j]
            hmax = max(hmax, acc)
        gamma = 2.0 * (alpha + hmax) / kappa_max
        shift = alpha + 0.5 * gamma
        s = 0.5 * gamma / shift
        if not _cholesky_shifted(K, nv, shift, LK):
            return False
        for a in range(nv):
            ra = Av[a]
            acc = 0.0
            for j in range(nk):
                acc += ra[j] * x[j]
            c[a] -= s * acc
    _chol_solve(LK, c, c, nv)
    for j in range(nk):
        x[j] *= s
    for a in range(nv):
        ca, ra = c[a], Av[a]
        for j in range(nk):
            x[j] += ca * ra[j]
    return True


@njit(cache=True, fastmath=REASSOC)
def _cholesky_shifted(K, n, shift, L):
    """_cholesky of K + shift I (K's diagonal restored afterwards)."""
    for a in range(n):
        K[a, a] += shift
    ok = _cholesky(K, L, n)
    for a in range(n):
        K[a, a] -= shift
    return ok


@njit(cache=True)
def _shifted(S, alpha, Hp):
    """H_P = 2 A'VA + 2 alpha I (6.60) from S = 2 A'VA."""
    nk = S.shape[0]
    for a in range(nk):
        for b in range(nk):
            Hp[a, b] = S[a, b]
        Hp[a, a] += 2.0 * alpha


# --- 6.3.6: gradient projection -------------------------------------------------------------------------


@njit(cache=True)
def _gp_gradient(G, cG, u, g):
    """g = G u + cG (6.34)."""
    _matvec(G, u, g, cG)


@njit(cache=True)
def _cauchy_point(G, cG, u, lb, ub, uc, g, d, t, gc, Gd):
    """(6.45)-(6.46): first local minimiser along proj[u - l g(u)]; result in uc. The gradient at uc
    (gc) and G d (Gd) are updated along the path instead of recomputed, O(m^2) in all."""
    m = u.shape[0]
    _gp_gradient(G, cG, u, g)
    for i in range(m):
        uc[i] = u[i]
        gc[i] = g[i]
        if g[i] > 0.0:
            t[i] = (u[i] - lb[i]) / g[i]
        elif g[i] < 0.0:
            t[i] = (u[i] - ub[i]) / g[i]
        else:
            t[i] = np.inf
        if np.isnan(t[i]):
            t[i] = np.inf
        d[i] = -g[i] if t[i] > 0.0 else 0.0
    for i in range(m):
        Gd[i] = 0.0
    _matvec(G, d, Gd, Gd)
    t_prev = 0.0
    while True:
        t_next = np.inf  # the next breakpoint: smallest t_i > t_prev
        for i in range(m):
            if t[i] > t_prev and t[i] < t_next:
                t_next = t[i]
        slope = 0.0
        curvature = 0.0
        for i in range(m):
            slope += gc[i] * d[i]
            curvature += d[i] * Gd[i]
        if slope >= 0.0:
            return
        step = t_next - t_prev
        if curvature > 0.0 and -slope / curvature < step:
            lam = -slope / curvature
            for i in range(m):
                uc[i] += lam * d[i]
            return
        if not np.isfinite(step):
            return
        for i in range(m):
            uc[i] += step * d[i]
            gc[i] += step * Gd[i]
        for i in range(m):
            if t[i] == t_next:
                bound = lb[i] if g[i] > 0.0 else ub[i]
                delta = bound - uc[i]
                di = d[i]
                uc[i] = bound
                d[i] = 0.0
                for j in range(m):  # G is symmetric: row i is column i
                    gc[j] += G[i, j] * delta
                    Gd[j] -= G[i, j] * di
        t_prev = t_next


@njit(cache=True)
def _subspace_step(G, cG, uc, lb, ub, k, shift, uH, gc, free, Gs, Ls, cs, ps, prev, state):
    """(6.47)-(6.53): modified Newton step on the free variables, largest feasible length <= 1.

    prev[:state[1]] is the free set whose factor Ls holds when state[0] == 1: an unchanged free set
    (the usual case once the active set has settled) reuses it, the same numbers as refactorising."""
    m = uc.shape[0]
    nf = 0
    for i in range(m):
        uH[i] = uc[i]
        if uc[i] > lb[i] and uc[i] < ub[i]:
            free[nf] = i
            nf += 1
    if nf == 0:
        return
    _gp_gradient(G, cG, uc, gc)
    for a in range(nf):
        cs[a] = gc[free[a]]
    same = state[0] == 1 and state[1] == nf
    if same:
        for a in range(nf):
            if prev[a] != free[a]:
                same = False
                break
    if not same:
        state[0] = 0
        for a in range(nf):
            for b in range(nf):
                Gs[a, b] = G[free[a], free[b]]
        if nf > k:
            for a in range(nf):
                Gs[a, a] += shift  # (6.52)
        if not _factor_plain(Gs, nf, Ls):
            for a in range(nf):
                Gs[a, a] += shift
            if not _factor_plain(Gs, nf, Ls):
                return
        for a in range(nf):
            prev[a] = free[a]
        state[0], state[1] = 1, nf
    _chol_solve(Ls, cs, ps, nf)
    lH = 1.0
    for a in range(nf):
        pa = -ps[a]
        ps[a] = pa
        i = free[a]
        if pa > 0.0:
            lH = min(lH, (ub[i] - uc[i]) / pa)
        elif pa < 0.0:
            lH = min(lH, (lb[i] - uc[i]) / pa)
    for a in range(nf):
        i = free[a]
        uH[i] = min(max(uc[i] + lH * ps[a], lb[i]), ub[i])


@njit(cache=True)
def _gradient_projection(GB, Gv, u, lb, ub, k, gp_max_iter, gp_tol, gp_shift, G, cG, uc, uH, g, d, t, gc,
                         iws, Gs, Ls, cs, ps):
    """min over the box of 1/2 u'Gu + cG'u (6.33); u in/out; iws: int scratch of 2 m + 2.
    Returns (iterations, converged)."""
    m = u.shape[0]
    free, prev, state = iws[:m], iws[m:2 * m], iws[2 * m:2 * m + 2]
    state[0] = 0
    kk = GB.shape[0]
    # G = GB'GB and cG = -GB'Gv (6.33), by rows of GB (contiguous; G through BLAS from BLAS_FROM on)
    for i in range(m):
        cG[i] = 0.0
    for q in range(kk):
        for i in range(m):
            cG[i] -= GB[q, i] * Gv[q]
    if m >= BLAS_FROM:  # through a row-major copy in Gs's memory (GB is the caller's, of any layout)
        GBc = Gs.reshape(Gs.size)[:kk * m].reshape(kk, m)
        for q in range(kk):
            for i in range(m):
                GBc[q, i] = GB[q, i]
        _gram(GBc, GBc, kk, m, 1.0, 0.0, G)
    else:
        for i in range(m):
            for j in range(m):
                G[i, j] = 0.0
        for q in range(kk):
            for i in range(m):
                a = GB[q, i]
                for j in range(i, m):
                    G[i, j] += a * GB[q, j]
        for i in range(m):
            for j in range(i):
                G[i, j] = G[j, i]
    gmax = 0.0
    for i in range(m):
        gmax = max(gmax, G[i, i])
    shift = gp_shift * max(gmax, 1e-300)
    for it in range(1, gp_max_iter + 1):
        _cauchy_point(G, cG, u, lb, ub, uc, g, d, t, gc, cs)
        _subspace_step(G, cG, uc, lb, ub, k, shift, uH, gc, free, Gs, Ls, cs, ps, prev, state)
        dmax, umax_abs = 0.0, 0.0
        for i in range(m):
            dmax = max(dmax, abs(uH[i] - u[i]))
            umax_abs = max(umax_abs, abs(uH[i]))
            u[i] = uH[i]
        if dmax < gp_tol * (1.0 + umax_abs):  # (6.54)
            return it, True
    return gp_max_iter, False


@njit(cache=True)
def _equal_singular_values(GB, tol):
    """True when GB GB' = s I up to tol * s (see reference.equal_singular_values)."""
    kk, m = GB.shape
    s = 0.0
    for a in range(kk):
        for i in range(m):
            s += GB[a, i] * GB[a, i]
    s /= kk
    for a in range(kk):
        for b in range(a, kk):
            d = 0.0
            for i in range(m):
                d += GB[a, i] * GB[b, i]
            if a == b:
                d -= s
            if abs(d) > tol * s:
                return False
    return True


# --- Algorithm 1, by phase as in solvers.epa.reference: setup (steps 1-2), the exterior-point iterations
# (steps 3-4), the result (step 5). Each phase carves the views it uses from the workspaces: an array
# passed into a function (inlined or not) costs its reference counting, about 12 ns an array, measured
# on _rows_or_whole, so the phases take the workspaces and the caller's arrays, not each other's views.


@njit(cache=True)
def epa_core(H, cu, Aeq, beq, lb, ub, Ain, bin_, GB, Gv, ws, iws, u_out):
    """EPA (Algorithm 1) for min u'Wu + c_u'u, W = wscale H, s.t. Aeq u = beq, lb <= u <= ub,
    Ain u <= bin_; gradient projection on 1/2 ||GB u - Gv||^2 (6.33) when unattainable; u_out: result.
    ws: float workspace carved by ``workspace_layout``, whose head holds fopt (the float options,
    EPAOptions.pack()[1]), wscale, info and x; iws: int64 workspace (``int_workspace_layout``) whose head
    is iopt. Every slot is named in :mod:`solvers.epa.options` (I_*, F_*, INFO_*), where the in/out
    meaning of each state slot is documented. (The state lives in the workspaces because every
    argument of a jitted call costs about 60 ns of dispatch, measured: 18 arguments 1.06 us, 12 0.69 us.)

    Deferred setup: the thesis forms N (6.38) with u0 from the same QR "at no extra cost"; here the QR
    is kept as Householder reflectors, u0 (6.40) needs only Rhat and Qhat y (the reflectors applied to
    [y; 0]), and Qbar, N and A_in N (and scale) are formed only when u0 violates the constraints and
    the iterations start, so a problem whose u0 is feasible (6.2.1) never pays for them.
    Without general inequalities (p = 0) and from LAZY_FROM variables on, N is never formed whole:
    only its rows of violated bounds, when first needed (_rows_or_whole), kept while W and A_eq stay.
    x: hot-start x in, final x out. info[INFO_ALPHA]: the final alpha (the hot start's alpha_start when
    it is > 0); out: info[INFO_STATUS], [INFO_EXTERIOR], [INFO_GP], [INFO_NEWTON]: status, exterior
    iterations, gp iterations, Newton solves. Returns the status code (solvers.epa.options).
    """
    lay = workspace_layout(H.shape[0], Aeq.shape[0], Ain.shape[0], iws[I_WINDOW])
    code, c0, pen = _setup(H, cu, Aeq, beq, lb, ub, Ain, bin_, ws, iws, lay)  # steps 1-2
    if code >= NOT_POSITIVE_DEFINITE:
        ws[INFO + INFO_STATUS] = code
        return code
    if pen == 0.0:  # u0 feasible (6.2.1): done after step 2
        return _finish_at_u0(lb, ub, ws, lay, u_out)
    k = Aeq.shape[0]
    mode, scale = _iteration_setup(lb, ub, Ain, ws, iws, lay, k)
    state = _exterior_iterations(lb, ub, Ain, ws, iws, lay, k, mode, scale, c0, pen)  # steps 3-4
    return _finish(GB, Gv, lb, ub, bin_, ws, iws, lay, k, state, scale, u_out)  # step 5


@njit(cache=True, inline="always")
def _setup(H, cu, Aeq, beq, lb, ub, Ain, bin_, ws, iws, lay):
    """Steps 1-2: the factorisations that iopt[I_REFACTOR] asks for (W, A_eq: Cholesky of W and the QR
    (6.35)-(6.37), _factor_problem; the state built on them invalidated), u0 (6.40), b_in - A_in u0 of the
    rows (6.9c), and the residuals r, u = u0 and penalty v of x = 0. A session (nothing refactorised, m >=
    SESSION_U0_FROM) takes u0 from the kept M and c_u parts. N (6.38) and A_in N wait for the iterations
    (_iteration_setup): iopt[I_N_VALID] bit 1 marks N, bit 2 A_in N current. Returns (code, c0, v(0))."""
    m, k = H.shape[0], Aeq.shape[0]
    iopt = iws[:IOPT_LEN]
    L, RVt = ws[lay.L:lay.Qf].reshape(m, m), ws[lay.RVt:lay.tau].reshape(k, m)
    tau, winvc, u0, u, tmp = ws[lay.tau:lay.N], ws[lay.winvc:lay.u0], ws[lay.u0:lay.u], ws[lay.u:lay.tmp], ws[
        lay.tmp:lay.y]
    y, bnull, r = ws[lay.y:lay.bnull], ws[lay.bnull:lay.r], ws[lay.r:lay.x]
    refactor = iopt[I_REFACTOR]
    if refactor & 3:
        iopt[I_S_VALID] = 0  # S belongs to the old N / A_in N
        iopt[I_N_VALID] &= 1 if refactor == REFACTOR_INEQUALITIES else 0
    if refactor & 1:
        code = _factor_problem(H, ws[WSCALE], Aeq, L, ws[lay.BWT:lay.RVt].reshape(m, k), RVt, tau,
                               ws[lay.Qf:lay.BWT].reshape(m, m), ws[F_RANK_TOL], tmp, iopt[I_FACTOR_GIVEN] == 1)
        if code >= NOT_POSITIVE_DEFINITE:
            return code, 0.0, 0.0
        iopt[I_DIAGONAL] = code  # 1: W (and L) diagonal
        int_lay = int_workspace_layout(m)
        iws[int_lay.rowok:int_lay.size] = 0  # no row of the lazy N is formed
        iopt[I_M_VALID] = 0
        iopt[I_C_VALID] = 0
    diagonal = iopt[I_DIAGONAL] == 1
    if refactor == 0 and m >= SESSION_U0_FROM:  # a session: u0 from the kept M and c_u parts
        Mt, csave = ws[lay.Mt:lay.zc].reshape(k, m), ws[lay.csave:lay.qz]
        qz, bw = ws[lay.qz:lay.bw], ws[lay.bw:lay.zz]
        if iopt[I_M_VALID] == 0:
            _session_basis(L, diagonal, RVt, tau, Mt, tmp)
            iopt[I_M_VALID] = 1
        if iopt[I_C_VALID] == 0 or not _same(cu, csave):
            ws[lay.zz] = _session_c(cu, Aeq, L, diagonal, RVt, tau, winvc, ws[lay.zc:lay.csave], qz, bw, csave, tmp)
            iopt[I_C_VALID] = 1
        c0 = _session_u0(cu, beq, RVt, Mt, winvc, qz, bw, ws[lay.zz], y, u0)
    else:
        c0 = _initial_solution(cu, Aeq, beq, L, diagonal, RVt, tau, winvc, y, u0, tmp, u)  # u: scratch here
        iopt[I_C_VALID] = 0  # winvc is this call's
    for q in range(Ain.shape[0]):  # b of the A_in rows: b_in - A_in u0
        s = bin_[q]
        for i in range(m):
            s -= Ain[q, i] * u0[i]
        bnull[q] = s
    return 0, c0, _violations_at_u0(u0, lb, ub, bnull, u, r)


@njit(cache=True, inline="always")
def _finish_at_u0(lb, ub, ws, lay, u_out):
    """The result of a call whose u0 is feasible: u0 (clipped to the box by rounding), x = 0, no counts."""
    for i in range(u_out.shape[0]):
        u_out[i] = min(max(ws[lay.u0 + i], lb[i]), ub[i])
    for j in range(lay.L - HEAD):  # x, the head's last slots
        ws[HEAD + j] = 0.0
    for j in range(INFO_LEN):
        ws[INFO + j] = 0.0
    return SOLVED


@njit(cache=True, inline="always")
def _iteration_setup(lb, ub, Ain, ws, iws, lay, k):
    """What the iterations read of the nullspace (6.38): N and A_in N formed (_nullspace) unless current,
    or in the lazy mode only the rows of N that the violations at x = 0 need; and the scale of the
    relative tolerances, 1 + max |b_i| over the finite rows of (6.9d) (EPAOptions). Returns (residual mode,
    scale); the mode: explicit N in loops (0) or through BLAS (1), or the lazy N (2), used only right
    after a factorisation (a call reusing it, a session, forms N once and keeps it). The views are
    carved only where used (a session's N is current) and u0, b are read by offset (~15 ns a view)."""
    m, p = lb.shape[0], Ain.shape[0]
    nk = m - k
    iopt = iws[:IOPT_LEN]
    mode = 1 if nk >= GEMV_FROM else 0
    lazy = p == 0 and m >= LAZY_FROM and iopt[I_REFACTOR] & 1 and not iopt[I_N_VALID] & 1
    if lazy or iopt[I_N_VALID] != 3:
        L, RVt, tau = ws[lay.L:lay.Qf].reshape(m, m), ws[lay.RVt:lay.tau].reshape(k, m), ws[lay.tau:lay.N]
        Qf, BWT = ws[lay.Qf:lay.BWT].reshape(m, m), ws[lay.BWT:lay.RVt].reshape(m, k)
        N, AinN = ws[lay.N:lay.AinN].reshape(m, nk), ws[lay.AinN:lay.winvc].reshape(p, nk)
        tmp, scratch = ws[lay.tmp:lay.y], ws[lay.iterations:]
        if lazy:
            int_lay = int_workspace_layout(m)
            mode = _rows_or_whole(mode, ws[lay.r:lay.x], L, iopt[I_DIAGONAL] == 1, RVt, tau, N,
                                  iws[int_lay.rowok:int_lay.size], int(LAZY_ROWS * k) + 1, BWT, Qf, Ain, AinN, tmp,
                                  scratch, iopt)
        else:
            _nullspace(L, BWT, RVt, tau, Qf, N, Ain, AinN, tmp, scratch, iopt)
    scale = 0.0
    for i in range(m):
        if np.isfinite(ub[i]):
            scale = max(scale, abs(ub[i] - ws[lay.u0 + i]))
        if np.isfinite(lb[i]):
            scale = max(scale, abs(ws[lay.u0 + i] - lb[i]))
    for q in range(p):
        if np.isfinite(ws[lay.bnull + q]):
            scale = max(scale, abs(ws[lay.bnull + q]))
    return mode, scale + 1.0


@njit(cache=True, inline="always")
def _exterior_iterations(lb, ub, Ain, ws, iws, lay, k, mode, scale, c0, pen):
    """Steps 3-4 of Algorithm 1 from x = 0 or the hot start (x in the workspace's x; u, r and pen belong to
    x = 0 on entry). The Newton steps of 4.1) are written in the loop (no function boundary on every
    step). Returns (exterior iterations, converged, alpha_ok, Newton solves, residual mode, whether r
    holds x's residuals)."""
    m, p = lb.shape[0], Ain.shape[0]
    nk = m - k
    iopt, int_lay = iws[:IOPT_LEN], int_workspace_layout(m)
    diagonal, rowok = iopt[I_DIAGONAL] == 1, iws[int_lay.rowok:int_lay.size]
    explicit, rows_max = (1 if nk >= GEMV_FROM else 0), int(LAZY_ROWS * k) + 1
    L, RVt, tau = ws[lay.L:lay.Qf].reshape(m, m), ws[lay.RVt:lay.tau].reshape(k, m), ws[lay.tau:lay.N]
    Qf, BWT = ws[lay.Qf:lay.BWT].reshape(m, m), ws[lay.BWT:lay.RVt].reshape(m, k)
    N, AinN = ws[lay.N:lay.AinN].reshape(m, nk), ws[lay.AinN:lay.winvc].reshape(p, nk)
    u0, u, tmp, bnull, r = ws[lay.u0:lay.u], ws[lay.u:lay.tmp], ws[lay.tmp:lay.y], ws[lay.bnull:lay.r], ws[
        lay.r:lay.x]
    x, xn, hist, grad, step = ws[lay.x:lay.Mt], ws[lay.xn:lay.grad], ws[lay.hist:lay.S], ws[lay.grad:lay.step], ws[
        lay.step:lay.Hp]
    Hp, Lh = ws[lay.Hp:lay.Lh].reshape(nk, nk), ws[lay.Lh:lay.hist].reshape(nk, nk)
    S, violated = ws[lay.S:lay.violated].reshape(nk, nk), ws[lay.violated:lay.gather]
    gather = ws[lay.gather:lay.gather + (m + p) * nk].reshape(m + p, nk) if nk >= BLAS_FROM else Hp
    low_rows = ws[lay.gather:lay.gather + (m + p) * nk].reshape(m + p, nk)  # Av of _low_rank_point
    scratch = ws[lay.free:]  # free during the iterations (the gradient projection's views after them)
    kappa_max, grad_stop = ws[F_KAPPA_MAX], ws[F_GRAD_TOL] * scale
    f_offset = max(0.0, -c0) + ws[F_F_OFFSET]  # f+(x) = f(x) + f_offset of (6.43), EPAOptions.f_offset
    alpha, alpha_ok, hot = _initial_alpha(x, ws, iopt, c0 + f_offset, pen)  # step 3)
    # S = 2 A'VA of the marked violated set survives a call while N and A_in N stay (the next call of
    # a closed loop then updates it by the rows whose violation changed instead of forming it anew)
    s_valid = iopt[I_REFACTOR] == 0 and iopt[I_S_VALID] == 1
    n_hist, newton_total, converged, it = 1, 0, False, 0
    _copy(x, hist)
    r_is_x = not hot  # r, u and pen belong to x (not to a discarded Newton point, nor x = 0 before a hot start)
    for it in range(1, iopt[I_MAX_ITER] + 1):  # noqa: B007 - the count is read after the loop
        for j in range(nk):  # 4.1) Newton steps (6.41)-(6.42) from x for the current alpha
            xn[j] = x[j]
        if not r_is_x:
            pen = _residuals_of(mode, xn, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
            if mode == 2:  # (see _rows_or_whole)
                mode = _rows_or_whole(explicit, r, L, diagonal, RVt, tau, N, rowok, rows_max, BWT, Qf, Ain, AinN,
                                      tmp, scratch, iopt)
        r_is_x = False
        for _s in range(iopt[I_NEWTON_STEPS]):
            newton_total += 1
            nv = _violated_count(r)
            if 2 * nv <= nk:  # few violated rows: the nv x nv form of the same Newton point
                s_valid = False  # S and its marks are not kept up to date on this path
                iopt[I_S_VALID] = 0
                if not _low_rank_point(xn, alpha, N, AinN, u0, lb, ub, bnull, r, kappa_max, low_rows,
                                       Hp[:nv, :nv], Lh[:nv, :nv], step):
                    break
            else:
                _gradient(xn, alpha, N, AinN, r, grad)
                _penalty_curvature(N, AinN, r, violated, s_valid, S, gather)
                s_valid = True
                iopt[I_S_VALID] = 1
                _shifted(S, alpha, Hp)
                if not _factor(Hp, nk, Lh, kappa_max):
                    break
                _chol_solve(Lh, grad, step, nk)
                for j in range(nk):
                    xn[j] -= step[j]
            pen = _residuals_of(mode, xn, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
            if mode == 2:  # (see _rows_or_whole)
                mode = _rows_or_whole(explicit, r, L, diagonal, RVt, tau, N, rowok, rows_max, BWT, Qf, Ain, AinN,
                                      tmp, scratch, iopt)
            if _gradient(xn, alpha, N, AinN, r, grad) < grad_stop:  # xn minimises P_alpha: success
                r_is_x = True
                break
        if r_is_x:  # 4.2) penalty parameter (6.43), then 4.3) the stopping criteria on x's residuals in r
            alpha_ok = alpha
            n_hist += 1
            alpha, converged = _accept(ws, lay, nk, alpha, pen, c0, f_offset, n_hist, iopt[I_WINDOW], scale)
            if converged:
                break
        else:  # 4.2) (6.44)
            alpha = 0.5 * (alpha_ok + alpha)
    return it, converged, alpha_ok, newton_total, mode, r_is_x


@njit(cache=True, inline="always")
def _initial_alpha(x, ws, iopt, f_plus, pen):
    """Step 3) (6.3.5): the hot start from the last call, x = delta_1 x_last and alpha_1 = max(delta_2
    alpha_last, hot_alpha_min), or the cold start x = 0, alpha_1 = min(alpha_0 / 2, v(0) / f+(0)).
    Returns (alpha_1, alpha_ok, whether x is the hot start's)."""
    nk = x.shape[0]
    alpha_last = ws[INFO + INFO_ALPHA] if iopt[I_HOT] == 1 else 0.0
    if alpha_last > 0.0:
        shrink = ws[F_HOT_SHRINK]
        for j in range(nk):
            x[j] = shrink * ws[HEAD + j]
        alpha = max(ws[F_HOT_ALPHA_FACTOR] * alpha_last, ws[F_HOT_ALPHA_MIN])
        return alpha, max(ws[F_ALPHA_INIT], 2.0 * alpha), True
    _fill(x, 0.0)
    alpha_ok = ws[F_ALPHA_INIT]
    return min(0.5 * alpha_ok, pen / f_plus), alpha_ok, False


@njit(cache=True, inline="always")
def _accept(ws, lay, nk, alpha, pen, c0, f_offset, n_hist, window, scale):
    """4.2)-4.3) after a successful iteration, on the workspace by offset (no views: this runs on every
    iteration): x = xn; alpha = min(alpha / 2, v(x) / f+(x)) (6.43), f+(x) = x'x + c0 + f_offset (Q = I, c = 0),
    kept above the smallest normal number; x, the n_hist-th success, into the ring buffer of the last
    window + 1; the stop (see reference._converged): x violates (6.9b) by at most violation_tol * scale,
    or moved at most progress_tol * scale (max norm) over the last window successes (6.3.1).
    Returns (alpha, stop)."""
    slot = lay.hist + ((n_hist - 1) % (window + 1)) * nk
    xx = 0.0
    for j in range(nk):
        xj = ws[lay.xn + j]
        ws[lay.x + j] = xj
        ws[slot + j] = xj
        xx += xj * xj
    alpha = max(min(0.5 * alpha, pen / (xx + c0 + f_offset)), 2.2250738585072014e-308)
    worst = 0.0
    for i in range(lay.r, lay.x):
        if ws[i] > worst:
            worst = ws[i]
    if worst <= ws[F_VIOLATION_TOL] * scale:
        return alpha, True
    if n_hist <= window:
        return alpha, False
    old = lay.hist + ((n_hist - 1 - window) % (window + 1)) * nk
    dmax = 0.0
    for j in range(nk):
        dmax = max(dmax, abs(ws[lay.x + j] - ws[old + j]))
    return alpha, dmax <= ws[F_PROGRESS_TOL] * scale


@njit(cache=True, inline="always")
def _finish(GB, Gv, lb, ub, bin_, ws, iws, lay, k, state, scale, u_out):
    """Step 5): u_out = x's u projected onto the box (6.15), x kept for a hot start, and the status: solved
    when u is feasible to feas_tol * scale, the iterations converged and the optimality certificate
    (_certified, reference.certified_optimum) holds, u_out then being the certified point's u
    (numerical_error when the certificate fails: x's u, not shown optimal); for an unattainable v the
    gradient projection (6.33) to the box-feasible minimiser of ||GB u - Gv||^2 when iopt[I_GP_MODE]
    asks for it (always, or "auto": unless GB has equal singular values). Writes the info slots."""
    it, converged, alpha_ok, newton_total, mode, r_is_x = state
    m = lb.shape[0]
    nk, p = m - k, lay.r - lay.bnull
    iopt = iws[:IOPT_LEN]
    x, u, r = ws[lay.x:lay.Mt], ws[lay.u:lay.tmp], ws[lay.r:lay.x]
    if not r_is_x:
        _residuals_of(mode, x, ws[lay.u0:lay.u], ws[lay.N:lay.AinN].reshape(m, nk), lb, ub,
                      ws[lay.AinN:lay.winvc].reshape(p, nk), ws[lay.bnull:lay.r], u, r, ws[lay.L:lay.Qf].reshape(m, m),
                      iopt[I_DIAGONAL] == 1, ws[lay.RVt:lay.tau].reshape(k, m), ws[lay.tau:lay.N])
    worst = 0.0
    for i in range(r.shape[0]):
        if r[i] > worst:
            worst = r[i]
    for i in range(m):
        u_out[i] = min(max(u[i], lb[i]), ub[i])  # (6.15)
    _copy(x, ws[HEAD:HEAD + nk])
    gp_it = 0
    if worst <= ws[F_FEAS_TOL] * scale:
        status = SOLVED if converged else MAX_ITER
        if converged:
            int_lay = int_workspace_layout(m)
            L, RVt, tau = ws[lay.L:lay.Qf].reshape(m, m), ws[lay.RVt:lay.tau].reshape(k, m), ws[lay.tau:lay.N]
            N, AinN = ws[lay.N:lay.AinN].reshape(m, nk), ws[lay.AinN:lay.winvc].reshape(p, nk)
            u0, bnull, xs = ws[lay.u0:lay.u], ws[lay.bnull:lay.r], ws[lay.xn:lay.grad]
            diagonal = iopt[I_DIAGONAL] == 1
            threshold = _certificate_threshold(lb, ub, bin_, scale)
            if not _certified(x, xs, N, AinN, u0, lb, ub, bnull, r, u, threshold, mode, L, diagonal, RVt, tau,
                              iws[int_lay.rowok:int_lay.size], ws[lay.tmp:lay.y],
                              ws[lay.gather:lay.gather + (m + p) * nk].reshape(m + p, nk), ws[lay.free:lay.size]):
                status = NUMERICAL_ERROR
                _residuals_of(mode, x, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
            for i in range(m):
                u_out[i] = min(max(u[i], lb[i]), ub[i])  # (6.15)
    else:
        status = INFEASIBLE if converged else MAX_ITER
        gp_mode = iopt[I_GP_MODE]
        if k > 0 and (gp_mode == 1 or (gp_mode == 2 and not _equal_singular_values(GB, ws[F_EQUAL_SV_TOL]))):
            int_lay = int_workspace_layout(m)
            gp_it, gp_ok = _unattainable(GB, Gv, lb, ub, ws, lay, iws[int_lay.gp:int_lay.rowok], iopt[I_GP_MAX_ITER],
                                         u_out)
            if not gp_ok:
                status = MAX_ITER
    info = ws[INFO:INFO + INFO_LEN]
    info[INFO_ALPHA] = alpha_ok
    info[INFO_STATUS] = status
    info[INFO_EXTERIOR] = it
    info[INFO_GP] = gp_it
    info[INFO_NEWTON] = newton_total
    return status


@njit(cache=True, inline="always")
def _certificate_threshold(lb, ub, bin_, scale):
    """reference.certificate_threshold: POLISH_TOL (1 + max |lb|, |ub|, |b_in| over the finite entries)
    + POLISH_ROUNDING eps scale."""
    data = 0.0
    for i in range(lb.shape[0]):
        if np.isfinite(lb[i]):
            data = max(data, abs(lb[i]))
        if np.isfinite(ub[i]):
            data = max(data, abs(ub[i]))
    for q in range(bin_.shape[0]):
        if np.isfinite(bin_[q]):
            data = max(data, abs(bin_[q]))
    return POLISH_TOL * (1.0 + data) + POLISH_ROUNDING * 2.220446049250313e-16 * scale


@njit(cache=True, inline="always")
def _certified(x, xs, N, AinN, u0, lb, ub, bnull, r, u, threshold, mode, L, diagonal, RVt, tau, rowok, z, Av,
               scratch):
    """reference.certified_optimum in the workspace: S = the rows of (6.9c) with r > -threshold at x
    (r: x's residuals), then up to POLISH_PASSES passes of x_S = Av' w, (Av Av') w = b_S (Av: the rows
    of S, signed; one step of iterative refinement when x_S misses the threshold). True when
    w <= POLISH_SIGN_TOL max |w| and r(x_S) <= threshold, with xs = x_S and u, r its u and residuals.
    Otherwise rows of the wrong sign leave S and rows violated at x_S join it; a box row with both
    sides in S (lb = ub) is one equality row of S, its multiplier of either sign. The lazy nullspace:
    S starts with the rows formed (a row never violated on the path has multiplier 0 at its end), the
    others are formed when they join (z: scratch of length m). The row marks and the small systems live
    in ``scratch`` (the gradient projection's region, free here) when they fit, else in new arrays.
    Overwrites u and r (the caller recomputes x's on False)."""
    m, nk = N.shape
    rows = r.shape[0]
    need = rows + 5 * Av.shape[0] + 2 * Av.shape[0] * Av.shape[0]
    space = scratch if scratch.shape[0] >= need else np.empty(need)
    state = space[:rows]  # 1: in S, 2: in S as a fixed box row (an equality), 0: not in S
    for i in range(rows):
        state[i] = 0.0
    for i in range(rows):
        if r[i] > -threshold and not (mode == 2 and i < 2 * m and rowok[i % m] == 0):
            state[i] = 1
    for _pass in range(POLISH_PASSES):
        nv = 0
        for i in range(m):  # both sides of a box row (lb = ub): one equality row, its multiplier of either sign
            if state[i] != 0 and state[m + i] != 0:
                state[m + i] = 0
                state[i] = 2
        for i in range(rows):
            nv += state[i] != 0
        if nv > Av.shape[0]:
            return False
        index = space[rows:rows + nv]  # the rows of S, in order (as floats)
        buffer = space[rows + nv:rows + 5 * nv + 2 * nv * nv]  # c, w, K, its factor, _refine's scratch
        c, w = buffer[:nv], buffer[nv:2 * nv]
        a = 0
        for i in range(rows):
            if state[i] != 0:
                index[a] = i
                _active_row(i, a, mode, N, AinN, u0, lb, ub, bnull, L, diagonal, RVt, tau, rowok, z, Av, c)
                a += 1
        LK = buffer[2 * nv + nv * nv:2 * nv + 2 * nv * nv].reshape(nv, nv)
        if not _least_norm_point(Av, c, nv, nk, w, xs, buffer[2 * nv:2 * nv + nv * nv].reshape(nv, nv), LK):
            return False
        worst = _residuals_worst(mode, xs, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
        if worst > threshold:  # one step of iterative refinement (rounding in A_S A_S'), then judged
            _refine(Av, c, nv, nk, w, xs, LK, buffer[2 * nv + 2 * nv * nv:])
            worst = _residuals_worst(mode, xs, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
        wmax = 0.0
        for a in range(nv):
            wmax = max(wmax, abs(w[a]))
        certified = worst <= threshold
        for a in range(nv):
            if w[a] > POLISH_SIGN_TOL * wmax and state[int(index[a])] == 1:
                state[int(index[a])] = 0
                certified = False
        if certified:
            return True
        for i in range(rows):
            if r[i] > threshold and state[i] == 0:
                state[i] = 1
    return False


@njit(cache=True, inline="always")
def _active_row(i, a, mode, N, AinN, u0, lb, ub, bnull, L, diagonal, RVt, tau, rowok, z, Av, c):
    """Row a of Av and c: row i of (6.9c) (N_i, -N_i or (A_in N)_q) and its b; a row of the lazy N is
    formed first if it is not yet."""
    m, nk = N.shape
    if i >= 2 * m:
        for j in range(nk):
            Av[a, j] = AinN[i - 2 * m, j]
        c[a] = bnull[i - 2 * m]
        return
    row = i if i < m else i - m
    if mode == 2 and rowok[row] == 0:
        _nullspace_row(row, L, diagonal, RVt, tau, N, z)
        rowok[row] = 1
    sign = 1.0 if i < m else -1.0
    for j in range(nk):
        Av[a, j] = sign * N[row, j]
    c[a] = ub[row] - u0[row] if i < m else u0[row] - lb[row]


@njit(cache=True, fastmath=REASSOC)
def _least_norm_point(Av, c, nv, nk, w, xs, K, LK):
    """xs = Av' w with (Av Av') w = c for the first nv rows of Av; LK: the Cholesky factor of K = Av Av'
    (+ POLISH_SHIFT max diag I when it fails: dependent rows). False if both factorisations fail."""
    kmax = 0.0
    for a in range(nv):
        for b in range(a + 1):
            acc = 0.0
            for j in range(nk):
                acc += Av[a, j] * Av[b, j]
            K[a, b] = acc
        kmax = max(kmax, K[a, a])
    if not _cholesky(K, LK, nv):
        if not _cholesky_shifted(K, nv, POLISH_SHIFT * max(kmax, 2.2250738585072014e-308), LK):
            return False
    _chol_solve(LK, c, w, nv)
    _transposed_product(Av, w, nv, nk, xs)
    return True


@njit(cache=True, fastmath=REASSOC)
def _refine(Av, c, nv, nk, w, xs, LK, scratch):
    """One step of iterative refinement of _least_norm_point's w and xs (scratch: 2 nv floats)."""
    res, dw = scratch[:nv], scratch[nv:2 * nv]
    for a in range(nv):
        acc = c[a]
        for j in range(nk):
            acc -= Av[a, j] * xs[j]
        res[a] = acc
    _chol_solve(LK, res, dw, nv)
    for a in range(nv):
        w[a] += dw[a]
    _transposed_product(Av, w, nv, nk, xs)


@njit(cache=True, inline="always")
def _residuals_worst(mode, x, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau):
    """_residuals_of, then the largest residual (the worst violation of (6.9c), 0 if none)."""
    _residuals_of(mode, x, u0, N, lb, ub, AinN, bnull, u, r, L, diagonal, RVt, tau)
    worst = 0.0
    for i in range(r.shape[0]):
        worst = max(worst, r[i])
    return worst


@njit(cache=True, inline="always")
def _transposed_product(Av, w, nv, nk, xs):
    """xs = Av[:nv]' w."""
    for j in range(nk):
        xs[j] = 0.0
    for a in range(nv):
        wa = w[a]
        for j in range(nk):
            xs[j] += wa * Av[a, j]


@njit(cache=True, inline="always")
def _unattainable(GB, Gv, lb, ub, ws, lay, gp_ints, gp_max_iter, u):
    """The gradient projection (6.33) from u (in/out) in its region of the workspace; (iterations, converged)."""
    m = u.shape[0]
    G = ws[lay.gather:lay.gather + m * m].reshape(m, m)
    Gs, Ls = ws[lay.Gs:lay.Ls].reshape(m, m), ws[lay.Ls:lay.cG].reshape(m, m)
    cG, uc, uH, g = ws[lay.cG:lay.uc], ws[lay.uc:lay.uH], ws[lay.uH:lay.g], ws[lay.g:lay.gd]
    gd, gt, gc = ws[lay.gd:lay.gt], ws[lay.gt:lay.gc], ws[lay.gc:lay.cs]
    cs, ps = ws[lay.cs:lay.ps], ws[lay.ps:lay.size]
    return _gradient_projection(GB, Gv, u, lb, ub, GB.shape[0], gp_max_iter, ws[F_GP_TOL], ws[F_GP_SHIFT], G, cG,
                                uc, uH, g, gd, gt, gc, gp_ints, Gs, Ls, cs, ps)


@njit(cache=True, inline="always")
def _copy(src, dst):
    """dst[:n] = src, n = len(src), as a loop (a slice assignment between views of one workspace also
    tests them for overlap)."""
    for j in range(src.shape[0]):
        dst[j] = src[j]


@njit(cache=True, inline="always")
def _fill(a, value):
    for j in range(a.shape[0]):
        a[j] = value
