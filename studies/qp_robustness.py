"""Robustness of every QP backend and allocation method: do "solved" and "infeasible" tell the truth?

Beyond the thesis. Every backend of ``workbench.qp`` and every method of ``solvers.ALLOCATORS`` is
run on the corpus of :mod:`problems.qp_corpus` (degenerate, badly scaled and infeasible QPs;
allocation problems with ill-conditioned weights, boxes without 0, nearly rank-deficient B, v near
the boundary of the attainable set, unattainable and huge v), whose ground truth is computed
independently (LPs, Clarabel at tight tolerances cross-checked by a second solver, closed forms).
Each call is judged against that truth:

* ``correct``: "solved" on a feasible problem with x finite, the largest constraint violation at most
  ``residual_tolerance`` times the item's constraint scale, and the objective at most the optimum plus
  ``objective_tolerance`` times the objective scale (the 0.01 % of thesis section 6.5.1, relative);
  for allocation, "solved" on an attainable v with u finite, in the box and
  ``|B u - v|_inf <= residual_tolerance * scale`` (scale = max(|v|_inf, the reach of B over the box));
  or "infeasible" on a problem that is truly infeasible (an unattainable v);
* ``wrong_solved``: "solved" on an infeasible problem (unattainable v), or with x failing the checks;
* ``false_infeasible``: "infeasible" on a feasible problem (attainable v);
* ``honest_failure``: another status (max_iter, numerical_error, and for allocation "inexact": u misses
  v and the method did not show v unattainable) and x does not pass the checks (or the problem is
  infeasible); ``missed_success``: another status although x passes them (the allocation status'
  "solved" tolerance is relative to a scale at most the corpus', so an "inexact" u can pass here);
* ``invalid_output`` (allocation): u not finite or outside the box, whatever the status;
* ``exception``: the call raised (on a valid problem every exception is a failure; the type is kept,
  and whether it is one of the package's named errors, ``workbench.errors``); ``time_out``: the call
  returned after more than ``time_limit`` seconds (judged first: the user's loop waited);
* ``skipped``: not run because the task had already seen ``max_timeouts_per_task`` time-outs of this
  solver (a hung solver cannot be interrupted inside the task's process).

Rates, over the calls whose item has a certain reference: **success** = share of ``correct``
(qpbenchmark's success rate: a solution within tolerance, or a correct infeasibility claim);
**correct status** = share of ``correct`` and ``honest_failure`` (qpbenchmark's correct rate: the
status tells the truth, success or failure). Items whose references disagree are counted apart
("uncertain") and not judged.

Sessions: sequences of QPs of one structure (:func:`problems.qp_corpus.qp_sequence`) go through one
``QPSolver`` per sequence: the first is solved, then g, b_in and the bounds are updated and the next
solved (warm-started where the backend can); some steps are infeasible, so a session must report that
and recover. Each solve is judged as above (a session that raised is rebuilt for the next QP).

Time limit: each call runs in the task's process. Backends with a time-limit option get it set to
``time_limit`` (OSQP, DAQP, Clarabel, proxsuite ``time_limit``; qpOASES ``CPUtime``; a backend that
rejects the option runs without it, noted in the record); the others (PIQP, quadprog, EPA, the
allocation methods) are timed from outside only.

Presolve: the one-shot calls use each backend's default (``solve_qp(..., presolve=None)``, see
:mod:`workbench.presolve`); with ``presolve_comparison`` every one-shot call is repeated with the
presolve the other way round, for the table of what it buys per backend. Sessions run without it
(``QPSolver``'s default). The verdict ``time_out`` depends on the machine's
load; every other field of a record is deterministic. Methods with a combinatorial cost are run only
up to the sizes in ``method_size_limits``.

Malformed inputs (:func:`problems.qp_corpus.malformed_cases`): each call and the exception it raised:
"named" (a ``workbench.errors`` class), "plain" (a builtin TypeError / ValueError / KeyError: clear, but
not the package's), "unrelated" (AttributeError, IndexError, LinAlgError, RuntimeError, ...) or
"accepted" (no exception: the input passed silently).
"""

from __future__ import annotations

import functools
import math
import sys
import time
import warnings
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from problems.qp_corpus import (
    ALLOCATION_CLASSES,
    QP_CLASSES,
    allocation_items,
    malformed_base_allocation,
    malformed_base_qp,
    malformed_cases,
    qp_items,
    qp_sequence,
    safe_norm,
)
from solvers import ALLOCATORS, allocate
from workbench.allocation import SOLVED_RTOL, AllocationProblem
from workbench.errors import InvalidValueError, WorkbenchError
from workbench.qp import QP, QPSolver, Status, available_solvers, get_backend, solve_qp

NAME = "qp-robustness"

