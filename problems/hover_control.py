"""Attitude control of the 3-DOF hover with control allocation in the loop (thesis section 8.3).

The chain of one 1 kHz step, as the thesis builds it:

1. Measurement (8.3.6): the encoders quantise the angles (:func:`quantize`); the rates come from the
   derivative filter D(z) = 0.05 (z - 1) / ((z - 0.95) Ts z) on the quantised angles
   (:class:`DerivativeFilter`). :class:`EncoderMeasurement` does both.
2. High-level control (8.32)-(8.36): a Super-Twisting sliding-mode law per axis gives the virtual
   controls v (angular accelerations, rad/s^2) of the control-oriented model (8.28), with the drift
   a2(x) (8.26) of the small-angle-drift model (8.27) (:class:`SuperTwistingController`).
3. Input mapping, v -> motor voltages, by one of the thesis' schemes (:data:`MAPPINGS`):

   * ``"offset"`` (8.37)-(8.41): WPINV-based and optimisation methods allocate the deflections
     u^ from u0^2 on the shifted box [-u0^2, umax^2 - u0^2]; U_i = sqrt(u^_i + u0^2) (8.38);
   * ``"nullspace"`` (8.43)-(8.46): DA allocates u^ on the original box [0, umax^2] (8.30); the thrust
     is then corrected along the nullspace of B (x of (8.44), set to 0 when it would leave the box,
     (8.46));
   * ``"symmetric_nullspace"``: as "nullspace", with the allocator on the symmetric box of the
     transformation (8.47)-(8.49) (NINV);
   * ``"traditional"`` (8.50): no allocator; the constant small-angle matrix B_u,2 stacked with the
     thrust row, inverted once, the result cut off at the bounds.

   The allocator is an argument (any ``alloc(v, B=None, umin=None, umax=None) -> AllocationResult``,
   e.g. ``solvers.make_allocator``); it gets B_u(x^) of the control model at the measured state every
   step, so this module never imports an allocation method.
4. Voltage limits (8.30): 0 <= U_i <= 4 V, always; a non-finite allocator result is replaced by the
   thrust-only command (u^ = 0) and counted, so no step ever sends NaN.

Choices where the thesis leaves room (documented here, tested in tests/test_hover_control.py):

* Super-Twisting tuning (the thesis does not print it), the same for every allocation method:
  c = (3, 3, 3) 1/s, lambda = (0.6, 0.6, 0.8) (rad/s)^(1/2)/s, alpha = (0.4, 0.4, 0.4) rad/s^3 for
  (phi, theta, psi). c sets the sliding-surface time constant (1/3 s). The measured rates are the
  limiting factor: D(z) on 8192-count encoders gives rate ripple of ~0.01-0.04 rad/s, which the
  term lambda |s|^(1/2) turns into chattering of v (a step-to-step spread of ~0.06 rad/s^2 for roll
  and pitch with these gains, 0.1 for yaw). A grid over c in {2, 4}, lambda in {0.3, 0.6, 1.0},
  alpha in {0.1, 0.3, 0.6} (WLS, 5/5/10 deg sine, period 10 s) showed tracking error falling and
  chattering and saturation rising with lambda; lambda = 0.6 is the compromise (summed e_abs
  0.2 deg, 18 % saturated steps there). Yaw gets a larger lambda because its actuation is the
  weakest (k_psi/J_z ~ 0.03 rad/s^2/V^2) and its friction largest. alpha, the rate of the lumped
  disturbance the integral state w follows (mismatch between the small-angle control model and
  the full plant), took the best error of the grid at no cost in chattering.
* The integral state w of (8.33b) is integrated by forward Euler at Ts.
* Encoders: 8192 counts per revolution on all three axes (Quanser's 3-DOF hover; the thesis names
  no resolution), i.e. a quantisation step of 2 pi / 8192 rad = 0.044 deg.
* D(z) is started at rest on the first measurement (zero rate, no start-up transient).
* The thrust offset u0 is the design voltage of the run (default 2 V, the middle of the voltage range;
  the thesis states no F for 8.3); total thrust F = 4 k_f u0^2 (8.31), so k_f never enters.
* Traditional allocation uses B_u,2 of the small-angle model (Table 8.5, small-angle column), as
  (8.50) prints it, not B_u(x); that is what makes it differ from WPINV.
* The allocation error of a step is measured on the applied voltages: B_u(x^) U^2 against v (with the
  rotor effectiveness the allocation was told of, :meth:`HoverCAController.set_actuator_health`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from problems.hover import NULLSPACE, VOLTAGE_BOUNDS, Hover
from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    UnknownNameError,
)

__all__ = [
    "MAPPINGS",
    "ENCODER_COUNTS",
    "SuperTwistingGains",
    "DEFAULT_GAINS",
    "quantize",
    "DerivativeFilter",
    "EncoderMeasurement",
    "SuperTwistingController",
    "allocation_bounds",
    "nullspace_correction",
    "HoverCAController",
    "ControlStep",
    "LoopLog",
    "closed_loop",
]

MAPPINGS = ("offset", "nullspace", "symmetric_nullspace", "traditional")

#: Encoder counts per revolution (our choice, see the module docstring).
ENCODER_COUNTS = 8192

_UMAX2 = VOLTAGE_BOUNDS[1] ** 2  # 16 V^2: the squared-voltage limit of (8.30)


@dataclass(frozen=True)
class SuperTwistingGains:
    """Design parameters c, lambda, alpha of (8.32)-(8.36), one per axis (phi, theta, psi)."""

    c: tuple[float, float, float] = (3.0, 3.0, 3.0)
    lam: tuple[float, float, float] = (0.6, 0.6, 0.8)
    alpha: tuple[float, float, float] = (0.4, 0.4, 0.4)

    def __post_init__(self) -> None:
        for name in ("c", "lam", "alpha"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all() or (value <= 0).any():
                raise InvalidValueError(f"{name}: expected three finite positive numbers (phi, theta, psi), "
                                 f"got {getattr(self, name)!r}")


#: The tuning used for every allocation method (module docstring).
DEFAULT_GAINS = SuperTwistingGains()


def quantize(angles, step: float) -> np.ndarray:
    """Encoder quantisation: the nearest multiple of ``step`` (rad)."""
    return step * np.round(np.asarray(angles, dtype=float) / step)


class DerivativeFilter:
    """D(z) = (1 - p)(z - 1) / ((z - p) Ts z) of section 8.3.6 (p = 0.95), one channel per entry.

    A first-order low pass followed by the difference quotient; as a difference equation
    y[k] = p y[k-1] + (1 - p)/Ts (x[k-1] - x[k-2]). Unit gain for ramps, one sample of delay.
    """

    def __init__(self, n: int, Ts: float = 1e-3, pole: float = 0.95) -> None:
        if not (0.0 <= pole < 1.0):
            raise InvalidValueError(f"pole: expected 0 <= pole < 1, got {pole}")
        if not (np.isfinite(Ts) and Ts > 0):
            raise InvalidValueError(f"Ts: expected a positive sample time, got {Ts}")
        self.n, self.Ts, self.pole = int(n), float(Ts), float(pole)
        self._gain = (1.0 - self.pole) / self.Ts
        self.reset(np.zeros(self.n))

    def reset(self, x0) -> None:
        """At rest on the input x0: zero output, past inputs x0."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.n,):
            raise DimensionError(f"x0: expected shape ({self.n},), got {x0.shape}")
        self._y = np.zeros(self.n)
        self._x1, self._x2 = x0.copy(), x0.copy()

    def __call__(self, x) -> np.ndarray:
        self._y = self.pole * self._y + self._gain * (self._x1 - self._x2)
        self._x2 = self._x1
        self._x1 = np.array(x, dtype=float)
        return self._y.copy()


