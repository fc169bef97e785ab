"""The qp-solvers study (section 6.5): cases, the 6.5.1 criterion, records across executors, summary.

The study runs every *registered* solver; so that these tests do not depend on which adapters are
installed, they register test backends (quadprog, exact; the same answer moved by a small or a large
offset; one that raises). Pool and Dask workers are fresh interpreters, so the backends reach them
through a ``sitecustomize`` module on PYTHONPATH (:func:`registered_everywhere`).
"""

import contextlib
import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
import quadprog

from problems.ca_sets import random_cases
from workbench.qp import Capabilities, ResolveSession, Solution, available_solvers, register_solver, solve_qp
from workbench.runner import ConfigError, build_config, load_study, run_study
from workbench.store import Store

TEST_SOLVERS = ["qpref", "qpclose", "qpoff", "qpbroken"]
TINY = ["sizes=[[6, 3], [12, 6]]", "cases=[4, 3]", "cases_per_task=3", "nullspace_m=[27, 30]", "nullspace_cases=2",
        "inequality_cases=2", "inequality_m=20", "inequality_rows=15", f"solvers={TEST_SOLVERS}", "methods=[]"]


class QuadprogBackend:
    """Goldfarb-Idnani through quadprog; ``offset`` is added to the answer (to test the criterion)."""

    capabilities = Capabilities()

    def __init__(self, name: str, offset: float = 0.0, broken: bool = False) -> None:
        self.name, self.offset, self.broken = name, offset, broken

    def version(self) -> str:
        return "test"

    def available(self):
        return True, ""

    def solve(self, qp, warm_start=None, **options):
        if self.broken:
            raise RuntimeError("broken on purpose")
        start = time.perf_counter()
        lower, upper = np.isfinite(qp.lb), np.isfinite(qp.ub)
        eye = np.eye(qp.n)
        C = np.vstack([qp.A_eq, -qp.A_in, eye[lower], -eye[upper]])
        b = np.concatenate([qp.b_eq, -qp.b_in, qp.lb[lower], -qp.ub[upper]])
        x, _, _, iterations, _, _ = quadprog.solve_qp(qp.H, -qp.g, C.T, b, qp.n_eq)
        elapsed = time.perf_counter() - start
        return Solution(x + self.offset, "solved", iterations=int(iterations[0]), solve_time=elapsed, solver=self.name,
                        qp=qp)

    def session(self, qp, **options):
        return ResolveSession(self, qp, **options)


def register_test_solvers() -> None:
    for backend in (QuadprogBackend("qpref"), QuadprogBackend("qpclose", 1e-9), QuadprogBackend("qpoff", 1e-2),
                    QuadprogBackend("qpbroken", broken=True)):
        register_solver(backend.name, backend, replace=True)


@contextlib.contextmanager
def registered_everywhere(folder: Path):
    """Register the test solvers here and in every Python started inside the block."""
    register_test_solvers()
    (folder / "sitecustomize.py").write_text(
        f"import sys\nsys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from test_runner_qp_solvers import register_test_solvers\nregister_test_solvers()\n")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(folder), os.environ.get("PYTHONPATH")])))
        yield


def without_timing(records):
    return [(tid, {k: v for k, v in rec.items() if k != "timing"}) for tid, rec in records]


@pytest.fixture(scope="module")
def study():
    return load_study("qp-solvers")


@pytest.fixture(scope="module")
def solvers_everywhere(tmp_path_factory):
    with registered_everywhere(tmp_path_factory.mktemp("site")):
        yield


@pytest.fixture(scope="module")
def serial_run(study, solvers_everywhere, tmp_path_factory):
    out = tmp_path_factory.mktemp("qp-serial")
    run_study(study, build_config(study, overrides=TINY), out, workers=1, progress=False)
    with Store.open(out) as store:
        return out, store.records()


# --- cases and the criterion ----------------------------------------------------------------------


@pytest.mark.parametrize("feasible, wu, wv, up", [(True, "identity", "identity", "zero"),
                                                   (False, "dense", "dense", "random"),
                                                   (False, "diagonal", "identity", "zero")])
