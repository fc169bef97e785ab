"""Normalized generalized inverse NINV (thesis chapter 4) and the tailored generalized inverse TINV (4.2).

A generalized inverse P of B (B P = I) maps v to u = P v; it is feasible for v in the subset
Pi(P) = B Theta(P), Theta(P) = R(P) cap Omega (3.31)-(3.32), of the attainable moment set Phi. Its
quality measure is the volume ratio p = V(Pi) / V(Phi) (4.1), invariant under factorisation (3.36)-(3.37).

NINV (sections 4.2-4.4) builds P from vertices of the box Omega = [-umax, umax] (4.15) and then the
factorisation (4.3) for which that P is a right-inverse. In the candidate's own factorisation
Pi is the normalised polytope {v : |S v|_inf <= 1} with S = diag(umax)^-1 Pn a sign matrix, so its
volume depends only on which rows of S occur (Theorem 4.4.1, Corollaries 4.4.1-4.4.2: 2 for k = 2;
4/3 (cross-polytope (4.17)) or 2 (parallelepiped (4.29)) for k = 3), and (4.51)-(4.52) give

    p(Pn) = V_norm(S) |det(B0 Pn)| / V(Phi0),      Phi0 = B0 Omega,

with B0 any full-row-rank factor of Bu. V(Phi0) is the volume of a zonotope, computed exactly as
2^k sum_I |det(B0 D)_I| over the k-column subsets I (D = diag(umax)); the thesis uses a convex hull.

The offline part (depends on (m, k) only, cached): the 2^(m-1) vertex sign vectors of Omega up to
reflection, and either the candidate table of the thesis (k-subsets of them filtered by (4.48), with
V_norm per candidate), or for k = 2, 3 the pair tables of the exact fast selection below.
The online part (Bu and umax, vectorised NumPy): the vertex images B0 D sigma and the scores.

Fast exact selection for k = 2, 3 (our addition; it equals the best of all vertex k-tuples, a
superset of the table filtered by (4.48), and replaces the thesis' O(2^((m-1)k) / k!) scan):
det(B0 D [a b c]) = sum_l a_l w_l with w_l = det[m_l, M b, M c] (M = B0 D, m_l its columns) is linear
in the free column a. For each pair (b, c) the best a is sign(w) (a cross-polytope, V = 4/3, score
4/3 sum|w|) or, for a parallelepiped (the rows of [a b c] miss one of the four sign classes, V = 2),
a = sign(w) on the rows where b_l c_l = +1 (or -1) and a = b elsewhere; those forced rows add
nothing to the determinant (sum_l b_l w_l = det[Mb, Mb, Mc] = 0), so the score is
2 max(sum_{b_l = c_l} |w_l|, sum_{b_l != c_l} |w_l|). Every triple has two members in the same half
of the vertex list, so the pairs within each half suffice: 2^(2m-3) m products, scored in float32
one actuator l at a time and the best re-scored in float64. For k = 2, V = 2 and the best partner
of b is sign(w) with w_l = det[m_l, M b]: 2^(m-1) m products.

Only candidates better than the weighted pseudoinverse with W = diag(1/umax) are accepted
(section 4.4.3); if none is, that pseudoinverse is returned (``method="wpinv"``).
"""

from __future__ import annotations

import copy
import itertools
import math
import time
from dataclasses import dataclass, field, replace
from functools import cache

import numpy as np
from scipy.linalg import null_space, qr
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    RankError,
    UnknownOptionError,
)
from workbench.qp import Status

__all__ = [
    "GeneralizedInverse",
    "normalized_inverse",
    "tailored_inverse",
    "ninv_allocate",
    "tinv_allocate",
    "normalized_volume",
    "zonotope_volume",
    "offline_tables",
    "inverse_volume_ratio",
    "NINVAllocator",
]

#: Offline tables larger than this many rows are refused (memory and time of the online part).
MAX_TABLE_ROWS = 1 << 23


@dataclass(frozen=True, eq=False)
class GeneralizedInverse:
    """A generalized inverse with its factorisation Bu = Bv B (4.3) and volume ratio (4.1).

    Attributes
    ----------
    P : (m, k) right-inverse of B (B P = I). For NINV the columns are vertices of Omega (4.15).
    Bv : (n, k) = Bu P (4.3b).
    B : (k, m) = (Bv'Bv)^-1 Bv' Bu (4.3c).
    volume_ratio : V(Pi) / V(Phi) (4.1).
    method : "closed_form" (4.9), "fast" or "candidates" (k > 1 search), "wpinv" (baseline won), "tinv",
        "refined" (NINV's ``refine``, our addition).
    saturation_number : csat of the (k-1)-D object spanned by P's columns (Definition 4.4.4); the
        representation with the smallest csat >= 1 is returned; 0 when P is not a vertex matrix.
    shape : shape of the normalised Pi ("interval", "square", "cross-polytope", "parallelepiped", ...).
    candidates : number of candidates (or pairs, for the fast selection) scored online.
    online_time : seconds of the online selection (perf_counter; setup, offline part and the WPINV
        baseline excluded); for TINV the seconds of its search.
    """

    P: np.ndarray
    Bv: np.ndarray
    B: np.ndarray
    volume_ratio: float
    method: str
    saturation_number: int = 0
    shape: str = ""
    candidates: int = 0
    online_time: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def allocation_matrix(self) -> np.ndarray:
        """G = P (Bv'Bv)^-1 Bv' (4.6): u = G v for v in the range of Bu (Bu G Bu = Bu)."""
        return self.P @ np.linalg.solve(self.Bv.T @ self.Bv, self.Bv.T)


