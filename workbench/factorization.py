"""Input-matrix factorisations and the polytopes of constrained allocation (thesis chapter 3, (4.1), (4.3), (6.32)).

A strongly input-redundant plant x' = A x + Bu u with rank(Bu) = k < m is written as
x' = A x + Bv v, v = B u (3.3)-(3.5). The factorisation Bu = Bv B is not unique; two of them are
related by the transformation T of (3.9): Bv1 T = Bv2, T^-1 B1 = B2 (3.10)-(3.11), and the virtual
controls by v2 = T^-1 v1 (3.21), generalised inverses by P2 = P1 T (3.29).

Polytopes (section 3.5.1):

* the attainable moment set (AMS) Phi = B Omega (1.34) of the box Omega = [umin, umax];
* Pi(P) = B Theta(P), Theta(P) = R(P) intersected with Omega (3.31)-(3.32): the virtual controls a
  generalised inverse P maps into the box;
* the volume ratio p = V(Pi) / V(Phi) (4.1).

They are computed here from the polytopes themselves (vertex enumeration of the zonotope Phi through
its faces, vertex enumeration of Pi through its active constraints, scipy.spatial.ConvexHull for the
hull, facets and volume), independently of the candidate formulas of NINV in chapter 4, so that NINV
can be checked against them. (Qhull's half-space intersection is not used: these polytopes have highly
degenerate vertices, on which it fails in 5-D.)
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from workbench.errors import BoundsError, DimensionError, NonFiniteError, RankError

__all__ = [
    "Polytope",
    "svd_factorization",
    "qr_factorization",
    "equal_singular_value_factorization",
    "ninv_factorization",
    "transformation",
    "transform_effectiveness",
    "transform_virtual",
    "transform_inverse",
    "attainable_set",
    "facet_normals",
    "support",
    "pi_polytope",
    "volume_ratio",
]

#: Relative tolerance below which a singular value counts as zero.
RANK_RTOL = 1e-10


# --- input checks -----------------------------------------------------------------------------------


def _matrix(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2:
        raise DimensionError(f"{name}: expected a 2-D matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    return arr


def _bounds(umin, umax, m: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(umin, dtype=float), (m,)) if np.ndim(umin) == 0 else np.asarray(umin, float)
    hi = np.broadcast_to(np.asarray(umax, dtype=float), (m,)) if np.ndim(umax) == 0 else np.asarray(umax, float)
    for name, arr in (("umin", lo), ("umax", hi)):
        if arr.shape != (m,):
            raise DimensionError(f"{name}: expected shape ({m},), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    if (lo > hi).any():
        i = int(np.flatnonzero(lo > hi)[0])
        raise BoundsError(f"umin, umax: expected umin <= umax, but umin[{i}] = {lo[i]} > umax[{i}] = {hi[i]}")
    return np.array(lo), np.array(hi)


def _rank(M: np.ndarray) -> int:
    s = np.linalg.svd(M, compute_uv=False)
    return int((s > RANK_RTOL * max(s[0] if s.size else 0.0, 1e-300)).sum()) if s.size else 0


# --- factorisations ---------------------------------------------------------------------------------


def svd_factorization(Bu, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SVD factorisation (3.7): Bu = (Uk Sk) Vk', returns (Bv, B) with Bv = Uk Sk, B = Vk'.

    ``k`` defaults to the numerical rank of Bu. B has orthonormal rows (all singular values one).
    """
    Bu = _matrix("Bu", Bu)
    U, s, Vt = np.linalg.svd(Bu, full_matrices=False)
    k = _rank(Bu) if k is None else int(k)
    if not 0 < k <= len(s):
        raise DimensionError(f"k: expected 0 < k <= {len(s)}, got {k}")
    return U[:, :k] * s[:k], Vt[:k, :]


