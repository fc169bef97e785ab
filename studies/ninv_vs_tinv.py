"""NINV vs TINV (thesis section 4.5, Tables 4.1 and 4.2, Figs 4.10 and 4.11).

Protocol of Tables 4.1/4.2: for k = 2, 3 and m = k+1 .. 9, ``tests`` random cases per cell (500 in
the thesis; ``studies/configs/ninv-vs-tinv-thesis.toml``). Our random choice (the thesis does not
give its generator): B (k x m) standard normal and umax_i ~ U(0.5, 2), from the seed
(seed, k, m, index). Each case computes NINV (``solvers.ninv.normalized_inverse``: offline tables
timed cold, online selection and whole call as medians of ``repeats`` calls), TINV (BFGS over P_b,
(4.2)) and WPINV with W = diag(1/umax). "Equal" means |p_NINV - p_TINV| <= ``equal_tol``; the
average difference where TINV is better is in percentage points of the volume ratio (4.1).
For m <= ``candidates_max_m`` the thesis' candidate search (table filtered by (4.48)) is run too,
its time recorded and its ratio checked against the fast selection.

Examples 1 and 2 of section 4.5: NINV, WPINV and TINV with their factorisations; Fig 4.10 (real
control space of example 1 with R(Pn)) and Fig 4.11 (Phi, Pi of NINV and of WPINV for example 2).
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from problems.ca_sets import ninv_example_1, ninv_example_2
from solvers.ninv import inverse_volume_ratio, normalized_inverse, offline_tables, tailored_inverse

NAME = "ninv-vs-tinv"

#: Tables 4.1 and 4.2 of the thesis: m -> (TINV time s, NINV time s, equal %, NINV better %, diff %).
THESIS = {
    2: {3: (0.236, 0.004, 76.0, 5.4, 1.4), 4: (1.074, 0.006, 46.6, 36.6, 1.1), 5: (2.402, 0.008, 32.8, 52.0, 1.4),
        6: (4.388, 0.015, 23.2, 64.2, 0.9), 7: (7.526, 0.026, 17.8, 69.0, 1.1), 8: (12.092, 0.083, 16.4, 73.4, 1.0),
        9: (15.850, 0.194, 12.8, 79.6, 0.8)},
    3: {4: (0.420, 0.006, 57.8, 3.8, 1.5), 5: (2.978, 0.018, 23.4, 22.0, 1.6), 6: (8.396, 0.122, 15.2, 36.6, 1.5),
        7: (19.246, 0.775, 12.8, 45.6, 1.2), 8: (38.430, 5.182, 8.2, 50.0, 1.2), 9: (68.760, 49.507, 10.6, 58.4, 1.1)},
}


@dataclass
class Config:
    tests: int = 2
    k_values: tuple[int, ...] = (2, 3)
    m_max: int = 6
    seed: int = 0
    repeats: int = 5
    tinv_maxiter: int = 200
    equal_tol: float = 1e-4
    candidates_max_m: int = 6
    examples: bool = True


def tasks(config: Config):
    if config.examples:
        for number in (1, 2):
            yield {"id": f"example-{number}", "kind": "example", "example": number,
                   "tinv_maxiter": config.tinv_maxiter}
    for k in config.k_values:
        for m in range(k + 1, config.m_max + 1):
            for index in range(config.tests):
                yield {"id": f"random-k{k}-m{m}-{index:04d}", "kind": "random", "k": k, "m": m, "index": index,
                       "seed": config.seed, "repeats": config.repeats, "tinv_maxiter": config.tinv_maxiter,
                       "candidates": m <= config.candidates_max_m}


def _timed_ninv(B: np.ndarray, umax: np.ndarray, repeats: int, search: str = "auto"):
    online, total = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        inv = normalized_inverse(B, umax, search=search)
        total.append(time.perf_counter() - start)
        online.append(inv.online_time)
    return inv, statistics.median(online), statistics.median(total)


def _run_random(spec: dict) -> dict:
    k, m = spec["k"], spec["m"]
    rng = np.random.default_rng((spec["seed"], k, m, spec["index"]))
    B, umax = rng.standard_normal((k, m)), rng.uniform(0.5, 2.0, m)
    start = time.perf_counter()
    offline_tables(m, k, cached=False)
    offline = time.perf_counter() - start
    offline_tables(m, k)
    inv, online, total = _timed_ninv(B, umax, spec["repeats"])
    start = time.perf_counter()
    tinv = tailored_inverse(B, umax, maxiter=spec["tinv_maxiter"])
    tinv_time = time.perf_counter() - start
    record = {"k": k, "m": m, "index": spec["index"], "ratio_ninv": inv.volume_ratio,
              "ratio_tinv": tinv.volume_ratio, "ratio_wpinv": inv.info["wpinv_ratio"], "ninv_method": inv.method,
              "shape": inv.shape, "saturation_number": inv.saturation_number, "tinv_evaluations": tinv.candidates,
              "timing": {"ninv_offline": offline, "ninv_online": online, "ninv_total": total, "tinv": tinv_time}}
    if spec["candidates"]:
        cand, cand_online, cand_total = _timed_ninv(B, umax, 1, search="candidates")
        record["ratio_candidates"] = cand.volume_ratio
        record["timing"].update(candidates_online=cand_online, candidates_total=cand_total)
    return record


def _run_example(spec: dict) -> dict:
    Bu, umax = (ninv_example_1 if spec["example"] == 1 else ninv_example_2)()
    inv = normalized_inverse(Bu, umax)
    tinv = tailored_inverse(Bu, umax, maxiter=spec["tinv_maxiter"])
    P_wpinv = _wpinv(Bu, umax)
    record = {"example": spec["example"], "Bu": Bu.tolist(), "umax": umax.tolist(), "P": inv.P.tolist(),
              "Bv": inv.Bv.tolist(), "B": inv.B.tolist(), "ratio_ninv": inv.volume_ratio, "method": inv.method,
              "saturation_number": inv.saturation_number, "shape": inv.shape,
              "ratio_wpinv": inverse_volume_ratio(Bu, P_wpinv, umax), "ratio_tinv": tinv.volume_ratio,
              "P_wpinv": P_wpinv.tolist()}
    return record


def _wpinv(Bu: np.ndarray, umax: np.ndarray) -> np.ndarray:
    """(2.8b) with W = diag(1/umax) for the full-row-rank factor of Bu (Bu itself in example 2)."""
    B = Bu if np.linalg.matrix_rank(Bu) == Bu.shape[0] else Bu[:1]
    DBt = B.T * umax[:, None]
    return DBt @ np.linalg.inv(B @ DBt)


def run_task(spec: dict) -> dict:
    return _run_example(spec) if spec["kind"] == "example" else _run_random(spec)


# --- summary ----------------------------------------------------------------------------------------


def _cell_rows(records: list[dict], k: int, tol: float) -> list[dict]:
    rows = []
    for m in sorted({r["m"] for r in records if r["k"] == k}):
        cell = [r for r in records if r["k"] == k and r["m"] == m]
        diff = np.array([r["ratio_ninv"] - r["ratio_tinv"] for r in cell])
        equal, better = np.abs(diff) <= tol, diff > tol
        worse = diff < -tol
        timing = [r["timing"] for r in cell]
        thesis = THESIS.get(k, {}).get(m, (float("nan"),) * 5)
        row = {"m": m, "tests": len(cell),
               "TINV avg time [s]": float(np.mean([t["tinv"] for t in timing])),
               "NINV avg time [ms]": 1e3 * float(np.mean([t["ninv_total"] for t in timing])),
               "NINV online median [ms]": 1e3 * float(np.median([t["ninv_online"] for t in timing])),
               "NINV offline [ms]": 1e3 * float(np.median([t["ninv_offline"] for t in timing])),
               "equal [%]": 100.0 * float(equal.mean()), "NINV better [%]": 100.0 * float(better.mean()),
               "TINV better [%]": 100.0 * float(worse.mean()),
               "avg diff where TINV better [pp]": 100.0 * float(-diff[worse].mean()) if worse.any() else 0.0,
               "WPINV kept [%]": 100.0 * float(np.mean([r["ninv_method"] == "wpinv" for r in cell])),
               "thesis TINV [s]": thesis[0], "thesis NINV [s]": thesis[1], "thesis equal [%]": thesis[2],
               "thesis NINV better [%]": thesis[3], "thesis diff [%]": thesis[4]}
        with_candidates = [r for r in cell if "ratio_candidates" in r]
        if with_candidates:
            row["candidate search online median [ms]"] = 1e3 * float(
                np.median([r["timing"]["candidates_online"] for r in with_candidates]))
            row["candidate search = fast"] = all(abs(r["ratio_candidates"] - r["ratio_ninv"]) <= 1e-9
                                                 or r["ninv_method"] == "wpinv" for r in with_candidates)
        rows.append(row)
    return rows


def _pi_vertices(B: np.ndarray, P: np.ndarray, umax: np.ndarray) -> np.ndarray:
    """Vertices of Pi(P) = B Theta(P) (3.31)-(3.32), in counter-clockwise order (k = 2)."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    A = (P @ np.linalg.inv(B @ P)) / umax[:, None]
    halfspaces = np.vstack([np.hstack([A, -np.ones((len(A), 1))]), np.hstack([-A, -np.ones((len(A), 1))])])
    points = HalfspaceIntersection(halfspaces, np.zeros(2)).intersections
    return points[ConvexHull(points).vertices]


