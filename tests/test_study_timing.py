"""The benchmarks' timing method (studies.timing): every call once per round, in turn."""

import pytest

from studies.timing import describe, timed_in_turn
from workbench.errors import InvalidValueError


def test_calls_run_in_turn_and_each_time_is_the_median_of_its_rounds():
    order = []
    calls = [lambda i=i: order.append(i) or i * 10 for i in range(3)]
    results, times = timed_in_turn(calls, repeats=3)
    assert results == [0, 10, 20]  # the first round's results
    assert order == [0, 1, 2] * 3  # no call follows itself
    assert len(times) == 3 and all(t >= 0 for t in times)


def test_a_slow_round_does_not_move_the_median(monkeypatch):
    """A fake clock: the call's second round takes 20 ms, the others 1 ms; the median is 1 ms."""
    from studies import timing

    ticks = iter([0.0, 0.001, 1.0, 1.020, 2.0, 2.001])
    monkeypatch.setattr(timing.time, "perf_counter", lambda: next(ticks))
    _, (t,) = timed_in_turn([lambda: None], repeats=3)
    assert t == pytest.approx(0.001)


@pytest.mark.parametrize("repeats", [0, -1, 1.5])
def test_repeats_must_be_a_positive_integer(repeats):
    with pytest.raises(InvalidValueError, match="repeats"):
        timed_in_turn([lambda: None], repeats)


def test_description_says_what_is_inside_the_timer():
    assert "perf_counter" in describe(1) and "once" in describe(1)
    assert "3 rounds" in describe(3)
