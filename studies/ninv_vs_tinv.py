"""NINV vs TINV (thesis section 4.5, Tables 4.1 and 4.2, Figs 4.10 and 4.11).

Protocol of Tables 4.1/4.2: for k = 2, 3 and m = k+1 .. 9, ``tests`` random cases per cell (500 in
the thesis; ``studies/configs/ninv-vs-tinv-thesis.toml``). Our random choice (the thesis does not
give its generator): B (k x m) standard normal and umax_i ~ U(0.5, 2), from the seed
(seed, k, m, index). Each case computes NINV (``solvers.ninv.normalized_inverse``: offline tables
timed cold, online selection and whole call as medians of ``repeats`` calls) and two TINV baselines
(``solvers.ninv.tailored_inverse``, BFGS over P_b of (4.2)):

* literal: the thesis' TINV as we read it (Ba = the first k independent columns, start at (2.8b)
  with W = I, fminunc's quasi-Newton defaults: tolerances 1e-6, 400 iterations, 100 (m-k) k
  function evaluations, last iterate);
* strong: our stronger variant (Ba by QR column pivoting, start at (2.8b) with W = diag(1/umax),
  ``strong_max_evaluations`` evaluations, the best point evaluated).

"Equal" means |p_NINV - p_TINV| <= ``equal_tol``; the average difference where TINV is better is in
percentage points of the volume ratio (4.1). Whether a faithful NINV (the best vertex matrix (4.15))
can match TINV (p_NINV >= p_TINV) in a given share of the cases depends on how often the best
generalized inverse is no vertex matrix: with ``refine`` each case also runs a local ascent of (4.1)
from the NINV matrix (``normalized_inverse(..., refine=True)``, our addition beyond the thesis);
any ratio above NINV's (refined, literal or strong TINV) proves that the optimum of that case is no
vertex matrix. For k = 2, m = 3 (``grid`` > 0) the optimum over all generalized inverses is found by
brute force: the range of P is a plane through the origin, scanned over a ``grid`` x 2 ``grid``
grid of unit normals, the best grid point polished by a local ascent.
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

#: The two TINV baselines: record key -> options of tailored_inverse (strong adds its evaluation budget).
BASELINES = {"literal": {"start": "pinv", "split": "first", "keep_best": False},
             "strong": {"start": "wpinv", "split": "pivoted", "keep_best": True}}


@dataclass
class Config:
    tests: int = 2
    k_values: tuple[int, ...] = (2, 3)
    m_min: int = 0
    m_max: int = 6
    seed: int = 0
    repeats: int = 5
    tinv_maxiter: int = 400
    strong_max_evaluations: int = 20000
    equal_tol: float = 1e-4
    candidates_max_m: int = 6
    refine: bool = True
    grid: int = 48
    examples: bool = True


def tasks(config: Config):
    common = {"seed": config.seed, "tinv_maxiter": config.tinv_maxiter,
              "strong_max_evaluations": config.strong_max_evaluations}
    if config.examples:
        for number in (1, 2):
            yield {"id": f"example-{number}", "kind": "example", "example": number, **common}
    for k in config.k_values:
        for m in range(max(k + 1, config.m_min), config.m_max + 1):      # m_min = 0: from k + 1
            for index in range(config.tests):
                yield {"id": f"random-k{k}-m{m}-{index:04d}", "kind": "random", "k": k, "m": m, "index": index,
                       "repeats": config.repeats, "candidates": m <= config.candidates_max_m,
                       "refine": config.refine, "grid": config.grid if (k, m) == (2, 3) else 0, **common}


def _timed_ninv(B: np.ndarray, umax: np.ndarray, repeats: int, search: str = "auto"):
    online, total = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        inv = normalized_inverse(B, umax, search=search)
        total.append(time.perf_counter() - start)
        online.append(inv.online_time)
    return inv, statistics.median(online), statistics.median(total)


def _baselines(B: np.ndarray, umax: np.ndarray, spec: dict) -> dict:
    """Both TINV baselines of ``BASELINES``: name -> (GeneralizedInverse, seconds)."""
    results = {}
    for name, options in BASELINES.items():
        budget = {"max_evaluations": spec["strong_max_evaluations"]} if name == "strong" else {}
        start = time.perf_counter()
        inverse = tailored_inverse(B, umax, maxiter=spec["tinv_maxiter"], **options, **budget)
        results[name] = (inverse, time.perf_counter() - start)
    return results


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3, 2) of the plane through the origin with the given unit normal."""
    return np.linalg.svd(normal[None, :])[2][1:].T