def _phi_vertices(B: np.ndarray, umax: np.ndarray) -> np.ndarray:
    import itertools

    from scipy.spatial import ConvexHull

    points = (np.array(list(itertools.product((-1.0, 1.0), repeat=B.shape[1]))) * umax) @ B.T
    return points[ConvexHull(points).vertices]


def _figure_4_10(record: dict):
    import itertools

    import matplotlib.pyplot as plt

    umax, P = np.array(record["umax"]), np.array(record["P"])[:, 0]
    figure = plt.figure(figsize=(5, 4.5))
    axes = figure.add_subplot(projection="3d")
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * umax
    for a, b in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[a] != corners[b]) == 1:
            axes.plot(*zip(corners[a], corners[b]), color="tab:red", lw=0.8)
    t = np.linspace(-1.0, 1.0, 3)
    line = np.outer(t, P)
    axes.plot(*line.T, color="tab:green", lw=2.5, label="R(Pn) cap Omega")
    null = np.linalg.svd(np.array(record["Bu"]))[2][1:]
    for direction in null:
        axes.plot(*np.outer([-0.5, 0.5], direction * umax.max()).T, color="gold", lw=1.2)
    axes.view_init(elev=20, azim=35)            # the default view looks along R(Pn)
    axes.set_xlabel("u1")
    axes.set_ylabel("u2")
    axes.set_zlabel("u3")
    axes.set_title(f"Example 1: Pn' = {P.astype(int).tolist()}, p = {record['ratio_ninv']:.3f}")
    axes.legend(loc="upper left", fontsize=8)
    rows = [{"t": float(s), "u1": float(u[0]), "u2": float(u[1]), "u3": float(u[2])} for s, u in zip(t, line)]
    return figure, rows


