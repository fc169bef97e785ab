"""workbench.runner: discovery, configuration, executors, resume (the toy study as the subject)."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import dataclass, field

import pytest

from workbench.errors import UnknownNameError
from workbench.runner import (
    ConfigError,
    RunnerError,
    Study,
    build_config,
    config_from_dict,
    config_to_dict,
    discover_studies,
    load_study,
    run_study,
)
from workbench.store import DB_NAME, Store


def without_timing(records):
    return [(tid, {k: v for k, v in rec.items() if k != "timing"}) for tid, rec in records]


def stored(directory):
    with Store.open(directory) as store:
        return store.records()


@pytest.fixture(scope="module")
def toy():
    return load_study("toy")


@pytest.fixture(scope="module")
def toy_serial(tmp_path_factory, toy):
    """An uninterrupted serial run of 12 toy tasks (the reference for the other executors)."""
    out = tmp_path_factory.mktemp("serial")
    run_study(toy, build_config(toy, overrides=["tasks=12", "samples=500"]), out, workers=1, progress=False)
    return stored(out)


# --- discovery ----------------------------------------------------------------------------------------


def test_studies_are_found_through_entry_points():
    studies = discover_studies()
    assert studies["toy"] == "studies.toy" and studies["qp-solvers"] == "studies.qp_solvers"


def test_unknown_study_lists_the_known_ones():
    with pytest.raises(UnknownNameError, match="unknown study 'nope'; known: .*toy"):
        load_study("nope")


# --- configuration ------------------------------------------------------------------------------------


@dataclass
class _Config:
    count: int = 1
    rate: float = 0.5
    flag: bool = False
    name: str = "a"
    sizes: list[tuple[int, int]] = field(default_factory=lambda: [(1, 2)])
    cases: int | list[int] = 3
    options: dict[str, dict[str, float]] = field(default_factory=dict)


_FAKE = Study("fake", "fake", type("M", (), {"Config": _Config, "__doc__": "A fake."}))


def test_config_layers_defaults_toml_and_set(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('count = 5\nsizes = [[3, 4], [5, 6]]\nname = "from-file"\n')
    config = build_config(_FAKE, toml, ["count=7", "rate=2", "flag=true", "name=bare", "cases=[1, 2]",
                                        "options={osqp = {eps_abs = 1e-6}}"])
    assert config == _Config(count=7, rate=2.0, flag=True, name="bare", sizes=[(3, 4), (5, 6)], cases=[1, 2],
                             options={"osqp": {"eps_abs": 1e-6}})
    assert isinstance(config.rate, float)


def test_config_survives_json_round_trip():
    config = build_config(_FAKE, None, ["sizes=[[7, 8]]", "cases=[4]"])
    assert config_from_dict(_FAKE, json.loads(json.dumps(config_to_dict(config)))) == config


@pytest.mark.parametrize("item, message", [
    ("count=abc", "config key 'count': expected int, got str 'abc'"),
    ("count=1.5", "expected int, got float"),
    ("count=true", "expected int, got bool"),
    ("flag=1", "config key 'flag': expected bool"),
    ("rate=x", "config key 'rate': expected float"),
    ("sizes=[[1, 2, 3]]", "config key 'sizes'"),
    ("sizes=[1, 2]", "config key 'sizes'"),
    ("cases=[1, 'a']", "config key 'cases'"),
    ("missing=1", "unknown config key 'missing' .*known: cases, count"),
    ("novalue", "expected KEY=VALUE"),
])
def test_bad_set_items_name_the_key(item, message):
    with pytest.raises(ConfigError, match=message):
        build_config(_FAKE, None, [item])


def test_bad_toml_file_is_reported(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("count = = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        build_config(_FAKE, bad)
    (tmp_path / "unknown.toml").write_text("colour = 1")
    with pytest.raises(ConfigError, match="unknown config key 'colour'"):
        build_config(_FAKE, tmp_path / "unknown.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        build_config(_FAKE, tmp_path / "absent.toml")


# --- executors ----------------------------------------------------------------------------------------


def test_serial_run_stores_every_task_once(toy_serial):
    assert [tid for tid, _ in toy_serial] == [f"toy-{i:05d}" for i in range(12)]
    assert all(rec["samples"] == 500 and 0 < rec["hits"] <= 500 for _, rec in toy_serial)


def test_pool_gives_the_serial_records(tmp_path, toy, toy_serial):
    run_study(toy, build_config(toy, overrides=["tasks=12", "samples=500"]), tmp_path, workers=2, progress=False)
    assert without_timing(stored(tmp_path)) == without_timing(toy_serial)
    with Store.open(tmp_path) as store:
        assert store.runs()[0]["executor"] == "pool 2"


def test_failed_tasks_are_reported_and_retried_on_resume(tmp_path, toy):
    config = build_config(toy, overrides=["tasks=4", "samples=10", "fail=[2]"])
    result = run_study(toy, config, tmp_path, workers=1, progress=False)
    assert [tid for tid, _ in result.failures] == ["toy-00002"] and "fails on purpose" in result.failures[0][1]
    assert {tid for tid, _ in stored(tmp_path)} == {"toy-00000", "toy-00001", "toy-00003"}
    with Store.open(tmp_path) as store:
        assert store.runs()[-1]["outcome"] == "failed"
    again = run_study(toy, config, tmp_path, workers=1, progress=False, resume=True)
    assert (again.skipped, again.finished, len(again.failures)) == (3, 0, 1)


def test_a_dying_worker_stops_the_run_without_hanging_and_keeps_the_finished_tasks(tmp_path, toy):
    config = build_config(toy, overrides=["tasks=6", "samples=10", "crash=[5]"])
    with pytest.raises(RunnerError, match="a worker process died"):
        run_study(toy, config, tmp_path, workers=2, progress=False)
    with Store.open(tmp_path) as store:
        assert store.runs()[-1]["outcome"] == "failed" and "toy-00005" not in store.finished_ids()


def test_duplicate_task_ids_are_a_study_error(tmp_path, monkeypatch, toy):
    monkeypatch.setattr(toy.module, "tasks", lambda config: [{"id": "x"}, {"id": "x"}])
    with pytest.raises(RunnerError, match="task id 'x' occurs twice"):
        run_study(toy, None, tmp_path / "run", workers=1, progress=False)
    assert not (tmp_path / "run").exists()  # nothing left behind: a corrected study can use the folder


# --- resume -------------------------------------------------------------------------------------------


def test_resume_skips_finished_tasks_and_refuses_a_changed_config(tmp_path, toy, toy_serial):
    config = build_config(toy, overrides=["tasks=12", "samples=500"])
    first = run_study(toy, build_config(toy, overrides=["tasks=5", "samples=500"]), tmp_path, workers=1,
                      progress=False)
    assert first.finished == 5
    with pytest.raises(RunnerError, match=r"--resume refused: the config differs .*tasks: 5 -> 12"):
        run_study(toy, config, tmp_path, workers=1, resume=True, progress=False)
    # the stored config is the run's config: resuming without one continues it unchanged
    same = run_study(toy, None, tmp_path, workers=1, resume=True, progress=False)
    assert (same.skipped, same.finished) == (5, 0)


def test_resume_needs_an_existing_run_and_new_runs_need_a_fresh_folder(tmp_path, toy):
    with pytest.raises(RunnerError, match="holds no run to resume"):
        run_study(toy, None, tmp_path / "none", resume=True, progress=False)
    run_study(toy, build_config(toy, overrides=["tasks=1"]), tmp_path, workers=1, progress=False)
    with pytest.raises(RunnerError, match="holds a run already"):
        run_study(toy, None, tmp_path, workers=1, progress=False)


def _cli(*args, **popen):
    return subprocess.Popen([sys.executable, "-m", "workbench.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **popen)


def _wait_for_records(directory, count, process, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        if (directory / DB_NAME).exists():
            try:
                with sqlite3.connect(directory / DB_NAME, timeout=1) as db:
                    if db.execute("SELECT COUNT(*) FROM records").fetchone()[0] >= count:
                        return
            except sqlite3.OperationalError:
                pass  # the schema is not there yet
        time.sleep(0.05)
    raise AssertionError("the run did not store enough records in time")


TOY_SLOW = ["--set", "tasks=30", "--set", "samples=200", "--set", "sleep=0.05"]


def test_sigkill_part_way_then_resume_gives_the_uninterrupted_task_ids(tmp_path, toy):
    out = tmp_path / "killed"
    process = _cli("run", "toy", *TOY_SLOW, "--workers", "2", "--out", str(out))
    _wait_for_records(out, 8, process)
    os.killpg(process.pid, signal.SIGKILL)  # the run and its pool workers, all at once
    process.wait()
    partial = stored(out)
    assert 8 <= len(partial) < 30
    resumed = _cli("run", "toy", *TOY_SLOW, "--workers", "2", "--out", str(out), "--resume")
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    reference = tmp_path / "reference"
    run_study(toy, build_config(toy, overrides=TOY_SLOW[1::2]), reference, workers=1, progress=False)
    final = stored(out)
    assert [tid for tid, _ in final] == [tid for tid, _ in stored(reference)]  # none lost, none twice
    assert without_timing(final) == without_timing(stored(reference))
    assert all(item in final for item in partial)  # what was stored before the kill is kept as it was


def test_ctrl_c_keeps_finished_work_and_says_how_to_resume(tmp_path):
    out = tmp_path / "interrupted"
    process = _cli("run", "toy", *TOY_SLOW, "--workers", "2", "--out", str(out))
    _wait_for_records(out, 4, process)
    os.kill(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 130
    assert "--resume" in err and "Traceback" not in err
    with Store.open(out) as store:
        assert store.runs()[-1]["outcome"] == "interrupted" and 4 <= store.count() < 30
