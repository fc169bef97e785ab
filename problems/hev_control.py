"""ICE start-up control of the HEV driving shaft by clutch control (thesis chapter 7).

Two schemes, both run against :meth:`problems.hev.HEVDriveline.simulate` (plant (1.5)-(1.10), (1.12)):

* pure speed control (7.1): the state controller (7.4)-(7.6) on the virtual-control model (7.3), its
  virtual controls v allocated to ``u = [T1, T2, Fax]`` through B of (7.2) by an allocator given as
  an argument (WPINV with the weighting (7.7), Table 7.2, or DA with the weighted nullspace
  modification (7.8)-(7.11)); from the synchronisation of the speeds on (the lock-up phase) the same
  state controller stays on (appendix B) and only the allocation changes: u0 = [v1, v2] (7.13), the
  nullspace step (7.14)-(7.15) between ICE and EM, and the clutch force from the estimated torque
  (1.9): matched to it while the clutch still slips (:func:`synchronising_force`), (7.25) once locked;
* combined torque and speed control (7.2, Fig 7.9): a PI-like speed controller (7.20)-(7.21) on
  the ICE speed and a PI torque controller on Teff (1.6), their outputs (7.22), (7.26) shaped by the
  dynamic allocator (7.27)-(7.30) (Table 7.3), whose integrator is an allocator given as an argument
  (``solvers.dynamic.NullspaceAllocator`` in the studies).

The controllers see the plant state ``x = [T1, T2, Fax, w1, w2]`` (actuator torques and force as
their low-level controllers report them, the two speeds) and return commands inside the bounds
(7.1). Choices where the thesis is silent (each written where it is used, and tested):

* the clutch counts as locked for the controllers when ``|w1 - w2| <= lock_tol`` (the plant's mode
  logic sets both speeds to their common value when it locks, so the difference is then exactly 0);
* the speed references of Figs 7.1-7.2 (given only as plots) are parametrised by the EM speed, its
  gradient, Tstart and Tramp (:class:`SpeedReference`);
* the "driver's demand" of the pure speed control is the effective torque that keeps the EM shaft
  on its reference without start-up, ``J2 r2' + k2 r2 + Tload`` (:meth:`SpeedReference.demand`);
* the lock-up phase of the pure speed control begins when the speeds first meet after Tstart (not
  when the plant locks: an open clutch cannot lock), and while the clutch still slips its force is
  :func:`synchronising_force` (the thesis gives the (1.9)-based force for the locked clutch only);
* the tuning values the thesis names but does not give: the lock force factor ``delta_lock`` and
  minimum ``F_min`` (7.25), ``delta_trans`` (7.24), the PI gains of Fig 7.9 (:class:`PIGains`); and
  ``sync_time`` of :func:`synchronising_force`, which the thesis does not have.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from problems.hev import HEVDriveline
from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError, NonFiniteError

__all__ = [
    "SpeedReference",
    "SpeedStateController",
    "StartupWeights",
    "virtual_input_matrix",
    "lock_force",
    "transition_force",
    "synchronising_force",
    "SpeedStartupController",
    "DynamicAllocatorParams",
    "PIGains",
    "TorqueReference",
    "startup_nullspace",
    "DynamicStartupController",
    "startup_metrics",
]

LOCK_TOL = 1e-9  # rad/s: the controllers' "locked" test (the plant's lock makes w1 == w2)


def _finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ArgumentTypeError(f"{name}: expected a real number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise NonFiniteError(f"{name}: expected a finite value, got {value}")
    return float(value)


def _positive(name: str, value) -> float:
    value = _finite(name, value)
    if value <= 0:
        raise InvalidValueError(f"{name}: expected > 0, got {value}")
    return value


def _state(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (5,):
        raise DimensionError(f"x: expected the plant state [T1, T2, Fax, w1, w2] of shape (5,), got {x.shape}")
    if not np.isfinite(x).all():
        raise NonFiniteError("x: expected finite entries, found NaN or inf")
    return x


def _step(t: float, t_on: float) -> float:
    """The unit step sigma(t_on, t) of (7.7), (7.20), (7.30)."""
    return 1.0 if t >= t_on else 0.0


# --- pure speed control (7.1) -----------------------------------------------------------------------


@dataclass(frozen=True)
class SpeedReference:
    """Speed references of Figs 7.1 (``accel = 0``) and 7.2 (``accel > 0``), ``r = [r1, r2]`` in rad/s.

    The EM reference is ``r2(t) = omega2 + accel t``; the ICE reference is 0 before ``t_start``,
    rises linearly over ``t_ramp`` to meet r2 at ``t_start + t_ramp`` and equals r2 afterwards.
    """

    omega2: float = 100.0
    accel: float = 0.0
    t_start: float = 1.0
    t_ramp: float = 0.5

    def __post_init__(self) -> None:
        _finite("omega2", self.omega2)
        _finite("accel", self.accel)
        if _finite("t_start", self.t_start) < 0:
            raise InvalidValueError(f"t_start: expected >= 0, got {self.t_start}")
        _positive("t_ramp", self.t_ramp)

    def __call__(self, t: float) -> np.ndarray:
        r2 = self.omega2 + self.accel * t
        if t < self.t_start:
            return np.array([0.0, r2])
        t_end = self.t_start + self.t_ramp
        if t < t_end:
            return np.array([(self.omega2 + self.accel * t_end) * (t - self.t_start) / self.t_ramp, r2])
        return np.array([r2, r2])

    def demand(self, t, params, Tload: float = 0.0):
        """The driver's demand on Teff: ``J2 r2' + k2 r2 + Tload`` (keeps the EM shaft on r2, (1.5b))."""
        t = np.asarray(t, dtype=float)
        return params.J2 * self.accel + params.k2 * (self.omega2 + self.accel * t) + Tload


@dataclass(frozen=True)
class SpeedStateController:
    """The linear state controller (7.4) ``v = -K w + V r`` on model (7.3), its poles placed by (7.5).

    ``K`` places the eigenvalues of ``A - Bv K`` at ``poles`` ((7.5) for -10 and -13); ``V`` (7.6)
    removes the steady-state error for step references.
    """

    A: np.ndarray
    Bv: np.ndarray
    K: np.ndarray
    V: np.ndarray

    @classmethod
    def design(cls, params, poles=(-10.0, -13.0)) -> SpeedStateController:
        poles = np.asarray(poles, dtype=float)
        if poles.shape != (2,) or not np.isfinite(poles).all() or np.any(poles >= 0):
            raise InvalidValueError(f"poles: expected two finite negative eigenvalues, got {poles.tolist()}")
        A = np.diag([-params.k1 / params.J1, -params.k2 / params.J2])
        Bv = np.diag([1.0 / params.J1, 1.0 / params.J2])
        # A diagonal, Bv invertible: the diagonal gain (7.5) gives each shaft one pole, in the order given
        # (a MIMO pole placement would be free to couple the shafts; the thesis' K is diagonal)
        K = np.diag(np.diag(Bv) ** -1 * (np.diag(A) - poles))
        V = -np.linalg.inv(np.linalg.solve(A - Bv @ K, Bv))  # (7.6) with C = I
        return cls(A=A, Bv=Bv, K=K, V=V)

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of ``A - Bv K`` (sorted)."""
        return np.sort(np.linalg.eigvals(self.A - self.Bv @ self.K).real)

    def __call__(self, omega, r) -> np.ndarray:
        return -self.K @ np.asarray(omega, dtype=float) + self.V @ np.asarray(r, dtype=float)


