"""hover-mpc: successive-linearisation MPC of the hover (section 8.5, Tables 8.7-8.9, Figs 8.30-8.50).

Plant: the full nonlinear hover (8.23) (Table 8.5, full column) at 1 ms with RK4, inputs the squared
voltages clipped to the voltage limits 0 <= U_i <= 4 V (8.30). Controller: the condensed MPC
(8.104) of :func:`problems.hover_mpc.hover_mpc` on the small-angle model (8.25) relinearised at the
current state every Ts (8.64)-(8.74) (optionally the full model, 8.5.4.3), solved by each QP
backend through one persistent ``QPSolver`` session (EPA hot-started). Infeasible steps follow the
policy of :class:`workbench.mpc.MPCController` ("send", the thesis' choice, by default).

Runs: configurations x references x solvers with the reference known over the horizon; and, with
one solver (``variant_solver``) on configuration 1, the prediction-time variants of 8.5.4.2
(``horizons``: np = nc = value), the unpredictable reference held constant over the horizon
(8.5.4.4) and the full-model prediction (8.5.4.3). One timing task per configuration measures the
QP data per step (symbolic CasADi Function and generated, compiled C).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hover import SQUARED_VOLTAGE_BOUNDS, Hover
from problems.hover_mpc import (
    ANGLE_LIMIT,
    GAMMA,
    MPC_CONFIGURATIONS,
    RDELTA,
    REFERENCES,
    RU,
    THRUST_VOLTAGE,
    hover_mpc,
    reference,
)
from workbench.errors import InvalidValueError
from workbench.mpc import MPCController, StepInfo
from workbench.qp import available_solvers
from workbench.simulate import simulate

NAME = "hover-mpc"
PLANT_DT = 1e-3
#: cvxpy is a modelling layer over the other solvers (>= 1 ms per solve): not a closed-loop backend.
EXCLUDED = ("cvxpy",)
#: EPA's options here: its default minimum-progress stop (progress_tol = 5e-4 relative to 1 + max|b|)
#: ends the exterior path of these QPs early and then reports "infeasible" for feasible ones (u*_E
#: still violating A_iq u <= b_iq); 1e-9 lets the path reach the feasible set (9-10 exterior iterations).
EPA_OPTIONS = {"progress_tol": 1e-9}
PEER_VARIANT = "peer: do-mpc (NMPC, IPOPT)"
#: (configuration, reference, variant) -> the thesis' figures of that run.
THESIS_FIGURES = {(1, "square", "thesis"): "8.30, 8.31, 8.34, 8.35, 8.38",
                  (1, "sine", "thesis"): "8.32, 8.33, 8.36, 8.37, 8.39",
                  (2, "square", "thesis"): "8.40, 8.42", (2, "sine", "thesis"): "8.41, 8.43",
                  (3, "square", "thesis"): "8.44, 8.46", (3, "sine", "thesis"): "8.45, 8.47",
                  (1, "square", "unpredictable reference"): "8.50", (1, "sine", "unpredictable reference"): "8.50"}


@dataclass
class Config:
    t_end: float = 4.0
    configurations: list[int] = field(default_factory=lambda: [1])
    references: list[str] = field(default_factory=lambda: ["square"])
    solvers: list[str] = field(default_factory=list)          # empty: EPA and every available backend
    policy: str = "send"
    variant_solver: str = "epa"
    horizons: list[int] = field(default_factory=list)          # 8.5.4.2 on configuration 1, e.g. [15, 50]
    unpredictable: bool = True                                 # 8.5.4.4 on configuration 1
    full_model: bool = False                                   # 8.5.4.3 on configuration 1
    timing: bool = False                                       # QP data per step, symbolic and compiled C
    timing_samples: int = 200
    log_every: int = 20                                        # plant steps between logged samples
    yaw_rate_floor: float = 0.06                               # rad/s, see _measured_state
    epa_options: dict[str, float] = field(default_factory=lambda: dict(EPA_OPTIONS))
    peer: bool = False                                         # do-mpc baseline (optional extra "peers")
    paired: bool = True                                        # all solvers on the same QPs, step by step
    closed_loops: bool = True                                  # one closed loop per solver (false: paired only)


def _solvers(config: Config) -> list[str]:
    chosen = list(config.solvers) or [s for s in available_solvers() if s not in EXCLUDED]
    if "epa" in chosen:
        chosen.remove("epa")
        chosen.insert(0, "epa")
    return chosen


def tasks(config: Config) -> Iterable[dict]:
    for c in config.configurations:
        if c not in MPC_CONFIGURATIONS:
            raise InvalidValueError(f"configurations: expected entries of {sorted(MPC_CONFIGURATIONS)}, got {c}")
    for r in config.references:
        if r not in REFERENCES:
            raise InvalidValueError(f"references: expected entries of {sorted(REFERENCES)}, got {r!r}")
    base = {"t_end": config.t_end, "policy": config.policy, "log_every": config.log_every, "np": None,
            "yaw_rate_floor": config.yaw_rate_floor, "epa_options": dict(config.epa_options),
            "preview": "known", "prediction": "small_angle", "kind": "closed_loop"}
    for c in config.configurations if config.closed_loops else ():
        for r in config.references:
            for s in _solvers(config):
                yield {**base, "id": f"c{c}-{r}-{s}", "configuration": c, "reference": r, "solver": s,
                       "variant": "thesis"}
    if config.peer and peer_available():
        for c in config.configurations:
            for r in config.references:
                yield {**base, "id": f"c{c}-{r}-do-mpc", "configuration": c, "reference": r, "solver": "do-mpc",
                       "variant": PEER_VARIANT}
    one = {**base, "configuration": 1, "solver": config.variant_solver}
    for r in config.references:
        for n in config.horizons:
            yield {**one, "id": f"c1-{r}-{config.variant_solver}-np{n}", "reference": r, "np": int(n),
                   "variant": f"np = nc = {n}"}
        if config.unpredictable:
            yield {**one, "id": f"c1-{r}-{config.variant_solver}-unpredictable", "reference": r,
                   "preview": "hold", "variant": "unpredictable reference"}
        if config.full_model:
            yield {**one, "id": f"c1-{r}-{config.variant_solver}-full", "reference": r, "prediction": "full",
                   "variant": "full-model prediction"}
    if config.paired and len(_solvers(config)) > 1:
        for c in config.configurations:
            for r in config.references:
                yield {**base, "id": f"c{c}-{r}-paired", "kind": "paired", "configuration": c, "reference": r,
                       "solvers": _solvers(config), "variant": "paired"}
    if config.timing:
        for c in config.configurations:
            yield {"id": f"c{c}-timing", "kind": "timing", "configuration": c, "samples": config.timing_samples}


def run_task(spec: dict) -> dict:
    return {"timing": _timing, "paired": _paired, "closed_loop": _closed_loop}[spec["kind"]](spec)


def _previews(mpc, R_samples: np.ndarray, k: int, preview: str) -> np.ndarray:
    """r_{k+1..k+np} at the controller's samples (known), or r_k held over the horizon (8.5.4.4)."""
    if preview == "hold":
        return R_samples[k]
    idx = np.minimum(np.arange(k + 1, k + 1 + mpc.np), len(R_samples) - 1)
    return R_samples[idx]


