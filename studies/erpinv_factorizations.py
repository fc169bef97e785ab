"""Three factorisations of plant (5.21): RPINV against ERPINV and their effect errors (section 5.3, Figs 5.1-5.4).

Plant (5.21) x' = A x + Bu u with |u| <= umax = [1 13 13 12], x0 = [-7 -2 14], W = diag(1/umax).
For each factorisation Bu = Bv_i B_i (i = 1, 2, 3 of section 5.3) a state controller
v_i = -K_i x places all closed-loop eigenvalues at -12; with Bv_i invertible (n = k = 3) we take
K_i = Bv_i^-1 (A + 12 I), which gives A - Bv_i K_i = -12 I exactly (our choice of the pole-placement
gain; the thesis does not print K_i). RPINV allocates v_i with each factorisation; ERPINV uses
factorisation 3 (Bv3 = I) with priority [0, 1] (the thesis' "e_v,1 and e_v,2").

Expected (thesis): factorisations 1 and 2 behave identically (T12 has orthogonal columns, (5.22)),
factorisation 3 differs while fewer than k actuators are free, and ERPINV keeps e_v,1, e_v,2 at zero
where the constraints allow, with lower MSE of x1, x2.

Simulation: fixed step RK4 with the allocator evaluated once per step (zero-order hold), dt = 1 ms.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from problems.ca_sets import thesis_example_521  # noqa: E402
from solvers.pinv import erpinv, rpinv  # noqa: E402

NAME = "erpinv-factorizations"
VARIANTS = ("rpinv-f1", "rpinv-f2", "rpinv-f3", "erpinv")


@dataclass
class Config:
    t_end: float = 1.0
    dt: float = 1e-3
    priority: list[int] = field(default_factory=lambda: [0, 1])
    record_every: int = 5  # keep every n-th sample in the records


def tasks(config: Config) -> Iterable[dict]:
    for variant in VARIANTS:
        yield {"id": variant, "variant": variant, "t_end": config.t_end, "dt": config.dt,
               "priority": list(config.priority), "record_every": config.record_every}


def run_task(spec: dict) -> dict:
    ex = thesis_example_521()
    factorization = 3 if spec["variant"] == "erpinv" else int(spec["variant"][-1])
    Bv, _ = ex.factorizations[factorization - 1]
    prob = ex.problem(factorization)
    K = np.linalg.solve(Bv, ex.A + 12.0 * np.eye(3))

    def allocate(v):
        if spec["variant"] == "erpinv":
            return erpinv(prob, v, priority=spec["priority"], W=ex.W)
        return rpinv(prob, v, W=ex.W)

    def f(x, u):
        return ex.A @ x + ex.Bu @ u

    dt, steps = spec["dt"], int(round(spec["t_end"] / spec["dt"]))
    x = ex.x0.copy()
    log = {"t": [], "x": [], "u": [], "desired": [], "achieved": [], "free": []}
    sq_err = np.zeros(3)
    alloc_time = 0.0
    for n in range(steps + 1):
        v = -K @ x
        t0 = time.perf_counter()
        res = allocate(v)
        alloc_time += time.perf_counter() - t0
        u = res.u
        sq_err += x**2
        if n % spec["record_every"] == 0:
            log["t"].append(n * dt)
            log["x"].append(x.tolist())
            log["u"].append(u.tolist())
            log["desired"].append((Bv @ v).tolist())  # desired effect Bv v on the plant
            log["achieved"].append((ex.Bu @ u).tolist())  # achieved effect Bu u
            log["free"].append(len(res.info["free"]))
        if n == steps:
            break
        k1 = f(x, u)
        k2 = f(x + 0.5 * dt * k1, u)
        k3 = f(x + 0.5 * dt * k2, u)
        k4 = f(x + dt * k3, u)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    desired, achieved = np.array(log["desired"]), np.array(log["achieved"])
    return {"id": spec["id"], "variant": spec["variant"], "factorization": factorization,
            "mse": (sq_err / (steps + 1)).tolist(), **log,
            "max_abs_effect_error": np.abs(desired - achieved).max(axis=0).tolist(),
            "timing": {"allocation_s": alloc_time, "per_call_us": 1e6 * alloc_time / (steps + 1)}}


def _series_figure(records, key, title, ylabel):
    fig, axes = plt.subplots(len(records[0][key][0]), 1, figsize=(7, 7), sharex=True)
    rows = []
    for rec in records:
        t, y = np.array(rec["t"]), np.array(rec[key])
        for i, ax in enumerate(axes):
            ax.plot(t, y[:, i], label=rec["variant"], ls="--" if rec["variant"] == "rpinv-f2" else "-")
            ax.set_ylabel(f"{ylabel}{i + 1}")
        rows += [{"variant": rec["variant"], "t": float(ti), **{f"{ylabel}{i + 1}": float(yi[i])
                  for i in range(y.shape[1])}} for ti, yi in zip(t, y)]
    axes[0].set_title(title)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    return fig, rows


def _effect_figure(rec, title):
    t, d, a = np.array(rec["t"]), np.array(rec["desired"]), np.array(rec["achieved"])
    fig, axes = plt.subplots(3, 2, figsize=(9, 7), sharex=True)
    rows = []
    for i in range(3):
        axes[i, 0].plot(t, d[:, i], label="desired")
        axes[i, 0].plot(t, a[:, i], "--", label="achieved")
        axes[i, 0].set_ylabel(f"effect {i + 1}")
        axes[i, 1].plot(t, d[:, i] - a[:, i], color="tab:red")
        axes[i, 1].set_ylabel(f"e_v,{i + 1}")
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title(title)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    rows = [{"t": float(ti), **{f"desired{i + 1}": float(di[i]) for i in range(3)},
             **{f"achieved{i + 1}": float(ai[i]) for i in range(3)}} for ti, di, ai in zip(t, d, a)]
    fig.tight_layout()
    return fig, rows


def summarize(records: list[dict], config: Config) -> dict:
    by = {r["variant"]: r for r in records}
    ordered = [by[v] for v in VARIANTS if v in by]
    mse = [{"variant": r["variant"], "factorization": r["factorization"],
            **{f"MSE x{i + 1}": r["mse"][i] for i in range(3)},
            **{f"max |e_v,{i + 1}|": r["max_abs_effect_error"][i] for i in range(3)},
            "min free actuators": min(r["free"]), "per call (us)": r["timing"]["per_call_us"]} for r in ordered]
    notes = []
    if {"rpinv-f1", "rpinv-f2", "rpinv-f3"} <= by.keys():
        x1, x2, x3 = (np.array(by[v]["x"]) for v in ("rpinv-f1", "rpinv-f2", "rpinv-f3"))
        notes.append(f"RPINV: max |x(f1) - x(f2)| = {np.abs(x1 - x2).max():.3g} (T12 orthogonal columns, (5.22): "
                     f"thesis says identical); max |x(f1) - x(f3)| = {np.abs(x1 - x3).max():.3g} (thesis: differ).")
    if "erpinv" in by:
        r = by["erpinv"]
        free = np.array(r["free"])
        err = np.array(r["desired"]) - np.array(r["achieved"])
        few = (free > 0) & (free < 3)
        pr = config.priority
        if few.any():
            notes.append(f"ERPINV (priority {pr}): while 0 < j < 3 actuators are free ({few.sum()} samples), "
                         f"max |e_v,{pr[0] + 1}| = {np.abs(err[few, pr[0]]).max():.3g}, max |e_v,{pr[1] + 1}| with "
                         f"j = 2: {np.abs(err[free == 2][:, pr[1]]).max(initial=0.0):.3g}.")
    figures = {}
    if ordered:
        figures["fig5_1_states"] = _series_figure(ordered, "x", "States, RPINV f1-f3 and ERPINV", "x")
        figures["fig5_2_inputs"] = _series_figure(ordered, "u", "Inputs, RPINV f1-f3 and ERPINV", "u")
    if "rpinv-f3" in by:
        figures["fig5_3_effect_rpinv_f3"] = _effect_figure(by["rpinv-f3"], "RPINV, factorisation 3")
    if "erpinv" in by:
        figures["fig5_4_effect_erpinv"] = _effect_figure(by["erpinv"], f"ERPINV, priority {config.priority}")
    return {"tables": {"MSE and effect errors (Figs 5.1-5.4)": mse}, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
