"""The embedded-verify study at a tiny size: tasks, run_task, summarize."""

from __future__ import annotations

from studies import embedded_verify as study


def test_embedded_verify_tiny_run():
    config = study.Config(methods=["epa", "rpinv"], sizes=[[4, 3]], kinds=["boundary", "unattainable"],
                          precisions=["double", "float"], problems=6, chunk=3, timed=2)
    specs = list(study.tasks(config))
    assert len(specs) == 2 * 2 * 2 * 2
    records = [study.run_task(spec) for spec in specs]
    for r in records:
        assert r["problems"] == 3 and r["same_status"] == 3 and r["within"] == 3
        assert len(r["c_time"]) == 2 and all(t > 0 for t in r["c_time"])
    out = study.summarize(records, config)
    agreement = out["tables"]["Agreement of the C and Python allocators"]
    assert {row["problems"] for row in agreement} == {6}
    assert any("EPA at 4 x 3" in note for note in out["notes"])