def _measured_state(x: np.ndarray, floor: float) -> np.ndarray:
    """The state the MPC linearises at: the yaw rate at least ``floor`` in magnitude (its sign kept, + at 0).

    At rest the yaw friction of (8.18) / (8.26) linearises to a pole of -104 1/s (small-angle
    parameters), so a model linearised at dpsi = 0 predicts that yaw cannot be moved and the MPC never
    starts a yaw rotation; the thesis' rig measured rates as unfiltered difference quotients of the
    encoders, which are never exactly zero. Between about 0.004 and 0.05 rad/s the Stribeck term
    makes the linearisation unstable (up to +11 1/s: A^np of 1e13 at np Ts = 2.8 s, 8.5.4.1); 0.06 rad/s
    is past that hump. ``floor = 0`` disables this.
    """
    if floor > 0 and abs(x[5]) < floor:
        x = x.copy()
        x[5] = floor if x[5] >= 0 else -floor
    return x


def _closed_loop(spec: dict) -> dict:
    t0 = time.perf_counter()
    plant_hover = Hover()
    mpc = hover_mpc(spec["configuration"], prediction=spec["prediction"], np=spec["np"], nc=spec["np"])
    options = spec["epa_options"] if spec["solver"] == "epa" else {}
    if spec["solver"] == "do-mpc":
        ctrl = DoMPCPeer(spec["configuration"])
    else:
        ctrl = MPCController(mpc, solver=spec["solver"], policy=spec["policy"], **options)
    Ts = mpc.Ts
    n_samples = int(round(spec["t_end"] / Ts)) + mpc.np + 1
    R_samples = reference(spec["reference"], np.arange(n_samples) * Ts, plant_hover.equilibrium)
    lo, hi = SQUARED_VOLTAGE_BOUNDS
    state = {"u": np.full(4, 2.25), "k": 0}
    steps: dict[str, list] = {"status": [], "iterations": [], "solve_time": [], "build_time": [], "update_time": []}

    def controller(t, x):
        k = state["k"]
        x = _measured_state(x, spec["yaw_rate_floor"])
        u = np.clip(ctrl.step(x, state["u"], _previews(mpc, R_samples, k, spec["preview"])), lo, hi)
        info = ctrl.last
        for key in steps:
            steps[key].append(getattr(info, key))
        state["u"], state["k"] = u, k + 1
        return u

    if spec["solver"] != "do-mpc":
        _warm_up(mpc, spec["solver"], options, plant_hover.x_equilibrium, R_samples)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = simulate(plant_hover.model, plant_hover.x_equilibrium, spec["t_end"], PLANT_DT, controller=controller,
                   controller_dt=Ts, u0=state["u"])
    wall = time.perf_counter() - t1
    R = reference(spec["reference"], res.t, plant_hover.equilibrium)
    if spec["preview"] == "known":  # what the controller knew: the reference at its samples, held
        R = R_samples[np.minimum((res.t / Ts + 1e-9).astype(int), n_samples - 1)]
    deg = 180 / np.pi
    e_abs = np.mean(np.abs(R - res.y), axis=0) * deg                                  # (8.51), per angle
    keep = slice(0, res.t.size, spec["log_every"])
    solve = np.asarray(steps["solve_time"])
    return {
        "id": spec["id"], "configuration": spec["configuration"], "reference": spec["reference"],
        "solver": spec["solver"], "variant": spec["variant"], "preview": spec["preview"],
        "np": mpc.np, "nc": mpc.nc, "ni": mpc.ni, "Ts": Ts, "status": res.status,
        "n_variables": mpc.n_variables, "n_inequalities": mpc.n_inequalities,
        "e_abs_deg": e_abs.tolist(), "e_abs_sum_deg": float(e_abs.sum()),
        "infeasible_steps": ctrl.infeasible_steps, "steps": ctrl.steps,
        "statuses": steps["status"], "iterations": steps["iterations"],
        "t": res.t[keep].tolist(), "y_deg": (res.y[keep] * deg).tolist(), "r_deg": (R[keep] * deg).tolist(),
        "u": res.u[keep].tolist(),
        "timing": {"solve_s": solve.tolist(), "build_s": steps["build_time"], "update_s": steps["update_time"],
                   "setup_s": setup, "closed_loop_wall_s": wall, "simulated_s": spec["t_end"]},
    }