class EncoderMeasurement:
    """The measured state x^ = [quantised angles, D(z) of them] (section 8.3.6)."""

    def __init__(self, Ts: float = 1e-3, counts: int = ENCODER_COUNTS, pole: float = 0.95) -> None:
        if int(counts) != counts or counts < 1:
            raise InvalidValueError(f"counts: expected a positive integer, got {counts!r}")
        self.step = 2.0 * math.pi / int(counts)
        self.filter = DerivativeFilter(3, Ts, pole)

    def reset(self, x0) -> None:
        self.filter.reset(quantize(np.asarray(x0, dtype=float)[:3], self.step))

    def __call__(self, x) -> np.ndarray:
        angles = quantize(np.asarray(x, dtype=float)[:3], self.step)
        return np.concatenate([angles, self.filter(angles)])


class SuperTwistingController:
    """Super-Twisting attitude control (8.32)-(8.36) producing v (rad/s^2).

    Per axis i with e = r - x_i, s = de + c e (8.32):
    v = r'' + c r' - c x_rate - a2(x) + lambda |s|^(1/2) sign(s) - w, w' = -alpha sign(s) (8.33b),
    with a2 of (8.26) from ``control_model`` (default: the small-angle-drift hover (8.27)).
    """

    def __init__(self, gains: SuperTwistingGains = DEFAULT_GAINS, Ts: float = 1e-3,
                 control_model: Hover | None = None) -> None:
        self.gains = gains
        self.Ts = float(Ts)
        self.control_model = control_model or Hover(variant="small_angle_drift")
        self._c, self._lam, self._alpha = (np.asarray(getattr(gains, n), dtype=float) for n in ("c", "lam", "alpha"))
        self._drift = self.control_model.model.fast("drift")
        self._p = self.control_model.model.parameter_vector()
        self.w = np.zeros(3)

    def reset(self) -> None:
        self.w = np.zeros(3)

    def drift(self, x_hat) -> np.ndarray:
        """a2(x^) (8.26), the rows of the rates."""
        return self._drift(x_hat, self._p)[3:]

    def __call__(self, x_hat, r, dr, ddr) -> np.ndarray:
        rates = x_hat[3:]
        s = (dr - rates) + self._c * (r - x_hat[:3])
        sign = np.sign(s)
        v = ddr + self._c * dr - self._c * rates - self.drift(x_hat) + self._lam * np.sqrt(np.abs(s)) * sign - self.w
        self.w = self.w - self.Ts * self._alpha * sign
        return v


