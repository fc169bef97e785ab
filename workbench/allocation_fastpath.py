"""The compiled hot path of the allocation status check (one boundary, like :mod:`workbench.qp_fastpath`).

Every allocation whose u misses v runs the certificates of
:meth:`workbench.allocation.AllocationProblem.certified_unattainable` (the row ranges of B u over the box,
separating directions). Written with NumPy they cost ~30 us per call at the hover's 3 x 4 with a new B
every step (a dozen small-array operations per direction), more than the pseudoinverse allocation itself;
here they are one compiled pass over B per direction (~1 us). The plain path is the methods of
AllocationProblem (``reach``, ``status_scale``, ``separates``); tests/test_allocation_status.py checks that
both decide alike.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["WITHIN", "CERTIFIED", "UNDECIDED", "residual_verdict"]

#: Verdicts of :func:`residual_verdict`.
WITHIN, CERTIFIED, UNDECIDED = 0, 1, 2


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
