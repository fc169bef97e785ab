"""hover-comparison: control allocation vs LQR vs MPC for the hover's attitude (section 8.6, Table 8.10).

Three controllers on the SAME references and the SAME plant, the full nonlinear hover (8.23) at 1 ms
(RK4, voltages held over the step, 0 <= U_i <= 4 V (8.30)); every loop is run by
:func:`problems.hover_control.closed_loop`, so integration, start state and divergence test are shared:

* **CA**: Super-Twisting control (8.32)-(8.36) with the allocation method ``ca_method`` (default
  ERPINV13, the best method of the thesis' Table 8.6 by summed e_abs on both references), built by
  :func:`studies.hover_allocation.build_controller` exactly as in hover-allocation (encoders, D(z),
  thrust voltage ``ca_u0`` = 2 V), 1 kHz.
* **LQR**: the design of hover-lqr (linearisation at u0 = 1.5 V, weights (8.60), :func:`workbench.lqr.lqr`)
  with the law (8.59) u = u_e - K (x - x_e) + V (r - y_e) clipped to (8.30), 1 kHz, on the true state (as
  hover-lqr runs it).
* **MPC**: configuration 1 (Table 8.7) of :func:`problems.hover_mpc.hover_mpc` with its
  :class:`workbench.mpc.MPCController`, EPA as the QP solver (hot start, the options of hover-mpc),
  every Ts = 80 ms on the true state with the yaw-rate floor of hover-mpc, the reference known over the
  horizon (r at t_k + j Ts, j = 1..np); squared voltages clipped to 0..16 V^2.
* ``measurement = "encoders"`` feeds LQR and MPC the encoder measurement of section 8.3.6 as well (default
  "own": each controller as its study runs it).

References: the sine and square references of hover-allocation
(:func:`studies.hover_allocation.reference`; amplitudes and periods are config keys with its defaults).
The thesis ran LQR only on smaller references (8.4.2); here all three get the same ones.

Measured per (controller, reference):

* e_abs (8.51) per angle in degrees, mean |r(t_j) - y(t_j)| over the 1 kHz samples, and its sum;
* actuator effort: RMS of the four voltages over the run and the share of 1 ms steps in which a voltage is
  within :data:`SATURATION_TOL` of 0 or 4 V;
* computation: CPU time of the loop's thread (``time.thread_time``; wall time with perf_counter beside it)
  around every controller call in the loop (CA: measurement + Super-Twisting +
  B_u(x^) + allocation; LQR: the law; MPC: QP data, QP solve by EPA, plan; the 79 held steps between
  two MPC samples are not controller samples). Median / 99th percentile / max per controller sample, and
  the load, controller seconds per simulated second (comparable across sample times). The first call is
  excluded (caches; EPA's compiled core is warmed up before the loop);
* tuning parameters (:func:`tuning_parameters`): diagonal weights and scalar design constants that a user
  sets, counted as the thesis counts them in 8.6.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

import problems.hover  # noqa: F401  (imported before problems.hover_mpc: the two modules import each other)
from problems.hover import VOLTAGE_BOUNDS, Hover
from problems.hover_control import DEFAULT_GAINS, ControlStep, EncoderMeasurement, LoopLog, closed_loop
from problems.hover_mpc import THRUST_VOLTAGE, hover_mpc
from studies import hover_allocation, hover_lqr
from studies.hover_mpc import EPA_OPTIONS
from workbench.errors import InvalidValueError, UnknownNameError
from workbench.lqr import lqr
from workbench.mpc import MPCController

NAME = "hover-comparison"
CONTROLLERS = ("CA", "LQR", "MPC")
REFERENCES = hover_allocation.SCENARIOS
ANGLES = ("phi", "theta", "psi")
MEASUREMENTS = ("own", "encoders")
#: A voltage within this distance (V) of 0 or 4 V counts as saturated (MPC's QP returns 1e-13 V^2, not 0).
SATURATION_TOL = 1e-3
#: Table 8.10 of the thesis: criterion -> words for (CA, LQR, MPC).
THESIS_TABLE_8_10 = {
    "performance": ("high", "low", "high"),
    "parameter tuning effort": ("low / medium", "low", "high"),
    "complexity of implementation": ("medium", "very low", "medium"),
    "computational effort": ("low", "very low", "high"),
}
#: Tuning parameters of each allocation method (the thesis: zero for DA and NINV, seven for WLA with
#: diagonal weights); the Super-Twisting controllers add nine.
ALLOCATOR_PARAMETERS: dict[str, tuple[int, str]] = {
    "TA": (0, "none (fixed matrix (8.50))"), "WPINV": (4, "diagonal actuator weight W"),
    "NINV": (0, "none"), "DA": (0, "none"), "RPINV": (4, "diagonal actuator weight W"),
    "ERPINV12": (6, "diagonal W (4) and the two-entry priority list"),
    "ERPINV23": (6, "diagonal W (4) and the two-entry priority list"),
    "ERPINV13": (6, "diagonal W (4) and the two-entry priority list"),
    "WLS": (7, "diagonal W_u (4) and W_v (3)"), "EPA": (7, "diagonal W_u (4) and W_v (3)"),
    "SLS": (7, "diagonal W_u (4) and W_v (3)"), "DYNAMIC": (8, "diagonal W1 (4) and W2 (4)"),
}

_DEFAULTS = hover_allocation.Config()
_LQR = hover_lqr.Config()


@dataclass
class Config:
    t_end: float = 6.0
    dt: float = 1e-3
    controllers: list[str] = field(default_factory=lambda: list(CONTROLLERS))
    references: list[str] = field(default_factory=lambda: list(REFERENCES))
    ca_method: str = field(default="ERPINV13", metadata={"help": "allocation method of the CA controller "
                                                                 "(a hover-allocation label)"})
    ca_u0: float = _DEFAULTS.u0
    lqr_u0: float = _LQR.u0
    lqr_q: list[float] = field(default_factory=lambda: [float(q) for q in _LQR.q])
    lqr_r: float = _LQR.r
    mpc_configuration: int = 1
    yaw_rate_floor: float = 0.06
    measurement: str = field(default="own", metadata={"help": "'own': CA with encoders + D(z), LQR and MPC on the "
                                                              "true state (as their studies); 'encoders': all three"})
    epa_options: dict[str, float] = field(default_factory=lambda: dict(EPA_OPTIONS))
    sine_amplitude_deg: list[float] = field(default_factory=lambda: list(_DEFAULTS.sine_amplitude_deg))
    sine_period: float = _DEFAULTS.sine_period
    square_amplitude_deg: list[float] = field(default_factory=lambda: list(_DEFAULTS.square_amplitude_deg))
    square_period: float = _DEFAULTS.square_period
    log_every: int = 10


def validate(config: Config) -> None:
    for key, allowed in (("controllers", CONTROLLERS), ("references", REFERENCES)):
        unknown = sorted(set(getattr(config, key)) - set(allowed))
        if unknown:
            raise InvalidValueError(f"config key {key!r}: unknown {unknown}; expected entries of {list(allowed)}")
    if config.ca_method not in hover_allocation.METHODS:
        raise InvalidValueError(f"config key 'ca_method': expected one of {list(hover_allocation.METHODS)}, "
                         f"got {config.ca_method!r}")
    if config.measurement not in MEASUREMENTS:
        raise InvalidValueError(f"config key 'measurement': expected one of {MEASUREMENTS}, got {config.measurement!r}")
    if len(config.lqr_q) != 6:
        raise InvalidValueError(f"config key 'lqr_q': expected the six diagonal entries of Q, got {config.lqr_q}")


def tasks(config: Config) -> Iterable[dict]:
    validate(config)
    for reference in config.references:
        for controller in config.controllers:
            yield {"id": f"{reference}-{controller}", "controller": controller, "reference": reference,
                   "t_end": config.t_end, "dt": config.dt, "ca_method": config.ca_method, "ca_u0": config.ca_u0,
                   "lqr_u0": config.lqr_u0, "lqr_q": list(config.lqr_q), "lqr_r": config.lqr_r,
                   "mpc_configuration": config.mpc_configuration, "yaw_rate_floor": config.yaw_rate_floor,
                   "measurement": config.measurement,
                   "epa_options": dict(config.epa_options),
                   "amplitude_deg": list(getattr(config, f"{reference}_amplitude_deg")),
                   "period": getattr(config, f"{reference}_period"), "log_every": config.log_every}


# --- controllers in the closed_loop protocol: reset(x0), __call__(x, r, dr, ddr) -> ControlStep -------------


def _step(U: np.ndarray) -> ControlStep:
    """A ControlStep of a controller without virtual controls (v, achieved not defined: NaN)."""
    nan = np.full(3, np.nan)
    saturated = bool(((U <= VOLTAGE_BOUNDS[0]) | (U >= VOLTAGE_BOUNDS[1])).any())
    return ControlStep(U=U, v=nan, achieved=nan, saturated=saturated, allocation_time=0.0)


class LQRController:
    """The LQR of hover-lqr: designed on the linearisation (8.56)-(8.58) at u0 with Q = diag(q), R = r I
    (8.60); law (8.59) u = u_e - K (x - x_e) + V (r - y_e), clipped to (8.30)."""

    def __init__(self, u0: float, q, r: float, plant: Hover) -> None:
        A, B, C = plant.linearize_at_equilibrium(u0)
        self.design = lqr(A, B, np.diag(q), r * np.eye(4), C=C)
        self.x_e, self.u_e = plant.x_equilibrium, np.full(4, float(u0))
        self.y_e = self.x_e[:3]
        self.K, self.V = np.asarray(self.design.K), np.asarray(self.design.V)

    def reset(self, x0) -> None:
        """Static law: nothing to reset."""

    def __call__(self, x, r, dr, ddr) -> ControlStep:
        u = self.u_e - self.K @ (x - self.x_e) + self.V @ (r - self.y_e)                  # (8.59)
        return _step(np.clip(u, *VOLTAGE_BOUNDS))                                          # (8.30)


class MPCHold:
    """The MPC every Ts on the 1 ms loop: a new input at every Ts-th call, held in between.

    Inputs are squared voltages (problems.hover_mpc); the reference over the horizon is r(t_k + j Ts),
    j = 1..np, of the same reference function the loop tracks. The state the MPC linearises at has
    its yaw rate raised to ``yaw_rate_floor`` in magnitude, as in hover-mpc (a model linearised at
    dpsi = 0 has the yaw friction pole of -104 1/s and never starts a yaw rotation).
    """

    def __init__(self, controller: MPCController, signals, dt: float, yaw_rate_floor: float) -> None:
        self.controller, self.mpc, self.signals = controller, controller.mpc, signals
        self.dt, self.floor = float(dt), float(yaw_rate_floor)
        self.hold = int(round(self.mpc.Ts / self.dt))
        if self.hold < 1 or abs(self.hold * self.dt - self.mpc.Ts) > 1e-9:
            raise InvalidValueError(f"dt: the MPC sample time {self.mpc.Ts} s must be a multiple of dt = {dt} s")
        self._lo, self._hi = float(self.mpc.umin[0]), float(self.mpc.umax[0])
        self.reset(None)

    def reset(self, x0) -> None:
        self.controller.reset()
        self.k, self.u = 0, np.full(4, THRUST_VOLTAGE**2)
        self.sample_calls: list[int] = []
        self.solve_times: list[float] = []
        self.data_times: list[float] = []
        self.iterations: list[int] = []

    def _linearisation_state(self, x: np.ndarray) -> np.ndarray:
        if self.floor > 0 and abs(x[5]) < self.floor:
            x = x.copy()
            x[5] = self.floor if x[5] >= 0 else -self.floor
        return x

    def __call__(self, x, r, dr, ddr) -> ControlStep:
        if self.k % self.hold == 0:
            t = self.k * self.dt
            preview = self.signals(t + self.mpc.Ts * np.arange(1, self.mpc.np + 1))[0]
            u = self.controller.step(self._linearisation_state(np.asarray(x, dtype=float)), self.u, preview)
            self.u = np.clip(u, self._lo, self._hi)
            info = self.controller.last
            self.sample_calls.append(self.k)
            self.solve_times.append(info.solve_time)
            self.data_times.append(info.build_time)
            self.iterations.append(info.iterations)
        self.k += 1
        return _step(np.sqrt(self.u))


class Measured:
    """A true-state controller fed the encoder measurement of section 8.3.6 (quantised angles, D(z) rates)
    instead, as the CA controller is."""

    def __init__(self, inner, dt: float) -> None:
        self.inner, self.measurement = inner, EncoderMeasurement(dt)

    def reset(self, x0) -> None:
        self.measurement.reset(x0)
        self.inner.reset(x0)

    def __call__(self, x, r, dr, ddr) -> ControlStep:
        return self.inner(self.measurement(x), r, dr, ddr)


class Timed:
    """A controller whose every call is timed: ``times`` (perf_counter, wall) and ``cpu_times``
    (thread_time: this thread's CPU, which other jobs on a shared machine do not inflate)."""

    def __init__(self, inner) -> None:
        self.inner, self.times, self.cpu_times = inner, [], []

    def reset(self, x0) -> None:
        self.inner.reset(x0)
        self.times, self.cpu_times = [], []

    def __call__(self, x, r, dr, ddr) -> ControlStep:
        start, start_cpu = time.perf_counter(), time.thread_time()
        out = self.inner(x, r, dr, ddr)
        self.cpu_times.append(time.thread_time() - start_cpu)
        self.times.append(time.perf_counter() - start)
        return out


def build(spec: dict, plant: Hover, signals):
    """The controller of a task spec (closed_loop protocol) and its sample time (s)."""
    name = spec["controller"]
    if name == "CA":
        return hover_allocation.build_controller(spec["ca_method"], spec["ca_u0"]), spec["dt"]
    if name == "LQR":
        return LQRController(spec["lqr_u0"], spec["lqr_q"], spec["lqr_r"], plant), spec["dt"]
    if name == "MPC":
        mpc = hover_mpc(spec["mpc_configuration"])
        options = spec["epa_options"]
        # one throwaway solve: loading EPA's compiled core is not a controller step
        MPCController(mpc, solver="epa", **options).step(plant.x_equilibrium, np.full(4, THRUST_VOLTAGE**2),
                                                          signals(mpc.Ts * np.arange(1, mpc.np + 1))[0])
        controller = MPCController(mpc, solver="epa", policy="send", **options)
        return MPCHold(controller, signals, spec["dt"], spec["yaw_rate_floor"]), mpc.Ts
    raise UnknownNameError(f"controller: expected one of {CONTROLLERS}, got {name!r}")


# --- metrics ----------------------------------------------------------------------------------------------


def tracking_error(log: LoopLog) -> np.ndarray:
    """e_abs (8.51) per angle in degrees: (1/N) sum_j |r_i(t_j) - y_i(t_j)| over the logged samples."""
    return np.degrees(np.abs(log.reference - log.x[:, :3]).mean(axis=0))


def actuator_effort(U: np.ndarray) -> dict:
    """RMS of all voltages (V), RMS per motor, and the share of steps with a voltage within
    :data:`SATURATION_TOL` of a limit of (8.30)."""
    U = np.asarray(U, dtype=float)
    lo, hi = VOLTAGE_BOUNDS
    at_limit = ((U <= lo + SATURATION_TOL) | (U >= hi - SATURATION_TOL)).any(axis=1)
    return {"rms_voltage": float(np.sqrt(np.mean(U**2))),
            "rms_voltage_per_motor": np.sqrt(np.mean(U**2, axis=0)).tolist(),
            "saturated_share": float(at_limit.mean()), "voltage_range": [float(U.min()), float(U.max())],
            "non_finite_voltages": int((~np.isfinite(U)).any(axis=1).sum())}


def step_times(times, sample_calls, sample_time: float, dt: float) -> dict:
    """Controller time per sample (us: median, p99, max; the first sample excluded), its largest share
    of the sample time, and the load (controller seconds per simulated second, in ms/s; all calls
    of the loop of step dt, held steps included, so it is comparable across sample times; the first call
    excluded)."""
    times = np.asarray(times, dtype=float)
    samples = times[np.asarray(sample_calls, dtype=int)]
    timed = samples[1:] if samples.size > 1 else samples
    us = timed * 1e6
    return {"sample_time_s": sample_time, "samples": int(samples.size),
            "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()),
            "share_of_sample_time_max": float(timed.max() / sample_time),
            "load_ms_per_s": 1e3 * float(times[1:].sum()) / (times.size * dt)}


def tuning_parameters(spec: dict) -> tuple[int, str]:
    """Number of tuning parameters of a task's controller and what was counted (section 8.6's counting:
    diagonal weighting matrices, horizons, limits and scalar gains; operating points are not counted)."""
    name = spec["controller"]
    if name == "CA":
        count, what = ALLOCATOR_PARAMETERS[spec["ca_method"]]
        return 9 + count, f"Super-Twisting c, lambda, alpha per angle (9) + {spec['ca_method']}: {what} ({count})"
    if name == "LQR":
        return len(spec["lqr_q"]) + 4, f"diagonal Q ({len(spec['lqr_q'])}) and R (4) of (8.60)"
    mpc = hover_mpc(spec["mpc_configuration"])
    limits = 2 * len(mpc.bounded_outputs)
    varying = mpc.np * mpc.ny + 2 * mpc.nc * mpc.nu + 3 + limits + 1
    constant = mpc.ny + 2 * mpc.nu + 3 + limits + 1
    return varying, (f"diagonal Q over np ({mpc.np} x {mpc.ny}), R_u and R_delta over nc (2 x {mpc.nc} x "
                     f"{mpc.nu}), 3 horizons, {limits} output limits, gamma; {constant} if the weights are kept "
                     "constant over the horizons")


def per_step_work(spec: dict, controller) -> str:
    """What one controller sample computes (the implementation-complexity criterion, in operations)."""
    if spec["controller"] == "CA":
        return (f"encoder quantisation + D(z) (3 angles), Super-Twisting (3 axes), B_u(x^) (3 x 4), "
                f"{spec['ca_method']} on 4 inputs / 3 virtual controls")
    if spec["controller"] == "LQR":
        K, V = controller.K, controller.V
        return f"K (4 x 6) and V (4 x 3) matrix-vector products: {K.size + V.size} multiply-adds, clipping"
    mpc = controller.mpc
    return (f"relinearise and discretise (8.64)-(8.74), condensed QP data (8.104), QP of {mpc.n_variables} "
            f"variables / {mpc.n_inequalities} inequalities by EPA")


# --- tasks ------------------------------------------------------------------------------------------------


def run_task(spec: dict) -> dict:
    start = time.perf_counter()
    plant = Hover()
    signals = hover_allocation.reference(spec["reference"], spec["amplitude_deg"], spec["period"], plant.equilibrium)
    inner, sample_time = build(spec, plant, signals)
    fed = Measured(inner, spec["dt"]) if spec["measurement"] == "encoders" and spec["controller"] != "CA" else inner
    controller = Timed(fed)
    log = closed_loop(controller, signals, spec["t_end"], dt=spec["dt"], plant=plant)
    e_abs = tracking_error(log)
    effort = actuator_effort(log.U)
    if isinstance(inner, MPCHold):
        calls = inner.sample_calls
    else:
        calls = list(range(len(controller.times)))
    timing = {**step_times(controller.cpu_times, calls, sample_time, spec["dt"]),
              "wall": step_times(controller.times, calls, sample_time, spec["dt"]),
              "loop_wall_s": log.wall_time, "task_s": 0.0}
    extra = {}
    if isinstance(inner, MPCHold):
        solve = np.asarray(inner.solve_times[1:] or inner.solve_times) * 1e6
        data = np.asarray(inner.data_times[1:] or inner.data_times) * 1e6
        timing.update({"qp_solve_median_us": float(np.median(solve)), "qp_solve_max_us": float(solve.max()),
                       "qp_data_median_us": float(np.median(data))})
        extra = {"infeasible_steps": inner.controller.infeasible_steps, "mpc_steps": inner.controller.steps,
                 "median_iterations": float(np.median(inner.iterations))}
    elif spec["controller"] == "CA":
        alloc = log.allocation_time[1:] * 1e6
        alloc_cpu = log.allocation_cpu_time[1:] * 1e6
        timing.update({"allocation_median_us": float(np.median(alloc)), "allocation_max_us": float(alloc.max()),
                       "allocation_cpu_median_us": float(np.median(alloc_cpu)),
                       "allocation_cpu_max_us": float(alloc_cpu.max())})
        extra = {"fallbacks": log.fallbacks}
    count, counted = tuning_parameters(spec)
    keep = slice(0, log.steps, spec["log_every"])
    timing["task_s"] = time.perf_counter() - start
    return {"id": spec["id"], "controller": spec["controller"], "reference": spec["reference"],
            "label": label(spec), "e_abs_deg": e_abs.tolist(), "e_abs_sum_deg": float(e_abs.sum()),
            **effort, "diverged": log.diverged, "diverged_at": log.diverged_at, "steps": log.steps,
            "tuning_parameters": count, "tuning_counted": counted, "per_step_work": per_step_work(spec, inner),
            **extra, "t": log.t[keep].tolist(), "y_deg": np.degrees(log.x[keep, :3]).tolist(),
            "r_deg": np.degrees(log.reference[keep]).tolist(), "U": log.U[keep].tolist(), "timing": timing}


def label(spec: dict) -> str:
    return {"CA": f"CA ({spec['ca_method']})", "LQR": "LQR",
            "MPC": f"MPC (config {spec['mpc_configuration']}, EPA)"}[spec["controller"]]


# --- report -----------------------------------------------------------------------------------------------


def _performance(rec: dict) -> str:
    text = f"{rec['e_abs_sum_deg']:.2f}"
    return text + (f" (diverged at {rec['diverged_at']:.2f} s)" if rec["diverged"] else "")


def _table_8_10(by: dict, controllers: list[str], references: list[str]) -> list[dict]:
    def row(criterion: str, measure: str, value) -> dict:
        out = {"criterion": criterion, "measured": measure}
        for c in controllers:
            first = next(by[r, c] for r in references if (r, c) in by)
            out[first["label"]] = value(c)
        out["thesis"] = "; ".join(f"{c}: {w}" for c, w in zip(CONTROLLERS, THESIS_TABLE_8_10[criterion]))
        return out

    def per_reference(fmt):
        return lambda c: "; ".join(f"{r}: {fmt(by[r, c])}" for r in references if (r, c) in by)

    any_rec = {c: next(by[r, c] for r in references if (r, c) in by) for c in controllers}
    return [
        row("performance", "sum of e_abs (8.51) [deg]", per_reference(_performance)),
        row("parameter tuning effort", "number of tuning parameters", lambda c: str(any_rec[c]["tuning_parameters"])),
        row("complexity of implementation", "work per controller sample", lambda c: any_rec[c]["per_step_work"]),
        row("computational effort", "median / max CPU time per sample [us] (sample time)",
            per_reference(lambda rec: f"{rec['timing']['median_us']:.0f} / {rec['timing']['max_us']:.0f} "
                                      f"({rec['timing']['sample_time_s'] * 1e3:g} ms)")),
        row("computational effort", "load [controller CPU ms per simulated s]",
            per_reference(lambda rec: f"{rec['timing']['load_ms_per_s']:.1f}")),
    ]


def _detail_rows(by: dict) -> list[dict]:
    rows = []
    for (r, _), rec in sorted(by.items()):
        e, tm = rec["e_abs_deg"], rec["timing"]
        rows.append({"reference": r, "controller": rec["label"], **{f"e_abs {a} [deg]": round(x, 3)
                                                                   for a, x in zip(ANGLES, e)},
                     "sum [deg]": round(rec["e_abs_sum_deg"], 3), "RMS U [V]": round(rec["rms_voltage"], 3),
                     "saturated steps": f"{100 * rec['saturated_share']:.1f} %",
                     "U range [V]": f"{rec['voltage_range'][0]:.2f}..{rec['voltage_range'][1]:.2f}",
                     "sample [ms]": tm["sample_time_s"] * 1e3, "median wall [us]": round(tm["wall"]["median_us"], 1),
                     "median CPU [us]": round(tm["median_us"], 1),
                     "p99 CPU [us]": round(tm["p99_us"], 1), "max CPU [us]": round(tm["max_us"], 1),
                     "load CPU [ms/s]": round(tm["load_ms_per_s"], 2),
                     "QP solve median, wall [us]": round(tm.get("qp_solve_median_us", float("nan")), 1),
                     "QP solve max, wall [us]": round(tm.get("qp_solve_max_us", float("nan")), 1),
                     "allocator median, wall [us]": round(tm.get("allocation_median_us", float("nan")), 1),
                     "allocator max, wall [us]": round(tm.get("allocation_max_us", float("nan")), 1),
                     "allocator median / max, CPU [us]": (f"{tm['allocation_cpu_median_us']:.1f} / "
                                                          f"{tm['allocation_cpu_max_us']:.1f}"
                                                          if "allocation_cpu_median_us" in tm else "-"),
                     "diverged": "no" if not rec["diverged"] else f"at {rec['diverged_at']:.2f} s",
                     "MPC infeasible steps": (f"{rec['infeasible_steps']}/{rec['mpc_steps']}"
                                              if "mpc_steps" in rec else "-")})
    return rows


def _tuning_rows(by: dict, controllers: list[str]) -> list[dict]:
    rows = []
    for c in controllers:
        rec = next((v for (_, cc), v in sorted(by.items()) if cc == c), None)
        if rec is not None:
            rows.append({"controller": rec["label"], "tuning parameters": rec["tuning_parameters"],
                         "what was counted": rec["tuning_counted"]})
    return rows


def _angles_figure(plt, by: dict, reference: str, controllers: list[str]):
    present = [c for c in controllers if (reference, c) in by]
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    data = []
    for c in present:
        rec = by[reference, c]
        t, y = np.asarray(rec["t"]), np.asarray(rec["y_deg"])
        for i, ax in enumerate(axes):
            ax.plot(t, y[:, i], lw=0.9, label=f"{rec['label']} (e_abs {rec['e_abs_deg'][i]:.2f} deg)")
        data += [{"controller": c, "t": float(t[k]), **{f"{a}_deg": float(y[k, i]) for i, a in enumerate(ANGLES)}}
                 for k in range(t.size)]
    if present:
        rec = by[reference, present[0]]
        r = np.asarray(rec["r_deg"])
        for i, ax in enumerate(axes):
            ax.plot(rec["t"], r[:, i], "k--", lw=0.8, label="reference")
            ax.set_ylabel(f"{ANGLES[i]} [deg]")
            ax.legend(fontsize=7, loc="best")
        data += [{"controller": "reference", "t": float(rec["t"][k]),
                  **{f"{a}_deg": float(r[k, i]) for i, a in enumerate(ANGLES)}} for k in range(r.shape[0])]
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"CA vs LQR vs MPC, {reference} reference, full nonlinear plant (8.23)")
    fig.tight_layout()
    return fig, data