def allocation_bounds(mapping: str, u0: float) -> tuple[np.ndarray, np.ndarray]:
    """The box the allocator works on, in squared voltages (V^2), for a mapping of :data:`MAPPINGS`:
    "offset" [-u0^2, umax^2 - u0^2] (8.37); "nullspace" [0, umax^2] (8.30); "symmetric_nullspace"
    [-umax^2/2, umax^2/2] ((8.47)-(8.48) applied to (8.30)). "traditional" has no allocator."""
    u0 = _voltage("u0", u0)
    if mapping == "offset":
        return np.full(4, -u0 * u0), np.full(4, _UMAX2 - u0 * u0)
    if mapping == "nullspace":
        return np.zeros(4), np.full(4, _UMAX2)
    if mapping == "symmetric_nullspace":
        return np.full(4, -_UMAX2 / 2), np.full(4, _UMAX2 / 2)
    if mapping == "traditional":
        raise InvalidValueError("mapping 'traditional' (8.50) has no allocator and no allocation box")
    raise UnknownNameError(f"mapping: expected one of {MAPPINGS}, got {mapping!r}")


def _voltage(name: str, value) -> float:
    value = float(value)
    if not (VOLTAGE_BOUNDS[0] <= value <= VOLTAGE_BOUNDS[1]):
        raise BoundsError(f"{name}: expected a voltage in [{VOLTAGE_BOUNDS[0]}, {VOLTAGE_BOUNDS[1]}] V, got {value}")
    return value


def nullspace_correction(u_hat, n, thrust, effectiveness=None, lower: float = 0.0, upper: float = _UMAX2):
    """(8.43)-(8.46): u = u^ + n x with x = (F/k_f - eta'u^) / (eta'n) so that the (effective) thrust
    k_f eta'u equals F; x = 0 when u would leave [lower, upper] (8.46). ``thrust`` is F/k_f (V^2),
    ``effectiveness`` eta (default ones, the healthy rotors of (8.31)). Returns (u, x)."""
    u_hat = np.asarray(u_hat, dtype=float)
    eta = np.ones(u_hat.size) if effectiveness is None else effectiveness
    denominator = float(eta @ n)
    if abs(denominator) < 1e-12:
        return u_hat, 0.0
    x = (thrust - float(eta @ u_hat)) / denominator
    u = u_hat + n * x
    if (u < lower).any() or (u > upper).any():
        return u_hat, 0.0
    return u, x