@dataclass(frozen=True)
class StartupWeights:
    """The weighting (7.7) with the constants of Table 7.2 (``0 < c11 < c2``, ``0 < c32 < c31``, ``c12 > 0``)."""

    c11: float = 1.0
    c12: float = 0.001
    c2: float = 5.0
    c31: float = 1000.0
    c32: float = 999.9

    def __post_init__(self) -> None:
        for name in ("c11", "c12", "c2", "c31", "c32"):
            _positive(name, getattr(self, name))
        if self.c32 >= self.c31:
            raise InvalidValueError(f"c32: expected < c31 (a positive clutch weight), got {self.c32} >= {self.c31}")

    def matrix(self, omega1: float, omega2: float, t: float, t_start: float) -> np.ndarray:
        """``W = diag(c11 e^{c12 (w1 - w2)^2}, c2, c31 - c32 sigma(Tstart, t))`` (7.7)."""
        ice = self.c11 * math.exp(min(self.c12 * (omega1 - omega2) ** 2, 700.0))  # no overflow to inf
        return np.diag([ice, self.c2, self.c31 - self.c32 * _step(t, t_start)])


def virtual_input_matrix(driveline: HEVDriveline, omega1: float, omega2: float) -> np.ndarray:
    """B of the factorisation (7.2): ``[[1, 0, -mu(w)], [0, 1, mu(w)]]``, mu of (1.13) (0 when locked)."""
    mu = driveline.mu(float(np.sign(omega1 - omega2)))
    return np.array([[1.0, 0.0, -mu], [0.0, 1.0, mu]])


