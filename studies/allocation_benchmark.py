"""Per-call time and allocation error of every allocation method on the thesis examples and random sets.

Three problem sets:

* ``example_664``: problem (6.64) with v_fea, v_inf, and v_inf with Wv = diag(100, 3, 52) - the
  three cases of Tables 6.1-6.3, whose iteration counts are compared with the thesis';
* ``hover``: the 3-DOF hover's B_u(x_e) (3 x 4, squared-voltage inputs (8.21)) from
  ``problems.hover.Hover().input_matrix`` with the box 0 <= u_i <= 4 of (8.30). When
  ``problems.hover`` is not importable a documented stand-in of the same structure is used (yaw from
  all four rotor torques, pitch from the front/back pair, roll from the left/right pair; k_f = 0.119,
  lever 0.197, torque coefficient 0.0036) and the record says so;
* ``random_10_5``: the (m, k) = (10, 5) random sets of section 6.5 (``problems.ca_sets``).

The last two have ``cases`` attainable and ``cases`` unattainable virtual controls. Attainable
v = B u* with u* uniform in the box shrunk by 10 %; unattainable v points in a random
direction c with length 1.2-2 times the AMS support h(c) (so c'v > h(c)). Every method in
``solvers.ALLOCATORS`` is called through ``solvers.allocate`` with its default options; a method
whose module does not import (other helpers are still writing them) is skipped with the reason.
Time: median over ``repeats`` calls of perf_counter around ``allocate`` (the whole call, validation
and result included) and the method's own ``solve_time``.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from problems.ca_sets import random_cases, thesis_example_664  # noqa: E402
from solvers import ALLOCATORS, allocate  # noqa: E402
from workbench.allocation import AllocationProblem  # noqa: E402
from workbench.errors import InvalidValueError
from workbench.qp import Status

NAME = "allocation-benchmark"
SETS = ("example_664", "hover", "random_10_5")
#: iterations of QCAT's / the thesis' implementations on (6.64), Tables 6.1, 6.2, 6.3 (None: not run)
#: Options that make a method follow the thesis' tolerances (its iteration counts are compared).
THESIS_OPTIONS = {"epa": {"preset": "thesis"}}
#: The statuses counted per method in the summary (workbench.qp.Status values; "inexact": u misses v
#: without a certificate that v is unattainable).
_COUNTED = tuple(s.value for s in (Status.SOLVED, Status.INEXACT, Status.INFEASIBLE, Status.MAX_ITER))
THESIS_ITERATIONS = {"wls": (3, 4, 6), "fxp": (200, 200, 200), "ip": (11, 10, None), "epa": (6, 11, 11)}
HOVER_BOX = (0.0, 4.0)  # (8.30)


@dataclass
class Config:
    cases: int = 5  # attainable and as many unattainable v per set
    repeats: int = 30  # timed calls per case
    seed: int = 0
    methods: tuple[str, ...] = ()  # empty: every method in solvers.ALLOCATORS
    sets: tuple[str, ...] = SETS
    #: seconds per (set, method) task; a slower method (TINV at k = 5 takes ~30 s per call, it is an
    #: offline design method) stops after the case that exceeds it and is timed on one call per case
    budget_s: float = 5.0


def hover_input_matrix() -> tuple[np.ndarray, str]:
    """B_u(x_e) of the hover and where it came from."""
    try:
        from problems.hover import Hover
    except ImportError:
        kf, lever, kt = 0.119, 0.197, 0.0036
        B = np.array([[kt, kt, -kt, -kt],
                      [lever * kf, -lever * kf, 0.0, 0.0],
                      [0.0, 0.0, lever * kf, -lever * kf]])
        return B, "stand-in (problems.hover not importable)"
    hover = Hover()
    return np.asarray(hover.input_matrix(hover.x_equilibrium), dtype=float), "problems.hover.Hover().input_matrix(x_e)"


def _support(B, umin, umax, c) -> float:
    b = B.T @ c
    return float(np.maximum(b * umin, b * umax).sum())


def problem_set(name: str, cases: int, seed: int) -> tuple[list[tuple[AllocationProblem, np.ndarray, bool]], str]:
    """[(problem, v, attainable)] of one set, and the source of B."""
    if name == "example_664":
        prob, v_fea, v_inf = thesis_example_664()
        weighted, _, _ = thesis_example_664(np.diag([100.0, 3.0, 52.0]))
        return [(prob, v_fea, True), (prob, v_inf, False), (weighted, v_inf, False)], "(6.64)"
    if name == "random_10_5":
        out = [(c.problem, c.v, feasible) for feasible in (True, False)
               for c in random_cases(seed, 10, 5, cases, feasible=feasible)]
        return out, "problems.ca_sets.random_cases(m=10, k=5)"
    if name == "hover":
        B, source = hover_input_matrix()
        umin, umax = np.full(4, HOVER_BOX[0]), np.full(4, HOVER_BOX[1])
        prob = AllocationProblem(B, umin, umax)
        rng = np.random.default_rng((seed, 34))
        out = []
        for _ in range(cases):
            u_star = 0.2 + 3.6 * rng.uniform(size=4)
            out.append((prob, B @ u_star, True))
        for _ in range(cases):
            c = rng.standard_normal(3)
            c /= np.linalg.norm(c)
            out.append((prob, c * rng.uniform(1.2, 2.0) * _support(B, umin, umax, c), False))
        return out, source
    raise InvalidValueError(f"set: expected one of {SETS}, got {name!r}")


def tasks(config: Config) -> Iterable[dict]:
    methods = config.methods or tuple(ALLOCATORS)
    for set_name in config.sets:
        for method in methods:
            yield {"id": f"{set_name}/{method}", "set": set_name, "method": method, "cases": config.cases,
                   "repeats": config.repeats, "seed": config.seed, "budget_s": config.budget_s}


def _import_error(method: str) -> str | None:
    module, _, name = ALLOCATORS[method].partition(":")
    try:
        getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        return f"{ALLOCATORS[method]} not importable: {type(exc).__name__}: {exc}"
    return None


def run_task(spec: dict) -> dict:
    method = spec["method"]
    problems, source = problem_set(spec["set"], spec["cases"], spec["seed"])
    record = {"id": spec["id"], "set": spec["set"], "method": method, "source": source,
              "skipped": _import_error(method), "cases": [], "timing": {"call_us": [], "solve_us": []}}
    if record["skipped"]:
        return record
    budget = spec.get("budget_s", float("inf"))
    started = time.perf_counter()
    for index, (prob, v, attainable) in enumerate(problems):
        if time.perf_counter() - started > budget:
            record["truncated"] = f"stopped after {index} of {len(problems)} cases (budget {budget:g} s)"
            break
        try:
            t0 = time.perf_counter()
            res = allocate(prob, v, method=method, **THESIS_OPTIONS.get(method, {}))
            first_call = time.perf_counter() - t0
        except Exception as exc:  # noqa: BLE001 - a benchmark records any method's failure and goes on
            record["cases"].append({"index": index, "attainable": attainable, "error": f"{type(exc).__name__}: {exc}"})
            continue
        calls, solves = [first_call], [res.solve_time]
        for _ in range(spec["repeats"] if first_call * spec["repeats"] < budget else 0):
            t0 = time.perf_counter()
            r = allocate(prob, v, method=method, **THESIS_OPTIONS.get(method, {}))
            calls.append(time.perf_counter() - t0)
            solves.append(r.solve_time)
        record["cases"].append({
            "index": index, "attainable": attainable, "status": str(res.status), "iterations": res.iterations,
            "allocation_error": float(np.linalg.norm(v - prob.B @ res.u)),
            "box_violation": prob.box_violation(res.u)})
        record["timing"]["call_us"].append(1e6 * float(np.median(calls)))
        record["timing"]["solve_us"].append(1e6 * float(np.median(solves)))
    return record


def _median(values) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def summarize(records: list[dict], config: Config) -> dict:
    # the smallest error any method reached on a case: the reference for "excess error"
    best: dict[tuple, float] = {}
    for rec in records:
        for case in rec["cases"]:
            if "allocation_error" in case:
                key = (rec["set"], case["index"])
                best[key] = min(best.get(key, np.inf), case["allocation_error"])
    rows, skipped, failures, sources = [], [], [], {}
    for rec in records:
        sources[rec["set"]] = rec["source"]
        if rec["skipped"]:
            skipped.append(f"- `{rec['method']}` ({rec['set']}): {rec['skipped']}")
            continue
        if rec.get("truncated"):
            skipped.append(f"- `{rec['method']}` ({rec['set']}): {rec['truncated']}")
        ok = [c for c in rec["cases"] if "allocation_error" in c]
        failures += [f"- `{rec['method']}` ({rec['set']}, case {c['index']}): {c['error']}"
                     for c in rec["cases"] if "error" in c]
        excess = [c["allocation_error"] - best[(rec["set"], c["index"])] for c in ok]
        rows.append({
            "set": rec["set"], "method": rec["method"],
            "median call [us]": round(_median(rec["timing"]["call_us"]), 1),
            "median solve [us]": round(_median(rec["timing"]["solve_us"]), 1),
            "mean iterations": round(float(np.mean([c["iterations"] for c in ok])), 2) if ok else float("nan"),
            "median error (attainable)": _median([c["allocation_error"] for c in ok if c["attainable"]]),
            "median error (unattainable)": _median([c["allocation_error"] for c in ok if not c["attainable"]]),
            "max excess error over best": float(max(excess)) if excess else float("nan"),
            "max box violation": float(max([c["box_violation"] for c in ok], default=float("nan"))),
            "solved / inexact / infeasible / max_iter / failed": "/".join(str(n) for n in (
                *(sum(c["status"] == status for c in ok) for status in _COUNTED), len(rec["cases"]) - len(ok))),
        })
    fig, ax = plt.subplots(figsize=(8, 4))
    labels = sorted({r["method"] for r in rows}, key=list(ALLOCATORS).index)
    width = 0.8 / max(1, len(config.sets))
    plotted = []
    for j, set_name in enumerate(config.sets):
        values = {r["method"]: r["median call [us]"] for r in rows if r["set"] == set_name}
        xs = [i + j * width for i, name in enumerate(labels) if name in values]
        ys = [values[name] for name in labels if name in values]
        ax.bar(xs, ys, width, label=set_name)
        plotted += [{"set": set_name, "method": name, "median call [us]": values[name]}
                    for name in labels if name in values]
    ax.set_xticks([i + 0.4 - width / 2 for i in range(len(labels))], labels)
    ax.set_yscale("log")
    ax.set_ylabel("median wall time per call (perf_counter) [us]")
    ax.legend()
    fig.tight_layout()
    notes = [f"B of set `{name}`: {src}." for name, src in sources.items()]
    tables = {"allocation methods: time and allocation error": rows}
    thesis_rows = _thesis_iterations(records)
    if thesis_rows:
        tables["iterations on (6.64): ours vs Tables 6.1-6.3"] = thesis_rows
    notes.append(f"{config.cases} attainable and {config.cases} unattainable v per random/hover set (example_664: "
                 f"its three cases), {config.repeats} timed calls per case (perf_counter around "
                 "`solvers.allocate`, median); default options of each method (FXP: 100 iterations, the "
                 "thesis ran 200).")
    if skipped:
        notes.append("Skipped (not importable here) or stopped by the time budget:\n" + "\n".join(skipped))
    if failures:
        notes.append("Calls that raised:\n" + "\n".join(failures))
    return {"tables": tables, "figures": {"allocation_time": (fig, plotted)}, "notes": notes}


def _thesis_iterations(records: list[dict]) -> list[dict]:
    """Our iteration counts on the three (6.64) cases beside the thesis' (default options here;
    the thesis ran FXP with 200 iterations)."""
    rows = []
    for rec in records:
        if rec["set"] != "example_664" or rec["skipped"] or rec["method"] not in THESIS_ITERATIONS:
            continue
        ours = {c["index"]: c.get("iterations") for c in rec["cases"]}
        for index, table in enumerate(("6.1 v_fea", "6.2 v_inf", "6.3 v_inf, Wv = diag(100, 3, 52)")):
            rows.append({"method": rec["method"], "table": table, "ours": ours.get(index),
                         "thesis": THESIS_ITERATIONS[rec["method"]][index]})
    return rows


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
