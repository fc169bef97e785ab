"""clutch-identification: the test-bed identification of appendix C.5 on synthetic measurements.

Truth: the clutch actuator of ``problems.clutch`` (its synthetic magnetic maps, springs and
damping), so every identified quantity can be compared with the value it should recover.

* Magnetic force and resistance (C.5.1): springs removed, the armature blocked at ``positions``
  positions between 0 and s1_max; the PWM duty cycle d rises in 2.5 % steps from 0 to 95 % and back
  (77 stationary points per position, 1540 in all). At each point the current is
  i = u_sup d / R(T) and the force sensor reads Fm(s1, i); the fixation yields (the position rises
  by Fm / ``fixation_stiffness``), the coil warms from 25 C to ``temperature_end`` over the campaign,
  and current, force, position and temperature are read with noise. The force map is fitted by a
  least-squares 2-D polynomial of total degree 9 in the scaled (position, current); R = u_sup d / i
  (C.41) at every point with d > 0, and R(T) = R25 (1 + alpha (T - 25)) by a linear fit.
* Inductance (C.5.2), per position: the current transient after every duty step is simulated with
  the model's current dynamics at fixed position (C.13c with x2 = 0: L~ di/dt = u - R i), sampled at
  ``step_sample_time`` and read with noise. Step 1 (C.42)-(C.44): per step, R^ from the step's
  stationary values and L^* by least squares of the first-order step response (Gauss-Newton on
  log L^). Step 2 (C.45)-(C.52): per position, L1, L2 from the constrained least-squares problem
  (C.48) with (C.49)-(C.52), solved as a QP through ``workbench.qp`` (Clarabel), strict inequalities
  with a margin of 1e-9; the L1 data of all positions are fitted by a 2-D polynomial of degree 5.
  Truth: L^* is the incremental inductance L~ = L + dL/di i (C.17) at the step's mean current (C.46);
  L1 and L2 are compared with L and dL/di there (the split is fixed only by the constraints, since
  (C.48) has twice as many unknowns as data).
* Springs and elasticities (C.5.3): the force that holds the armature at ``spring_points`` positions
  in [0, s1_max], with noise; one straight line per region (return spring below the kiss point,
  return spring + elasticity up to s2_max, main spring beyond; the region limits taken as known),
  which gives F2_pl, k2, k_el, F1_pl and k1.
* Damping (C.5.4): a voltage step (from the current that balances the return spring's preload at
  s1 = 0 to ``damping_voltage``) moves the armature towards the kiss point; its measured position is
  fitted by the simulation-based NLP of ``workbench.identify`` (single shooting, IPOPT) for the
  damping d2 that acts below s2_max (C.16); d1 acts only beyond s2_max and is not excited. The
  other parameters are at their true values here (the identified ones differ by the errors above).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from problems.clutch import ClutchActuator
from workbench.identify import Experiment, estimate, simulate
from workbench.qp import QP, solve_qp

NAME = "clutch-identification"
PARTS = ("force", "inductance", "springs", "damping")


@dataclass
class Config:
    seed: int = 0
    positions: int = 20
    duty_step: float = 2.5
    duty_max: float = 95.0
    supply_voltage: float = 10.0
    temperature_end: float = 42.0
    fixation_stiffness: float = 5e7
    force_noise: float = 2.0
    current_noise: float = 5e-3
    position_noise: float = 1e-6
    temperature_noise: float = 0.1
    force_degree: int = 9
    inductance_degree: int = 5
    step_sample_time: float = 5e-3
    step_samples: int = 200
    spring_points: int = 200
    spring_noise: float = 0.5
    damping_voltage: float = 2.0
    damping_duration: float = 0.1
    damping_dt: float = 1e-4
    damping_start: float = 150.0


def tasks(config: Config) -> Iterable[dict]:
    for part in PARTS:
        yield {"id": part, "part": part, "config": dict(config.__dict__)}


def run_task(spec: dict) -> dict:
    config = Config(**spec["config"])
    tic = time.perf_counter()
    record = {"force": force_and_resistance, "inductance": inductance, "springs": springs,
              "damping": damping}[spec["part"]](config)
    record["part"] = spec["part"]
    record["timing"] = {"seconds": time.perf_counter() - tic}
    return record


# ---------------------------------------------------------------------------------------------
# C.5.1 stationary points: magnetic force map and resistance
# ---------------------------------------------------------------------------------------------


def duty_sequence(config: Config) -> np.ndarray:
    """Duty cycles of one experiment: 0, 2.5, ..., 95 % and back to 0 (as fractions)."""
    up = np.arange(0.0, config.duty_max + 1e-9, config.duty_step)
    return np.concatenate([up, up[-2::-1]]) / 100.0


def stationary_points(config: Config) -> dict[str, np.ndarray]:
    """The campaign of C.5.1: true and measured position, current, force, temperature per point."""
    clutch = ClutchActuator()
    p = clutch.params
    rng = np.random.default_rng([config.seed, 51])
    duty = duty_sequence(config)
    blocked = np.linspace(0.0, p.s1_max, config.positions)
    n = duty.size
    T = 25.0 + (config.temperature_end - 25.0) * np.arange(config.positions * n) / (config.positions * n - 1)
    d = np.tile(duty, config.positions)
    s_fixed = np.repeat(blocked, n)
    R = p.R25 * (1 + p.alpha_R * (T - 25.0))
    i = config.supply_voltage * d / R
    # the fixation yields under the force: a few fixed-point steps of s = s_fixed + Fm(s, i) / k
    s = s_fixed.copy()
    for _ in range(5):
        s = s_fixed + clutch.magnetic_force(s, i) / config.fixation_stiffness
    F = clutch.magnetic_force(s, i)
    noise = lambda scale: scale * rng.normal(size=s.size)
    return {"s": s, "i": i, "F": F, "T": T, "d": d, "s_meas": s + noise(config.position_noise),
            "i_meas": i + noise(config.current_noise), "F_meas": F + noise(config.force_noise),
            "T_meas": T + noise(config.temperature_noise), "R": R}


def _powers(degree: int) -> list[tuple[int, int]]:
    return [(a, b) for a in range(degree + 1) for b in range(degree + 1 - a)]


def polynomial_fit(x: np.ndarray, y: np.ndarray, z: np.ndarray, degree: int):
    """Least-squares 2-D polynomial of total degree ``degree`` in x, y scaled to [-1, 1]; returns an
    evaluator (x, y) -> z."""
    lo = np.array([x.min(), y.min()])
    hi = np.array([x.max(), y.max()])
    powers = _powers(degree)

    def basis(xv, yv):
        u = 2 * (np.asarray(xv) - lo[0]) / (hi[0] - lo[0]) - 1
        v = 2 * (np.asarray(yv) - lo[1]) / (hi[1] - lo[1]) - 1
        return np.stack([u**a * v**b for a, b in powers], axis=-1)

    coefficients, *_ = np.linalg.lstsq(basis(x, y), z, rcond=None)
    return lambda xv, yv: basis(xv, yv) @ coefficients


def force_and_resistance(config: Config) -> dict:
    data = stationary_points(config)
    clutch = ClutchActuator()
    fit = polynomial_fit(data["s_meas"], data["i_meas"], data["F_meas"], config.force_degree)
    residual = data["F_meas"] - fit(data["s_meas"], data["i_meas"])
    F_max = float(np.max(np.abs(data["F_meas"])))
    # against the truth on the operating range (inside the measured hull: positions x currents)
    S, I = np.meshgrid(np.linspace(0, clutch.params.s1_max, 40), np.linspace(0, data["i"].max(), 40))
    true_error = fit(S, I) - clutch.magnetic_force(S, I)
    measured = data["d"] > 0
    R_meas = config.supply_voltage * data["d"][measured] / data["i_meas"][measured]  # (C.41)
    T_meas = data["T_meas"][measured]
    slope, intercept = np.polyfit(T_meas - 25.0, R_meas, 1)
    return {"points": int(data["s"].size), "F_max": F_max, "mse": float(np.mean(residual**2)),
            "rmse_percent_of_max": float(100 * np.sqrt(np.mean(residual**2)) / F_max),
            "mse_percent_of_max": float(100 * np.mean(residual**2) / F_max),
            "truth_rms_error": float(np.sqrt(np.mean(true_error**2))),
            "truth_max_error": float(np.max(np.abs(true_error))),
            "R25": float(intercept), "alpha_R": float(slope / intercept),
            "R25_true": clutch.params.R25, "alpha_R_true": clutch.params.alpha_R,
            "R_points": int(measured.sum())}


# ---------------------------------------------------------------------------------------------
# C.5.2 inductance
# ---------------------------------------------------------------------------------------------


def step_transients(config: Config, positions: np.ndarray, clutch: ClutchActuator, rng: np.random.Generator):
    """Current transients after every duty step at each fixed position (C.13c with x2 = 0), by RK4 on
    a quarter of the sample time, all steps of all positions at once; returns (t, position, u before,
    u after, measured currents (steps x samples)), one row per step."""
    R = clutch.resistance
    u = config.supply_voltage * duty_sequence(config)
    u_before = np.tile(u[:-1], positions.size)
    u_after = np.tile(u[1:], positions.size)
    s = np.repeat(positions, u.size - 1)
    i = u_before / R  # stationary before the step
    h = config.step_sample_time / 4
    maps = clutch.maps.map(s.size)

    def rate(current):
        return (u_after - R * current) / np.asarray(maps(s, current)[5]).ravel()  # L~ (C.17)

    samples = [i.copy()]
    for _ in range(config.step_samples - 1):
        for _ in range(4):
            k1 = rate(i)
            k2 = rate(i + h / 2 * k1)
            k3 = rate(i + h / 2 * k2)
            k4 = rate(i + h * k3)
            i = i + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        samples.append(i.copy())
    currents = np.array(samples).T
    t = np.arange(config.step_samples) * config.step_sample_time
    return t, s, u_before, u_after, currents + config.current_noise * rng.normal(size=currents.shape)


def step_inductances(t, du, di_meas) -> tuple[np.ndarray, np.ndarray]:
    """Step 1 (C.42)-(C.44): R^ from the stationary values, L^* minimising the squared error of the
    response di = du / R^ (1 - exp(-R^ t / L^)) (Gauss-Newton on log L^, every step at once)."""
    tail = max(t.size // 10, 5)
    R_hat = du / np.mean(di_meas[:, -tail:], axis=1)
    log_L = np.log(np.full(du.size, 0.05))
    for _ in range(50):
        L = np.exp(log_L)
        decay = np.exp(-np.outer(R_hat / L, t))
        response = (du / R_hat)[:, None] * (1 - decay)
        # d response / d log L = -(du / R^) decay * (R^ t / L)
        jac = -(du / R_hat)[:, None] * decay * (R_hat / L)[:, None] * t[None, :]
        error = di_meas - response
        step = np.sum(jac * error, axis=1) / np.maximum(np.sum(jac**2, axis=1), 1e-300)
        log_L = log_L + np.clip(step, -1, 1)
        if np.max(np.abs(step)) < 1e-12:
            break
    return np.exp(log_L), R_hat


def constrained_split(L_hat: np.ndarray, x_hat: np.ndarray, first: int = 3, margin: float = 1e-9):
    """Step 2 (C.48)-(C.52): L1, L2 minimising ||L - L1 - X L2||^2 under the constraints, as a QP."""
    n = L_hat.size
    A = np.hstack([np.eye(n), np.diag(x_hat)])
    H = 2 * A.T @ A
    g = -2 * A.T @ L_hat
    L1_max = float(np.mean(L_hat[:first]))  # (C.49): small currents, L2 negligible
    rising = x_hat[1:] > x_hat[:-1]
    D = np.eye(n)[1:] - np.eye(n)[:-1]  # row i: x_i - x_(i-1)
    sign = np.where(rising, 1.0, -1.0)[:, None]
    rows = [np.hstack([sign * D, np.zeros_like(D)]),  # (C.50): L1 falls as the current rises
            np.hstack([np.zeros_like(D), -sign * D])]  # (C.52): L2 rises as the current rises
    b = [np.where(rising, 0.0, -margin), np.where(rising, -margin, 0.0)]
    lb = np.concatenate([np.full(n, margin), np.full(n, -np.inf)])  # (C.49)
    ub = np.concatenate([np.full(n, L1_max), np.full(n, -margin)])  # (C.49), (C.51)
    sol = solve_qp(QP(H, g, A_in=np.vstack(rows), b_in=np.concatenate(b), lb=lb, ub=ub), solver="clarabel")
    return sol.x[:n], sol.x[n:], str(sol.status)


def inductance(config: Config) -> dict:
    clutch = ClutchActuator()
    rng = np.random.default_rng([config.seed, 52])
    positions = np.linspace(0.0, clutch.params.s1_max, config.positions)
    t, s_all, u0_all, u1_all, currents_all = step_transients(config, positions, clutch, rng)
    steps = duty_sequence(config).size - 1
    rows, statuses = [], []
    for k, s in enumerate(positions):
        part = slice(k * steps, (k + 1) * steps)
        u1, currents = u1_all[part], currents_all[part]
        du = u1 - u0_all[part]
        di = currents - currents[:, :1]
        L_hat, _ = step_inductances(t, du, di)
        i_start = currents[:, 0]
        x_hat = (i_start + np.append(i_start[1:], u1[-1] / clutch.resistance)) / 2  # (C.46)
        L1, L2, status = constrained_split(L_hat, x_hat)
        statuses.append(status)
        L_true, (_, dLdi) = clutch.inductance(s, x_hat), clutch.inductance_derivatives(s, x_hat)
        rows.append({"s": np.full(x_hat.size, s), "x_hat": x_hat, "L_hat": L_hat, "L1": L1, "L2": L2,
                     "L_tilde_true": L_true + dLdi * x_hat, "L_true": L_true, "dLdi_true": dLdi})
    data = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    fit = polynomial_fit(data["s"], data["x_hat"], data["L1"], config.inductance_degree)
    rel = lambda a, b: np.abs(a / b - 1)
    return {"steps": int(data["s"].size), "qp_status": sorted(set(statuses)),
            "L_hat_median_rel_error": float(np.median(rel(data["L_hat"], data["L_tilde_true"]))),
            "L_hat_p95_rel_error": float(np.percentile(rel(data["L_hat"], data["L_tilde_true"]), 95)),
            "L1_median_rel_error": float(np.median(rel(data["L1"], data["L_true"]))),
            "L2_median_abs_error": float(np.median(np.abs(data["L2"] - data["dLdi_true"]))),
            "L2_median_true": float(np.median(np.abs(data["dLdi_true"]))),
            "polynomial_mse": float(np.mean((fit(data["s"], data["x_hat"]) - data["L1"]) ** 2)),
            "L_range": [float(data["L_true"].min()), float(data["L_true"].max())]}


# ---------------------------------------------------------------------------------------------
# C.5.3 springs and C.5.4 damping
# ---------------------------------------------------------------------------------------------


def springs(config: Config) -> dict:
    clutch = ClutchActuator()
    p = clutch.params
    rng = np.random.default_rng([config.seed, 53])
    s = np.linspace(0.0, p.s1_max, config.spring_points)
    F = clutch.spring_force(s) + config.spring_noise * rng.normal(size=s.size)
    regions = {"return spring": s < p.s_kp, "return spring + elasticity": (s >= p.s_kp) & (s < p.s2_max),
               "main spring": s >= p.s2_max}
    lines = {name: np.polyfit(s[mask], F[mask], 1) for name, mask in regions.items()}
    k2, F2_pl = lines["return spring"]
    k_el = lines["return spring + elasticity"][0] - k2
    k1 = lines["main spring"][0]
    F1_pl = float(np.polyval(lines["main spring"], p.s2_max))
    estimates = {"F2_pl": F2_pl, "k2": k2, "k_el": k_el, "F1_pl": F1_pl, "k1": k1}
    truth = {n: getattr(p, n) for n in estimates}
    residual = F - np.concatenate([np.polyval(lines[n], s[m]) for n, m in regions.items()])
    return {"estimates": {k: float(v) for k, v in estimates.items()}, "truth": truth,
            "rms_error": float(np.sqrt(np.mean(residual**2))), "points": int(s.size)}


def damping_experiment(config: Config, clutch: ClutchActuator) -> Experiment:
    """A voltage step to ``damping_voltage`` from the current that just balances the return spring's
    preload at s1 = 0: the armature travels towards the kiss point; its position is measured."""
    i_e, _ = clutch.equilibrium(0.0)
    t = np.arange(int(round(config.damping_duration / config.damping_dt)) + 1) * config.damping_dt
    u = np.full(t.size, config.damping_voltage)
    x0 = np.array([0.0, 0.0, i_e])
    model = clutch.model
    template = Experiment(t, u[:, None], np.zeros((t.size, model.ny)), x0=x0)
    y = simulate(model, template)
    rng = np.random.default_rng([config.seed, 54])
    y[:, 0] += config.position_noise * rng.normal(size=t.size)
    return Experiment(t, u[:, None], y, x0=x0, name="damping")


def damping(config: Config) -> dict:
    clutch = ClutchActuator()
    exp = damping_experiment(config, clutch)
    s = exp.y[:, 0]
    in_region = bool(np.all((s > -5 * config.position_noise) & (s < clutch.s2_max)))
    res = estimate(clutch.model, [exp], params=["d2"], bounds={"d2": (1.0, 5000.0)}, method="single_shooting",
                   initial={"d2": config.damping_start}, weights={"Fax": 0.0})
    return {"estimate": res.estimates["d2"], "truth": clutch.params.d2, "stderr": res.stderr["d2"],
            "interval": list(res.intervals["d2"]), "status": res.status, "iterations": res.iterations,
            "fit": res.metrics[0]["outputs"]["s1"]["fit"], "start": config.damping_start,
            "stays_below_s2_max": in_region, "samples": exp.samples}


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------


def summarize(records: list[dict], config: Config) -> dict:
    parts = {r["part"]: r for r in records}
    tables, notes = {}, []
    if "force" in parts:
        f = parts["force"]
        tables["Magnetic force map and resistance (C.5.1)"] = [
            {"quantity": "force fit: stationary points", "value": f["points"], "truth": "-"},
            {"quantity": f"force fit: RMSE / max Fm (%), degree {config.force_degree}",
             "value": f["rmse_percent_of_max"], "truth": "thesis: MSE 1.33 % of max Fm"},
            {"quantity": "force fit: MSE (N^2)", "value": f["mse"], "truth": "-"},
            {"quantity": "force map against the true map: RMS / max error (N)",
             "value": f"{f['truth_rms_error']:.3g} / {f['truth_max_error']:.3g}", "truth": "0"},
            {"quantity": "R25 (Ohm) from (C.41) and the linear temperature fit", "value": f["R25"],
             "truth": f["R25_true"]},
            {"quantity": "alpha_R (1/K)", "value": f["alpha_R"], "truth": f["alpha_R_true"]}]
    if "inductance" in parts:
        q = parts["inductance"]
        tables["Inductance (C.5.2)"] = [
            {"quantity": "voltage steps", "value": q["steps"]},
            {"quantity": "step 1: L^* against L~ = L + dL/di i, median / 95th percentile relative error",
             "value": f"{q['L_hat_median_rel_error']:.2e} / {q['L_hat_p95_rel_error']:.2e}"},
            {"quantity": "step 2 (QP, Clarabel) status", "value": ", ".join(q["qp_status"])},
            {"quantity": "step 2: L1 against L, median relative error", "value": q["L1_median_rel_error"]},
            {"quantity": "step 2: L2 against dL/di, median absolute error (H/A) / median |dL/di|",
             "value": f"{q['L2_median_abs_error']:.3g} / {q['L2_median_true']:.3g}"},
            {"quantity": f"degree-{config.inductance_degree} polynomial of L1: MSE (H^2)",
             "value": q["polynomial_mse"]}]
    if "springs" in parts:
        sp = parts["springs"]
        tables["Springs and elasticities (C.5.3)"] = [
            {"parameter": n, "estimate": v, "truth": sp["truth"][n], "relative error": v / sp["truth"][n] - 1}
            for n, v in sp["estimates"].items()]
    if "damping" in parts:
        d = parts["damping"]
        tables["Damping coefficient by a simulation-based NLP (C.5.4)"] = [
            {"parameter": "d2 (N s/m)", "start": d["start"], "estimate": d["estimate"], "truth": d["truth"],
             "95% interval": f"[{d['interval'][0]:.6g}, {d['interval'][1]:.6g}]", "status": d["status"],
             "fit %": d["fit"]}]
        if not d["stays_below_s2_max"]:
            notes.append("The damping test signal left [0, s2_max]; d2 is then not the only damping.")
    notes.append("Agreement with the thesis: the force map is a degree-9 2-D polynomial over 1540 stationary points "
                 "as in C.5.1; the thesis reports an MSE of 1.33 % of max(Fm) on laboratory data (read here as the "
                 "RMSE in % of max Fm, since an MSE has units N^2). Our synthetic map is smooth, so the fit error "
                 "is the sensor noise plus the polynomial's misfit of the saturation. The inductance split (C.48) "
                 "is determined only through its constraints; step 1 recovers the incremental inductance L~.")
    figures = _figures(config, parts)
    return {"tables": tables, "figures": figures, "notes": notes}


def _figures(config: Config, parts: dict) -> dict:
    """Figs C.22 and C.24 analogues, recomputed from the config (the data are reproducible)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {}
    if "force" in parts:
        data = stationary_points(config)
        fit = polynomial_fit(data["s_meas"], data["i_meas"], data["F_meas"], config.force_degree)
        fig, ax = plt.subplots(figsize=(6, 4))
        rows = []
        positions = np.unique(np.repeat(np.linspace(0.0, ClutchActuator().params.s1_max, config.positions),
                                        duty_sequence(config).size))
        for s in positions[:: max(1, positions.size // 4)]:
            mask = np.isclose(data["s"] - data["F"] / config.fixation_stiffness, s, atol=1e-9)
            currents = np.linspace(0, data["i"].max(), 100)
            line = ax.plot(currents, fit(np.full(100, s), currents), lw=1, label=f"fit, s1 = {1e3 * s:.2f} mm")
            ax.plot(data["i_meas"][mask], data["F_meas"][mask], ".", ms=3, color=line[0].get_color())
            rows.append({"s1_mm": float(1e3 * s), "points": int(mask.sum())})
        ax.set_xlabel("current i (A)")
        ax.set_ylabel("magnetic force Fm (N)")
        ax.set_title("Fig. C.22 analogue: stationary points (dots, at the positions the yielding\n"
                     "fixation reaches) and the degree-9 fit at the blocked position (lines)", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        figures["force_map"] = (fig, rows)
    if "springs" in parts:
        clutch = ClutchActuator()
        s = np.linspace(0.0, clutch.params.s1_max, config.spring_points)
        est = parts["springs"]["estimates"]
        p = clutch.params
        s2_max = (est["k_el"] * p.s_kp + est["F1_pl"] - est["F2_pl"]) / (est["k_el"] + est["k2"])
        fitted = np.where(s < s2_max, est["F2_pl"] + est["k2"] * s + np.where(s >= p.s_kp, est["k_el"] * (s - p.s_kp),
                                                                                0.0),
                          est["F1_pl"] + est["k1"] * (s - s2_max))
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.semilogy(1e3 * s, clutch.spring_force(s), "k", lw=2, alpha=0.4, label="truth")
        ax.semilogy(1e3 * s, fitted, "r--", lw=1, label="identified (one line per region)")
        ax.set_xlabel("armature position s1 (mm)")
        ax.set_ylabel("spring force (N)")
        ax.set_title("Fig. C.24 analogue: return spring, elasticity and main spring")
        ax.legend(fontsize=7)
        fig.tight_layout()
        figures["springs"] = (fig, [{"s2_max_identified_mm": float(1e3 * s2_max), "s2_max_true_mm": 1e3 * p.s2_max}])
    return figures


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
