"""QP solver comparison on random allocation problems: the randomized protocol of thesis section 6.5.

Reproduces the layout of Tables 6.4-6.6 (sizes (m, k) = (10, 5), (50, 25), (100, 50)), the Table 6.7
cell (m = 500, k = 0, 500 general inequalities (6.65), c_u != 0; off by default) and Fig. 6.6 (time
against m at fixed nullspace dimension m - k = 25) for every solver of ``workbench.qp`` that is
available here (a solver registered later, EPA included, takes part without changes).

Cells, per size: v feasible, solved in the equality form (6.2) (``to_qp(v, "equality")``); v
infeasible with Wv = I and with a random dense Wv, solved in the weighted least-squares form (6.1)
(``to_qp(v, "wls")``, gamma = ``gamma``); each with Wu identity, diagonal and dense; up = 0 except for
the sizes in ``random_up`` (random, as in Table 6.6). The random problems are those of
:mod:`problems.ca_sets` (its docstring gives the generator); case i of a cell depends only on
(seed, cell, i).

EPA on the infeasible cells (``epa_form``): "same" (default) gives EPA the peers' (6.1) QP through
``solve_qp``, like for like. "thesis" solves the allocation problem (6.2) with
``solvers.allocate(prob, v, method="epa")`` (timed around that call, so including the allocation API's
own checks and result metrics, about 40 us at (10, 5)) and lets its infeasibility handling find u
(the projection (6.15), then the gradient projection (6.33) when needed), as the thesis compared EPA
with the solvers of Tables 6.4-6.6, which solved (6.1).
Both are judged by the same criterion on the same problem.

Correctness (section 6.5.1), against the best solution found among the solvers for the same case,
with ``tolerance`` = 1e-4 for "0.01 %". Our scaling of "0.01 %" (the thesis does not give one):

* box violation (6.2c): ``max_i max(umin_i - u_i, u_i - umax_i, 0) / (umax_i - umin_i)``;
* equality violation (6.2b): ``max |B u - v| / max(1, max |v|)``;
* general inequalities (6.65): ``max_j (A u - b)_j / max(1, |b_j|)``;
* feasible v: the violations at most ``tolerance`` and the cost (6.2a) ``||Wu (u - up)||^2``
  (with its constant, so it is >= 0) at most ``best * (1 + tolerance)``, best = the least cost among
  the solutions that meet the violation bound;
* infeasible v: the box violation at most ``tolerance`` and the virtual-control error (6.3)
  ``||Wv (B u - v)||^2`` at most ``best * (1 + tolerance)``;
* Table 6.7: the violations at most ``tolerance`` and ``1/2 u'Hu + g'u <= best + tolerance |best|``
  (each merit bound has an absolute slack of 1e-12 for rounding when the best merit is 0).

The solver's status is recorded but not used: like the thesis, a result counts by the criterion.

Timing, per solver and case (all under ``record["timing"]``): ``wall``, ``time.perf_counter()``
around the whole ``solve_qp`` call (the QP is built before), and the solver-reported ``solve`` and
``setup`` times. Each task first solves its first case once with every solver, untimed, so that
imports and first-call costs stay out of the numbers. The tables report the median wall time and the
mean iterations over the correctly solved cases, the solved count, each solver's ratio of median
time to the fastest solver's in the cell, and the shifted geometric mean
``exp(mean(log(t + s))) - s`` (shift ``sgm_shift`` seconds) of the wall times of the correctly
solved cases of a size (shown beside the solved count).

The report opens with a verdict per cell: the fastest (median wall time) of the solvers that solved
every case of the cell, and its ratio to the next such solver. Its notes name the registered solvers
that did not take part and why (not installed, ``SLOW_SOLVERS``, not configured), and explain every
solver's misses per problem form from the records: how many, in which cells, and whether the answer
violated the constraints, missed the best merit (by how much) or was not returned.
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from problems.ca_sets import WEIGHT_KINDS, random_allocation_problem, random_inequality_qp
from solvers import allocate
from studies.timing import describe as describe_timing
from studies.timing import timed_in_turn
from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError, WorkbenchError
from workbench.qp import QP, Solution, available_solvers, registered_solvers, solve_qp, solver_info

NAME = "qp-solvers"

#: Solvers left out by default: cvxpy costs >= 1 ms per solve (modelling layer), see SOLVER-NOTES.
SLOW_SOLVERS = ("cvxpy",)
#: The groups of rows of Tables 6.4-6.6: (label, v feasible, Wv kind).
GROUPS = (("feasible", True, "identity"), ("infeasible-wv_identity", False, "identity"),
          ("infeasible-wv_dense", False, "dense"))
NULLSPACE_DIMENSION = 25
#: proxsuite with an absolute tolerance alone does not converge on (6.1) with gamma = 1e6, whose
#: gradients are ~1e6: with the adapter's eps_abs = 1e-7, max_iter = 10000 it stops at max_iter after
#: ~0.4 s per case at (100, 50), Wu and Wv dense (with the earlier 1e-9 / 100000: 5-8 s). A relative
#: tolerance lets it stop at ~22 iterations with the same answer (merit within 1e-12 of PIQP's).
PROXQP_OPTIONS = {"eps_rel": 1e-9}
EPA_FORMS = ("thesis", "same")
#: The allocation methods of the thesis' rows of Tables 6.4-6.6 (WLA, FXP, IPA), ours by name.
ALLOCATION_METHODS = ("wls", "fxp", "ip")
THESIS_NAMES = {"wls": "WLA", "fxp": "FXP", "ip": "IPA"}


@dataclass
class Config:
    sizes: list[tuple[int, int]] = field(default_factory=lambda: [(10, 5), (50, 25), (100, 50)],
                                         metadata={"help": "(m, k) cells: actuators m > virtual controls k >= 1"})
    cases: int | list[int] = field(default=10, metadata={"help": "problems per cell: one number or one per size",
                                                         "min": 1})
    cases_per_task: int = field(default=50, metadata={"help": "problems per task (parallel granularity)", "min": 1})
    solvers: list[str] = field(default_factory=list, metadata={
        "help": "QP solvers to compare; empty = every available one except cvxpy (slow: >= 1 ms per solve)"})
    solver_options: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"proxqp": dict(PROXQP_OPTIONS), "epa": {"preset": "thesis"}},
        metadata={"help": "keyword options per solver, passed to solve_qp (checked by the backend)"})
    wu: list[str] = field(default_factory=lambda: list(WEIGHT_KINDS),
                          metadata={"help": "control weightings Wu of the cells", "choices": WEIGHT_KINDS})
    random_up: list[tuple[int, int]] = field(default_factory=lambda: [(100, 50)],
                                             metadata={"help": "sizes whose cells draw a random preferred up"})
    gamma: float = field(default=1e6, metadata={"help": "weight of the virtual-control error in (6.1)"})
    inequality_cases: int = field(default=0, metadata={
        "help": "Table 6.7 cell: problems per Wu kind (0 = off)", "min": 0})
    inequality_m: int = field(default=500, metadata={"help": "Table 6.7 cell: variables", "min": 1})
    inequality_rows: int = field(default=500, metadata={"help": "Table 6.7 cell: general inequality rows", "min": 0})
    nullspace_m: list[int] = field(default_factory=lambda: [30, 50, 100],
                                   metadata={"help": "Fig. 6.6: values of m (k = m - 25)", "min": 26})
    nullspace_cases: int = field(default=5, metadata={"help": "Fig. 6.6: problems per m (0 = off)", "min": 0})
    tolerance: float = field(default=1e-4, metadata={
        "help": "6.5.1 criterion: constraint violation and cost within this of the best"})
    epa_form: str = field(default="same", metadata={
        "help": "what EPA solves on infeasible cells: (6.2) with its infeasibility handling, or the peers' (6.1)",
        "choices": ("thesis", "same")})
    sgm_shift: float = field(default=1e-5, metadata={"help": "shift of the shifted geometric mean [s]"})
    methods: list[str] = field(default_factory=lambda: list(ALLOCATION_METHODS), metadata={
        "help": "allocation methods timed beside the solvers (the thesis' WLA, FXP, IPA rows), through allocate()",
        "choices": ALLOCATION_METHODS})
    method_options: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"fxp": {"max_iter": 400}},
        metadata={"help": "keyword options per allocation method, passed to allocate (the thesis: FXP at 300-400 "
                          "iterations)"})
    presolve: bool = field(default=False, metadata={
        "help": "run the QP interface's presolve before every solver (off: each solver as it is, as the thesis "
                "timed them; the random problems have nothing to reduce)"})
    repeats: int = field(default=1, metadata={
        "help": "timing rounds per case (median; the calls of a task run in turn, see studies.timing)", "min": 1})
    seed: int = field(default=0, metadata={"help": "seed of the random problem sets"})


def validate(config: Config) -> None:
    """Everything the field metadata cannot say, checked before any task runs: positive numbers,
    (m, k) pairs, one ``cases`` per size, solver names, and every solver's options tried on a tiny QP
    (so an unknown or bad option is refused here, not as "0 solved" in the report)."""
    for key in ("gamma", "tolerance", "sgm_shift"):
        if not getattr(config, key) > 0:
            raise InvalidValueError(f"config key {key!r}: expected a positive number, got {getattr(config, key)!r}")
    for key in ("sizes", "random_up"):
        bad = [list(pair) for pair in getattr(config, key) if not 1 <= pair[1] < pair[0]]
        if bad:
            raise InvalidValueError(f"config key {key!r}: expected (m, k) with m > k >= 1, got {bad}")
    if isinstance(config.cases, list) and len(config.cases) != len(config.sizes):
        raise InvalidValueError(f"config key 'cases': {len(config.cases)} numbers for {len(config.sizes)} sizes")
    chosen = _solvers(config)
    unknown = sorted(set(config.solver_options) - set(registered_solvers()))
    if unknown:
        raise InvalidValueError(f"config key 'solver_options': unknown solvers {unknown}; "
                                f"known: {', '.join(registered_solvers())}")
    for name in chosen:
        if config.solver_options.get(name):
            _try_options(name, config.solver_options[name])
    unknown = sorted(set(config.method_options) - set(ALLOCATION_METHODS))
    if unknown:
        raise InvalidValueError(f"config key 'method_options': unknown methods {unknown}; "
                                f"known: {', '.join(ALLOCATION_METHODS)}")
    for name, options in config.method_options.items():
        _try_method_options(name, options)


def _try_options(solver: str, options: dict) -> None:
    """Solve a 2-variable QP with ``options``: the backend itself rejects what it does not accept."""
    qp = QP(np.eye(2), -np.ones(2), A_eq=np.ones((1, 2)), b_eq=[1.0], lb=-np.ones(2), ub=np.ones(2))
    try:
        solve_qp(qp, solver=solver, **options)
    except (WorkbenchError, TypeError, ValueError) as exc:
        raise InvalidValueError(f"config key 'solver_options': {solver} refuses {options}: "
                                f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def _try_method_options(method: str, options: dict) -> None:
    """Allocate on a 2 x 3 problem with ``options``: the method itself rejects what it does not accept."""
    prob = AllocationProblem(np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]), -np.ones(3), np.ones(3))
    try:
        allocate(prob, np.array([0.5, 0.5]), method=method, **options)
    except (WorkbenchError, TypeError, ValueError) as exc:
        raise InvalidValueError(f"config key 'method_options': {method} refuses {options}: "
                                f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


# ---------------------------------------------------------------------------------------------
# Tasks
# ---------------------------------------------------------------------------------------------


def _solvers(config: Config) -> list[str]:
    available = available_solvers()
    if not config.solvers:
        chosen = [s for s in available if s not in SLOW_SOLVERS]
        if not chosen:
            raise InvalidValueError("solvers: no QP solver is available here (see `workbench solvers`)")
        return chosen
    missing = [s for s in config.solvers if s not in available]
    if missing:
        raise InvalidValueError(f"solvers: {missing} not available here; available: {', '.join(available) or 'none'}")
    return list(config.solvers)


def _cases_per_size(config: Config) -> list[int]:
    if isinstance(config.cases, int):
        return [config.cases] * len(config.sizes)
    if len(config.cases) != len(config.sizes):
        raise InvalidValueError(f"cases: expected one number or {len(config.sizes)} (one per size), got {config.cases}")
    return list(config.cases)


def _chunks(count: int, per_task: int):
    for first in range(0, count, per_task):
        yield first, min(per_task, count - first)


def _allocation_cells(config: Config):
    """(figure or table, m, k, feasible, wu, wv, up, form, count) of every allocation cell."""
    for (m, k), count in zip(config.sizes, _cases_per_size(config)):
        up = "random" if [m, k] in [list(s) for s in config.random_up] else "zero"
        for group, feasible, wv in GROUPS:
            for wu in config.wu:
                yield "table", group, m, k, feasible, wu, wv, up, count
    if config.nullspace_cases:
        for m in config.nullspace_m:
            yield "fig6.6", "feasible", m, m - NULLSPACE_DIMENSION, True, "identity", "identity", "random", \
                config.nullspace_cases


def tasks(config: Config):
    if config.cases_per_task < 1:
        raise InvalidValueError(f"cases_per_task: expected >= 1, got {config.cases_per_task}")
    if config.epa_form not in EPA_FORMS:
        raise InvalidValueError(f"epa_form: expected one of {EPA_FORMS}, got {config.epa_form!r}")
    common = {"seed": config.seed, "solvers": _solvers(config),
              "options": {**config.solver_options, **config.method_options},
              "tolerance": config.tolerance, "repeats": config.repeats, "presolve": config.presolve}
    for part, group, m, k, feasible, wu, wv, up, count in _allocation_cells(config):
        if not 0 < k < m:
            raise InvalidValueError(f"sizes / nullspace_m: expected 0 < k < m, got m = {m}, k = {k}")
        cell = {"kind": "allocation", "part": part, "group": group, "m": m, "k": k, "feasible": feasible,
                "wu": wu, "wv": wv, "up": up, "gamma": config.gamma, "epa_form": config.epa_form,
                "methods": list(config.methods) if part == "table" else []}
        for first, n in _chunks(count, config.cases_per_task):
            yield {"id": f"{part}/{group}/m{m}-k{k}/wu_{wu}-up_{up}/{first:05d}", **cell, **common,
                   "first": first, "count": n}
    for wu in config.wu if config.inequality_cases else ():
        cell = {"kind": "inequality", "part": "table6.7", "group": "inequality", "m": config.inequality_m, "k": 0,
                "rows": config.inequality_rows, "wu": wu}
        for first, n in _chunks(config.inequality_cases, config.cases_per_task):
            yield {"id": f"table6.7/m{config.inequality_m}-i{config.inequality_rows}/wu_{wu}/{first:05d}", **cell,
                   **common, "first": first, "count": n}


# ---------------------------------------------------------------------------------------------
# Cases and the correctness criterion of 6.5.1
# ---------------------------------------------------------------------------------------------


def allocation_case(spec: dict, index: int):
    """Case ``index`` of an allocation cell: (problem, v). Seeded as :func:`problems.ca_sets.random_cases`
    does (same rng per (seed, cell, index), so any case can be built alone); a test checks the match."""
    cell = (spec["m"], spec["k"], int(spec["feasible"]), WEIGHT_KINDS.index(spec["wu"]),
            WEIGHT_KINDS.index(spec["wv"]), ("zero", "random").index(spec["up"]))
    rng = np.random.default_rng((spec["seed"], *cell, index))
    return random_allocation_problem(rng, spec["m"], spec["k"], feasible=spec["feasible"], wu=spec["wu"],
                                     wv=spec["wv"], up=spec["up"], gamma=spec["gamma"])


def inequality_case(spec: dict, index: int):
    """Case ``index`` of the Table 6.7 cell (a QP from :func:`problems.ca_sets.random_inequality_qp`)."""
    rng = np.random.default_rng((spec["seed"], 607, spec["m"], spec["rows"], WEIGHT_KINDS.index(spec["wu"]), index))
    return random_inequality_qp(rng, spec["m"], spec["rows"], spec["wu"])


def _box_violation(x, lb, ub) -> float:
    return float((np.maximum(np.maximum(lb - x, x - ub), 0.0) / (ub - lb)).max())


def allocation_measures(prob, v, x, *, feasible: bool) -> tuple[float, float]:
    """(violation, merit) of a solution x: merit = cost (6.2a) if v is feasible, else d(u, v) (6.3)."""
    violation = _box_violation(x, prob.umin, prob.umax)
    if feasible:
        violation = max(violation, float(np.abs(prob.B @ x - v).max()) / max(1.0, float(np.abs(v).max())))
        r = prob.Wu @ (x - prob.up)
        return violation, float(r @ r)
    return violation, prob.virtual_error(x, v)


def inequality_measures(qp, x) -> tuple[float, float]:
    """(violation, objective) of a solution of a Table 6.7 QP."""
    rows = float(((qp.A_in @ x - qp.b_in) / np.maximum(1.0, np.abs(qp.b_in))).max(initial=0.0))
    return max(rows, _box_violation(x, qp.lb, qp.ub)), qp.objective(x)


def judge(measures: dict[str, tuple[float, float] | None], tolerance: float) -> dict[str, bool]:
    """Correct by 6.5.1: violation <= tolerance and merit within ``tolerance`` (relative) of the best
    merit among the solutions that meet the violation bound (plus 1e-12 absolute, for a best merit of 0)."""
    admissible = [merit for m in measures.values() if m is not None for violation, merit in [m]
                  if violation <= tolerance and math.isfinite(merit)]
    if not admissible:
        return {name: False for name in measures}
    best = min(admissible)
    bound = best + tolerance * abs(best) + 1e-12  # the absolute 1e-12: rounding when the best merit is 0
    return {name: m is not None and m[0] <= tolerance and m[1] <= bound for name, m in measures.items()}


def _solve(qp, solver: str, options: dict, epa_solve=None, prob=None, v=None, presolve: bool = False):
    """(solution or None, error message or None) of one entrant: a QP solver on ``qp`` (``epa_solve``
    replaces EPA's ``solve_qp`` call, see ``epa_form``; ``presolve`` is the interface's, see the config)
    or an allocation method on (prob, v)."""
    try:
        if solver in ALLOCATION_METHODS:
            res = allocate(prob, v, method=solver, **options)
            return Solution(res.u, res.status, res.iterations, res.solve_time, 0.0, solver), None
        if solver == "epa" and epa_solve is not None:
            return epa_solve(**options), None
        return solve_qp(qp, solver=solver, presolve=presolve, **options), None
    except Exception as exc:  # a solver that crashes on one case is recorded, not fatal to the study
        return None, f"{type(exc).__name__}: {exc}"


#: Violations below this are recorded as 0: some solvers (proxsuite) differ from run to run at the
#: 1e-13 level (memory alignment changes their summation order), far below any tolerance.
VIOLATION_FLOOR = 1e-10


def _round(value: float, digits: int = 6) -> float | None:
    """``digits`` significant digits, so that records stay equal across executors and runs despite
    last-bit differences; None for NaN (NaN != NaN would make equal records look different)."""
    if math.isnan(value):
        return None
    return float(f"{value:.{digits}g}") if math.isfinite(value) else value


def _case(spec: dict, index: int):
    """(call of an entrant on case ``index``: name, options -> (solution, error); function x -> (violation,
    merit)) of the task's cell."""
    if spec["kind"] == "allocation":
        prob, v = allocation_case(spec, index)
        qp = prob.to_qp(v, "equality" if spec["feasible"] else "wls")
        thesis_way = not spec["feasible"] and spec.get("epa_form", "same") == "thesis"
        epa_solve = functools.partial(_epa_allocation, prob, v) if thesis_way else None
        solve = functools.partial(_solve, qp, epa_solve=epa_solve, prob=prob, v=v, presolve=spec.get("presolve", False))
        return solve, functools.partial(allocation_measures, prob, v, feasible=spec["feasible"])
    qp = inequality_case(spec, index)
    solve = functools.partial(_solve, qp, presolve=spec.get("presolve", False))
    return solve, functools.partial(inequality_measures, qp)