def test_cases_are_those_of_ca_sets_random_cases(study, feasible, wu, wv, up):
    spec = {"m": 8, "k": 3, "feasible": feasible, "wu": wu, "wv": wv, "up": up, "seed": 5, "gamma": 1e6}
    for case in random_cases(5, 8, 3, 4, feasible=feasible, wu=wu, wv=wv, up=up):
        prob, v = study.module.allocation_case(spec, case.index)
        assert np.array_equal(prob.B, case.problem.B) and np.array_equal(v, case.v)
        assert np.array_equal(prob.Wu, case.problem.Wu) and np.array_equal(prob.up, case.problem.up)


def test_judge_compares_with_the_best_admissible_solution(study):
    judge = study.module.judge
    verdict = judge({"a": (0.0, 10.0), "b": (5e-5, 10.0009), "c": (0.0, 10.002), "d": (2e-4, 1.0), "e": None},
                    1e-4)
    # d violates the constraints (and so does not set the best cost); b is within 0.01 % of a, c is not
    assert verdict == {"a": True, "b": True, "c": False, "d": False, "e": False}
    assert judge({"a": (1.0, 1.0)}, 1e-4) == {"a": False}
    assert judge({"a": (0.0, 0.0), "b": (0.0, 1e-15)}, 1e-4) == {"a": True, "b": True}


def test_measures_follow_the_definitions(study):
    (case,) = random_cases(1, 6, 3, 1, feasible=False, wv="dense")
    prob, v = case.problem, case.v
    x = prob.clip(np.linalg.lstsq(prob.B, v, rcond=None)[0])
    violation, merit = study.module.allocation_measures(prob, v, x, feasible=False)
    assert violation == 0.0 and merit == pytest.approx(float(np.sum((prob.Wv @ (prob.B @ x - v)) ** 2)))
    outside = x.copy()
    outside[0] = prob.umax[0] + 0.5 * (prob.umax[0] - prob.umin[0])
    assert study.module.allocation_measures(prob, v, outside, feasible=False)[0] == pytest.approx(0.5)


# --- runs -----------------------------------------------------------------------------------------


def test_every_cell_and_case_is_run_once(study, serial_run):
    _, records = serial_run
    config = build_config(study, overrides=TINY)
    cells = {}
    for _, rec in records:
        key = (rec["part"], rec["group"], rec["m"], rec["k"], rec["wu"])
        cells.setdefault(key, []).extend(range(rec["first"], rec["first"] + rec["count"]))
    table = {k: v for k, v in cells.items() if k[0] == "table"}
    assert len(table) == 2 * 3 * 3 and all(sorted(v) == list(range(4 if k[2] == 6 else 3)) for k, v in table.items())
    assert sorted(k[2] for k in cells if k[0] == "fig6.6") == [27, 30]
    assert {k[4] for k in cells if k[0] == "table6.7"} == set(config.wu)
    assert all(len(rec["correct"]["qpref"]) == rec["count"] for _, rec in records)


def test_criterion_counts_exact_and_near_answers_and_rejects_the_others(serial_run):
    _, records = serial_run
    for _, rec in records:
        assert all(rec["correct"]["qpref"]) and all(rec["correct"]["qpclose"]), rec["group"]
        assert not any(rec["correct"]["qpoff"]) and not any(rec["correct"]["qpbroken"])
        assert set(rec["status"]["qpbroken"]) == {"error"} and "broken on purpose" in rec["errors"]["qpbroken"]
        assert all(w > 0 for w in rec["timing"]["wall"]["qpref"])
        assert all(math.isfinite(t) for t in rec["timing"]["solve"]["qpref"])