def lock_force(driveline: HEVDriveline, x, delta: float, f_min: float, Tload: float = 0.0) -> float:
    """(7.25): ``max(F_min, delta |Tc_bar| / (mu_stick r_a n_s))``, Tc_bar the estimate (1.9), at most umax."""
    T1, T2, _, w1, w2 = _state(x)
    demand = driveline.locked_torque_demand(T1, T2, w1, w2, Tload)
    p = driveline.params
    force = max(f_min, delta * abs(demand) / (p.mu_stick * p.friction_radius))
    return float(min(force, driveline.umax[2]))


def transition_force(driveline: HEVDriveline, x, delta: float, Tload: float = 0.0) -> float:
    """(7.24): ``delta |Tc_bar| / (mu_slip r_a n_s)``: the slipping clutch transmits about (1.9)."""
    T1, T2, _, w1, w2 = _state(x)
    demand = driveline.locked_torque_demand(T1, T2, w1, w2, Tload)
    p = driveline.params
    return float(min(delta * abs(demand) / (p.mu_slip * p.friction_radius), driveline.umax[2]))


def _locked_demand_rate(driveline: HEVDriveline, x, torque_commands, Tload: float) -> float:
    """d/dt of Tc_bar (1.9) along the plant: PT1 actuators (1.12) driven by ``torque_commands``, shafts (1.5)."""
    T1, T2, Fax, w1, w2 = x
    p = driveline.params
    Tc = driveline.clutch_torque_slip(Fax, float(np.sign(w1 - w2)))
    dT1, dT2 = (torque_commands[0] - T1) / p.tau1, (torque_commands[1] - T2) / p.tau2
    dw1, dw2 = (T1 - p.k1 * w1 - Tc) / p.J1, (T2 - p.k2 * w2 + Tc - Tload) / p.J2
    return (p.J2 * (dT1 - p.k1 * dw1) - p.J1 * (dT2 - p.k2 * dw2)) / (p.J1 + p.J2)


def synchronising_force(driveline: HEVDriveline, x, sync_time: float, torque_commands, Tload: float = 0.0) -> float:
    """Fax that closes the slip with matched torques: ``d' = -k sqrt|d| sign(d)``, ``k = 2 / sync_time``.

    With ``d = w1 - w2``, (1.5) gives ``d' = (Tc_bar - Tc) / m``, ``m = J1 J2 / (J1 + J2)`` and Tc_bar the
    locked-torque estimate (1.9); so the slip torque (1.7) is set to ``Tc_bar + sign(d) m k sqrt|d|``:
    the locked torque plus a synchronising part that vanishes with the slip. A slip of d0 closes within
    ``sync_time sqrt(d0)`` and the relative acceleration at the lock, hence the step of Teff when (1.7)
    hands over to (1.9), is ``k sqrt(tol)`` (``tol`` the plant's lock tolerance). The command leads by
    ``tau_ax`` times the rate of that target torque (Tc_bar moving as the ICE and EM torques follow
    ``torque_commands`` through their PT1s (1.12); the synchronising part falling at ``m k^2 / 2``), so
    the clutch actuator's own PT1 lag does not leave an excess torque at the lock. 0 when the locked
    torque alone closes the slip faster; at most umax.
    """
    x = _state(x)
    T1, T2, _, w1, w2 = x
    p = driveline.params
    sign = float(np.sign(w1 - w2))
    demand = driveline.locked_torque_demand(T1, T2, w1, w2, Tload)
    m, k = p.J1 * p.J2 / (p.J1 + p.J2), 2.0 / _positive("sync_time", sync_time)
    root = math.sqrt(abs(w1 - w2))
    slip_rate = (demand - driveline.clutch_torque_slip(x[2], sign)) / m  # d' of (1.5) at the actual Fax
    closing = m * k * root
    closing_rate = m * k * sign * slip_rate / (2.0 * root) if root > 0 else 0.0
    lead = p.tau_ax * (sign * _locked_demand_rate(driveline, x, torque_commands, Tload) + closing_rate)
    torque = sign * demand + closing + lead
    return float(np.clip(torque / (p.mu_slip * p.friction_radius), 0.0, driveline.umax[2]))


