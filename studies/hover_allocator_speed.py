"""CPU time per allocator call at the hover's size (3 x 4, a new B_u(x) every call), replayed from the loop.

Run: ``python -m studies.hover_allocator_speed`` (a benchmark script on the study protocol; not a
registered study). For each method of hover-allocation (:data:`studies.hover_allocation.METHODS`) and
reference scenario, the 1 kHz closed loop runs for ``t_record`` seconds with that method and every
allocator call is recorded: the demanded v (after the input mapping of the method), B_u(x^) and the box.
The recorded steps are then replayed, in one process and interleaved pass by pass, through

* ``stateful``: ``make_allocator(method, prob)`` called as ``alloc(v, B=B)`` - the loop's path;
* ``one-shot``: ``allocate(prob.with_data(B=B), v, method)`` - the plain path, a new problem per call;

and, for the cost of the status rule on its own, ``AllocationProblem.checked_status`` of each stateful
result claimed "solved" on a problem with the step's B (its attainable-set test recomputed, as with a
new B every call). Times are CPU times of this thread (``time.thread_time``) around each call: median,
99th percentile and max over ``passes`` passes; the first pass warms the caches and compiled kernels
and is not counted. The machine may be shared: CPU time excludes waiting for a core, but not the cache
and memory-bandwidth effects of other jobs.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hover import Hover
from problems.hover_control import HoverCAController, allocation_bounds, closed_loop
from solvers import allocate, make_allocator
from studies.hover_allocation import METHODS, reference
from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError
from workbench.qp import Status

NAME = "hover-allocator-speed"

#: The methods with a stateful fast path, and NINV measured beside them.
FAST_METHODS = ("WPINV", "RPINV", "ERPINV12", "ERPINV23", "ERPINV13", "WLS", "EPA")


@dataclass
class Config:
    t_record: float = 2.0
    scenarios: list[str] = field(default_factory=lambda: ["sine", "square"])
    methods: list[str] = field(default_factory=lambda: [*FAST_METHODS, "NINV"])
    passes: int = 4
    sine_amplitude_deg: list[float] = field(default_factory=lambda: [15.0, 15.0, 30.0])
    sine_period: float = 8.0
    square_amplitude_deg: list[float] = field(default_factory=lambda: [10.0, 10.0, 20.0])
    square_period: float = 10.0
    u0: float = 2.0


class _Recorder:
    """An allocator that records every call (v, B, the box in effect) and passes it on."""

    def __init__(self, alloc, umin, umax) -> None:
        self.alloc, self.box, self.steps = alloc, (umin, umax), []

    def __call__(self, v, B=None, umin=None, umax=None):
        if umin is not None:
            self.box = (umin, umax)
        self.steps.append((np.array(v, dtype=float), np.array(B, dtype=float), self.box))
        return self.alloc(v, B=B, umin=umin, umax=umax)


def _problem(method: str, u0: float, control: Hover) -> tuple[str, dict, str, AllocationProblem]:
    name, options, mapping = METHODS[method]
    umin, umax = allocation_bounds(mapping, u0)
    return name, options, mapping, AllocationProblem(control.input_matrix(control.x_equilibrium), umin, umax)


def record(method: str, scenario: str, t_end: float, amplitude_deg, period: float, u0: float = 2.0) -> list:
    """The allocator calls of ``t_end`` seconds of the method's own closed loop: [(v, B, (umin, umax))]."""
    control, plant = Hover(variant="small_angle_drift"), Hover()
    name, options, mapping, prob = _problem(method, u0, control)
    recorder = _Recorder(make_allocator(name, prob, **options), prob.umin, prob.umax)
    controller = HoverCAController(recorder, mapping=mapping, u0=u0, control_model=control)
    closed_loop(controller, reference(scenario, amplitude_deg, period, plant.equilibrium), t_end, plant=plant)
    return recorder.steps


def _replay_stateful(alloc, steps, times):
    box, results = None, []
    for v, B, step_box in steps:
        bounds = (None, None) if step_box is box else step_box
        box = step_box
        t0 = time.thread_time()
        res = alloc(v, B=B, umin=bounds[0], umax=bounds[1])
        times.append(time.thread_time() - t0)
        results.append(res)
    return results