def _paired(spec: dict) -> dict:
    """One closed loop (inputs of the first external solver), every solver's session solving each step's QP
    in turn: per-step solve times side by side under the same machine load (the machine is shared)."""
    plant_hover = Hover()
    mpc = hover_mpc(spec["configuration"])
    solvers = spec["solvers"]
    driver = next(s for s in solvers if s != "epa")
    ctrls = {s: MPCController(mpc, solver=s, policy=spec["policy"], **(spec["epa_options"] if s == "epa" else {}))
             for s in solvers}
    n_samples = int(round(spec["t_end"] / mpc.Ts)) + mpc.np + 1
    R_samples = reference(spec["reference"], np.arange(n_samples) * mpc.Ts, plant_hover.equilibrium)
    for s in solvers:
        _warm_up(mpc, s, spec["epa_options"] if s == "epa" else {}, plant_hover.x_equilibrium, R_samples)
    lo, hi = SQUARED_VOLTAGE_BOUNDS
    state = {"u": np.full(4, 2.25), "k": 0}
    log = {s: {"solve_s": [], "iterations": [], "status": []} for s in solvers}
    deviation = {s: 0.0 for s in solvers}

    def controller(t, x):
        x = _measured_state(x, spec["yaw_rate_floor"])
        preview = _previews(mpc, R_samples, state["k"], "known")
        inputs = {}
        for s in solvers:
            inputs[s] = ctrls[s].step(x, state["u"], preview)
            info = ctrls[s].last
            log[s]["solve_s"].append(info.solve_time)
            log[s]["iterations"].append(info.iterations)
            log[s]["status"].append(info.status)
        u = np.clip(inputs[driver], lo, hi)
        for s in solvers:
            deviation[s] = max(deviation[s], float(np.abs(inputs[s] - u).max()))
        state["u"], state["k"] = u, state["k"] + 1
        return u

    simulate(plant_hover.model, plant_hover.x_equilibrium, spec["t_end"], PLANT_DT, controller=controller,
             controller_dt=mpc.Ts, u0=state["u"])
    return {"id": spec["id"], "kind": "paired", "configuration": spec["configuration"], "reference": spec["reference"],
            "driver": driver, "solvers": solvers, "max_input_deviation": deviation,
            "infeasible_steps": {s: ctrls[s].infeasible_steps for s in solvers},
            "iterations": {s: log[s]["iterations"] for s in solvers},
            "timing": {"solve_s": {s: log[s]["solve_s"] for s in solvers}}}