def grid_optimum_k2_m3(B: np.ndarray, umax: np.ndarray, grid: int) -> float:
    """Best volume ratio (4.1) over all generalized inverses of B (2 x 3): their ranges are the planes
    through the origin (any basis of a plane gives the same Pi), scanned over unit normals
    n(theta, phi) on a grid x 2 grid grid of the upper hemisphere; the best grid point is polished
    by a local ascent (tailored_inverse started there, best point kept)."""
    null = np.linalg.svd(B)[2][-1]
    best, best_basis = -1.0, None
    for theta in (np.arange(grid) + 0.5) * (0.5 * np.pi / grid):
        for phi in np.arange(2 * grid) * (np.pi / grid):
            normal = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
            if abs(normal @ null) < 1e-3:                      # the plane (nearly) contains null(B)
                continue
            basis = _plane_basis(normal)
            ratio = inverse_volume_ratio(B, basis, umax)
            if ratio > best:
                best, best_basis = ratio, basis
    polished = tailored_inverse(B, umax, start=best_basis, split="pivoted", keep_best=True)
    return max(best, polished.volume_ratio)


def _run_random(spec: dict) -> dict:
    k, m = spec["k"], spec["m"]
    rng = np.random.default_rng((spec["seed"], k, m, spec["index"]))
    B, umax = rng.standard_normal((k, m)), rng.uniform(0.5, 2.0, m)
    start = time.perf_counter()
    offline_tables(m, k, cached=False)
    offline = time.perf_counter() - start
    offline_tables(m, k)
    inv, online, total = _timed_ninv(B, umax, spec["repeats"])
    record = {"k": k, "m": m, "index": spec["index"], "ratio_ninv": inv.volume_ratio,
              "ratio_wpinv": inv.info["wpinv_ratio"], "ninv_method": inv.method, "shape": inv.shape,
              "saturation_number": inv.saturation_number,
              "timing": {"ninv_offline": offline, "ninv_online": online, "ninv_total": total}}
    for name, (tinv, seconds) in _baselines(B, umax, spec).items():
        record[f"ratio_tinv_{name}"] = tinv.volume_ratio
        record[f"tinv_{name}_evaluations"] = tinv.candidates
        record["timing"][f"tinv_{name}"] = seconds
    if spec["refine"]:
        refined = normalized_inverse(B, umax, refine=True)
        record["ratio_refined"] = refined.volume_ratio
        record["timing"]["refine"] = refined.info["refine_time"]
    if spec["grid"]:
        record["ratio_grid"] = grid_optimum_k2_m3(B, umax, spec["grid"])
    if spec["candidates"]:
        cand, cand_online, cand_total = _timed_ninv(B, umax, 1, search="candidates")
        record["ratio_candidates"] = cand.volume_ratio
        record["timing"].update(candidates_online=cand_online, candidates_total=cand_total)
    return record


def _run_example(spec: dict) -> dict:
    Bu, umax = (ninv_example_1 if spec["example"] == 1 else ninv_example_2)()
    inv = normalized_inverse(Bu, umax)
    P_wpinv = _wpinv(Bu, umax)
    record = {"example": spec["example"], "Bu": Bu.tolist(), "umax": umax.tolist(), "P": inv.P.tolist(),
              "Bv": inv.Bv.tolist(), "B": inv.B.tolist(), "ratio_ninv": inv.volume_ratio, "method": inv.method,
              "saturation_number": inv.saturation_number, "shape": inv.shape,
              "ratio_wpinv": inverse_volume_ratio(Bu, P_wpinv, umax), "P_wpinv": P_wpinv.tolist()}
    for name, (tinv, _) in _baselines(Bu, umax, spec).items():
        record[f"ratio_tinv_{name}"] = tinv.volume_ratio
    return record


def _wpinv(Bu: np.ndarray, umax: np.ndarray) -> np.ndarray:
    """(2.8b) with W = diag(1/umax) for the full-row-rank factor of Bu (Bu itself in example 2)."""
    B = Bu if np.linalg.matrix_rank(Bu) == Bu.shape[0] else Bu[:1]
    DBt = B.T * umax[:, None]
    return DBt @ np.linalg.inv(B @ DBt)


