"""Control-allocation problem, result and metrics (thesis chapter 1.3, 2 and (6.1)-(6.3)).

The allocation task: given the input matrix B (k x m, rank k < m), actuator bounds
``umin <= u <= umax`` (the box Omega (1.31)) and a demanded virtual control v (k), find u with
B u = v, or the best compromise when v lies outside the attainable moment set (AMS) Phi (1.34).

QCAT conventions (wls_alloc): the weighted least-squares problem (6.1) is

    min_u ||Wu (u - up)||^2 + gamma ||Wv (B u - v)||^2   s.t.  umin <= u <= umax

with ``gamma`` on the virtual-control term, default ``gamma = 1e6`` (QCAT's default), ``Wu = Wv =
I`` and ``up = 0`` when not given.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from workbench import allocation_fastpath
from workbench.allocation_fastpath import CERTIFIED, UNDECIDED, WITHIN, residual_verdict
from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    NotConvexError,
)
from workbench.qp import QP, Status
from workbench.qp_fastpath import all_finite

__all__ = [
    "AllocationProblem",
    "AllocationResult",
    "allocation_error",
    "relative_error",
    "saturation_flags",
    "DEFAULT_GAMMA",
    "attainable",
    "attainability_gap",
    "direction_error",
]

#: QCAT's default weight of the virtual-control error in (6.1).
DEFAULT_GAMMA = 1e6

#: k -> an empty (0, k) array: no directions beyond r and v (one per size, not one per call).
_NO_DIRECTIONS: dict[int, np.ndarray] = {}


def _real(name: str, value) -> np.ndarray:
    """value as a float array; complex input is refused (NumPy would silently drop the imaginary part)."""
    arr = np.asarray(value)
    if arr.dtype.kind == "c":
        raise ArgumentTypeError(f"{name}: expected real entries, got a complex array")
    return arr if arr.dtype == np.float64 else arr.astype(float)


def _vector(name: str, value, size: int) -> np.ndarray:
    arr = _real(name, value)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise DimensionError(f"{name}: expected shape ({size},), got {arr.shape}")
    if not all_finite(arr):  # the QP interface's byte test: ~0.3 us instead of ~1 us (every v of a loop)
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    return arr


def _weight(name: str, value, size: int) -> np.ndarray:
    if value is None:
        return np.eye(size)
    W = _real(name, value)
    if W.ndim == 1:
        W = np.diag(W)
    if W.shape != (size, size):
        raise DimensionError(f"{name}: expected shape ({size}, {size}) (or a diagonal of length {size}), got {W.shape}")
    if not np.isfinite(W).all():
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")
    if np.linalg.matrix_rank(W) < size:
        raise NotConvexError(f"{name}: expected a full-rank weighting matrix")
    return W


@dataclass(eq=False)
class AllocationProblem:
    """One allocation problem (6.1): B (k x m), box [umin, umax], weights and preferred u.

    Parameters
    ----------
    B : (k, m) input (control effectiveness) matrix, k <= m.
    umin, umax : (m,) actuator bounds (scalars broadcast), umin <= umax.
    Wu : (m, m) full-rank actuator weighting (or its diagonal); W = Wu' Wu in (6.2a). Default I.
    Wv : (k, k) full-rank virtual-control weighting (or its diagonal). Default I.
    up : (m,) preferred actuator position. Default 0.
    gamma : weight of the virtual-control error in (6.1a). Default 1e6 (QCAT).
    certify_with_lp : when a method's u misses v and no cheap certificate decides, settle
        "infeasible" against "inexact" by the LP of :meth:`attainability_gap` (HiGHS, about a
        millisecond; see :meth:`checked_status`). Default False: closed loops pay only the cheap tests.

    Cheap checks run always; the rank of B is not checked here (methods that need full rank check
    it and name themselves in the error).
    """

    B: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    Wu: np.ndarray | None = None
    Wv: np.ndarray | None = None
    up: np.ndarray | None = None
    gamma: float | None = None
    certify_with_lp: bool = False
    W: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        B = _real("B", self.B)
        if B.ndim == 1:
            B = B.reshape(1, -1)
        if B.ndim != 2 or 0 in B.shape:
            raise DimensionError(f"B: expected a (k, m) matrix with k, m >= 1, got shape {B.shape}")
        if not np.isfinite(B).all():
            raise NonFiniteError("B: expected finite entries, found NaN or inf")
        k, m = B.shape
        if k > m:
            raise DimensionError(f"B: expected k <= m (an over-actuated system), got k = {k} > m = {m}")
        self.B = B
        self.umin = _vector("umin", self.umin, m)
        self.umax = _vector("umax", self.umax, m)
        bad = self.umin > self.umax
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise BoundsError(f"umin, umax: expected umin <= umax, but umin[{i}] = {self.umin[i]} "
                              f"> umax[{i}] = {self.umax[i]}")
        self.Wu = _weight("Wu", self.Wu, m)
        self.Wv = _weight("Wv", self.Wv, k)
        self.up = np.zeros(m) if self.up is None else _vector("up", self.up, m)
        self.gamma = DEFAULT_GAMMA if self.gamma is None else float(self.gamma)
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise InvalidValueError(f"gamma: expected a finite positive number, got {self.gamma}")
        self.W = self.Wu.T @ self.Wu
        self.certify_with_lp = bool(self.certify_with_lp)

    @property
    def k(self) -> int:
        return self.B.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def check_v(self, v) -> np.ndarray:
        """v as a float vector of length k, or a clear error."""
        return _vector("v", v, self.k)

    def saturation(self, u) -> np.ndarray:
        """:func:`saturation_flags` of u on this box, with the thresholds of :meth:`saturation_limits`."""
        return _flags(u, *self.saturation_limits())

    def saturation_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper): u at or below lower counts as at umin, at or above upper as at umax (tolerance
        SATURATION_TOL). Kept for the umin and umax arrays they were computed from (by identity: a new
        box, as :meth:`with_data` makes, recomputes them): 1.6 us instead of 8.3 at m = 10 for the
        saturation flags of every allocation of a closed loop."""
        cached = getattr(self, "_saturation_limits", None)
        if cached is None or cached[0] is not self.umin or cached[1] is not self.umax:
            cached = self._saturation_limits = (self.umin, self.umax,
                                                *_saturation_limits(self.umin, self.umax, SATURATION_TOL))
        return cached[2], cached[3]

    def reach(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the range of each row of B u over the box, lo_i <= (B u)_i <= hi_i. Every v of the
        AMS (1.34) lies in it, so a v outside it is certainly unattainable."""
        return self._reach()[:2]

    def _reach(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(lo, hi, max |lo|, |hi|, |B| max(|umin|, |umax|)), kept like the saturation thresholds (by the
        identity of B, umin, umax). The last is the magnitude of the terms summed in B u, for the rounding
        margins of the certificates."""
        cached = getattr(self, "_reach_cache", None)
        if cached is None or cached[0] is not self.B or cached[1] is not self.umin or cached[2] is not self.umax:
            at_min, at_max = self.B * self.umin, self.B * self.umax
            lo, hi = np.minimum(at_min, at_max).sum(axis=1), np.maximum(at_min, at_max).sum(axis=1)
            magnitude = np.maximum(np.abs(at_min), np.abs(at_max)).sum(axis=1)
            cached = self._reach_cache = (self.B, self.umin, self.umax, lo, hi,
                                          float(max(np.abs(lo).max(), np.abs(hi).max())), magnitude)
        return cached[3:]

    def status_scale(self, v) -> float:
        """max(||v||_inf, max_i max(|lo_i|, |hi_i|)) (:meth:`reach`): the size of v and of the attainable
        set, the scale of the "solved" tolerance."""
        return max(float(np.abs(np.asarray(v, dtype=float)).max()), self._reach()[2])

    def separates(self, c, v) -> bool:
        """True when the direction c (k) proves v outside the AMS: c'v > h(c) = max over the box of
        c'B u (the support function, in closed form sum_j max(w_j umin_j, w_j umax_j), w = B'c), by more
        than the rounding of both sides (:data:`CERTIFICATE_RTOL`). Overflow-safe (c is normalised)."""
        c = np.asarray(c, dtype=float)
        size = float(np.abs(c).max()) if c.size else 0.0
        if not (size > 0.0 and math.isfinite(size)):
            return False
        c = c / size
        magnitude = self._reach()[3]
        with np.errstate(over="ignore", invalid="ignore"):
            w = c @ self.B
            gap = float(c @ v) - float(np.maximum(w * self.umin, w * self.umax).sum())
            margin = CERTIFICATE_RTOL * float(np.abs(c) @ (magnitude + np.abs(v)))
        return math.isfinite(gap) and gap > margin

    def _outside_rows(self, v) -> bool:
        """The row-range test of :meth:`reach`: some v_i beyond [lo_i, hi_i] by more than rounding."""
        lo, hi, _, magnitude = self._reach()
        margin = CERTIFICATE_RTOL * magnitude
        return bool((v < lo - margin).any() or (v > hi + margin).any())

    def _wv_square(self) -> np.ndarray | None:
        """Wv'Wv, or None when Wv = I (kept by the identity of Wv)."""
        cached = getattr(self, "_wv_square_cache", None)
        if cached is None or cached[0] is not self.Wv:
            Q = self.Wv.T @ self.Wv
            cached = self._wv_square_cache = (self.Wv, None if np.array_equal(Q, np.eye(self.k)) else Q)
        return cached[1]

    def certified_unattainable(self, v, unallocated, certificate=None, lp: bool | None = None) -> bool:
        """True when v is shown to lie outside the AMS (1.34), cheapest test first:

        1. the row-range test of :meth:`reach`;
        2. :meth:`separates` along the residual r = v - B u, along Wv'Wv r (when Wv != I), along v
           itself, and along each row of the method's ``certificate`` (e.g. direct allocation's facet
           normal, an LP's dual). The residual of a least-squares compromise (the minimiser of
           ||Wv (B u - v)|| over the box: SLS, EPA's gradient projection, WLS at large gamma) is
           the exact separating direction, by its optimality conditions;
        3. with ``lp`` (default :attr:`certify_with_lp`): the dual of the LP of :meth:`attainability_gap`.
        """
        if self._outside_rows(v):
            return True
        candidates = [unallocated]
        Q = self._wv_square()
        if Q is not None:
            candidates.append(Q @ unallocated)
        candidates.append(v)
        if certificate is not None:
            candidates.extend(np.atleast_2d(np.asarray(certificate, dtype=float)))
        if any(self.separates(c, v) for c in candidates):
            return True
        return bool(self.certify_with_lp if lp is None else lp) and self._lp_separates(v)

    def checked_status(self, v: np.ndarray, unallocated: np.ndarray, status: Status, certificate=None,
                       lp: bool | None = None) -> Status:
        """The status of an allocation, decided from its residual r = v - B u (max norms, overflow-safe)
        and the method's claim. With scale = :meth:`status_scale` (v and the size of the attainable set):

        - "solved" when ||r||_inf <= SOLVED_RTOL * scale, whatever the method claimed (a claimed
          "infeasible" or "inexact" with such a residual is a solution); "max_iter" and
          "numerical_error" claims are kept;
        - otherwise "infeasible" when :meth:`certified_unattainable` shows v outside the AMS (u is the
          method's compromise, inside the box), for every claim but "numerical_error";
        - otherwise: a claimed "solved" (a method exact by construction) becomes "numerical_error";
          "max_iter" stays; a claimed "infeasible" or "inexact" becomes "inexact" (u misses v, and v
          was not shown to be unattainable).

        ``certificate``: the method's own separating directions (rows), verified here, never trusted;
        ``lp``: use the LP when the cheap tests fail (default :attr:`certify_with_lp`).
        """
        if status is Status.NUMERICAL_ERROR:
            return status
        # the plain rules of status_scale and certified_unattainable (without the LP), in one compiled pass
        verdict = residual_verdict(self.B, self.umin, self.umax, v, unallocated,
                                   self._extra_directions(unallocated, certificate), SOLVED_RTOL, CERTIFICATE_RTOL)
        if verdict == UNDECIDED and (self.certify_with_lp if lp is None else lp):
            verdict = CERTIFIED if self._lp_separates(v) else UNDECIDED
        return verdict_status(verdict, status)

    def _extra_directions(self, unallocated, certificate) -> np.ndarray:
        """The separating directions tried after r and v: Wv'Wv r (when Wv != I) and the method's own."""
        rows = []
        Q = self._wv_square()
        if Q is not None:
            rows.append(Q @ unallocated)
        if certificate is not None:
            rows.extend(np.atleast_2d(np.asarray(certificate, dtype=float)))
        if not rows:
            empty = _NO_DIRECTIONS.get(self.k)
            if empty is None:
                empty = _NO_DIRECTIONS[self.k] = np.zeros((0, self.k))
            return empty
        return np.ascontiguousarray(rows, dtype=float)

    def _lp_separates(self, v) -> bool:
        """The LP's dual direction separates v from the AMS (False when the LP fails)."""
        try:
            return self.separates(self._gap_lp(v)[1], v)
        except RuntimeError:
            return False

    def _gap_lp(self, v) -> tuple[float, np.ndarray, np.ndarray]:
        """(gap, c, u) of the LP min s s.t. -s <= (B u - v)_i <= s, u in the box (HiGHS), solved on the
        data divided by its scale: gap = min ||B u - v||_inf (scaled back), c its dual (||c||_1 = 1, the
        separating direction when gap > 0), u its point."""
        from scipy.optimize import linprog

        v = self.check_v(v)
        k, m = self.k, self.m
        scale = self.status_scale(v)
        if not scale > 0.0:
            return 0.0, np.zeros(k), self.clip(np.zeros(m))
        B, target = self.B / scale, v / scale
        cost = np.zeros(m + 1)
        cost[-1] = 1.0
        ones = np.ones((k, 1))
        res = linprog(cost, A_ub=np.block([[B, -ones], [-B, -ones]]), b_ub=np.concatenate([target, -target]),
                      bounds=list(zip(self.umin, self.umax)) + [(0.0, None)], method="highs")
        if res.status != 0:
            raise RuntimeError(f"attainability: the LP failed ({res.message})")
        y = res.ineqlin.marginals
        return float(res.x[-1]) * scale, y[:k] - y[k:], self.clip(res.x[:m])

    def attainability_gap(self, v) -> float:
        """min over the box of ||B u - v||_inf, by an LP (HiGHS, on the data divided by
        :meth:`status_scale`): 0 when v is in the AMS (1.34), up to HiGHS' tolerance (about 1e-7 of the scale)."""
        return self._gap_lp(v)[0]

    def attainable(self, v, tol: float = 1e-9) -> bool:
        """Whether some u in the box has ||B u - v||_inf <= tol * :meth:`status_scale` (v in the AMS (1.34)
        for tol -> 0). Decided by the LP of :meth:`attainability_gap` and then checked exactly: True when
        its point u meets the tolerance, False when its dual direction :meth:`separates` v from the AMS by
        more than that; only in the band HiGHS cannot resolve (within its tolerance of the boundary) does
        its gap decide alone."""
        v = self.check_v(v)
        gap, c, u = self._gap_lp(v)
        limit = tol * self.status_scale(v)
        if float(np.abs(self.B @ u - v).max()) <= limit:
            return True
        size = float(np.abs(c).sum())
        if size > 0 and self.separates(c, v):
            w = (c / size) @ self.B
            separation = float((c / size) @ v) - float(np.maximum(w * self.umin, w * self.umax).sum())
            if separation > limit:  # c'v - h(c) <= ||c||_1 ||B u - v||_inf for every u in the box
                return False
        return gap <= limit

    def check_B(self, B) -> np.ndarray:
        """B as a float matrix of this problem's shape with finite entries, or a clear error: the check of
        a new B in :meth:`with_data`, for stateful allocators that keep their own problem and replace
        only its B when only B changes."""
        B = _real("B", B)
        if B.shape != self.B.shape:
            raise DimensionError(f"B: expected shape {self.B.shape}, got {B.shape}")
        if not all_finite(B):
            raise NonFiniteError("B: expected finite entries, found NaN or inf")
        return B

    def with_data(self, B=None, umin=None, umax=None) -> AllocationProblem:
        """The same weights with a new B and/or bounds (same shapes), for allocators whose plant
        changes between calls. Checks only what changed (shapes, finiteness, bound order): the
        weights were validated once, and re-checking their rank on every call of a 1 kHz loop would
        cost more than the allocation itself."""
        new = copy.copy(self)
        if B is not None:
            new.B = self.check_B(B)
        if umin is not None:
            new.umin = _vector("umin", umin, self.m)
        if umax is not None:
            new.umax = _vector("umax", umax, self.m)
        if umin is not None or umax is not None:
            bad = new.umin > new.umax
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise BoundsError(f"umin, umax: expected umin <= umax, but umin[{i}] = {new.umin[i]} "
                                  f"> umax[{i}] = {new.umax[i]}")
        return new

    def to_qp(self, v, form: str = "wls") -> QP:
        """The QP of (6.1) (``form="wls"``) or of (6.2) (``form="equality"``).

        With the objective 1/2 x'Hx + g'x:
        (6.1): H = 2 (W + gamma B'Wv'Wv B), g = -2 (W up + gamma B'Wv'Wv v), box bounds;
        (6.2): H = 2 W, g = -2 W up (= c_u), A_eq = B, b_eq = v, box bounds.
        The constant terms are dropped, so objectives differ from (6.1a) by a constant.
        """
        v = self.check_v(v)
        if form == "wls":
            BtV = self.B.T @ (self.Wv.T @ self.Wv)
            H = 2.0 * (self.W + self.gamma * BtV @ self.B)
            g = -2.0 * (self.W @ self.up + self.gamma * BtV @ v)
            return QP(0.5 * (H + H.T), g, lb=self.umin, ub=self.umax, check_convexity=False)
        if form == "equality":
            return QP(2.0 * self.W, -2.0 * self.W @ self.up, A_eq=self.B, b_eq=v, lb=self.umin, ub=self.umax,
                      check_convexity=False)
        raise InvalidValueError(f"form: expected 'wls' (6.1) or 'equality' (6.2), got {form!r}")

    def cost(self, u) -> float:
        """f_u(u) of (6.2a) without the constant: u'Wu - 2 up'W u."""
        u = np.asarray(u, dtype=float)
        return float(u @ self.W @ u - 2.0 * self.up @ self.W @ u)

    def virtual_error(self, u, v) -> float:
        """d(u, v) = ||Wv (B u - v)||^2, (6.3)."""
        r = self.Wv @ (self.B @ np.asarray(u, dtype=float) - np.asarray(v, dtype=float))
        return float(r @ r)

    def box_violation(self, u) -> float:
        """Largest violation of umin <= u <= umax (0 inside the box)."""
        u = np.asarray(u, dtype=float)
        return float(max(0.0, (self.umin - u).max(), (u - self.umax).max()))

    def clip(self, u) -> np.ndarray:
        return np.clip(u, self.umin, self.umax)


#: "solved" means ||B u - v||_inf <= SOLVED_RTOL times the scale of v and of the attainable set
#: (:meth:`AllocationProblem.checked_status`), the QP interface's 1e-6 contract. The exact methods
#: (EPA, the redistributed pseudoinverses, SLS, DA) reach far below it on ill-conditioned weights
#: and nearly rank-deficient B; the finite-gamma miss of (6.1) (about 1e-4 of the scale at QCAT's
#: gamma = 1e6 on the hover's B) does not, and is reported "inexact".
SOLVED_RTOL = 1e-6

def verdict_status(verdict: int, claim: Status) -> Status:
    """The status of an allocation from the verdict of its residual (WITHIN, CERTIFIED or UNDECIDED of
    :func:`workbench.allocation_fastpath.residual_verdict`, after the LP if one was asked for) and the
    method's claim: the rules listed in :meth:`AllocationProblem.checked_status` ("numerical_error" is
    kept whatever the verdict)."""
    if claim is Status.NUMERICAL_ERROR:
        return claim
    keeps_claim = claim is Status.MAX_ITER
    if verdict == WITHIN:
        return claim if keeps_claim else Status.SOLVED
    if verdict == CERTIFIED:
        return Status.INFEASIBLE
    if claim is Status.SOLVED:
        return Status.NUMERICAL_ERROR
    return claim if keeps_claim else Status.INEXACT


#: Rounding margin of the certificates (row ranges, separating directions): relative to the magnitude
#: of the terms summed, |c|'(|B| max(|umin|, |umax|) + |v|); a few hundred times the rounding of a sum.
CERTIFICATE_RTOL = 1e-12

#: Relative tolerance of "at a bound" in saturation flags.
SATURATION_TOL = 1e-9


def _saturation_limits(umin, umax, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper): u at or below lower counts as at umin, at or above upper as at umax."""
    scale = tol * np.maximum(1.0, np.maximum(np.abs(umin), np.abs(umax)))
    return umin + scale, umax - scale


def _flags(u, lower, upper) -> np.ndarray:
    return (u >= upper).astype(np.int64) - (u <= lower)


def saturation_flags(u, umin, umax, tol: float = SATURATION_TOL) -> np.ndarray:
    """Per actuator: -1 at the lower bound, +1 at the upper bound, 0 inside (within tol max(1, |bound|))."""
    return _flags(np.asarray(u, dtype=float), *_saturation_limits(umin, umax, tol))


def allocation_error(B, u, v) -> float:
    """||v - B u||_2."""
    return float(np.linalg.norm(np.asarray(v, dtype=float) - np.asarray(B) @ np.asarray(u, dtype=float)))


def relative_error(B, u, v) -> float:
    """||v - B u|| / ||v|| (0 when v = 0 and B u = 0)."""
    nv = float(np.linalg.norm(v))
    err = allocation_error(B, u, v)
    return err / nv if nv > 0 else err


@dataclass
class AllocationResult:
    """Outcome of one allocation.

    Attributes
    ----------
    u : (m,) actuator command, always finite and inside [umin, umax].
    status : Status, decided by :meth:`AllocationProblem.checked_status`: "solved" (||B u - v||_inf
        within SOLVED_RTOL of the scale), "infeasible" (v shown to be unattainable; u is the method's
        compromise), "inexact" (u misses v, unattainability not shown), "max_iter", "numerical_error".
    iterations : method's own iteration count (0 for closed forms).
    solve_time : seconds (perf_counter around the method's numerical work).
    achieved : B u.   unallocated : v - B u.   saturation : -1/0/+1 per actuator.
    method : name.    info : method-specific extras.
    """

    u: np.ndarray
    status: Status
    iterations: int
    solve_time: float
    achieved: np.ndarray
    unallocated: np.ndarray
    saturation: np.ndarray
    method: str = ""
    info: dict = field(default_factory=dict)

    @classmethod
    def build(cls, prob: AllocationProblem, v, u, *, method: str, status=Status.SOLVED, iterations: int = 0,
              solve_time: float = 0.0, info: dict | None = None, B=None, certificate=None,
              lp: bool | None = None) -> AllocationResult:
        """Assemble a result; ``B`` overrides ``prob.B`` for the achieved moment (e.g. a true plant).

        The claimed status is checked (:meth:`AllocationProblem.checked_status`, with the method's
        separating directions ``certificate`` and the ``lp`` request). A non-finite u is a
        "numerical_error", replaced by the preferred u clipped into the box. A changed claim keeps the
        method's own in ``info["method_status"]`` (unless it was "inexact", the claim of a method that cannot
        tell). With ``B`` given, the residual check is skipped: the
        residual then measures the plant's mismatch, not the method.
        """
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        achieved = (prob.B if B is None else B) @ u
        unallocated = v - achieved
        claimed = status if type(status) is Status else Status(status)
        info = info or {}
        if not all_finite(u):  # a failed method: still a command inside the box, the clipped preferred one
            u = prob.clip(prob.up)
            achieved = (prob.B if B is None else B) @ u
            unallocated = v - achieved
            status = Status.NUMERICAL_ERROR
        elif B is None:
            status = prob.checked_status(v, unallocated, claimed, certificate, lp)
        else:
            status = claimed
        if status is not claimed and claimed is not Status.INEXACT:  # "inexact" claims nothing to keep
            info = {**info, "method_status": claimed.value}
        return cls(u=u, status=status, iterations=int(iterations), solve_time=float(solve_time), achieved=achieved,
                   unallocated=unallocated, saturation=prob.saturation(u), method=method, info=info)

    @property
    def allocation_error(self) -> float:
        return float(np.linalg.norm(self.unallocated))


# --- attainability (AMS membership) and direction metrics ------------------------------------------------


def _box_problem(prob_or_B, umin, umax) -> AllocationProblem:
    if isinstance(prob_or_B, AllocationProblem):
        if umin is not None or umax is not None:
            raise ArgumentTypeError("umin, umax: give them only with a matrix B, not with an AllocationProblem")
        return prob_or_B
    if umin is None or umax is None:
        raise ArgumentTypeError("attainable: with a matrix B, umin and umax are required")
    return AllocationProblem(prob_or_B, umin, umax)


def attainability_gap(prob_or_B, v, umin=None, umax=None) -> float:
    """:meth:`AllocationProblem.attainability_gap` of an AllocationProblem, or of B with umin and umax."""
    return _box_problem(prob_or_B, umin, umax).attainability_gap(v)


def attainable(prob_or_B, v, umin=None, umax=None, tol: float = 1e-9) -> bool:
    """:meth:`AllocationProblem.attainable` (v in the AMS Phi = {B u : umin <= u <= umax} (1.34), within
    ``tol`` of the scale) of an AllocationProblem, or of B with umin and umax."""
    return _box_problem(prob_or_B, umin, umax).attainable(v, tol)


def direction_error(B, u, v) -> float:
    """Angle (radians) between the achieved B u and the demand v; 0 when B u is parallel to v (2.24).

    Defined as 0 when v = 0 and B u = 0, and pi/2 when exactly one of them vanishes.
    """
    a = np.asarray(B) @ np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    na, nv = float(np.linalg.norm(a)), float(np.linalg.norm(v))
    if na == 0.0 or nv == 0.0:
        return 0.0 if na == nv else float(np.pi / 2)
    cos = float(np.clip(a @ v / (na * nv), -1.0, 1.0))
    # arccos loses accuracy near 0; use the sine part for a stable small angle
    sin = float(np.linalg.norm(a / na - cos * v / nv))
    return float(np.arctan2(sin, cos))


allocation_fastpath.bind(AllocationResult, verdict_status, list(Status), SOLVED_RTOL, CERTIFICATE_RTOL)