def _epa_allocation(prob, v, **options) -> Solution:
    """EPA the thesis' way on an infeasible cell: the allocation problem (6.2) through
    ``solvers.allocate`` (which knows Wv: ``solve_qp`` on the (6.2) QP would minimise ||B u - v||),
    with its infeasibility handling; the AllocationResult as a Solution."""
    res = allocate(prob, v, method="epa", **options)
    return Solution(res.u, res.status, res.iterations, res.solve_time, 0.0, "epa", info=res.info)


def run_task(spec: dict) -> dict:
    entrants, options = spec["solvers"] + spec.get("methods", []), spec["options"]
    record: dict[str, Any] = {k: spec[k] for k in ("kind", "part", "group", "m", "k", "wu", "first", "count")}
    record.update({"wv": spec.get("wv", "identity"), "up": spec.get("up", "random"), "feasible": spec.get("feasible")})
    per = {key: {s: [] for s in entrants}
           for key in ("status", "iterations", "gp_iterations", "correct", "violation", "merit")}
    timing = {key: {s: [] for s in entrants} for key in ("wall", "solve", "setup")}
    errors: dict[str, str] = {}
    cases = [_case(spec, index) for index in range(spec["first"], spec["first"] + spec["count"])]
    for name in entrants:  # warm-up, untimed: imports and first-call costs
        cases[0][0](name, options.get(name, {}))
    calls = [functools.partial(solve, name, options.get(name, {})) for solve, _ in cases for name in entrants]
    outcomes, walls = timed_in_turn(calls, spec.get("repeats", 1))
    for c, (_, measure) in enumerate(cases):
        measures = {}
        for e, name in enumerate(entrants):
            (solution, error), wall = outcomes[c * len(entrants) + e], walls[c * len(entrants) + e]
            timing["wall"][name].append(wall)
            timing["solve"][name].append(solution.solve_time if solution else math.nan)
            timing["setup"][name].append(solution.setup_time if solution else math.nan)
            if solution is None or solution.x is None:
                errors.setdefault(name, error or "no solution returned")
                per["status"][name].append("error" if error else str(solution.status))
                per["iterations"][name].append(-1)
                per["gp_iterations"][name].append(-1)
                measures[name] = None
                continue
            per["status"][name].append(str(solution.status))
            per["iterations"][name].append(int(solution.iterations))
            per["gp_iterations"][name].append(int(solution.info.get("gp_iterations", 0)))
            measures[name] = measure(np.asarray(solution.x, dtype=float))
        verdict = judge(measures, spec["tolerance"])
        for name in entrants:
            violation, merit = measures[name] or (math.inf, math.inf)
            per["correct"][name].append(bool(verdict[name]))
            per["violation"][name].append(0.0 if violation < VIOLATION_FLOOR else _round(violation, 3))
            per["merit"][name].append(_round(merit))
    record.update(per, solvers=entrants, errors=errors, timing=timing)
    return record