def _replay_one_shot(name, options, prob, steps, times):
    for v, B, (umin, umax) in steps:
        t0 = time.thread_time()
        allocate(prob.with_data(B=B, umin=umin, umax=umax), v, name, **options)
        times.append(time.thread_time() - t0)


def _time_status(prob, steps, results, times):
    """checked_status of each result claimed "solved", on a problem with the step's B (new reach)."""
    for (v, B, (umin, umax)), res in zip(steps, results):
        step_prob = prob.with_data(B=B, umin=umin, umax=umax)
        t0 = time.thread_time()
        step_prob.checked_status(v, res.unallocated, Status.SOLVED)
        times.append(time.thread_time() - t0)


def _stats(seconds: list[float]) -> dict:
    us = np.asarray(seconds) * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()),
            "calls": int(us.size)}


def tasks(config: Config) -> Iterable[dict]:
    unknown = sorted(set(config.methods) - set(METHODS)) + sorted(set(config.scenarios) - {"sine", "square"})
    if unknown or "TA" in config.methods:
        raise InvalidValueError(f"methods/scenarios: unknown or without allocator {unknown or ['TA']}")
    if config.passes < 2:
        raise InvalidValueError(f"passes: expected at least 2 (the first only warms up), got {config.passes}")
    for scenario in config.scenarios:
        for method in config.methods:
            yield {"id": f"{scenario}-{method}", "method": method, "scenario": scenario, "t_record": config.t_record,
                   "amplitude_deg": list(getattr(config, f"{scenario}_amplitude_deg")),
                   "period": getattr(config, f"{scenario}_period"), "passes": config.passes, "u0": config.u0}


def run_task(spec: dict) -> dict:
    steps = record(spec["method"], spec["scenario"], spec["t_record"], spec["amplitude_deg"], spec["period"],
                   spec["u0"])
    name, options, _, prob = _problem(spec["method"], spec["u0"], Hover(variant="small_angle_drift"))
    alloc = make_allocator(name, prob, **options)
    times: dict[str, list[float]] = {"stateful": [], "one-shot": [], "status check": []}
    statuses: dict[str, int] = {}
    for i in range(spec["passes"]):
        kept = {key: [] for key in times}
        results = _replay_stateful(alloc, steps, kept["stateful"])
        _replay_one_shot(name, options, prob, steps, kept["one-shot"])
        _time_status(prob, steps, results, kept["status check"])
        if i == 0:
            for res in results:
                statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
            continue
        for key in times:
            times[key] += kept[key]
    return {"id": spec["id"], "method": spec["method"], "scenario": spec["scenario"],
            "allocator": type(alloc).__name__, "statuses": statuses, **{key: _stats(t) for key, t in times.items()}}


def summarize(records: list[dict], config: Config) -> dict:
    rows = []
    for rec in records:
        s, o, c = rec["stateful"], rec["one-shot"], rec["status check"]
        rows.append({"scenario": rec["scenario"], "method": rec["method"], "allocator": rec["allocator"],
                     "stateful median [us]": round(s["median_us"], 1), "stateful p99 [us]": round(s["p99_us"], 1),
                     "stateful max [us]": round(s["max_us"], 1),
                     "one-shot median [us]": round(o["median_us"], 1), "one-shot p99 [us]": round(o["p99_us"], 1),
                     "one-shot / stateful": round(o["median_us"] / s["median_us"], 2),
                     "status check median [us]": round(c["median_us"], 2),
                     "statuses": ", ".join(f"{k} {n}" for k, n in sorted(rec["statuses"].items())),
                     "calls": s["calls"]})
    notes = [f"Replayed {config.t_record:g} s of each method's own 1 kHz loop per scenario, {config.passes - 1} timed "
             "passes (after one warm-up pass), stateful and one-shot interleaved in one process; CPU time of this "
             "thread per call (time.thread_time), so the per-call figures include the clock's own ~0.2 us.",
             "'status check' is AllocationProblem.checked_status on a problem with the step's B (the attainable-set "
             "test recomputed for every new B) with the claim 'solved': the cost of checking a result's status on "
             "its own, already inside both the stateful and the one-shot figures."]
    return {"tables": {"CPU time per allocator call, hover loop replayed": rows}, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
