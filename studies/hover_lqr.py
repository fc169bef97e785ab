"""LQR with prefilter on the linear and the nonlinear hover (section 8.4, Figs 8.20-8.29).

The LQR (2.44)-(2.51) is designed on the linearisation (8.56)-(8.58) of the full model at the
equilibrium with u0 = 1.5 V and the weights (8.60); the law (8.59) u = u_e - K x^ + V (r - y_e)
runs at 1 kHz. Plants: the linear model it was designed for (Figs 8.20-8.21: no steady-state error)
and the full nonlinear model (8.23) with the voltage limits 0 <= U_i <= 4 V (8.30) (Figs 8.22-8.25:
steady-state errors away from the equilibrium, saturation). The thesis' laboratory experiments
(Figs 8.26-8.29: small steps, square wave, sine) are repeated in simulation on the nonlinear model.
The reference amplitudes are our choice (the thesis gives them only as plots).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from problems.hover import VOLTAGE_BOUNDS, Hover
from workbench.errors import InvalidValueError
from workbench.lqr import lqr
from workbench.model import Model
from workbench.simulate import Rollout

NAME = "hover-lqr"

#: Reference scenarios: name -> (figure(s) of the thesis, description).
SCENARIOS = {
    "steps": ("8.20-8.23", "phi to +5 deg at 1 s, theta to +15 deg at 5 s, psi 0"),
    "step_sequence": ("8.24-8.25", "steps every 5 s: phi +-10 deg, theta +-10 deg about the equilibrium, psi +-20 deg"),
    "small_steps": ("8.26-8.27", "steps of +-3 deg in phi and theta about the equilibrium every 5 s"),
    "square": ("8.28", "square waves, period 10 s: phi, theta +-5 deg about the equilibrium, psi +-10 deg"),
    "sine": ("8.29", "sines, period 10 s: phi, theta 5 deg about the equilibrium, psi 10 deg"),
}


@dataclass
class Config:
    t_end: float = 30.0
    dt: float = 1e-3
    u0: float = 1.5
    q: list[float] = field(default_factory=lambda: [100.0, 100.0, 50.0, 0.0, 0.0, 0.0])
    r: float = 1.0
    log_every: int = 20
    runs: list[list[str]] = field(default_factory=lambda: [["linear", "steps"], ["nonlinear", "steps"],
                                                ["nonlinear", "step_sequence"], ["nonlinear", "small_steps"],
                                                ["nonlinear", "square"], ["nonlinear", "sine"]])


def tasks(config: Config) -> Iterable[dict]:
    for plant, scenario in config.runs:
        if scenario not in SCENARIOS or plant not in ("linear", "nonlinear"):
            raise InvalidValueError(f"runs: unknown plant/scenario {plant!r}/{scenario!r}; scenarios {list(SCENARIOS)}")
        yield {"id": f"{plant}-{scenario}", "plant": plant, "scenario": scenario, "t_end": config.t_end,
               "dt": config.dt, "u0": config.u0, "q": list(config.q), "r": config.r, "log_every": config.log_every}


def reference(scenario: str, t: np.ndarray, equilibrium: tuple[float, float]) -> np.ndarray:
    """Angle references (rad), one row per time, of a scenario of :data:`SCENARIOS`."""
    deg = np.pi / 180
    phi_e, theta_e = equilibrium
    R = np.zeros((t.size, 3))
    R[:, 0], R[:, 1] = phi_e, theta_e
    if scenario == "steps":
        R[t >= 1.0, 0] = 5 * deg
        R[t >= 5.0, 1] = 15 * deg
    elif scenario in ("step_sequence", "small_steps"):
        k = np.floor(t / 5.0).astype(int) % 6
        patterns = np.array([[0, 1, -1, 1, 0, -1], [0, 1, -1, -1, 1, 0], [0, 1, 1, -1, -1, 0]])  # phi, theta, psi
        amp = (10, 10, 20) if scenario == "step_sequence" else (3, 3, 0)
        R[:, 0] += amp[0] * deg * patterns[0, k]
        R[:, 1] += amp[1] * deg * patterns[1, k]
        R[:, 2] = amp[2] * deg * patterns[2, k]
    elif scenario == "square":
        s = np.where(np.sin(2 * np.pi * t / 10.0) >= 0, 1.0, -1.0)
        R[:, 0] += 5 * deg * s
        R[:, 1] -= 5 * deg * s
        R[:, 2] = 10 * deg * s
    elif scenario == "sine":
        s = np.sin(2 * np.pi * t / 10.0)
        R[:, 0] += 5 * deg * s
        R[:, 1] += 5 * deg * np.cos(2 * np.pi * t / 10.0)
        R[:, 2] = 10 * deg * s
    return R


def _linear_plant(A: np.ndarray, B: np.ndarray, xe: np.ndarray, ue: np.ndarray) -> Model:
    """dx/dt = A (x - x_e) + B (u - u_e) (8.58) in absolute coordinates."""
    x, u = ca.SX.sym("x", 6), ca.SX.sym("U", 4)
    return Model("hover_linear", x, u, ca.mtimes(ca.DM(A), x - xe) + ca.mtimes(ca.DM(B), u - ue))


def run_task(spec: dict) -> dict:
    import time

    t0 = time.perf_counter()
    hv = Hover()
    A, B, C = hv.linearize_at_equilibrium(spec["u0"])
    design = lqr(A, B, np.diag(spec["q"]), spec["r"] * np.eye(4), C=C)
    xe, ue = hv.x_equilibrium, np.full(4, spec["u0"])
    ye = xe[:3]
    linear = spec["plant"] == "linear"
    plant = _linear_plant(A, B, xe, ue) if linear else hv.voltage_model
    xs, rs = ca.SX.sym("x", 6), ca.SX.sym("r", 3)
    law = ue - ca.mtimes(ca.DM(design.K), xs - xe) + ca.mtimes(ca.DM(design.V), rs - ye)   # (8.59)
    if not linear:
        law = ca.fmin(ca.fmax(law, VOLTAGE_BOUNDS[0]), VOLTAGE_BOUNDS[1])                   # (8.30)
    controller = ca.Function("lqr", [xs, rs], [law])
    n = int(round(spec["t_end"] / spec["dt"]))
    t = np.arange(n) * spec["dt"]
    R = reference(spec["scenario"], t, hv.equilibrium)
    t_setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    X, U = Rollout(plant, spec["dt"], n, controller=controller)(xe, R)
    t_sim = time.perf_counter() - t1
    Y = X[:-1, :3]
    deg = 180 / np.pi
    err = (Y - R) * deg
    keep = slice(0, n, spec["log_every"])
    return {
        "id": spec["id"], "plant": spec["plant"], "scenario": spec["scenario"],
        "mse_deg2": np.mean(err**2, axis=0).tolist(),
        "final_error_deg": err[-1].tolist(),
        "saturated_fraction": float(np.mean(np.any((U <= VOLTAGE_BOUNDS[0] + 1e-12)
                                                   | (U >= VOLTAGE_BOUNDS[1] - 1e-12), axis=1))),
        "u_range": [float(U.min()), float(U.max())],
        "K": design.K.tolist(), "V": design.V.tolist(),
        "poles": [[float(p.real), float(p.imag)] for p in design.poles],
        "t": t[keep].tolist(), "y_deg": (Y[keep] * deg).tolist(), "r_deg": (R[keep] * deg).tolist(),
        "u": U[keep].tolist(),
        "timing": {"setup_s": t_setup, "simulation_s": t_sim, "steps": n},
    }


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    figures = {}
    for rec in sorted(records, key=lambda r: r["id"]):
        mse = rec["mse_deg2"]
        rows.append({"plant": rec["plant"], "scenario": rec["scenario"],
                     "thesis figures": SCENARIOS[rec["scenario"]][0],
                     "MSE phi [deg^2]": round(mse[0], 4), "MSE theta [deg^2]": round(mse[1], 4),
                     "MSE psi [deg^2]": round(mse[2], 4),
                     "final error phi/theta/psi [deg]": "/".join(f"{e:.3f}" for e in rec["final_error_deg"]),
                     "saturated samples": f"{100 * rec['saturated_fraction']:.1f} %",
                     "U range [V]": f"{rec['u_range'][0]:.2f}..{rec['u_range'][1]:.2f}",
                     "simulation wall time [s]": round(rec["timing"]["simulation_s"], 3)})
        fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
        t, y, r, u = (np.asarray(rec[k]) for k in ("t", "y_deg", "r_deg", "u"))
        for i, label in enumerate(("phi", "theta", "psi")):
            axes[i].plot(t, r[:, i], "k--", label="ref")
            axes[i].plot(t, y[:, i], label=f"{label} (MSE {rec['mse_deg2'][i]:.4f})")
            axes[i].set_ylabel(f"{label} [deg]")
            axes[i].legend(loc="best", fontsize=7)
        axes[3].plot(t, u, label=[f"motor {j + 1}" for j in range(np.shape(u)[1])])
        axes[3].set_ylabel("U [V]")
        axes[3].legend(loc="best", fontsize=7, ncol=4)
        axes[3].set_xlabel("t [s]")
        fig.suptitle(f"LQR, {rec['plant']} plant, {rec['scenario']} (cf. Figs {SCENARIOS[rec['scenario']][0]})")
        fig.tight_layout()
        data = [{"t": float(t[k]), **{f"y_{n}": float(y[k, i]) for i, n in enumerate(("phi", "theta", "psi"))},
                 **{f"r_{n}": float(r[k, i]) for i, n in enumerate(("phi", "theta", "psi"))},
                 **{f"U{j + 1}": float(u[k, j]) for j in range(4)}} for k in range(t.size)]
        figures[f"lqr-{rec['id']}"] = (fig, data)
    poles = records[0]["poles"] if records else []
    notes = [
        f"LQR designed on the linearisation at the equilibrium (u0 = {config.u0} V) with Q = diag({config.q}), "
        f"R = {config.r} I4 (8.60); closed-loop poles "
        + ", ".join(f"{p[0]:.3g}{p[1]:+.3g}j" for p in poles) + ".",
        "Linear plant: zero steady-state error by the prefilter (2.51) (Fig 8.20). Nonlinear plant: remaining "
        "steady-state errors away from the equilibrium and saturation of 0 <= U <= 4 V for large steps "
        "(Figs 8.22-8.25). The laboratory runs (Figs 8.26-8.29) are simulated on the identified full model, "
        "so model mismatch is absent.",
        f"Each run simulates {config.t_end} s at {1 / config.dt:.0f} Hz (RK4, controller every step) as one "
        "CasADi Function (workbench.simulate.Rollout, mapaccum); 'simulation wall time' is that call alone.",
    ]
    return {"tables": {"LQR tracking (section 8.4)": rows}, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
