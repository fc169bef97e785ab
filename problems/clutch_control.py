"""Armature position controllers of the electromagnetic clutch actuator (thesis appendix C.2, C.3).

Three controllers move the armature from mechanical stop 1 to a target near the kiss point, hold it
and retract it (the tasks of C.3), each a sampled ``controller(t, x) -> (u, log)`` for
:meth:`problems.clutch.ClutchActuator.simulate` (run them with :func:`closed_loop`):

* :class:`PIDController`: the baseline of Figs C.8-C.10, with the thesis' modification against
  negative currents (and a clamped integrator);
* :class:`FeedbackLinearization`: the nonlinear compensation (C.21)-(C.23) in its mirrored-table form
  (C.27)-(C.29) with (C.26), and a linear state controller: variant 1 (C.24) or variant 2 with
  integral action (C.25), Fig C.6;
* :class:`FlatnessBasedController`: the feedforward from the flat output y = x1 (C.30)-(C.38) with
  the preload filter, plus the PD feedback with the saturation term (C.40), Fig C.7.

The reference is :class:`ApproachReference`, three transitions of (C.39). Every command is clipped to
the supply voltage ``|u| <= u_max`` (the H-bridge duty cycle ``u / u_max`` within [-1, 1]); the
log of each controller sample holds the command before clipping (``u_demand``) and the duty cycle.

The controllers take a :class:`~problems.clutch.ClutchActuator` as their *model* of the plant (its
default parameters: kiss point, springs, resistance, maps); the plant they drive may differ (a
force-map error ``Fm_scale``). The state x = [s1, ds1/dt, i] is measured, as in the thesis' C.3.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from problems.clutch import ClutchActuator
from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError
from workbench.model import FastFunction, check_positive, check_vector
from workbench.simulate import SimulationResult

__all__ = ["transition", "ApproachReference", "PIDController", "FeedbackLinearization", "FlatnessBasedController",
           "invert_force_table", "closed_loop", "CONTROLLER_DT"]

#: Sample time of the controllers (the thesis' 10 kHz, C.3) and of the flatness-based feedback.
CONTROLLER_DT = 1e-4
#: (C.39): the coefficients a4..a7 of the 3-times continuously differentiable transition (n = 3).
_TRANSITION = np.array([35.0, -84.0, 70.0, -20.0])


def transition(t, z0: float, zT: float, T: float) -> np.ndarray:
    """Position and its first three time derivatives on the transition (C.39) from z0 to zT in T s.

    ``x1,ref(t) = z0 + (zT - z0) sum_{i=4}^{7} a_i (t/T)^i`` with ``[a4..a7] = [35, -84, 70, -20]``
    (zero velocity, acceleration and jerk at both ends); t outside [0, T] holds the end values.
    Returns an array of shape ``t.shape + (4,)``: ``[x, dx/dt, d2x/dt2, d3x/dt3]``.
    """
    T = check_positive("T", T)
    tau = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)[..., None, None]
    out = (_DERIVATIVE_COEFFICIENTS * tau ** _DERIVATIVE_POWERS).sum(axis=-1) / T ** np.arange(4)
    out *= zT - z0
    out[..., 0] += z0
    return out


#: d^k/dtau^k of sum a_i tau^i: coefficients a_i i!/(i-k)! at the powers i - k (row k = order).
_DERIVATIVE_POWERS = np.array([[i - k for i in range(4, 8)] for k in range(4)], dtype=float)
_DERIVATIVE_COEFFICIENTS = np.array([[a * math.perm(i, k) for a, i in zip(_TRANSITION, range(4, 8))]
                                     for k in range(4)])


@dataclass(frozen=True)
class ApproachReference:
    """The reference of C.3: approach from ``start`` (stop 1, s1 = 0) to ``target`` in ``approach`` s,
    hold for ``hold`` s, retract to ``start`` in ``retract`` s (the thesis' 100 ms, 80 ms, 100 ms),
    each by (C.39).

    ``delay`` (s) keeps the reference at ``start`` for a while after the controller is switched on
    (0 in the thesis; with a delay the flatness-based feedforward builds the return spring's preload
    before the armature is asked to move)."""

    target: float
    approach: float = 0.1
    hold: float = 0.08
    retract: float = 0.1
    delay: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        check_positive("target", self.target)
        if not (math.isfinite(self.start) and 0.0 <= self.start < self.target):
            raise InvalidValueError(f"start: expected 0 <= start < target = {self.target}, got {self.start}")
        for name in ("approach", "hold", "retract"):
            check_positive(name, getattr(self, name))
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise InvalidValueError(f"delay: expected a finite value >= 0, got {self.delay}")

    @property
    def duration(self) -> float:
        """End of the retract (s)."""
        return self.delay + self.approach + self.hold + self.retract

    def derivatives(self, t) -> np.ndarray:
        """``[r, dr/dt, d2r/dt2, d3r/dt3]`` at t (shape ``t.shape + (4,)``)."""
        t = np.asarray(t, dtype=float) - self.delay
        up = transition(t, self.start, self.target, self.approach)
        down = transition(t - self.approach - self.hold, self.target, self.start, self.retract)
        return np.where((t < self.approach + self.hold)[..., None], up, down)

    def __call__(self, t) -> float:
        return float(self.derivatives(t)[0])

    def active(self, t: float) -> bool:
        """True until the retract has brought the reference back (then the controllers switch the
        coil off: the thesis' u = 0 for a zero reference, (C.26))."""
        return t < self.duration * (1.0 - 1e-12)  # the last sample may land a rounding error early


class _Controller:
    """Sampled position controller: clips its demand to ``|u| <= u_max`` and logs demand and duty cycle."""

    def __init__(self, model: ClutchActuator, reference: ApproachReference, sample_time: float) -> None:
        if not isinstance(model, ClutchActuator):
            raise ArgumentTypeError(f"model: expected a ClutchActuator, got {type(model).__name__}")
        if not isinstance(reference, ApproachReference):
            raise ArgumentTypeError(f"reference: expected an ApproachReference, got {type(reference).__name__}")
        self.model, self.reference = model, reference
        self.sample_time = check_positive("sample_time", sample_time)
        self.u_max = model.params.u_max
        # the reference at the sample instants, evaluated once (the samples are known in advance)
        samples = int(math.ceil(reference.duration / self.sample_time)) + 1
        self._reference_samples = reference.derivatives(np.arange(samples) * self.sample_time)

    def reference_at(self, t: float) -> np.ndarray:
        """``[r, dr/dt, d2r/dt2, d3r/dt3]`` at t (from the precomputed samples at sample instants)."""
        k = round(t / self.sample_time)
        if abs(k * self.sample_time - t) <= 1e-9 * self.sample_time + 1e-15 and k < len(self._reference_samples):
            return self._reference_samples[k]
        return self.reference.derivatives(t)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        x = check_vector("x", x, 3)
        demand, log = self._demand(float(t), x)
        u = min(max(demand, -self.u_max), self.u_max)
        return np.array([u]), {"u_demand": demand, "duty": u / self.u_max, **log}

    def _demand(self, t: float, x: np.ndarray) -> tuple[float, dict]:
        raise NotImplementedError


class PIDController(_Controller):
    """PID armature position controller, the baseline of C.3 (Figs C.8-C.10).

    ``u = kp e + ki int e dt + kd de/dt`` with ``e = r - x1`` and ``de/dt = dr/dt - x2f``, where x2f
    is the measured speed through a first-order low pass of time constant ``derivative_filter``
    (the usual filtered derivative of a PID; the thesis does not give its PID's structure). As in the
    thesis it is modified not to drive negative currents: ``u = 0`` while ``x3 < -eps_current``
    (the force is even in the current, so a negative current would pull the armature towards the
    magnet). Our addition: the integrator stops while the command saturates (anti-windup).

    Tuning rule (the thesis: "parameters tuned in simulation", "specifically tuned for this reference
    signal", moderate wear): the gains minimise the RMS tracking error ``RMS(r - x1)`` over the active
    phase of the moderate-wear reference of C.3 (target 50 um before the kiss point at 1.75 mm), the
    error the comparison reports, by Nelder-Mead over the log-gains, subject to (i) a clearance of at
    least 25 um to the kiss point (no contact in the nominal case, the thesis' main requirement) and
    (ii) no demand at the supply limit (the PID stays a linear controller; at three times these
    gains it limit-cycles between +-10 V). The derivative filter is fixed at two controller samples
    (0.2 ms; tuned as a fourth parameter it runs to whatever lower bound it is given: a faster
    derivative is a faster loop). Result: ``kp = 4.785e4 V/m, ki = 1.163e6 V/(m s), kd = 539.2 V s/m``,
    RMS error 17.5 um, overshoot past the target 17 um, 33 um clearance to the kiss point; constraint
    (ii) is active (largest demand 9.99 V; +20 % on kp, ki or kd would lower the error by 1-7 % but
    saturates). The approach is faster than the feedback linearisation's with poles at -1000 1/s
    (55 um) and slower than the flatness-based one's (2 um). ``tests/test_clutch_control`` checks that
    no single gain change of +-20 % improves the objective by more than 1 % without breaking a constraint.

    Gains in V/m, V/(m s), V s/m; ``derivative_filter`` in s.
    """

    def __init__(self, model: ClutchActuator, reference: ApproachReference, *, kp: float = 4.785e4,
                 ki: float = 1.163e6, kd: float = 539.2, derivative_filter: float = 2e-4, eps_current: float = 0.05,
                 sample_time: float = CONTROLLER_DT) -> None:
        super().__init__(model, reference, sample_time)
        self.kp, self.ki, self.kd = (check_positive(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
        self.eps_current = check_positive("eps_current", eps_current)
        # exact discretisation of the low pass over one sample
        self.filter_gain = -math.expm1(-self.sample_time / check_positive("derivative_filter", derivative_filter))
        self.integral = 0.0
        self.speed = 0.0

    def _demand(self, t, x):
        r, dr = self.reference_at(t)[:2]
        error = r - x[0]
        self.speed += self.filter_gain * (x[1] - self.speed)
        demand = self.kp * error + self.ki * self.integral + self.kd * (dr - self.speed)
        if abs(demand) < self.u_max:  # conditional integration
            self.integral += error * self.sample_time
        if x[2] < -self.eps_current or not self.reference.active(t):
            demand = 0.0
        return demand, {"r": r, "error": error}


def _mirrored_compensation(model: ClutchActuator, eps_position: float, min_current: float) -> ca.Function:
    """The nonlinear compensation (C.29) (= (C.22) for the even maps) as ``(x, v) -> u``.

    The maps are evaluated at |x3| and the result signed with x3 (sign(0) = +1). Choices where the
    thesis is silent: dFm/d|x3| is taken at ``max(|x3|, min_current)`` (it vanishes at zero current,
    where (C.29) is undefined); the partial derivatives of Fm and L are the exact derivatives of the
    B-spline tables (the thesis differentiates its FEM tables numerically).
    """
    p = model.params
    x, v = ca.SX.sym("x", 3), ca.SX.sym("v")
    x1, x2, x3 = x[0], x[1], x[2]
    a = ca.fabs(x3)
    maps = model.maps(x1, a)
    Fm, L_x1, L_hat = maps[0], maps[2], maps[5]  # L_hat = L + dL/d|x3| |x3| (C.28)
    s1, i = ca.SX.sym("s1"), ca.SX.sym("i")
    force = model.maps(s1, i)[0]
    slopes = ca.Function("force_slopes", [s1, i], [ca.jacobian(force, s1), ca.jacobian(force, i)])
    Fm_x1 = slopes(x1, a)[0]
    Fm_x3 = slopes(x1, ca.fmax(a, min_current))[1]
    Fsp, Fsp_x1, m, d = model.mechanics(x1)
    resting = ca.logic_and(Fm < p.F2_pl + p.k2 * x1, x1 < eps_position)  # (C.23), first branch
    Fu = ca.if_else(resting, 0.0, Fsp - Fm)
    drift = (-Fsp_x1 * x2 + d**2 * x2 / m + d * Fu / m + Fm_x1 * x2) / m
    u_abs = m * L_hat / Fm_x3 * (v - drift) + L_x1 * x2 * a + p.resistance * a
    return ca.Function("clutch_fbl", [x, v], [ca.if_else(x3 >= 0, u_abs, -u_abs)], ["x", "v"], ["u"])



class FeedbackLinearization(_Controller):
    """Feedback-linearising position control (C.2.1): compensation (C.29) with (C.26), state controller.

    The compensation makes ``d3x1/dt3 = v`` (relative degree 3, no internal dynamics). The linear
    state controller (Fig C.6) sets v from ``x^ = [x1, dx1/dt, d2x1/dt2]``, the acceleration by the
    backward difference quotient of the measured speed over one sample (as in the thesis):

    * variant 1 (C.24): ``v = V r - alpha0 x1 - alpha1 x2 - alpha2 a`` with ``s^3 + alpha2 s^2 +
      alpha1 s + alpha0`` having the roots ``poles`` and ``V = alpha0`` (no steady-state error);
    * variant 2 (C.25): an integrator ``dx~/dt = r - x1`` and ``v = -k1 x1 - k2 x2 - k3 a + k~ x~``
      with ``s^4 + k3 s^3 + k2 s^2 + k1 s + k~`` having the four roots ``poles``.

    (C.26): ``u = 0`` while ``x3 < -eps_current`` (no negative current) or once the reference is
    back at stop 1 (:meth:`ApproachReference.active`; our reading of "r = 0": the reference also
    starts at 0, where the approach has already begun).

    Parameters
    ----------
    model : ClutchActuator
        The controller's model of the plant.
    reference : ApproachReference
    variant : {1, 2}
    poles : list of float, optional
        Closed-loop poles (rad/s, real, negative): 3 for variant 1, 4 for variant 2. Defaults: a
        triple pole at -1000 and a quadruple pole at -1000 (fast: the structure (C.24) has
        no feedforward of the reference derivatives, so the tracking lag is about 3 / 1000 s).
    eps_position, eps_current, min_current : float
        epsilon_1 of (C.23) (m), epsilon_2 of (C.26) (A), the current below which dFm/di is frozen (A).
    """

    DEFAULT_POLES = {1: (-1000.0,) * 3, 2: (-1000.0,) * 4}

    def __init__(self, model: ClutchActuator, reference: ApproachReference, *, variant: int = 1,
                 poles=None, eps_position: float = 5e-6, eps_current: float = 0.05, min_current: float = 0.05,
                 sample_time: float = CONTROLLER_DT) -> None:
        super().__init__(model, reference, sample_time)
        if variant not in (1, 2):
            raise InvalidValueError(f"variant: expected 1 or 2, got {variant!r}")
        self.variant = variant
        poles = self.DEFAULT_POLES[variant] if poles is None else tuple(float(p) for p in poles)
        if len(poles) != 2 + variant:
            raise DimensionError(f"poles: variant {variant} needs {2 + variant} poles, got {len(poles)}")
        if not all(math.isfinite(p) and p < 0 for p in poles):
            raise InvalidValueError(f"poles: expected finite negative values, got {poles}")
        self.poles = poles
        # monic characteristic polynomial, highest power first: [1, c_{n-1}, ..., c_0]
        self.coefficients = np.real(np.poly(poles))[1:]
        self.eps_current = check_positive("eps_current", eps_current)
        self.compensation = FastFunction(_mirrored_compensation(model, check_positive("eps_position", eps_position),
                                                   check_positive("min_current", min_current)))
        self.previous_speed = None
        self.integral = 0.0

    def virtual_input(self, r: float, x: np.ndarray, acceleration: float) -> float:
        """The state controller's v ((C.24) or (C.25)); advances the integrator of variant 2."""
        state = np.array([x[0], x[1], acceleration])
        if self.variant == 1:
            alpha2, alpha1, alpha0 = self.coefficients
            return alpha0 * r - float(np.dot([alpha0, alpha1, alpha2], state))
        k3, k2, k1, k_tilde = self.coefficients
        v = k_tilde * self.integral - float(np.dot([k1, k2, k3], state))
        self.integral += (r - x[0]) * self.sample_time
        return v

    def _demand(self, t, x):
        r = float(self.reference_at(t)[0])
        acceleration = 0.0 if self.previous_speed is None else (x[1] - self.previous_speed) / self.sample_time
        self.previous_speed = x[1]
        v = self.virtual_input(r, x, acceleration)
        off = x[2] < -self.eps_current or not self.reference.active(t)
        demand = 0.0 if off else float(self.compensation(x, [v])[0])
        return demand, {"r": r, "error": r - x[0], "v": v}


def invert_force_table(positions: np.ndarray, currents: np.ndarray, forces: np.ndarray, x1, F) -> np.ndarray:
    """The current x3 with ``Fm(x1, x3) = F`` from a force look-up table, by (C.34)-(C.37).

    ``forces[j, k]`` is the table at ``(positions[j], currents[k])`` (currents >= 0, increasing;
    the force increasing in the current). Per (x1, F) pair: the force at x1 by linear interpolation
    between the neighbouring positions (C.34)-(C.35), then between the neighbouring currents
    (C.36)-(C.37). Forces beyond the table's range at x1 are clipped to it.
    """
    x1, F = np.broadcast_arrays(np.asarray(x1, dtype=float), np.asarray(F, dtype=float))
    j = np.clip(np.searchsorted(positions, x1.ravel()) - 1, 0, positions.size - 2)
    weight = (x1.ravel() - positions[j]) / (positions[j + 1] - positions[j])
    at_x1 = forces[j] + (forces[j + 1] - forces[j]) * weight[:, None]  # (C.34)-(C.35), one row per pair
    out = np.empty(x1.size)
    for n, (row, target) in enumerate(zip(at_x1, F.ravel())):
        k = int(np.clip(np.searchsorted(row, target) - 1, 0, currents.size - 2))
        slope = (row[k + 1] - row[k]) / (currents[k + 1] - currents[k])  # (C.36)
        out[n] = np.clip(currents[k] + (target - row[k]) / slope, currents[0], currents[-1])  # (C.37)
    return out.reshape(x1.shape)


def _force_function(model: ClutchActuator) -> ca.Function:
    s1, i = ca.SX.sym("s1"), ca.SX.sym("i")
    return ca.Function("force", [s1, i], [model.maps(s1, i)[0]])


@functools.lru_cache(maxsize=8)
def _force_table(model: ClutchActuator, ds: float, di: float, top_force: float):
    """The model's force map resampled on [0, s1_max] x [0, i_top] in steps of ds (m) and di (A),
    where i_top is the first current that makes top_force at s1 = 0 (the widest gap, so every
    position reaches top_force below it), at most the supply's u_max / R."""
    p = model.params
    force = _force_function(model)
    currents = np.linspace(0.0, p.u_max / p.resistance, int(round(p.u_max / p.resistance / di)) + 1)
    widest = np.asarray(force.map(currents.size)(np.zeros((1, currents.size)), currents[None])).ravel()
    currents = currents[:min(int(np.searchsorted(widest, top_force)) + 2, currents.size)]
    positions = np.linspace(0.0, p.s1_max, int(round(p.s1_max / ds)) + 1)
    S, I = np.meshgrid(positions, currents, indexing="ij")
    values = force.map(S.size)(S.ravel()[None], I.ravel()[None])
    return positions, currents, np.asarray(values).reshape(S.shape)


class FlatnessBasedController(_Controller):
    """Flatness-based position control (C.2.2, Fig C.7): feedforward (C.32)-(C.38) plus feedback (C.40).

    Feedforward, planned once for the whole reference for hold intervals of ``feedforward_dt`` (the
    thesis' 1 ms), each evaluated at its midpoint (our choice: the held voltage then equals the
    interval's mean to second order, the current does not run ahead or behind by half a sample):

    * (C.32) ``Fm,ref = m dx2,ref/dt + Fsp(x1,ref) + d x2,ref`` (m, d of (C.14), (C.16): m1 + m2 and
      d2 before s2_max), with the derivatives of (C.39) in closed form; the return spring's preload
      ``F2_pl`` enters through a critically damped second-order low pass of cut-off
      ``preload_cutoff`` (the thesis' 300 rad/s; the damping is our choice), so the demanded force
      and current start continuously when the controller is switched on;
    * (C.33)-(C.37) ``x3,ref`` from the force map by :func:`invert_force_table` on the model's
      table resampled on ``force_grid`` = (position step m, current step A), over the currents
      the planned forces need;
    * (C.38) ``uff = L~ dx3,ref/dt + dL/dx1 x2,ref x3,ref + R x3,ref`` with ``dx3,ref/dt`` by the
      central difference quotient on the planning grid (Remark C.2.2; the trajectory is planned).

    Feedback every ``sample_time`` on ``e = r - x1`` (r evaluated at that rate): ``ufb = kp e + kd
    de/dt + usat(e)`` with the saturation (C.40) ``usat(e) = u_sat e / b`` for ``|e| < b``, else
    ``u_sat sign(e)``. ``u = 0`` once the reference is back at stop 1 (off, as (C.26)), else ``uff + ufb`` clipped to
    the supply.
    Gains in V/m, V s/m, V and m.
    """

    def __init__(self, model: ClutchActuator, reference: ApproachReference, *, kp: float = 2.0e3,
                 kd: float = 300.0, u_sat: float = 0.5, band: float = 20e-6, preload_cutoff: float = 300.0,
                 feedforward_dt: float = 1e-3, force_grid: tuple[float, float] = (10e-6, 0.01),
                 sample_time: float = CONTROLLER_DT) -> None:
        super().__init__(model, reference, sample_time)
        self.kp, self.kd = float(kp), float(kd)
        if not (self.kp >= 0 and self.kd >= 0):
            raise InvalidValueError(f"kp, kd: expected >= 0, got {kp}, {kd}")
        self.u_sat, self.band = float(u_sat), check_positive("band", band)
        if not self.u_sat >= 0:
            raise InvalidValueError(f"u_sat: expected >= 0, got {u_sat}")
        self.preload_cutoff = check_positive("preload_cutoff", preload_cutoff)
        self.feedforward_dt = check_positive("feedforward_dt", feedforward_dt)
        self.plan = self._plan(force_grid)


    def preload_filter(self, t) -> np.ndarray:
        """Step response of the preload low pass, ``1 - (1 + wc t) exp(-wc t)`` (critically damped)."""
        wc_t = self.preload_cutoff * np.maximum(np.asarray(t, dtype=float), 0.0)
        return 1.0 - (1.0 + wc_t) * np.exp(-wc_t)

    def _plan(self, force_grid) -> dict[str, np.ndarray]:
        """The feedforward at the hold intervals' midpoints: t, x1,ref, x2,ref, Fm,ref, x3,ref, uff."""
        p = self.model.params
        n = int(math.ceil(self.reference.duration / self.feedforward_dt)) + 1
        t = (np.arange(n + 1) + 0.5) * self.feedforward_dt
        ref = self.reference.derivatives(t)
        Fsp, _, m, d = (np.asarray(out).ravel() for out in self.model.mechanics.map(t.size)(ref[None, :, 0]))
        force = m * ref[:, 2] + Fsp - p.F2_pl * (1.0 - self.preload_filter(t)) + d * ref[:, 1]  # (C.32)
        ds, di = (check_positive(n, v) for n, v in zip(("position step", "current step"), force_grid))
        table = _force_table(self.model, ds, di, 1.1 * float(force.max()))
        current = invert_force_table(*table, ref[:, 0], force)  # (C.33)-(C.37)
        rate = np.gradient(current, self.feedforward_dt)
        maps = self.model.maps.map(t.size)(ref[None, :, 0], current[None, :])
        L_x1, L_tilde = np.asarray(maps[2]).ravel(), np.asarray(maps[5]).ravel()
        u = L_tilde * rate + L_x1 * ref[:, 1] * current + self.model.resistance * current  # (C.38)
        return {"t": t, "x1": ref[:, 0], "x2": ref[:, 1], "Fm": force, "x3": current, "u": u}

    def feedforward(self, t: float) -> float:
        """uff held over the planning sample that contains t."""
        k = min(int(math.floor(t / self.feedforward_dt + 1e-9)), self.plan["t"].size - 1)
        return float(self.plan["u"][k])

    def saturation(self, error: float) -> float:
        """usat(e) of (C.40)."""
        return self.u_sat * error / self.band if abs(error) < self.band else math.copysign(self.u_sat, error)

    def _demand(self, t, x):
        r, dr = self.reference_at(t)[:2]
        error = r - x[0]
        if not self.reference.active(t):
            return 0.0, {"r": r, "error": error, "u_ff": 0.0}
        u_ff = self.feedforward(t)
        feedback = self.kp * error + self.kd * (dr - x[1]) + self.saturation(error)
        return u_ff + feedback, {"r": r, "error": error, "u_ff": u_ff}


def closed_loop(plant: ClutchActuator, controller: _Controller, *, t_end: float | None = None, dt: float = 1e-4,
                substeps: int = 1, x0=(0.0, 0.0, 0.0), method: str = "rk4") -> SimulationResult:
    """Simulate ``plant`` from ``x0`` (default: at rest on stop 1) under ``controller``, sampled every
    ``controller.sample_time`` (a multiple of ``dt``).

    The controller measures the state with the stops applied (the integration step may end a little
    inside a stop; the stops are imposed between steps). ``t_end`` defaults to the reference's
    duration plus 20 ms. RK4 with ``substeps`` per ``dt``, or
    "cvodes" (see :meth:`ClutchActuator.simulate`; the stiff elasticity region beyond the kiss point
    limits RK4 to ``dt <= 1e-4`` s).
    """
    t_end = controller.reference.duration + 0.02 if t_end is None else t_end

    def measured(t, x):
        # the simulation calls the controller before it applies the stops: measure the physical state
        return controller(t, plant.apply_stops(x)[1])

    return plant.simulate(x0, t_end, dt, controller=measured, controller_dt=controller.sample_time,
                          substeps=substeps, method=method)