def _agreement(by: dict, controllers: list[str], references: list[str]) -> list[str]:
    if not set(CONTROLLERS) <= set(controllers):
        return ["Agreement with Table 8.10: needs all three controllers in one run."]
    notes = []
    for r in references:
        if not all((r, c) in by for c in CONTROLLERS):
            continue
        e = {c: by[r, c]["e_abs_sum_deg"] for c in CONTROLLERS}
        worst = max(e, key=e.get)
        diverged = [c for c in CONTROLLERS if by[r, c]["diverged"]]
        verdict = "agrees" if worst == "LQR" else "does not agree"
        notes.append(f"**Performance, {r}**: summed e_abs CA {e['CA']:.2f}, LQR {e['LQR']:.2f}, MPC {e['MPC']:.2f} "
                     f"deg; the worst is {worst}, which {verdict} with the thesis (CA high, LQR low, MPC high); "
                     f"MPC / CA = {e['MPC'] / e['CA']:.2f} (the thesis: comparable)"
                     + (f"; diverged (angle error > 60 deg, run stopped): {', '.join(diverged)}" if diverged else "")
                     + ".")
    first = {c: next(by[r, c] for r in references if (r, c) in by) for c in CONTROLLERS}
    n = {c: first[c]["tuning_parameters"] for c in CONTROLLERS}
    notes.append(f"**Tuning**: {n['CA']} parameters for CA, {n['LQR']} for LQR, {n['MPC']} for MPC; the thesis counts "
                 "9 + (0..7) for CA, 10 for LQR and 393 (19 with constant weights) for MPC configuration 1, "
                 "and rates them low / medium, low, high: " + ("the same order." if n["LQR"] <= n["CA"] < n["MPC"]
                                                               else "a different order."))
    def mean(key: str) -> dict:
        return {c: float(np.mean([by[r, c]["timing"][key] for r in references if (r, c) in by])) for c in CONTROLLERS}

    per_sample, load, p99 = mean("median_us"), mean("load_ms_per_s"), mean("p99_us")
    sample_order, load_order = sorted(CONTROLLERS, key=per_sample.get), sorted(CONTROLLERS, key=load.get)
    notes.append(f"**Computation** (means over the references): median CPU time per controller sample LQR "
                 f"{per_sample['LQR']:.0f} us, CA {per_sample['CA']:.0f} us, MPC {per_sample['MPC']:.0f} us; the "
                 f"order {' < '.join(sample_order)} "
                 + ("agrees with" if sample_order == ["LQR", "CA", "MPC"] else "differs from")
                 + " the thesis (very low, low, high). Per simulated second (load) it is "
                 f"{' < '.join(load_order)} ({', '.join(f'{c} {load[c]:.0f} ms/s' for c in load_order)}): MPC "
                 f"runs only every {first['MPC']['timing']['sample_time_s'] * 1e3:g} ms, which is how the thesis "
                 f"affords it. CA at 1 kHz takes {per_sample['CA']:.0f} us median and {p99['CA']:.0f} us at the 99th "
                 "percentile of its 1 ms budget here (interpreted Python; the thesis' claim is that every CA method "
                 "runs at the LQR's 1 kHz). Timings come from a machine shared with other jobs: compare ratios.")
    notes.append("**Implementation**: the thesis' verdict (LQR very low, CA and MPC medium) is about the effort of "
                 "writing the code, which a run cannot measure; the table lists the work per sample instead. LQR's "
                 "two matrix-vector products are clearly the least, in line with 'very low'; CA (a chain of small "
                 "steps and a 3 x 4 allocation) and MPC (relinearisation, condensing and a QP) are not ordered by it.")
    return notes


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["reference"], r["controller"]): r for r in records}
    references = [r for r in REFERENCES if any(k[0] == r for k in by)]
    controllers = [c for c in CONTROLLERS if any(k[1] == c for k in by)]
    figures = {f"angles-{r}": _angles_figure(plt, by, r, controllers) for r in references}
    g = DEFAULT_GAINS
    notes = [
        f"Plant: full nonlinear hover (8.23), RK4 at {config.dt * 1e3:g} ms, {config.t_end:g} s per run, voltages "
        "0..4 V (8.30). References of hover-allocation: " + "; ".join(
            f"{r}: amplitudes (phi, theta, psi) = {getattr(config, f'{r}_amplitude_deg')} deg (theta in antiphase), "
            f"period {getattr(config, f'{r}_period'):g} s" for r in references) + ".",
        f"CA: Super-Twisting (c = {g.c}, lambda = {g.lam}, alpha = {g.alpha}) with {config.ca_method} "
        f"(the config key ca_method; default ERPINV13, the thesis' best by Table 8.6), u0 = {config.ca_u0} V. "
        f"LQR: Q = diag({config.lqr_q}), R = {config.lqr_r} I, designed at u0 = {config.lqr_u0} V. MPC: configuration "
        f"{config.mpc_configuration} (Table 8.7), EPA with {config.epa_options}, reference known over the horizon, "
        f"yaw-rate floor {config.yaw_rate_floor} rad/s in the linearisation state.",
        ("Measurement: all three controllers see the encoder measurement (8192 counts/rev, D(z))."
         if config.measurement == "encoders" else
         "Measurement: CA sees the encoders (quantised angles, D(z) rates) as in hover-allocation; LQR and MPC the "
         "true state, as in their studies (config key measurement = 'encoders' feeds all three the encoders)."),
        f"Actuator effort depends on each study's thrust: CA allocates about u0 = {config.ca_u0} V, LQR is designed "
        f"at {config.lqr_u0} V and MPC's thrust term asks for four times ({THRUST_VOLTAGE} V)^2, so compare RMS "
        "voltages with that in mind; MPC's QP puts rotors at their lower bound for most of the run.",
        "e_abs (8.51) against the continuous reference at every 1 ms sample for all three controllers. Saturated = "
        f"share of 1 ms steps with a voltage within {SATURATION_TOL} V of 0 or 4 V. Time per sample: CPU time of the "
        "loop's thread (thread_time) around each controller call (MPC: only its 80 ms samples), first sample "
        "excluded; the detail table adds the wall-clock median (on a loaded machine a step of a few ms is "
        "pre-empted by other jobs, so MPC's wall time exceeds its CPU time many times, while 0.1 ms steps rarely "
        "are). Load = all controller CPU time / simulated time.",
        *_agreement(by, controllers, references),
    ]
    table_8_10 = _table_8_10(by, controllers, references)
    tables = {"Table 8.10 analogue: the thesis' criteria with measured values": table_8_10,
              "Per controller and reference: tracking, effort, computation": _detail_rows(by),
              "Tuning parameters: what was counted": _tuning_rows(by, controllers)}
    return {"tables": tables, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
