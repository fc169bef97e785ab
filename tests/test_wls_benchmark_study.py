"""Smoke test of studies.allocation_benchmark (the study protocol, not the timings)."""

import json

from studies import allocation_benchmark as study


def test_study_protocol_small_run():
    config = study.Config(cases=1, repeats=2, methods=("wls", "sls", "ip", "no_such_module_yet"))
    study.ALLOCATORS["no_such_module_yet"] = "solvers.not_written:fn"  # a method another helper owes
    try:
        specs = list(study.tasks(config))
        assert len({s["id"] for s in specs}) == len(specs) == 12
        records = [study.run_task(s) for s in specs]
        again = [study.run_task(s) for s in specs]
    finally:
        del study.ALLOCATORS["no_such_module_yet"]
    json.dumps(records)
    strip = lambda rec: {k: v for k, v in rec.items() if k != "timing"}  # noqa: E731
    assert [strip(r) for r in records] == [strip(r) for r in again]  # deterministic apart from timing
    skipped = [r for r in records if r["skipped"]]
    assert {r["method"] for r in skipped} == {"no_such_module_yet"}
    summary = study.summarize(records, config)
    rows = summary["tables"]["allocation methods: time and allocation error"]
    assert {(r["set"], r["method"]) for r in rows} == {(s, m) for s in study.SETS for m in ("wls", "sls", "ip")}
    for row in rows:
        assert row["max box violation"] == 0.0
        expected = "1/0/2/0/0" if row["set"] == "example_664" else "1/0/1/0/0"
        if row["set"] == "hover" and row["method"] != "sls":  # gamma = 1e6 misses the hover's v by 1e-4 of its scale
            expected = "0/1/1/0/0"
        assert row["solved / inexact / infeasible / max_iter / failed"] == expected
    thesis = summary["tables"]["iterations on (6.64): ours vs Tables 6.1-6.3"]
    assert [r["ours"] for r in thesis if r["method"] == "wls"] == [3, 4, 6] == [
        r["thesis"] for r in thesis if r["method"] == "wls"]
    assert any("no_such_module_yet" in note for note in summary["notes"])
    fig, plotted = summary["figures"]["allocation_time"]
    assert len(plotted) == len(rows)