#: allocate(B, v, W, umin, umax) -> u inside the box
Allocate = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class SpeedStartupController:
    """Pure speed control of the start-up (7.1): (7.4) with an allocator, lock-up phase (7.12)-(7.15).

    Parameters
    ----------
    driveline : the plant (parameters, bounds, (1.9), (1.13)).
    allocate : ``allocate(B, v, W, umin, umax) -> u`` for the slipping clutch, e.g. WPINV (7.7) or DA
        with the nullspace modification (7.8)-(7.11). Commands outside the box are clipped.
    nullspace_step : ``nullspace_step(u0, N, W, umin, umax) -> (u, alpha, x)``, the step (7.14)-(7.15)
        of the lock-up phase (``solvers.direct.nullspace_modification``).
    reference : :class:`SpeedReference`.
    weights : :class:`StartupWeights` (7.7); the lock-up phase uses its top-left 2 x 2 block (7.14).
    poles : closed-loop eigenvalues of (7.4) (-10, -13 in the thesis).
    lock_delta, lock_min_force : delta_lock and F_min of (7.25) for the locked clutch.
    sync_time : time (s) the lock-up phase takes to close a 1 rad/s slip (:func:`synchronising_force`).
    sync_tol : speed difference (rad/s) counted as synchronous (the plant's lock tolerance).
    Tload : the driving resistance the (1.9) estimate assumes.

    Called as ``controller(t, x) -> (u, info)`` (the :func:`workbench.simulate.simulate` form), once per
    sample and in time order (it remembers whether the speeds have met). Phases:

    * speed matching, until the speeds meet after Tstart (``|w1 - w2| <= sync_tol`` or a sign change
      since the last sample): u from ``allocate`` with B of (7.2);
    * lock-up (7.1.3), from the first synchronisation on: the state controller is not switched
      (appendix B); B's last column is zero there, so u0 = [v1, v2] (7.13), then (7.14)-(7.15). The
      clutch force comes from the estimate (1.9), not from the allocation: F_lock (7.25) once locked,
      and, while the clutch still slips (the ICE overshot an open clutch and the speeds crossed), the
      synchronising force (:func:`synchronising_force`): slip torque = (1.9) plus a part that vanishes
      with the slip, so the slip always closes and the slip torque (1.7) meets the locked torque (1.9)
      at the lock, with no step of Teff.
      The thesis states the (1.9) force for the locked clutch only; using (1.9) from the
      synchronisation on is our reading of its lock-up phase. A clutch force from the allocation there
      bites at whatever the nullspace step (7.9) asks for B(w) of the crossed speeds, closes the slip
      fast and locks with a Teff step of J1 J2 / (J1 + J2) times the relative acceleration; 7.2's
      transition force (7.24) would leave a step of (delta_trans - 1) |Tc_bar|.
    """

    def __init__(self, driveline: HEVDriveline, allocate: Allocate, nullspace_step: Callable,
                 reference: SpeedReference, *, weights: StartupWeights | None = None, poles=(-10.0, -13.0),
                 lock_delta: float = 1.5, lock_min_force: float = 100.0, sync_time: float = 0.05,
                 sync_tol: float = 1e-3, Tload: float = 0.0) -> None:
        if not callable(allocate) or not callable(nullspace_step):
            raise ArgumentTypeError("allocate, nullspace_step: expected callables")
        self.driveline, self.allocate, self.nullspace_step = driveline, allocate, nullspace_step
        self.reference = reference
        self.weights = StartupWeights() if weights is None else weights
        self.law = SpeedStateController.design(driveline.params, poles)
        if _finite("lock_delta", lock_delta) < 1:
            raise InvalidValueError(f"lock_delta: expected >= 1 (7.25), got {lock_delta}")
        self.lock_delta, self.lock_min_force = lock_delta, _positive("lock_min_force", lock_min_force)
        self.sync_time, self.sync_tol = _positive("sync_time", sync_time), _positive("sync_tol", sync_tol)
        self.Tload = _finite("Tload", Tload)
        self.umin, self.umax = driveline.umin, driveline.umax
        self.synchronised = False  # the speeds have met after Tstart: the lock-up phase has begun
        self._slip_prev: float | None = None

    def _update_synchronised(self, t: float, slip: float) -> bool:
        """Latch the lock-up phase once the speeds meet after Tstart (within sync_tol or crossed)."""
        crossed = self._slip_prev is not None and slip * self._slip_prev <= 0.0
        self._slip_prev = slip
        if t >= self.reference.t_start and (abs(slip) <= self.sync_tol or crossed):
            self.synchronised = True
        return self.synchronised

    def _lockup_force(self, x, locked: bool, torques) -> float:
        """Fax of the lock-up phase from (1.9): (7.25) when locked, synchronising while the clutch still slips."""
        if locked:
            return lock_force(self.driveline, x, self.lock_delta, self.lock_min_force, self.Tload)
        return synchronising_force(self.driveline, x, self.sync_time, torques, self.Tload)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        x = _state(x)
        w1, w2 = x[3], x[4]
        r = self.reference(t)
        v = self.law(x[3:], r)
        W = self.weights.matrix(w1, w2, t, self.reference.t_start)
        locked = abs(w1 - w2) <= LOCK_TOL
        if self._update_synchronised(t, w1 - w2) or locked:
            u0 = np.clip(v, self.umin[:2], self.umax[:2])  # B# v of (7.13), inside the box
            torques, alpha, _ = self.nullspace_step(u0, np.array([[1.0], [-1.0]]), W[:2, :2],
                                                    self.umin[:2], self.umax[:2])
            u = np.append(torques, self._lockup_force(x, locked, torques))
        else:
            B = virtual_input_matrix(self.driveline, w1, w2)
            u, alpha = np.asarray(self.allocate(B, v, W, self.umin, self.umax), dtype=float), float("nan")
        u = np.clip(u, self.umin, self.umax)
        return u, {"v1": v[0], "v2": v[1], "r1": r[0], "r2": r[1], "locked": float(locked),
                   "lockup_phase": float(self.synchronised or locked), "alpha_lock": alpha,
                   "W_ice": W[0, 0], "W_clutch": W[2, 2]}