# --- input checks and the initial factorisation ----------------------------------------------------


def _check_data(Bu, umax, method: str, k: int | None) -> tuple[np.ndarray, np.ndarray, int]:
    Bu = np.asarray(Bu, dtype=float)
    if Bu.ndim == 1:
        Bu = Bu.reshape(1, -1)
    if Bu.ndim != 2 or Bu.size == 0:
        raise DimensionError(f"Bu: expected a non-empty (n, m) matrix, got shape {Bu.shape}")
    if not np.isfinite(Bu).all():
        raise NonFiniteError("Bu: expected finite entries, found NaN or inf")
    m = Bu.shape[1]
    umax = np.asarray(umax, dtype=float)
    if umax.ndim == 0:
        umax = np.full(m, float(umax))
    if umax.shape != (m,):
        raise DimensionError(f"umax: expected shape ({m},), got {umax.shape}")
    if not np.isfinite(umax).all():
        raise NonFiniteError("umax: expected finite entries, found NaN or inf")
    if (umax <= 0).any():
        i = int(np.flatnonzero(umax <= 0)[0])
        raise BoundsError(f"umax: {method} needs symmetric bounds -umax..umax with umax > 0, got umax[{i}] = {umax[i]}")
    sv = np.linalg.svd(Bu, compute_uv=False)
    rank = int((sv > max(Bu.shape) * np.finfo(float).eps * sv[0]).sum()) if sv[0] > 0 else 0
    if rank == 0:
        raise RankError(f"Bu: {method} needs rank(Bu) >= 1, got the zero matrix")
    if k is not None and rank != k:
        raise RankError(f"Bu: {method} needs full row rank k = {k}, got rank {rank}")
    if rank >= m:
        raise DimensionError(f"Bu: {method} needs k = rank(Bu) < m (redundant actuators), got k = {rank}, m = {m}")
    return Bu, umax, rank


def _initial_factor(Bu: np.ndarray, k: int) -> np.ndarray:
    """B0 of an initial factorisation Bu = Bv0 B0: Bu itself at full row rank, else V_k' of (3.7)."""
    if Bu.shape[0] == k:
        return Bu
    return np.linalg.svd(Bu)[2][:k]


