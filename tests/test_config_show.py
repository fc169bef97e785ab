"""Config values checked before any task runs; `workbench show`; shipped configs found by name."""

import pytest

from workbench.cli import main
from workbench.runner import ConfigError, build_config, load_study, resolve_config_file


@pytest.mark.parametrize("override, words", [
    ("tasks=-3", "below the minimum"),
    ("sleep=-1.0", "below the minimum"),
    ("fail=[-1]", "below the minimum"),
    ("fail=[70]", "do not exist"),          # the study's own validate()
])
def test_out_of_range_values_are_refused_with_one_line(override, words, tmp_path, capsys):
    code = main(["run", "toy", "--set", override, "--workers", "1", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()          # refused before the folder is touched


def test_values_in_range_pass_and_reach_the_config():
    config = build_config(load_study("toy"), overrides=["tasks=3", "fail=[2]"])
    assert config.tasks == 3 and config.fail == [2]


def test_show_lists_keys_types_defaults_meanings_and_shipped_configs(capsys):
    assert main(["show", "toy"]) == 0
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if line.startswith("samples "))
    assert "int" in line and "10000" in line and "random points per task" in line and ">= 0" in line
    assert "shipped configs" in out and "toy.toml" in out


def test_a_shipped_config_is_found_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                      # not the checkout
    study = load_study("qp-solvers")
    path = resolve_config_file(study, "thesis")
    assert path.name == "qp-solvers-thesis.toml" and path.is_file()
    assert resolve_config_file(load_study("toy"), "toy").name == "toy.toml"
    with pytest.raises(ConfigError, match="shipped: medium, thesis"):
        resolve_config_file(study, "nonexistent")


def test_list_prints_whole_first_sentences(capsys):
    assert main(["list"]) == 0
    for line in capsys.readouterr().out.splitlines():
        name, summary = line.split(None, 1)
        assert summary.rstrip().endswith((".", ")", "?")) and not summary.startswith(name + ":"), line


@pytest.mark.parametrize("override, words", [
    ("cases=-3", "below the minimum"),
    ("cases=0", "below the minimum"),
    ("tolerance=-1", "positive number"),
    ('wu=["weird"]', "is not one of"),
    ("solver_options={osqp={bogus=1}}", "osqp refuses"),
    ('solvers=["nosuch"]', "not available"),
    ("sizes=[[5, 5]]", "m > k >= 1"),
])
def test_qp_solvers_refuses_bad_values_before_any_task(override, words, tmp_path, capsys):
    code = main(["run", "qp-solvers", "--set", override, "--workers", "1", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "run").exists()


def test_qp_solvers_accepts_its_shipped_configs():
    study = load_study("qp-solvers")
    for name in ("medium", "thesis"):
        build_config(study, resolve_config_file(study, name))