@dataclass
class ControlStep:
    """What one controller step produced."""

    U: np.ndarray          # motor voltages (V), in [0, 4]
    v: np.ndarray          # demanded virtual controls (rad/s^2)
    achieved: np.ndarray   # B_u(x^) diag(eta) U^2: the applied voltages in the control model (eta as informed)
    saturated: bool        # a voltage at 0 or 4 V
    allocation_time: float  # seconds spent in the allocator call (the (8.50) product for TA)
    fallback: bool = False  # the allocator returned non-finite values; the thrust-only command was sent
    allocation_cpu_time: float = 0.0  # CPU seconds of this thread in the same call (no scheduler pauses)


class HoverCAController:
    """Measurement + Super-Twisting + input mapping + voltage limits: one 1 kHz step per call.

    Parameters
    ----------
    allocator : ``alloc(v, B=None, umin=None, umax=None) -> AllocationResult`` built on the box
        :func:`allocation_bounds` (mapping, u0); None for ``mapping="traditional"``.
    mapping : one of :data:`MAPPINGS` (module docstring).
    u0 : thrust voltage (V) of (8.37)-(8.38); F/k_f = 4 u0^2.
    gains, Ts : Super-Twisting tuning and sample time.
    measurement : ``False`` feeds the true state (for tests), default :class:`EncoderMeasurement`.
    """

    def __init__(self, allocator=None, *, mapping: str = "offset", u0: float = 2.0,
                 gains: SuperTwistingGains = DEFAULT_GAINS, Ts: float = 1e-3, measurement=None,
                 control_model: Hover | None = None) -> None:
        if mapping not in MAPPINGS:
            raise UnknownNameError(f"mapping: expected one of {MAPPINGS}, got {mapping!r}")
        if (allocator is None) != (mapping == "traditional"):
            raise ArgumentTypeError("allocator: required for every mapping except 'traditional', which has none")
        self.allocator, self.mapping = allocator, mapping
        self.u0 = _voltage("u0", u0)
        self.u0_squared = self.u0 * self.u0
        self.thrust = 4.0 * self.u0_squared  # F / k_f (8.31)
        self.sta = SuperTwistingController(gains, Ts, control_model)
        model = self.sta.control_model.model
        self._input_matrix = model.fast("input_matrix")
        self._p = model.parameter_vector()
        self.measurement = EncoderMeasurement(Ts) if measurement is None else measurement
        if mapping == "traditional":
            B2 = Hover(variant="small_angle").input_matrix(np.zeros(6))
            self._ta_inverse = np.linalg.inv(np.vstack([B2, np.ones((1, 4))]))   # (8.50) with k_f divided out
        else:
            self.umin, self.umax = allocation_bounds(mapping, self.u0)
            # Delta u of (8.48) for the original box [0, umax^2] of (8.30): u' = u + Delta u
            self._shift = np.full(4, -_UMAX2 / 2) if mapping == "symmetric_nullspace" else None
            self._healthy_box = (self.umin, self.umax)
        self._last_box = None
        self.set_actuator_health(None)

    # --- faults ---------------------------------------------------------------------------------
    def set_actuator_health(self, effectiveness=None, informed: str = "scale") -> None:
        """Tell the allocation about rotor effectiveness eta (4,), 1 = healthy, 0 = failed.

        ``informed="scale"``: the allocator sees B_u(x) diag(eta) (and the offset u0^2, no longer in
        the nullspace, is allocated for); ``"bounds"``: rotors with eta = 0 get collapsed bounds
        (u = 0 V), the others keep their columns. None: healthy (the default).
        """
        self._fault_box = None
        if effectiveness is None:
            self._eta, self._failed = None, None
            return
        eta = np.asarray(effectiveness, dtype=float)
        if eta.shape != (4,) or not np.isfinite(eta).all() or (eta < 0).any() or (eta > 1).any():
            raise InvalidValueError(f"effectiveness: expected four values in [0, 1], got {effectiveness!r}")
        if informed not in ("scale", "bounds"):
            raise InvalidValueError(f"informed: expected 'scale' or 'bounds', got {informed!r}")
        if self.mapping == "traditional":
            raise InvalidValueError("effectiveness: traditional allocation (8.50) has a fixed matrix and "
                                    "cannot be informed")
        failed = eta == 0
        if informed == "bounds":
            self._eta = None
            self._failed = failed if failed.any() else None
        else:
            self._eta, self._failed = eta, None

    def _box(self):
        """The allocator's bounds this step (collapsed at the lower bound for failed rotors)."""
        if self._failed is None:
            return self._healthy_box
        if self._fault_box is None:
            self._fault_box = (self.umin, np.where(self._failed, self.umin, self.umax))  # lower bound: U = 0 V
        return self._fault_box

    # --- one step -------------------------------------------------------------------------------
    def reset(self, x0) -> None:
        self.sta.reset()
        self._last_box = None
        if self.measurement is not False:
            self.measurement.reset(x0)
        reset = getattr(self.allocator, "reset", None)
        if callable(reset):
            reset()

    def input_matrix(self, x_hat) -> np.ndarray:
        """B_u(x^) (3 x 4) of the control model at the measured state."""
        return self._input_matrix(x_hat, self._p)[3:]

    def __call__(self, x, r, dr, ddr) -> ControlStep:
        x_hat = np.asarray(x, dtype=float) if self.measurement is False else self.measurement(x)
        v = self.sta(x_hat, r, dr, ddr)
        B = self.input_matrix(x_hat)
        u, elapsed, cpu, fallback = self._allocate(v, B)
        U = np.sqrt(np.clip(u, 0.0, _UMAX2))                                  # (8.38), (8.30)
        saturated = bool(((U <= 0.0) | (U >= VOLTAGE_BOUNDS[1])).any())
        model = B if self._eta is None else B * self._eta  # the effectiveness the allocation was told of
        return ControlStep(U=U, v=v, achieved=model @ (U * U), saturated=saturated, allocation_time=elapsed,
                           fallback=fallback, allocation_cpu_time=cpu)

    def _allocate(self, v, B):
        """Squared voltages u (before the limits) from v; (u, allocator seconds, its CPU seconds, fallback flag)."""
        if self.mapping == "traditional":
            c0, t0 = time.thread_time(), time.perf_counter()
            u = self._ta_inverse @ np.append(v, self.thrust)                   # (8.50)
            return u, time.perf_counter() - t0, time.thread_time() - c0, False
        B_alloc = B if self._eta is None else B * self._eta
        if self.mapping == "offset":
            # v = B u^ + B 1 u0^2 (8.39); the second term vanishes for the healthy B (D.2)
            target = v if self._eta is None else v - B_alloc.sum(axis=1) * self.u0_squared
        else:
            target = v if self._shift is None else v + B_alloc @ self._shift              # (8.49)
        box = self._box()
        if box is self._last_box:  # unchanged bounds are not passed again (the allocator keeps them)
            box = (None, None)
        else:
            self._last_box = box
        c0, t0 = time.thread_time(), time.perf_counter()
        res = self.allocator(target, B=B_alloc, umin=box[0], umax=box[1])
        elapsed, cpu = time.perf_counter() - t0, time.thread_time() - c0
        u_hat = np.asarray(res.u, dtype=float)
        if u_hat.shape != (4,):
            raise DimensionError(f"allocator: expected u of shape (4,), got {u_hat.shape}")
        fallback = not np.isfinite(u_hat).all()
        if self.mapping == "offset":
            if fallback:
                u_hat = np.zeros(4)
            return u_hat + self.u0_squared, elapsed, cpu, fallback             # (8.38)
        if fallback:
            return np.full(4, self.u0_squared), elapsed, cpu, True
        if self._shift is not None:
            u_hat = u_hat - self._shift                                         # back from (8.47)
        n = NULLSPACE if self._eta is None else _nullspace(B_alloc)
        u, _ = nullspace_correction(u_hat, n, self.thrust, self._eta)          # (8.43)-(8.46)
        return u, elapsed, cpu, False