def _factorization(Bu: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Bv, B) of (4.3b)-(4.3c) for the generalized inverse P."""
    Bv = Bu @ P
    return Bv, np.linalg.solve(Bv.T @ Bv, Bv.T @ Bu)


# --- volumes ---------------------------------------------------------------------------------------


@cache
def _subsets(m: int, k: int) -> np.ndarray:
    return _frozen(np.array(list(itertools.combinations(range(m), k)), dtype=np.intp).reshape(-1, k))[0]


def zonotope_volume(M: np.ndarray) -> float:
    """Volume of the AMS M [-1, 1]^m (a zonotope): 2^k sum over k-column subsets of |det| (exact)."""
    k, m = M.shape
    if k == 1:
        return float(2.0 * np.abs(M).sum())
    minors = np.linalg.det(M[:, _subsets(m, k)].transpose(1, 0, 2))
    return float(2.0**k * np.abs(minors).sum())


def _box_section_volume(A: np.ndarray) -> float:
    """Volume of {v : |A v|_inf <= 1} (A (m, k) of rank k) by halfspace intersection and Quickhull."""
    k = A.shape[1]
    if k == 1:
        return float(2.0 / np.abs(A).max())
    halfspaces = np.vstack([np.hstack([A, -np.ones((len(A), 1))]), np.hstack([-A, -np.ones((len(A), 1))])])
    try:
        vertices = HalfspaceIntersection(halfspaces, np.zeros(k)).intersections
        return float(ConvexHull(vertices).volume)
    except QhullError:
        return 0.0


def _pi_ratio(B0: np.ndarray, P: np.ndarray, umax: np.ndarray, phi_volume: float) -> float:
    """V(Pi(P)) / V(Phi) in the factorisation B0 (B0 P = I): Pi = {v : |P v / umax|_inf <= 1}."""
    return _box_section_volume(P / umax[:, None]) / phi_volume


def inverse_volume_ratio(Bu, P, umax) -> float:
    """Volume ratio (4.1) of any generalized inverse P (m x k, rank(Bu P) = k) of Bu on the box
    -umax..umax, by halfspace intersection and Quickhull (zonotope formula for V(Phi))."""
    Bu, umax, rank = _check_data(Bu, umax, "inverse_volume_ratio", None)
    B0 = _initial_factor(Bu, rank)
    P = np.asarray(P, dtype=float).reshape(Bu.shape[1], rank)
    return _pi_ratio(B0, P @ np.linalg.inv(B0 @ P), umax, zonotope_volume(B0 * umax))


@cache
def normalized_volume(k: int, classes: frozenset) -> float:
    """V_norm: the volume of {v in R^k : |t' v| <= 1 for the row classes t} (Theorem 4.4.1).

    A class is an integer c < 2^(k-1) whose bits are the relative signs of columns 2..k to column 1
    (bit j set: column j+1 has the opposite sign). 0 when the classes do not span R^k.
    """
    rows = np.array([[1.0] + [-1.0 if (c >> j) & 1 else 1.0 for j in range(k - 1)] for c in sorted(classes)])
    if np.linalg.matrix_rank(rows) < k:
        return 0.0
    return _box_section_volume(rows)


# --- offline tables --------------------------------------------------------------------------------


@cache
def _sign_vectors(m: int) -> np.ndarray:
    """The 2^(m-1) vertices of [-1, 1]^m with first entry +1 (one of each pair +-sigma)."""
    bits = (np.arange(2 ** (m - 1))[:, None] >> np.arange(m - 2, -1, -1)) & 1
    return _frozen(np.hstack([np.ones((len(bits), 1)), 1.0 - 2.0 * bits]))[0]


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cached tables are shared between calls: make them read-only."""
    for a in arrays:
        a.setflags(write=False)
    return arrays


def _check_table_size(rows: int, m: int, k: int, what: str) -> None:
    if rows > MAX_TABLE_ROWS:
        raise DimensionError(f"Bu: the NINV {what} for m = {m}, k = {k} would have {rows} rows "
                             f"(limit {MAX_TABLE_ROWS}); the search grows like 2^((m-1)k)")


@cache
def _half_tables(m: int) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    """Offline part of the fast k = 3 selection, per half of the vertex list (every triple of vertex
    pairs has two members in one half): the half's sign vectors Vh (h, m), Vh' and the products
    b_l c_l arranged as (l, b, c), in float32 (exact for +-1)."""
    V = _sign_vectors(m).astype(np.float32)
    h = len(V) // 2
    _check_table_size(h * h * m, m, 3, "pair table")
    tables = []
    for Vh in (V[:h], V[h:]):
        VhT = np.ascontiguousarray(Vh.T)
        tables.append(_frozen(Vh, VhT, np.ascontiguousarray(VhT[:, :, None] * VhT[:, None, :])))
    return tuple(tables)


def _row_classes(S: np.ndarray) -> np.ndarray:
    """Class of each row of sign matrices S (..., m, k): bits of the sign changes against column 1."""
    k = S.shape[-1]
    rel = (S[..., 1:] * S[..., :1]) < 0
    return (rel * (1 << np.arange(k - 1))).sum(-1)


@cache
def _candidate_table(m: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Offline part of the thesis' search (4.15)-(4.48): k-subsets of vertex pairs whose spanned
    (k-1)-D object, for some choice of column signs, has saturation number 1 <= csat <= floor(m/k)
    (4.48) and whose sign rows span R^k (Remark 4.4.1); returns (indices (N, k), V_norm (N,))."""
    V = _sign_vectors(m)
    count = math.comb(len(V), k)
    _check_table_size(count, m, k, "candidate table")
    idx = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(len(V)), k)), dtype=np.intp,
                      count=count * k).reshape(-1, k)
    n_classes = 2 ** (k - 1)
    masks, admissible = np.empty(count, dtype=np.int64), np.empty(count, dtype=bool)
    for rows in _chunks(count):                                # bounded memory for large tables
        classes = _row_classes(V[idx[rows]].transpose(0, 2, 1))  # (chunk, m)
        counts = np.stack([(classes == c).sum(1) for c in range(n_classes)], axis=1)
        present = counts > 0
        # a class present in c rows is the set of fixed rows of one sign choice: csat = c (Def. 4.4.7)
        admissible[rows] = (present & (counts <= m // k)).any(1)
        masks[rows] = (present * (1 << np.arange(n_classes))).sum(1)
    volume_of = {int(mask): normalized_volume(k, frozenset(c for c in range(n_classes) if (mask >> c) & 1))
                 for mask in np.unique(masks)}
    vnorm = np.array([volume_of[int(x)] for x in masks])
    keep = admissible & (vnorm > 0)
    return _frozen(idx[keep], vnorm[keep])


def _chunks(count: int, size: int = 1 << 17) -> list[slice]:
    return [slice(start, min(start + size, count)) for start in range(0, count, size)]


# --- online selection ------------------------------------------------------------------------------


def _sign(x: np.ndarray) -> np.ndarray:
    return np.where(x < 0, -1.0, 1.0)


def _select_fast_2(M: np.ndarray) -> tuple[np.ndarray, float, int]:
    V = _sign_vectors(M.shape[1])
    Y = V @ M.T
    w = Y[:, 1:2] * M[0] - Y[:, 0:1] * M[1]                       # w_i = det[m_i, M b]
    D = np.abs(w).sum(1)
    j = int(np.argmax(D))
    return np.column_stack([_sign(w[j]), V[j]]), 2.0 * float(D[j]), len(V)


def _fast_3_score(M: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """Best score over a for the pair (b, c) and its a, in float64 (see the module docstring)."""
    w = np.cross(M @ b, M @ c) @ M                      # det[M a, M b, M c] = a'w
    aw = np.abs(w)
    a_all, x = aw.sum(), float(aw @ (b * c))            # x = a_E - a_N over E = {b_l = c_l}
    a = _sign(w)
    if abs(x) >= a_all / 3.0:                           # parallelepiped: a free on E (x > 0) or off E,
        forced = (b * c > 0) != (x >= 0)                # forced to b elsewhere (contributes 0 to det)
        a[forced] = b[forced]
        return a_all + abs(x), a
    return (4.0 / 3.0) * a_all, a


def _select_fast_3(M: np.ndarray, shortlist: int = 8) -> tuple[np.ndarray, float, int]:
    """Exact k = 3 selection. With w = W[b, :, c], a_all = sum |w| and x = sum b_l c_l |w_l|, the
    best cross-polytope triple through (b, c) scores 4/3 a_all and the best parallelepiped
    2 max(a_E, a_N) = a_all + |x| (the forced rows add nothing: sum_l b_l w_l = det[Mb, Mb, Mc] = 0).
    The pairs are scored in float32 (4x faster than float64 here); the ``shortlist`` best of each
    half are re-scored in float64."""
    m = M.shape[1]
    Mt = M.T
    # G[i, (l, j)] = det[m_l, m_i, m_j], so W[l, b, c] = b' G_l c = det[m_l, M b, M c]
    G = np.einsum("la,ija->ilj", Mt, np.cross(Mt[:, None, :], Mt[None, :, :])).reshape(m, m * m)
    G = G.astype(np.float32)
    short_b, short_c, pairs = [], [], 0
    for Vh, VhT, products in _half_tables(m):
        h = len(Vh)
        X = (Vh @ G).reshape(h, m, m).transpose(1, 0, 2)          # X[l] @ Vh' = W[l]
        a_all, x, W = np.zeros((h, h), np.float32), np.zeros((h, h), np.float32), np.empty((h, h), np.float32)
        for l in range(m):                                        # one l at a time: cache-sized, no
            np.matmul(X[l], VhT, out=W)                           # threaded gemm, no large allocation
            np.abs(W, out=W)
            a_all += W
            W *= products[l]
            x += W
        score = np.abs(x, out=x)
        np.maximum(score, a_all / 3.0, out=score)
        score += a_all
        top = np.argpartition(score.ravel(), -min(shortlist, score.size))[-shortlist:]
        short_b.append(Vh[top // h])
        short_c.append(Vh[top % h])
        pairs += h * (h - 1) // 2
    b, c = np.vstack(short_b).astype(float), np.vstack(short_c).astype(float)
    aw = np.abs(np.cross(b @ Mt, c @ Mt) @ M)
    a_all = aw.sum(1)
    j = int(np.argmax(a_all + np.maximum(np.abs((aw * b * c).sum(1)), a_all / 3.0)))
    score, a = _fast_3_score(M, b[j], c[j])
    return np.column_stack([a, b[j], c[j]]), score, pairs


def _select_candidates(M: np.ndarray) -> tuple[np.ndarray, float, int]:
    k, m = M.shape
    idx, vnorm = _candidate_table(m, k)
    V = _sign_vectors(m)
    Y = V @ M.T
    scores = np.concatenate([vnorm[rows] * np.abs(np.linalg.det(Y[idx[rows]])) for rows in _chunks(len(idx))])
    j = int(np.argmax(scores))
    return V[idx[j]].T, float(scores[j]), len(idx)


def _best_representation(S: np.ndarray) -> tuple[np.ndarray, int]:
    """Canonical vertex matrix for the subspace of S and its saturation number.

    Columns are first scaled to a positive first entry and sorted (descending, lexicographically);
    then the signs of columns 2..k are chosen for the smallest saturation number csat >= 1 (the
    representation admitted by (4.48)), the first such sign pattern in product order on ties.
    """
    k = S.shape[1]
    S = S * S[0]
    S = S[:, sorted(range(k), key=lambda j: tuple(-S[:, j]))]
    best = (S, 0)
    for flips in itertools.product((1.0, -1.0), repeat=k - 1):
        T = S * np.array((1.0, *flips))
        csat = int((np.abs(T.sum(1)) == k).sum())
        if csat >= 1 and (best[1] == 0 or csat < best[1]):
            best = (T, csat)
    return best


def _shape_name(S: np.ndarray) -> str:
    k = S.shape[1]
    n_classes = len(np.unique(_row_classes(S)))
    if k == 1:
        return "interval"
    if k == 2:
        return "square"
    if k == 3:
        return "cross-polytope" if n_classes == 4 else "parallelepiped"
    return "cross-polytope" if n_classes == 2 ** (k - 1) else f"{n_classes}-class polytope"


_SELECTORS = {"fast": {2: _select_fast_2, 3: _select_fast_3}}


def offline_tables(m: int, k: int, search: str = "auto", cached: bool = True) -> tuple:
    """The offline part of NINV for (m, k) (Remark 4.4.2): the tables the online selection reads.

    Built once per process and (m, k) when ``cached``; ``cached=False`` builds them anew (to time
    the offline part). ``search`` as in :func:`normalized_inverse`; k = 1 needs none.
    """
    if k == 1 and search != "candidates":
        return ()
    if search == "candidates" or (search == "auto" and k not in _SELECTORS["fast"]):
        builder, args = _candidate_table, (m, k)
    elif k == 2:
        builder, args = _sign_vectors, (m,)
    elif k == 3:
        builder, args = _half_tables, (m,)
    else:
        raise InvalidValueError(f"search: 'fast' is available for k = 2, 3, got k = {k}; use 'candidates'")
    result = builder(*args) if cached else builder.__wrapped__(*args)
    return result if isinstance(result, tuple) else (result,)


def normalized_inverse(Bu, umax, *, search: str = "auto", baseline: bool = True, refine: bool = False,
                       k: int | None = None) -> GeneralizedInverse:
    """Normalized generalized inverse NINV (chapter 4) of Bu for the box -umax <= u <= umax.

    Parameters
    ----------
    Bu : (n, m) input matrix of rank k < m (n > k allowed, as in example 1 of section 4.5).
    umax : (m,) positive bounds (scalar broadcast); asymmetric boxes are shifted first (8.47)-(8.49).
    search : "fast" (exact selection for k = 2, 3, see the module docstring; (4.9) for k = 1),
        "candidates" (the thesis' candidate table filtered by (4.48), also for k = 1), or "auto"
        ((4.9) for k = 1, fast for k = 2, 3, candidates for k >= 4).
    baseline : accept a candidate only when it beats the weighted pseudoinverse with W = diag(1/umax)
        (section 4.4.3); otherwise that pseudoinverse is returned.
    refine : our addition beyond the thesis: a local ascent of the volume ratio started from the
        result: :func:`tailored_inverse` with ``start`` = that matrix, ``split="pivoted"``,
        ``keep_best=True``, first ``optimizer="nelder-mead"`` (100 (m-k) k evaluations; BFGS with
        finite differences stalls at the kink of a vertex matrix), then BFGS from the simplex' best
        point (fminunc-like budget). The refined matrix is in general no vertex matrix; it is
        returned (``method="refined"``) when it is better, with the seconds of the ascent in
        ``info["refine_time"]`` (``online_time`` stays the time of the selection alone).
    k : the rank Bu must have (RankError otherwise); None accepts the numerical rank.

    Returns
    -------
    GeneralizedInverse with P = Pn, Bv = Bv,n, B = Bn of (4.3) and the volume ratio (4.1), computed
    by (4.51)-(4.52) for the candidates.

    Notes
    -----
    k = 1 uses (4.9) with the signs of the first non-zero row of Bu ((4.8): every non-zero row has
    the same signs up to a factor) and sign(0) = +1; its volume ratio is 1. Among equally good candidates
    the first in the table order wins. P is returned in a canonical form: columns with a positive
    first entry, sorted descending, then the signs of columns 2..k chosen for the smallest
    saturation number >= 1 (the representation (4.48) admits).
    """
    if search not in ("auto", "fast", "candidates"):
        raise InvalidValueError(f"search: expected 'auto', 'fast' or 'candidates', got {search!r}")
    Bu, umax, rank = _check_data(Bu, umax, "ninv", k)
    if rank == 1 and search != "candidates":
        row = Bu[np.flatnonzero(np.abs(Bu).sum(1) > 0)[0]]
        P = (_sign(row) * umax)[:, None]
        Bv, B = _factorization(Bu, P)
        return GeneralizedInverse(P, Bv, B, 1.0, "closed_form", Bu.shape[1], "interval", 1, 0.0)
    B0 = _initial_factor(Bu, rank)
    M = B0 * umax
    method = search
    if search == "auto":
        method = "fast" if rank in _SELECTORS["fast"] else "candidates"
    if method == "fast" and rank not in _SELECTORS["fast"]:
        raise InvalidValueError(f"search: 'fast' is available for k = 2, 3, got k = {rank}; use 'candidates'")
    start = time.perf_counter()
    phi_volume = zonotope_volume(M)
    S, score, n_candidates = (_SELECTORS["fast"][rank] if method == "fast" else _select_candidates)(M)
    ratio = score / phi_volume
    online_time = time.perf_counter() - start
    if baseline:
        P0 = _wpinv(B0, umax)
        ratio0 = _pi_ratio(B0, P0, umax, phi_volume)
        if ratio0 > ratio * (1.0 + 1e-9):
            Bv, B = _factorization(Bu, P0)
            result = GeneralizedInverse(P0, Bv, B, ratio0, "wpinv", 0, "", n_candidates, online_time,
                                        {"candidate_ratio": ratio, "wpinv_ratio": ratio0})
            return _refined(Bu, rank, umax, result) if refine else result
    S, csat = _best_representation(S)
    P = S * umax[:, None]
    Bv, B = _factorization(Bu, P)
    info = {"wpinv_ratio": ratio0} if baseline else {}
    result = GeneralizedInverse(P, Bv, B, ratio, method, csat, _shape_name(S), n_candidates, online_time, info)
    return _refined(Bu, rank, umax, result) if refine else result


def _refined(Bu: np.ndarray, rank: int, umax: np.ndarray, result: GeneralizedInverse) -> GeneralizedInverse:
    """``refine=True`` of :func:`normalized_inverse`: a local ascent of (4.1) from ``result``,
    Nelder-Mead off the kink of the vertex matrix, then BFGS from the simplex' best point."""
    simplex = tailored_inverse(Bu, umax, start=result.P, split="pivoted", keep_best=True, optimizer="nelder-mead",
                               k=rank)
    polished = tailored_inverse(Bu, umax, start=simplex.P, split="pivoted", keep_best=True, k=rank)
    info = {**result.info, "ninv_ratio": result.volume_ratio, "ninv_method": result.method,
            "refine_time": simplex.online_time + polished.online_time,
            "refine_evaluations": simplex.candidates + polished.candidates}
    ascent = polished if polished.volume_ratio >= simplex.volume_ratio else simplex
    if ascent.volume_ratio <= result.volume_ratio * (1.0 + 1e-12):
        return replace(result, info=info)
    return replace(ascent, method="refined", candidates=result.candidates, online_time=result.online_time, info=info)


def _wpinv(B0: np.ndarray, umax: np.ndarray) -> np.ndarray:
    """Weighted pseudoinverse (2.8b) with W = diag(1/umax): diag(umax) B0' (B0 diag(umax) B0')^-1."""
    DBt = B0.T * umax[:, None]
    try:
        return DBt @ np.linalg.inv(B0 @ DBt)
    except np.linalg.LinAlgError:  # full rank by the SVD test, singular to LAPACK: nearly rank-deficient
        raise RankError("Bu: the weighted pseudoinverse (2.8b) is singular; Bu is numerically rank deficient") from None


# --- TINV ------------------------------------------------------------------------------------------

#: Starting points of TINV: Pb = the b-rows of (2.8b) with W = I (Moore-Penrose) or W = diag(1/umax).
TINV_STARTS = ("pinv", "wpinv")
#: Splits Bu -> [Ba Bb] of (4.2): the first k linearly independent columns, or QR column pivoting.
TINV_SPLITS = ("first", "pivoted")

#: Local optimisers: fminunc-like BFGS (the thesis), or Nelder-Mead (derivative-free; NINV's refine).
TINV_OPTIMIZERS = ("bfgs", "nelder-mead")


class _BudgetExhausted(Exception):
    """Raised inside the objective when TINV's function-evaluation budget is used up."""


def _first_independent_columns(B0: np.ndarray) -> np.ndarray:
    """Indices of the first k columns of B0 that are linearly independent (scanned left to right)."""
    k = B0.shape[0]
    tol = max(B0.shape) * np.finfo(float).eps * np.linalg.norm(B0, 2)
    chosen: list[int] = []
    for j in range(B0.shape[1]):
        if np.linalg.svd(B0[:, chosen + [j]], compute_uv=False)[-1] > tol:
            chosen.append(j)
            if len(chosen) == k:
                break
    return np.array(chosen)


def _tinv_split(B0: np.ndarray, split: str) -> tuple[np.ndarray, np.ndarray]:
    if split == "first":
        a = _first_independent_columns(B0)
    else:
        a = np.sort(qr(B0, pivoting=True, mode="r")[1][: B0.shape[0]])
    return a, np.setdiff1d(np.arange(B0.shape[1]), a)


def _tinv_start(B0: np.ndarray, umax: np.ndarray, start) -> np.ndarray:
    """A right-inverse of B0 to start from: (2.8b) with W = I or diag(1/umax), or the given P
    rescaled to B0 P = I (its range, hence its volume ratio, is kept)."""
    if isinstance(start, str):
        return _wpinv(B0, umax if start == "wpinv" else np.ones(len(umax)))
    P = np.asarray(start, dtype=float)
    k, m = B0.shape
    if P.shape != (m, k) or not np.isfinite(P).all():
        raise DimensionError(f"start: expected 'pinv', 'wpinv' or a finite ({m}, {k}) matrix, got shape {P.shape}")
    BP = B0 @ P
    if np.linalg.svd(BP, compute_uv=False)[-1] <= max(m, k) * np.finfo(float).eps * np.abs(BP).max(initial=1.0):
        raise RankError(f"start: expected a generalized inverse with rank(Bu P) = {k}, got a singular Bu P")
    return P @ np.linalg.inv(BP)


def tailored_inverse(Bu, umax, *, start="pinv", split="first", maxiter: int = 400, tolerance: float = 1e-6,
                     max_evaluations: int | None = None, keep_best: bool = False, optimizer: str = "bfgs",
                     k: int | None = None) -> GeneralizedInverse:
    """Tailored generalized inverse TINV (4.2), the baseline of section 4.5 ([3], [4]).

    B0 (a full-row-rank factor of Bu) is split into an invertible Ba and Bb; every right-inverse of
    B0 is P_tail = [Ba^-1 (I - Bb Pb); Pb] (4.2) for its (m-k) x k block Pb, and the volume ratio
    of Pi(P_tail) (by halfspace intersection and Quickhull at each evaluation, as the thesis'
    convhulln) is maximised over Pb by BFGS.

    The defaults follow the thesis literally (our reading of section 4.5 and the text after (4.2)):

    * ``split="first"``: Ba = the first k linearly independent columns. The thesis only says "B is
      split into an invertible part Ba and Bb"; ``"pivoted"`` takes the k columns of QR with column
      pivoting (better conditioned coordinates Pb).
    * ``start="pinv"``: Pb "chosen to match with the corresponding entries in (2.8b)"; no W is given
      there, and (2.8b) without a weighting is the Moore-Penrose inverse (W = I). ``"wpinv"`` uses
      W = diag(1/umax), the standard solution of section 4.4.3; an (m, k) array starts from that
      generalized inverse (rescaled to B0 P = I; used by NINV's ``refine`` and by multi-starts).
    * Matlab's fminunc with its quasi-Newton algorithm and default options: BFGS, forward finite
      differences with step sqrt(eps) max(|x|, 1), OptimalityTolerance = StepTolerance = ``tolerance`` =
      1e-6 (infinity norm of the gradient; relative step), MaxIterations ``maxiter`` = 400 and
      MaxFunctionEvaluations ``max_evaluations`` = 100 (m-k) k (None); the last iterate is returned.
      ``keep_best=True`` returns the best point evaluated instead (the objective is only piecewise
      smooth, finite differences may land higher than the line search).
    * ``optimizer="nelder-mead"`` (our addition): adaptive Nelder-Mead from a simplex of relative
      size 5 % around the start, at most ``max_evaluations`` evaluations, xatol = fatol = ``tolerance``.
      At a vertex matrix (NINV's result) the volume ratio has a kink where finite-difference BFGS
      stalls; the simplex method still climbs (``normalized_inverse(..., refine=True)`` uses it).

    Returns a GeneralizedInverse with ``method="tinv"``, ``candidates`` = evaluations of the volume
    ratio, ``online_time`` = seconds of the search; ``info`` holds iterations, the stop reason, the
    start ratio and the options.
    """
    if not isinstance(start, np.ndarray) and start not in TINV_STARTS:
        raise InvalidValueError(f"start: expected one of {TINV_STARTS} or an (m, k) array, got {start!r}")
    if split not in TINV_SPLITS:
        raise InvalidValueError(f"split: expected one of {TINV_SPLITS}, got {split!r}")
    if optimizer not in TINV_OPTIMIZERS:
        raise InvalidValueError(f"optimizer: expected one of {TINV_OPTIMIZERS}, got {optimizer!r}")
    Bu, umax, rank = _check_data(Bu, umax, "tinv", k)
    m = Bu.shape[1]
    B0 = _initial_factor(Bu, rank)
    a, b = _tinv_split(B0, split)
    Ba_inv, Bb = np.linalg.inv(B0[:, a]), B0[:, b]
    phi_volume = zonotope_volume(B0 * umax)
    n_vars = (m - rank) * rank
    budget = 100 * n_vars if max_evaluations is None else int(max_evaluations)
    P = np.empty((m, rank))

    def tail(x: np.ndarray) -> np.ndarray:
        P[a] = Ba_inv @ (np.eye(rank) - Bb @ x.reshape(m - rank, rank))
        P[b] = x.reshape(m - rank, rank)
        return P

    state = {"evaluations": 0, "iterations": 0, "best": (-np.inf, None), "last": None}

    def negative_ratio(x: np.ndarray) -> float:
        if state["evaluations"] >= budget:
            raise _BudgetExhausted
        state["evaluations"] += 1
        ratio = _pi_ratio(B0, tail(x), umax, phi_volume)
        if ratio > state["best"][0]:
            state["best"] = (ratio, x.copy())
        return -ratio

    def value_and_gradient(x: np.ndarray) -> tuple[float, np.ndarray]:
        f = negative_ratio(x)                            # forward differences as fminunc's default
        steps = np.sqrt(np.finfo(float).eps) * np.maximum(np.abs(x), 1.0) * np.where(x < 0, -1.0, 1.0)
        gradient = np.empty_like(x)
        for i, h in enumerate(steps):
            shifted = x.copy()
            shifted[i] += h
            gradient[i] = (negative_ratio(shifted) - f) / h
        return f, gradient

    def remember(intermediate_result) -> None:
        state["last"] = intermediate_result.x.copy()
        state["iterations"] += 1

    x0 = _tinv_start(B0, umax, start)[b].ravel()
    state["last"] = x0.copy()
    if optimizer == "bfgs":
        run = {"fun": value_and_gradient, "jac": True, "method": "BFGS",
               "options": {"maxiter": maxiter, "gtol": tolerance, "xrtol": tolerance, "norm": np.inf}}
    else:                                  # a simplex of relative size 5 % around the start
        simplex = x0 + np.vstack([np.zeros(n_vars), 0.05 * np.diag(np.maximum(np.abs(x0), 1.0))])
        run = {"fun": negative_ratio, "method": "Nelder-Mead",
               "options": {"maxiter": maxiter * n_vars, "maxfev": budget, "xatol": tolerance, "fatol": tolerance,
                           "adaptive": True, "initial_simplex": simplex}}
    begin = time.perf_counter()
    try:
        opt = minimize(x0=x0, callback=remember, **run)
        x, reason = opt.x, str(opt.message)
    except _BudgetExhausted:
        x, reason = state["last"], f"stopped after {budget} function evaluations (max_evaluations)"
    elapsed = time.perf_counter() - begin
    start_ratio = _pi_ratio(B0, tail(x0), umax, phi_volume)
    if keep_best:
        x = state["best"][1]
    P = tail(x).copy()
    ratio = _pi_ratio(B0, P, umax, phi_volume)
    Bv, B = _factorization(Bu, P)
    info = {"iterations": state["iterations"], "optimizer_message": reason, "start_ratio": start_ratio,
            "start": start if isinstance(start, str) else "matrix", "split": split, "Ba_columns": a.tolist(),
            "keep_best": keep_best,
            "optimizer": optimizer}
    return GeneralizedInverse(P, Bv, B, ratio, "tinv", 0, "", state["evaluations"], elapsed, info)


# --- allocation ------------------------------------------------------------------------------------


def _allocate(prob: AllocationProblem, v, method: str, inverse_fn, options: dict) -> AllocationResult:
    """u = G v' on the shifted box (8.47)-(8.49), saturated into [umin, umax]."""
    inverse = options.pop("inverse", None)
    allowed = ({"search", "baseline", "refine"} if method == "ninv"
               else {"start", "split", "maxiter", "tolerance", "max_evaluations", "keep_best", "optimizer"})
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise UnknownOptionError(f"{method}: unknown option(s) {', '.join(unknown)}; "
                                 f"known: {', '.join(sorted(allowed | {'inverse'}))}")
    v = prob.check_v(v)
    half = 0.5 * (prob.umax - prob.umin)
    if (half <= 0).any():
        i = int(np.flatnonzero(half <= 0)[0])
        raise BoundsError(f"umin, umax: {method} needs umin < umax for every actuator, got umin[{i}] = umax[{i}]")
    shift = -0.5 * (prob.umax + prob.umin)                       # (8.48)
    start = time.perf_counter()
    if inverse is None:
        inverse = inverse_fn(prob.B, half, k=prob.k, **options)
    elif not isinstance(inverse, GeneralizedInverse) or inverse.P.shape != (prob.m, prob.k):
        raise DimensionError(f"inverse: expected a GeneralizedInverse with P of shape ({prob.m}, {prob.k}) "
                             f"for this problem, got {type(inverse).__name__}")
    u_shifted = np.clip(inverse.allocation_matrix @ (v + prob.B @ shift), -half, half)   # (8.49)
    u = np.clip(u_shifted - shift, prob.umin, prob.umax)
    elapsed = time.perf_counter() - start
    # a generalised inverse cannot tell an unattainable v from its own miss: the residual decides (the check
    # of AllocationResult.build: "solved", "infeasible" with a certificate, else "inexact")
    return AllocationResult.build(prob, v, u, method=method, status=Status.INEXACT, solve_time=elapsed,
                                  info={"volume_ratio": inverse.volume_ratio, "inverse": inverse})


def ninv_allocate(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Allocation u = Pn (Bv'Bv)^-1 Bv' v' with NINV (chapter 4, applied as in section 8.3.3.2).

    Asymmetric bounds are shifted to symmetric ones (8.47)-(8.49); u is saturated into the box. The status
    is decided from the residual (``AllocationProblem.checked_status``): "solved" when B u = v within the
    tolerance, "infeasible" when a certificate shows v outside the AMS, "inexact" otherwise (the saturated
    inverse misses a v that may be attainable). Wu, Wv, up are not used (NINV has no weights).

    Options: ``search``, ``baseline``, ``refine`` (see :func:`normalized_inverse`), ``inverse`` (a precomputed
    GeneralizedInverse of B for the half-widths (umax - umin)/2, to skip its computation).
    """
    return _allocate(prob, v, "ninv", normalized_inverse, dict(options))


def tinv_allocate(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Allocation with TINV (4.2), otherwise as :func:`ninv_allocate`; options ``start``, ``split``,
    ``maxiter``, ``tolerance``, ``max_evaluations``, ``keep_best``, ``optimizer`` (see :func:`tailored_inverse`),
    ``inverse``."""
    return _allocate(prob, v, "tinv", tailored_inverse, dict(options))


# --- stateful form: the selection kept while the row space of B stays ---------------------------------------

#: B counts as having the row space of the selection's B when ||B N||_max <= ROW_SPACE_RTOL ||B||_max
#: (N an orthonormal basis of the selection's nullspace).
ROW_SPACE_RTOL = 1e-10


class NINVAllocator:
    """Stateful NINV ``alloc(v, B=None, umin=None, umax=None)`` (options as :func:`ninv_allocate`).

    The selection of P (the vertex matrix of (4.15)) depends on B only through its row space: for
    B' = T B with T invertible every volume ratio (4.1) is the same (3.36)-(3.37), so the same P is
    selected and only the factorisation Bv = B' P, (4.3), changes. The hover's B_u(x) = J_b^-1(x)
    diag(J)^-1 K (D.1) keeps the row space of K at every state, so in its loop the candidates are
    scored once instead of every step. A B whose rows leave that space (by more than
    :data:`ROW_SPACE_RTOL`, e.g. a fault-scaled column) or new bounds select afresh. Every call is
    :func:`ninv_allocate` with the kept inverse, refactorised for the new B (its ``inverse`` option), so
    statuses and results are the one-shot function's; they equal ``allocate(prob.with_data(B=B), v,
    "ninv")`` up to rounding, unless two candidates tie within the rounding of the volume ratios.
    """

    def __init__(self, prob: AllocationProblem, **options) -> None:
        if not isinstance(prob, AllocationProblem):
            raise ArgumentTypeError(f"prob: expected a workbench.allocation.AllocationProblem, "
                                    f"got {type(prob).__name__}")
        unknown = sorted(set(options) - _NINV_OPTIONS)
        if unknown:
            raise UnknownOptionError(f"ninv: unknown option(s) {', '.join(unknown)}; "
                                     f"known: {', '.join(sorted(_NINV_OPTIONS))}")
        self._selection = {key: options[key] for key in ("search", "baseline", "refine") if key in options}
        self._prob = copy.copy(prob)  # private: B is replaced in place below
        self._inverse: GeneralizedInverse | None = None
        self._nullspace: np.ndarray | None = None
        self._inverse_B: np.ndarray | None = None  # the B the kept inverse is factorised for
        self.selections = 0  # how often the candidates were scored (a new row space or new bounds)

    @property
    def prob(self) -> AllocationProblem:
        """The problem of the last call (the latest B and bounds)."""
        return self._prob

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        if umin is not None or umax is not None:
            self._prob = self._prob.with_data(umin=umin, umax=umax)
            self._inverse = None
        if B is not None:
            self._prob.B = self._prob.check_B(B)
        return ninv_allocate(self._prob, v, inverse=self._inverse_for(self._prob))

    def _inverse_for(self, prob: AllocationProblem) -> GeneralizedInverse:
        """The kept selection refactorised for prob.B (4.3), or a new selection."""
        B = prob.B
        if self._inverse is not None and np.abs(B @ self._nullspace).max() <= ROW_SPACE_RTOL * np.abs(B).max():
            if B is not self._inverse_B:
                Bv, B_factor = _factorization(B, self._inverse.P)
                self._inverse, self._inverse_B = replace(self._inverse, Bv=Bv, B=B_factor), B
            return self._inverse
        self._inverse = normalized_inverse(B, 0.5 * (prob.umax - prob.umin), k=prob.k, **self._selection)
        self._inverse_B = B
        self._nullspace = null_space(B)
        self.selections += 1
        return self._inverse


_NINV_OPTIONS = frozenset({"search", "baseline", "refine"})