# --- combined torque and speed control (7.2) ---------------------------------------------------------


@dataclass(frozen=True)
class DynamicAllocatorParams:
    """Table 7.3 (``c11 ... K``), the locked weights of (7.30) and the force factors of (7.24)-(7.25).

    ``delta_trans`` > 1 makes the slipping clutch transmit a little more than (1.9), so the speed
    difference keeps closing during the transition (at exactly 1 it would stay constant);
    ``delta_lock``, ``f_min``: (7.25). These three are our choices (the thesis names, not gives, them).
    """

    c11: float = 10000.0
    c12: float = 9750.0
    t_lag: float = 0.4
    c2: float = 200.0
    c31: float = 10000.0
    c32: float = 9999.0
    eps_lock: float = 1e-4
    eps_trans: float = 3.0
    K: float = 1.0
    w_lock: tuple[float, float] = (100.0, 200.0)
    delta_trans: float = 1.1
    delta_lock: float = 1.5
    f_min: float = 100.0

    def __post_init__(self) -> None:
        for name in ("c11", "c12", "c2", "c31", "c32", "eps_lock", "eps_trans", "K", "delta_trans", "delta_lock",
                     "f_min"):
            _positive(name, getattr(self, name))
        if _finite("t_lag", self.t_lag) < 0:
            raise InvalidValueError(f"t_lag: expected >= 0, got {self.t_lag}")
        if self.c12 >= self.c11 or self.c32 >= self.c31:
            raise InvalidValueError("c12 < c11 and c32 < c31 are needed for positive weights (7.30)")
        if self.eps_lock >= self.eps_trans:
            raise InvalidValueError(f"eps_lock: expected < eps_trans (7.27), got {self.eps_lock} >= {self.eps_trans}")
        if len(self.w_lock) != 2 or min(self.w_lock) <= 0:
            raise InvalidValueError(f"w_lock: expected two positive weights, got {self.w_lock}")

    def phase(self, slip: float) -> str:
        """The case of (7.27)-(7.30) for the speed difference ``slip = w1 - w2``."""
        if abs(slip) <= self.eps_lock:
            return "lock"
        return "transition" if abs(slip) <= self.eps_trans else "slip"

    def weight(self, phase: str, t: float, t_start: float) -> np.ndarray:
        """W of (7.30) as a 3 x 3 matrix; in the two locked-side cases the Fax entry is 1 (N has no Fax part)."""
        ice = self.c11 - self.c12 * _step(t, t_start + self.t_lag)
        if phase == "lock":
            return np.diag([*self.w_lock, 1.0])
        if phase == "transition":
            return np.diag([ice, self.c2, 1.0])
        return np.diag([ice, self.c2, self.c31 - self.c32 * _step(t, t_start)])


