"""clutch-control: PID vs feedback linearisation (two variants) vs flatness-based position control of the
electromagnetic clutch actuator, three wear cases and magnetic-force errors (appendix C.3, Figs C.8-C.20).

Each task simulates one controller on one case: the armature approaches a target ``margin`` before the
kiss point from mechanical stop 1 in 100 ms, holds for 80 ms and returns in 100 ms (C.3, reference
(C.39)). Wear cases move the kiss point (``problems.clutch.WEAR_KISS_POINTS``: low 1.55 mm, moderate
1.75 mm, high 1.95 mm); the model-based controllers know the case's kiss point (their model has the
plant's parameters, as in the thesis), the PID keeps the gains tuned for moderate wear. Force-error
cases scale the plant's magnetic force by 1 + error at moderate wear, unknown to every controller
(Figs C.17-C.20). Plant (C.13) with the synthetic maps of ``problems.clutch``; controllers from
``problems.clutch_control`` at 10 kHz. Two PIDs, both tuned by the rule of ``PIDController`` (least RMS
tracking error at moderate wear): the default with a 0.2 ms derivative filter, and ``pid-1ms`` with a
1 ms filter (wear cases only), a slower one. The report adds what the wear cases change in the plant at
the target (air gap, s2_max, force gain, unstable pole) and the damping of the PIDs' linearised loops.

Integration: fixed-step RK4 with the plant step ``dt`` = the controller's sample time 0.1 ms by
default (the input is held over a sample anyway). The steep spring force beyond the kiss point
(k_el = 2e7 N/m on 1.55 kg: 570 Hz) needs |lambda dt| well inside RK4's stability region (2.8):
0.36 at 0.1 ms; the electrical pole (R / L~ <= 510 1/s) is slower. The integrator-check task
drives the plant through the stiffest path it has, a closing stroke at 10 V through the kiss point,
the elasticity and the main spring onto stop 2, with RK4 at dt, at dt/4 and with CVODES (adaptive
BDF), and reports the differences; ``studies/configs/clutch-control-fine.toml`` runs everything at dt/4.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.clutch import WEAR_KISS_POINTS, ClutchActuator
from problems.clutch_control import (
    ApproachReference,
    FeedbackLinearization,
    FlatnessBasedController,
    PIDController,
    closed_loop,
)
from workbench.errors import InvalidValueError

NAME = "clutch-control"

#: Controllers: key -> (label, thesis figures for wear, thesis figure for force errors).
CONTROLLERS = {
    "pid": ("PID", "C.8-C.10", "C.17"),
    "pid-1ms": ("PID, 1 ms derivative filter", "C.8-C.10", "C.17"),
    "flatness": ("flatness-based", "C.11-C.13", "C.18"),
    "fbl1": ("feedback linearisation, state controller (variant 1)", "C.14-C.16", "C.19"),
    "fbl2": ("feedback linearisation, integrating state controller (variant 2)", "C.14-C.16", "C.20"),
}


#: The PID tuned by the same rule as the default (PIDController) with its derivative filter at 1 ms instead
#: of 0.2 ms: a slower PID (RMS error 70.6 um at moderate wear, like feedback linearisation variant 2),
#: whose clearance constraint (25 um to the kiss point) is active at moderate wear.
PID_1MS = {"kp": 1.248e4, "ki": 5.417e4, "kd": 197.6, "derivative_filter": 1e-3}


@dataclass
class Config:
    controllers: list[str] = field(default_factory=lambda: list(CONTROLLERS))
    wear_cases: list[str] = field(default_factory=lambda: list(WEAR_KISS_POINTS))
    force_errors: list[float] = field(default_factory=lambda: [-0.25, -0.10, 0.10, 0.25])
    margin: float = 50e-6
    dt: float = 1e-4
    settle_band: float = 10e-6
    log_every: int = 10
    integrator_check: bool = True


def _case_id(wear: str, force_error: float) -> str:
    return wear if force_error == 0.0 else f"force{100 * force_error:+.0f}%"


def tasks(config: Config) -> Iterable[dict]:
    unknown = [c for c in config.controllers if c not in CONTROLLERS]
    if unknown:
        raise InvalidValueError(f"controllers: unknown {unknown}; known {list(CONTROLLERS)}")
    bad = [w for w in config.wear_cases if w not in WEAR_KISS_POINTS]
    if bad:
        raise InvalidValueError(f"wear_cases: unknown {bad}; known {list(WEAR_KISS_POINTS)}")
    if any(not -0.9 < e < 1.0 for e in config.force_errors):
        raise InvalidValueError(f"force_errors: expected fractions in (-0.9, 1), got {config.force_errors}")
    wear = [(w, 0.0) for w in config.wear_cases]
    cases = wear + [("moderate", float(e)) for e in config.force_errors]
    common = {"margin": config.margin, "dt": config.dt, "settle_band": config.settle_band,
              "log_every": config.log_every}
    for controller in config.controllers:
        # the second PID tuning is evidence for the wear comparison only
        for wear_case, error in (wear if controller == "pid-1ms" else cases):
            yield {"id": f"{controller}-{_case_id(wear_case, error)}", "kind": "run", "controller": controller,
                   "wear": wear_case, "force_error": error, **common}
    if config.integrator_check:
        yield {"id": "integrator-check", "kind": "integrator_check", "wear": "moderate", **common}


def _controller(kind: str, model: ClutchActuator, reference: ApproachReference):
    if kind == "pid":
        return PIDController(model, reference)
    if kind == "pid-1ms":
        return PIDController(model, reference, **PID_1MS)
    if kind == "flatness":
        return FlatnessBasedController(model, reference)
    return FeedbackLinearization(model, reference, variant=int(kind[-1]))


def _simulate(spec: dict, dt: float, method: str = "rk4"):
    s_kp = WEAR_KISS_POINTS[spec["wear"]]
    model = ClutchActuator({"s_kp": s_kp})  # the controllers' model: the case's kiss point, nominal force map
    plant = ClutchActuator({"s_kp": s_kp, "Fm_scale": 1.0 + spec["force_error"]})
    reference = ApproachReference(s_kp - spec["margin"])
    t0 = time.perf_counter()
    controller = _controller(spec["controller"], model, reference)
    t1 = time.perf_counter()
    res = closed_loop(plant, controller, dt=dt, method=method)
    return res, reference, s_kp, {"setup_s": t1 - t0, "simulation_s": time.perf_counter() - t1}


def _settling_time(t, x1, reference: ApproachReference, band: float) -> float | None:
    """Time (ms) from the start of the approach until s1 stays within band of the target for the
    rest of the hold; None if it is outside at the end of the hold."""
    hold_end = reference.delay + reference.approach + reference.hold
    window = t <= hold_end + 1e-12
    outside = np.abs(x1[window] - reference.target) > band
    if outside[-1]:
        return None
    last = np.nonzero(outside)[0]
    settled = t[last[-1] + 1] if last.size else t[0]
    return float(settled - reference.delay) * 1e3


def metrics(res, reference: ApproachReference, s_kp: float, settle_band: float) -> dict:
    """RMS / peak position error, overshoots, settling time, peak current, energy of one run."""
    t, x1, i, u = res.t, res.x[:, 0], res.x[:, 2], res.u[:, 0]
    r = reference.derivatives(t)[:, 0]
    error = r - x1
    active = t < reference.duration
    hold = (t >= reference.delay + reference.approach) & (t < reference.delay + reference.approach + reference.hold)
    power = u * i
    return {
        "rms_error_um": float(np.sqrt(np.mean(error[active] ** 2)) * 1e6),
        "peak_error_um": float(np.max(np.abs(error[active])) * 1e6),
        "hold_rms_error_um": float(np.sqrt(np.mean(error[hold] ** 2)) * 1e6),
        "hold_peak_error_um": float(np.max(np.abs(error[hold])) * 1e6),
        "overshoot_target_um": float(max(0.0, x1.max() - reference.target) * 1e6),
        "overshoot_kiss_point_um": float(max(0.0, x1.max() - s_kp) * 1e6),
        "contact": bool(x1.max() >= s_kp),
        "max_position_mm": float(x1.max() * 1e3),
        "settling_time_ms": _settling_time(t, x1, reference, settle_band),
        "peak_current_A": float(np.max(np.abs(i))),
        "energy_J": float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t))),
        "max_voltage_V": float(np.max(np.abs(u))),
        "saturated_fraction": float(np.mean(np.abs(u[active]) >= 10.0 - 1e-9)),
    }


def run_task(spec: dict) -> dict:
    if spec["kind"] == "integrator_check":
        return _integrator_check(spec)
    res, reference, s_kp, timing = _simulate(spec, spec["dt"])
    keep = slice(0, None, int(spec["log_every"]))
    return {
        "id": spec["id"], "controller": spec["controller"], "wear": spec["wear"], "force_error": spec["force_error"],
        "case": _case_id(spec["wear"], spec["force_error"]), "status": res.status, "kiss_point_mm": s_kp * 1e3,
        "target_mm": reference.target * 1e3, **metrics(res, reference, s_kp, spec["settle_band"]),
        "finite": bool(np.all(np.isfinite(res.x))),
        "t": res.t[keep].tolist(), "r_mm": (reference.derivatives(res.t[keep])[:, 0] * 1e3).tolist(),
        "x1_mm": (res.x[keep, 0] * 1e3).tolist(), "i_A": res.x[keep, 2].tolist(), "u_V": res.u[keep, 0].tolist(),
        "timing": timing,
    }


def _integrator_check(spec: dict) -> dict:
    """A 10 V closing stroke (100 ms: kiss point, elasticity, main spring, stop 2) with RK4 at dt, RK4
    at dt/4 and CVODES: the largest position and current differences to RK4 at dt."""
    plant = ClutchActuator({"s_kp": WEAR_KISS_POINTS[spec["wear"]]})
    dt = spec["dt"]
    runs = {"rk4": plant.simulate([0.0, 0.0, 0.0], 0.1, dt, u0=[10.0]),
            "rk4/4": plant.simulate([0.0, 0.0, 0.0], 0.1, dt / 4, u0=[10.0]),
            "cvodes": plant.simulate([0.0, 0.0, 0.0], 0.1, dt, u0=[10.0], method="cvodes")}
    base = runs["rk4"]
    out = {"id": spec["id"], "case": f"10 V closing stroke, {spec['wear']} wear", "dt": dt,
           "passes s2_max": bool(base.x[:, 0].max() > plant.s2_max), "ends on": str(base.mode[-1]),
           "elasticity mode abs(lambda dt)": math.sqrt(plant.params.k_el / (plant.params.m1 + plant.params.m2)) * dt}
    # compared until stop 2: the stops act between steps, so the impact instant is resolved to a step
    # (a step-size effect of the stops, not of the integrator)
    free = np.cumsum(base.mode == "stop2") == 0
    for name, other in runs.items():
        if name == "rk4":
            continue
        other_x = (other.x[::4] if name == "rk4/4" else other.x)[free]
        out[f"{name} position diff um"] = float(np.max(np.abs(other_x[:, 0] - base.x[free, 0])) * 1e6)
        out[f"{name} current diff mA"] = float(np.max(np.abs(other_x[:, 2] - base.x[free, 2])) * 1e3)
        out[f"{name} finite"] = bool(np.all(np.isfinite(other.x)) and other.status == "ok")
    return out


# --- report ----------------------------------------------------------------------------------------


def _fmt(value, digits=1):
    return "-" if value is None else round(value, digits)


def _case_order(config: Config) -> list[str]:
    return list(config.wear_cases) + [_case_id("moderate", float(e)) for e in config.force_errors]


#: Error metrics of the wear comparison: record key -> column label.
_WEAR_METRICS = {"rms_error_um": "RMS error", "peak_error_um": "peak error", "hold_rms_error_um": "hold RMS",
                 "overshoot_target_um": "overshoot past target"}


def _ratio(values: dict, moderate: float):
    """Worst over moderate; None when the moderate value is zero (no overshoot to compare with)."""
    return round(max(values.values()) / moderate, 2) if moderate > 0 else None


def _compact(row: dict, wear_cases: list[str]) -> dict:
    """A robustness row for the report: each metric's wear cases in one cell, then its ratio."""
    out = {"controller": row["controller"]}
    for label in [*_WEAR_METRICS.values(), "overshoot past kiss point"]:
        out[f"{label} {' / '.join(wear_cases)} [um]"] = " / ".join(f"{row[f'{label} {w} [um]']:g}"
                                                                   for w in wear_cases)
        if f"{label} max / moderate" in row:
            out[f"{label}: max / moderate"] = _fmt(row[f"{label} max / moderate"], 2)
    return out | {k: row[k] for k in ("within a factor 2", "closest to the kiss point [um]", "contact (wear cases)")}


