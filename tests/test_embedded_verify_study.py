"""The embedded-verify study at a tiny size: tasks, run_task, summarize."""

from __future__ import annotations

import pytest

from studies import embedded_verify as study


def test_embedded_verify_tiny_run():
    config = study.Config(methods=["epa"], sizes=[[4, 3]], kinds=["boundary", "unattainable"],
                          precisions=["double", "float"], problems=6, chunk=3, timed=2, hover_seconds=0.0)
    specs = list(study.tasks(config))
    assert len(specs) == 2 * 2
    records = [study.run_task(spec) for spec in specs]
    for r in records:
        assert [c["precision"] for c in r["cells"]] == ["double", "float"]
        for cell in r["cells"]:
            assert cell["problems"] == 3 and cell["same_status"] == 3 and cell["within"] == 3
        assert len(r["c_time"]) == 2 and all(t > 0 for t in r["c_time"])
    out = study.summarize(records, config)
    agreement = out["tables"]["Agreement of the C and Python allocators"]
    assert {row["problems"] for row in agreement} == {6} and len(agreement) == 4
    assert any("EPA at 4 x 3" in note for note in out["notes"])


@pytest.mark.slow  # generates and compiles the hover model's C (about 10 s of CPU)
def test_hover_controller_in_c_follows_the_python_loop():
    """The C hover_step (generated B_u(x) and a(x), LQR, C EPA) against the same loop in Python."""
    spec = next(s for s in study.tasks(study.Config(hover_seconds=0.6)) if s.get("hover"))
    record = study.run_task(spec)
    assert record["max_deviation"] < 1e-7
    assert record["c_step_us"] > 0
    assert 0 in record["statuses"]
    out = study.summarize([record], study.Config(hover_seconds=0.6))
    assert "hover_closed_loop" in out["figures"]