def run_task(spec: dict) -> dict:
    return _run_example(spec) if spec["kind"] == "example" else _run_random(spec)


# --- summary ----------------------------------------------------------------------------------------


def _comparison(ninv: np.ndarray, tinv: np.ndarray, tol: float) -> dict:
    """equal / NINV better / TINV better [%], the average difference where TINV is better [pp]."""
    diff = ninv - tinv
    worse = diff < -tol
    return {"equal": 100.0 * float((np.abs(diff) <= tol).mean()), "NINV better": 100.0 * float((diff > tol).mean()),
            "TINV better": 100.0 * float(worse.mean()),
            "diff": 100.0 * float(-diff[worse].mean()) if worse.any() else 0.0}


def _cells(records: list[dict], k: int) -> list[tuple[int, list[dict]]]:
    return [(m, [r for r in records if r["k"] == k and r["m"] == m])
            for m in sorted({r["m"] for r in records if r["k"] == k})]


def _cell_rows(records: list[dict], k: int, tol: float) -> list[dict]:
    """Table 4.1 / 4.2: the thesis' columns, then ours against both baselines side by side."""
    rows = []
    for m, cell in _cells(records, k):
        thesis = THESIS.get(k, {}).get(m, (float("nan"),) * 5)
        ninv = np.array([r["ratio_ninv"] for r in cell])
        row = {"m": m, "tests": len(cell), "thesis equal [%]": thesis[2], "thesis NINV better [%]": thesis[3],
               "thesis TINV better [%]": 100.0 - thesis[2] - thesis[3], "thesis diff [pp]": thesis[4]}
        for name in BASELINES:
            result = _comparison(ninv, np.array([r[f"ratio_tinv_{name}"] for r in cell]), tol)
            row.update({f"{name}: equal [%]": result["equal"], f"{name}: NINV better [%]": result["NINV better"],
                        f"{name}: TINV better [%]": result["TINV better"], f"{name}: diff [pp]": result["diff"]})
        for name in BASELINES:
            row[f"NINV >= {name} [%]"] = row[f"{name}: equal [%]"] + row[f"{name}: NINV better [%]"]
        row["thesis NINV >= TINV [%]"] = thesis[2] + thesis[3]
        rows.append(row)
    return rows


def _timing_rows(records: list[dict], k: int) -> list[dict]:
    rows = []
    for m, cell in _cells(records, k):
        thesis = THESIS.get(k, {}).get(m, (float("nan"),) * 5)
        timing = [r["timing"] for r in cell]
        row = {"m": m, "tests": len(cell), "thesis TINV [s]": thesis[0], "thesis NINV [s]": thesis[1]}
        for name in BASELINES:
            row[f"TINV {name} avg [s]"] = float(np.mean([t[f"tinv_{name}"] for t in timing]))
        row.update({"NINV avg [ms]": 1e3 * float(np.mean([t["ninv_total"] for t in timing])),
                    "NINV online median [ms]": 1e3 * float(np.median([t["ninv_online"] for t in timing])),
                    "NINV offline [ms]": 1e3 * float(np.median([t["ninv_offline"] for t in timing])),
                    "WPINV kept [%]": 100.0 * float(np.mean([r["ninv_method"] == "wpinv" for r in cell]))})
        if all("refine" in t for t in timing):
            row["refine median [ms]"] = 1e3 * float(np.median([t["refine"] for t in timing]))
        with_candidates = [r for r in cell if "ratio_candidates" in r]
        if with_candidates:
            row["candidate search online median [ms]"] = 1e3 * float(
                np.median([r["timing"]["candidates_online"] for r in with_candidates]))
            row["candidate search = fast"] = all(abs(r["ratio_candidates"] - r["ratio_ninv"]) <= 1e-9
                                                 or r["ninv_method"] == "wpinv" for r in with_candidates)
        rows.append(row)
    return rows


_BEST_KEYS = ("ratio_ninv", "ratio_tinv_literal", "ratio_tinv_strong", "ratio_refined", "ratio_grid")


def _best_known(record: dict) -> float:
    return max(record[key] for key in _BEST_KEYS if key in record)