#: Solvers left out by default: cvxpy's modelling layer costs >= 1 ms per solve (see SOLVER-NOTES).
SLOW_SOLVERS = ("cvxpy",)
#: Methods left out by default: ganging needs a gang matrix G chosen for the plant.
METHODS_NEEDING_DATA = ("ganging",)
#: Each backend's own time-limit option (seconds).
TIME_LIMIT_OPTIONS = {"osqp": "time_limit", "daqp": "time_limit", "clarabel": "time_limit", "qpoases": "CPUtime",
                      "proxqp": "time_limit"}
VERDICTS = ("correct", "wrong_solved", "false_infeasible", "honest_failure", "missed_success", "invalid_output",
            "exception", "time_out", "skipped")
_STATUS_CORRECT = ("correct", "honest_failure")
#: The allocation status of a u that misses v without a certificate of unattainability (counted per method).
INEXACT = Status.INEXACT.value


@dataclass
class Config:
    seed: int = 0
    #: corpus sizes (items are spread over the classes in turn)
    qp_problems: int = 30
    allocation_problems: int = 28
    problems_per_task: int = 15
    max_n: int = 16
    max_k: int = 4
    max_m: int = 8
    qp_classes: list[str] = field(default_factory=lambda: list(QP_CLASSES))
    allocation_classes: list[str] = field(default_factory=lambda: list(ALLOCATION_CLASSES))
    #: solver names; empty = every available solver except SLOW_SOLVERS
    solvers: list[str] = field(default_factory=list)
    #: allocation methods; empty = every method of ALLOCATORS except METHODS_NEEDING_DATA
    methods: list[str] = field(default_factory=list)
    #: persistent sessions (QPSolver + update): sequences per solver and QPs per sequence
    sequences: int = 5
    sequence_length: int = 6
    solver_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    method_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: method -> [max k, max m] it is run at (NINV's and TINV's cost grows combinatorially)
    method_size_limits: dict[str, list[int]] = field(default_factory=lambda: {"ninv": [3, 8], "tinv": [3, 6]})
    time_limit: float = 2.0
    max_timeouts_per_task: int = 2
    objective_tolerance: float = 1e-4
    residual_tolerance: float = 1e-6
    malformed: bool = True
    #: build the allocation problems with ``certify_with_lp`` (an LP settles "inexact" against "infeasible")
    certify_with_lp: bool = False
    #: also run every one-shot QP with the presolve the other way round from the backend's default
    #: (``solve_qp(..., presolve=...)``), for the table of what the presolve buys
    presolve_comparison: bool = True


# ---------------------------------------------------------------------------------------------
# Tasks
# ---------------------------------------------------------------------------------------------


def _solvers(config: Config) -> list[str]:
    return list(config.solvers) or [s for s in available_solvers() if s not in SLOW_SOLVERS]


def _methods(config: Config) -> list[str]:
    return list(config.methods) or [m for m in ALLOCATORS if m not in METHODS_NEEDING_DATA]


def _presolve_default(solver: str) -> bool:
    """Whether ``solve_qp`` presolves for ``solver`` by default."""
    return bool(getattr(get_backend(solver), "presolve_default", False))


def _chunks(count: int, per_task: int):
    for first in range(0, count, per_task):
        yield first, min(per_task, count - first)


def tasks(config: Config):
    if config.problems_per_task < 1:
        raise InvalidValueError(f"problems_per_task: expected >= 1, got {config.problems_per_task}")
    if not config.time_limit > 0:
        raise InvalidValueError(f"time_limit: expected a positive number of seconds, got {config.time_limit}")
    common = {"seed": config.seed, "time_limit": config.time_limit, "max_timeouts": config.max_timeouts_per_task,
              "objective_tolerance": config.objective_tolerance, "residual_tolerance": config.residual_tolerance}
    qp_corpus = {"classes": list(config.qp_classes), "max_n": config.max_n}
    for first, count in _chunks(config.qp_problems, config.problems_per_task):
        for solver in _solvers(config):
            yield {"id": f"qp/{solver}/{first:05d}", "kind": "qp", "solver": solver, "first": first, "count": count,
                   "options": config.solver_options.get(solver, {}), "presolve": None, **qp_corpus, **common}
            if config.presolve_comparison:
                toggled = not _presolve_default(solver)
                yield {"id": f"qp-presolve-{'on' if toggled else 'off'}/{solver}/{first:05d}", "kind": "qp_toggled",
                       "solver": solver, "first": first, "count": count, "presolve": toggled,
                       "options": config.solver_options.get(solver, {}), **qp_corpus, **common}
    for first, count in _chunks(config.sequences, config.problems_per_task):
        for solver in _solvers(config):
            yield {"id": f"session/{solver}/{first:05d}", "kind": "session", "solver": solver, "first": first,
                   "count": count, "length": config.sequence_length, "max_n": config.max_n,
                   "options": config.solver_options.get(solver, {}), **common}
    alloc_corpus = {"classes": list(config.allocation_classes), "max_k": config.max_k, "max_m": config.max_m}
    for first, count in _chunks(config.allocation_problems, config.problems_per_task):
        for method in _methods(config):
            yield {"id": f"allocation/{method}/{first:05d}", "kind": "allocation", "solver": method, "first": first,
                   "count": count, "options": config.method_options.get(method, {}),
                   "size_limit": config.method_size_limits.get(method), "certify_with_lp": config.certify_with_lp,
                   **alloc_corpus, **common}
    if config.malformed:
        yield {"id": "malformed", "kind": "malformed", "solvers": _solvers(config), "methods": _methods(config)}