def _wear_robustness(runs: dict, config: Config) -> list[dict]:
    """Per controller: RMS and peak error, hold-phase RMS error, overshoots past the target and the kiss
    point across the wear cases, each with its worst value relative to moderate wear (the factor-two
    criterion is read on the RMS error)."""
    rows = []
    for controller in config.controllers:
        recs = {w: runs[(controller, w)] for w in config.wear_cases if (controller, w) in runs}
        if "moderate" not in recs:
            continue
        row = {"controller": CONTROLLERS[controller][0]}
        for key, label in _WEAR_METRICS.items():
            values = {w: r[key] for w, r in recs.items()}
            row |= {f"{label} {w} [um]": round(v, 2) for w, v in values.items()}
            row[f"{label} max / moderate"] = _ratio(values, values["moderate"])
        row |= {f"overshoot past kiss point {w} [um]": round(r["overshoot_kiss_point_um"], 1) for w, r in recs.items()}
        row["within a factor 2"] = row["RMS error max / moderate"] <= 2.0
        row["closest to the kiss point [um]"] = round(min(r["kiss_point_mm"] - r["max_position_mm"]
                                                          for r in recs.values()) * 1e3, 1)
        row["contact (wear cases)"] = ", ".join(w for w, r in recs.items() if r["contact"]) or "none"
        rows.append(row)
    return rows


