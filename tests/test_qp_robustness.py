"""The qp-robustness study: its judging on hand-made solver results, and the study end to end at a
tiny size. Nothing here asserts that the workbench's solvers are right: the study measures that."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from problems.qp_corpus import allocation_item, qp_item
from studies import qp_robustness as study
from workbench.errors import DimensionError


@pytest.mark.parametrize(("kwargs", "verdict"), [
    ({"feasible": True, "status": "solved", "passes": True}, "correct"),
    ({"feasible": True, "status": "solved", "passes": False}, "wrong_solved"),
    ({"feasible": False, "status": "solved", "passes": False}, "wrong_solved"),
    ({"feasible": True, "status": "infeasible", "passes": False}, "false_infeasible"),
    ({"feasible": True, "status": "infeasible", "passes": True}, "false_infeasible"),
    ({"feasible": False, "status": "infeasible", "passes": False}, "correct"),
    ({"feasible": True, "status": "max_iter", "passes": False}, "honest_failure"),
    ({"feasible": False, "status": "numerical_error", "passes": False}, "honest_failure"),
    ({"feasible": True, "status": "max_iter", "passes": True}, "missed_success"),
    ({"feasible": True, "status": None, "passes": False, "exception": "IndexError"}, "exception"),
    ({"feasible": True, "status": "solved", "passes": True, "timed_out": True}, "time_out"),
    ({"feasible": False, "status": "infeasible", "passes": False, "valid_output": False}, "invalid_output"),
])
def test_judge(kwargs, verdict):
    assert study.judge(**kwargs) == verdict


def test_qp_measures_accept_the_reference_and_reject_a_point_off_the_optimum():
    item = qp_item(0, 0, classes=("diagonal",), max_n=8)
    x = np.asarray(item.truth["x"])
    good = study.qp_measures(item, x, 1e-6, 1e-4)
    assert good["passes"] and good["violation"] <= 1e-6
    off = study.qp_measures(item, x + 0.1, 1e-6, 1e-4)
    assert not off["passes"]
    assert not study.qp_measures(item, np.full(item.n, np.nan), 1e-6, 1e-4)["passes"]
    assert not study.qp_measures(item, None, 1e-6, 1e-4)["passes"]


def test_allocation_measures_flag_a_u_outside_the_box_and_a_wrong_moment():
    item = allocation_item(0, 0, classes=("identity_wu",), max_k=3, max_m=6)
    outside = study.allocation_measures(item, item.umax + 1.0, 1e-6)
    assert not outside["in_box"] and not outside["passes"]
    centre = study.allocation_measures(item, 0.5 * (item.umin + item.umax), 1e-6)
    assert centre["in_box"] and not centre["passes"]  # in the box, but B u != v


def _qp_spec(solver="fake", first=0, count=15, classes=("identity", "infeasible_equalities", "unconstrained")):
    return {"kind": "qp", "solver": solver, "first": first, "count": count, "classes": list(classes), "max_n": 6,
            "options": {}, "seed": 0, "time_limit": 5.0, "max_timeouts": 2, "objective_tolerance": 1e-4,
            "residual_tolerance": 1e-6}


def _fake_solve(status, x_of):
    def solve(qp, solver="daqp", **options):
        return SimpleNamespace(status=status, x=x_of(qp))
    return solve


def test_a_solver_that_always_says_solved_is_judged_wrong_on_infeasible_and_off_optimum(monkeypatch):
    monkeypatch.setattr(study, "solve_qp", _fake_solve("solved", lambda qp: np.zeros(qp.n)))
    calls = study.run_task(_qp_spec())["calls"]
    by_class = {c["cls"]: c for c in calls}
    assert by_class["infeasible_equalities"]["verdict"] == "wrong_solved"
    assert by_class["identity"]["verdict"] == "wrong_solved"  # x = 0 is not the optimum
    assert by_class["unconstrained"]["verdict"] == "wrong_solved"


def test_a_solver_that_always_says_infeasible_is_judged_false_infeasible(monkeypatch):
    monkeypatch.setattr(study, "solve_qp", _fake_solve("infeasible", lambda qp: None))
    calls = study.run_task(_qp_spec())["calls"]
    verdicts = {c["cls"]: c["verdict"] for c in calls}
    assert verdicts == {"identity": "false_infeasible", "infeasible_equalities": "correct",
                        "unconstrained": "false_infeasible"}


def test_an_exact_solver_is_judged_correct_and_exceptions_are_recorded(monkeypatch):
    items = {item.id: item for item in study._qp_chunk(0, 0, 15, ("identity", "infeasible_equalities",
                                                                  "unconstrained"), 6)}
    solutions = iter(item.truth for item in items.values())

    def exact(qp, solver="daqp", **options):
        if qp.n == 3 and np.array_equal(qp.H, np.diag([2.0, 1.0, 3.0])):  # the warm-up problem
            return SimpleNamespace(status="solved", x=np.zeros(3))
        truth = next(solutions)
        if not truth["feasible"]:
            raise IndexError("out of bounds")
        return SimpleNamespace(status="solved", x=np.asarray(truth["x"]))

    monkeypatch.setattr(study, "solve_qp", exact)
    calls = study.run_task(_qp_spec())["calls"]
    for call in calls:
        if call["feasible"]:
            assert call["verdict"] == "correct"
        else:
            assert (call["verdict"], call["exception"], call["named"]) == ("exception", "IndexError", False)


def test_allocation_judging_with_fake_methods(monkeypatch):
    spec = {"kind": "allocation", "solver": "fake", "first": 0, "count": 14, "classes": ["identity_wu", "huge_v"],
            "max_k": 3, "max_m": 6, "options": {}, "size_limit": None, "seed": 0, "time_limit": 5.0,
            "max_timeouts": 2, "objective_tolerance": 1e-4, "residual_tolerance": 1e-6}

    def centre_solved(prob, v, method="wls", **options):
        return SimpleNamespace(status="solved", u=0.5 * (prob.umin + prob.umax))

    monkeypatch.setattr(study, "allocate", centre_solved)
    verdicts = {c["verdict"] for c in study.run_task(spec)["calls"]}
    assert verdicts == {"wrong_solved"}  # the centre misses v, attainable (identity_wu) or not (huge_v)

    def named_error(prob, v, method="wls", **options):
        raise DimensionError("v: bad")

    monkeypatch.setattr(study, "allocate", named_error)
    calls = study.run_task(spec)["calls"]
    assert {(c["verdict"], c["named"]) for c in calls} == {("exception", True)}


def test_inexact_allocations_are_counted_and_judged_honest_failures(monkeypatch):
    spec = {"kind": "allocation", "solver": "fake", "first": 0, "count": 14, "classes": ["identity_wu", "huge_v"],
            "max_k": 3, "max_m": 6, "options": {}, "size_limit": None, "seed": 0, "time_limit": 5.0,
            "max_timeouts": 2, "objective_tolerance": 1e-4, "residual_tolerance": 1e-6, "certify_with_lp": True}
    seen = []

    def centre_inexact(prob, v, method="wls", **options):
        seen.append(prob.certify_with_lp)
        return SimpleNamespace(status="inexact", u=0.5 * (prob.umin + prob.umax))

    monkeypatch.setattr(study, "allocate", centre_inexact)
    calls = study.run_task(spec)["calls"]
    assert {c["verdict"] for c in calls} == {"honest_failure"}
    assert seen.count(True) == len(calls)  # every corpus problem was built with the option (not the warm-up's)
    (row,) = study._summary_table({"fake": [{**c, "wall": 0.0} for c in calls]}, "method")
    assert row["inexact"] == row["judged"] > 0 and row["false infeasible"] == row["wrong solved"] == 0


def test_a_session_that_returns_nan_after_updates_is_judged_wrong(monkeypatch):
    class NaNAfterUpdates:
        def __init__(self, solver, qp, **options):
            self.qp, self.updated = qp, False

        def update(self, **fields):
            self.updated = True

        def solve(self):
            x = np.full(self.qp.n, np.nan) if self.updated else np.zeros(self.qp.n)
            return SimpleNamespace(status="solved", x=x)

    monkeypatch.setattr(study, "QPSolver", NaNAfterUpdates)
    spec = {**_qp_spec(count=2), "kind": "session", "length": 3}
    calls = study.run_task(spec)["calls"]
    assert len(calls) == 6
    after_updates = [c for c in calls if not c["item"].endswith(".0")]
    assert {(c["verdict"], c["finite"]) for c in after_updates} <= {("wrong_solved", False)}


def test_malformed_outcomes_are_classified():
    assert study._malformed_outcome(DimensionError("x"), None)["outcome"] == "named"
    assert study._malformed_outcome(TypeError("x"), None)["outcome"] == "plain"
    assert study._malformed_outcome(AttributeError("x"), None)["outcome"] == "unrelated"
    assert study._malformed_outcome(None, SimpleNamespace(status="solved"))["outcome"] == "accepted"


def test_study_end_to_end_at_a_tiny_size():
    config = study.Config(qp_problems=4, allocation_problems=3, problems_per_task=2, max_n=4, max_k=2, max_m=4,
                          sequences=1, sequence_length=3, solvers=["clarabel"], methods=["wls"],
                          qp_classes=["identity", "infeasible_inequalities"],
                          allocation_classes=["identity_wu", "unattainable", "huge_v"])
    specs = list(study.tasks(config))
    assert [s["id"] for s in specs] == ["qp/clarabel/00000", "qp-presolve-off/clarabel/00000", "qp/clarabel/00002",
                                        "qp-presolve-off/clarabel/00002", "session/clarabel/00000",
                                        "allocation/wls/00000", "allocation/wls/00002", "malformed"]
    records = [study.run_task(spec) for spec in specs]
    summary = study.summarize(records, config)
    tables = summary["tables"]
    (qp_row,) = tables["QP backends"]
    assert qp_row["solver"] == "clarabel" and qp_row["calls"] == 4
    (alloc_row,) = tables["Allocation methods"]
    assert alloc_row["method"] == "wls" and alloc_row["calls"] == 3 and "inexact" in alloc_row
    for row in (qp_row, alloc_row):
        counted = sum(row[k] for k in ("wrong solved", "false infeasible", "missed success", "invalid output",
                                       "exceptions (named)", "exceptions (other)", "time-outs"))
        assert 0 <= counted <= row["judged"]
    (presolve_row,) = tables["QP backends with the presolve on and off (one-shot)"]
    assert presolve_row["default"] == "on" and presolve_row["success % (on)"] == qp_row["success %"]
    (session_row,) = tables["QP sessions (QPSolver with updates)"]
    assert session_row["calls"] == 3
    inputs = {row["input"] for row in tables["Malformed input"]}
    assert {"solve_qp(qp, 42)", "complex v", "B of shape (0, 3)"} <= inputs
    assert {row["class"] for row in tables["QP backends: correct status % by problem class"]} == {
        "identity", "infeasible_inequalities"}
    assert "verdicts" in summary["figures"]


def test_config_checks():
    with pytest.raises(ValueError, match="problems_per_task"):
        list(study.tasks(study.Config(problems_per_task=0)))
    with pytest.raises(ValueError, match="time_limit"):
        list(study.tasks(study.Config(time_limit=0.0)))


@pytest.mark.parametrize("name", ["qp-robustness-medium.toml", "qp-robustness-full.toml"])
def test_shipped_configs_load(name):
    from pathlib import Path

    from workbench.runner import build_config, load_study

    config = build_config(load_study("qp-robustness"), Path(study.__file__).parent / "configs" / name)
    assert config.qp_problems >= 450 and config.max_n == 60 and (config.max_k, config.max_m) == (10, 20)
    assert config.time_limit > 0
