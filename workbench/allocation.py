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
from dataclasses import dataclass, field

import numpy as np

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
        """:func:`saturation_flags` of u on this box. The thresholds umin + tol s, umax - tol s are kept
        for the umin and umax arrays they were computed from (by identity: a new box, as
        :meth:`with_data` makes, recomputes them): 1.6 us instead of 8.3 at m = 10, for the result of
        every allocation of a closed loop."""
        cached = getattr(self, "_saturation_limits", None)
        if cached is None or cached[0] is not self.umin or cached[1] is not self.umax:
            cached = self._saturation_limits = (self.umin, self.umax,
                                                *_saturation_limits(self.umin, self.umax, SATURATION_TOL))
        return _flags(u, cached[2], cached[3])

    def reach(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the range of each row of B u over the box, lo_i <= (B u)_i <= hi_i. Every v of the
        AMS (1.34) lies in it, so a v outside it is certainly unattainable."""
        return self._reach()[:2]

    def _reach(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(lo, hi, max |lo|, |hi|), kept like the saturation thresholds (by the identity of B, umin, umax)."""
        cached = getattr(self, "_reach_cache", None)
        if cached is None or cached[0] is not self.B or cached[1] is not self.umin or cached[2] is not self.umax:
            at_min, at_max = self.B * self.umin, self.B * self.umax
            lo, hi = np.minimum(at_min, at_max).sum(axis=1), np.maximum(at_min, at_max).sum(axis=1)
            cached = self._reach_cache = (self.B, self.umin, self.umax,
                                          lo, hi, float(max(np.abs(lo).max(), np.abs(hi).max())))
        return cached[3:]

    def checked_status(self, v: np.ndarray, unallocated: np.ndarray, status: Status) -> Status:
        """The method's claimed status, checked against the residual (overflow-safe: max norms only).

        With scale = max(||v||_inf, max_i max(|lo_i|, |hi_i|)) (v and the size of the attainable set,
        :meth:`reach`):

        - "solved" stands when ||B u - v||_inf <= SOLVED_RTOL * scale;
        - otherwise, a v outside the range of :meth:`reach` (by more than REACH_RTOL * scale) is certainly
          unattainable: "solved" or "max_iter" becomes "infeasible" (u is the method's compromise in the box);
        - a "solved" that fails both becomes "numerical_error".
        """
        if status is not Status.SOLVED and status is not Status.MAX_ITER:
            return status
        v_scale = float(np.abs(v).max())
        if status is Status.SOLVED and float(np.abs(unallocated).max()) <= SOLVED_RTOL * v_scale:
            return status  # passes with the smaller scale, so with the full one: no reach needed (a new B every step)
        lo, hi, reach_scale = self._reach()
        scale = max(v_scale, reach_scale)
        if status is Status.SOLVED and float(np.abs(unallocated).max()) <= SOLVED_RTOL * scale:
            return status
        margin = REACH_RTOL * scale
        if (v < lo - margin).any() or (v > hi + margin).any():
            return Status.INFEASIBLE
        return Status.NUMERICAL_ERROR if status is Status.SOLVED else status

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
#: (:meth:`AllocationProblem.checked_status`): a net under every method's own, tighter test. Loose
#: enough for the finite-gamma miss of (6.1) at QCAT's gamma = 1e6 (about 1e-4 of the scale on the
#: hover's B), tight enough to catch a small gamma's (1.5e-2 with gamma = 1 on (6.64)).
SOLVED_RTOL = 1e-3

#: Rounding margin of the row-range test of :meth:`AllocationProblem.reach`, relative to the same scale.
REACH_RTOL = 1e-9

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
    u : (m,) actuator command, always inside [umin, umax].
    status : Status ("solved", "infeasible" when v was unattainable and a compromise is returned,
        "max_iter", "numerical_error").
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
              solve_time: float = 0.0, info: dict | None = None, B=None) -> AllocationResult:
        """Assemble a result; ``B`` overrides ``prob.B`` for the achieved moment (e.g. a true plant).

        The claimed status is checked (:meth:`AllocationProblem.checked_status`). A non-finite u is a
        "numerical_error", replaced by the preferred u clipped into the box. A changed claim keeps the
        method's own in ``info["method_status"]``. With ``B`` given, the residual check is skipped: the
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
            status = prob.checked_status(v, unallocated, claimed)
        else:
            status = claimed
        if status is not claimed:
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
    """min over the box of ||B u - v||_inf, by an LP (HiGHS): 0 exactly when v is in the AMS (1.34)."""
    from scipy.optimize import linprog

    prob = _box_problem(prob_or_B, umin, umax)
    v = prob.check_v(v)
    k, m = prob.k, prob.m
    # variables [u, s]: min s  s.t.  B u - v <= s 1,  v - B u <= s 1
    c = np.zeros(m + 1)
    c[-1] = 1.0
    ones = np.ones((k, 1))
    A_ub = np.block([[prob.B, -ones], [-prob.B, -ones]])
    b_ub = np.concatenate([v, -v])
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=list(zip(prob.umin, prob.umax)) + [(0.0, None)], method="highs")
    if res.status != 0:
        raise RuntimeError(f"attainability_gap: the LP failed ({res.message})")
    return float(res.x[-1])


def attainable(prob_or_B, v, umin=None, umax=None, tol: float = 1e-9) -> bool:
    """v in the AMS Phi = {B u : umin <= u <= umax} (1.34), within ``tol * max(1, ||v||_inf)``.

    Accepts an AllocationProblem, or B with umin and umax.
    """
    gap = attainability_gap(prob_or_B, v, umin, umax)
    return gap <= tol * max(1.0, float(np.abs(np.asarray(v, dtype=float)).max(initial=0.0)))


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
