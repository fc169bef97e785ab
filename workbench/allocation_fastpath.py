"""The compiled hot path of the allocation status check and result (one boundary, like :mod:`workbench.qp_fastpath`).

Every allocation whose u misses v runs the certificates of
:meth:`workbench.allocation.AllocationProblem.certified_unattainable` (the row ranges of B u over the box,
separating directions). Written with NumPy they cost ~30 us per call at the hover's 3 x 4 with a new B
every step (a dozen small-array operations per direction), more than the pseudoinverse allocation itself;
here they are one compiled pass over B per direction (~1 us). The plain path is the methods of
AllocationProblem (``reach``, ``status_scale``, ``separates``); tests/test_allocation_status.py checks that
both decide alike.

:func:`checked_result` is ``AllocationResult.build`` for the closed loop of a stateful allocator:
NumPy's B u, then the residual, the verdict and the saturation flags in one compiled pass
(:func:`result_pass`); :func:`clean_array` is the input test for arrays that need no conversion. At
the hover's 3 x 4 this builds a result in about 40 % of AllocationResult.build's time (5.8 against
15.4 us, measured side by side on a shared machine). The status rule
itself is the plain path's (:func:`workbench.allocation.verdict_status`, tabulated);
tests/test_allocation_fastpath.py checks results (every field) and errors against the plain path on
thousands of hover-size problems.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from workbench.qp_fastpath import all_finite

__all__ = ["WITHIN", "CERTIFIED", "UNDECIDED", "NOT_FINITE", "residual_verdict", "result_pass", "clean_array",
           "checked_result", "fast_results_apply"]

#: Verdicts of :func:`residual_verdict`; NOT_FINITE (of :func:`result_pass` only): u has a NaN or inf.
WITHIN, CERTIFIED, UNDECIDED, NOT_FINITE = 0, 1, 2, 3

_NDARRAY = np.ndarray
_FLOAT64 = np.dtype(np.float64)
#: workbench.allocation's AllocationResult and tolerances, and its status rule as a table, set by :func:`bind`
#: (that module imports this one first: the cycle is broken here, not by an import per call).
_RESULT: Any = None
_STATUS_OF: dict = {}
_SOLVED_RTOL = _CERTIFICATE_RTOL = math.nan


def bind(result_class, verdict_status, statuses, solved_rtol: float, certificate_rtol: float) -> None:
    """Called once by workbench.allocation with what :func:`checked_result` builds and decides with: the
    rule ``verdict_status(verdict, claim)`` is tabulated for every verdict and claim, with whether the
    result keeps the claim in ``info["method_status"]`` (as AllocationResult.build: a changed claim, unless
    it was "inexact", which claims nothing)."""
    global _RESULT, _SOLVED_RTOL, _CERTIFICATE_RTOL
    _RESULT, _SOLVED_RTOL, _CERTIFICATE_RTOL = result_class, solved_rtol, certificate_rtol
    for claim in statuses:
        for verdict in (WITHIN, CERTIFIED, UNDECIDED):
            status = verdict_status(verdict, claim)
            _STATUS_OF[verdict, claim] = status, status is not claim and claim.value != "inexact"


def clean_array(arr, shape: tuple) -> bool:
    """True when ``arr`` is a float64 ndarray of ``shape`` with finite entries: what the plain checks
    (``AllocationProblem.check_v`` / ``check_B``) return unchanged. False means "ask the plain check"
    (which converts, broadcasts or names the error), not that arr is wrong."""
    return (type(arr) is _NDARRAY and arr.dtype is _FLOAT64 and arr.shape == shape
            and all_finite(arr))


def fast_results_apply(prob) -> bool:
    """Whether :func:`checked_result` decides like AllocationResult.build on this problem: Wv = I (no
    direction Wv'Wv r to try) and no LP certificate requested."""
    return not prob.certify_with_lp and prob._wv_square() is None


def _box_pack(prob) -> np.ndarray:
    """(4, m): umin, umax and the saturation thresholds of :meth:`AllocationProblem.saturation_limits`,
    kept on the problem for its box arrays (by identity, as the thresholds are)."""
    kept = getattr(prob, "_result_box_pack", None)
    if kept is None or kept[0] is not prob.umin or kept[1] is not prob.umax:
        lower, upper = prob.saturation_limits()
        kept = prob._result_box_pack = (prob.umin, prob.umax, np.ascontiguousarray(
            np.vstack([prob.umin, prob.umax, lower, upper])))
    return kept[2]


def checked_result(prob, v: np.ndarray, u: np.ndarray, method: str, claim, iterations: int, solve_time: float,
                   info: dict):
    """``AllocationResult.build(prob, v, u, method=method, status=claim, iterations=iterations,
    solve_time=solve_time, info=info)``, equal to it in every field, for a claim that is a Status, a
    float64 v and u, and a problem where :func:`fast_results_apply`; a u with a NaN or inf goes to the
    plain build."""
    B = prob.B
    achieved = B @ u  # NumPy's product, as the plain build's (bit for bit: callers compare it with B @ u)
    unallocated, saturation = np.empty(B.shape[0]), np.empty(B.shape[1], dtype=np.int64)
    verdict = result_pass(B, _box_pack(prob), v, u, achieved, _SOLVED_RTOL, _CERTIFICATE_RTOL, unallocated,
                          saturation)
    if verdict == NOT_FINITE:
        return _RESULT.build(prob, v, u, method=method, status=claim, iterations=iterations, solve_time=solve_time,
                             info=info)
    status, keeps_claim = _STATUS_OF[verdict, claim]
    if keeps_claim:
        info = {**info, "method_status": claim.value}
    return _RESULT(u=u, status=status, iterations=iterations, solve_time=solve_time, achieved=achieved,
                   unallocated=unallocated, saturation=saturation, method=method, info=info)


@numba.njit(cache=True)
def result_pass(B, box, v, u, achieved, solved_rtol, certificate_rtol, unallocated,
                saturation):  # pragma: no cover - compiled
    """unallocated = v - achieved (achieved = B u), saturation = -1 / 0 / +1 per actuator (u at or below
    box[2] / at or above box[3], the thresholds of saturation_flags) and the verdict of
    :func:`residual_verdict` on r = unallocated without extra directions; NOT_FINITE (nothing written)
    when u has a NaN or inf. box (4, m): umin, umax, lower, upper."""
    k, m = B.shape
    for j in range(m):
        if not math.isfinite(u[j]):
            return NOT_FINITE
    for i in range(k):
        unallocated[i] = v[i] - achieved[i]
    for j in range(m):
        saturation[j] = (1 if u[j] >= box[3, j] else 0) - (1 if u[j] <= box[2, j] else 0)
    return residual_verdict(B, box[0], box[1], v, unallocated, np.zeros((0, k)), solved_rtol, certificate_rtol)


@numba.njit(cache=True)
def residual_verdict(B, umin, umax, v, r, extra, solved_rtol, certificate_rtol):  # pragma: no cover - compiled
    """WITHIN when ||r||_inf <= solved_rtol * max(||v||_inf, max_i max(|lo_i|, |hi_i|)) (the row ranges
    of B u over the box); else CERTIFIED when v lies outside a row range or beyond the supporting hyperplane
    of the attainable set along r, v or a row of ``extra`` (by more than certificate_rtol times the magnitude
    of the terms summed); else UNDECIDED. The same rules as AllocationProblem.status_scale / separates."""
    k, m = B.shape
    miss = 0.0
    for i in range(k):
        miss = max(miss, abs(r[i]))
    magnitude = np.empty(k)
    outside = False
    scale = 0.0
    for i in range(k):
        lo, hi, size = 0.0, 0.0, 0.0
        for j in range(m):
            a, b = B[i, j] * umin[j], B[i, j] * umax[j]
            lo += min(a, b)
            hi += max(a, b)
            size += max(abs(a), abs(b))
        magnitude[i] = size
        scale = max(scale, abs(lo), abs(hi), abs(v[i]))
        margin = certificate_rtol * size
        if v[i] < lo - margin or v[i] > hi + margin:
            outside = True
    if miss <= solved_rtol * scale:
        return WITHIN
    if outside:
        return CERTIFIED
    for d in range(extra.shape[0] + 2):
        c = r if d == 0 else (v if d == 1 else extra[d - 2])
        if _beyond_support(B, umin, umax, v, c, magnitude, certificate_rtol):
            return CERTIFIED
    return UNDECIDED


@numba.njit(cache=True)
def _beyond_support(B, umin, umax, v, c, magnitude, certificate_rtol):  # pragma: no cover - compiled
    """c'v > h(c) = sum_j max(w_j umin_j, w_j umax_j), w = B'c, beyond the rounding margin (c normalised)."""
    k, m = B.shape
    size = 0.0
    for i in range(k):
        size = max(size, abs(c[i]))
    if not (size > 0.0 and math.isfinite(size)):
        return False
    cv, margin = 0.0, 0.0
    for i in range(k):
        ci = c[i] / size
        cv += ci * v[i]
        margin += abs(ci) * (magnitude[i] + abs(v[i]))
    support = 0.0
    for j in range(m):
        w = 0.0
        for i in range(k):
            w += (c[i] / size) * B[i, j]
        support += max(w * umin[j], w * umax[j])
    gap = cv - support
    return math.isfinite(gap) and gap > certificate_rtol * margin
