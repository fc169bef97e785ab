"""Benchmark of the workbench: EPA (its accurate defaults) vs every available QP solver, side by side on
problems drawn by the generators of the thesis' Tables 6.4-6.7 (the tables themselves are the study
qp-solvers').

What is timed is what a user pays: for a new problem the whole ``solve_qp`` call (conversion, setup
and solve; without the interface's presolve, as each solver is), for a closed-loop sequence
``QPSolver.update`` + ``solve``. Solvers are measured
interleaved in one process on the same problems, the way qp-solvers times (:mod:`studies.timing`):
``repeats`` rounds over the task's problems, every solver on a problem before the next problem, so no
solver meets the same data twice in a row (EPA would reuse the factorisation of an unchanged H).
Feasible cells solve the equality form (6.2) with every solver, in two kinds (``placements``, see
:mod:`problems.ca_sets`): "fea", v = B u* with u* inside the box, mostly solved by the generalised
inverse alone (EPA: about 1 exterior iteration); "bnd", v near the boundary of the attainable set,
where EPA's iteration counts are the thesis' (about 5 at (10, 5) and (50, 25), Tables 6.4-6.5): the
cells that reproduce the thesis' difficulty. The closed loop runs on the "fea" cells only.
Infeasible cells are timed both ways:

* "epa": the thesis' way (6.5.1): EPA solves the allocation problem (6.2) in the equality form and
  handles the unattainable v as in 6.2.4 (default ``infeasible="auto"``: the projection (6.15), then
  the gradient projection (6.33) to the minimum of ||B u - v||^2 (Wv = I) since the random B has
  unequal singular values), while the other solvers solve the WLS form (6.1) with gamma = 1e6;
* "epa-wls": EPA on the very same (6.1) QP as the others (a box-only QP, k = 0, whose large
  gamma costs EPA about log2(gamma) extra halvings of alpha: see EPAOptions.f_offset).

"solved" is the criterion of 6.5.1 against a high-accuracy reference (Clarabel, gaps 1e-12) per case. DAQP's native API
is timed as an extra row "daqp-native" (``daqp.solve`` for a new problem, ``daqp.Model.update`` +
``solve`` for the loop), the fastest peer measured before the project.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.ca_sets import PLACEMENTS, random_cases, random_inequality_qp
from studies.timing import describe as describe_timing
from studies.timing import timed_in_turn
from workbench.errors import InvalidValueError
from workbench.qp import QP, QPSolver, available_solvers, solve_qp

NAME = "epa-benchmark"
SHIFT = 1e-5  # seconds, the shift of the shifted geometric mean
REL = 1e-4  # 6.5.1


@dataclass
class Config:
    cases: int = 10
    seed: int = 0
    sizes: list[list[int]] = field(default_factory=lambda: [[10, 5], [50, 25], [100, 50]])
    weights: list[str] = field(default_factory=lambda: ["identity", "diagonal", "dense"])
    #: where the feasible v lie (problems.ca_sets): "interior" cells "fea", "boundary" cells "bnd"
    placements: list[str] = field(default_factory=lambda: ["interior", "boundary"])
    inequality_n: int = 100  # the Table 6.7 cell (the thesis: 500); 0 to skip
    inequality_cases: int = 2
    loop_steps: int = 30
    repeats: int = 5
    solvers: list[str] = field(default_factory=list)  # empty: every available solver


def tasks(config: Config) -> Iterable[dict]:
    solvers = list(config.solvers) or available_solvers()
    common = {"seed": config.seed, "solvers": solvers, "repeats": config.repeats, "loop_steps": config.loop_steps}
    unknown = sorted(set(config.placements) - set(PLACEMENTS))
    if unknown:
        raise InvalidValueError(f"placements: unknown {unknown}; expected some of {PLACEMENTS}")
    kinds = [(True, p) for p in config.placements] + [(False, "interior")]
    for m, k in config.sizes:
        for feasible, placement in kinds:
            for wu in config.weights:
                yield {"id": f"{m}x{k}-{_CELL_KIND[feasible, placement]}-{wu}", "kind": "allocation", "m": m, "k": k,
                       "feasible": feasible, "placement": placement, "wu": wu, "count": config.cases, **common}
    if config.inequality_n:
        for w in config.weights:
            yield {"id": f"ineq{config.inequality_n}-{w}", "kind": "inequality", "m": config.inequality_n, "k": 0,
                   "feasible": True, "wu": w, "count": config.inequality_cases, **common}


_CELL_KIND = {(True, "interior"): "fea", (True, "boundary"): "bnd", (False, "interior"): "inf"}


def _daqp_native(qp):
    import daqp

    def run():
        n = qp.n
        A = np.vstack([qp.A_eq, qp.A_in])
        upper = np.concatenate([qp.ub, qp.b_eq, qp.b_in])
        lower = np.concatenate([qp.lb, qp.b_eq, np.full(qp.n_in, -1e30)])
        sense = np.zeros(n + A.shape[0], dtype=np.int32)
        sense[n:n + qp.n_eq] = 5
        x, _, flag, _ = daqp.solve(qp.H, qp.g, A, np.minimum(upper, 1e30), np.maximum(lower, -1e30), sense)
        return x, flag

    return run


def _problems(spec):
    if spec["kind"] == "inequality":
        for i in range(spec["count"]):
            qp = random_inequality_qp(np.random.default_rng((spec["seed"], spec["m"], i)), n=spec["m"],
                                      n_in=spec["m"], w=spec["wu"])
            yield None, None, qp, qp
        return
    for case in random_cases(spec["seed"], spec["m"], spec["k"], spec["count"], feasible=spec["feasible"],
                             wu=spec["wu"], placement=spec["placement"]):
        eq = case.problem.to_qp(case.v, form="equality")
        yield case.problem, case.v, eq, (eq if spec["feasible"] else case.problem.to_qp(case.v, form="wls"))


def _quality(spec, prob, v, qp, x):
    """(objective used by 6.5.1, violation) of a result."""
    if x is None:
        return np.inf, np.inf
    if spec["feasible"]:
        return qp.objective(x), qp.primal_residual(x)
    return prob.virtual_error(x, v), prob.box_violation(x)


def _reference_value(spec, prob, v, qp) -> float:
    """The 6.5.1 objective of a high-accuracy solution through ``workbench.qp`` (Clarabel at the
    adapter's defaults, gaps 1e-12): the cost of (6.2) (or of the Table 6.7 QP) for a feasible v, the
    smallest d(u, v) (6.3) over the box for an unattainable one; inf if Clarabel fails."""
    if spec["feasible"]:
        sol = solve_qp(qp, "clarabel")
        return qp.objective(sol.x) if sol.status == "solved" else np.inf
    weighted_b = prob.Wv @ prob.B
    distance = QP(2.0 * weighted_b.T @ weighted_b, -2.0 * weighted_b.T @ (prob.Wv @ v), lb=prob.umin, ub=prob.umax)
    sol = solve_qp(distance, "clarabel")
    return prob.virtual_error(np.clip(sol.x, prob.umin, prob.umax), v) if sol.status == "solved" else np.inf


def _entrant_call(name: str, qp):
    """A call returning (x, iterations, gp iterations) of one entrant on ``qp``."""
    if name == "daqp-native":
        solve = _daqp_native(qp)
        return lambda: (solve()[0], -1, 0)

    def call():
        sol = solve_qp(qp, solver="epa" if name == "epa-wls" else name, presolve=False)  # each solver as it is
        return sol.x, sol.iterations, int(sol.info.get("gp_iterations", 0))

    return call


def _guarded(call):
    """``call`` that returns its exception instead of raising it: a solver failing on a problem is a
    result, not a crash."""
    def run():
        try:
            return call()
        except Exception as exc:  # noqa: BLE001
            return exc
    return run


def run_task(spec: dict) -> dict:
    names = list(spec["solvers"]) + ["daqp-native"]
    if not spec["feasible"] and "epa" in names:
        names.append("epa-wls")
    rows = {name: {"time": [], "loop_time": [], "iterations": [], "gp_iterations": [], "value": [], "violation": []}
            for name in names}
    problems = list(_problems(spec))
    references = [_reference_value(spec, prob, v, eq_qp) for prob, v, eq_qp, _ in problems]
    calls = [_guarded(_entrant_call(name, eq_qp if name == "epa" else peer_qp))
             for _, _, eq_qp, peer_qp in problems for name in names]
    for call in calls[:len(names)]:  # warm-up, untimed: imports and first-call costs
        call()
    outcomes, times = timed_in_turn(calls, spec["repeats"])
    for p, (prob, v, eq_qp, _) in enumerate(problems):
        for e, name in enumerate(names):
            out, t, row = outcomes[p * len(names) + e], times[p * len(names) + e], rows[name]
            if isinstance(out, Exception):
                out, t = (None, -1, 0), np.nan
                row.setdefault("errors", []).append(f"{type(outcomes[p * len(names) + e]).__name__}: "
                                                    f"{outcomes[p * len(names) + e]}"[:200])
            x, its, gp = out
            value, violation = _quality(spec, prob, v, eq_qp, x)  # feasible: eq_qp is peer_qp
            row["time"].append(t)
            row["iterations"].append(its)
            row["gp_iterations"].append(gp)
            row["value"].append(float(value))
            row["violation"].append(float(violation))
        if prob is not None and spec["feasible"] and spec["placement"] == "interior":
            _loop(spec, prob, v, rows)  # (a boundary v would leave the AMS as the loop scales it up)
    return {"id": spec["id"], "spec": spec, "timing": {n: {"time": r["time"], "loop_time": r["loop_time"]}
                                                        for n, r in rows.items()},
            "results": {n: {k: r[k] for k in ("iterations", "gp_iterations", "value", "violation")}
                        | {"errors": r.get("errors", [])}
                        for n, r in rows.items()},
            "reference": references}


def _daqp_native_loop(prob, v, steps):
    """DAQP's own persistent API: Model.setup once, then update(bupper, blower) + solve per step."""
    import daqp

    qp = prob.to_qp(v, form="equality")
    n = qp.n
    sense = np.zeros(n + qp.n_eq, dtype=np.int32)
    sense[n:] = 5
    model = daqp.Model()
    model.setup(qp.H, qp.g, qp.A_eq, np.concatenate([qp.ub, qp.b_eq]), np.concatenate([qp.lb, qp.b_eq]), sense)
    model.solve()
    times = []
    for step in range(steps):
        b = v * (1.0 + 0.05 * np.sin(0.2 * step))
        start = time.perf_counter()
        model.update(bupper=np.concatenate([qp.ub, b]), blower=np.concatenate([qp.lb, b]))
        model.solve()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def _loop(spec, prob, v, rows):
    """Closed-loop sequence: v(t) = v (1 + 0.05 sin(0.2 t)); median QPSolver update + solve per step."""
    try:
        rows["daqp-native"]["loop_time"].append(_daqp_native_loop(prob, v, spec["loop_steps"]))
    except Exception:  # noqa: BLE001 - daqp missing or its API changed: no native loop row
        rows["daqp-native"]["loop_time"].append(np.nan)
    for name in spec["solvers"]:
        try:
            session = QPSolver(name, prob.to_qp(v, form="equality"))
            session.solve()
            times = []
            for step in range(spec["loop_steps"]):
                b = v * (1.0 + 0.05 * np.sin(0.2 * step))
                start = time.perf_counter()
                session.update(b_eq=b)
                session.solve()
                times.append(time.perf_counter() - start)
            rows[name]["loop_time"].append(float(np.median(times)))
        except Exception:  # noqa: BLE001 - a solver without a working session simply has no loop row
            rows[name]["loop_time"].append(np.nan)


def _sgm(times) -> float:
    t = np.asarray(times, dtype=float)
    t = t[np.isfinite(t)]
    return float(np.exp(np.mean(np.log(t + SHIFT))) - SHIFT) if t.size else np.nan


def summarize(records: list[dict], config: Config) -> dict:
    rows = []
    for rec in records:
        res, tim = rec["results"], rec["timing"]
        values = np.array([res[n]["value"] for n in res])  # solvers x cases
        violations = np.array([res[n]["violation"] for n in res])
        ok_violation = violations <= REL
        # 6.5.1 against the high-accuracy reference, per solver (as tests/test_epa.py judges): the best
        # of the cell's results would let one loose solver (OSQP, violating by up to 1e-4) set a "best"
        # that the exact ones miss. Records stored before the reference existed: the best of the cell.
        reference = np.asarray(rec.get("reference", np.where(ok_violation, values, np.inf).min(axis=0)))
        for i, name in enumerate(res):
            best = np.minimum(reference, values[i])
            solved = int(np.sum(ok_violation[i] & (values[i] <= best + REL * np.maximum(np.abs(best), 1.0))))
            t = np.asarray(tim[name]["time"], dtype=float)
            loop = np.asarray(tim[name]["loop_time"], dtype=float)
            its = [x for x in res[name]["iterations"] if x >= 0]
            rows.append({"cell": rec["id"], "solver": name, "median_us": float(np.nanmedian(t) * 1e6) if
                         np.isfinite(t).any() else np.nan, "sgm_us": _sgm(t) * 1e6, "solved": solved,
                         "cases": len(t), "mean_iterations": float(np.mean(its)) if its else np.nan,
                         "mean_gp_iterations": float(np.mean(res[name]["gp_iterations"])) if res[name]["gp_iterations"]
                         else np.nan,
                         "loop_median_us": float(np.nanmedian(loop) * 1e6) if np.isfinite(loop).any() else np.nan})
    winners = {}
    for row in rows:
        if row["solved"] == row["cases"] and np.isfinite(row["median_us"]):
            if row["cell"] not in winners or row["median_us"] < winners[row["cell"]][1]:
                winners[row["cell"]] = (row["solver"], row["median_us"])
    versus = _epa_versus_best_peer(rows)
    won = sum(row["epa_fastest"] == "yes" for row in versus)
    notes = [f"EPA is the fastest solver that solved every case on {won} of {len(versus)} cells "
             "(table 'EPA against the best peer'; ratio = EPA / best peer, below 1 EPA is faster).",
             "Fastest solver that solved every case, per cell: "
             + ", ".join(f"{c}: {s} ({t:.1f} us)" for c, (s, t) in winners.items())]
    notes.append("mean_iterations of EPA: exterior + gradient-projection iterations (the latter also as "
                 "mean_gp_iterations). Times per new problem: median over the cell's cases of each case's time; "
                 + describe_timing(config.repeats) + f" sgm = shifted geometric mean, shift {SHIFT * 1e6:g} us. "
                 "Closed loop: median of the `QPSolver.update` + `solve` times over `loop_steps` steps.")
    notes.append("This is a benchmark of the workbench (EPA at its accurate defaults), on the problem "
                 "generators of the thesis' Tables 6.4-6.7; the thesis' tables themselves, with its protocol "
                 "and allocation methods, are reproduced by the study qp-solvers, which times the same way.")
    return {"tables": {"solve_qp wall time per cell": rows, "EPA against the best peer": versus},
            "figures": {}, "notes": notes}


def _epa_versus_best_peer(rows: list[dict]) -> list[dict]:
    """Per cell: EPA's median and the fastest other solver's among those that solved every case of it (for a
    new problem and, where the cell has one, per closed-loop step), and their ratios. "epa-wls" is EPA
    too and no peer."""
    out = []
    for cell in dict.fromkeys(row["cell"] for row in rows):
        mine = [row for row in rows if row["cell"] == cell]
        epa = next((row for row in mine if row["solver"] == "epa"), None)
        if epa is None:
            continue
        peers = [row for row in mine if row["solver"] not in ("epa", "epa-wls") and row["solved"] == row["cases"]]
        best = min((row for row in peers if np.isfinite(row["median_us"])), key=lambda row: row["median_us"],
                   default=None)
        loops = [row for row in peers if np.isfinite(row["loop_median_us"])]
        best_loop = min(loops, key=lambda row: row["loop_median_us"], default=None)
        ratio = epa["median_us"] / best["median_us"] if best else np.nan
        loop_ratio = epa["loop_median_us"] / best_loop["loop_median_us"] if best_loop else np.nan
        epa_ok = epa["solved"] == epa["cases"]
        out.append({"cell": cell, "epa_us": epa["median_us"], "epa_solved": f"{epa['solved']}/{epa['cases']}",
                    "best_peer": best["solver"] if best else "-", "peer_us": best["median_us"] if best else np.nan,
                    "ratio": ratio, "epa_fastest": "yes" if epa_ok and not ratio >= 1.0 else "no",
                    "epa_loop_us": epa["loop_median_us"], "best_loop_peer": best_loop["solver"] if best_loop else "-",
                    "peer_loop_us": best_loop["loop_median_us"] if best_loop else np.nan, "loop_ratio": loop_ratio})
    return out


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
