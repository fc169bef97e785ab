"""The qp-overhead study: protocol (tasks, run_task, summarize) and its native baselines."""

import json

import matplotlib.figure
import numpy as np
import pytest

from problems.ca_sets import random_cases
from studies import qp_overhead as study
from workbench.qp import QPSolver, get_backend, solve_qp


def test_tasks_have_stable_unique_ids_and_are_json():
    config = study.Config()
    specs = list(study.tasks(config))
    assert len(specs) == len(config.sizes) * len(config.solvers)
    assert len({s["id"] for s in specs}) == len(specs)
    assert json.loads(json.dumps(specs)) == specs
    assert {s["cases"] for s in specs if s["solver"] == "daqp"} == {200}
    assert {s["cases"] for s in specs if s["solver"] == "cvxpy"} == {config.case_limits["cvxpy"]}


@pytest.mark.parametrize("solver", study.SOLVERS)
@pytest.mark.parametrize("form", ["equality", "wls"])
def test_native_baselines_solve_the_same_problem(solver, form):
    """The overhead is only meaningful if the native side solves the same QP as the adapter: the
    same x (same solver, same options), one-shot and after an update of v. (6.1) at gamma = 1e6 is
    ill-conditioned, so x is compared with the adapter's, not with another solver's."""
    case = next(random_cases(3, 12, 4, 1))
    qp = case.problem.to_qp(case.v, form=form)
    native = study.NATIVE[solver](get_backend(solver).defaults)
    x_ours = solve_qp(qp, solver=solver).x
    assert np.abs(native.x_of(native.oneshot(qp)) - x_ours).max() < 1e-6
    changed, new_qp, value = study._sequence(case, qp, form, 1, np.random.default_rng(0))[0]
    assert changed == ("b_eq" if form == "equality" else "g") and getattr(new_qp, changed) is value
    native.start(qp)
    native.solve()
    session = QPSolver(solver, qp)
    session.solve()
    x_new = study._UPDATE_AND_SOLVE[changed](session, value).x  # the same warm start as the native update path
    assert np.abs(x_new - x_ours).max() > 1e-6  # v moved the solution
    assert np.abs(native.x_of(native.stepper(changed)(new_qp, value)) - x_new).max() < 1e-6


def test_run_task_and_summarize_on_a_small_configuration():
    config = study.Config(cases=3, sizes=[[6, 3]], solvers=["daqp", "quadprog", "qpoases"], steps=2,
                          check_cases=2, check_repeats=2, check_block=5)
    records = [study.run_task(spec) for spec in study.tasks(config)]
    assert json.loads(json.dumps(records)) == records
    for record in records:
        assert record["solved"] == 3
        assert set(record["timing"]) >= {"solve", "setup", "ours", "native", "diff", "s_ours", "s_native"}
        assert all(v > 0 for k, v in record["timing"].items() if "diff" not in k)
    summary = study.summarize(records, config)
    assert set(summary["tables"]) == {"solve_qp: one-shot", "QPSolver: update + solve",
                                      "post-solve check: cost per closed-loop step"}
    [check] = summary["tables"]["post-solve check: cost per closed-loop step"]
    assert check["solver"] == "daqp" and check["solved"] == "10/10" and check["blocks"] == 4
    assert check["checked_us"] > 0 and check["bypassed_us"] > 0
    rows = summary["tables"]["solve_qp: one-shot"]
    assert [r["solver"] for r in rows] == ["daqp", "quadprog", "qpoases"]
    assert all(r["within limit"] in ("yes", "no") for r in rows)
    fig, data = summary["figures"]["qp_overhead_times"]
    assert isinstance(fig, matplotlib.figure.Figure) and len(data) == 6
    assert summary["notes"]


def test_the_check_a_b_compares_the_checked_and_the_bypassed_step(monkeypatch):
    """The A/B's two sides differ by the post-solve check only: the compiled check runs once per
    checked step (the warm-up pass and every checked block) and never on the bypassed side."""
    import solvers.qp.daqp as daqp_adapter

    calls = []
    real = daqp_adapter._CHECK or daqp_adapter.two_sided_check()

    def counted(address, x):
        calls.append(1)
        return real(address, x)

    monkeypatch.setattr(daqp_adapter, "_CHECK", counted)
    config = study.Config(sizes=[[6, 3]], solvers=["daqp"], check_cases=1, check_repeats=4, check_block=3)
    [spec] = study.tasks(config)
    result = study.check_ab(spec)
    assert result["blocks"] == 4 and result["steps"] == 3 and result["solved"] == 3
    assert len(calls) == 3 + 4 * 3