# ---------------------------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------------------------


def shifted_geometric_mean(times, shift: float) -> float:
    """exp(mean(log(t + shift))) - shift."""
    t = np.asarray(times, dtype=float)
    t = t[np.isfinite(t)]
    return float(np.exp(np.log(t + shift).mean()) - shift) if t.size else math.nan


POOLED = ("wall", "solve", "setup", "iterations", "gp_iterations", "correct", "status", "violation", "merit")


def _pool(records: list[dict]) -> dict[tuple, dict[str, dict[str, list]]]:
    """(part, group, m, k, wu) -> solver -> lists of POOLED, case i of a cell at index i for every solver."""
    cells: dict[tuple, dict[str, dict[str, list]]] = {}
    for rec in records:
        key = (rec["part"], rec["group"], rec["m"], rec["k"], rec["wu"])
        cell = cells.setdefault(key, {})
        for s in rec["solvers"]:
            data = cell.setdefault(s, {key: [] for key in POOLED})
            for key in ("wall", "solve", "setup"):
                data[key] += rec["timing"][key][s]
            for key in ("iterations", "gp_iterations", "correct", "status", "violation", "merit"):
                data[key] += rec.get(key, {}).get(s, [0] * len(rec["correct"][s]))
    return cells


def _cell_stats(data: dict[str, list]) -> dict[str, float | int | str | None]:
    """Median wall time, mean iterations (EPA's as the thesis prints them: exterior iterations with the
    gradient-projection ones in parentheses), solved count of one solver's cases in a cell."""
    ok = np.asarray(data["correct"], dtype=bool)
    wall = np.asarray(data["wall"], dtype=float)[ok]
    iters = np.asarray(data["iterations"], dtype=float)[ok]
    gp = np.asarray(data.get("gp_iterations") or [0] * ok.size, dtype=float)[ok]  # records without it: none
    iterations: float | str | None = float(iters.mean()) if ok.any() else None
    if ok.any() and gp.mean() > 0:
        iterations = f"{iters.mean() - gp.mean():.3g} ({gp.mean():.2g})"
    return {"time_ms": float(np.median(wall) * 1e3) if ok.any() else None,
            "iterations": iterations, "solved": int(ok.sum()), "cases": int(ok.size)}