@functools.lru_cache(maxsize=4)
def _qp_chunk(seed: int, first: int, count: int, classes: tuple[str, ...], max_n: int):
    """The items of a chunk with their references (kept: the tasks of every solver share them)."""
    return qp_items(seed, first, count, classes, max_n)


@functools.lru_cache(maxsize=4)
def _allocation_chunk(seed: int, first: int, count: int, classes: tuple[str, ...], max_k: int, max_m: int):
    return allocation_items(seed, first, count, classes, max_k, max_m)


def _round(value: float | None, digits: int = 4) -> float | None:
    """``digits`` significant digits (records equal across runs); None for None or NaN."""
    if value is None or math.isnan(value):
        return None
    return float(f"{value:.{digits}g}") if math.isfinite(value) else value


def _exception_fields(exc: BaseException | None) -> dict[str, Any]:
    if exc is None:
        return {"exception": None, "named": None, "message": None}
    return {"exception": type(exc).__name__, "named": isinstance(exc, WorkbenchError), "message": str(exc)[:200]}


# ---------------------------------------------------------------------------------------------
# Judging
# ---------------------------------------------------------------------------------------------


def judge(*, feasible: bool, status: str | None, passes: bool, exception: str | None = None,
          timed_out: bool = False, valid_output: bool = True) -> str:
    """The verdict of one call (see the module docstring). ``feasible``: the truth (for allocation:
    v attainable); ``status``: the status claimed (None if the call raised); ``passes``: the returned
    point meets the success checks; ``valid_output``: (allocation) u finite and inside the box."""
    if timed_out:
        return "time_out"
    if exception is not None:
        return "exception"
    if not valid_output:
        return "invalid_output"
    if status == "solved":
        return "correct" if feasible and passes else "wrong_solved"
    if status == "infeasible":
        return "false_infeasible" if feasible else "correct"
    return "missed_success" if feasible and passes else "honest_failure"


def qp_measures(item, x, residual_tolerance: float, objective_tolerance: float) -> dict[str, Any]:
    """Relative violation and objective error of x against the item's reference, and whether x
    passes the success checks."""
    truth = item.truth
    if x is None or not np.all(np.isfinite(x)):
        return {"finite": False, "violation": None, "objective_error": None, "passes": False}
    violation = item.violation(x) / max(truth["constraint_scale"], 1e-300) if truth["feasible"] else None
    if not truth["feasible"] or truth["x"] is None:
        return {"finite": True, "violation": None, "objective_error": None, "passes": False}
    objective_error = (item.objective(x) - truth["objective"]) / max(truth["objective_scale"], 1e-300)
    passes = violation <= residual_tolerance and objective_error <= objective_tolerance
    return {"finite": True, "violation": _round(violation), "objective_error": _round(objective_error),
            "passes": bool(passes)}


def allocation_measures(item, u, residual_tolerance: float) -> dict[str, Any]:
    """Box violation, |B u - v|_inf / scale, ||B u - v|| / r* of u, and whether u passes the checks."""
    truth = item.truth
    if u is None or u.shape != (item.m,) or not np.all(np.isfinite(u)):
        return {"finite": False, "in_box": False, "residual": None, "residual_ratio": None, "passes": False}
    box_scale = max(float(np.maximum(np.abs(item.umin), np.abs(item.umax)).max()), 1e-300)
    box_violation = max(float((item.umin - u).max()), float((u - item.umax).max()), 0.0) / box_scale
    r = item.B @ u - item.v
    residual = float(np.abs(r).max()) / truth["scale"]
    # the compromise's quality (1 = the least residual over the box): meaningful only when v is unattainable
    ratio = safe_norm(r) / truth["residual"] if not truth["attainable"] and truth["residual"] > 0 else None
    in_box = box_violation <= 1e-9
    return {"finite": True, "in_box": bool(in_box), "residual": _round(residual), "residual_ratio": _round(ratio),
            "passes": bool(in_box and residual <= residual_tolerance)}


