"""hover-allocation: Super-Twisting attitude control with every allocation method in the 1 kHz loop
(section 8.3.7, Table 8.6, Figs 8.11-8.19), in simulation on the full nonlinear hover (8.23).

Every method runs with the same Super-Twisting tuning (problems.hover_control.DEFAULT_GAINS), the
same measurement (encoder quantisation, D(z)) and the same thrust voltage u0; only the input mapping
differs, as in the thesis: TA is (8.50); WPINV, RPINV, ERPINV, WLS (the thesis' WLA), EPA and, beyond
the thesis, SLS and dynamic allocation work on the shifted box (8.37)-(8.38); DA on the original box
with the nullspace thrust correction (8.43)-(8.46); NINV on the symmetric box (8.47)-(8.49) with the
same correction. Each allocator is the stateful ``solvers.make_allocator`` form and receives
B_u(x^) at the measured state every step. EPA runs with gradient projection off
(``infeasible="projection"``), as in 8.3.7; WLS with QCAT's gamma = 1e6 and hot start; dynamic
allocation with W1 = W2 = I (min ||u^||^2 + ||u^ - u^(t - Ts)||^2 + gamma ||B u^ - v||^2).

References (the thesis gives them only as plots; ours are chosen so that the actuators saturate
for part of the time, as Fig 8.11 shows, and written down in :data:`SCENARIOS`): sines and square
waves of phi, theta about the equilibrium (Table 8.2) and psi about 0, theta in antiphase.

Metrics: e_abs (8.51) per angle in degrees and their sum; e_v, the average relative allocation error,
as sum_j ||v_j - B_u(x^_j) U_j^2|| / sum_j ||v_j|| over the run (a ratio of sums, because the
per-step ratio is unbounded where v passes through 0); the share of steps with a voltage at 0 or 4 V;
the allocator's time per step in the loop (perf_counter around the make_allocator call, median and
max without the first call, which builds caches).

:func:`run_ca_loop` runs one CA closed loop and returns its metrics, for studies that compare CA with
other controllers.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hover import Hover
from problems.hover_control import DEFAULT_GAINS, HoverCAController, LoopLog, allocation_bounds, closed_loop
from solvers import make_allocator
from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError

NAME = "hover-allocation"

#: label -> (make_allocator method or None, its options, input mapping of problems.hover_control).
METHODS: dict[str, tuple[str | None, dict, str]] = {
    "TA": (None, {}, "traditional"),
    "WPINV": ("wpinv", {}, "offset"),
    "NINV": ("ninv", {}, "symmetric_nullspace"),
    "DA": ("da", {}, "nullspace"),
    "RPINV": ("rpinv", {}, "offset"),
    "ERPINV12": ("erpinv", {"priority": [0, 1]}, "offset"),
    "ERPINV23": ("erpinv", {"priority": [1, 2]}, "offset"),
    "ERPINV13": ("erpinv", {"priority": [0, 2]}, "offset"),
    "WLS": ("wls", {}, "offset"),
    "EPA": ("epa", {"infeasible": "projection", "preset": "thesis"}, "offset"),  # as in 8.3.7
    "SLS": ("sls", {}, "offset"),
    "DYNAMIC": ("dynamic", {}, "offset"),
}

#: Table 8.6: method -> (sine sum e_abs, sine e_v, square sum e_abs, square e_v) of the laboratory runs.
THESIS_TABLE_8_6 = {
    "TA": (34.43, 0.56, 70.66, 0.48), "WPINV": (35.90, 0.55, 73.05, 0.38), "NINV": (26.66, 0.45, 73.08, 0.31),
    "DA": (27.04, 0.44, 69.43, 0.32), "RPINV": (24.59, 0.41, 72.18, 0.29), "ERPINV12": (29.23, 0.37, 76.73, 0.27),
    "ERPINV23": (27.70, 0.35, 67.72, 0.27), "ERPINV13": (23.26, 0.41, 62.81, 0.29), "WLS": (24.12, 0.41, 72.07, 0.28),
    "EPA": (24.40, 0.46, 71.36, 0.14),
}

#: Thesis figure of each method group (sine, square).
FIGURE_GROUPS = {
    ("8.12", "8.16"): ["TA", "WPINV", "NINV"],
    ("8.13", "8.17"): ["DA", "RPINV"],
    ("8.14", "8.18"): ["ERPINV12", "ERPINV23", "ERPINV13"],
    ("8.15", "8.19"): ["WLS", "EPA"],
    ("beyond the thesis", "beyond the thesis"): ["SLS", "DYNAMIC"],
}

SCENARIOS = ("sine", "square")
#: Sign of each angle's reference deflection (theta in antiphase).
_SIGNS = np.array([1.0, -1.0, 1.0])
_ANGLES = ("phi", "theta", "psi")


@dataclass
class Config:
    t_end: float = 2.0
    dt: float = 1e-3
    u0: float = 2.0
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    scenarios: list[str] = field(default_factory=lambda: list(SCENARIOS))
    sine_amplitude_deg: list[float] = field(default_factory=lambda: [15.0, 15.0, 30.0])
    sine_period: float = 8.0
    square_amplitude_deg: list[float] = field(default_factory=lambda: [10.0, 10.0, 20.0])
    square_period: float = 10.0
    log_every: int = 10


def reference(scenario: str, amplitude_deg, period: float, equilibrium: tuple[float, float]):
    """The reference r(t), r'(t), r''(t) (rad) of a scenario: a callable t (N,) -> three (N, 3) arrays.

    "sine": r = r0 + sign A sin(2 pi t / period); "square": r = r0 + sign A sq(t) with
    sq = +1 while sin(2 pi t / period) >= 0, else -1 (derivatives 0: the steps are the excitation).
    r0 = (phi_e, theta_e, 0), sign = (+1, -1, +1).
    """
    if scenario not in SCENARIOS:
        raise InvalidValueError(f"scenario: expected one of {SCENARIOS}, got {scenario!r}")
    A = np.radians(np.asarray(amplitude_deg, dtype=float)) * _SIGNS
    if A.shape != (3,) or not (np.isfinite(period) and period > 0):
        raise InvalidValueError(f"amplitude_deg, period: expected three amplitudes and a positive period, got "
                         f"{amplitude_deg!r}, {period!r}")
    base = np.array([*equilibrium, 0.0])
    w = 2 * np.pi / period

    def signals(t):
        phase = np.sin(w * t)[:, None]
        if scenario == "sine":
            return base + A * phase, A * w * np.cos(w * t)[:, None], -A * w * w * phase
        zero = np.zeros((t.size, 3))
        return base + A * np.where(phase >= 0, 1.0, -1.0), zero, zero

    return signals


def build_controller(method: str, u0: float, control: Hover | None = None) -> HoverCAController:
    """The CA controller of a :data:`METHODS` label: allocator built by make_allocator on its box."""
    if method not in METHODS:
        raise InvalidValueError(f"method: expected one of {list(METHODS)}, got {method!r}")
    name, options, mapping = METHODS[method]
    control = control or Hover(variant="small_angle_drift")
    if name is None:
        return HoverCAController(None, mapping=mapping, u0=u0, control_model=control)
    umin, umax = allocation_bounds(mapping, u0)
    prob = AllocationProblem(control.input_matrix(control.x_equilibrium), umin, umax)
    return HoverCAController(make_allocator(name, prob, **options), mapping=mapping, u0=u0, control_model=control)


def metrics(log: LoopLog, t_from: float = 0.0, t_to: float | None = None) -> dict:
    """e_abs (8.51) per angle (deg) and summed, e_v, saturated share over t_from <= t < t_to."""
    keep = (log.t >= t_from) & (log.t < (np.inf if t_to is None else t_to))
    if not keep.any():
        return {"e_abs_deg": [float("nan")] * 3, "e_abs_sum_deg": float("nan"), "e_v": float("nan"),
                "saturated_share": float("nan"), "samples": 0}
    err = np.degrees(np.abs(log.x[keep, :3] - log.reference[keep])).mean(axis=0)
    v, achieved = log.v[keep], log.achieved[keep]
    demand = float(np.linalg.norm(v, axis=1).sum())
    e_v = float(np.linalg.norm(v - achieved, axis=1).sum()) / demand if demand > 0 else 0.0
    return {"e_abs_deg": err.tolist(), "e_abs_sum_deg": float(err.sum()), "e_v": e_v,
            "saturated_share": float(log.saturated[keep].mean()), "samples": int(keep.sum())}


def timing(log: LoopLog) -> dict:
    """The allocator's time per step (us; median, 99th percentile, max without the first call; wall clock
    and, where the log has it, CPU time of the thread) and the loop's wall and CPU time with their
    real-time factors (simulated / elapsed; on a shared machine the CPU figure is the one-core speed)."""
    simulated = log.steps * (log.t[1] - log.t[0] if log.steps > 1 else 0.0)
    out = {**_step_stats(log.allocation_time, "allocation"), "loop_wall_s": log.wall_time, "loop_cpu_s": log.cpu_time,
           "realtime_factor": simulated / log.wall_time if log.wall_time > 0 else float("inf"),
           "realtime_factor_cpu": simulated / log.cpu_time if log.cpu_time > 0 else float("inf")}
    if log.allocation_cpu_time is not None:
        out.update(_step_stats(log.allocation_cpu_time, "allocation_cpu"))
    return out


def _step_stats(seconds: np.ndarray, prefix: str) -> dict:
    """{prefix}_median_us, _p99_us, _max_us of per-step times (the first step, which builds caches, left out)."""
    us = (seconds[1:] if seconds.size > 1 else seconds) * 1e6
    return {f"{prefix}_median_us": float(np.median(us)), f"{prefix}_p99_us": float(np.percentile(us, 99)),
            f"{prefix}_max_us": float(us.max())}


def run_ca_loop(method: str, scenario: str, *, t_end: float, amplitude_deg, period: float, dt: float = 1e-3,
                u0: float = 2.0, plant: Hover | None = None, fault=None) -> tuple[dict, LoopLog]:
    """One CA closed loop (method label of :data:`METHODS`) on a reference scenario; returns its
    metrics (:func:`metrics` and :func:`timing`, divergence, voltage range, actuator effort
    ``effort_V2`` = mean over the steps of sum_i U_i^2) and the log."""
    plant = plant or Hover()
    controller = build_controller(method, u0)
    log = closed_loop(controller, reference(scenario, amplitude_deg, period, plant.equilibrium), t_end,
                      dt=dt, plant=plant, fault=fault)
    sent = log.U[np.isfinite(log.U).all(axis=1)] if log.steps else np.zeros((0, 4))
    effort = float(np.mean(np.sum(sent**2, axis=1))) if sent.size else float("nan")
    out = {**metrics(log), "effort_V2": effort, "timing": timing(log), "diverged": log.diverged,
           "diverged_at": log.diverged_at,
           "fallbacks": log.fallbacks, "voltage_range": [float(sent.min()), float(sent.max())] if sent.size else None,
           "non_finite_voltages": int((~np.isfinite(log.U)).any(axis=1).sum())}
    return out, log


def tasks(config: Config) -> Iterable[dict]:
    unknown = sorted(set(config.methods) - set(METHODS)) + sorted(set(config.scenarios) - set(SCENARIOS))
    if unknown:
        raise InvalidValueError(f"methods/scenarios: unknown {unknown}; methods {list(METHODS)}, scenarios {SCENARIOS}")
    for scenario in config.scenarios:
        for method in config.methods:
            yield {"id": f"{scenario}-{method}", "method": method, "scenario": scenario, "t_end": config.t_end,
                   "dt": config.dt, "u0": config.u0,
                   "amplitude_deg": list(getattr(config, f"{scenario}_amplitude_deg")),
                   "period": getattr(config, f"{scenario}_period"), "log_every": config.log_every}


def run_task(spec: dict) -> dict:
    t0 = time.perf_counter()
    result, log = run_ca_loop(spec["method"], spec["scenario"], t_end=spec["t_end"],
                              amplitude_deg=spec["amplitude_deg"], period=spec["period"], dt=spec["dt"], u0=spec["u0"])
    keep = slice(0, log.steps, spec["log_every"])
    timing_info = {**result.pop("timing"), "task_s": time.perf_counter() - t0}
    return {"id": spec["id"], "method": spec["method"], "scenario": spec["scenario"], **result,
            "t": log.t[keep].tolist(), "y_deg": np.degrees(log.x[keep, :3]).tolist(),
            "r_deg": np.degrees(log.reference[keep]).tolist(), "U": log.U[keep].tolist(), "timing": timing_info}


# --- report ---------------------------------------------------------------------------------------------


def _ranks(values: dict[str, float]) -> dict[str, int]:
    order = sorted(values, key=lambda k: (np.nan_to_num(values[k], nan=np.inf), k))
    return {k: i + 1 for i, k in enumerate(order)}


def _table_8_6(by: dict, methods: list[str], scenarios: list[str]) -> list[dict]:
    ranks = {s: _ranks({m: by[s, m]["e_abs_sum_deg"] for m in methods if (s, m) in by}) for s in scenarios}
    rows = []
    for m in methods:
        row = {"method": m}
        for s in scenarios:
            rec = by.get((s, m))
            if rec is None:
                continue
            thesis = THESIS_TABLE_8_6.get(m)
            col = 0 if s == "sine" else 2
            row[f"{s} sum e_abs [deg]"] = round(rec["e_abs_sum_deg"], 3)
            row[f"{s} rank"] = ranks[s][m]
            row[f"{s} e_v"] = f"{100 * rec['e_v']:.0f} %"
            row[f"{s} thesis sum e_abs"] = thesis[col] if thesis else "-"
            row[f"{s} thesis e_v"] = f"{100 * thesis[col + 1]:.0f} %" if thesis else "-"
            row[f"{s} saturated"] = f"{100 * rec['saturated_share']:.0f} %"
            row[f"{s} diverged"] = "yes" if rec["diverged"] else "no"
        rows.append(row)
    return rows


def _detail_rows(by: dict) -> list[dict]:
    rows = []
    for (s, m), rec in sorted(by.items()):
        e = rec["e_abs_deg"]
        t = rec["timing"]
        rows.append({"scenario": s, "method": m, "e_abs phi [deg]": round(e[0], 3),
                     "e_abs theta [deg]": round(e[1], 3), "e_abs psi [deg]": round(e[2], 3),
                     "alloc median [us]": round(t["allocation_median_us"], 1),
                     "alloc p99 [us]": round(t["allocation_p99_us"], 1),
                     "alloc max [us]": round(t["allocation_max_us"], 1),
                     "alloc CPU median [us]": round(t.get("allocation_cpu_median_us", float("nan")), 1),
                     "alloc CPU max [us]": round(t.get("allocation_cpu_max_us", float("nan")), 1),
                     "loop wall [s]": round(t["loop_wall_s"], 2), "x real time (wall)": round(t["realtime_factor"], 2),
                     "x real time (CPU)": round(t.get("realtime_factor_cpu", float("nan")), 2),
                     "U range [V]": "-" if rec["voltage_range"] is None else
                     f"{rec['voltage_range'][0]:.2f}..{rec['voltage_range'][1]:.2f}",
                     "non-finite U": rec["non_finite_voltages"], "fallbacks": rec["fallbacks"]})
    return rows


def _spearman(ours: dict[str, float], thesis: dict[str, float]) -> float:
    from scipy.stats import spearmanr

    common = [m for m in thesis if m in ours and np.isfinite(ours[m])]
    if len(common) < 3:
        return float("nan")
    return float(spearmanr([ours[m] for m in common], [thesis[m] for m in common]).statistic)


def _ranking_notes(by: dict, scenarios: list[str]) -> list[str]:
    notes = []
    for s in scenarios:
        col = 0 if s == "sine" else 2
        ours = {m: rec["e_abs_sum_deg"] for (sc, m), rec in by.items() if sc == s}
        thesis = {m: vals[col] for m, vals in THESIS_TABLE_8_6.items() if m in ours}
        if not ours:
            continue
        in_thesis = {m: e for m, e in ours.items() if m in THESIS_TABLE_8_6}
        top = sorted(in_thesis, key=lambda m: np.nan_to_num(in_thesis[m], nan=np.inf))
        thesis_top = sorted(thesis, key=thesis.get)
        worst = top[-2:]
        shared = sorted(set(top[:3]) & set(thesis_top[:3]))
        notes.append(
            f"**{s}**: our top three (of the thesis' methods) by summed e_abs are {', '.join(top[:3])}; the thesis' "
            f"{', '.join(thesis_top[:3])} (shared: {', '.join(shared) or 'none'}). Our two worst: {', '.join(worst)} "
            f"(thesis: {', '.join(thesis_top[-2:])}). Spearman rank correlation of the summed e_abs with Table 8.6 "
            f"over {len(thesis)} methods: {_spearman(ours, thesis):+.2f}. Beyond the thesis: "
            + ", ".join(f"{m} {ours[m]:.3f} deg" for m in ours if m not in THESIS_TABLE_8_6) + ".")
    return notes


def _bar_figure(plt, by: dict, scenario: str, group: list[str], figure: str):
    present = [m for m in group if (scenario, m) in by]
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    width = 0.8 / max(len(present), 1)
    data = []
    for i, m in enumerate(present):
        e = by[scenario, m]["e_abs_deg"]
        ax.bar(np.arange(3) + i * width, e, width, label=f"{m} (sum {sum(e):.3f})")
        data.append({"method": m, **{f"e_abs_{a}_deg": float(x) for a, x in zip(_ANGLES, e)}})
    ax.set_xticks(np.arange(3) + width * (len(present) - 1) / 2, ["phi", "theta", "psi"])
    ax.set_ylabel("e_abs (8.51) [deg]")
    ax.set_title(f"{scenario}: {', '.join(present)} (cf. Fig {figure})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, data


def _inputs_figure(plt, by: dict, scenario: str, methods: list[str]):
    present = [m for m in methods if (scenario, m) in by]
    fig, axes = plt.subplots(len(present), 1, figsize=(7, 2.4 * len(present)), sharex=True, squeeze=False)
    data = []
    for ax, m in zip(axes[:, 0], present):
        rec = by[scenario, m]
        t, U = np.asarray(rec["t"]), np.asarray(rec["U"])
        for j in range(4):
            ax.plot(t, U[:, j], lw=0.6, label=f"U{j + 1}")
        ax.set_ylabel(f"{m}: U [V]")
        ax.set_ylim(-0.1, 4.1)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
        data += [{"method": m, "t": float(t[k]), **{f"U{j + 1}": float(U[k, j]) for j in range(4)}}
                 for k in range(t.size)]
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Motor voltages, {scenario} reference (cf. Fig 8.11)")
    fig.tight_layout()
    return fig, data


def _tracking_figure(plt, by: dict, scenario: str, methods: list[str]):
    present = [m for m in methods if (scenario, m) in by]
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    data = []
    for m in present:
        rec = by[scenario, m]
        t, y = np.asarray(rec["t"]), np.asarray(rec["y_deg"])
        for i, ax in enumerate(axes):
            ax.plot(t, y[:, i], lw=0.8, label=m)
        data += [{"method": m, "t": float(t[k]), **{f"{a}_deg": float(y[k, i]) for i, a in enumerate(_ANGLES)}}
                 for k in range(t.size)]
    if present:
        rec = by[scenario, present[0]]
        r = np.asarray(rec["r_deg"])
        for i, ax in enumerate(axes):
            ax.plot(rec["t"], r[:, i], "k--", lw=0.8, label="reference")
            ax.set_ylabel(f"{_ANGLES[i]} [deg]")
        axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Angles, {scenario} reference")
    fig.tight_layout()
    return fig, data


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["scenario"], r["method"]): r for r in records}
    scenarios = [s for s in SCENARIOS if any(k[0] == s for k in by)]
    methods = [m for m in METHODS if any(k[1] == m for k in by)]
    figures = {}
    for s in scenarios:
        for figs, group in FIGURE_GROUPS.items():
            fig_name = figs[SCENARIOS.index(s)]
            if any((s, m) in by for m in group):
                key = f"{s}-{'-'.join(g.lower() for g in group)}"
                figures[f"e-abs-{key}"] = _bar_figure(plt, by, s, group, fig_name)
        figures[f"angles-{s}"] = _tracking_figure(plt, by, s, ["TA", "RPINV", "ERPINV13", "WLS"])
    if "sine" in scenarios:
        figures["motor-inputs-sine-da-rpinv"] = _inputs_figure(plt, by, "sine", ["DA", "RPINV"])
    amplitudes = {s: getattr(config, f"{s}_amplitude_deg") for s in scenarios}
    periods = {s: getattr(config, f"{s}_period") for s in scenarios}
    g = DEFAULT_GAINS
    notes = [
        f"Closed loop: full nonlinear hover (8.23), RK4 at {config.dt * 1e3:g} ms, {config.t_end:g} s per run; "
        f"thrust voltage u0 = {config.u0} V; Super-Twisting c = {g.c}, lambda = {g.lam}, alpha = {g.alpha} "
        "(phi, theta, psi) for every method; encoders 8192 counts/rev and D(z) of 8.3.6.",
        "References: " + "; ".join(f"{s}: amplitudes (phi, theta, psi) = {amplitudes[s]} deg (theta in antiphase), "
                                   f"period {periods[s]:g} s" for s in scenarios) + ".",
        "e_v = sum ||v - B_u(x^) U^2|| / sum ||v|| over the run; 'saturated' = share of steps with a voltage at "
        "0 or 4 V. The thesis' e_abs are laboratory values in its own (unstated) scaling and on its references, so "
        "compare rankings and ratios, not magnitudes.",
        *_ranking_notes(by, scenarios),
        "Reading Table 8.6: on the sine the thesis' text names ERPINV13, WLA and RPINV as the top three, while its "
        "table puts EPA (24.40) before RPINV (24.59); the ranks above follow the table's numbers.",
        "Methods whose results differ only along the nullspace of B_u(x), the common-mode direction (1, 1, 1, 1) "
        "of (D.2) that changes the thrust but no torque, give the same attitude; that is why WLS, SLS and dynamic "
        "allocation (which adds a penalty on the change of u, W2 = I) track alike here.",
        "Allocator times are measured in the loop around each make_allocator call on a machine shared with other "
        "jobs: 'alloc median / p99 / max' by the wall clock (max values include scheduler pauses), 'alloc CPU' by "
        "the CPU time of the thread in the same calls (no pauses; a clock of ~0.1 us resolution and cost).",
    ]
    tables = {"Table 8.6 analogue: summed tracking error, allocation error, saturation":
              _table_8_6(by, methods, scenarios),
              "Per-angle errors and per-step allocator time": _detail_rows(by)}
    return {"tables": tables,
            "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