def _cell_columns(cell: dict[str, dict[str, list]], solvers: list[str], prefix: str) -> dict[str, dict]:
    """Per solver: the Table 6.4 columns of one cell (time, iterations, solved, ratio to the fastest)."""
    stats = {s: _cell_stats(cell[s]) for s in solvers if s in cell}
    times = [st["time_ms"] for st in stats.values() if st["time_ms"] is not None]
    fastest = min(times) if times else None
    out = {}
    for s, st in stats.items():
        ratio = st["time_ms"] / fastest if st["time_ms"] is not None and fastest else None
        out[s] = {f"{prefix} t [ms]": st["time_ms"], f"{prefix} iter": st["iterations"],
                  f"{prefix} solved": st["solved"], f"{prefix} ratio": ratio}
    return out


def _solver_order(records: list[dict]) -> list[str]:
    order: dict[str, None] = {}
    for rec in records:
        order.update(dict.fromkeys(rec["solvers"]))
    return list(order)


def _size_tables(cells, solvers, config: Config) -> dict[str, list[dict]]:
    tables = {}
    for m, k in config.sizes:
        rows = []
        for group, _, _ in GROUPS:
            columns: dict[str, dict] = {s: {} for s in solvers}
            for wu in config.wu:
                cell = cells.get(("table", group, m, k, wu))
                if cell:
                    for s, values in _cell_columns(cell, solvers, f"Wu {wu}").items():
                        columns[s].update(values)
            rows += [{"v": group, "solver": s, **columns[s]} for s in solvers if columns[s]]
        if rows:
            counts = sorted({len(d["correct"]) for key, cell in cells.items() if key[0] == "table"
                             and key[2:4] == (m, k) for d in cell.values()})
            cases = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
            tables[f"m = {m}, k = {k}: median wall time, mean iterations, solved of {cases} cases per cell"] = rows
    return tables