def startup_nullspace(driveline: HEVDriveline, phase: str, sign: float) -> np.ndarray:
    """N of (7.28) as a (3, 1) unit column: Nr(P*_slip(s)) (7.17), or Nr(P*_lock) (7.19) padded with Fax 0.

    ``sign`` = sign(w1 - w2), -1 or 1 (the ICE side slower or faster). Orientation (the allocator state
    is one scalar through every case): the slip basis has a positive
    Fax part; the lock basis has the sign of the slip basis' ICE part for ``sign``, so a positive
    state lowers the ICE torque in both.
    """
    N_slip = driveline.dc_gain_nullspace("slip", sign=sign)[:, :1]
    N_slip = N_slip * np.sign(N_slip[2, 0])
    if phase == "slip":
        return N_slip
    N_lock = driveline.dc_gain_nullspace("lock")[:, :1]
    N_lock = N_lock * np.sign(N_lock[0, 0]) * np.sign(N_slip[0, 0])
    return np.vstack([N_lock, [[0.0]]])


@dataclass(frozen=True)
class PIGains:
    """Gains of Fig 7.9's controllers (our tuning; the thesis gives none).

    Speed (7.21): ``yc1 = ki xs + kp |w1| es`` with ``es = w1 - w2 sigma(Tstart)`` (7.20); es < 0
    while the ICE is slower, so both gains are negative (a positive ICE torque demand). Torque: a PI
    ``T2c = kp_torque e + ki_torque int e`` on ``e = Tref - Teff``.
    """

    ki: float = -2.0
    kp: float = -0.005
    kp_torque: float = 2.0
    ki_torque: float = 100.0

    def __post_init__(self) -> None:
        if _finite("ki", self.ki) >= 0 or _finite("kp", self.kp) > 0:
            raise InvalidValueError("ki < 0 and kp <= 0 are needed (7.21): es < 0 must demand a positive ICE torque")
        if _finite("kp_torque", self.kp_torque) < 0 or _finite("ki_torque", self.ki_torque) <= 0:
            raise InvalidValueError("kp_torque >= 0 and ki_torque > 0 are needed")


@dataclass(frozen=True)
class TorqueReference:
    """The driver's torque demand on Teff: constant ``level`` (Fig 7.10), plus ``amplitude`` sin(2 pi f t)
    from ``t_vary`` on (Fig 7.11; the thesis shows its variable reference only as a plot)."""

    level: float = 50.0
    amplitude: float = 0.0
    frequency: float = 0.5
    t_vary: float = 0.5

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        varying = np.where(t >= self.t_vary, np.sin(2 * np.pi * self.frequency * (t - self.t_vary)), 0.0)
        return self.level + self.amplitude * varying