def test_reference_solutions_agree_with_an_independent_qp_solution(study):
    """qpref (the criterion's 'best' in these tests) against cvxpy + Clarabel on cases of each group."""
    import cvxpy as cp

    register_test_solvers()
    for feasible, wv in ((True, "identity"), (False, "dense")):
        spec = {"m": 6, "k": 3, "feasible": feasible, "wu": "dense", "wv": wv, "up": "random", "seed": 1,
                "gamma": 1e6}
        prob, v = study.module.allocation_case(spec, 0)
        x = solve_qp(prob.to_qp(v, "equality" if feasible else "wls"), solver="qpref").x
        u = cp.Variable(6)
        if feasible:
            problem = cp.Problem(cp.Minimize(cp.sum_squares(prob.Wu @ (u - prob.up))),
                                 [prob.B @ u == v, u >= prob.umin, u <= prob.umax])
        else:
            problem = cp.Problem(cp.Minimize(cp.sum_squares(prob.Wu @ (u - prob.up))
                                             + prob.gamma * cp.sum_squares(prob.Wv @ (prob.B @ u - v))),
                                 [u >= prob.umin, u <= prob.umax])
        problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert np.allclose(x, u.value, atol=1e-6)


def test_pool_gives_the_serial_records(study, serial_run, tmp_path):
    _, records = serial_run
    run_study(study, build_config(study, overrides=TINY), tmp_path, workers=2, progress=False)
    with Store.open(tmp_path) as store:
        assert without_timing(store.records()) == without_timing(records)


def test_summary_has_the_table_6_4_layout(study, serial_run):
    out, records = serial_run
    config = build_config(study, overrides=TINY)
    summary = study.module.summarize([rec for _, rec in records], config)
    title = next(t for t in summary["tables"] if t.startswith("m = 6, k = 3"))
    rows = summary["tables"][title]
    assert [(r["v"], r["solver"]) for r in rows][:4] == [("feasible", s) for s in TEST_SOLVERS]
    ref = next(r for r in rows if r["solver"] == "qpref" and r["v"] == "infeasible-wv_dense")
    assert ref["Wu dense solved"] == 4 and ref["Wu dense iter"] > 0 and ref["Wu dense t [ms]"] > 0
    fastest = [min(r["Wu identity ratio"] for r in rows if r["v"] == g and r["Wu identity ratio"] is not None)
               for g in ("feasible", "infeasible-wv_identity", "infeasible-wv_dense")]
    assert fastest == [1.0, 1.0, 1.0]
    off = next(r for r in rows if r["solver"] == "qpoff" and r["v"] == "feasible")
    assert off["Wu identity solved"] == 0 and off["Wu identity t [ms]"] is None
    sgm = next(rows for t, rows in summary["tables"].items() if t.startswith("Shifted geometric mean"))
    assert next(r for r in sgm if r["solver"] == "qpref")["(12,6) solved"] == 27
    _, fig_rows = summary["figures"]["fig6.6-nullspace"]
    assert {(r["solver"], r["m"]) for r in fig_rows if r["solved"] == 2} == {("qpref", 27), ("qpref", 30),
                                                                              ("qpclose", 27), ("qpclose", 30)}
    assert "Table 6.7: m = 20, k = 0, 15 inequalities" in summary["tables"]
    assert "m = 6, k = 3" in (out / "report.md").read_text()


# --- configuration --------------------------------------------------------------------------------


def test_thesis_configuration_has_the_thesis_counts(study, solvers_everywhere):
    path = Path(__file__).parents[1] / "studies" / "configs" / "qp-solvers-thesis.toml"
    config = build_config(study, path, ["solvers=['qpref']"])
    counts = {}
    for spec in study.module.tasks(config):
        key = (spec["part"], spec["m"])
        counts[key] = counts.get(key, 0) + spec["count"]
    assert counts[("table", 10)] == counts[("table", 50)] == 9 * 8000 and counts[("table", 100)] == 9 * 5000
    assert counts[("table6.7", 500)] == 3 * 2500


