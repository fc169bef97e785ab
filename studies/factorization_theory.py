"""Invariance of WPINV, DA and the volume ratio under factorisation; RPINV when j < k (chapter 3, Figs 3.1-3.3).

Claims checked on random problems (B1 k x m standard normal, asymmetric box, a second factorisation
B2 = T^-1 B1 with v2 = T^-1 v1 (3.11), (3.21)):

* WPINV (Corollary 3.5.1) and DA (Theorem 3.4.1) give the same u for both factorisations;
* the volume ratio V(Pi)/V(Phi) of WPINV's inverse (P2 = P1 T, (3.29)) is the same (3.38), computed
  from the polytopes themselves (workbench.factorization.volume_ratio);
* RPINV gives the same u while at least k actuators stay free (Theorem 3.6.1), for T with orthogonal
  columns also below that (Theorem 3.6.2), and in general not once fewer than k are free (Remark 3.6.1).

Figures 3.1-3.3 use a small example of our own (m = 3, k = 2; the thesis does not print its matrix):
the box Omega with the range plane of the pseudoinverse and Theta(P), and Phi with Pi for two
factorisations, whose volume ratios agree.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from solvers.direct import direct_allocation  # noqa: E402
from solvers.pinv import rpinv, wpinv  # noqa: E402
from workbench.allocation import AllocationProblem  # noqa: E402
from workbench.factorization import (  # noqa: E402
    attainable_set,
    pi_polytope,
    transform_effectiveness,
    transform_inverse,
    transform_virtual,
    volume_ratio,
)

NAME = "factorization-theory"

#: The example of Figs 3.1-3.3 (our choice): B1, symmetric box, the second factorisation's T.
EXAMPLE_B = np.array([[40.0, 60.0, 50.0], [-25.0, 10.0, 30.0]])
EXAMPLE_UMAX = np.array([1.0, 1.5, 1.0])
EXAMPLE_T = np.array([[1.0, 0.5], [-0.3, 1.2]])


@dataclass
class Config:
    cases: int = 20
    seed: int = 0
    m: int = 6
    k: int = 3
    demands: int = 8  # demands per case, scaled from deep inside to outside the AMS


def tasks(config: Config) -> Iterable[dict]:
    yield {"id": "example", "kind": "example"}
    for i in range(config.cases):
        yield {"id": f"case-{i}", "kind": "case", "seed": config.seed, "index": i, "m": config.m, "k": config.k,
               "demands": config.demands}


def _random_T(rng: np.random.Generator, k: int, orthogonal: bool) -> np.ndarray:
    if orthogonal:  # T'T = d I (Assumption 3.6.3)
        Q, _ = np.linalg.qr(rng.standard_normal((k, k)))
        return rng.uniform(0.5, 3.0) * Q
    while True:
        T = rng.standard_normal((k, k))
        if np.linalg.cond(T) < 20:
            return T


def _case(spec: dict) -> dict:
    rng = np.random.default_rng((spec["seed"], spec["index"]))
    m, k = spec["m"], spec["k"]
    B1 = rng.standard_normal((k, m))
    umax, umin = rng.uniform(0.5, 2.0, m), -rng.uniform(0.5, 2.0, m)
    W = np.diag(1.0 / umax)  # the thesis' W = diag(1/umax)
    T, T_orth = _random_T(rng, k, False), _random_T(rng, k, True)
    p1 = AllocationProblem(B1, umin, umax)
    p2 = AllocationProblem(transform_effectiveness(T, B1), umin, umax)
    p3 = AllocationProblem(transform_effectiveness(T_orth, B1), umin, umax)
    diffs = {"wpinv": 0.0, "da": 0.0, "rpinv_jge_general": 0.0, "rpinv_jlt_general": 0.0, "rpinv_jlt_orth": 0.0}
    counts = {"jge": 0, "jlt": 0}
    t_start = time.perf_counter()
    for scale in np.linspace(0.2, 2.5, spec["demands"]):
        v1 = scale * B1 @ rng.uniform(umin, umax)
        v2, v3 = transform_virtual(T, v1), transform_virtual(T_orth, v1)
        diffs["wpinv"] = max(diffs["wpinv"], np.abs(wpinv(p1, v1, W=W).u - wpinv(p2, v2, W=W).u).max())
        diffs["da"] = max(diffs["da"], np.abs(direct_allocation(p1, v1).u - direct_allocation(p2, v2).u).max())
        r1 = rpinv(p1, v1, W=W)
        d_gen = np.abs(r1.u - rpinv(p2, v2, W=W).u).max()
        d_orth = np.abs(r1.u - rpinv(p3, v3, W=W).u).max()
        if len(r1.info["free"]) >= k:
            counts["jge"] += 1
            diffs["rpinv_jge_general"] = max(diffs["rpinv_jge_general"], d_gen)
        else:
            counts["jlt"] += 1
            diffs["rpinv_jlt_general"] = max(diffs["rpinv_jlt_general"], d_gen)
            diffs["rpinv_jlt_orth"] = max(diffs["rpinv_jlt_orth"], d_orth)
    allocation_time = time.perf_counter() - t_start
    P1 = np.linalg.solve(W, B1.T) @ np.linalg.inv(B1 @ np.linalg.solve(W, B1.T))
    t_start = time.perf_counter()
    ratio_1 = volume_ratio(B1, P1, umin, umax)
    ratio_2 = volume_ratio(p2.B, transform_inverse(T, P1), umin, umax)
    volume_time = time.perf_counter() - t_start
    return {"id": spec["id"], "kind": "case", **{f"diff_{key}": float(val) for key, val in diffs.items()},
            "n_jge": counts["jge"], "n_jlt": counts["jlt"], "ratio_1": float(ratio_1), "ratio_2": float(ratio_2),
            "timing": {"allocation_s": allocation_time, "volume_s": volume_time}}


def _example() -> dict:
    """Polytopes of Figs 3.1-3.3: Omega, R(P), Theta(P) in R^3; Phi and Pi for two factorisations."""
    B1, umax, T = EXAMPLE_B, EXAMPLE_UMAX, EXAMPLE_T
    P1 = np.linalg.pinv(B1)
    out = {"id": "example", "kind": "example", "umax": umax.tolist(), "P1": P1.tolist()}
    for name, B, P in (("1", B1, P1), ("2", transform_effectiveness(T, B1), transform_inverse(T, P1))):
        phi, pi = attainable_set(B, -umax, umax), pi_polytope(B, P, -umax, umax)
        out[f"phi_{name}"] = _ordered(phi.vertices).tolist()
        out[f"pi_{name}"] = _ordered(pi.vertices).tolist()
        out[f"ratio_{name}"] = pi.volume / phi.volume
    # Theta(P) = P Pi_1 (B1 P1 = I): the intersection of R(P1) with the box
    out["theta"] = (P1 @ np.array(out["pi_1"]).T).T.tolist()
    return out


def _ordered(vertices: np.ndarray) -> np.ndarray:
    """2-D polygon vertices in counter-clockwise order (for plotting)."""
    c = vertices.mean(axis=0)
    return vertices[np.argsort(np.arctan2(vertices[:, 1] - c[1], vertices[:, 0] - c[0]))]


def run_task(spec: dict) -> dict:
    return _example() if spec["kind"] == "example" else _case(spec)


def _polygon_figure(rec: dict, name: str):
    fig, ax = plt.subplots(figsize=(5, 4))
    rows = []
    for key, colour, label in ((f"phi_{name}", "tab:red", "Phi (AMS)"), (f"pi_{name}", "tab:green", "Pi(P)")):
        poly = np.array(rec[key])
        closed = np.vstack([poly, poly[:1]])
        ax.fill(closed[:, 0], closed[:, 1], color=colour, alpha=0.3, label=label)
        ax.plot(closed[:, 0], closed[:, 1], color=colour)
        rows += [{"set": key, "v1": float(p[0]), "v2": float(p[1])} for p in poly]
    ax.set_xlabel("v1")
    ax.set_ylabel("v2")
    ax.set_title(f"factorisation {name}: V(Pi)/V(Phi) = {100 * rec[f'ratio_{name}']:.2f} %")
    ax.legend()
    fig.tight_layout()
    return fig, rows


def _box_figure(rec: dict):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    umax = np.array(rec["umax"])
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * umax
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:
                ax.plot(*np.column_stack([corners[i], corners[j]]), color="tab:red", lw=0.8)
    theta = np.array(rec["theta"])
    ax.add_collection3d(Poly3DCollection([theta], color="tab:green", alpha=0.5))
    null = np.cross(*np.linalg.pinv(np.array(rec["P1"])))
    null = null / np.linalg.norm(null) * np.linalg.norm(umax)
    ax.plot(*np.column_stack([-null, null]), color="gold", lw=2, label="nullspace of B")
    ax.set_xlabel("u1")
    ax.set_ylabel("u2")
    ax.set_zlabel("u3")
    ax.set_title("Omega, Theta(P) = R(P) ∩ Omega")
    ax.legend()
    rows = [{"set": "theta", "u1": float(p[0]), "u2": float(p[1]), "u3": float(p[2])} for p in theta]
    return fig, rows


def summarize(records: list[dict], config: Config) -> dict:
    cases = [r for r in records if r["kind"] == "case"]
    example = next((r for r in records if r["kind"] == "example"), None)
    tol = 1e-8

    def row(claim, key, expect_equal, count=None):
        vals = [r[key] for r in cases if count is None or r[count] > 0]
        worst = max(vals, default=0.0)
        differing = sum(v > tol for v in vals)
        return {"property": claim, "cases": len(vals), "max |du|": worst, "cases with du > 1e-8": differing,
                "thesis": "invariant" if expect_equal else "may differ",
                "agrees": bool(differing == 0) if expect_equal else None}

    ratio_dev = max((abs(r["ratio_1"] - r["ratio_2"]) for r in cases), default=0.0)
    table = [
        row("WPINV u (Cor. 3.5.1)", "diff_wpinv", True),
        row("DA u (Thm 3.4.1)", "diff_da", True),
        row("RPINV u, j >= k, general T (Thm 3.6.1)", "diff_rpinv_jge_general", True, "n_jge"),
        row("RPINV u, j < k, orthogonal T (Thm 3.6.2)", "diff_rpinv_jlt_orth", True, "n_jlt"),
        row("RPINV u, j < k, general T (Remark 3.6.1)", "diff_rpinv_jlt_general", False, "n_jlt"),
        {"property": "volume ratio (3.38)", "cases": len(cases), "max |du|": ratio_dev,
         "cases with du > 1e-8": sum(abs(r["ratio_1"] - r["ratio_2"]) > tol for r in cases),
         "thesis": "invariant", "agrees": bool(ratio_dev <= tol)},
    ]
    figures, notes = {}, []
    if example is not None:
        figures["fig3_1_theta"] = _box_figure(example)
        figures["fig3_2_phi_pi_factorization1"] = _polygon_figure(example, "1")
        figures["fig3_3_phi_pi_factorization2"] = _polygon_figure(example, "2")
        notes.append(f"Example (m = 3, k = 2, our matrix): volume ratio {100 * example['ratio_1']:.4f} % in "
                     f"factorisation 1 and {100 * example['ratio_2']:.4f} % in factorisation 2 (Figs 3.2, 3.3).")
    ratios = [r["ratio_1"] for r in cases]
    if ratios:
        notes.append(f"WPINV (W = diag(1/umax)) volume ratios over {len(ratios)} random ({config.m}, {config.k}) "
                     f"problems: median {np.median(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f}.")
    return {"tables": {"Invariance under input-matrix factorisation": table}, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