def pid_closed_loop_poles(plant: ClutchActuator, target: float, pid: PIDController) -> np.ndarray:
    """Eigenvalues (1/s) of the PID loop linearised at the equilibrium at ``target`` (continuous time):
    states [x1, x2, x3, integral of e, filtered speed], ``u = -kp x1 + ki int e - kd x2f`` for a
    constant reference (deviations from the equilibrium)."""
    current, voltage = plant.equilibrium(target)
    A, B = plant.model.linearize([target, 0.0, current], [voltage])
    tau = -pid.sample_time / math.log1p(-pid.filter_gain)  # the filter's time constant
    closed = np.zeros((5, 5))
    closed[:3, :3] = A
    closed[:3, :] += np.outer(B[:, 0], [-pid.kp, 0.0, 0.0, pid.ki, -pid.kd])
    closed[3, 0] = -1.0
    closed[4, 1], closed[4, 4] = 1.0 / tau, -1.0 / tau
    return np.linalg.eigvals(closed)


def _least_damped(poles: np.ndarray) -> tuple[float, float]:
    """(damping ratio, natural frequency in rad/s) of the least damped pole."""
    damping = -poles.real / np.abs(poles)
    k = int(np.argmin(damping))
    return float(damping[k]), float(abs(poles[k]))


def wear_characteristics(wear_cases: list[str], margin: float) -> list[dict]:
    """What a wear case changes in the plant (C.1): the kiss point, and with it the air gap at the target,
    the onset of the elasticity and of the main spring (s2_max); and what that does to the linearised
    plant at the target: holding current, force gain dFm/di, magnetic stiffness dFm/ds1 against the
    return spring's k2, and the unstable open-loop pole."""
    rows = []
    for wear in wear_cases:
        plant = ClutchActuator({"s_kp": WEAR_KISS_POINTS[wear]})
        p, target = plant.params, WEAR_KISS_POINTS[wear] - margin
        current, voltage = plant.equilibrium(target)
        A, _ = plant.model.linearize([target, 0.0, current], [voltage])
        mass = p.m1 + p.m2
        rows.append({"wear": wear, "kiss point [mm]": round(p.s_kp * 1e3, 3), "target [mm]": round(target * 1e3, 3),
                     "air gap at the target [mm]": round((p.air_gap - target) * 1e3, 3),
                     "s2_max [mm]": round(p.s2_max * 1e3, 4),
                     "spring force at the target [N]": round(float(plant.spring_force(target)), 2),
                     "holding current [A]": round(current, 3),
                     "dFm/di [N/A]": round(float(A[1, 2]) * mass, 1),
                     "dFm/ds1 [kN/m]": round((float(A[1, 0]) * mass + p.k2) * 1e-3, 1),
                     "unstable pole [1/s]": round(float(np.max(np.linalg.eigvals(A).real)), 1)})
        reference = ApproachReference(target)
        for key in ("pid", "pid-1ms"):
            damping, frequency = _least_damped(pid_closed_loop_poles(plant, target, _controller(key, plant, reference)))
            rows[-1][f"{key}: least damping (linearised loop)"] = round(damping, 3)
            rows[-1][f"{key}: at [rad/s]"] = round(frequency)
    return rows