def _sgm_table(cells, solvers, config: Config) -> list[dict]:
    """Per solver and size: shifted geometric mean of the wall times of its correctly solved cases
    (beside the solved count, so a solver that solves only the easy cases is seen), ratio to the best."""
    table_cells = {key: cell for key, cell in cells.items() if key[0] == "table"}
    rows = {s: {"solver": s} for s in solvers}
    for m, k in config.sizes:
        sgm, solved = {}, {}
        for s in solvers:
            data = [cell[s] for key, cell in table_cells.items() if key[2:4] == (m, k) and s in cell]
            times = [t for d in data for t, ok in zip(d["wall"], d["correct"]) if ok]
            sgm[s], solved[s] = shifted_geometric_mean(times, config.sgm_shift), len(times)
        finite = [v for v in sgm.values() if math.isfinite(v)]
        for s in solvers:
            good = math.isfinite(sgm[s])
            rows[s].update({f"({m},{k}) sgm [ms]": sgm[s] * 1e3 if good else None,
                            f"({m},{k}) ratio": sgm[s] / min(finite) if good else None,
                            f"({m},{k}) solved": solved[s]})
    return list(rows.values())


def _median_ms(times: list[float]) -> float | None:
    t = np.asarray([x for x in times if x is not None], dtype=float)
    t = t[np.isfinite(t)]
    return float(np.median(t) * 1e3) if t.size else None


