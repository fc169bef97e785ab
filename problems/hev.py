"""HEV driving shaft with a slipping/locked clutch and PT1 actuators (thesis 1.2, chapter 7).

Physics (section 1.2, simulated in chapter 7 with the parameters of Table 7.1):

* shafts (1.5): ``J1 w1' = T1 - Tfr1(w1) - Tc``, ``J2 w2' = T2 - Tfr2(w2) + Tc - Tload``, with the
  speed-proportional friction ``Tfr_i = k_i w_i`` of section 1.2.4 (Table 7.1 gives k1, k2);
* slipping clutch (1.7): ``Tc = mu_slip r_a n_s Fax sign(w1 - w2)``;
* locked clutch (1.8)-(1.11): the torque ``Tc_bar`` (1.9) keeping ``w1 = w2``, transmitted while
  ``|Tc_bar| <= Tc_max = mu_stick r_a n_s Fax``; one speed following (1.11);
* PT1 actuators (1.12) for T1, T2 and Fax; bounds (7.1); effective torque (1.6) ``Teff = T2 + Tc``.

Control-oriented models as :class:`workbench.model.Model` instances (``HEVDriveline.model(name)``):
``"speed"`` (1.14), ``"speed_actuators"`` (1.15), ``"virtual"`` (7.3), ``"slip"`` (7.16),
``"lock"`` (7.18); the simulation plants ``"plant_slip"`` and ``"plant_lock"`` ((1.5)-(1.12) in one
mode each, switched by :class:`ClutchModeLogic` in :meth:`HEVDriveline.simulate`).

Choices where the thesis is terse (each tested):

* (7.16b) prints the second output row as ``[0 1 -mu_slip 0 0]``; with (1.6) and (1.7) the effective
  torque is ``T2 + mu(w) Fax``, so we use ``[0 1 mu(w) 0 0]``; this is also what reproduces the
  dc gain (7.17).  (7.17) writes ``mu_slip`` for ``mu_slip r_a n_s`` (the notation of (1.13)); for
  Table 7.1 ``r_a n_s = 1`` and both readings agree numerically.
* (7.18a) prints ``T1, T2`` in the actuator rows; they are the time constants ``tau1, tau2``.
* The dc gains are derived from the models (``-C A^-1 B`` of the exact linearisation), not typed in;
  the tests compare them with the printed closed forms (1.16), (7.17), (7.19).
* Mode logic (:class:`ClutchModeLogic`), evaluated once per fixed simulation step: slip -> lock when
  the speed difference is within ``tol`` or changed sign during the step, and ``|Tc_bar| <= Tc_max``;
  the speeds are then set to their common, momentum-conserving value ``(J1 w1 + J2 w2)/(J1 + J2)``.
  lock -> slip when ``|Tc_bar| > Tc_max``, slipping in the direction ``sign(Tc_bar)`` (the side that
  pulls runs ahead).  Against chattering, after unlocking the clutch may lock again only once the
  speed difference has left the tolerance band or changed sign ("armed").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from workbench.errors import ArgumentTypeError, BoundsError, InvalidValueError, NonFiniteError, UnknownNameError
from workbench.model import Model, ModelBuilder, check_vector, parameter_set
from workbench.simulate import SimulationResult, saturate_commands, simulate

__all__ = [
    "HEVParams",
    "HEVDriveline",
    "ClutchModeLogic",
    "mode_changes",
    "hev_model",
    "MODEL_NAMES",
]

MODEL_NAMES = ("speed", "speed_actuators", "virtual", "slip", "lock", "plant_slip", "plant_lock")

_PARAM_UNITS = {
    "J1": "kg m^2",
    "J2": "kg m^2",
    "k1": "kg m^2/s",
    "k2": "kg m^2/s",
    "tau1": "s",
    "tau2": "s",
    "tau_ax": "s",
    "mu_slip": "-",
    "mu_stick": "-",
    "r_a": "m",
    "n_s": "-",
}


@dataclass(frozen=True)
class HEVParams:
    """Driving shaft parameters, Table 7.1 (``tau_ax`` is the table's tau3), bounds (7.1).

    ``umin``/``umax`` bound the commands ``[T1 (N m), T2 (N m), Fax (N)]``.
    """

    J1: float = 0.25
    J2: float = 0.2
    k1: float = 0.5
    k2: float = 0.5
    tau1: float = 0.12
    tau2: float = 0.05
    tau_ax: float = 0.01
    mu_slip: float = 0.2
    mu_stick: float = 0.3
    r_a: float = 0.125
    n_s: float = 8.0
    umin: tuple[float, float, float] = (0.0, -250.0, 0.0)
    umax: tuple[float, float, float] = (140.0, 250.0, 3000.0)

    def __post_init__(self) -> None:
        for name in _PARAM_UNITS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ArgumentTypeError(f"HEVParams.{name}: expected a real number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise NonFiniteError(f"HEVParams.{name}: expected a finite value, got {value}")
        for name in ("J1", "J2", "tau1", "tau2", "tau_ax", "r_a", "n_s"):
            if getattr(self, name) <= 0:
                raise InvalidValueError(f"HEVParams.{name}: expected > 0, got {getattr(self, name)}")
        for name in ("k1", "k2", "mu_slip", "mu_stick"):
            if getattr(self, name) < 0:
                raise InvalidValueError(f"HEVParams.{name}: expected >= 0, got {getattr(self, name)}")
        if self.mu_stick < self.mu_slip:
            raise InvalidValueError(f"HEVParams: expected mu_stick >= mu_slip, got {self.mu_stick} < {self.mu_slip}")
        umin = check_vector("HEVParams.umin", self.umin, 3)
        umax = check_vector("HEVParams.umax", self.umax, 3)
        if np.any(umin > umax):
            raise BoundsError(f"HEVParams: umin > umax at indices {np.flatnonzero(umin > umax).tolist()}")
        object.__setattr__(self, "umin", tuple(float(v) for v in umin))
        object.__setattr__(self, "umax", tuple(float(v) for v in umax))

    @property
    def friction_radius(self) -> float:
        """``r_a n_s``: torque per unit axial force and friction coefficient (1.7), (1.8)."""
        return self.r_a * self.n_s

    def values(self) -> dict[str, float]:
        """The scalar parameters by name (the bounds excluded)."""
        return {name: float(getattr(self, name)) for name in _PARAM_UNITS}


def _params(params) -> HEVParams:
    return parameter_set(HEVParams, params, "HEV")


def _sign(value: float) -> float:
    return float(np.sign(value))


class HEVDriveline:
    """The HEV driving shaft of section 1.2 with the parameters of Table 7.1.

    Parameters
    ----------
    params : None, dict or HEVParams
        None for Table 7.1; a dict overrides single values of it.
    """

    def __init__(self, params=None) -> None:
        self.params = _params(params)
        self._values = self.params.values()  # plain floats for the per-step mode logic
        self._models: dict = {}

    # --- bounds and scalar relations --------------------------------------------------------------

    @property
    def umin(self) -> np.ndarray:
        """Lower command bounds (7.1a) ``[T1, T2, Fax]``."""
        return np.array(self.params.umin)

    @property
    def umax(self) -> np.ndarray:
        """Upper command bounds (7.1b) ``[T1, T2, Fax]``."""
        return np.array(self.params.umax)

    def mu(self, sign: float) -> float:
        """``mu(w) = mu_slip r_a n_s sign(w1 - w2)`` (1.13), for a given sign."""
        return self.params.mu_slip * self.params.friction_radius * _check_sign(sign)

    def clutch_torque_slip(self, Fax: float, sign: float) -> float:
        """Transmitted torque of the slipping clutch (1.7)."""
        return self.mu(sign) * float(Fax)

    def clutch_torque_max(self, Fax: float) -> float:
        """Largest torque the locked clutch holds (1.8)."""
        return self.params.mu_stick * self.params.friction_radius * float(Fax)

    def locked_torque_demand(self, T1: float, T2: float, omega1: float, omega2: float | None = None,
                             Tload: float = 0.0) -> float:
        """The torque ``Tc_bar`` (1.9) that keeps both speeds equal (friction ``k_i omega_i``).

        ``omega2`` defaults to ``omega1`` (locked clutch).
        """
        omega2 = omega1 if omega2 is None else omega2
        return float(_locked_demand(self._values, T1, T2, omega1, omega2, Tload))

    def locked_torque(self, T1: float, T2: float, omega: float, Fax: float, Tload: float = 0.0) -> float:
        """Torque transmitted in locked mode (1.10): ``Tc_bar`` limited to ``+-Tc_max``."""
        demand = self.locked_torque_demand(T1, T2, omega, omega, Tload)
        limit = self.clutch_torque_max(Fax)
        return demand if abs(demand) <= limit else _sign(demand) * limit

    @staticmethod
    def effective_torque(T2: float, Tc: float) -> float:
        """Effective torque entering the transmission (1.6)."""
        return float(T2) + float(Tc)

    # --- symbolic models --------------------------------------------------------------------------

    def model(self, name: str):
        """The named model (see module docstring) as a :class:`workbench.model.Model`, built once."""
        if name not in MODEL_NAMES:
            raise UnknownNameError(f"name: unknown HEV model {name!r}; expected one of {list(MODEL_NAMES)}")
        if name not in self._models:
            self._models[name] = _BUILDERS[name](self.params)
        return self._models[name]

    def input_matrix(self, omega) -> np.ndarray:
        """``B_u1(omega)`` of (1.14) (2 x 3), derived from the model ``"speed"``."""
        return np.asarray(self.model("speed").input_matrix(check_vector("omega", omega, 2)), dtype=float)

    def dc_gain(self, kind: str, sign: float | None = None) -> np.ndarray:
        """Dc-gain matrix ``lim_{s->0} C (sI - A)^-1 B`` derived from the model's linearisation.

        Parameters
        ----------
        kind : {"slip", "lock", "speed"}
            ``"slip"``: (7.17) of model (7.16), 2 x 3, outputs ``[w1, Teff]``; ``"lock"``: (7.19) of
            model (7.18), 1 x 2, output ``Teff``; ``"speed"``: (1.16) of model (1.15), 2 x 3, outputs
            ``[w1, w2]``.
        sign : {-1, 0, 1}
            ``sign(w1 - w2)``; required for "slip" and "speed", not accepted for "lock".
        """
        if kind == "lock":
            if sign is not None:
                raise ArgumentTypeError("dc_gain: 'sign' is not used for kind='lock'")
            return _dc_gain(self.model("lock"), np.zeros(3))
        if kind not in ("slip", "speed"):
            raise UnknownNameError(f"kind: expected 'slip', 'lock' or 'speed', got {kind!r}")
        if sign is None:
            raise ArgumentTypeError(f"dc_gain: kind={kind!r} needs sign=sign(omega1 - omega2)")
        s = _check_sign(sign)
        # the models use sign(w1 - w2) of the state: linearise where it has the requested value
        x = np.array([0.0, 0.0, 0.0, s, 0.0])
        return _dc_gain(self.model("slip" if kind == "slip" else "speed_actuators"), x)

    def dc_gain_nullspace(self, kind: str, sign: float | None = None) -> np.ndarray:
        """Orthonormal basis of ``N_r(P*)`` (columns): weak input redundancy when not empty."""
        return scipy.linalg.null_space(self.dc_gain(kind, sign=sign))

    # --- hybrid simulation ------------------------------------------------------------------------

    def clutch_demand(self, x, Tload: float = 0.0) -> tuple[float, float]:
        """``(Tc_bar (1.9), Tc_max (1.8))`` at the plant state ``x = [T1, T2, Fax, w1, w2]``."""
        T1, T2, Fax, w1, w2 = check_vector("x", x, 5)
        return self.locked_torque_demand(T1, T2, w1, w2, Tload), self.clutch_torque_max(Fax)

    def hybrid_plant(self) -> dict[str, Model]:
        """Plant (1.5)-(1.12) per clutch mode: ``"slip+"``/``"slip-"`` (slip direction +1/-1) and ``"lock"``."""
        slip = self.model("plant_slip")
        return {"slip+": slip.with_defaults({"s_slip": 1.0}), "slip-": slip.with_defaults({"s_slip": -1.0}),
                "lock": self.model("plant_lock")}

    def simulate(self, x0, t_end: float, dt: float, *, controller=None, controller_dt=None, u0=None,
                 mode: str | None = None, tol: float = 1e-3, Tload: float = 0.0, method: str = "rk4",
                 substeps: int = 1, compiled: bool = False) -> SimulationResult:
        """Fixed-step simulation of the driving shaft with the clutch mode logic (1.5)-(1.12).

        Runs :func:`workbench.simulate.simulate` on :meth:`hybrid_plant` with a
        :class:`ClutchModeLogic` as its ``switch``. Commands (controller output or ``u0``) are
        saturated to the bounds (7.1), as real actuators do. ``x0 = [T1, T2, Fax, w1, w2]``;
        ``result.mode`` holds the clutch mode per sample; the initial ``mode`` defaults to slipping
        in the direction of ``sign(w1 - w2)`` ("slip+" for equal speeds). ``compiled=True`` steps
        with generated, compiled C (see :func:`workbench.simulate.simulate`).
        """
        x0 = check_vector("x0", x0, 5)
        if mode is None:
            mode = "slip-" if x0[3] < x0[4] else "slip+"
        saturate = lambda u: np.clip(check_vector("u", u, 3), self.umin, self.umax)
        controller, u0 = saturate_commands(saturate, controller, u0)
        logic = ClutchModeLogic(self, tol=tol, Tload=Tload)
        return simulate(self.hybrid_plant(), x0, t_end, dt, controller=controller, controller_dt=controller_dt,
                        u0=u0, p={"Tload": float(Tload)}, method=method, substeps=substeps, mode=mode,
                        switch=logic, compiled=compiled)


def mode_changes(modes) -> int:
    """Number of clutch mode changes in a sequence of modes (e.g. ``SimulationResult.mode``)."""
    modes = list(modes)
    return sum(a != b for a, b in zip(modes, modes[1:]))


class ClutchModeLogic:
    """Clutch transitions (1.8)-(1.10) as the ``switch`` hook of :func:`workbench.simulate.simulate`.

    Called before each step with ``(t, x, u, mode)``; returns ``(mode, x)``. Rules (module
    docstring): slip -> lock when the speed difference is within ``tol`` (rad/s) or changed sign
    during the last step, the clutch is armed, and ``|Tc_bar| <= Tc_max``; the speeds are set to their
    common momentum-conserving value. lock -> slip when ``|Tc_bar| > Tc_max``, in the direction
    ``sign(Tc_bar)``; the clutch is re-armed once the speed difference leaves the band or changes sign.
    A crossing without locking flips the slip direction. Stateful (previous state, armed flag):
    use one instance per simulation.
    """

    def __init__(self, driveline: HEVDriveline, *, tol: float = 1e-3, Tload: float = 0.0) -> None:
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol <= 0:
            raise InvalidValueError(f"tol: expected a finite value > 0, got {tol!r}")
        if not math.isfinite(float(Tload)):
            raise NonFiniteError(f"Tload: expected a finite value, got {Tload!r}")
        self.driveline, self.tol, self.Tload = driveline, float(tol), float(Tload)
        self.armed = True
        self._slip_prev: float | None = None

    def _common_speed(self, x: np.ndarray) -> float:
        """Speed of the locked shafts that conserves the angular momentum ``J1 w1 + J2 w2``."""
        p = self.driveline.params
        return (p.J1 * x[3] + p.J2 * x[4]) / (p.J1 + p.J2)

    def __call__(self, t: float, x, u, mode: str) -> tuple[str, np.ndarray]:
        x = check_vector("x", x, 5).copy()
        if mode not in ("slip+", "slip-", "lock"):
            raise UnknownNameError(f"mode: expected 'slip+', 'slip-' or 'lock', got {mode!r}")
        slip = x[3] - x[4]
        slip_prev, self._slip_prev = self._slip_prev, slip
        if mode == "lock" and slip != 0.0:  # e.g. a locked start from unequal speeds: one DOF
            x[3] = x[4] = self._common_speed(x)
            slip = self._slip_prev = 0.0
        demand, limit = self.driveline.clutch_demand(x, self.Tload)
        if mode == "lock":
            if abs(demand) > limit:
                self.armed = False
                return ("slip+" if demand > 0 else "slip-"), x
            return mode, x
        sign = 1.0 if mode == "slip+" else -1.0
        crossed = slip_prev is not None and slip * slip_prev < 0  # the speeds met during the last step
        within = abs(slip) <= self.tol
        self.armed = self.armed or not within or crossed
        if self.armed and (within or crossed) and abs(demand) <= limit:
            x[3] = x[4] = self._common_speed(x)
            self._slip_prev = 0.0
            return "lock", x
        if slip * sign < 0:
            return ("slip+" if slip > 0 else "slip-"), x
        return mode, x


def _check_sign(sign) -> float:
    try:
        s = float(sign)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"sign: expected -1, 0 or 1, got {sign!r}") from exc
    if s not in (-1.0, 0.0, 1.0):
        raise InvalidValueError(f"sign: expected -1, 0 or 1, got {sign!r}")
    return s


# --- model builders --------------------------------------------------------------------------------


def _mu(q: dict, sign):
    """``mu(w)`` (1.13) of the parameter symbols ``q``."""
    return q["mu_slip"] * q["r_a"] * q["n_s"] * sign


def _shaft_rates(q: dict, T1, T2, Tc, w1, w2, Tload=0.0):
    """Shaft accelerations (1.5) with speed-proportional friction."""
    return (T1 - q["k1"] * w1 - Tc) / q["J1"], (T2 - q["k2"] * w2 + Tc - Tload) / q["J2"]


def _locked_demand(q: dict, T1, T2, w1, w2, Tload):
    """Clutch torque (1.9) keeping ``w1 = w2``, friction ``k_i w_i``."""
    J1, J2 = q["J1"], q["J2"]
    return (T1 * J2 - q["k1"] * w1 * J2 - T2 * J1 + q["k2"] * w2 * J1 + Tload * J1) / (J1 + J2)


def _pt1(tau: float, state, command):
    """PT1 actuator (1.12)."""
    return (command - state) / tau


def _dc_gain(model: Model, x0: np.ndarray) -> np.ndarray:
    """``-C A^-1 B`` from the model's exact linearisation at ``x0`` (inputs zero)."""
    A, B = model.linearize(x0, np.zeros(model.nu))
    C = model.output_matrix(x0)
    return -C @ np.linalg.solve(A, B)


def _declare(b: ModelBuilder, p: HEVParams, names) -> dict:
    """Declare the physical parameters ``names`` with Table 7.1 defaults (``p``)."""
    return {n: b.parameter(n, getattr(p, n), _PARAM_UNITS[n]) for n in names}


_SHAFT = ("J1", "J2", "k1", "k2", "mu_slip", "r_a", "n_s")
_ACT = ("tau1", "tau2", "tau_ax")


def _speed_model(p: HEVParams) -> Model:
    """Model (1.14): shaft speeds driven directly by ``[T1, T2, Fax]``; ``B_u1(w)`` is its input matrix."""
    b = ModelBuilder("hev_speed", "HEV driving shaft, slipping clutch, ideal actuators (1.14)")
    w1, w2 = b.state("w1", "rad/s"), b.state("w2", "rad/s")
    T1, T2, Fax = b.input("T1", "N m"), b.input("T2", "N m"), b.input("Fax", "N")
    q = _declare(b, p, _SHAFT)
    Tc = _mu(q, ca.sign(w1 - w2)) * Fax
    d1, d2 = _shaft_rates(q, T1, T2, Tc, w1, w2)
    return b.build({"w1": d1, "w2": d2})


def _actuated_slip(p: HEVParams, name: str, description: str, teff_output: bool) -> Model:
    """Models (1.15) and (7.16): PT1 actuators (1.12) feeding the slipping shaft (1.5), (1.7)."""
    b = ModelBuilder(name, description)
    T1, T2, Fax = b.state("T1", "N m"), b.state("T2", "N m"), b.state("Fax", "N")
    w1, w2 = b.state("w1", "rad/s"), b.state("w2", "rad/s")
    T1c, T2c, Faxc = b.input("T1c", "N m"), b.input("T2c", "N m"), b.input("Faxc", "N")
    q = _declare(b, p, _SHAFT + _ACT)
    Tc = _mu(q, ca.sign(w1 - w2)) * Fax
    d1, d2 = _shaft_rates(q, T1, T2, Tc, w1, w2)
    f = {"T1": _pt1(q["tau1"], T1, T1c), "T2": _pt1(q["tau2"], T2, T2c), "Fax": _pt1(q["tau_ax"], Fax, Faxc),
         "w1": d1, "w2": d2}
    outputs = {"w1": w1, "Teff": T2 + Tc} if teff_output else {"w1": w1, "w2": w2}
    return b.build(f, outputs=outputs, output_units={"w1": "rad/s", "w2": "rad/s", "Teff": "N m"})


def _virtual_model(p: HEVParams) -> Model:
    """Model (7.3): the redundancy-free speed model with the virtual controls of (7.2)."""
    b = ModelBuilder("hev_virtual", "HEV shaft speeds driven by the virtual controls v = B u (7.2), (7.3)")
    w1, w2 = b.state("w1", "rad/s"), b.state("w2", "rad/s")
    v1, v2 = b.input("v1", "N m"), b.input("v2", "N m")
    q = _declare(b, p, ("J1", "J2", "k1", "k2"))
    return b.build({"w1": (v1 - q["k1"] * w1) / q["J1"], "w2": (v2 - q["k2"] * w2) / q["J2"]})


def _lock_model(p: HEVParams) -> Model:
    """Model (7.18): locked clutch, PT1 torque actuators, one shaft speed (1.11), output Teff."""
    b = ModelBuilder("hev_lock", "HEV driving shaft with locked clutch (7.18)")
    T1, T2, w = b.state("T1", "N m"), b.state("T2", "N m"), b.state("w", "rad/s")
    T1c, T2c = b.input("T1c", "N m"), b.input("T2c", "N m")
    q = _declare(b, p, ("J1", "J2", "k1", "k2", "tau1", "tau2"))
    J = q["J1"] + q["J2"]
    Tc_bar = _locked_demand(q, T1, T2, w, w, 0.0)
    f = {"T1": _pt1(q["tau1"], T1, T1c), "T2": _pt1(q["tau2"], T2, T2c),
         "w": (T1 + T2 - (q["k1"] + q["k2"]) * w) / J}
    return b.build(f, outputs={"Teff": T2 + Tc_bar}, output_units={"Teff": "N m"})


def _plant(p: HEVParams, mode: str) -> Model:
    """Simulation plant (1.5)-(1.12) in one clutch mode; state ``[T1, T2, Fax, w1, w2]`` in both.

    "slip": (1.5) with (1.7), the slip direction a parameter ``s_slip`` set by the mode logic (so
    the right-hand side is smooth within a step). "lock": both speeds follow (1.11) (the clutch
    transmits (1.9); :class:`ClutchModeLogic` leaves the mode before (1.10) saturates).
    Parameter ``Tload`` is the driving resistance of (1.5b).
    """
    b = ModelBuilder(f"hev_plant_{mode}", f"HEV driving shaft (1.5)-(1.12), clutch {mode}ping"
                     if mode == "slip" else "HEV driving shaft (1.5)-(1.12), clutch locked")
    T1, T2, Fax = b.state("T1", "N m"), b.state("T2", "N m"), b.state("Fax", "N")
    w1, w2 = b.state("w1", "rad/s"), b.state("w2", "rad/s")
    T1c, T2c, Faxc = b.input("T1c", "N m"), b.input("T2c", "N m"), b.input("Faxc", "N")
    q = _declare(b, p, _SHAFT + _ACT)
    Tload = b.parameter("Tload", 0.0, "N m", "driving resistance on the EM shaft (1.5b)")
    if mode == "slip":
        s = b.parameter("s_slip", 1.0, "-", "slip direction sign(w1 - w2) held by the mode logic")
        Tc = _mu(q, s) * Fax
        d1, d2 = _shaft_rates(q, T1, T2, Tc, w1, w2, Tload)
    else:
        Tc = _locked_demand(q, T1, T2, w1, w2, Tload)
        d1 = d2 = (T1 + T2 - q["k1"] * w1 - q["k2"] * w2 - Tload) / (q["J1"] + q["J2"])
    f = {"T1": _pt1(q["tau1"], T1, T1c), "T2": _pt1(q["tau2"], T2, T2c), "Fax": _pt1(q["tau_ax"], Fax, Faxc),
         "w1": d1, "w2": d2}
    return b.build(f, outputs={"w1": w1, "w2": w2, "Tc": Tc, "Teff": T2 + Tc},
                   output_units={"w1": "rad/s", "w2": "rad/s", "Tc": "N m", "Teff": "N m"})


_BUILDERS: dict = {
    "speed": _speed_model,
    "speed_actuators": lambda p: _actuated_slip(p, "hev_speed_actuators", "HEV shaft with PT1 actuators (1.15)",
                                                teff_output=False),
    "virtual": _virtual_model,
    "slip": lambda p: _actuated_slip(p, "hev_slip", "HEV shaft, slipping clutch, outputs w1 and Teff (7.16)",
                                     teff_output=True),
    "lock": _lock_model,
    "plant_slip": lambda p: _plant(p, "slip"),
    "plant_lock": lambda p: _plant(p, "lock"),
}


def hev_model() -> Model:
    """Model (1.14), whose input matrix is the state-dependent ``B_u1(w)``: the ``workbench.models`` entry.

    (The other models generate the same way: ``generate_model_code(HEVDriveline().model(name), dir)``.)
    """
    return HEVDriveline().model("speed")