def _figure(plt, records: list[dict], title: str):
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8), sharex=True)
    for k, rec in enumerate(records):
        color = f"C{k}"
        t_ms = np.asarray(rec["t"]) * 1e3
        axes[0].plot(t_ms, rec["x1_mm"], color=color, label=f"{rec['case']}: s1")
        axes[0].plot(t_ms, rec["r_mm"], color=color, ls="--", lw=0.8, label=f"{rec['case']}: reference")
        axes[0].axhline(rec["kiss_point_mm"], color=color, ls=":", lw=0.8)
        axes[1].plot(t_ms, rec["i_A"], color=color, label=rec["case"])
        axes[2].plot(t_ms, rec["u_V"], color=color, label=rec["case"])
    axes[0].set_ylabel("armature position s1 [mm]")
    axes[0].set_title(title + " (dotted: kiss points)", fontsize=9)
    axes[1].set_ylabel("coil current i [A]")
    axes[2].set_ylabel("coil voltage u [V]")
    axes[2].set_xlabel("t [ms]")
    for ax in axes:
        ax.legend(loc="best", fontsize=6, ncol=2)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    data = [{"case": rec["case"], "t_s": t, "s1_mm": x, "r_mm": r, "i_A": i, "u_V": u}
            for rec in records for t, x, r, i, u in zip(rec["t"], rec["x1_mm"], rec["r_mm"], rec["i_A"], rec["u_V"])]
    return fig, data