def equal_singular_value_factorization(Bu, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Factorisation (6.32): Bv = U S~, B = V~' with all singular values of B equal to one.

    With U restricted to its first k columns (the only reading under which the dimensions of (6.32a)
    agree) this is the same factorisation as (3.7); it is kept under its own name because chapter 6
    relies on the property "B has unit singular values" (Remark 6.2.2), which this function guarantees.
    """
    return svd_factorization(Bu, k)


def qr_factorization(Bu, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """QR factorisation with column pivoting: Bu Pi = Q R, Bv = Qk (orthonormal columns), B = Rk Pi'.

    Exact when rank(Bu) = k (the rows k.. of R vanish); ``k`` defaults to the numerical rank.
    """
    from scipy.linalg import qr

    Bu = _matrix("Bu", Bu)
    Q, R, perm = qr(Bu, mode="economic", pivoting=True)
    k = _rank(Bu) if k is None else int(k)
    if not 0 < k <= min(Bu.shape):
        raise DimensionError(f"k: expected 0 < k <= {min(Bu.shape)}, got {k}")
    B = np.empty((k, Bu.shape[1]))
    B[:, perm] = R[:k, :]
    return Q[:, :k], B


def ninv_factorization(Bu, Pn) -> tuple[np.ndarray, np.ndarray]:
    """Factorisation (4.3) for which Pn is a right inverse: Bv,n = Bu Pn, Bn = (Bv,n'Bv,n)^-1 Bv,n' Bu.

    Requires rank(Bu Pn) = k (Theorem 4.2.1); otherwise RankError.
    """
    Bu = _matrix("Bu", Bu)
    Pn = _matrix("Pn", Pn)
    if Pn.shape[0] != Bu.shape[1]:
        raise DimensionError(f"Pn: expected {Bu.shape[1]} rows (m), got shape {Pn.shape}")
    Bv = Bu @ Pn
    r = _rank(Bv)
    if r < Pn.shape[1]:
        raise RankError(f"ninv_factorization (4.3): rank(Bu Pn) = {r} < k = {Pn.shape[1]}")
    return Bv, np.linalg.solve(Bv.T @ Bv, Bv.T @ Bu)


def transformation(Bv1, Bv2) -> np.ndarray:
    """T = (Bv1'Bv1)^-1 Bv1'Bv2 (3.9), so that Bv1 T = Bv2 and T^-1 B1 = B2 (3.10)-(3.11)."""
    Bv1, Bv2 = _matrix("Bv1", Bv1), _matrix("Bv2", Bv2)
    if Bv1.shape != Bv2.shape:
        raise DimensionError(f"Bv1, Bv2: expected equal shapes, got {Bv1.shape} and {Bv2.shape}")
    r = _rank(Bv1)
    if r < Bv1.shape[1]:
        raise RankError(f"transformation (3.9): Bv1 needs full column rank {Bv1.shape[1]}, has rank {r}")
    T = np.linalg.solve(Bv1.T @ Bv1, Bv1.T @ Bv2)
    if _rank(T) < T.shape[0]:
        raise RankError("transformation (3.9): T is singular, the two factorisations belong to different Bu")
    return T


def transform_effectiveness(T, B1) -> np.ndarray:
    """B2 = T^-1 B1 (3.11)."""
    return np.linalg.solve(np.asarray(T, float), np.asarray(B1, float))


def transform_virtual(T, v1) -> np.ndarray:
    """v2 = T^-1 v1 (3.21); v1 may be a (k,) vector or a (k, N) stack of columns."""
    return np.linalg.solve(np.asarray(T, float), np.asarray(v1, float))


def transform_inverse(T, P1) -> np.ndarray:
    """P2 = P1 T (3.29): the generalised inverse of factorisation 2 giving the same u."""
    return np.asarray(P1, float) @ np.asarray(T, float)


# --- polytopes ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Polytope:
    """A convex polytope in R^k: vertices (nv, k), facets A x <= b (one row per facet), volume.

    ``volume`` is the k-dimensional volume (length for k = 1); 0 for a degenerate (lower-dimensional)
    or empty polytope, whose vertices/facets are then empty.
    """

    vertices: np.ndarray
    A: np.ndarray
    b: np.ndarray
    volume: float

    @property
    def dim(self) -> int:
        return self.A.shape[1]

    def contains(self, x, tol: float = 1e-9) -> bool:
        """x in the polytope (relative tolerance on the facet offsets)."""
        x = np.asarray(x, float)
        if self.volume == 0.0:
            return False
        return bool((self.A @ x <= self.b + tol * np.maximum(1.0, np.abs(self.b))).all())


def _empty(k: int) -> Polytope:
    return Polytope(np.zeros((0, k)), np.zeros((0, k)), np.zeros(0), 0.0)


def _unique_facets(A: np.ndarray, b: np.ndarray, decimals: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Normalise rows to unit length and merge duplicates (coplanar simplices of a hull)."""
    norms = np.linalg.norm(A, axis=1)
    A, b = A / norms[:, None], b / norms
    scale = max(1.0, float(np.abs(b).max())) if b.size else 1.0
    key = np.round(np.column_stack([A, b / scale]), decimals)
    _, idx = np.unique(key, axis=0, return_index=True)
    idx = np.sort(idx)
    return A[idx], b[idx]


def _from_vertices(points: np.ndarray, k: int) -> Polytope:
    """Convex hull (scipy.spatial.ConvexHull) of candidate vertices: vertices, merged facets, volume."""
    if k == 1:
        lo, hi = float(points.min(initial=np.inf)), float(points.max(initial=-np.inf))
        if not hi > lo:
            return _empty(1)
        return Polytope(np.array([[lo], [hi]]), np.array([[1.0], [-1.0]]), np.array([hi, -lo]), hi - lo)
    if len(points) <= k:
        return _empty(k)
    centred = points - points.mean(axis=0)
    if _rank(centred) < k:  # lower-dimensional: no k-volume
        return _empty(k)
    hull = ConvexHull(points)
    A, b = _unique_facets(hull.equations[:, :-1], -hull.equations[:, -1])
    return Polytope(points[hull.vertices], A, b, float(hull.volume))


@functools.lru_cache(maxsize=64)
def _column_subsets(m: int, size: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(m), size)), dtype=int).reshape(-1, size)


@functools.lru_cache(maxsize=16)
def _corner_signs(size: int) -> np.ndarray:
    """All 2^size sign patterns, as 0/1 (lower/upper bound) rows."""
    return np.array(list(itertools.product((0, 1), repeat=size)), dtype=bool).reshape(-1, size)


def facet_normals(B: np.ndarray) -> np.ndarray:
    """Candidate facet normals of the zonotope B Omega: the normals of every (k-1)-subset of columns
    of rank k-1 (each facet is generated by such a subset), both signs."""
    return _facet_normals(B)[0]


def _facet_normals(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normals, subsets): unit normals n of every rank-(k-1) column subset S (n'B_S = 0), both
    signs; row i of ``subsets`` is the subset of normal i."""
    k, m = B.shape
    if k == 1:
        return np.array([[1.0], [-1.0]]), np.zeros((2, 0), dtype=int)
    subsets = _column_subsets(m, k - 1)
    cols = B.T[subsets]  # (nsub, k-1, k): the subset's columns as rows
    # generalised cross product: n_i = (-1)^i det(B_S without row i), orthogonal to every column of S
    normals = np.empty((len(subsets), k))
    for i in range(k):
        normals[:, i] = (-1) ** i * np.linalg.det(np.delete(cols, i, axis=2))
    length = np.linalg.norm(normals, axis=1)
    scale = np.prod(np.linalg.norm(cols, axis=2), axis=1)
    keep = length > 1e-10 * np.maximum(scale, 1e-300)  # subsets of rank k-1 only
    normals = normals[keep] / length[keep, None]
    return np.vstack([normals, -normals]), np.vstack([subsets[keep], subsets[keep]])


def support(B: np.ndarray, umin: np.ndarray, umax: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """h(n) = max over the box of n'B u, for each row n."""
    G = normals @ B
    return np.maximum(G * umin, G * umax).sum(axis=1)


def _dedupe(points: np.ndarray) -> np.ndarray:
    scale = max(1.0, float(np.abs(points).max(initial=0.0)))
    _, idx = np.unique(np.round(points / scale, 10), axis=0, return_index=True)
    return points[np.sort(idx)]


def attainable_set(B, umin, umax) -> Polytope:
    """The AMS Phi = {B u : umin <= u <= umax} (1.34), (3.22), as a polytope.

    Phi is a zonotope: each facet is the image of a face of the box on which the actuators of a
    rank-(k-1) column subset S are free and all others sit at the bound picked by sign(n'b_i). Its
    vertices are therefore the images of the 2^(k-1) corners of those faces; scipy's ConvexHull of them
    gives the irredundant facets and the volume. Cost grows as C(m, k-1) 2^(k-1): fine for allocation
    sizes. Raises RankError when rank(B) < k (Phi has no k-dimensional volume).
    """
    B = _matrix("B", B)
    k, m = B.shape
    umin, umax = _bounds(umin, umax, m)
    r = _rank(B)
    if r < k:
        raise RankError(f"attainable_set: B must have full row rank k = {k}, has rank {r}")
    if k == 1:
        b = B[0]
        lo, hi = np.minimum(b * umin, b * umax).sum(), np.maximum(b * umin, b * umax).sum()
        return _from_vertices(np.array([[lo], [hi]]), 1)
    normals, subsets = _facet_normals(B)
    G = normals @ B
    base = np.where(G > 0, umax, umin)  # (nf, m): the face's fixed actuators
    corners = _corner_signs(k - 1)  # (2^(k-1), k-1)
    U = np.repeat(base[:, None, :], len(corners), axis=1)  # (nf, nc, m)
    rows = np.arange(len(normals))[:, None, None]
    cols = subsets[:, None, :]
    U[rows, np.arange(len(corners))[None, :, None], cols] = np.where(corners[None], umax[cols], umin[cols])
    return _from_vertices(_dedupe(U.reshape(-1, m) @ B.T), k)


def pi_polytope(B, P, umin, umax) -> Polytope:
    """Pi(P) = B Theta(P), Theta(P) = R(P) intersected with Omega (3.31)-(3.32).

    Points of R(P) are P w (w in R^k); with M = B P invertible, v = M w, so
    Pi = {v : umin <= G v <= umax}, G = P M^-1. For a right inverse (B P = I) this is the set of v that P
    maps into the box. Its vertices are found by enumerating every set of k linearly independent
    active constraints (rows of G at umin or umax) and keeping the feasible solutions; ConvexHull of
    them gives facets and volume. A P with rank(B P) < k gives a degenerate Pi of volume 0.
    """
    B, P = _matrix("B", B), _matrix("P", P)
    k, m = B.shape
    if P.shape != (m, k):
        raise DimensionError(f"P: expected shape ({m}, {k}), got {P.shape}")
    umin, umax = _bounds(umin, umax, m)
    M = B @ P
    if _rank(M) < k:
        return _empty(k)
    G = P @ np.linalg.inv(M)
    subsets = _column_subsets(m, k)  # which actuators are active
    A = G[subsets]  # (ns, k, k)
    det = np.linalg.det(A)
    scale = np.prod(np.linalg.norm(A, axis=2), axis=1)
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    A, subsets = A[ok], subsets[ok]
    signs = _corner_signs(k)
    rhs = np.where(signs[None], umax[subsets][:, None, :], umin[subsets][:, None, :])  # (ns, 2^k, k)
    V = np.linalg.solve(A[:, None], rhs[..., None])[..., 0].reshape(-1, k)
    slack = 1e-9 * max(1.0, float(np.abs(umax).max()), float(np.abs(umin).max()))
    GV = V @ G.T
    feasible = ((GV <= umax + slack) & (GV >= umin - slack)).all(axis=1)
    return _from_vertices(_dedupe(V[feasible]), k)


def volume_ratio(B, P, umin, umax) -> float:
    """p = V(Pi(P)) / V(Phi) (4.1), both volumes computed from the polytopes themselves."""
    phi = attainable_set(B, umin, umax)
    if phi.volume == 0.0:
        raise RankError("volume_ratio: the AMS has zero volume (a degenerate box)")
    return pi_polytope(B, P, umin, umax).volume / phi.volume