def _timing_table(cells, solvers, config: Config) -> list[dict]:
    rows = []
    for m, k in config.sizes:
        for s in solvers:
            data = [cell[s] for key, cell in cells.items() if key[0] == "table" and key[2:4] == (m, k) and s in cell]
            if not data:
                continue
            wall, solve, setup = (_median_ms([t for d in data for t in d[name]]) for name in ("wall", "solve", "setup"))
            rows.append({"size": f"({m},{k})", "solver": s, "wall [ms]": wall, "solver solve_time [ms]": solve,
                         "solver setup_time [ms]": setup})
    return rows


def _inequality_table(cells, solvers, config: Config) -> list[dict]:
    columns: dict[str, dict] = {s: {} for s in solvers}
    for wu in config.wu:
        cell = cells.get(("table6.7", "inequality", config.inequality_m, 0, wu))
        if cell:
            for s, values in _cell_columns(cell, solvers, f"Wu {wu}").items():
                columns[s].update(values)
    return [{"solver": s, **columns[s]} for s in solvers if columns[s]]


def _nullspace_figure(cells, solvers, config: Config):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for m in config.nullspace_m:
        cell = cells.get(("fig6.6", "feasible", m, m - NULLSPACE_DIMENSION, "identity"), {})
        for s in solvers:
            if s in cell:
                st = _cell_stats(cell[s])
                ok = np.asarray(cell[s]["correct"], dtype=bool)
                mean = float(np.mean(np.asarray(cell[s]["wall"])[ok]) * 1e3) if ok.any() else None
                rows.append({"solver": s, "m": m, "k": m - NULLSPACE_DIMENSION, "mean_ms": mean,
                             "median_ms": st["time_ms"], "solved": st["solved"], "cases": st["cases"]})
    figure, axes = plt.subplots(figsize=(6, 4))
    for s in solvers:
        points = [(r["m"], r["mean_ms"]) for r in rows if r["solver"] == s and r["mean_ms"] is not None]
        if points:
            axes.semilogy(*zip(*points), marker="o", label=s)
    axes.set_xlabel("m (k = m - 25)")
    axes.set_ylabel("mean wall time of solved cases [ms]")
    axes.set_title("Fig. 6.6: feasible v, W = I, random up, m - k = 25")
    axes.grid(True, which="both", alpha=0.3)
    if rows:
        axes.legend(fontsize=8)
    return figure, rows