# ---------------------------------------------------------------------------------------------
# Running the calls
# ---------------------------------------------------------------------------------------------


def _timed(call):
    """(result or None, exception or None, wall seconds) of ``call()``."""
    start = time.perf_counter()
    try:
        result = call()
    except Exception as exc:  # recorded: an exception is one of the outcomes measured here
        return None, exc, time.perf_counter() - start
    return result, None, time.perf_counter() - start


@functools.cache
def _time_limit_accepted(solver: str, option: str, limit: float) -> bool:
    """Whether ``solver`` accepts its time-limit option (the adapters may change)."""
    _, exc, _ = _timed(lambda: solve_qp(QP(**malformed_base_qp()), solver=solver, **{option: limit}))
    return not isinstance(exc, TypeError)


def _qp_options(spec: dict) -> tuple[dict, str | None]:
    options = dict(spec["options"])
    option = TIME_LIMIT_OPTIONS.get(spec["solver"])
    if option is None or option in options or not _time_limit_accepted(spec["solver"], option, spec["time_limit"]):
        return options, None
    options[option] = spec["time_limit"]
    return options, option


def _run_qp(spec: dict) -> tuple[list[dict], list[float], dict]:
    items = _qp_chunk(spec["seed"], spec["first"], spec["count"], tuple(spec["classes"]), spec["max_n"])
    solver = spec["solver"]
    options, limit_option = _qp_options(spec)
    _timed(lambda: solve_qp(QP(**malformed_base_qp()), solver=solver, **options))  # warm-up: imports, JIT
    calls, walls, timeouts = [], [], 0
    for item in items:
        if timeouts >= spec["max_timeouts"]:
            calls.append(_skipped(item))
            walls.append(None)
            continue
        qp, exc, _ = _timed(lambda item=item: QP(**item.fields()))
        sol, exc, wall = (None, exc, 0.0) if exc is not None else _timed(
            lambda qp=qp: solve_qp(qp, solver=solver, presolve=spec.get("presolve"), **options))
        timeouts += wall > spec["time_limit"]
        calls.append(_judge_qp_call(spec, item, sol, exc, wall))
        walls.append(wall)
    return calls, walls, {"time_limit_option": limit_option, "presolve": spec.get("presolve")}


@functools.lru_cache(maxsize=4)
def _sequence_chunk(seed: int, first: int, count: int, length: int, max_n: int):
    return [qp_sequence(seed, index, length, max_n=max_n) for index in range(first, first + count)]


def _judge_qp_call(spec: dict, item, sol, exc, wall: float) -> dict:
    """The record of one QP call (a one-shot solve or a session's solve)."""
    status = None if sol is None else str(getattr(sol.status, "value", sol.status))
    x = None if sol is None or sol.x is None else np.asarray(sol.x, dtype=float)
    measures = qp_measures(item, x, spec["residual_tolerance"], spec["objective_tolerance"])
    verdict = judge(feasible=item.truth["feasible"], status=status, passes=measures["passes"],
                    exception=None if exc is None else type(exc).__name__, timed_out=wall > spec["time_limit"])
    return {"item": item.id, "cls": item.cls, "n": item.n, "certain": bool(item.truth["certain"]),
            "feasible": bool(item.truth["feasible"]), "status": status, "verdict": verdict, **measures,
            **_exception_fields(exc)}


def _skipped(item) -> dict:
    return {"item": item.id, "cls": item.cls, "certain": bool(item.truth["certain"]),
            "feasible": bool(item.truth["feasible"]), "status": None, "verdict": "skipped", **_exception_fields(None)}


def _run_session(spec: dict) -> tuple[list[dict], list[float], dict]:
    """Each sequence through one ``QPSolver``: solve the first, then ``update`` (g, b_in, lb, ub) and
    solve each next one; a session that raised is rebuilt for the next QP."""
    sequences = _sequence_chunk(spec["seed"], spec["first"], spec["count"], spec["length"], spec["max_n"])
    solver = spec["solver"]
    options, limit_option = _qp_options(spec)
    _timed(lambda: QPSolver(solver, QP(**malformed_base_qp()), **options).solve())  # warm-up: imports, JIT
    calls, walls, timeouts = [], [], 0
    for sequence in sequences:
        session = None
        for item in sequence:
            if timeouts >= spec["max_timeouts"]:
                calls.append(_skipped(item))
                walls.append(None)
                continue
            if session is None:
                session, exc, _ = _timed(lambda item=item: QPSolver(solver, QP(**item.fields()), **options))
                sol, exc, wall = (None, exc, 0.0) if exc is not None else _timed(session.solve)
            else:
                changed = {name: value for name, value in item.fields().items() if name in ("g", "b_in", "lb", "ub")
                           and value is not None}
                _, exc, update_wall = _timed(lambda s=session, changed=changed: s.update(**changed))
                sol, exc, wall = (None, exc, update_wall) if exc is not None else _timed(session.solve)
            if exc is not None:
                session = None
            timeouts += wall > spec["time_limit"]
            calls.append(_judge_qp_call(spec, item, sol, exc, wall))
            walls.append(wall)
    return calls, walls, {"time_limit_option": limit_option}


