"""hev-startup-dynamic: ICE start-up by combined torque and speed control with the dynamic allocator
(section 7.2, Figs 7.9-7.11).

The scheme of Fig 7.9: a PI torque controller keeps the effective torque (1.6) on the driver's demand
while, from Tstart on, the PI-like speed controller (7.20)-(7.21) pulls the ICE up to the EM speed; their
outputs (7.22)/(7.26) go through the dynamic allocator (7.27)-(7.30) with Table 7.3's parameters, whose
integrator is ``solvers.dynamic.NullspaceAllocator`` (exact zero-order hold of (7.29), K = 1) on the
nullspaces (7.28) of the dc gains (7.17)/(7.19). Near synchronisation (|w1 - w2| <= eps_trans) the clutch
force follows (7.24), once locked (7.25). Torque references: constant (Fig 7.10) and a sine about the
same level (Fig 7.11; the thesis' variable reference is given only as a plot). The PI gains and the
force factors are our choices (the thesis gives none): see ``problems.hev_control``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hev import HEVDriveline
from problems.hev_control import (
    DynamicAllocatorParams,
    DynamicStartupController,
    PIGains,
    TorqueReference,
    startup_metrics,
)
from solvers.dynamic import NullspaceAllocator
from studies.hev_startup_speed import metric_row, trajectory_figure
from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError

NAME = "hev-startup-dynamic"

SCENARIOS = {"constant": ("7.10", "constant torque reference"), "variable": ("7.11", "variable torque reference")}


@dataclass
class Config:
    t_end: float = 3.0
    dt: float = 1e-3
    t_start: float = 1.0
    level: float = 50.0
    amplitude: float = 20.0
    frequency: float = 0.5
    t_vary: float = 0.5
    ki: float = -2.0
    kp: float = -0.005
    kp_torque: float = 2.0
    ki_torque: float = 100.0
    delta_trans: float = 1.1
    delta_lock: float = 1.5
    f_min: float = 100.0
    lock_tol: float = 1e-3
    jerk_window: float = 0.01
    log_every: int = 5
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))


_KEYS = ("t_end", "dt", "t_start", "level", "frequency", "t_vary", "ki", "kp", "kp_torque", "ki_torque",
         "delta_trans", "delta_lock", "f_min", "lock_tol", "jerk_window", "log_every")


def tasks(config: Config) -> Iterable[dict]:
    for scenario in config.scenarios:
        if scenario not in SCENARIOS:
            raise InvalidValueError(f"scenarios: unknown {scenario!r}; expected some of {list(SCENARIOS)}")
        yield {"id": f"dynamic-{scenario}", "scenario": scenario, **{k: getattr(config, k) for k in _KEYS},
               "amplitude": config.amplitude if scenario == "variable" else 0.0}


def _phase_deviation(t, deviation, t_from, t_to) -> float | None:
    window = (t >= t_from) & (t < t_to)
    return float(np.abs(deviation[window]).max()) if window.any() else None


def run_task(spec: dict) -> dict:
    t0 = time.perf_counter()
    plant = HEVDriveline()
    ref = TorqueReference(level=spec["level"], amplitude=spec["amplitude"], frequency=spec["frequency"],
                          t_vary=spec["t_vary"])
    params = DynamicAllocatorParams(delta_trans=spec["delta_trans"], delta_lock=spec["delta_lock"], f_min=spec["f_min"])
    gains = PIGains(ki=spec["ki"], kp=spec["kp"], kp_torque=spec["kp_torque"], ki_torque=spec["ki_torque"])
    allocator = NullspaceAllocator(AllocationProblem(plant.dc_gain("slip", sign=-1.0), plant.umin, plant.umax),
                                   T=spec["dt"], K=params.K)
    T2 = float(ref(0.0))
    ctrl = DynamicStartupController(plant, allocator, ref, t_start=spec["t_start"], dt=spec["dt"], params=params,
                                    gains=gains, T2_init=T2)
    commands = []

    def controller(t, x):
        u, info = ctrl(t, x)
        commands.append(u)
        return u, info

    x0 = [0.0, T2, 0.0, 0.0, T2 / plant.params.k2]  # EM alone, stationary: Teff = k2 w2
    res = plant.simulate(x0, spec["t_end"], spec["dt"], controller=controller, tol=spec["lock_tol"])
    demand = ref(res.t)
    metrics = startup_metrics(res, demand, t_start=spec["t_start"], commands=commands, umin=plant.umin,
                              umax=plant.umax, jerk_window=spec["jerk_window"])
    phase = np.asarray(res.log["phase"])
    near = np.flatnonzero(phase >= 1)
    t_trans = float(res.log["t"][near[0]]) if near.size else float("inf")
    deviation = res.y[:, 3] - demand
    metrics["teff_peak_deviation_acceleration"] = _phase_deviation(res.t, deviation, spec["t_start"], t_trans)
    metrics["teff_peak_deviation_transition"] = _phase_deviation(res.t, deviation, t_trans, np.inf)
    metrics["t_transition"] = t_trans if np.isfinite(t_trans) else None
    metrics = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in metrics.items()}
    keep = slice(0, res.t.size, spec["log_every"])
    return {"id": spec["id"], "scenario": spec["scenario"], **metrics, "jerk_window": spec["jerk_window"],
            "t": res.t[keep].tolist(), "x": res.x[keep].tolist(), "u": res.u[keep].tolist(),
            "Tc": res.y[keep, 2].tolist(), "Teff": res.y[keep, 3].tolist(), "demand": demand[keep].tolist(),
            "timing": {"simulation_s": time.perf_counter() - t0}}


def _fmt(value, digits=2):
    return "n/a" if value is None else round(float(value), digits)


def _agreement(rec: dict, level: float) -> str:
    name = SCENARIOS[rec["scenario"]][1]
    if not rec["finite"]:
        return f"{name}: the run diverged."
    if rec["t_lock"] is None or rec["teff_peak_deviation_acceleration"] is None:
        return f"{name}: no lock-up within t_end."
    acc, trans = rec["teff_peak_deviation_acceleration"], rec["teff_peak_deviation_transition"]
    return (f"{name}: while the ICE is accelerated (Tstart to the transition at {rec['t_transition']:.3f} s) Teff "
            f"stays within {acc:.1f} N m ({100 * acc / level:.0f} % of the {level:g} N m level) of the demand; from "
            f"the transition on the largest deviation is {_fmt(trans, 1)} N m; the overall peak is at "
            f"{rec['teff_peak_deviation_time']:.3f} s; lock-up at {rec['t_lock']:.3f} s after "
            f"{rec['mode_changes']} mode change(s), RMS deviation {rec['teff_rms_deviation']:.2f} N m.")


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")

    rows, figures, agreement = [], {}, []
    for rec in sorted(records, key=lambda r: list(SCENARIOS).index(r["scenario"])):
        name = SCENARIOS[rec["scenario"]][1]
        rows.append({"scenario": name, "thesis figure": SCENARIOS[rec["scenario"]][0], **metric_row(rec),
                     "transition from [s]": _fmt(rec["t_transition"], 3),
                     "peak |Teff - demand| accelerating ICE [N m]": _fmt(rec["teff_peak_deviation_acceleration"]),
                     "peak |Teff - demand| from the transition [N m]": _fmt(rec["teff_peak_deviation_transition"])})
        figures[f"dynamic-{rec['scenario']}"] = trajectory_figure(
            rec, f"Dynamic allocation, {name} (cf. Fig {SCENARIOS[rec['scenario']][0]})")
        agreement.append(_agreement(rec, config.level))
    notes = [
        f"Plant: Table 7.1, bounds (7.1), RK4 step {config.dt * 1e3:g} ms, controllers and allocator every step; "
        f"Table 7.3 (c11 = 10000, c12 = 9750, Tlag = 0.4 s, c2 = 200, c31 = 10000, c32 = 9999, eps_lock = 1e-4, "
        f"eps_trans = 3 rad/s, K = 1); locked weights diag(100, 200) (7.30); our tuning: speed PI ki = {config.ki:g}, "
        f"kp = {config.kp:g} (7.21), torque PI kp = {config.kp_torque:g}, ki = {config.ki_torque:g} 1/s, "
        f"delta_trans = {config.delta_trans:g} (7.24), delta_lock = {config.delta_lock:g}, F_min = {config.f_min:g} N "
        f"(7.25). Torque reference {config.level:g} N m (variable: + {config.amplitude:g} N m sin(2 pi "
        f"{config.frequency:g} Hz (t - {config.t_vary:g} s))); Tstart = {config.t_start:g} s. The start-up "
        "duration runs from Tstart to the lock-up.",
        "Agreement with the thesis (7.2: the effective torque is not affected while the ICE is accelerated; only "
        "small, short torque peaks at the slip-to-lock transition): " + " ".join(agreement) + " Apart from them Teff "
        "follows the demand closely (the RMS column) while the EM carries the ICE's acceleration torque through "
        "the clutch, as in the thesis. The largest excursions sit at two switching instants of the scheme itself: "
        "Tstart + Tlag, where the ICE weight of (7.30) steps down and the allocator (time constant of a few ms "
        "with K = 1) shifts torque between the clutch (tau_ax = 0.01 s) and the EM (tau2 = 0.05 s) faster than "
        "the slower actuator follows, and the slip-to-lock transition (the step from (1.7) to (1.9)).",
        "Reproduce: `workbench run hev-startup-dynamic --out runs/hev-startup-dynamic` (the default, under a minute "
        "on 2 cores); `--config studies/configs/hev-startup-dynamic-full.toml` runs a 4x finer step; "
        "`workbench report DIR` re-renders.",
    ]
    return {"tables": {"Dynamic allocation start-up (section 7.2)": rows}, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
