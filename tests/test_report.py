"""workbench.report: report.md, PNG figures and CSV data, re-rendered from the store."""

import csv

import pytest

from workbench.report import markdown_table, render_report, write_atomic
from workbench.runner import build_config, load_study, run_study
from workbench.store import DB_NAME, Store


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    toy = load_study("toy")
    out = tmp_path_factory.mktemp("toy")
    run_study(toy, build_config(toy, overrides=["tasks=6", "samples=300"]), out, workers=1, progress=False)
    return out


def _files(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.name != DB_NAME and
            not p.name.startswith(DB_NAME)}


def test_report_has_the_tables_figures_and_csv(toy_run):
    text = (toy_run / "report.md").read_text()
    assert text.startswith("# toy: report")
    assert "tasks stored: 6 of 6" in text and "| tasks | draws | estimate | error |" in text
    assert "![convergence](convergence.png)" in text and "[convergence.csv](convergence.csv)" in text
    assert (toy_run / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((toy_run / "convergence.csv").open()))
    assert [int(r["tasks"]) for r in rows] == list(range(1, 7))
    with Store.open(toy_run) as store:
        hits = sum(rec["hits"] for _, rec in store.records())
    assert float(rows[-1]["estimate"]) == pytest.approx(4 * hits / 1800)


def test_rerendering_reproduces_the_report_byte_for_byte(toy_run):
    before = _files(toy_run)
    for name in before:
        (toy_run / name).unlink()
    render_report(toy_run)
    assert _files(toy_run) == before


def test_partial_run_renders_a_partial_report(tmp_path):
    toy = load_study("toy")
    run_study(toy, build_config(toy, overrides=["tasks=3", "samples=10", "fail=[1]"]), tmp_path, workers=1,
              progress=False)
    assert "tasks stored: 2 of 3 (**partial**" in (tmp_path / "report.md").read_text()


def test_markdown_table_formats_values():
    text = markdown_table([{"a": 1.23456789, "b": None}, {"a": "x|y", "c": True}])
    assert text.splitlines() == ["| a | b | c |", "|---|---|---|", "| 1.235 | - | - |", "| x\\|y | - | yes |"]
    assert markdown_table([]) == "(no rows)\n"


def test_atomic_write_replaces_and_leaves_no_temporary_files(tmp_path):
    target = tmp_path / "f.txt"
    write_atomic(target, b"one")
    write_atomic(target, b"two")
    assert target.read_bytes() == b"two" and [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_rendering_does_not_regenerate_the_tasks(toy_run, monkeypatch):
    """A head node without the study's solvers can render: tasks() is not called."""
    before = (toy_run / "report.md").read_bytes()
    toy = load_study("toy")
    monkeypatch.setattr(toy.module, "tasks", lambda config: (_ for _ in ()).throw(RuntimeError("no tasks here")))
    render_report(toy_run)
    assert (toy_run / "report.md").read_bytes() == before


def test_write_atomic_respects_the_umask(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        target = tmp_path / "report.md"
        write_atomic(target, b"text")
        assert stat.S_IMODE(target.stat().st_mode) == 0o644
        os.umask(0o077)
        write_atomic(target, b"text again")
        assert stat.S_IMODE(target.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_a_bar_in_a_column_name_is_escaped():
    text = markdown_table([{"|Bu - v|": 1.0, "b": 2}])
    assert text.splitlines()[0] == "| \\|Bu - v\\| | b |"