def _figure_4_11(record: dict):
    """Phi, Pi1 (NINV) and Pi2 (WPINV) in the NINV factorisation's coordinates v_n = Bv,n^-1 v,
    where Pi1 is the normalised square |v1| + |v2| <= 1 of Fig. 4.3."""
    import matplotlib.pyplot as plt

    Bu, umax, Bv = np.array(record["Bu"]), np.array(record["umax"]), np.array(record["Bv"])
    to_n = np.linalg.inv(Bv).T
    polygons = {"Phi": _phi_vertices(Bu, umax) @ to_n,
                "Pi1 (NINV)": _pi_vertices(Bu, np.array(record["P"]), umax) @ to_n,
                "Pi2 (WPINV)": _pi_vertices(Bu, np.array(record["P_wpinv"]), umax) @ to_n}
    figure, axes = plt.subplots(figsize=(5.5, 4.5))
    styles = {"Phi": ("tab:red", 0.15), "Pi1 (NINV)": ("tab:green", 0.35), "Pi2 (WPINV)": ("tab:blue", 0.35)}
    rows = []
    for name, vertices in polygons.items():
        color, alpha = styles[name]
        closed = np.vstack([vertices, vertices[:1]])
        axes.fill(closed[:, 0], closed[:, 1], color=color, alpha=alpha, label=name)
        axes.plot(closed[:, 0], closed[:, 1], color=color, lw=1)
        rows += [{"set": name, "v1": float(x), "v2": float(y)} for x, y in vertices]
    axes.set_aspect("equal")
    axes.set_xlabel("v1 (NINV factorisation)")
    axes.set_ylabel("v2 (NINV factorisation)")
    axes.set_title(f"Example 2: p(NINV) = {record['ratio_ninv']:.4f}, p(WPINV) = {record['ratio_wpinv']:.4f}")
    axes.legend(fontsize=8)
    return figure, rows