def _optimum_rows(records: list[dict], tol: float) -> list[dict]:
    """How often the best known generalized inverse beats the best vertex matrix (NINV): there a
    faithful NINV cannot match an ideal TINV."""
    rows = []
    for k in sorted({r["k"] for r in records}):
        for m, cell in _cells(records, k):
            gap = np.array([_best_known(r) - r["ratio_ninv"] for r in cell])
            row = {"k": k, "m": m, "tests": len(cell),
                   "optimum no vertex matrix [%] (lower bound)": 100.0 * float((gap > tol).mean()),
                   "avg gap where so [pp]": 100.0 * float(gap[gap > tol].mean()) if (gap > tol).any() else 0.0}
            if all("ratio_grid" in r for r in cell):
                grid_gap = np.array([r["ratio_grid"] - r["ratio_ninv"] for r in cell])
                row["grid optimum > NINV [%]"] = 100.0 * float((grid_gap > tol).mean())
            if all("ratio_refined" in r for r in cell):
                refined = np.array([r["ratio_refined"] for r in cell])
                for name in BASELINES:
                    tinv = np.array([r[f"ratio_tinv_{name}"] for r in cell])
                    row[f"NINV+refine >= {name} [%]"] = 100.0 * float((refined >= tinv - tol).mean())
            rows.append(row)
    return rows


#: Tolerances of "equal" for the sensitivity table (the thesis does not define "equal results").
SENSITIVITY_TOLS = (1e-4, 1e-3, 3e-3, 5e-3, 1e-2)


def _sensitivity_rows(records: list[dict]) -> list[dict]:
    """Literal TINV: equal / TINV better [%] and the average difference [pp] per tolerance of "equal"."""
    rows = []
    for k in sorted({r["k"] for r in records}):
        for m, cell in _cells(records, k):
            thesis = THESIS.get(k, {}).get(m, (float("nan"),) * 5)
            ninv = np.array([r["ratio_ninv"] for r in cell])
            tinv = np.array([r["ratio_tinv_literal"] for r in cell])
            row = {"k": k, "m": m, "tests": len(cell), "thesis equal [%]": thesis[2],
                   "thesis TINV better [%]": 100.0 - thesis[2] - thesis[3], "thesis diff [pp]": thesis[4]}
            for tol in SENSITIVITY_TOLS:
                result = _comparison(ninv, tinv, tol)
                row[f"{100 * tol:g} pp: equal / TINV better [%], diff [pp]"] = (
                    f"{result['equal']:.0f} / {result['TINV better']:.0f}, {result['diff']:.2f}")
            rows.append(row)
    return rows


def _overall_rows(records: list[dict], tol: float) -> list[dict]:
    ninv = np.array([r["ratio_ninv"] for r in records])
    thesis = [THESIS[r["k"]][r["m"]] for r in records if r["m"] in THESIS.get(r["k"], {})]
    rows = []
    for name in BASELINES:
        tinv = np.array([r[f"ratio_tinv_{name}"] for r in records])
        row = {"baseline": f"TINV {name}", "cases": len(records),
               "NINV >= TINV [%]": 100.0 * float((ninv >= tinv - tol).mean()),
               "NINV >= TINV - 0.1 pp [%]": 100.0 * float((ninv >= tinv - 1e-3).mean()),
               "NINV >= TINV - 1 pp [%]": 100.0 * float((ninv >= tinv - 1e-2).mean())}
        if all("ratio_refined" in r for r in records):
            refined = np.array([r["ratio_refined"] for r in records])
            row["NINV+refine >= TINV [%]"] = 100.0 * float((refined >= tinv - tol).mean())
        row["thesis NINV >= TINV [%] (same cells)"] = float(np.mean([t[2] + t[3] for t in thesis])) if thesis \
            else float("nan")
        rows.append(row)
    best = np.array([_best_known(r) for r in records])
    rows.append({"baseline": "best known (max of all computed)", "cases": len(records),
                 "NINV >= TINV [%]": 100.0 * float((ninv >= best - tol).mean()),
                 "NINV >= TINV - 0.1 pp [%]": 100.0 * float((ninv >= best - 1e-3).mean()),
                 "NINV >= TINV - 1 pp [%]": 100.0 * float((ninv >= best - 1e-2).mean())})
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
    for index, direction in enumerate(null):
        axes.plot(*np.outer([-0.5, 0.5], direction * umax.max()).T, color="gold", lw=1.2,
                  label="N(Bu) directions" if index == 0 else None)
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
             "p NINV": r["ratio_ninv"], "p WPINV": r["ratio_wpinv"], "p TINV literal": r["ratio_tinv_literal"],
             "p TINV strong": r["ratio_tinv_strong"], "method": r["method"]}
            for r in sorted(records, key=lambda r: r["example"])]