def _size_allowed(item, limit) -> bool:
    return limit is None or (item.k <= limit[0] and item.m <= limit[1])


def _run_allocation(spec: dict) -> tuple[list[dict], list[float], dict]:
    items = _allocation_chunk(spec["seed"], spec["first"], spec["count"], tuple(spec["classes"]), spec["max_k"],
                              spec["max_m"])
    method, options = spec["solver"], spec["options"]
    base, v = malformed_base_allocation()
    _timed(lambda: allocate(AllocationProblem(**base), v, method=method, **options))  # warm-up
    calls, walls, timeouts = [], [], 0
    for item in items:
        if not _size_allowed(item, spec["size_limit"]):
            continue
        call = {"item": item.id, "cls": item.cls, "k": item.k, "m": item.m, "certain": bool(item.truth["certain"]),
                "feasible": bool(item.truth["attainable"])}
        if timeouts >= spec["max_timeouts"]:
            calls.append({**call, "status": None, "verdict": "skipped", **_exception_fields(None)})
            walls.append(None)
            continue
        prob, exc, _ = _timed(lambda item=item: AllocationProblem(item.B, item.umin, item.umax, Wu=item.Wu,
                                                                  certify_with_lp=spec.get("certify_with_lp", False)))
        res, exc, wall = (None, exc, 0.0) if exc is not None else _timed(
            lambda prob=prob, item=item: allocate(prob, item.v, method=method, **options))
        timed_out = wall > spec["time_limit"]
        timeouts += timed_out
        status = None if res is None else str(res.status.value if hasattr(res.status, "value") else res.status)
        u = None if res is None or res.u is None else np.asarray(res.u, dtype=float)
        measures = allocation_measures(item, u, spec["residual_tolerance"])
        verdict = judge(feasible=item.truth["attainable"], status=status, passes=measures["passes"],
                        exception=None if exc is None else type(exc).__name__, timed_out=timed_out,
                        valid_output=measures["finite"] and measures["in_box"])
        calls.append({**call, "status": status, "verdict": verdict, **measures, **_exception_fields(exc)})
        walls.append(wall)
    return calls, walls, {}


def _malformed_outcome(exc: BaseException | None, result) -> dict[str, Any]:
    if exc is None:
        status = getattr(result, "status", None)
        return {"outcome": "accepted", "exception": None,
                "message": f"returned status {getattr(status, 'value', status)!r}"}
    if isinstance(exc, WorkbenchError):
        kind = "named"
    elif type(exc) in (TypeError, ValueError, KeyError):
        kind = "plain"
    else:
        kind = "unrelated"
    return {"outcome": kind, "exception": type(exc).__name__, "message": str(exc)[:200]}


def _malformed_qp(case, solvers: list[str]) -> list[dict]:
    data = {**malformed_base_qp(), **case.fields}
    if case.solver_argument is not None:
        qp = QP(**data)
        result, exc, _ = _timed(lambda: solve_qp(qp, case.solver_argument))
        return [{"input": case.label, "call": f"solve_qp(qp, {case.solver_argument!r})", "target": "-",
                 **_malformed_outcome(exc, result)}]
    qp, exc, _ = _timed(lambda: QP(**data))
    if exc is not None:
        return [{"input": case.label, "call": "QP(...)", "target": "-", **_malformed_outcome(exc, None)}]
    rows = []
    for solver in [case.target] if case.target else solvers:
        result, exc, _ = _timed(lambda solver=solver: solve_qp(qp, solver=solver, **case.options))
        rows.append({"input": case.label, "call": "solve_qp(qp, solver)", "target": solver,
                     **_malformed_outcome(exc, result)})
    return rows


def _malformed_allocation(case, methods: list[str]) -> list[dict]:
    base, v = malformed_base_allocation()
    v = v if case.v is None else case.v
    prob, exc, _ = _timed(lambda: AllocationProblem(**{**base, **case.fields}))
    if exc is not None:
        return [{"input": case.label, "call": "AllocationProblem(...)", "target": "-",
                 **_malformed_outcome(exc, None)}]
    rows = []
    for method in [case.target] if case.target else methods:
        result, exc, _ = _timed(lambda method=method: allocate(prob, v, method=method))
        rows.append({"input": case.label, "call": "allocate(prob, v, method)", "target": method,
                     **_malformed_outcome(exc, result)})
    return rows


