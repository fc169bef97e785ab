"""Closed loop (6.66)-(6.67): WLS vs EPA vs EPA with hot start (Figs 6.7-6.9).

The plant is discretised with a zero-order hold (u and the disturbance d(t) held over each sample);
the controller v = -K x places every closed-loop eigenvalue at -12 for the factorisation (6.32).
WLS is ``solvers.allocate(prob, v, method="wls")`` where available, otherwise the (6.1) problem
solved exactly as a bounded least-squares problem (scipy's BVLS active-set method).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402
from scipy.optimize import lsq_linear  # noqa: E402

from problems.ca_sets import closed_loop_example_666  # noqa: E402

NAME = "epa-hotstart"
METHODS = ("wls", "epa", "epa-hs")


@dataclass
class Config:
    duration: float = 1.0
    dt: float = 0.002


def tasks(config: Config) -> Iterable[dict]:
    for method in METHODS:
        yield {"id": method, "method": method, "duration": config.duration, "dt": config.dt}


def _wls_allocator(prob):
    try:
        from solvers import allocate
        from solvers.wls import wls  # noqa: F401  (the WLS helper's module)

        return lambda v: allocate(prob, v, method="wls").u
    except ImportError:
        pass

    def reference(v):
        """(6.1) as a bounded linear least-squares problem, solved exactly by BVLS (an active set)."""
        root = np.sqrt(prob.gamma)
        A = np.vstack([root * prob.Wv @ prob.B, prob.Wu])
        b = np.concatenate([root * prob.Wv @ v, prob.Wu @ prob.up])
        return lsq_linear(A, b, bounds=(prob.umin, prob.umax), method="bvls", tol=1e-14).x

    return reference


def run_task(spec: dict) -> dict:
    from solvers import make_allocator

    ex = closed_loop_example_666()
    prob = ex.allocation_problem()
    n, m = 3, 5
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n], M[:n, n:n + m], M[1, n + m] = ex.A_st, ex.B_u, 1.0
    Phi = sla.expm(M * spec["dt"])
    Ad, Bd, Ed = Phi[:n, :n], Phi[:n, n:n + m], Phi[:n, n + m]
    if spec["method"] == "wls":
        alloc, iterations = _wls_allocator(prob), None
    else:
        epa = make_allocator("epa", prob, hot_start=spec["method"] == "epa-hs", preset="thesis")
        iterations = []

        def alloc(v):
            res = epa(v)
            iterations.append(res.iterations)
            return res.u

    x = ex.x0.copy()
    steps = int(round(spec["duration"] / spec["dt"]))
    xs, us = [], []
    for i in range(steps):
        t = i * spec["dt"]
        u = alloc(-ex.K @ x)
        xs.append(x.tolist())
        us.append(np.asarray(u).tolist())
        x = Ad @ x + Bd @ u + Ed * ex.disturbance(t)
    return {"id": spec["id"], "method": spec["method"], "t": [i * spec["dt"] for i in range(steps)], "x": xs,
            "u": us, "iterations": iterations}


def summarize(records: list[dict], config: Config) -> dict:
    by = {r["method"]: r for r in records}
    t = np.array(by["wls"]["t"])
    rows, figures = [], {}
    for method in ("epa", "epa-hs"):
        if method in by and "wls" in by:
            du = np.abs(np.array(by[method]["u"]) - np.array(by["wls"]["u"])).max()
            dx = np.abs(np.array(by[method]["x"]) - np.array(by["wls"]["x"])).max()
            its = np.array(by[method]["iterations"])
            rows.append({"method": method, "max |u - u_WLS|": float(du), "max |x - x_WLS|": float(dx),
                         "mean iterations": float(its.mean()), "max iterations": int(its.max()),
                         "total iterations": int(its.sum())})
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for method, style in zip(METHODS, ("-", "--", ":")):
        if method in by:
            axes[0].plot(t, np.array(by[method]["x"]), style)
            axes[1].plot(t, np.array(by[method]["u"]), style)
    axes[0].set_ylabel("states (Fig 6.7)")
    axes[1].set_ylabel("inputs u (Fig 6.8)")
    axes[1].set_xlabel("t [s]")
    figures["states_inputs"] = (fig, [{"t": float(ti), **{f"{m}_u{j}": by[m]["u"][i][j] for m in by for j in range(5)}}
                                      for i, ti in enumerate(t)])
    fig2, ax = plt.subplots(figsize=(7, 3))
    fig_rows = []
    for method in ("epa", "epa-hs"):
        if method in by:
            ax.step(t, by[method]["iterations"], where="post", label=method)
    for i, ti in enumerate(t):
        fig_rows.append({"t": float(ti), **{m: by[m]["iterations"][i] for m in ("epa", "epa-hs") if m in by}})
    ax.set_xlabel("t [s]")
    ax.set_ylabel("iterations (Fig 6.9)")
    ax.legend()
    figures["iterations"] = (fig2, fig_rows)
    return {"tables": {"(6.66) closed loop: EPA and EPA-HS vs WLS": rows}, "figures": figures,
            "notes": ["EPA and EPA with hot start should reproduce the WLS trajectory; hot start reduces the "
                      "iterations per step (Fig 6.9). EPA runs with preset='thesis' (progress_tol 5e-4, "
                      "chosen for the thesis' iteration counts): the saturated steps stop while u is still up to "
                      "~1.5e-2 from u_WLS "
                      "(d(u, v) within 0.01 %); EPA's default (the accurate preset, progress_tol 1e-9) "
                      "removes that gap at the price of more iterations (EPAOptions.progress_tol)."]}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