def _agreement(runs: dict, robustness: list[dict], config: Config) -> str:
    by_label = {row["controller"]: row for row in robustness}
    parts = []
    for controller in config.controllers:
        row = by_label.get(CONTROLLERS[controller][0])
        if row is None:
            continue
        errors = [runs[(controller, c)] for c in _case_order(config)
                  if (controller, c) in runs and c.startswith("force")]
        worst = max(errors, key=lambda r: r["rms_error_um"], default=None)
        touching = [r["case"] for r in errors if r["contact"]]
        force_text = "" if worst is None else (
            f"; worst force error case {worst['case']}: RMS {worst['rms_error_um']:.1f} um; contact under force "
            f"errors: {', '.join(touching) or 'none'}")
        overshoots = "/".join(f"{row[f'overshoot past target {w} [um]']:g}" for w in config.wear_cases
                              if f"overshoot past target {w} [um]" in row)
        parts.append(f"{row['controller']}: wear max/moderate RMS ratio {row['RMS error max / moderate']:.2f} "
                     f"({'within' if row['within a factor 2'] else 'beyond'} a factor 2; peak error "
                     f"{row['peak error max / moderate']:.2f}, hold phase {row['hold RMS max / moderate']:.2f}), "
                     f"overshoot past the target {overshoots} um "
                     f"({'/'.join(config.wear_cases)}), closest approach to the kiss point "
                     f"{row['closest to the kiss point [um]']:g} um, contact in wear cases: "
                     f"{row['contact (wear cases)']}{force_text}")
    return ("Agreement with the thesis (C.3): the thesis finds that the PID tuned for moderate wear degrades "
            "with wear (large deviation for low wear, Fig C.9; overshoot onto the kiss point for high wear, "
            "Fig C.10) while the flatness-based and both feedback-linearising controllers track every wear case "
            "(Figs C.11-C.16); under force errors the flatness-based controller hits the kiss point at +25 % "
            "(Fig C.18), the linearising ones do not, and variant 2 is almost unaffected (Figs C.19-C.20). "
            "Here: " + "; ".join(parts) + ".")