def _run_malformed(spec: dict) -> list[dict]:
    rows = []
    for case in malformed_cases():
        if case.api == "qp":
            if case.target and case.target not in spec["solvers"]:
                continue
            rows += _malformed_qp(case, spec["solvers"])
        else:
            rows += _malformed_allocation(case, spec["methods"])
    return rows


def run_task(spec: dict) -> dict:
    with warnings.catch_warnings():  # overflow and the like on hostile inputs: measured, not printed
        warnings.simplefilter("ignore", RuntimeWarning)
        if spec["kind"] == "malformed":
            return {"kind": "malformed", "rows": _run_malformed(spec)}
        runner = {"qp": _run_qp, "qp_toggled": _run_qp, "session": _run_session,
                  "allocation": _run_allocation}[spec["kind"]]
        calls, walls, extra = runner(spec)
    return {"kind": spec["kind"], "solver": spec["solver"], "first": spec["first"], "calls": calls, **extra,
            "timing": {"wall": walls}}


# ---------------------------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------------------------


def _percent(part: int, whole: int) -> float | None:
    return round(100.0 * part / whole, 1) if whole else None


def _rates(calls: list[dict]) -> dict[str, Any]:
    """The summary columns of a list of judged calls (with their wall times)."""
    judged = [c for c in calls if c["certain"] and c["verdict"] != "skipped"]
    counts = Counter(c["verdict"] for c in judged)
    exceptions = [c for c in judged if c["verdict"] == "exception"]
    walls = [c["wall"] for c in judged if c.get("wall") is not None and math.isfinite(c["wall"])]
    return {"calls": len(calls), "judged": len(judged), "success %": _percent(counts["correct"], len(judged)),
            "correct status %": _percent(sum(counts[v] for v in _STATUS_CORRECT), len(judged)),
            "wrong solved": counts["wrong_solved"], "false infeasible": counts["false_infeasible"],
            "missed success": counts["missed_success"],
            "inexact": sum(1 for c in judged if c["status"] == INEXACT),
            "invalid output": counts["invalid_output"],
            "exceptions (named)": sum(1 for c in exceptions if c["named"]),
            "exceptions (other)": sum(1 for c in exceptions if not c["named"]),
            "time-outs": counts["time_out"], "skipped": sum(1 for c in calls if c["verdict"] == "skipped"),
            "uncertain": sum(1 for c in calls if not c["certain"]),
            "median wall ms": round(1e3 * float(np.median(walls)), 3) if walls else None}


def _calls(records: list[dict], kind: str) -> dict[str, list[dict]]:
    """solver -> its calls, each with its wall time, in corpus order."""
    by_solver: dict[str, list[dict]] = defaultdict(list)
    for record in sorted((r for r in records if r["kind"] == kind), key=lambda r: (r["solver"], r["first"])):
        for call, wall in zip(record["calls"], record["timing"]["wall"]):
            by_solver[record["solver"]].append({**call, "wall": wall})
    return dict(by_solver)


def _summary_table(by_solver: dict[str, list[dict]], label: str) -> list[dict]:
    return [{label: name, **_rates(calls)} for name, calls in by_solver.items()]


def _class_table(by_solver: dict[str, list[dict]], label: str) -> list[dict]:
    rows = []
    for name, calls in by_solver.items():
        by_class: dict[str, list[dict]] = defaultdict(list)
        for call in calls:
            by_class[call["cls"]].append(call)
        for cls, group in by_class.items():
            rates = _rates(group)
            rows.append({label: name, "class": cls, **{k: rates[k] for k in (
                "judged", "success %", "correct status %", "wrong solved", "false infeasible", "inexact",
                "invalid output", "exceptions (named)", "exceptions (other)", "time-outs", "skipped")}})
    return rows


#: The verdicts listed call by call in the failure tables (with the exceptions that are not named).
_FAILURES = ("wrong_solved", "false_infeasible", "invalid_output", "time_out")


def _failure_examples(by_solver: dict[str, list[dict]], label: str, measures: tuple[str, ...],
                      limit: int) -> list[dict]:
    """The first ``limit`` failing calls (see _FAILURES, and unnamed exceptions), with ``measures``."""
    rows = []
    for name, calls in by_solver.items():
        for call in calls:
            unnamed = call["verdict"] == "exception" and not call["named"]
            if call["certain"] and (call["verdict"] in _FAILURES or unnamed):
                rows.append({label: name, "item": call["item"], "class": call["cls"], "verdict": call["verdict"],
                             "status": call["status"], **{m: call.get(m) for m in measures},
                             "exception": call["exception"], "message": (call["message"] or "")[:80]})
    return rows[:limit]


