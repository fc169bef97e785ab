"""Direct allocation (section 2.1.5): geometric (2.22)-(2.24), as the LP (2.25), and with the weighted
nullspace modification (7.8)-(7.11).

DA scales the demand v to the boundary of the attainable moment set Phi: v* = t v on dPhi with
t = max{t : t v in Phi}, u* in dOmega the (unique, for B in general position) preimage of v* (2.22),
and u = u*/t when t >= 1 (v attainable, B u = v), u = u* otherwise (direction preserved, (2.24)).

Origin: DA scales about u = 0 and therefore needs 0 in the box. When 0 is outside [umin, umax] both
forms use the shift (8.47)-(8.49) to the box centre (u' = u + du, du = -(umax + umin)/2,
v' = v + B du); then the direction of v - B u_c (u_c the centre) is what is preserved. Our choice,
documented and tested.

Statuses (``AllocationProblem.checked_status``): DA claims "solved" for t >= 1 (B u = v by construction;
a miss is a "numerical_error") and "infeasible" for t < 1, with its certificate: the facet normal n
with n'v > h(n) (geometric form) or the LP's dual direction (LP form); the check verifies it, and the
LP form falls back to the attainability LP. A t < 1 nothing confirms (a nearly rank-deficient B, whose
facet normals are ill-determined) is "inexact", never a false "infeasible".
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import linprog

from solvers.pinv import _check_full_rank, _inverse_sqrt, _start, _weight
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import InvalidValueError
from workbench.factorization import facet_normals, support
from workbench.qp import Status

_SMALLEST_ALPHA = 1e-3  # the line search gives up (alpha = 0) below this step

__all__ = ["direct_allocation", "direct_allocation_lp", "da_nullspace", "nullspace_modification", "boundary_scale"]


def _shift(prob: AllocationProblem, v: np.ndarray):
    """(8.47)-(8.49) when 0 is outside the box: returns (umin', umax', v', du); du = 0 otherwise."""
    if (prob.umin <= 0).all() and (prob.umax >= 0).all():
        return prob.umin, prob.umax, v, np.zeros(prob.m)
    du = -0.5 * (prob.umax + prob.umin)
    return prob.umin + du, prob.umax + du, v + prob.B @ du, du


def boundary_scale(B, umin, umax, v) -> tuple[float, np.ndarray]:
    """t = max{t >= 0 : t v in Phi} and the boundary point u* with B u* = t v (2.22); needs 0 in the box.

    t comes from the facet description of the zonotope Phi (normals of (k-1)-column subsets and the
    support function): t = min over facets n with n'v > 0 of h(n) / n'v. u* has every actuator whose
    column is not parallel to the facet at the bound picked by sign(n'b_i); the k - 1 (or more, for
    degenerate B) remaining ones solve B_S u_S = t v - B_F u_F. Returns (inf, 0) for v = 0.
    """
    return _boundary(B, umin, umax, v)[:2]


def _boundary(B, umin, umax, v) -> tuple[float, np.ndarray, np.ndarray | None]:
    """:func:`boundary_scale` and the facet normal n it stopped at (None for v = 0): with t < 1,
    n'v > h(n) is the certificate that v is unattainable (verified by the status check)."""
    normals = facet_normals(B)
    nv = normals @ v
    pos = nv > 1e-14 * max(1.0, float(np.abs(nv).max(initial=0.0)))
    if not pos.any():
        return np.inf, np.zeros(B.shape[1]), None
    cand = np.flatnonzero(pos)
    h = support(B, umin, umax, normals[cand])
    ratios = h / nv[cand]
    best = int(np.argmin(ratios))
    t = max(float(ratios[best]), 0.0)
    g = normals[cand[best]] @ B
    tiny = 1e-10 * max(float(np.abs(g).max()), 1e-300)
    on_facet = np.abs(g) <= tiny
    u_star = np.where(g > 0, umax, umin)
    if on_facet.any():
        rhs = t * v - B[:, ~on_facet] @ u_star[~on_facet]
        u_star[on_facet] = np.linalg.lstsq(B[:, on_facet], rhs, rcond=None)[0]
    return t, np.clip(u_star, umin, umax), normals[cand[best]]


def _scale_result(prob, v, u_star, t, du, method, t0, info, certificate=None, lp=None):
    """(2.24): u = u*/t if t >= 1 else u*, undo the shift, build the result. The claim is "solved" for
    t >= 1 (B u = v by construction) and "infeasible" for t < 1; the check verifies it, with the
    method's separating directions ``certificate`` (a t < 1 that no certificate confirms is "inexact").
    The directions are kept in ``info["certificate"]`` (for da_nullspace, whose B u is the same)."""
    u = u_star / t if t >= 1.0 else u_star
    u = prob.clip(u - du)
    claim = Status.SOLVED if t >= 1.0 else Status.INFEASIBLE
    info = {"scale": t, **info, "certificate": certificate}
    return AllocationResult.build(prob, v, u, method=method, status=claim, solve_time=time.perf_counter() - t0,
                                  info=info, certificate=certificate, lp=lp)


def direct_allocation(prob: AllocationProblem, v) -> AllocationResult:
    """Geometric direct allocation (2.22)-(2.24): boundary intersection of the AMS along v.

    info["scale"] is t = 1/a of (2.23): t >= 1 means v is attainable. RankError when rank(B) < k.
    """
    v = _start(prob, v, "da")
    _check_full_rank(prob.B, "da")
    t0 = time.perf_counter()
    lo, hi, v_shift, du = _shift(prob, v)
    t, u_star, normal = _boundary(prob.B, lo, hi, v_shift)  # a normal of the shifted set is one of Phi's
    if not np.isfinite(t):  # v' = 0: the origin (the box centre after a shift) allocates it
        return _scale_result(prob, v, np.zeros(prob.m), 1.0, du, "da", t0, {"boundary": np.zeros(prob.m) - du})
    return _scale_result(prob, v, u_star, t, du, "da", t0, {"boundary": u_star - du}, certificate=normal)


def direct_allocation_lp(prob: AllocationProblem, v) -> AllocationResult:
    """Direct allocation as the LP (2.25): max rho s.t. B u* = rho v, u* in the box; u = u*/rho if
    rho > 1 else u* (HiGHS through scipy.optimize.linprog). Same shift rule as the geometric form."""
    v = _start(prob, v, "da_lp")
    _check_full_rank(prob.B, "da_lp")
    t0 = time.perf_counter()
    lo, hi, v_shift, du = _shift(prob, v)
    m = prob.m
    if not np.any(v_shift):
        return _scale_result(prob, v, np.zeros(m), 1.0, du, "da_lp", t0, {"boundary": np.zeros(m) - du})
    c = np.zeros(m + 1)
    c[-1] = -1.0
    size = float(np.abs(v_shift).max())  # the LP sees only v's direction: a huge v must not overflow HiGHS
    res = linprog(c, A_eq=np.column_stack([prob.B, -v_shift / size]), b_eq=np.zeros(prob.k),
                  bounds=list(zip(lo, hi)) + [(0.0, None)], method="highs")
    if res.status != 0:
        u = prob.clip(-du)
        return AllocationResult.build(prob, v, u, method="da_lp", status=Status.NUMERICAL_ERROR,
                                      solve_time=time.perf_counter() - t0, info={"linprog": res.message})
    rho, u_star = float(res.x[-1]) / size, np.clip(res.x[:m], lo, hi)
    dual = res.eqlin.marginals  # y'v' vs the support of y (either sign): the LP's own separating direction
    out = _scale_result(prob, v, u_star, rho, du, "da_lp", t0, {"boundary": u_star - du},
                        certificate=np.vstack([dual, -dual]), lp=True)  # an LP already: the exact test may follow
    out.iterations = int(getattr(res, "nit", 0))
    return out


def nullspace_modification(u0, N, W, umin, umax, *, up=None, line_search: float | None = None):
    """The weighted nullspace step of (7.8)-(7.11) (and of the lock-up phase (7.14)-(7.15)).

    x = -(N'WN)^-1 N'W (u0 - up) minimises (u0 + N x - up)' W (u0 + N x - up) (7.8), (7.9) (the thesis
    has up = 0); u = u0 + alpha N x (7.10) with alpha the largest value in [0, 1] keeping u in the box
    (7.11). ``line_search=None`` computes alpha exactly by a ratio test (the feasible alphas form an
    interval, the box being convex); a factor rho in (0, 1) runs the thesis' line search instead:
    alpha = 1, rho, rho^2, ... until u is inside the box (alpha = 0 once it falls below 1e-3). A coarse
    rho makes alpha, and so u, move in steps of that factor from one call to the next.
    u0 must lie in the box. Returns (u, alpha, x); B u = B u0 for every B with B N = 0.
    """
    u0 = np.asarray(u0, dtype=float)
    N = np.asarray(N, dtype=float).reshape(u0.size, -1)
    W = np.asarray(W, dtype=float)
    lo, hi = np.asarray(umin, dtype=float), np.asarray(umax, dtype=float)
    if line_search is not None and not 0.0 < line_search < 1.0:
        raise InvalidValueError(f"line_search: expected None or a factor in (0, 1), got {line_search!r}")
    offset = u0 if up is None else u0 - np.asarray(up, dtype=float)
    x = -np.linalg.solve(N.T @ W @ N, N.T @ W @ offset)
    d = N @ x
    if line_search is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            up_room = np.where(d > 0, (hi - u0) / d, np.inf)
            lo_room = np.where(d < 0, (lo - u0) / d, np.inf)
        alpha = float(np.clip(min(1.0, up_room.min(initial=np.inf), lo_room.min(initial=np.inf)), 0.0, 1.0))
    else:
        slack = 1e-12 * np.maximum(1.0, np.abs(hi - lo))
        alpha = 1.0
        for _ in range(math.ceil(math.log(_SMALLEST_ALPHA) / math.log(line_search)) + 1):
            u = u0 + alpha * d
            if np.all(u >= lo - slack) and np.all(u <= hi + slack):
                break
            alpha *= line_search
        else:
            alpha = 0.0
    return np.clip(u0 + alpha * d, lo, hi), alpha, x


def da_nullspace(prob: AllocationProblem, v, *, W=None, base: str = "geometric",
                 line_search: float | None = None) -> AllocationResult:
    """DA with weighted nullspace modification (7.8)-(7.11).

    u_DA from direct allocation (``base`` "geometric" or "lp"); N an orthonormal basis of Nr(B); the
    step of :func:`nullspace_modification` (x minimising (7.8) about the preferred u ``prob.up``; the
    thesis has up = 0), alpha exact by a ratio test or, with ``line_search`` = rho in (0, 1), by the
    thesis' line search. B u = B u_DA.
    """
    v = _start(prob, v, "da_nullspace")
    _check_full_rank(prob.B, "da_nullspace")
    if base not in ("geometric", "lp"):
        raise InvalidValueError(f"base: expected 'geometric' or 'lp', got {base!r}")
    Wm = _weight(prob, W)
    _inverse_sqrt(Wm)  # validates W (positive definite)
    t_start = time.perf_counter()
    da = direct_allocation(prob, v) if base == "geometric" else direct_allocation_lp(prob, v)
    u, alpha, x = nullspace_modification(da.u, null_space(prob.B), Wm, prob.umin, prob.umax, up=prob.up,
                                         line_search=line_search)
    return AllocationResult.build(prob, v, u, method="da_nullspace", status=da.status,
                                  solve_time=time.perf_counter() - t_start, certificate=da.info.get("certificate"),
                                  lp=base == "lp" and da.status is Status.INFEASIBLE,  # B u = B u_DA: DA's verdict
                                  info={"alpha": alpha, "x": x, "u_da": da.u, "scale": da.info.get("scale")})