def test_default_solvers_are_the_available_ones_without_cvxpy(study, monkeypatch):
    monkeypatch.setattr(study.module, "available_solvers", lambda: ["cvxpy", "daqp", "epa"])
    spec = next(iter(study.module.tasks(study.module.Config())))
    assert spec["solvers"] == ["daqp", "epa"]
    with pytest.raises(ValueError, match=r"solvers: \['nope'\] not available"):
        next(iter(study.module.tasks(study.module.Config(solvers=["nope"]))))
    with pytest.raises(ValueError, match="cases: expected one number or 3"):
        next(iter(study.module.tasks(study.module.Config(cases=[1, 2]))))


REAL = [s for s in available_solvers() if s not in ("cvxpy",) and s not in TEST_SOLVERS]


@pytest.mark.skipif(not REAL, reason="no QP adapter installed (solvers.external)")
def test_real_solvers_give_the_same_records_serially_and_in_a_pool(study, tmp_path):
    overrides = ["sizes=[[10, 5]]", "cases=4", "cases_per_task=2", "nullspace_cases=0", f"solvers={REAL}"]
    config = build_config(study, overrides=overrides)
    run_study(study, config, tmp_path / "serial", workers=1, progress=False)
    run_study(study, config, tmp_path / "pool", workers=2, progress=False)
    with Store.open(tmp_path / "serial") as a, Store.open(tmp_path / "pool") as b:
        assert without_timing(a.records()) == without_timing(b.records())
        assert any(any(rec["correct"][s]) for _, rec in a.records() for s in REAL)


@pytest.mark.skipif("epa" not in available_solvers(), reason="EPA not registered")
@pytest.mark.parametrize("wv", ["identity", "dense"])
@pytest.mark.parametrize("epa_form", ["thesis", "same"])
def test_epa_solves_the_infeasible_cells_in_the_chosen_form(study, epa_form, wv):
    spec = {"kind": "allocation", "m": 10, "k": 5, "feasible": False, "wu": "identity", "wv": wv, "up": "zero",
            "seed": 3, "gamma": 1e6, "epa_form": epa_form}
    for index in range(3):
        solve, measure = study.module._case(spec, index)
        qp, epa_solve = solve.args[0], solve.keywords["epa_solve"]
        assert qp.n_eq == 0 and (epa_solve is None) == (epa_form == "same")
        solution, error = solve("epa", {})
        assert error is None and solution.solver == "epa"
        if epa_form == "thesis":  # the allocation path: (6.2) and its infeasibility handling, Wv included
            assert solution.status == "infeasible"
        # either way EPA's u passes the 6.5.1 criterion against an independent (6.1) answer
        reference = measure(solve_qp(qp, solver="quadprog").x)
        assert study.module.judge({"reference": reference, "epa": measure(solution.x)}, 1e-4)["epa"]


def test_allocation_methods_are_rows_judged_by_the_same_criterion(study):
    """wls / fxp / ip (the thesis' WLA, FXP, IPA) run through allocate() on the cell's problem; on an
    infeasible cell wls and ip reach the (6.1) optimum of an independent solver, and EPA's iterations are
    printed as exterior (gradient projection) when it projects."""
    spec = {"kind": "allocation", "part": "table", "group": "infeasible-wv_identity", "m": 10, "k": 5,
            "feasible": False, "wu": "identity", "wv": "identity", "up": "zero", "seed": 3, "gamma": 1e6,
            "epa_form": "thesis", "solvers": ["quadprog", "epa"], "methods": ["wls", "ip", "fxp"],
            "options": {"fxp": {"max_iter": 400}}, "tolerance": 1e-4, "first": 0, "count": 3, "repeats": 2}
    rec = study.module.run_task(spec)
    assert rec["solvers"] == ["quadprog", "epa", "wls", "ip", "fxp"]
    assert all(rec["correct"]["wls"]) and all(rec["correct"]["ip"]) and all(rec["correct"]["quadprog"])
    assert all(w > 0 for w in rec["timing"]["wall"]["fxp"]) and max(rec["iterations"]["fxp"]) <= 400
    assert min(rec["gp_iterations"]["epa"]) > 0  # the thesis' way projects: (6.33) iterations are counted
    cells = study.module._pool([rec])
    stats = study.module._cell_stats(cells[("table", "infeasible-wv_identity", 10, 5, "identity")]["epa"])
    assert re.fullmatch(r"[\d.]+ \([\d.]+\)", stats["iterations"])