def _paired_rows(paired: list[dict]) -> list[dict]:
    rows = []
    for rec in sorted(paired, key=lambda r: (r["configuration"], r["reference"])):
        times = {s: np.asarray(v) for s, v in rec["timing"]["solve_s"].items()}
        if "epa" not in times:
            continue
        externals = [s for s in times if s != "epa"]
        medians = {s: float(np.median(times[s])) for s in times}
        fastest = min(externals, key=medians.get)
        best_per_step = np.min(np.vstack([times[s] for s in externals]), axis=0)
        rows.append({"configuration": rec["configuration"], "reference": rec["reference"], "steps": times["epa"].size,
                     "EPA median [ms]": round(medians["epa"] * 1e3, 3), "fastest external": fastest,
                     "its median [ms]": round(medians[fastest] * 1e3, 3),
                     "EPA / fastest (medians)": round(medians["epa"] / medians[fastest], 2),
                     "median per-step EPA / best external": round(float(np.median(times["epa"] / best_per_step)), 2),
                     "EPA median iterations": float(np.median(rec["iterations"]["epa"])),
                     "infeasible steps (EPA)": rec["infeasible_steps"]["epa"],
                     "max |u_EPA - u_applied| [V^2]": float(f"{rec['max_input_deviation']['epa']:.2g}")})
    return rows