def _table_cells(config: Config):
    """((size label, v, Wu), cell key) of the cells of Tables 6.4-6.7, in table order."""
    for m, k in config.sizes:
        for group, _, _ in GROUPS:
            for wu in config.wu:
                yield (f"({m},{k})", group, wu), ("table", group, m, k, wu)
    for wu in config.wu if config.inequality_cases else ():
        yield ("Table 6.7", "inequality", wu), ("table6.7", "inequality", config.inequality_m, 0, wu)


def _verdict_table(cells, solvers) -> list[dict]:
    """Per cell: the fastest (median wall time) of the solvers that solved every case, and its
    ratio to the next such solver."""
    rows = []
    for (size, group, wu), cell in cells:
        stats = {s: _cell_stats(data) for s, data in cell.items() if s in solvers}
        complete = sorted((st["time_ms"], s) for s, st in stats.items() if st["cases"] and st["solved"] == st["cases"])
        row = {"size": size, "v": group, "Wu": wu, "fastest": None, "t [ms]": None, "next": None, "ratio": None,
               "solved every case": len(complete), "of solvers": len(stats)}
        if complete:
            row.update({"fastest": complete[0][1], "t [ms]": complete[0][0]})
        if len(complete) > 1:
            row.update({"next": complete[1][1], "ratio": complete[1][0] / complete[0][0]})
        rows.append(row)
    return rows


def _verdict_note(rows: list[dict]) -> str:
    wins: dict[str, list[float]] = {}
    for row in rows:
        if row["fastest"]:
            wins.setdefault(row["fastest"], []).append(row["ratio"] or math.nan)
    none = sum(1 for row in rows if not row["fastest"])
    parts = [f"{s} in {len(r)}" + (f" (median lead {np.nanmedian(r):.2f}x over the next)"
                                   if any(math.isfinite(x) for x in r) else "")
             for s, r in sorted(wins.items(), key=lambda item: -len(item[1]))]
    text = (f"Verdict: fastest of the solvers that solved every case of a cell (median wall time), over "
            f"{len(rows)} cells: " + ("; ".join(parts) or "none") + ".")
    return text + (f" In {none} cells no solver solved every case." if none else "")


def _form(group: str, gamma: float) -> str:
    if group == "feasible":
        return "the equality form (6.2) ('feasible' rows)"
    if group == "inequality":
        return "the inequality QP (6.65) (Table 6.7)"
    return f"the weighted least-squares form (6.1) with gamma {gamma:g} ('infeasible-*' rows)"


def _failures(cells, solvers, tolerance: float) -> dict[tuple[str, str], dict]:
    """(solver, group kind) -> cases, misses, the cells with misses and why each case missed:
    an error, a constraint violation above ``tolerance``, or a merit above the case's best."""
    out: dict[tuple[str, str], dict] = {}
    for (size, group, wu), cell in cells:
        kind = "infeasible" if group.startswith("infeasible") else group
        n = len(next(iter(cell.values()))["correct"]) if cell else 0
        best = []
        for i in range(n):
            merits = [d["merit"][i] for d in cell.values()
                      if d["merit"][i] is not None and d["violation"][i] <= tolerance and math.isfinite(d["merit"][i])]
            best.append(min(merits) if merits else math.nan)
        for s in solvers:
            if s not in cell:
                continue
            d, entry = cell[s], out.setdefault((s, kind), {"cases": 0, "cells": [], "error": 0, "violation": [],
                                                            "excess": [], "status": set()})
            entry["cases"] += n
            missed = [i for i in range(n) if not d["correct"][i]]
            if missed:
                entry["cells"].append(f"{size} {group} Wu {wu}: {n - len(missed)}/{n}")
            for i in missed:
                entry["status"].add(d["status"][i])
                if d["merit"][i] is None or not math.isfinite(d["merit"][i]):
                    entry["error"] += 1
                elif d["violation"][i] > tolerance:
                    entry["violation"].append(d["violation"][i])
                else:
                    entry["excess"].append((d["merit"][i] - best[i]) / max(abs(best[i]), 1e-12))
    return {key: e for key, e in out.items() if e["cells"]}


def _failure_notes(cells, solvers, config: Config) -> list[str]:
    """One note per solver and form with misses: how many, where, and why (from the records)."""
    notes = []
    for (s, kind), e in _failures(cells, solvers, config.tolerance).items():
        missed = len(e["violation"]) + len(e["excess"]) + e["error"]
        share = missed / e["cases"]
        why = []
        if e["excess"]:
            merit = "cost (6.2a)" if kind == "feasible" else "objective" if kind == "inequality" else "error (6.3)"
            why.append(f"{len(e['excess'])} met the constraints but their {merit} is above the best solver's by a "
                       f"median {np.median(e['excess']):.2g} (relative; the criterion allows {config.tolerance:g})")
        if e["violation"]:
            why.append(f"{len(e['violation'])} violate the constraints by a median {np.median(e['violation']):.2g} "
                       f"(scaled; allowed {config.tolerance:g})")
        if e["error"]:
            why.append(f"{e['error']} returned no solution (see the errors below)")
        reported = ", ".join(sorted(e["status"]))
        text = (f"{s} missed {missed} of {e['cases']} cases ({share:.0%}, "
                f"{'systematic' if share >= 0.25 else 'occasional'}) on {_form(kind, config.gamma)}: "
                + "; ".join(why) + f"; its reported status there: {reported}. Cells: " + ", ".join(e["cells"]) + ".")
        if kind == "infeasible" and e["excess"]:
            text += (f" In (6.1) the error is weighted gamma = {config.gamma:g} times the control cost, so the QP's "
                     "Hessian is ill-conditioned (condition of order gamma): rounding in a solver's "
                     "factorisations then leaves the error measurably above the optimum.")
        notes.append(text)
    return notes


