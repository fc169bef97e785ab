"""Generalised-inverse allocation methods: explicit ganging (2.3)-(2.4), WPINV (2.8)-(2.9), daisy
chaining (2.10)-(2.14), RPINV (2.15)-(2.21) with (3.49)-(3.51), ERPINV (section 5.2.1) and
traditional allocation (8.50).

Every method is ``fn(prob, v, **options) -> AllocationResult``. None returns u outside the box: the
unconstrained results are saturated. None of them knows whether v is attainable, so the status is
decided from the residual alone (:meth:`workbench.allocation.AllocationProblem.checked_status`):
"solved" when ||B u - v||_inf is within ``SOLVED_RTOL`` of the scale, "infeasible" when a cheap
certificate shows v outside the attainable set, "inexact" otherwise (a saturated or regularised
inverse that misses an attainable, or possibly attainable, v); RPINV / ERPINV keep "max_iter".

Conventions shared by the weighted methods (our choices, documented here once):

* W defaults to ``prob.W`` (= Wu'Wu); the option ``W=`` overrides it (a full matrix or its diagonal;
  e.g. the thesis' W = diag(1/umax) of chapters 4, 5 and 8).
* The preferred position ``prob.up`` plays the role of -c in (2.7)-(2.8a): u = up + B#(v - B up).
* Weighted pseudoinverses are computed as B# = W^-1/2 (B W^-1/2)^+ with W^-1/2 the inverse Cholesky
  factor (3.49)-(3.51), through one SVD; this equals (2.8b) for full rank and gives the SVD
  rank-deficient and the regularised (2.9) variants from the same singular values.
"""

from __future__ import annotations

import copy
import inspect
import math
import time
from collections.abc import Sequence

import numpy as np
from scipy.linalg import null_space, solve_triangular

from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import (
    ArgumentTypeError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    NotConvexError,
    RankError,
    UnknownOptionError,
)
from workbench.qp import Status
from workbench.qp_fastpath import all_finite

__all__ = ["ganging", "wpinv", "daisy_chain", "rpinv", "erpinv", "traditional", "weighted_pinv",
           "WPINVAllocator", "RPINVAllocator", "ERPINVAllocator"]

#: The C mirror's (solvers/embedded) "solved" test ||B u - v|| <= STATUS_RTOL * max(1, ||v||), and daisy
#: chaining's stop; the Python statuses are those of ``AllocationProblem.checked_status``.
STATUS_RTOL = 1e-8
#: Singular values below RANK_RTOL * (largest) count as zero.
RANK_RTOL = 1e-10
_VARIANTS = ("full", "svd", "regularized")


# --- shared helpers -------------------------------------------------------------------------------------


def _start(prob: AllocationProblem, v, method: str) -> np.ndarray:
    """Common input checks: the problem type, over-actuation k < m, v."""
    if not isinstance(prob, AllocationProblem):
        raise ArgumentTypeError(f"{method}: prob must be a workbench.allocation.AllocationProblem, "
                                f"got {type(prob).__name__}")
    if prob.k >= prob.m:
        raise DimensionError(f"{method}: needs an over-actuated problem k < m, got B of shape {prob.B.shape}")
    return prob.check_v(v)


def _finish(prob, v, u, method, t0, iterations=0, info=None, claim=Status.INEXACT) -> AllocationResult:
    """The saturated u as a result, with the status of ``AllocationProblem.checked_status`` for the
    claim "inexact" (the method cannot tell an unattainable v from its own miss) or "max_iter". What
    AllocationResult.build does, with B u computed once (a 1 kHz loop); a non-finite u (an overflow on
    a huge v) becomes the clipped preferred u and "numerical_error", as there."""
    u = np.minimum(np.maximum(u, prob.umin), prob.umax)
    achieved = prob.B @ u
    unallocated = v - achieved
    if not all_finite(unallocated):
        return AllocationResult.build(prob, v, u, method=method, status=claim, iterations=iterations,
                                      solve_time=time.perf_counter() - t0, info=info)
    status = prob.checked_status(v, unallocated, claim)
    if claim is Status.MAX_ITER and status is not claim:
        info = {**(info or {}), "method_status": claim.value}
    return AllocationResult(u=u, status=status, iterations=int(iterations),
                            solve_time=time.perf_counter() - t0, achieved=achieved, unallocated=unallocated,
                            saturation=prob.saturation(u), method=method, info=info or {})


# --- closed forms for k = 3 (the hover's size), checked against the general path in tests/test_pinv.py ----