def _warm_up(mpc, solver: str, options: dict, x0: np.ndarray, R_samples: np.ndarray) -> None:
    """One throwaway solve so that just-in-time compilation (EPA's numba core) is not timed as a step."""
    MPCController(mpc, solver=solver, **options).step(x0, np.full(4, 2.25), R_samples[1:1 + mpc.np])


def peer_available() -> bool:
    try:
        import do_mpc  # noqa: F401
    except ImportError:
        return False
    return True


class DoMPCPeer:
    """The hover MPC of a configuration formulated in do-mpc: the same small-angle model (8.25), horizon,
    weights (8.101) and thrust term (8.98), input and angle bounds, solved as a nonlinear MPC by IPOPT.

    Differences that do-mpc's formulation imposes: the prediction is the nonlinear model itself (RK4,
    4 substeps per Ts) instead of the linearisation at x_k, and the angle bounds hold over the whole
    horizon, not only the first ni steps. ``step`` mirrors :meth:`MPCController.step`.
    """

    def __init__(self, configuration: int):
        import warnings

        import casadi as ca

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc
        table = MPC_CONFIGURATIONS[configuration]
        self.Ts, self.np = table["Ts"], table["np"]
        prediction = Hover(variant="small_angle").model
        step = prediction.function("rk4", dt=self.Ts, substeps=4)
        model = do_mpc.model.Model("discrete")
        x = model.set_variable("_x", "x", (6, 1))
        u = model.set_variable("_u", "u", (4, 1))
        r = model.set_variable("_tvp", "r", (3, 1))
        model.set_rhs("x", step(x, u, prediction.parameter_vector()))
        e = x[:3] - r
        track = ca.mtimes([e.T, ca.DM(np.diag(table["q"])), e])
        thrust = GAMMA * (4 * THRUST_VOLTAGE**2 - ca.sum1(u)) ** 2
        model.set_expression("track", track)
        model.set_expression("stage", track + ca.mtimes([u.T, ca.DM(np.diag(RU)), u]) + thrust)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon, mpc.settings.t_step = self.np, self.Ts
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}
        mpc.set_objective(lterm=model.aux["stage"], mterm=model.aux["track"])
        mpc.set_rterm(u=np.array(RDELTA))
        lo, hi = SQUARED_VOLTAGE_BOUNDS
        mpc.bounds["lower", "_u", "u"], mpc.bounds["upper", "_u", "u"] = lo, hi
        angle = np.array([ANGLE_LIMIT, ANGLE_LIMIT, np.inf, np.inf, np.inf, np.inf])
        mpc.bounds["lower", "_x", "x"], mpc.bounds["upper", "_x", "x"] = -angle, angle
        self._tvp = mpc.get_tvp_template()
        self._preview = np.zeros((self.np, 3))
        mpc.set_tvp_fun(self._tvp_fun)
        mpc.setup()
        self.mpc, self.steps, self.infeasible_steps, self.last, self._started = mpc, 0, 0, None, False

    def _tvp_fun(self, t_now):
        for k in range(self.np + 1):  # stage k holds r_{k+j}; stage 0 (y_k itself) the first preview row
            self._tvp["_tvp", k, "r"] = self._preview[max(k - 1, 0)]
        return self._tvp

    def step(self, x, u_prev, r_preview) -> np.ndarray:
        mpc = self.mpc
        self._preview = np.asarray(r_preview, dtype=float).reshape(-1, 3) * np.ones((self.np, 1))
        mpc.u0 = np.asarray(u_prev, dtype=float).reshape(-1, 1)
        if not self._started:
            mpc.x0 = np.asarray(x, dtype=float).reshape(-1, 1)
            mpc.set_initial_guess()
            self._started = True
        start = time.perf_counter()
        u = mpc.make_step(np.asarray(x, dtype=float).reshape(-1, 1)).ravel()
        elapsed = time.perf_counter() - start
        stats = mpc.solver_stats
        ok = bool(stats["success"])
        self.steps += 1
        self.infeasible_steps += not ok
        self.last = StepInfo("solved" if ok else str(stats["return_status"]), int(stats["iter_count"]), 0.0, 0.0,
                             elapsed, not ok, "plan")
        return u