def test_method_options_are_checked_before_any_task(study):
    with pytest.raises(ConfigError, match="fxp refuses"):
        build_config(study, overrides=["method_options={fxp={bogus=1}}"])
    with pytest.raises(ConfigError, match="unknown methods"):
        build_config(study, overrides=["method_options={daqp={max_iter=1}}"])


def test_epa_form_is_checked(study):
    with pytest.raises(ConfigError, match="epa_form"):
        build_config(study, overrides=["epa_form='both'"])


# --- the report's verdict and notes ---------------------------------------------------------------


def test_verdict_is_the_fastest_solver_that_solved_every_case(study):
    def data(wall, correct):
        return {"wall": wall, "iterations": [1] * len(wall), "correct": correct}

    cell = {"fast_but_wrong_once": data([1e-6, 1e-6, 1e-6], [True, False, True]),
            "slow": data([4e-6, 4e-6, 5e-6], [True, True, True]),
            "middle": data([2e-6, 3e-6, 2e-6], [True, True, True])}
    (row,) = study.module._verdict_table([(("(6,3)", "feasible", "dense"), cell)], list(cell))
    assert (row["fastest"], row["next"]) == ("middle", "slow")
    assert row["ratio"] == pytest.approx(2.0) and row["t [ms]"] == pytest.approx(2e-3)
    assert row["solved every case"] == 2 and row["of solvers"] == 3
    assert "middle in 1 (median lead 2.00x" in study.module._verdict_note([row])


def test_report_gives_verdicts_failures_timing_and_plain_counts(study, serial_run):
    _, records = serial_run
    config = build_config(study, overrides=TINY)
    summary = study.module.summarize([rec for _, rec in records], config)
    verdict = next(rows for t, rows in summary["tables"].items() if t.startswith("Verdict per cell"))
    assert len(verdict) == 2 * 3 * 3 + 3  # Tables 6.4-6.6 cells and the three Table 6.7 cells
    assert all(r["fastest"] in ("qpref", "qpclose") and {r["fastest"], r["next"]} == {"qpref", "qpclose"}
               and r["ratio"] >= 1 and r["solved every case"] == 2 for r in verdict)
    titles = [t for t in summary["tables"] if t.startswith("m = ")]
    assert [t.split("solved of ")[1] for t in titles] == ["4 cases per cell", "3 cases per cell"]
    notes = summary["notes"]
    assert notes[0].startswith("Verdict:") and "over 21 cells" in notes[0]
    broken = [n for n in notes if n.startswith("qpbroken missed")]
    assert len(broken) == 3 and all("returned no solution" in n and "systematic" in n for n in broken)
    offset = next(n for n in notes if n.startswith("qpoff missed") and "(6.1)" in n)
    assert "missed 42 of 42 cases" in offset and "(12,6) infeasible-wv_dense Wu dense: 0/3" in offset
    assert not any(n.startswith(("qpref missed", "qpclose missed")) for n in notes)
    timing = next(n for n in notes if n.startswith("How the study times"))
    assert "perf_counter" in timing and "Warm-up" in timing and "untimed" in timing


def test_left_out_solvers_are_named_with_the_reason(study, monkeypatch):
    rows = [{"name": "cvxpy", "available": "yes", "reason": ""}, {"name": "daqp", "available": "yes", "reason": ""},
            {"name": "gurobi", "available": "no", "reason": "module gurobipy not found"}]
    monkeypatch.setattr(study.module, "solver_info", lambda: rows)
    note = study.module._left_out_note(["daqp"], study.module.Config())
    assert "cvxpy (left out by default as slow" in note and ">= 1 ms per solve" in note
    assert "gurobi (not installed here: module gurobipy not found)" in note and "daqp" not in note
    chosen = study.module._left_out_note(["daqp"], study.module.Config(solvers=["daqp"]))
    assert "cvxpy (not in the configured `solvers`)" in chosen
