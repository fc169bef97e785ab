"""Problem (6.64): feasible v, infeasible v, weighted Wv = diag(100, 3, 52) (Tables 6.1-6.3) and the
exterior path with cost / penalty contours in the 2-D nullspace (Figs 6.1-6.5)."""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from problems.ca_sets import thesis_example_664  # noqa: E402
from solvers.epa.options import EPAOptions  # noqa: E402
from solvers.epa.reference import initial_solution, nullspace_qp, penalty, solve_reference  # noqa: E402

NAME = "epa-examples"
#: case -> (v, Wv diagonal, infeasibility handling): "auto" is the thesis' path (gradient projection only
#: for Table 6.3, where Wv B has unequal singular values)
CASES = {"table_6_1_v_fea": ("fea", None, "auto"), "table_6_2_v_inf": ("inf", None, "auto"),
         "table_6_3_v_inf_Wv": ("inf", [100.0, 3.0, 52.0], "auto")}


@dataclass
class Config:
    grid: int = 81  # contour grid points per axis


def tasks(config: Config) -> Iterable[dict]:
    for name in CASES:
        yield {"id": name, "grid": config.grid}


def _setup(name):
    which, wv, infeasible = CASES[name]
    prob, v_fea, v_inf = thesis_example_664(Wv=None if wv is None else np.diag(wv))
    return prob, (v_fea if which == "fea" else v_inf), infeasible


def run_task(spec: dict) -> dict:
    prob, v, infeasible = _setup(spec["id"])
    c_u = -2.0 * prob.W @ prob.up
    res = solve_reference(prob.W, c_u, prob.B, v, prob.umin, prob.umax, G_B=prob.Wv @ prob.B, G_v=prob.Wv @ v,
                          infeasible=infeasible, record_path=True, options=EPAOptions.build(preset="thesis"))
    u = res.u
    violation = max(prob.box_violation(u), float(np.abs(prob.B @ u - v).max()) if res.status == "solved" else 0.0)
    return {"id": spec["id"], "u": u.tolist(), "status": res.status, "f_u": prob.cost(u), "max_violation": violation,
            "d": prob.virtual_error(u, v), "exterior_iterations": res.exterior_iterations,
            "gp_iterations": res.gp_iterations, "x_final": res.x.tolist(),
            "path": [[float(p["alpha"]), *map(float, p["x"]), bool(p["success"])] for p in res.path]}


def _feasible_extent(u0, N, umin, umax) -> float:
    """Largest |x_i| over the feasible polygon {x : umin <= u0 + N x <= umax} (four LPs), so that the
    figure's frame holds the whole red polygon, not only the path."""
    from scipy.optimize import linprog

    A = np.vstack([N, -N])
    b = np.concatenate([umax - u0, u0 - umin])
    extent = 0.0
    for axis in range(N.shape[1]):
        for sign in (1.0, -1.0):
            c = np.zeros(N.shape[1])
            c[axis] = -sign
            result = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * N.shape[1], method="highs")
            if result.status == 0:
                extent = max(extent, abs(result.x[axis]))
    return extent


def _figure(rec, grid):
    prob, v, _ = _setup(rec["id"])
    u0, N = initial_solution(prob.W, -2.0 * prob.W @ prob.up, prob.B, v)
    qp = nullspace_qp(prob.W, -2.0 * prob.W @ prob.up, u0, N, prob.umin, prob.umax, np.zeros((0, 5)), np.zeros(0))
    path = np.array([[0.0, 0.0]] + [p[1:3] for p in rec["path"] if p[3]])
    span = 1.15 * max(np.abs(path).max(), _feasible_extent(u0, N, prob.umin, prob.umax), 1e-3)
    xs = np.linspace(-span, span, grid)
    X, Y = np.meshgrid(xs, xs)
    F = np.vectorize(lambda a, b: qp.f(np.array([a, b])))(X, Y)
    V = np.vectorize(lambda a, b: penalty(qp, np.array([a, b])))(X, Y)
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.contour(X, Y, F, levels=15, cmap="viridis", linewidths=0.8)
    ax.contourf(X, Y, V == 0, levels=[0.5, 1.5], colors=["#f4a6a6"], alpha=0.6)
    ax.contour(X, Y, V, levels=8, colors="gray", linewidths=0.5, linestyles="dotted")
    ax.plot(path[:, 0], path[:, 1], "x--", color="purple", label="exterior path")
    ax.plot(*rec["x_final"], "x", color="green", ms=12, mew=3, label="x*")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_title(f"(6.64) {rec['id']}\nf(x) contours, feasible region (red), v(x) dotted", fontsize=9)
    ax.legend(loc="best")
    rows = [{"iteration": i, "x1": float(a), "x2": float(b)} for i, (a, b) in enumerate(path)]
    return fig, rows


def summarize(records: list[dict], config: Config) -> dict:
    table = [{"case": r["id"], "status": r["status"], "f_u(u)": r["f_u"], "v(u) max violation": r["max_violation"],
              "d(u,v) = ||Wv(Bu-v)||^2 (6.3)": r["d"], "||Wv(Bu-v)||": float(np.sqrt(r["d"])),
              "iterations: exterior (gradient projection)": f"{r['exterior_iterations']} ({r['gp_iterations']})",
              "u": " ".join(f"{x:.6g}" for x in r["u"])} for r in records]
    figures = {f"exterior_path_{r['id']}": _figure(r, config.grid) for r in records}
    notes = ["Thesis: EPA 6 iterations (Table 6.1), 11 (Table 6.2), 11 + 2 gradient-projection iterations "
             "(Table 6.3). Our counts follow from EPA's preset='thesis' (tolerances chosen for these counts; "
             "the default preset is accurate and takes more iterations on unattainable v): "
             "for an unattainable v alpha only halves by (6.43), so the minimum-progress criterion "
             "(progress_tol = 5e-4) ends the exterior stage."]
    return {"tables": {"Tables 6.1-6.3: problem (6.64)": table}, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config(grid=41))