def _timing(spec: dict) -> dict:
    """QP data per step (8.104): the symbolic Function and the compiled C at random states near hover."""
    hv = Hover(variant="small_angle")
    mpc = hover_mpc(spec["configuration"])
    rng = np.random.default_rng(spec["configuration"])
    n = spec["samples"]
    X = np.column_stack([hv.x_equilibrium[:3] + rng.uniform(-0.3, 0.3, (n, 3)), rng.uniform(-1, 1, (n, 3))])
    U = rng.uniform(0, 16, (n, 4))
    R = rng.uniform(-0.5, 0.5, (n, mpc.np, 3))
    t0 = time.perf_counter()
    compiled = mpc.fast(compiled=True)
    compile_s = time.perf_counter() - t0
    symbolic = mpc.fast(compiled=False)
    out = {}
    for name, fun in (("symbolic", symbolic), ("compiled", compiled)):
        args = [mpc._arguments(X[i], U[i], R[i], None) for i in range(n)]
        fun(*args[0])
        times = []
        for a in args:
            start = time.perf_counter()
            fun(*a)
            times.append(time.perf_counter() - start)
        out[name] = times
    return {"id": spec["id"], "kind": "timing", "configuration": spec["configuration"],
            "timing": {"symbolic_s": out["symbolic"], "compiled_s": out["compiled"], "compile_s": compile_s}}


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------


def _ms(values) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float) * 1e3
    return (float(np.median(arr)), float(arr.max())) if arr.size else (float("nan"), float("nan"))


def _summary_rows(loops: list[dict]) -> list[dict]:
    rows = []
    for rec in sorted(loops, key=lambda r: (r["configuration"], r["reference"], r["variant"], r["solver"])):
        med, worst = _ms(rec["timing"]["solve_s"])
        it = [i for i in rec["iterations"] if i >= 0]
        rows.append({"configuration": rec["configuration"], "reference": rec["reference"], "variant": rec["variant"],
                     "solver": rec["solver"], "QP size (vars/rows)": f"{rec['n_variables']}/{rec['n_inequalities']}",
                     "thesis figures": THESIS_FIGURES.get((rec["configuration"], rec["reference"], rec["variant"]),
                                                          "8.48, 8.49" if rec["variant"].startswith("np") else "-"),
                     "median solve [ms]": round(med, 3), "max solve [ms]": round(worst, 3),
                     "median iterations": float(np.median(it)) if it else float("nan"),
                     "median QP data [ms]": round(_ms(rec["timing"]["build_s"])[0], 3),
                     "e_abs phi/theta/psi [deg]": "/".join(f"{e:.2f}" for e in rec["e_abs_deg"]),
                     "e_abs sum [deg]": round(rec["e_abs_sum_deg"], 3),
                     "infeasible steps": f"{rec['infeasible_steps']}/{rec['steps']}",
                     "plant": rec["status"]})
    return rows


def _ratio_rows(loops: list[dict]) -> list[dict]:
    """EPA's median solve time over the fastest external backend's, per configuration and reference."""
    rows = []
    keys = sorted({(r["configuration"], r["reference"]) for r in loops if r["variant"] == "thesis"})
    for c, ref in keys:
        group = {r["solver"]: float(np.median(r["timing"]["solve_s"])) for r in loops
                 if r["variant"] == "thesis" and (r["configuration"], r["reference"]) == (c, ref)}
        if "epa" not in group or len(group) < 2:
            continue
        fastest = min((s for s in group if s != "epa"), key=group.get)
        rows.append({"configuration": c, "reference": ref, "EPA median [ms]": round(group["epa"] * 1e3, 3),
                     "fastest external": fastest, "its median [ms]": round(group[fastest] * 1e3, 3),
                     "EPA / fastest": round(group["epa"] / group[fastest], 2)})
    return rows


