"""The timing method of the solver benchmarks (qp-solvers, epa-benchmark): new problems, in turn.

A solver that meets the same data twice in a row may reuse what it computed the first time (EPA keeps
the factorisation of an unchanged H; caches stay warm), so repeating one problem measures a hot start,
not a new problem. :func:`timed_in_turn` therefore runs every call of a task once per round, in a fixed
order (problem by problem, every solver on a problem before the next problem), and reports per call the
median of its ``repeats`` rounds: no call directly follows itself. Each time is ``time.perf_counter()``
around the call alone; building the problem and judging the answer stay outside the timer.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

from workbench.errors import InvalidValueError

T = TypeVar("T")


def timed_in_turn(calls: Sequence[Callable[[], T]], repeats: int = 1) -> tuple[list[T], list[float]]:
    """(first-round result of each call, median wall seconds of each call over ``repeats`` rounds)."""
    if not isinstance(repeats, int) or repeats < 1:
        raise InvalidValueError(f"repeats: expected an integer >= 1, got {repeats!r}")
    results: list[T] = []
    times: list[list[float]] = [[] for _ in calls]
    for round_index in range(repeats):
        for i, call in enumerate(calls):
            start = time.perf_counter()
            out = call()
            times[i].append(time.perf_counter() - start)
            if round_index == 0:
                results.append(out)
    return results, [statistics.median(t) for t in times]


def describe(repeats: int) -> str:
    """One sentence for a report: how its times were taken."""
    rounds = ("once" if repeats == 1 else
              f"in {repeats} rounds (median per call; each round runs every solver on every problem of the task "
              "in turn, so no solver meets the same data twice in a row)")
    return (f"Each time is `time.perf_counter()` around one call, taken {rounds}; building the problem "
            "and judging the answer are outside the timer.")
