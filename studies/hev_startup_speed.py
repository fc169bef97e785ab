"""hev-startup-speed: ICE start-up by pure speed control, WPINV against modified DA (section 7.1, Figs 7.1-7.8).

The state controller (7.4)-(7.6) (eigenvalues -10, -13) drives both shaft speeds to the references of
Fig 7.1 (constant EM speed) or Fig 7.2 (constant EM acceleration); its virtual controls are allocated
to ``[T1, T2, Fax]`` by WPINV with the weighting (7.7)/Table 7.2 (``solvers.pinv.wpinv``, clipped to
the box) or by DA with the weighted nullspace modification (7.8)-(7.11) (``solvers.direct.da_nullspace``
with the thesis' line search on alpha, alpha = 1, rho, rho^2, ...; rho = 0.98 by default: a coarse
factor such as 0.9 makes alpha, and with it the clutch force, saw-tooth from sample to sample;
``line_search = 0`` takes alpha exactly). From the synchronisation of the speeds on (the lock-up phase),
both use u0 = [v1, v2] (7.13), the nullspace step (7.14)-(7.15) and a clutch force from (1.9): matched
to it while the clutch still slips (``sync_time``), (7.25) once locked. The plant is
:class:`problems.hev.HEVDriveline` ((1.5)-(1.10), (1.12), Table 7.1) with its slip/lock logic. The
references' numbers (EM speed, gradient, Tstart, Tramp) are our choice: the thesis gives them only as plots.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hev import HEVDriveline
from problems.hev_control import SpeedReference, SpeedStartupController, startup_metrics
from solvers.direct import da_nullspace, nullspace_modification
from solvers.pinv import wpinv
from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError

NAME = "hev-startup-speed"

METHODS = {"wpinv": "WPINV with (7.7)", "modified-da": "modified DA (7.8)-(7.11) with (7.7)"}
SCENARIOS = {"constant": ("7.1, 7.3, 7.5, 7.7", "constant speed"),
             "acceleration": ("7.2, 7.4, 7.6, 7.8", "acceleration")}
THESIS_LOCK_DA = 1.8  # s: "At t = 1.8 s the lock-up phase begins" (modified DA)


@dataclass
class Config:
    t_end: float = 2.5
    dt: float = 1e-3
    controller_dt: float = 1e-3
    omega2: float = 100.0
    accel: float = 20.0
    t_start: float = 1.0
    t_ramp: float = 0.5
    line_search: float = 0.98
    lock_delta: float = 1.5
    lock_min_force: float = 100.0
    sync_time: float = 0.05
    lock_tol: float = 1e-3
    jerk_window: float = 0.01
    log_every: int = 5
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))


def tasks(config: Config) -> Iterable[dict]:
    for scenario in config.scenarios:
        if scenario not in SCENARIOS:
            raise InvalidValueError(f"scenarios: unknown {scenario!r}; expected some of {list(SCENARIOS)}")
        for method in config.methods:
            if method not in METHODS:
                raise InvalidValueError(f"methods: unknown {method!r}; expected some of {list(METHODS)}")
            yield {"id": f"{method}-{scenario}", "method": method, "scenario": scenario,
                   **{k: getattr(config, k) for k in ("t_end", "dt", "controller_dt", "omega2", "t_start", "t_ramp",
                                                      "line_search", "lock_delta", "lock_min_force",
                                                      "sync_time", "lock_tol",
                                                      "jerk_window", "log_every")},
                   "accel": config.accel if scenario == "acceleration" else 0.0}


def _allocator(method: str, line_search: float):
    """allocate(B, v, W, umin, umax) -> u of the two methods."""
    if method == "wpinv":
        return lambda B, v, W, lo, hi: wpinv(AllocationProblem(B, lo, hi), v, W=W).u
    search = line_search if line_search > 0 else None  # 0: alpha exact by the ratio test
    return lambda B, v, W, lo, hi: da_nullspace(AllocationProblem(B, lo, hi), v, W=W, line_search=search).u


def run_task(spec: dict) -> dict:
    t0 = time.perf_counter()
    plant = HEVDriveline()
    ref = SpeedReference(omega2=spec["omega2"], accel=spec["accel"], t_start=spec["t_start"], t_ramp=spec["t_ramp"])
    ctrl = SpeedStartupController(plant, _allocator(spec["method"], spec["line_search"]), nullspace_modification,
                                  ref, lock_delta=spec["lock_delta"], lock_min_force=spec["lock_min_force"],
                                  sync_time=spec["sync_time"], sync_tol=spec["lock_tol"])
    commands = []

    def controller(t, x):
        u, info = ctrl(t, x)
        commands.append(u)
        return u, info

    x0 = [0.0, float(ref.demand(0.0, plant.params)), 0.0, 0.0, spec["omega2"]]  # EM alone, stationary
    res = plant.simulate(x0, spec["t_end"], spec["dt"], controller=controller, controller_dt=spec["controller_dt"],
                         tol=spec["lock_tol"])
    demand = ref.demand(res.t, plant.params)
    sample = int(round(spec["controller_dt"] / spec["dt"]))
    metrics = startup_metrics(res, demand, t_start=spec["t_start"], commands=commands, umin=plant.umin,
                              umax=plant.umax, sample=sample, jerk_window=spec["jerk_window"])
    keep = slice(0, res.t.size, spec["log_every"])
    refs = np.array([ref(t) for t in res.t[keep]])
    metrics = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in metrics.items()}
    return {"id": spec["id"], "method": spec["method"], "scenario": spec["scenario"], **metrics,
            "jerk_window": spec["jerk_window"],
            "t": res.t[keep].tolist(), "x": res.x[keep].tolist(), "u": res.u[keep].tolist(),
            "Tc": res.y[keep, 2].tolist(), "Teff": res.y[keep, 3].tolist(), "demand": demand[keep].tolist(),
            "r": refs.tolist(), "timing": {"simulation_s": time.perf_counter() - t0}}


def _fmt(value, digits=3):
    return "n/a" if value is None or not np.isfinite(value) else round(float(value), digits)


def metric_row(rec: dict) -> dict:
    """One row of the metric table (shared with hev-startup-dynamic)."""
    return {"status": rec["status"] if rec["finite"] else "diverged",
            "synchronous at [s]": _fmt(rec["t_sync"]), "lock-up at [s]": _fmt(rec["t_lock"]),
            "start-up duration [s]": _fmt(rec["startup_duration"]),
            "locked at end": rec["locked_at_end"],
            "peak |Teff - demand| [N m]": _fmt(rec["teff_peak_deviation"], 2),
            "RMS Teff - demand [N m]": _fmt(rec["teff_rms_deviation"], 2),
            "peak jerk [N m/s]": _fmt(rec["peak_jerk"], 0),
            "peak jerk over the window [N m/s]": _fmt(rec["peak_jerk_window"], 0),
            "Teff step at lock-up [N m]": _fmt(rec.get("teff_step_at_lock"), 2),
            "clutch torque variation [N m]": _fmt(rec["clutch_torque_variation"], 1),
            "peak clutch torque rate [N m/s]": _fmt(rec.get("clutch_torque_peak_rate"), 0),
            "slip energy [J]": _fmt(rec["slip_energy"], 1),
            "mode changes": rec["mode_changes"],
            "max command excess over (7.1)": _fmt(rec["command_violation"], 6)}


def trajectory_figure(rec: dict, title: str):
    """Speeds, torques and clutch force over time (the layout of Figs 7.3-7.6, 7.10-7.11)."""
    import matplotlib.pyplot as plt

    t, x, u = np.asarray(rec["t"]), np.asarray(rec["x"]), np.asarray(rec["u"])
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    axes[0].plot(t, x[:, 3], label="w1 (ICE)")
    axes[0].plot(t, x[:, 4], label="w2 (EM)")
    if "r" in rec:
        r = np.asarray(rec["r"])
        axes[0].plot(t, r[:, 0], "--", lw=0.8, label="r1")
        axes[0].plot(t, r[:, 1], ":", lw=0.8, label="r2")
    axes[0].set_ylabel("speed [rad/s]")
    axes[1].plot(t, x[:, 0], label="T1 (ICE)")
    axes[1].plot(t, x[:, 1], label="T2 (EM)")
    axes[1].plot(t, rec["Tc"], label="Tc (clutch)")
    axes[1].plot(t, rec["Teff"], label="Teff (1.6)")
    axes[1].plot(t, rec["demand"], "k--", lw=0.8, label="driver's demand")
    axes[1].set_ylabel("torque [N m]")
    axes[2].plot(t, x[:, 2], label="Fax")
    axes[2].plot(t, u[:, 2], "--", lw=0.8, label="Fax command")
    axes[2].set_ylabel("axial force [N]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.legend(loc="best", fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    data = [{"t": float(t[k]), "w1": float(x[k, 3]), "w2": float(x[k, 4]), "T1": float(x[k, 0]),
             "T2": float(x[k, 1]), "Fax": float(x[k, 2]), "Tc": float(rec["Tc"][k]), "Teff": float(rec["Teff"][k]),
             "demand": float(rec["demand"][k])} for k in range(t.size)]
    return fig, data


def _teff_figure(recs: dict, scenario: str):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    first = next(iter(recs.values()))
    ax.plot(first["t"], first["demand"], "k--", lw=0.8, label="driver's demand")
    for method, rec in recs.items():
        ax.plot(rec["t"], rec["Teff"], label=METHODS[method])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Teff [N m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"Effective torque (1.6), {SCENARIOS[scenario][1]} (cf. Fig {SCENARIOS[scenario][0].split(', ')[-1]})")
    fig.tight_layout()
    data = [{"t": float(tk), **{f"Teff_{m}": float(r["Teff"][k]) for m, r in recs.items()},
             "demand": float(first["demand"][k])} for k, tk in enumerate(first["t"])]
    return fig, data


def _ratio(a: dict, b: dict, key: str) -> float:
    """a[key] / b[key] (nan when either is missing or b[key] is 0)."""
    return a[key] / b[key] if a[key] is not None and b[key] else float("nan")


def _ratios(by: dict) -> list[dict]:
    rows = []
    for scenario in SCENARIOS:
        a, b = by.get(("modified-da", scenario)), by.get(("wpinv", scenario))
        if a is None or b is None:
            continue
        ratio = lambda key, a=a, b=b: _fmt(_ratio(a, b, key), 3)
        diff = lambda key, a=a, b=b: "n/a" if a[key] is None or b[key] is None else _fmt(a[key] - b[key])
        rows.append({"scenario": SCENARIOS[scenario][1],
                     "peak jerk DA / WPINV": ratio("peak_jerk"),
                     "peak jerk over the window DA / WPINV": ratio("peak_jerk_window"),
                     "clutch torque variation DA / WPINV": ratio("clutch_torque_variation"),
                     "peak clutch torque rate DA / WPINV": ratio("clutch_torque_peak_rate"),
                     "peak |Teff - demand| DA / WPINV": ratio("teff_peak_deviation"),
                     "RMS DA / WPINV": ratio("teff_rms_deviation"),
                     "slip energy DA / WPINV": ratio("slip_energy"),
                     "start-up duration DA - WPINV [s]": diff("startup_duration"),
                     "synchronous DA - WPINV [s]": diff("t_sync")})
    return rows


def _verdict(ok: bool) -> str:
    return "agrees" if ok else "disagrees"


def _late_lock(rec: dict) -> str:
    """A remark when the clutch did not lock at the first synchronisation (the ICE overshot)."""
    late = rec["t_lock"] - rec["t_sync"]
    return f" ({late:.3f} s after its first synchronisation: the ICE overshot and the clutch locked later)" \
        if late > 0.05 else ""


def _agreement(by: dict) -> list[str]:
    """One sentence per scenario comparing the measured order with the thesis' findings of 7.1.2."""
    parts = []
    for scenario in SCENARIOS:
        a, b = by.get(("modified-da", scenario)), by.get(("wpinv", scenario))
        if a is None or b is None:
            continue
        if not (a["finite"] and b["finite"]):
            parts.append(f"{SCENARIOS[scenario][1]}: a run diverged (see the status column); no comparison.")
            continue
        if a["t_lock"] is None or b["t_lock"] is None or a["t_sync"] is None or b["t_sync"] is None:
            parts.append(f"{SCENARIOS[scenario][1]}: a run did not reach lock-up within t_end; no comparison.")
            continue
        ratio = lambda key, a=a, b=b: _ratio(a, b, key)
        parts.append(
            f"{SCENARIOS[scenario][1]}: modified DA reaches synchronous speed {a['sync_duration']:.3f} s after Tstart, "
            f"WPINV {b['sync_duration']:.3f} s ({_verdict(a['sync_duration'] > b['sync_duration'])} with 'slightly "
            f"longer'); modified DA locks at {a['t_lock']:.3f} s ({_verdict(abs(a['t_lock'] - THESIS_LOCK_DA) <= 0.1)} "
            f"with about {THESIS_LOCK_DA} s), WPINV at {b['t_lock']:.3f} s{_late_lock(b)}; peak clutch torque "
            f"rate ratio {ratio('clutch_torque_peak_rate'):.2f} ({_verdict(ratio('clutch_torque_peak_rate') < 1)} "
            f"with 'much smoother'; the total variation ratio is {ratio('clutch_torque_variation'):.2f}, set by "
            f"the swing both make); peak Teff deviation ratio "
            f"{ratio('teff_peak_deviation'):.2f}, peak jerk ratio over "
            f"{1e3 * a.get('jerk_window', 0.01):g} ms {ratio('peak_jerk_window'):.2f} "
            f"({_verdict(ratio('peak_jerk_window') < 1)} with 'significantly smaller torque jerks'), between "
            f"controller samples {ratio('peak_jerk'):.2f} ({_verdict(ratio('peak_jerk') < 1)}).")
    return parts


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")

    by = {(r["method"], r["scenario"]): r for r in records}
    rows, figures = [], {}
    for scenario in SCENARIOS:
        recs = {m: by[(m, scenario)] for m in METHODS if (m, scenario) in by}
        for method, rec in recs.items():
            rows.append({"scenario": SCENARIOS[scenario][1], "method": METHODS[method],
                         "thesis figures": SCENARIOS[scenario][0], **metric_row(rec)})
            figures[f"startup-{method}-{scenario}"] = trajectory_figure(
                rec, f"{METHODS[method]}, {SCENARIOS[scenario][1]} reference")
        if recs:
            figures[f"teff-{scenario}"] = _teff_figure(recs, scenario)
    notes = [
        f"Plant: Table 7.1, bounds (7.1), plant step {config.dt * 1e3:g} ms (RK4), controller every "
        f"{config.controller_dt * 1e3:g} ms; EM speed {config.omega2:g} rad/s (acceleration: +{config.accel:g} "
        f"rad/s^2), ICE reference from Tstart = {config.t_start:g} s over Tramp = {config.t_ramp:g} s; "
        f"the clutch locks when |w1 - w2| <= {config.lock_tol:g} rad/s (or the speeds cross) and the locked "
        "torque (1.9) is within (1.8). The driver's demand is the Teff that holds the EM on its reference "
        "(J2 r2' + k2 r2). Deviations count from Tstart; the peak jerk is the largest |Teff(t + T) - Teff(t)| / T "
        f"between consecutive controller samples (T = {config.controller_dt * 1e3:g} ms), so a jump of Teff at the "
        "lock-up counts as jump / T; the windowed jerk is the same with T replaced by "
        f"h = {config.jerk_window * 1e3:g} ms. The peak clutch torque rate is the largest |Tc(t + T) - Tc(t)| / T "
        "from Tstart on; the clutch torque variation is the sum of |Tc(t + dt) - Tc(t)| from Tstart on.",
        "Agreement with the thesis (7.1.2: modified DA slightly longer start-up, lock-up at about 1.8 s, much "
        "smoother clutch torque, smaller torque jerks in Figs 7.7-7.8): " + " ".join(_agreement(by)),
        "Why the two methods coincide for much of the run: while WPINV's answer lies inside the box, DA followed "
        "by the full nullspace step (alpha = 1) is that same weighted least-norm solution, so both command the "
        "same torques during the acceleration of the ICE; they part where WPINV asks for a negative clutch force "
        "near synchronisation (clipped to 0, so the virtual control is no longer met and the ICE overshoots) "
        "and DA keeps B u = v inside the box. In both, the ICE torque lags its command (PT1, 0.12 s), so the ICE "
        "reaches the EM speed still accelerating, with an open clutch that cannot hold: the speeds cross. The "
        "lock-up phase starts there: the torques follow (7.13)-(7.15) and the clutch force comes from the "
        "locked-torque estimate (1.9), matched while the clutch still slips (slip torque = (1.9) plus a part "
        f"that closes the slip within {config.sync_time:g} s x sqrt(slip in rad/s) and vanishes with it), so "
        "the slip torque (1.7) meets the locked torque (1.9) at the lock and Teff does not step there. The peak "
        "jerks are then the clutch's bite after the crossing: WPINV crosses later in its overshoot, with more "
        "ICE torque, and bites harder.",
        "Reproduce: `workbench run hev-startup-speed --out runs/hev-startup-speed` (the default, under a minute "
        "on 2 cores); `--config studies/configs/hev-startup-speed-full.toml` runs a 4x finer step; "
        "`workbench report DIR` re-renders.",
    ]
    return {"tables": {"Start-up metrics (section 7.1)": rows, "Modified DA against WPINV": _ratios(by)},
            "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
