"""The `workbench` command line: list, run, report, and one-line errors with exit status 2."""

import subprocess
import sys

import pytest

from workbench.cli import main
from workbench.store import DB_NAME


def _run(*args):
    result = subprocess.run([sys.executable, "-m", "workbench.cli", *args], capture_output=True, text=True,
                            timeout=120)
    return result.returncode, result.stdout, result.stderr


def test_list_shows_the_studies(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert any(line.startswith("toy ") and "demo" in line for line in out.splitlines())
    assert "qp-solvers" in out


def test_run_then_report(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "toy", "--set", "tasks=3", "--set", "samples=10", "--workers", "1", "--out", str(out)]) == 0
    assert "3 tasks run" in capsys.readouterr().out
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "report.md").read_text().startswith("# toy: report")


def test_task_failures_give_exit_status_1(tmp_path, capsys):
    code = main(["run", "toy", "--set", "tasks=2", "--set", "fail=[0]", "--workers", "1", "--out", str(tmp_path)])
    assert code == 1 and "failed" in capsys.readouterr().err


def _bad_inputs(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    existing = tmp_path / "existing"
    assert main(["run", "toy", "--set", "tasks=1", "--workers", "1", "--out", str(existing)]) == 0
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / DB_NAME).write_bytes(b"garbage" * 200)
    return {
        "unknown study": (["run", "nope"], "unknown study 'nope'"),
        "unknown key": (["run", "toy", "--set", "colour=1"], "unknown config key 'colour'"),
        "wrong type": (["run", "toy", "--set", "tasks=many"], "config key 'tasks': expected int"),
        "bad toml": (["run", "toy", "--config", str(blocker / "x.toml")], "cannot read"),
        "unreachable scheduler": (["run", "toy", "--scheduler", "tcp://127.0.0.1:9"], "unreachable"),
        "bad scheduler": (["run", "toy", "--scheduler", "local:zero"], "expected local:N"),
        "unwritable out": (["run", "toy", "--out", str(blocker / "sub")], "cannot write there"),
        "existing run": (["run", "toy", "--out", str(existing)], "holds a run already"),
        "changed config": (["run", "toy", "--out", str(existing), "--resume", "--set", "tasks=2"],
                           "config differs"),
        "resume without out": (["run", "toy", "--resume"], "--resume needs --out"),
        "bad workers": (["run", "toy", "--workers", "0", "--out", str(tmp_path / "w")], "--workers"),
        "report of nothing": (["report", str(tmp_path / "nothing")], "no results database"),
        "corrupt database": (["report", str(corrupt)], "not a readable SQLite database"),
        "corrupt on resume": (["run", "toy", "--out", str(corrupt), "--resume"], "not a readable SQLite"),
    }


def test_bad_input_gives_one_line_and_exit_status_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("workbench.runner.SCHEDULER_TIMEOUT", 1.0)
    for case, (argv, message) in _bad_inputs(tmp_path).items():
        capsys.readouterr()
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, case
        assert err.count("\n") == 1 and err.startswith("workbench: error: ") and message in err, (case, err)


@pytest.mark.parametrize("argv", [["run", "nope"], ["run", "toy", "--set", "tasks=x"], ["run", "toy", "--workers", "x"],
                                  ["run"], ["report"]])
def test_bad_input_from_the_shell_has_no_traceback(argv):
    code, _, err = _run(*argv)
    assert code == 2 and "Traceback" not in err and err.count("\n") == 1