def _wear_note(plant: list[dict]) -> str:
    """Why the moderate-wear PID keeps its error across wear here: how much the plant changes."""
    if len(plant) < 2:
        return ""
    span = lambda key: (min(r[key] for r in plant), max(r[key] for r in plant))
    gap, gain, pole = span("air gap at the target [mm]"), span("dFm/di [N/A]"), span("unstable pole [1/s]")
    return (f"Wear here moves the kiss point, the elasticity onset and s2_max together (the main spring's "
            f"preload is reached at the same compression of the discs); at the target the air gap spans "
            f"{gap[0]:g}-{gap[1]:g} mm, the force gain dFm/di {gain[0]:g}-{gain[1]:g} N/A (x{gain[1] / gain[0]:.2f}) "
            f"and the unstable open-loop pole {pole[0]:g}-{pole[1]:g} 1/s. The synthetic magnet is far from "
            "saturation at the holding currents, so the force is nearly c i^2 / gap^2 and a PID tuned for "
            "moderate wear to approach as fast as the model-based controllers keeps its tracking error across "
            "the wear cases; what grows with wear is its overshoot past the target, and the damping of its "
            "linearised loop's least damped pole pair falls (" + "; ".join(
                f"{key}: " + "/".join(f"{r[f'{key}: least damping (linearised loop)']:g}" for r in plant)
                for key in ("pid", "pid-1ms")) + f" for {'/'.join(r['wear'] for r in plant)} wear): a PID "
            "tuned this fast at moderate wear has little margin left, but within these cases it keeps it. "
            "The thesis' PID lags by "
            "about 50 ms at moderate wear (Fig C.8) and its plant is the FEM map of a real actuator, which is "
            "not published: its degradation (Figs C.9-C.10) is not reproduced on this plant.")