def _solve3(M: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """M^-1 r for a symmetric positive definite 3 x 3 M by its cofactors; None when M is nearly singular
    (det <= 1e-12 times the product of the diagonal, Hadamard's bound), for the general path to decide."""
    (a, b, c), (_, d, e), (_, _, f) = M.tolist()
    r0, r1, r2 = r.tolist()
    ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * ca + b * cb + c * cc
    if not det > 1e-12 * a * d * f:  # also catches NaN
        return None
    cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
    return np.array([ca * r0 + cb * r1 + cc * r2, cb * r0 + cd * r1 + ce * r2, cc * r0 + ce * r1 + cf * r2]) / det


def _closed_form_data(prob: AllocationProblem) -> tuple[np.ndarray | None, bool]:
    """(diagonal of W^-1/2 or None, up == 0) for the closed-form path: d when k = 3 and the problem's own
    W is diagonal. Kept on the problem for its W and up (by identity; ``with_data`` keeps both), so a loop
    with a new B every step does not re-inspect them."""
    cached = getattr(prob, "_pinv_closed_form", None)
    if cached is not None and cached[0] is prob.W and cached[1] is prob.up:
        return cached[2], cached[3]
    W = prob.W
    d = None
    if prob.k == 3 and np.count_nonzero(W) == np.count_nonzero(W.diagonal()) and (W.diagonal() > 0).all():
        d = 1.0 / np.sqrt(W.diagonal())
    zero_up = not prob.up.any()
    prob._pinv_closed_form = (W, prob.up, d, zero_up)
    return d, zero_up


def _free_step_few(B: np.ndarray, d: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """R B~^+ target (3.48) for j = 1 or 2 free columns with diagonal W: W^-1/2 (B_W'B_W)^-1 B_W' target
    (the MPP of a full-column-rank B_W, by the 1 x 1 or 2 x 2 closed form); None when B_W'B_W is nearly
    singular (the SVD path decides)."""
    BW = B * d
    r = BW.T @ target
    if BW.shape[1] == 1:
        g = float(BW[:, 0] @ BW[:, 0])
        return d * (r / g) if g > 0 else None
    (a, b), (_, c) = (BW.T @ BW).tolist()
    det = a * c - b * b
    if not det > 1e-12 * a * c:
        return None
    r0, r1 = r.tolist()
    return d * np.array([c * r0 - b * r1, a * r1 - b * r0]) / det


def _free_step3(B: np.ndarray, d: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """W^-1/2 B_W'(B_W B_W')^-1 target with B_W = B W^-1/2 (diagonal W, k = 3): (2.8b) / the free rows of
    (3.51) applied to target without forming the inverse; None when B_W B_W' is nearly singular."""
    BW = B * d
    y = _solve3(np.dot(BW, BW.T), target)  # np.dot: less call overhead than @ on 3 x 4
    return None if y is None else d * (BW.T @ y)


def _weight(prob: AllocationProblem, W) -> np.ndarray:
    """The weighting W of (2.7): ``prob.W`` or the user's override (full or diagonal), validated."""
    if W is None:
        return prob.W
    W = np.asarray(W, dtype=float)
    if W.ndim == 1:
        W = np.diag(W)
    if W.shape != (prob.m, prob.m):
        raise DimensionError(f"W: expected shape ({prob.m}, {prob.m}) or a diagonal of length {prob.m}, got {W.shape}")
    if not np.isfinite(W).all():
        raise NonFiniteError("W: expected finite entries, found NaN or inf")
    return W


def _inverse_sqrt(W: np.ndarray) -> np.ndarray:
    """W^-1/2 := Ŵ^-1 with W = Ŵ'Ŵ, Ŵ upper triangular (Cholesky, section 3.6.1)."""
    d = W.diagonal()
    if np.count_nonzero(W) == np.count_nonzero(d):  # no off-diagonal entries
        if (d <= 0).any():
            raise NotConvexError("W: expected a positive definite weighting matrix (a diagonal entry is <= 0)")
        return np.diag(1.0 / np.sqrt(d))
    if not np.allclose(W, W.T, rtol=1e-10, atol=1e-12 * np.abs(W).max()):
        raise NotConvexError("W: expected a symmetric positive definite weighting matrix, W is not symmetric")
    try:
        L = np.linalg.cholesky(W)
    except np.linalg.LinAlgError:
        raise NotConvexError("W: expected a symmetric positive definite weighting matrix") from None
    return solve_triangular(L.T, np.eye(len(W)), lower=False)


def weighted_pinv(B, Winv_sqrt, *, variant: str = "full", eps: float = 1e-6, method: str = "wpinv"):
    """Weighted pseudoinverse B# = Ŵ^-1 (B Ŵ^-1)^+ ((2.8b), (2.9), (3.51)); returns (B#, rank).

    variant "full": (2.8b), RankError naming ``method`` when rank(B) < k;
    "svd": rank-deficient inverse through the SVD (3.42)-(3.45) (singular values below
    RANK_RTOL * largest dropped); "regularized": (2.9), W^-1 B'(B W^-1 B' + eps I)^-1.
    """
    B = np.asarray(B, dtype=float)
    BW = B @ Winv_sqrt
    U, s, Vt = np.linalg.svd(BW, full_matrices=False)
    smax = s[0] if s.size else 0.0
    rank = int((s > RANK_RTOL * smax).sum()) if smax > 0 else 0
    if variant == "full":
        if rank < B.shape[0]:
            raise RankError(f"{method}: needs B of full row rank k = {B.shape[0]}, got rank {rank} "
                            "(use variant='svd' or 'regularized' for rank-deficient B)")
        inv_s = 1.0 / s
    elif variant == "svd":
        inv_s = np.divide(1.0, s, out=np.zeros_like(s), where=s > RANK_RTOL * smax)
    elif variant == "regularized":
        if not (np.isfinite(eps) and eps > 0):
            raise InvalidValueError(f"eps: expected a small positive number for (2.9), got {eps}")
        inv_s = s / (s * s + eps)
    else:
        raise InvalidValueError(f"variant: expected one of {_VARIANTS}, got {variant!r}")
    return Winv_sqrt @ ((Vt.T * inv_s) @ U.T), rank


# --- explicit ganging (2.3)-(2.4) -------------------------------------------------------------------


def ganging(prob: AllocationProblem, v, *, G=None) -> AllocationResult:
    """Explicit ganging (2.3)-(2.4): u = G (B G)^-1 v, saturated to the box.

    Parameters
    ----------
    G : (m, k) gang matrix of full column rank chosen by the designer; required (there is no
        sensible default: the ganging *is* the designer's choice). B G must be invertible.
    """
    v = _start(prob, v, "ganging")
    if G is None:
        raise ArgumentTypeError(f"ganging: the gang matrix G (m x k = {prob.m} x {prob.k}) is required, e.g. "
                        "allocate(prob, v, method='ganging', G=G)")
    G = np.asarray(G, dtype=float)
    if G.shape != (prob.m, prob.k):
        raise DimensionError(f"G: expected shape ({prob.m}, {prob.k}), got {G.shape}")
    if not np.isfinite(G).all():
        raise NonFiniteError("G: expected finite entries, found NaN or inf")
    t0 = time.perf_counter()
    BG = prob.B @ G
    s = np.linalg.svd(BG, compute_uv=False)
    rank = int((s > RANK_RTOL * s[0]).sum()) if s[0] > 0 else 0
    if rank < prob.k:
        raise RankError(f"ganging: B G must be invertible (rank k = {prob.k}), got rank {rank}")
    u_pseudo = np.linalg.solve(BG, v)
    return _finish(prob, v, G @ u_pseudo, "ganging", t0, info={"u_pseudo": u_pseudo})


# --- WPINV (2.8), (2.9) -----------------------------------------------------------------------------


def wpinv(prob: AllocationProblem, v, *, W=None, variant: str = "full", eps: float = 1e-6) -> AllocationResult:
    """Weighted pseudoinverse allocation (2.8): u = sat(up + B#(v - B up)), B# = W^-1 B'(B W^-1 B')^-1.

    Parameters
    ----------
    W : weighting override (default ``prob.W``).
    variant : "full" (2.8b; RankError when rank(B) < k), "svd" (rank-deficient SVD inverse), or
        "regularized" (2.9) with ``eps`` (its u misses even an attainable v, by about eps relative to
        B W^-1 B': status "inexact" unless that is within the "solved" tolerance).
    """
    v = _start(prob, v, "wpinv")
    t0 = time.perf_counter()
    d, zero_up = _closed_form_data(prob) if W is None and variant == "full" else (None, False)
    if d is not None:
        u = _free_step3(prob.B, d, v) if zero_up else _free_step3(prob.B, d, v - prob.B @ prob.up)
        if u is not None:
            if not zero_up:
                u += prob.up
            return _finish(prob, v, u, "wpinv", t0, info={"rank": 3, "unsaturated": u})
    Bsharp, rank = weighted_pinv(prob.B, _inverse_sqrt(_weight(prob, W)), variant=variant, eps=eps, method="wpinv")
    u = prob.up + Bsharp @ (v - prob.B @ prob.up)
    return _finish(prob, v, u, "wpinv", t0, info={"rank": rank, "unsaturated": u})


# --- daisy chaining (2.10)-(2.14) -------------------------------------------------------------------


def _groups(groups, m: int, k: int) -> list[np.ndarray]:
    if groups is None:
        return [np.arange(k), np.arange(k, m)]
    out = [np.asarray(g, dtype=int).ravel() for g in groups]
    flat = np.concatenate(out) if out else np.zeros(0, int)
    if any(g.size == 0 for g in out) or flat.size != m or set(flat.tolist()) != set(range(m)):
        raise InvalidValueError(f"groups: expected non-empty lists of 0-based actuator indices covering 0..{m - 1} "
                         f"exactly once, got {groups!r}")
    return out


def daisy_chain(prob: AllocationProblem, v, *, groups: Sequence[Sequence[int]] | None = None) -> AllocationResult:
    """Daisy chaining (2.10)-(2.14): groups in priority order, each allocating what the previous left.

    For group j: u~_j = B_j^+ v_j (MPP, any rank) (2.12), u_j = sat(u~_j) (2.13),
    v_{j+1} = v_j - B_j u_j (2.14). Actuators of unused groups stay at 0 (then saturated to the box).

    Parameters
    ----------
    groups : list of 0-based index lists, highest priority first, covering every actuator once.
        Default: the first k actuators, then the remaining m - k (primary and secondary set).

    Our reading of the stopping rule: the chain moves on to the next group when the group saturated
    (thesis step 3) *or* could not produce v_j even unsaturated (a left- or rank-deficient inverse,
    which the thesis allows for B_j but does not cover in its rule); it stops otherwise.
    """
    v = _start(prob, v, "daisy")
    parts = _groups(groups, prob.m, prob.k)
    t0 = time.perf_counter()
    u = np.zeros(prob.m)
    remaining = v.copy()
    tol = STATUS_RTOL * max(1.0, float(np.linalg.norm(v)))
    used = 0
    for idx in parts:
        used += 1
        Bj = prob.B[:, idx]
        u_tilde = np.linalg.pinv(Bj, rcond=RANK_RTOL) @ remaining
        uj = np.clip(u_tilde, prob.umin[idx], prob.umax[idx])
        u[idx] = uj
        remaining = remaining - Bj @ uj
        if np.array_equal(uj, u_tilde) and np.linalg.norm(remaining) <= tol:
            break
    return _finish(prob, v, u, "daisy", t0, iterations=used, info={"groups_used": used})


# --- RPINV (2.15)-(2.21), (3.49)-(3.51) and ERPINV (5.2.1) --------------------------------------------


def _free_inverse(B: np.ndarray, Winv_sqrt: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Rows ``free`` of B# = RR'Ŵ^-1 (B0 RR'Ŵ^-1)^+ (3.49)-(3.51) (the (2.21) modification, also valid
    when fewer than k actuators are free, where it reduces to R B~^+ (3.48), (3.55)).

    With rank(B_W) = k the MPP is B_W'(B_W B_W')^-1 (one Cholesky solve); otherwise the SVD."""
    rows = Winv_sqrt[free, :]
    BW = B[:, free] @ rows
    k = B.shape[0]
    if free.size >= k:
        M = BW @ BW.T
        try:
            L = np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            L = None
        if L is not None and np.diag(L).min() ** 2 > RANK_RTOL * np.diag(M).max():
            return rows @ np.linalg.solve(M, BW).T
    return rows @ np.linalg.pinv(BW, rcond=RANK_RTOL)


#: (k, prioritised components) -> the data of steps 1 and 3 of section 5.2.1, which depend on nothing else.
_PRIORITY_BASES: dict[tuple[int, tuple[int, ...]], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}


def _priority_basis(k: int, rows: tuple[int, ...]):
    """(rows, rest, T_{k-j}, N_T) for the prioritised components ``rows``: T_{k-j} (our choice: the unit
    vectors of the non-prioritised components ``rest``) and N_T (j x k) its left nullspace, N_T T_{k-j} = 0.
    Computed once per (k, rows) (the SVD of null_space cost more than the rest of an ERPINV step)."""
    key = (k, rows)
    if key not in _PRIORITY_BASES:
        rest = np.array([i for i in range(k) if i not in rows], dtype=np.intp)
        T_rest = np.eye(k)[:, rest]
        basis = (np.array(rows, dtype=np.intp), rest, T_rest, null_space(T_rest.T).T)
        for arr in basis:  # shared between calls
            arr.setflags(write=False)
        _PRIORITY_BASES[key] = basis
    return _PRIORITY_BASES[key]


def _condition(M: np.ndarray) -> float:
    """The 2-norm condition number of a square M; closed forms for 1 x 1 and 2 x 2 (ERPINV's B~_j for k = 3),
    where np.linalg.cond's SVD costs more than the rest of the test: for 2 x 2, s1^2 + s2^2 = ||M||_F^2 and
    s1 s2 = |det M| give cond = s1 / s2 = s1^2 / |det M|."""
    if M.shape == (1, 1):
        return 1.0 if M[0, 0] != 0.0 else math.inf
    if M.shape == (2, 2):
        (a, b), (c, d) = M.tolist()
        det = abs(a * d - b * c)
        if det == 0.0:
            return math.inf
        f = a * a + b * b + c * c + d * d
        s1_squared = 0.5 * (f + math.sqrt(max(f * f - 4.0 * det * det, 0.0)))
        return s1_squared / det
    return float(np.linalg.cond(M))


def _priority_step(B: np.ndarray, free: np.ndarray, target: np.ndarray, priority: list[int]):
    """ERPINV steps 1-5 for j = |free| < k: the free actuators' part of (5.20), or None when B~_j is
    singular (step 2: fall back to RPINV).

    target = v + B0 c (the demand left for the free actuators, with c as in (2.15)).
    """
    k, j = B.shape[0], free.size
    if j > len(priority):
        return None
    rows, rest, T_rest, N_T = _priority_basis(k, tuple(priority[:j]))  # steps 1 and 3
    Bt = B[:, free]  # B~ (3.46)
    Bj = Bt[rows]
    if _condition(Bj) > 1.0 / RANK_RTOL:  # step 2
        return None
    # Step 4: T_j = (N_T - B~_{k-j}' T_{k-j}')' B~_j^-1 (5.16); T^-1 = [T_j T_{k-j}] in component order.
    T_inv = np.empty((k, k))
    T_inv[:, rest] = T_rest
    T_inv[:, rows] = np.linalg.solve(Bj.T, N_T - Bt[rest].T @ T_rest.T).T
    # Step 5: (5.20) with the transformed B, B0 and v (3.11), (3.21); W has no influence for j < k (Lemma 3.6.1).
    # By (5.16) the transformed B~ is T^-1 B~ = T_j B~_j + T_{k-j} B~_{k-j} = N_T' (orthonormal columns), so
    # its MPP is N_T itself: no pseudoinverse (SVD) is computed; the rounding of forming T^-1 B~ is avoided too.
    return N_T @ (T_inv @ target), T_inv


def _check_full_rank(B: np.ndarray, method: str) -> None:
    s = np.linalg.svd(B, compute_uv=False)
    rank = int((s > RANK_RTOL * s[0]).sum()) if s[0] > 0 else 0
    if rank < B.shape[0]:
        raise RankError(f"{method}: needs B of full row rank k = {B.shape[0]}, got rank {rank}")


def _violation_limits(prob: AllocationProblem) -> tuple[np.ndarray, np.ndarray]:
    """umin - s, umax + s with s = 1e-12 max(1, |bound|): RPINV's tolerance of a bound violation. Kept on
    the problem for its umin and umax (by identity; ``with_data`` makes new arrays only for new bounds)."""
    cached = getattr(prob, "_pinv_violation_limits", None)
    if cached is None or cached[0] is not prob.umin or cached[1] is not prob.umax:
        scale = 1e-12 * np.maximum(1.0, np.maximum(np.abs(prob.umin), np.abs(prob.umax)))
        cached = prob._pinv_violation_limits = (prob.umin, prob.umax, prob.umin - scale, prob.umax + scale)
    return cached[2], cached[3]


#: The number of True entries: the loop's "any violation?" tests without ndarray.any's reduction machinery
#: (about 0.15 us instead of 0.8 us on the hover's four actuators).
_count = np.count_nonzero


def _redistribute(prob: AllocationProblem, v: np.ndarray, W, priority: list[int] | None, max_iter: int | None,
                  method: str):
    """The RPINV iteration (2.15)-(2.19), optionally with the ERPINV steps for j < k. The first step is
    the full-rank WPINV (2.8b), so B must have full row rank."""
    B, umin, umax, up = prob.B, prob.umin, prob.umax, prob.up
    d, zero_up = _closed_form_data(prob) if W is None else (None, False)  # the closed form: k = 3, diagonal W
    Winv_sqrt, rank_checked = None, d is None
    if d is None:
        _check_full_rank(B, method)
        Winv_sqrt = _inverse_sqrt(_weight(prob, W))
    m = prob.m
    u = np.array(up, dtype=float)
    free = np.ones(m, dtype=bool)  # all actuators free at the start: u^1 is the plain WPINV (2.8)
    limit = m + 1 if max_iter is None else int(max_iter)
    if limit < 1:
        raise InvalidValueError(f"max_iter: expected a positive integer, got {max_iter}")
    transforms, T_inv, status, iterations = 0, None, Status.SOLVED, 0
    lower, upper = _violation_limits(prob)
    if d is not None:
        # First step (all free, the WPINV (2.8b)) without the index bookkeeping of the loop: it is the
        # whole call whenever nothing saturates.
        delta = _free_step3(B, d, v if zero_up else v - B @ up)
        if delta is not None:  # a regular B_W B_W': B has full row rank
            rank_checked = True
            if zero_up:  # u = up + delta without the addition of zeros
                u = delta
            else:
                u += delta
            iterations = 1
            over, under = u > upper, u < lower
            if not (_count(over) or _count(under)):
                return u, 1, status, {"free": list(range(m)), "transformed_steps": 0}
            u[over], u[under] = umax[over], umin[under]
            free &= ~(over | under)
    while _count(free):
        if iterations == limit:
            status = Status.MAX_ITER
            break
        iterations += 1
        idx = np.flatnonzero(free)
        fixed = ~free
        # c of (2.15): -bound on saturated actuators, -up on free ones (the offset of (2.8a)).
        target = v - B[:, fixed] @ u[fixed]
        if not zero_up:
            target -= B[:, idx] @ up[idx]
        step = None
        if priority is not None and 0 < idx.size < prob.k:
            step = _priority_step(B, idx, target, priority)
        if step is None:
            delta = None
            if d is not None:
                delta = (_free_step3(B[:, idx], d[idx], target) if idx.size >= prob.k
                         else _free_step_few(B[:, idx], d[idx], target))
            if delta is None:  # the general path: no closed form, or a nearly singular Gram
                if not rank_checked:
                    _check_full_rank(B, method)
                    rank_checked = True
                if Winv_sqrt is None:
                    Winv_sqrt = np.diag(d)
                delta = _free_inverse(B, Winv_sqrt, idx) @ target
        else:
            delta, T_inv = step
            transforms += 1
        u[idx] = delta if zero_up else up[idx] + delta
        over, under = (u > upper) & free, (u < lower) & free
        if not (_count(over) or _count(under)):
            break
        u[over], u[under] = umax[over], umin[under]
        free &= ~(over | under)
    info = {"free": np.flatnonzero(free).tolist(), "transformed_steps": transforms}
    if T_inv is not None:
        info["T_inv"] = T_inv
    return u, iterations, status, info


def _redistributed(prob, v, W, order, max_iter, method) -> AllocationResult:
    """The timed :func:`_redistribute` of RPINV / ERPINV as a result; its MAX_ITER status is kept."""
    t0 = time.perf_counter()
    u, iterations, status, info = _redistribute(prob, v, W, order, max_iter, method)
    return _finish(prob, v, u, method, t0, iterations, info,
                   claim=Status.MAX_ITER if status is Status.MAX_ITER else Status.INEXACT)


def rpinv(prob: AllocationProblem, v, *, W=None, max_iter: int | None = None) -> AllocationResult:
    """Redistributed pseudoinverse (2.15)-(2.19) with the modification (2.21), general W by (3.49)-(3.51).

    Start with all actuators free (u^1 = WPINV); fix every actuator that violates its bounds at the
    violated bound, recompute the weighted pseudoinverse of the remaining free columns, repeat until no
    new violation occurs or all actuators are saturated (at most m + 1 pseudoinverses). With fewer
    than k free actuators B# is the rank-deficient inverse R B~^+ (3.48), on which W has no influence
    (Lemma 3.6.1), and B u = v generally fails (status "infeasible").

    Parameters
    ----------
    W : weighting override (default ``prob.W``).
    max_iter : cap on the number of pseudoinverse computations (default m + 1, never reached).
    """
    return _redistributed(prob, _start(prob, v, "rpinv"), W, None, max_iter, "rpinv")


def _priority(priority, k: int) -> list[int]:
    if priority is None:
        return list(range(k - 1))
    out = [int(p) for p in priority]
    if len(set(out)) != len(out) or not all(0 <= p < k for p in out) or not 0 < len(out) <= k:
        raise InvalidValueError(f"priority: expected distinct 0-based virtual-control indices in 0..{k - 1} "
                         f"(at most k = {k}, the thesis uses k - 1), got {priority!r}")
    return out


def erpinv(prob: AllocationProblem, v, *, priority: Sequence[int] | None = None, W=None,
           max_iter: int | None = None) -> AllocationResult:
    """Enhanced redistributed pseudoinverse, section 5.2.1 steps 1-7.

    RPINV, except that as soon as fewer than k actuators (j < k) are free, the components
    ``priority[:j]`` of the effect error e_v = v - B u are made to vanish: B~_j (rows priority[:j] of
    the free columns B~) forms with T_{k-j} and its left nullspace N_T the transformation
    T^-1 = [T_j T_{k-j}] of (5.16), and the step (5.20) uses the transformed B and v. If B~_j is singular
    (step 2) or j exceeds the list, the ordinary RPINV step is taken. As in the thesis, B is taken in
    the factorisation with Bv = I (the error of ``prob.B u`` is the effect error).

    Parameters
    ----------
    priority : 0-based virtual-control indices, most important first; the thesis uses k - 1 of them
        (the hover's "[2 1]" is ``priority=[1, 0]``). Default [0, 1, ..., k-2].
    W, max_iter : as for :func:`rpinv`.
    """
    v = _start(prob, v, "erpinv")
    return _redistributed(prob, v, W, _priority(priority, prob.k), max_iter, "erpinv")


# --- traditional allocation (8.50) ------------------------------------------------------------------


def traditional(prob: AllocationProblem, v, *, extra_rows=None, extra_v=None) -> AllocationResult:
    """Traditional allocation (8.50): u = sat([B; C]^-1 [v; w]), one square system, bounds ignored.

    With k < m the designer adds m - k rows C (``extra_rows``) and their demands w (``extra_v``), as
    the quadrotor's total-thrust row kf [1 1 1 1] and F in (8.50). A square B (k = m) needs none.
    Choice: when k < m and neither is given, C = N' (orthonormal basis of the nullspace of B) and
    w = N' up, i.e. the nullspace component of u is that of up (with up = 0: the pseudo-inverse
    solution, saturated). RankError when the stacked matrix is singular.
    """
    if not isinstance(prob, AllocationProblem):
        raise ArgumentTypeError("traditional: prob must be a workbench.allocation.AllocationProblem, "
                        f"got {type(prob).__name__}")
    v = prob.check_v(v)
    k, m = prob.k, prob.m
    if k < m:
        if extra_rows is None and extra_v is None:
            N = null_space(prob.B)
            if N.shape[1] != m - k:
                raise RankError(f"traditional: B must have full row rank {k}, got rank {m - N.shape[1]}")
            extra_rows, extra_v = N.T, N.T @ prob.up
        elif extra_rows is None or extra_v is None:
            raise ArgumentTypeError(f"traditional: B is {k} x {m}; give both extra_rows ({m - k} x {m}) and extra_v "
                            f"({m - k},), or neither (nullspace default)")
        C = np.asarray(extra_rows, dtype=float).reshape(-1, m) if np.size(extra_rows) % m == 0 else None
        w = np.atleast_1d(np.asarray(extra_v, dtype=float))
        if C is None or C.shape != (m - k, m) or w.shape != (m - k,):
            raise DimensionError(f"extra_rows, extra_v: expected shapes ({m - k}, {m}) and ({m - k},), "
                                 f"got {np.shape(extra_rows)} and {np.shape(extra_v)}")
        if not (np.isfinite(C).all() and np.isfinite(w).all()):
            raise NonFiniteError("extra_rows, extra_v: expected finite entries, found NaN or inf")
        M, rhs = np.vstack([prob.B, C]), np.concatenate([v, w])
    elif extra_rows is not None or extra_v is not None:
        raise ArgumentTypeError("traditional: extra_rows/extra_v only apply when k < m")
    else:
        M, rhs = prob.B, v
    t0 = time.perf_counter()
    s = np.linalg.svd(M, compute_uv=False)
    rank = int((s > RANK_RTOL * s[0]).sum()) if s[0] > 0 else 0
    if rank < m:
        raise RankError(f"traditional: the square system (8.50) must be invertible (rank {m}), got rank {rank}")
    u = np.linalg.solve(M, rhs)
    info = {"unsaturated": u}
    res = _finish(prob, v, u, "traditional", t0, info=info)
    if k < m:
        res.info["extra_achieved"] = C @ res.u
    return res


# --- stateful form: a new B every call without rebuilding the problem ------------------------------------


class _PinvAllocator:
    """``alloc(v, B=None, umin=None, umax=None)`` for a one-shot pseudoinverse method (class attribute
    ``method``), for loops whose B changes every step (the hover's B_u(x), (8.24b)).

    The allocator keeps its own copy of the problem. A new B (same shape) is checked for shape and
    finiteness and put into that copy in place, instead of ``AllocationProblem.with_data`` making a new
    problem every call; new bounds go through ``with_data`` (checked for order as well). The options are
    those of the one-shot function, checked by name here.

    At k = 3 with a diagonal W (the closed-form path of the one-shot function) the numerical work is
    the compiled kernel of :mod:`solvers.allocator_kernels`, and the result is built by the one-shot
    methods' own :func:`_finish` (status included); steps where the one-shot function would leave its
    closed forms, and every other problem, call the one-shot function. Results equal
    ``allocate(prob.with_data(B=B), v, method)`` (up to rounding on the kernel's steps:
    tests/test_allocator_kernels.py)."""

    method: str = ""
    _function = None  # the one-shot function, set by the subclasses

    def __init__(self, prob: AllocationProblem, **options) -> None:
        if not isinstance(prob, AllocationProblem):
            raise ArgumentTypeError(f"prob: expected a workbench.allocation.AllocationProblem, "
                                    f"got {type(prob).__name__}")
        fn = type(self)._function
        try:
            inspect.signature(fn).bind(prob, None, **options)
        except TypeError as exc:
            raise UnknownOptionError(f"{self.method}: {exc}") from None
        self._fn, self.options = fn, options
        self._prob = copy.copy(prob)  # private: B is replaced in place below
        self._kernel_args = self._fast_setup(self._prob)

    @property
    def prob(self) -> AllocationProblem:
        """The problem of the last call (the latest B and bounds)."""
        return self._prob

    def _fast_setup(self, prob: AllocationProblem):
        """(W^-1/2 diagonal, up == 0, iteration limit, priority count and tables) for the kernel, or None
        where the one-shot function does not take its closed forms (k != 3, a full or overriding W, an
        option the kernel has not) or numba is missing."""
        limit = self._limit(prob)
        if limit is None or prob.k != 3 or prob.k >= prob.m or self.options.get("W") is not None:
            return None
        d, zero_up = _closed_form_data(prob)
        if d is None:
            return None
        try:
            from solvers import allocator_kernels as fast
        except ImportError:  # numba missing: the plain path
            return None
        priority = self._priority_list()
        bases = {j: _priority_basis(3, tuple(priority[:j])) for j in (1, 2) if j <= len(priority)}
        return fast, d, zero_up, limit, len(priority), fast.priority_tables(bases)

    def _limit(self, prob: AllocationProblem) -> int | None:
        """The kernel's cap on pseudoinverse steps (m + 1, or max_iter), None for an invalid max_iter (the
        one-shot function raises)."""
        max_iter = self.options.get("max_iter")
        limit = prob.m + 1 if max_iter is None else int(max_iter)
        return limit if limit >= 1 else None

    def _priority_list(self) -> list[int]:
        return []

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        if umin is not None or umax is not None:
            self._prob = self._prob.with_data(umin=umin, umax=umax)
        if B is not None:
            self._prob.B = self._prob.check_B(B)
        if self._kernel_args is None:
            return self._fn(self._prob, v, **self.options)
        return self._fast_call(self._prob, self._prob.check_v(v))

    def _fast_call(self, prob: AllocationProblem, v: np.ndarray) -> AllocationResult:
        """One step by the kernel; the one-shot function where the kernel hands the step back."""
        fast, _, zero_up, limit, n_priority, tables = self._kernel_args
        t0 = time.perf_counter()
        m = prob.m
        out = np.empty(m + 9)
        code, iterations, transforms, free = fast.redistribute(prob.B, v, self._data(prob), zero_up, limit, n_priority,
                                                               *tables, out)
        if code != fast.OK:
            return self._fn(prob, v, **self.options)
        info = {"free": [i for i in range(m) if free >> i & 1], "transformed_steps": transforms}
        if transforms:
            info["T_inv"] = out[m:].reshape(3, 3)
        return _finish(prob, v, out[:m], self.method, t0, iterations, info)

    def _data(self, prob: AllocationProblem) -> np.ndarray:
        """The kernel's per-box data (W^-1/2, up, the box, the violation limits), kept for the box's arrays
        (by identity: new bounds come with new arrays)."""
        kept = getattr(self, "_kept_data", None)
        if kept is None or kept[0] is not prob.umin or kept[1] is not prob.umax:
            fast, d = self._kernel_args[:2]
            kept = self._kept_data = (prob.umin, prob.umax,
                                      fast.problem_data(d, prob.up, prob.umin, prob.umax, *_violation_limits(prob)))
        return kept[2]


class WPINVAllocator(_PinvAllocator):
    """Stateful form of :func:`wpinv` (2.8), (2.9); options as there."""

    method, _function = "wpinv", staticmethod(wpinv)

    def _limit(self, prob: AllocationProblem) -> int | None:
        return 0 if self.options.get("variant", "full") == "full" else None  # 0: the first step, unsaturated

    def _fast_call(self, prob: AllocationProblem, v: np.ndarray) -> AllocationResult:
        fast, _, zero_up, _, _, tables = self._kernel_args
        t0 = time.perf_counter()
        out = np.empty(prob.m + 9)
        code = fast.redistribute(prob.B, v, self._data(prob), zero_up, 0, 0, *tables, out)[0]
        if code != fast.OK:
            return self._fn(prob, v, **self.options)
        u = out[:prob.m]
        return _finish(prob, v, u, "wpinv", t0, info={"rank": 3, "unsaturated": u})


class RPINVAllocator(_PinvAllocator):
    """Stateful form of :func:`rpinv` (2.15)-(2.21); options as there."""

    method, _function = "rpinv", staticmethod(rpinv)


class ERPINVAllocator(_PinvAllocator):
    """Stateful form of :func:`erpinv` (section 5.2.1); options as there."""

    method, _function = "erpinv", staticmethod(erpinv)

    def _priority_list(self) -> list[int]:
        return _priority(self.options.get("priority"), self._prob.k)