def _timing_rows(timings: list[dict], loops: list[dict]) -> list[dict]:
    rows = []
    for rec in sorted(timings, key=lambda r: r["configuration"]):
        sym, _ = _ms(rec["timing"]["symbolic_s"])
        comp, comp_max = _ms(rec["timing"]["compiled_s"])
        rows.append({"configuration": rec["configuration"], "symbolic median [ms]": round(sym, 3),
                     "compiled median [ms]": round(comp, 3), "compiled max [ms]": round(comp_max, 3),
                     "compile once [s]": round(rec["timing"]["compile_s"], 1)})
    return rows


def _realtime_rows(loops: list[dict]) -> list[dict]:
    rows = []
    for rec in sorted(loops, key=lambda r: (r["configuration"], r["reference"], r["variant"], r["solver"])):
        if rec["solver"] != "epa":
            continue
        tm = rec["timing"]
        controller = sum(tm["solve_s"]) + sum(tm["build_s"]) + sum(tm["update_s"])
        rows.append({"configuration": rec["configuration"], "reference": rec["reference"], "variant": rec["variant"],
                     "simulated [s]": tm["simulated_s"],
                     "closed-loop wall time [s]": round(tm["closed_loop_wall_s"], 3),
                     "of which MPC (data + update + solve) [s]": round(controller, 3),
                     "faster than real time": "yes" if tm["closed_loop_wall_s"] < tm["simulated_s"] else "no"})
    return rows


def _angles_figure(rec: dict):
    import matplotlib.pyplot as plt

    t, y, r, u = (np.asarray(rec[k]) for k in ("t", "y_deg", "r_deg", "u"))
    fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    for i, label in enumerate(("phi", "theta", "psi")):
        axes[i].plot(t, r[:, i], "k--", label="reference")
        axes[i].plot(t, y[:, i], label=f"{label} (e_abs {rec['e_abs_deg'][i]:.2f} deg)")
        axes[i].set_ylabel(f"{label} [deg]")
        axes[i].legend(loc="best", fontsize=7)
    for j in range(4):
        axes[3].plot(t, u[:, j], label=f"u{j + 1}")
    axes[3].set_ylabel("u = U^2 [V^2]")
    axes[3].set_xlabel("t [s]")
    axes[3].legend(loc="best", fontsize=7, ncol=4)
    fig.suptitle(f"MPC config {rec['configuration']}, {rec['reference']}, {rec['solver']}, {rec['variant']}")
    fig.tight_layout()
    data = [{"t": float(t[k]), **{f"y_{n}": float(y[k, i]) for i, n in enumerate(("phi", "theta", "psi"))},
             **{f"r_{n}": float(r[k, i]) for i, n in enumerate(("phi", "theta", "psi"))},
             **{f"u{j + 1}": float(u[k, j]) for j in range(4)}} for k in range(t.size)]
    return fig, data