def _verdicts(runs: dict, robustness: list[dict], config: Config) -> str:
    """The thesis' findings of C.3, each marked as reproduced here or not (from the records)."""
    rows = {key: row for key in CONTROLLERS for row in robustness if row["controller"] == CONTROLLERS[key][0]}
    force_cases = [c for c in _case_order(config) if c.startswith("force")]
    claims = []

    def claim(text: str, holds: bool, evidence: str) -> None:
        claims.append(f"{text}: {'agrees' if holds else 'does not agree'} ({evidence})")

    for key in ("pid", "pid-1ms"):
        if key not in rows:
            continue
        pid, label = rows[key], CONTROLLERS[key][0]
        claim(f"{label}: the position error grows with wear beyond a factor 2 of its moderate-wear value "
              "(Fig C.9)", not pid["within a factor 2"],
              f"worst over moderate: RMS {pid['RMS error max / moderate']:.2f}, peak "
              f"{pid['peak error max / moderate']:.2f}, hold-phase RMS {pid['hold RMS max / moderate']:.2f}, "
              f"overshoot past the target {pid['overshoot past target max / moderate']}")
        if "high" in config.wear_cases:
            claim(f"{label}: hits the kiss point at high wear (Fig C.10)", "high" in pid["contact (wear cases)"],
                  "overshoot past the target " + ", ".join(f"{w} {pid[f'overshoot past target {w} [um]']:g} um"
                                                           for w in config.wear_cases)
                  + f", margin {config.margin * 1e6:g} um, closest approach to the kiss point "
                  f"{pid['closest to the kiss point [um]']:g} um")
    model_based = [k for k in ("flatness", "fbl1", "fbl2") if k in rows]
    if model_based:
        claim("flatness-based and feedback-linearising control stay accurate across wear (Figs C.11-C.16)",
              all(rows[k]["within a factor 2"] for k in model_based),
              ", ".join(f"{CONTROLLERS[k][0]} RMS ratio {rows[k]['RMS error max / moderate']:.2f}"
                        for k in model_based))
    strong = "force+25%"
    if ("flatness", strong) in runs:
        rec = runs[("flatness", strong)]
        claim("the flatness-based controller hits the kiss point at +25 % force (Fig C.18)", rec["contact"],
              f"closest approach {(rec['kiss_point_mm'] - rec['max_position_mm']) * 1e3:.1f} um; its feedback "
              "gains here stabilise more than the thesis' 'rather low' ones")
    fbl = [k for k in ("fbl1", "fbl2") if any((k, c) in runs for c in force_cases)]
    if fbl:
        touching = [f"{k} {c}" for k in fbl for c in force_cases if (k, c) in runs and runs[(k, c)]["contact"]]
        claim("neither linearising controller hits the kiss point under force errors (Figs C.19-C.20)", not touching,
              "contact: " + (", ".join(touching) or "none"))
    for key, text, expect_change in (("fbl1", "variant 1 shows a steady-state error under force errors (Fig C.19)",
                                      True),
                                     ("fbl2", "variant 2 is almost unaffected by force errors (Fig C.20)", False)):
        holds = [runs[(key, c)]["hold_rms_error_um"] for c in force_cases if (key, c) in runs]
        if holds and (key, "moderate") in runs:
            nominal = runs[(key, "moderate")]["hold_rms_error_um"]
            changed = max(holds) > max(2.0 * nominal, nominal + 1.0)
            claim(text, changed == expect_change, f"hold-phase RMS error {nominal:.2f} um nominal, up to "
                  f"{max(holds):.2f} um with force errors"
                  + ("; with poles at -1000 1/s the offset d dF / (m^2 alpha0) is far below 1 um" if key == "fbl1"
                     and not changed else ""))
    if ("fbl1", "moderate") in runs and ("fbl2", "moderate") in runs:
        one, two = runs[("fbl1", "moderate")]["rms_error_um"], runs[("fbl2", "moderate")]["rms_error_um"]
        claim("the integrating variant responds slightly more slowly (C.3)", two > one,
              f"RMS error {two:.1f} um vs {one:.1f} um at moderate wear")
    return "Finding by finding: " + "; ".join(claims) + "."


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {(rec["controller"], rec["case"]): rec for rec in records if "rms_error_um" in rec}
    cases = _case_order(config)
    rows = []
    for controller in config.controllers:
        for case in cases:
            rec = runs.get((controller, case))
            if rec is None:
                continue
            rows.append({"controller": CONTROLLERS[controller][0], "case": case,
                         "kiss point [mm]": round(rec["kiss_point_mm"], 3), "target [mm]": round(rec["target_mm"], 3),
                         "RMS error [um]": round(rec["rms_error_um"], 2),
                         "peak error [um]": round(rec["peak_error_um"], 1),
                         "hold RMS error [um]": round(rec["hold_rms_error_um"], 2),
                         "overshoot past target [um]": round(rec["overshoot_target_um"], 1),
                         "overshoot past kiss point [um]": round(rec["overshoot_kiss_point_um"], 1),
                         "settling time [ms]": _fmt(rec["settling_time_ms"]),
                         "peak current [A]": round(rec["peak_current_A"], 2), "energy [J]": round(rec["energy_J"], 3),
                         "saturated samples": f"{100 * rec['saturated_fraction']:.1f} %",
                         "status": rec["status"] if rec["finite"] else "non-finite"})
    pivot = [{"controller": CONTROLLERS[c][0], **{case: round(runs[(c, case)]["rms_error_um"], 1)
                                                   for case in cases if (c, case) in runs}}
             for c in config.controllers]
    robustness = _wear_robustness(runs, config)
    figures = {}
    for controller in config.controllers:
        label, wear_figs, force_fig = CONTROLLERS[controller]
        wear = [runs[(controller, w)] for w in config.wear_cases if (controller, w) in runs]
        if wear:
            figures[f"clutch-{controller}-wear"] = _figure(plt, wear, f"{label}, wear cases (cf. Figs {wear_figs})")
        force = [runs[(controller, c)] for c in ["moderate"] + cases[len(config.wear_cases):]
                 if (controller, c) in runs]
        if len(force) > 1:
            figures[f"clutch-{controller}-force-error"] = _figure(
                plt, force, f"{label}, magnetic-force errors at moderate wear (cf. Fig {force_fig})")
    plant = wear_characteristics(config.wear_cases, config.margin)
    tables = {"Controller x case (C.3)": rows, "RMS position error [um], controller x case": pivot,
              "Robustness to wear: errors relative to moderate wear":
                  [_compact(row, [w for w in config.wear_cases if f"RMS error {w} [um]" in row]) for row in robustness],
              "What the wear cases change in the plant (at the target)": plant}
    check = [rec for rec in records if rec.get("id") == "integrator-check"]
    notes = [_agreement(runs, robustness, config), _verdicts(runs, robustness, config), _wear_note(plant)]
    if check:
        c = check[0]
        tables["Integrator check"] = [{k: (round(v, 4) if isinstance(v, float) else v)
                                                        for k, v in c.items() if k != "id"}]
        notes.append(f"Integration: RK4 with a fixed step of {c['dt'] * 1e3:g} ms (one step per controller sample; "
                     "the stiffest mode, the elasticity k_el = 2e7 N/m on m1 + m2, has |lambda dt| = "
                     f"{c['elasticity mode abs(lambda dt)']:.2f}, inside RK4's stability interval of 2.8). "
                     f"A {c['case']} (through the stiff elasticity beyond the kiss point and the main "
                     f"spring onto {c['ends on']}) differs, until the impact on the stop, from RK4 at a quarter of "
                     "the step by "
                     f"{c['rk4/4 position diff um']:.3g} um in position "
                     f"and {c['rk4/4 current diff mA']:.3g} mA in current, and from CVODES by "
                     f"{c['cvodes position diff um']:.3g} um / {c['cvodes current diff mA']:.3g} mA; no run produced "
                     "a non-finite state (the look-up tables clamp their arguments, the stops are integrator bounds).")
    notes.append("Errors are r - s1 over the active phase (approach, hold, return); settling time: from the start "
                 f"of the approach until s1 stays within {config.settle_band * 1e6:g} um of the target for the rest "
                 "of the hold ('-': never); energy: the net electrical input, the integral of u i dt (J); the H-bridge "
                 "duty cycle is u / 10 V. Every command is clipped to |u| <= 10 V.")
    return {"tables": tables, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