def _nullspace(B: np.ndarray) -> np.ndarray:
    """Unit basis vector of Nr(B) of a 3 x 4 B (sign: positive sum), for a fault-scaled B."""
    n = np.linalg.svd(B)[2][-1]
    return n if n.sum() >= 0 else -n


@dataclass
class LoopLog:
    """The logged closed loop: one row per sample (1 kHz)."""

    t: np.ndarray
    x: np.ndarray          # (N, 6) true plant state at the samples
    reference: np.ndarray  # (N, 3)
    U: np.ndarray          # (N, 4) voltages sent
    v: np.ndarray          # (N, 3) virtual controls demanded
    achieved: np.ndarray   # (N, 3)
    saturated: np.ndarray  # (N,) bool
    allocation_time: np.ndarray  # (N,) s
    fallbacks: int = 0
    diverged: bool = False
    diverged_at: float | None = None
    wall_time: float = 0.0
    cpu_time: float = 0.0  # CPU seconds of this thread over the loop (wall time counts other jobs' load too)
    allocation_cpu_time: np.ndarray | None = None  # (N,) CPU s of this thread in each allocator call
    info: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return self.t.size


#: A run counts as diverged once an angle error exceeds this (rad), or |theta| > pi/4 where (D.1)
#: is guaranteed finite.
DIVERGENCE_ERROR = math.radians(60.0)