def _goal_note(records: list[dict], tol: float) -> str:
    """NINV against both baselines in numbers, and how often no vertex matrix is optimal."""
    ninv = np.array([r["ratio_ninv"] for r in records])
    share = {name: 100.0 * float((ninv >= np.array([r[f"ratio_tinv_{name}"] for r in records]) - tol).mean())
             for name in BASELINES}
    gap = np.array([_best_known(r) for r in records]) - ninv
    text = (f"p_NINV >= p_TINV - {tol:g} in {share['literal']:.1f} % "
            f"of {len(records)} cases against the thesis-literal TINV, {share['strong']:.1f} % against the strong "
            "TINV. In "
            f"{100.0 * float((gap > tol).mean()):.1f} % of the cases some generalized inverse found here beats the "
            f"best vertex matrix by more than {tol:g} (a lower bound of how often the optimum is no vertex matrix)")
    grid = [r for r in records if "ratio_grid" in r]
    if grid:
        grid_gap = np.array([r["ratio_grid"] - r["ratio_ninv"] for r in grid])
        text += (f"; for k = 2, m = 3 the optimum over all generalized inverses (grid) beats NINV in "
                 f"{100.0 * float((grid_gap > tol).mean()):.1f} % of {len(grid)} cases")
    return text + (". A faithful NINV (the best vertex matrix) falls short of a TINV that finds the optimum in "
                   "at least that share of the cases.")


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    random = [r for r in records if "k" in r]
    examples = {r["example"]: r for r in records if "example" in r}
    tables, figures, notes = {}, {}, []
    for k, table in ((2, "4.1"), (3, "4.2")):
        if any(r["k"] == k for r in random):
            tables[f"Table {table}: NINV vs TINV (thesis-literal and strong), k = {k}"] = \
                _cell_rows(random, k, config.equal_tol)
            tables[f"Table {table} timing, k = {k}"] = _timing_rows(random, k)
    if random:
        tables["NINV >= TINV overall"] = _overall_rows(random, config.equal_tol)
        tables["Is the optimum a vertex matrix?"] = _optimum_rows(random, config.equal_tol)
        tables["Tolerance of 'equal' (thesis-literal TINV)"] = _sensitivity_rows(random)
    if examples:
        tables["Examples of section 4.5"] = _example_rows(list(examples.values()))
    if 1 in examples:
        figures["fig_4_10_example_1"] = _figure_4_10(examples[1])
    if 2 in examples:
        figures["fig_4_11_example_2"] = _figure_4_11(examples[2])
    if random:
        notes.append(_goal_note(random, config.equal_tol))
    online = [r["timing"]["ninv_online"] for r in random if r["k"] == 3 and r["m"] == 9]
    if online:
        notes.append(f"NINV online selection at k = 3, m = 9: median {1e3 * np.median(online):.3f} ms, "
                     f"max {1e3 * np.max(online):.3f} ms over {len(online)} cases (a 1 kHz loop has 1 ms per "
                     f"step; the thesis' whole NINV took 49.5 s there).")
    notes.append(f"Equal: |p_NINV - p_TINV| <= {config.equal_tol:g}; differences in percentage points (pp) of the "
                 "volume ratio (4.1). NINV keeps WPINV (W = diag(1/umax)) when no vertex candidate beats it "
                 "(section 4.4.3). TINV literal: Ba = first k independent columns, start (2.8b) with W = I, "
                 "fminunc quasi-Newton defaults (tolerances 1e-6, 400 iterations, 100 (m-k) k evaluations, last "
                 f"iterate). TINV strong: Ba by QR column pivoting, start (2.8b) with W = diag(1/umax), "
                 f"{config.strong_max_evaluations} evaluations, best point kept.")
    notes.append("'optimum no vertex matrix': cases where some generalized inverse found here (literal or strong "
                 "TINV, NINV+refine, the k = 2, m = 3 grid) has a volume ratio above the best vertex matrix (NINV "
                 "is exact over all vertex k-tuples): there no faithful NINV can reach an exact TINV. "
                 "NINV+refine (a local ascent from the NINV matrix) is our addition beyond the thesis.")
    return {"tables": tables, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