def _pivot(by_solver: dict[str, list[dict]], column: str) -> list[dict]:
    """Rows = problem classes, columns = solvers, cells = ``column`` of the class's calls."""
    classes = list(dict.fromkeys(c["cls"] for calls in by_solver.values() for c in calls))
    rows = []
    for cls in classes:
        row: dict[str, Any] = {"class": cls}
        for name, calls in by_solver.items():
            group = [c for c in calls if c["cls"] == cls]
            row[name] = _rates(group)[column] if group else None
        rows.append(row)
    return rows


def _presolve_table(default: dict[str, list[dict]], toggled: dict[str, list[dict]],
                    records: list[dict]) -> list[dict]:
    """Per backend, the one-shot counts with the presolve on and off (one of the two is its default)."""
    default_on = {r["solver"]: not r["presolve"] for r in records if r["kind"] == "qp_toggled"}
    rows = []
    for name, toggled_calls in toggled.items():
        runs = {True: default.get(name, []), False: toggled_calls}
        if not default_on[name]:
            runs = {True: toggled_calls, False: default.get(name, [])}
        row: dict[str, Any] = {"solver": name, "default": "on" if default_on[name] else "off"}
        for on in (True, False):
            rates = _rates(runs[on])
            tag = "on" if on else "off"
            for column in ("success %", "wrong solved", "false infeasible", "exceptions (other)", "median wall ms"):
                row[f"{column} ({tag})"] = rates[column]
        rows.append(row)
    return rows


def _compromise_table(by_solver: dict[str, list[dict]]) -> list[dict]:
    """Per method, on unattainable v: the median and worst ||B u - v|| / r* (1 = the least residual)."""
    rows = []
    for name, calls in by_solver.items():
        ratios = [c["residual_ratio"] for c in calls if c["certain"] and c.get("residual_ratio") is not None]
        if ratios:
            rows.append({"method": name, "unattainable calls": len(ratios),
                         "median residual / r*": round(float(np.median(ratios)), 4),
                         "worst residual / r*": round(float(np.max(ratios)), 4)})
    return rows


def _malformed_table(rows: list[dict]) -> list[dict]:
    """One row per (input, call, outcome, exception): the solvers / methods that behaved alike together."""
    grouped: dict[tuple, dict] = {}
    for row in rows:
        key = (row["input"], row["call"], row["outcome"], row["exception"])
        entry = grouped.setdefault(key, {"input": row["input"], "call": row["call"], "outcome": row["outcome"],
                                         "exception": row["exception"], "solvers / methods": [],
                                         "message": " ".join((row["message"] or "").split())[:120]})
        entry["solvers / methods"].append(row["target"])
    return [{**entry, "solvers / methods": ", ".join(entry["solvers / methods"])} for entry in grouped.values()]


def _verdict_figure(tables: dict[str, dict[str, list[dict]]]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(title, calls) for title, calls in tables.items() if calls]
    figure, axes = plt.subplots(1, max(1, len(panels)), figsize=(6 * max(1, len(panels)), 5), squeeze=False)
    colours = dict(zip(VERDICTS, plt.cm.tab10.colors))
    rows = []
    for axis, (title, by_solver) in zip(axes[0], panels):
        names = list(by_solver)
        left = np.zeros(len(names))
        for verdict in VERDICTS:
            shares = []
            for name in names:
                calls = [c for c in by_solver[name] if c["certain"]]
                share = 100.0 * sum(c["verdict"] == verdict for c in calls) / max(1, len(calls))
                shares.append(share)
                rows.append({"panel": title, "name": name, "verdict": verdict, "percent": round(share, 2)})
            axis.barh(names, shares, left=left, color=colours[verdict], label=verdict)
            left += shares
        axis.set_xlabel("share of calls (%)")
        axis.set_title(title)
        axis.invert_yaxis()
    handles, labels = axes[0][0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="lower center", ncol=len(VERDICTS), fontsize=8, frameon=False)
    figure.tight_layout(rect=(0, 0.06, 1, 1))
    return figure, rows


def _reference_table(by_solver: dict[str, list[dict]]) -> list[dict]:
    """Per class: items, feasible (attainable), infeasible, uncertain references (from any solver's calls)."""
    seen: dict[str, dict] = {}
    for calls in by_solver.values():
        for call in calls:
            seen.setdefault(call["item"], call)
    rows: dict[str, Counter] = defaultdict(Counter)
    for call in seen.values():
        row = rows[call["cls"]]
        row["items"] += 1
        row["feasible"] += call["feasible"] and call["certain"]
        row["infeasible"] += (not call["feasible"]) and call["certain"]
        row["uncertain"] += not call["certain"]
    return [{"class": cls, **dict(counts)} for cls, counts in rows.items()]