def _solver_figure(group: list[dict]):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    data = []
    for rec in group:
        k = np.arange(len(rec["iterations"]))
        t = k * rec["Ts"]
        axes[0].plot(t, rec["iterations"], drawstyle="steps-post", label=rec["solver"])
        axes[1].semilogy(t, np.asarray(rec["timing"]["solve_s"]) * 1e3, ".", ms=3, label=rec["solver"])
        data += [{"solver": rec["solver"], "t": float(t[i]), "iterations": int(rec["iterations"][i]),
                  "solve_ms": float(rec["timing"]["solve_s"][i] * 1e3)} for i in range(k.size)]
    axes[0].set_ylabel("iterations")
    axes[1].set_ylabel("solve time [ms]")
    axes[1].set_xlabel("t [s]")
    axes[0].legend(loc="best", fontsize=7, ncol=4)
    first = group[0]
    fig.suptitle(f"Iterations and solve times, config {first['configuration']}, {first['reference']} "
                 "(cf. Figs 8.34-8.37, 8.42-8.43, 8.46-8.47)")
    fig.tight_layout()
    return fig, data


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    loops = [r for r in records if r.get("kind") not in ("timing", "paired")]
    timings = [r for r in records if r.get("kind") == "timing"]
    paired = [r for r in records if r.get("kind") == "paired"]
    tables = {"Summary: configuration x solver (closed loop)": _summary_rows(loops),
              "EPA (hot start) against the fastest external backend (median solve time per step)": _ratio_rows(loops),
              "Closed loop against real time (EPA)": _realtime_rows(loops)}
    if paired:
        tables["EPA against the fastest external backend, side by side on the same QPs (paired steps)"] = \
            _paired_rows(paired)
    if timings:
        tables["QP data (8.104) per step: symbolic CasADi Function vs compiled C"] = _timing_rows(timings, loops)
    figures = {}
    for rec in loops:
        if rec["solver"] == "epa" or rec["variant"] != "thesis" or rec["solver"] == _fastest_external(loops, rec):
            figures[f"angles-{rec['id']}"] = _angles_figure(rec)
    groups: dict[tuple, list] = {}
    for rec in loops:
        if rec["variant"] == "thesis":
            groups.setdefault((rec["configuration"], rec["reference"]), []).append(rec)
    for (c, ref), group in sorted(groups.items()):
        figures[f"solvers-c{c}-{ref}"] = _solver_figure(sorted(group, key=lambda r: r["solver"]))
    return {"tables": tables, "figures": figures, "notes": _notes(loops, config)}


def _fastest_external(loops: list[dict], rec: dict) -> str | None:
    group = {r["solver"]: float(np.median(r["timing"]["solve_s"])) for r in loops
             if r["variant"] == "thesis" and r["solver"] != "epa"
             and (r["configuration"], r["reference"]) == (rec["configuration"], rec["reference"])}
    return min(group, key=group.get) if group else None


def _notes(loops: list[dict], config: Config) -> list[str]:
    notes = [
        *([] if not config.peer or peer_available() else
          ["The do-mpc baseline was skipped: do-mpc is not installed (pip install -e .[peers])."]),
        f"Each closed loop simulates {config.t_end} s: full nonlinear plant (8.23) at 1 kHz (RK4), MPC every Ts "
        "on the small-angle model (8.25) relinearised at the current state, squared-voltage inputs limited to "
        "0..16 V^2 (0..4 V). e_abs is (8.51) over the 1 kHz samples, in degrees. Infeasible steps: QPs a backend "
        f"did not solve; policy '{config.policy}'.",
        "Solve times are the backends' own (perf_counter around the solve call), medians over the steps; the "
        "machine was shared with other jobs, so compare solvers within one run (same process, same steps), "
        "not across runs.",
        "QP size: A_iq has 2 nc m input rows (8.95) and, as the counts under Tables 8.7-8.9 (320 / 430 / 200), "
        "ni n_b output rows: per step and angle limit the bound the free response faces (output_rows='facing'; "
        "'both' keeps both bounds, 2 ni n_b rows).",
        f"EPA runs with the options {config.epa_options} (see EPA_OPTIONS: its default progress stop reports "
        "feasible MPC QPs as infeasible).",
        "Peer baseline (if run): the same configuration in do-mpc, a nonlinear MPC on the small-angle model "
        "solved by IPOPT each step (its 'median solve' is the whole make_step call; iterations are IPOPT's).",
        "Agreement with the thesis: see the ratio table (the thesis found EPA significantly faster than qpOASES, "
        "Figs 8.34-8.37), configuration 1 against 3 on e_abs (the thesis: 1 best, 3 a little worse), and the "
        "unpredictable reference (8.5.4.4: a massive performance decrease). References and amplitudes are ours.",
    ]
    return notes


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
