"""The per-call benchmark script studies/hover_allocator_speed.py at a tiny size: it records a loop, replays
it through both paths and reports both per method."""

import json

import pytest

from studies import hover_allocator_speed as bench
from workbench.errors import InvalidValueError


def test_benchmark_records_replays_and_reports():
    cfg = bench.Config(t_record=0.05, scenarios=["square"], methods=["RPINV", "NINV"], passes=2)
    specs = list(bench.tasks(cfg))
    records = [bench.run_task(s) for s in specs]
    json.dumps(records)
    for rec in records:
        assert rec["stateful"]["calls"] == rec["one-shot"]["calls"] == 50  # one timed pass of 50 steps
        assert sum(rec["statuses"].values()) == 50
    assert records[1]["allocator"] == "NINVAllocator"
    rows = bench.summarize(records, cfg)["tables"]["CPU time per allocator call, hover loop replayed"]
    assert [row["method"] for row in rows] == ["RPINV", "NINV"]
    assert all(row["stateful median [us]"] > 0 and row["one-shot median [us]"] > 0 for row in rows)
    with pytest.raises(InvalidValueError, match="passes"):
        list(bench.tasks(bench.Config(passes=1)))
    with pytest.raises(InvalidValueError, match="TA"):
        list(bench.tasks(bench.Config(methods=["TA"])))