def summarize(records: list[dict], config: Config) -> dict:
    qp_calls, allocation_calls = _calls(records, "qp"), _calls(records, "allocation")
    session_calls = _calls(records, "session")
    toggled_calls = _calls(records, "qp_toggled")
    malformed = [row for r in records if r["kind"] == "malformed" for row in r["rows"]]
    tables = {
        "QP backends": _summary_table(qp_calls, "solver"),
        "Allocation methods": _summary_table(allocation_calls, "method"),
        "QP sessions (QPSolver with updates)": _summary_table(session_calls, "solver"),
        "QP backends with the presolve on and off (one-shot)": _presolve_table(qp_calls, toggled_calls, records),
        "QP backends: correct status % by problem class": _pivot(qp_calls, "correct status %"),
        "QP backends: success % by problem class": _pivot(qp_calls, "success %"),
        "Allocation methods: correct status % by problem class": _pivot(allocation_calls, "correct status %"),
        "Allocation methods: success % by problem class": _pivot(allocation_calls, "success %"),
        "QP backends by problem class (every count)": _class_table(qp_calls, "solver"),
        "Allocation methods by problem class (every count)": _class_table(allocation_calls, "method"),
        "Allocation compromises on unattainable v": _compromise_table(allocation_calls),
        "Malformed input": _malformed_table(malformed),
        "QP references by class": _reference_table(qp_calls),
        "Allocation references by class (feasible = v attainable)": _reference_table(allocation_calls),
        "Failures (first 60): QP": _failure_examples(qp_calls, "solver", ("violation", "objective_error"), 60),
        "Failures (first 60): QP sessions": _failure_examples(session_calls, "solver",
                                                              ("violation", "objective_error"), 60),
        "Failures (first 60): allocation": _failure_examples(allocation_calls, "method", ("residual",), 60),
    }
    figure = _verdict_figure({"QP backends": qp_calls, "QP sessions": session_calls,
                              "Allocation methods": allocation_calls})
    limit_options = sorted({(r["solver"], r.get("time_limit_option")) for r in records if r["kind"] == "qp"})
    sessions = (f"Sessions: {config.sequences} sequences of {config.sequence_length} QPs of one structure "
                "(`problems.qp_corpus.qp_sequence`), each through one `QPSolver`: the first solved, then g, "
                "b_in and the bounds updated and solved again; some steps are infeasible.")
    notes = [
        f"Corpus: {config.qp_problems} QPs (n <= {config.max_n}) and {config.allocation_problems} allocation "
        f"problems (k <= {config.max_k}, m <= {config.max_m}), seed {config.seed}; an item is reproduced by "
        "`problems.qp_corpus.qp_item(seed, index, max_n=...)` / `allocation_item(seed, index, max_k=..., "
        "max_m=...)` (the index is the number in its id).",
        sessions,
        f"Tolerances: constraint violation <= {config.residual_tolerance:g} of the item's constraint scale; "
        f"objective <= optimum + {config.objective_tolerance:g} of its objective scale (thesis 6.5.1's 0.01 %, "
        "relative); allocation: |B u - v|_inf <= "
        f"{config.residual_tolerance:g} max(|v|_inf, reach of B over the box), u in the box to 1e-9.",
        f"Allocation statuses: \"solved\" when |B u - v|_inf <= {SOLVED_RTOL:g} max(|v|_inf, the row ranges of "
        "B u over the box) (a scale at most the corpus'), \"infeasible\" only when a certificate shows v "
        "unattainable (row ranges, a separating direction, the method's own verified direction, an LP where "
        "the method pays one), \"inexact\" when u misses v without one (column 'inexact', judged an honest "
        "failure, or a missed success when u passes the corpus' tolerance).",
        "success % = correct claims (solved within tolerance, or infeasible when it is); correct status % = "
        "correct claims plus honest failures (max_iter / numerical_error when no acceptable point was returned), "
        "as qpbenchmark defines its correct rate. Rates are over the items whose references agree (judged).",
        f"Per-call time limit {config.time_limit:g} s; the backends' own time-limit options used: "
        + ", ".join(f"{s}: {o or 'none'}" for s, o in limit_options) + ". Time-outs depend on the load of the "
        f"machine; after {config.max_timeouts_per_task} in a task the rest of its calls are skipped.",
        "Presolve: the one-shot table uses each backend's default (`solve_qp(..., presolve=None)`: on for "
        "quadprog, osqp, clarabel, qpoases and proxqp); the presolve table repeats every one-shot call with it "
        "the other way round. Sessions run without it (QPSolver's default).",
        "This study goes beyond the thesis: the thesis' correctness criterion (section 6.5.1) judges results, "
        "not statuses; here both are judged, on problems the thesis' random sets do not contain.",
    ]
    return {"tables": tables, "figures": {"verdicts": figure}, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