def _example_rows(records: list[dict]) -> list[dict]:
    return [{"example": r["example"], "Pn'": str(np.array(r["P"]).T.tolist()), "Bv,n": str(r["Bv"]),
             "Bn": str(np.round(np.array(r["B"]), 6).tolist()), "csat": r["saturation_number"], "shape": r["shape"],
             "p NINV": r["ratio_ninv"], "p WPINV": r["ratio_wpinv"], "p TINV": r["ratio_tinv"], "method": r["method"]}
            for r in sorted(records, key=lambda r: r["example"])]


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    random = [r for r in records if "k" in r]
    examples = {r["example"]: r for r in records if "example" in r}
    tables, figures, notes = {}, {}, []
    for k, title in ((2, "Table 4.1: NINV vs TINV, k = 2"), (3, "Table 4.2: NINV vs TINV, k = 3")):
        if any(r["k"] == k for r in random):
            tables[title] = _cell_rows(random, k, config.equal_tol)
    if examples:
        tables["Examples of section 4.5"] = _example_rows(list(examples.values()))
    if 1 in examples:
        figures["fig_4_10_example_1"] = _figure_4_10(examples[1])
    if 2 in examples:
        figures["fig_4_11_example_2"] = _figure_4_11(examples[2])
    if random:
        at_least = np.mean([r["ratio_ninv"] >= r["ratio_tinv"] - config.equal_tol for r in random])
        notes.append(f"NINV ratio >= TINV ratio (within {config.equal_tol:g}) in {100 * at_least:.1f} % of "
                     f"{len(random)} cases (goal: >= 95 %); within 0.1 / 1 percentage point: "
                     + " / ".join(f"{100 * np.mean([r['ratio_ninv'] >= r['ratio_tinv'] - tol for r in random]):.1f} %"
                                  for tol in (1e-3, 1e-2)) + ".")
        goal = [r["timing"]["ninv_online"] for r in random if r["k"] == 3 and r["m"] == 9]
        if goal:
            notes.append(f"NINV online selection at k = 3, m = 9: median {1e3 * np.median(goal):.3f} ms, "
                         f"max {1e3 * np.max(goal):.3f} ms over {len(goal)} cases (goal <= 1 ms; the thesis' whole "
                         f"NINV took 49.5 s there).")
    notes.append("Equal: |p_NINV - p_TINV| <= equal_tol; differences in percentage points of the volume ratio. "
                 "NINV keeps WPINV (W = diag(1/umax)) when no vertex candidate beats it (section 4.4.3).")
    return {"tables": tables, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