def closed_loop(controller: HoverCAController, reference, t_end: float, *, dt: float = 1e-3, x0=None,
                plant: Hover | None = None, fault=None) -> LoopLog:
    """Run the controller on the full nonlinear hover (8.23) (RK4, voltages held over dt).

    Parameters
    ----------
    reference : callable t (N,) -> (r, dr, ddr), each (N, 3) (rad, rad/s, rad/s^2).
    x0 : initial state, default the equilibrium at rest (with the reference's initial angles if
        they differ: the run starts on the reference).
    fault : optional (t_fault, eta): from t_fault the plant's rotors act with effectiveness eta (4,)
        (thrust and torque scale with eta, i.e. the plant sees sqrt(eta) U); the controller is not
        told (inform it through a callback ``fault=(t, eta, on_fault)``, called once at t_fault).
    """
    plant = plant or Hover()
    n = int(round(t_end / dt))
    if n < 1:
        raise InvalidValueError(f"t_end: expected at least one sample of dt = {dt}, got {t_end}")
    t = np.arange(n) * dt
    R, dR, ddR = (np.asarray(a, dtype=float) for a in reference(t))
    for name, arr in (("r", R), ("dr", dR), ("ddr", ddR)):
        if arr.shape != (n, 3):
            raise DimensionError(f"reference: {name} expected shape ({n}, 3), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise NonFiniteError(f"reference: {name} has NaN or inf")
    x = plant.x_equilibrium if x0 is None else np.array(x0, dtype=float)
    step = plant.voltage_model.fast("rk4", dt=dt)
    p = plant.voltage_model.parameter_vector()
    X, U, V, A = (np.full((n, d), np.nan) for d in (6, 4, 3, 3))
    sat, times, cpu_times = np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n)
    t_fault, scale, on_fault = _fault(fault)
    controller.reset(x)
    fallbacks, diverged_at = 0, None
    begin, begin_cpu = time.perf_counter(), time.thread_time()
    for k in range(n):
        X[k] = x
        if abs(x[1]) > math.pi / 4 or np.abs(x[:3] - R[k]).max() > DIVERGENCE_ERROR or not np.isfinite(x).all():
            diverged_at = float(t[k])
            break
        if t_fault is not None and k == int(round(t_fault / dt)):
            if on_fault is not None:
                on_fault(controller)
        out = controller(x, R[k], dR[k], ddR[k])
        U[k], V[k], A[k], sat[k], times[k] = out.U, out.v, out.achieved, out.saturated, out.allocation_time
        cpu_times[k] = out.allocation_cpu_time
        fallbacks += out.fallback
        applied = out.U if (t_fault is None or t[k] < t_fault) else out.U * scale
        x = step(x, applied, p)
    wall, cpu = time.perf_counter() - begin, time.thread_time() - begin_cpu
    last = n if diverged_at is None else int(round(diverged_at / dt))
    return LoopLog(t=t[:last], x=X[:last], reference=R[:last], U=U[:last], v=V[:last], achieved=A[:last],
                   saturated=sat[:last], allocation_time=times[:last], allocation_cpu_time=cpu_times[:last],
                   fallbacks=fallbacks,
                   diverged=diverged_at is not None, diverged_at=diverged_at, wall_time=wall,
                   cpu_time=cpu)


def _fault(fault):
    if fault is None:
        return None, None, None
    t_fault, eta, *rest = fault
    eta = np.asarray(eta, dtype=float)
    if eta.shape != (4,) or (eta < 0).any() or (eta > 1).any():
        raise InvalidValueError(f"fault: expected (t_fault, eta) with eta four values in [0, 1], got {fault!r}")
    return float(t_fault), np.sqrt(eta), (rest[0] if rest else None)