class DynamicStartupController:
    """Combined torque and speed control with the dynamic allocator (Fig 7.9, (7.20)-(7.30)).

    Parameters
    ----------
    driveline : the plant.
    allocator : the integrator (7.29) and output map ``u = yc + N xa``: called as
        ``allocator(yc, W=W, N=N) -> result`` with ``result.u`` inside the box (e.g.
        ``solvers.dynamic.NullspaceAllocator`` sampled at ``dt`` with K of Table 7.3); its scalar state
        is ``allocator.w`` and ``allocator.reset(w)`` sets it.
    torque_reference : the driver's demand on Teff (callable of t).
    t_start : Tstart: the speed reference steps from 0 to w2 (7.20).
    dt : the controllers' sample time (the PI integrators are forward Euler).
    params : :class:`DynamicAllocatorParams`; gains : :class:`PIGains`; Tload : for the (1.9) estimate.
    T2_init : the torque integrator's initial value (the stationary EM torque, so the run starts steady).

    Cases (7.27): slip (``|w1 - w2| > eps_trans``) u = N xa + yc_s with yc_s = [T1c, T2c, 0] (7.22);
    transition u = [N xa; F_trans] + yc_l and lock u = [N xa; F_lock] + yc_l, yc_l = [0, T2c, 0]
    (7.26). The speed controller is off (output 0, integrator held) in the last two. When N changes
    (7.28), the allocator state is re-set to the least-squares value keeping the ICE and EM commands
    of the previous sample (our choice: the thesis' single state would otherwise jump the torques).
    """

    def __init__(self, driveline: HEVDriveline, allocator, torque_reference: Callable, *, t_start: float = 1.0,
                 dt: float = 1e-3, params: DynamicAllocatorParams | None = None, gains: PIGains | None = None,
                 Tload: float = 0.0, T2_init: float = 0.0) -> None:
        if not callable(allocator) or not callable(torque_reference):
            raise ArgumentTypeError("allocator, torque_reference: expected callables")
        self.driveline, self.allocator, self.torque_reference = driveline, allocator, torque_reference
        self.t_start, self.dt = _finite("t_start", t_start), _positive("dt", dt)
        self.params = DynamicAllocatorParams() if params is None else params
        self.gains = PIGains() if gains is None else gains
        self.Tload = _finite("Tload", Tload)
        self.umin, self.umax = driveline.umin, driveline.umax
        self.speed_integral = 0.0
        self.torque_integral = _finite("T2_init", T2_init) / self.gains.ki_torque
        self._bases = {(phase, sign): startup_nullspace(driveline, phase, sign)
                       for phase in ("slip", "transition", "lock") for sign in (-1.0, 1.0)}
        self._N: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None

    def effective_torque(self, x) -> float:
        """Teff (1.6) from the state: slipping (1.7) or, with equal speeds, the locked torque (1.10)."""
        T1, T2, Fax, w1, w2 = x
        if abs(w1 - w2) <= LOCK_TOL:
            return T2 + self.driveline.locked_torque(T1, T2, w1, Fax, self.Tload)
        return T2 + self.driveline.clutch_torque_slip(Fax, float(np.sign(w1 - w2)))

    def _speed_command(self, t: float, x, active: bool) -> float:
        """(7.20)-(7.21); 0 and the integrator held when the speed controller is off."""
        if not active:
            return 0.0
        es = x[3] - x[4] * _step(t, self.t_start)
        self.speed_integral += self.dt * es
        return self.gains.ki * self.speed_integral + self.gains.kp * abs(x[3]) * es

    def _torque_command(self, t: float, x) -> float:
        error = float(self.torque_reference(t)) - self.effective_torque(x)
        self.torque_integral += self.dt * error
        return self.gains.kp_torque * error + self.gains.ki_torque * self.torque_integral

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        x = _state(x)
        slip = x[3] - x[4]
        phase = self.params.phase(slip)
        T1c = self._speed_command(t, x, phase == "slip")
        T2c = self._torque_command(t, x)
        yc = np.array([T1c, T2c, 0.0])
        N = self._bases[phase, -1.0 if slip <= 0 else 1.0]
        if self._N is not None and self._u_prev is not None and not np.array_equal(N, self._N):
            keep = self._u_prev[:2] - yc[:2]  # the ICE and EM commands of the last sample
            self.allocator.reset(np.linalg.lstsq(N[:2], keep, rcond=None)[0])
        self._N = N
        W = self.params.weight(phase, t, self.t_start)
        u = np.array(self.allocator(yc, W=W, N=N).u, dtype=float)
        if phase == "lock":
            u[2] = lock_force(self.driveline, x, self.params.delta_lock, self.params.f_min, self.Tload)
        elif phase == "transition":
            u[2] = transition_force(self.driveline, x, self.params.delta_trans, self.Tload)
        u = np.clip(u, self.umin, self.umax)
        self._u_prev = u
        return u, {"T1c": T1c, "T2c": T2c, "Tref": float(self.torque_reference(t)), "xa": float(self.allocator.w[0]),
                   "phase": {"slip": 0.0, "transition": 1.0, "lock": 2.0}[phase]}


# --- start-up metrics ----------------------------------------------------------------------------------