def _left_out_note(solvers: list[str], config: Config) -> str:
    """Which registered solvers did not take part, and why."""
    reasons = []
    for row in solver_info():
        name = row["name"]
        if name in solvers:
            continue
        if row["available"] != "yes":
            reasons.append(f"{name} (not installed here: {row['reason']})")
        elif config.solvers:
            reasons.append(f"{name} (not in the configured `solvers`)")
        elif name in SLOW_SOLVERS:
            reasons.append(f"{name} (left out by default as slow: its modelling layer costs >= 1 ms per solve; "
                           f"`--set solvers=[...]` with its name includes it)")
        else:
            reasons.append(f"{name} (installed after this run)")
    return "Solvers left out: " + ("; ".join(reasons) if reasons else "none") + "."


def _timing_note(config: Config) -> str:
    epa = ("EPA on the 'infeasible-*' rows is timed around `solvers.allocate` instead (its checks and "
           "result metrics included). " if config.epa_form == "thesis" else "")
    names = ", ".join(f"{m} = the thesis' {THESIS_NAMES[m]}" for m in config.methods)
    methods = (f"The allocation methods ({names}) "
               "are timed around `solvers.allocate(prob, v, method=...)` on the allocation problem itself "
               "(its input checks and result metrics included), as a user calls them. " if config.methods else "")
    presolve = ("with the interface's presolve before every solver (`presolve = true`)" if config.presolve else
                "without the interface's presolve (`presolve=False`: each solver as it is; the presolve of a new "
                "QP costs tens of microseconds, and these problems have nothing to reduce)")
    return ("How the study times: in-process, in the task's own Python (serial run or one pool/Dask worker "
            "per task), around one whole `solve_qp` call per solver and case, " + presolve + ": the adapter's "
            "conversion of the QP, the solver's setup and solve, and the result's wrapping. "
            + describe_timing(config.repeats) + " " + epa + methods
            + "No warm start is passed. Warm-up: each task solves its first case once with every solver, "
            "untimed, so imports and first-call costs (numba compiles, lazy loading) stay out. "
            "epa-benchmark times the same way. Other processes on the machine add noise, so compare ratios "
            "within a cell.")


def summarize(records: list[dict], config: Config) -> dict:
    cells = _pool(records)
    solvers = _solver_order(records)
    tables = _size_tables(cells, solvers, config)
    tables["Shifted geometric mean of wall times over the solved cases of a size, ratio to the best"] = \
        _sgm_table(cells, solvers, config)
    tables["Median wall time vs the solver-reported times (all cases)"] = _timing_table(cells, solvers, config)
    if config.inequality_cases:
        tables[f"Table 6.7: m = {config.inequality_m}, k = 0, {config.inequality_rows} inequalities"] = \
            _inequality_table(cells, solvers, config)
    table_cells = [(label, cells[key]) for label, key in _table_cells(config) if key in cells]
    verdict = _verdict_table(table_cells, solvers)
    tables = {"Verdict per cell: fastest of the solvers that solved every case, ratio to the next": verdict,
              **tables}
    figures = {"fig6.6-nullspace": _nullspace_figure(cells, solvers, config)} if config.nullspace_cases else {}
    errors = sorted({(s, msg) for rec in records for s, msg in rec["errors"].items()})
    notes = [
        _verdict_note(verdict),
        *_failure_notes(table_cells, solvers, config),
        _left_out_note(solvers, config),
        _timing_note(config),
        "Time = median wall time of the whole `solve_qp` (or `allocate`) call over the correctly solved cases "
        "(QP built before timing); iter = mean solver-reported iterations over those cases (EPA with "
        "gradient projection as the thesis prints it: exterior (gradient-projection) iterations); "
        "solved = count correct by "
        f"the criterion of 6.5.1 with tolerance {config.tolerance:g} (scaling: see the study docstring); "
        "ratio = median time / the fastest solver's median time in the cell.",
        f"Shifted geometric mean with shift {config.sgm_shift:g} s over each solver's correctly solved cases of "
        "the nine cells of a size.",
        "Rows 'infeasible-*' solve the weighted least-squares form (6.1) with gamma "
        f"{config.gamma:g}; 'feasible' rows the equality form (6.2). up random for sizes {config.random_up}.",
        "EPA on the 'infeasible-*' rows: " + ("the equality form (6.2) with its infeasibility handling (6.15), "
                                              "(6.33), as in the thesis" if config.epa_form == "thesis"
                                              else "the same (6.1) QP as the other solvers") + ".",
    ]
    notes += [f"First error of `{s}`: {msg}" for s, msg in errors[:20]]
    return {"tables": tables, "figures": figures, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config(sizes=[(10, 5)], cases=5, nullspace_cases=0))