def startup_metrics(result, demand, *, t_start: float, commands, umin, umax, sample: int = 1,
                    jerk_window: float = 0.01) -> dict:
    """Figures of merit of one start-up run (a :class:`workbench.simulate.SimulationResult` of the plant).

    ``demand``: the driver's torque demand at ``result.t``; ``commands``: the controller's commands
    (one row per controller sample, before the plant's saturation); ``sample``: plant steps per
    controller sample. Returned (times in s, torques in N m):

    * ``t_sync``: first time from ``t_start`` on with ``w1 >= w2`` or the clutch locked (synchronous
      speed); ``t_lock``: first time the clutch is locked; ``sync_duration``/``startup_duration`` their
      distance from ``t_start``; ``locked_at_end``;
    * ``teff_peak_deviation`` (at ``teff_peak_deviation_time``)/``teff_rms_deviation``: of Teff (1.6)
      from the demand, from ``t_start`` on;
    * ``peak_jerk`` (N m/s): the largest |dTeff/dt| between controller samples (a jump of Teff at a
      mode change counts as jump / controller period); ``peak_jerk_window``: the largest
      |Teff(t + h) - Teff(t)| / h over ``jerk_window`` = h seconds (what a driveline filtering on that
      time scale feels: a short step of a few N m weighs less than a fast swing of tens of N m);
      ``teff_step_at_lock``: the jump of Teff in the plant step where the clutch first locks;
    * ``clutch_torque_variation`` (N m): the total variation sum |dTc| from ``t_start`` on;
      ``clutch_torque_peak_rate`` (N m/s): the largest |dTc/dt| between controller samples from
      ``t_start`` on (how smooth the clutch torque is: the variation is mostly the swing every start-up
      makes, from pulling the ICE up to passing its torque on); ``slip_energy`` (J): the integral of
      |Tc (w1 - w2)|; ``mode_changes``;
      ``command_violation``: the largest excess of a command over its bound (0: every command inside (7.1)); ``status``.
    """
    from problems.hev import mode_changes

    t, x, y = result.t, result.x, result.y
    names = list(result.output_names)
    teff, tc = y[:, names.index("Teff")], y[:, names.index("Tc")]
    modes = np.asarray(result.mode, dtype=object)
    locked = modes == "lock"
    after = t >= t_start
    synced = after & ((x[:, 3] >= x[:, 4]) | locked)
    t_sync = float(t[np.argmax(synced)]) if synced.any() else float("nan")
    first_lock = int(np.argmax(locked)) if locked.any() else -1
    t_lock = float(t[first_lock]) if locked.any() else float("nan")
    deviation = (teff - np.asarray(demand, dtype=float))[after]
    teff_sampled = teff[::max(int(sample), 1)]
    period = (t[1] - t[0]) * max(int(sample), 1) if t.size > 1 else float("nan")
    jerk = np.abs(np.diff(teff_sampled)) / period if teff_sampled.size > 1 else np.zeros(1)
    h = max(int(round(jerk_window / (t[1] - t[0]))), 1) if t.size > 1 else 1
    swing = np.abs(teff[h:] - teff[:-h]) / (h * (t[1] - t[0])) if t.size > h else np.zeros(1)
    tc_sampled = tc[after][::max(int(sample), 1)]
    tc_rate = np.abs(np.diff(tc_sampled)) / period if tc_sampled.size > 1 else np.zeros(1)
    power = np.abs(tc * (x[:, 3] - x[:, 4]))
    commands = np.asarray(commands, dtype=float).reshape(-1, 3)
    violation = np.maximum(commands - np.asarray(umax), np.asarray(umin) - commands).max(initial=-np.inf)
    return {
        "status": result.status,
        "t_sync": t_sync, "t_lock": t_lock,
        "sync_duration": t_sync - t_start, "startup_duration": t_lock - t_start,
        "locked_at_end": bool(locked[-1]),
        "teff_peak_deviation": float(np.abs(deviation).max(initial=0.0)),
        "teff_peak_deviation_time": float(t[after][np.argmax(np.abs(deviation))]) if deviation.size else float("nan"),
        "teff_rms_deviation": float(np.sqrt(np.mean(deviation**2))) if deviation.size else float("nan"),
        "peak_jerk": float(jerk.max(initial=0.0)),
        "peak_jerk_window": float(swing.max(initial=0.0)),
        "teff_step_at_lock": float(abs(teff[first_lock] - teff[first_lock - 1])) if first_lock > 0 else float("nan"),
        "clutch_torque_variation": float(np.abs(np.diff(tc[after])).sum()),
        "clutch_torque_peak_rate": float(tc_rate.max(initial=0.0)),
        "slip_energy": float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t))),
        "mode_changes": mode_changes(modes),
        "command_violation": float(max(violation, 0.0)),
        "finite": bool(np.isfinite(x).all() and np.isfinite(y).all()),
    }
