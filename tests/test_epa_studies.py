"""The EPA studies run, follow the study protocol and report what the solvers computed."""

import json
import sys

import numpy as np
import pytest

import solvers.epa
from problems.ca_sets import thesis_example_664
from solvers import allocate
from solvers.epa import engine as epa_engine
from solvers.epa.options import EPAOptions


def test_epa_examples_tables_match_the_allocator():
    from studies import epa_examples as study

    cfg = study.Config(grid=15)
    records = [study.run_task(spec) for spec in study.tasks(cfg)]
    json.dumps(records)
    out = study.summarize(records, cfg)
    table = out["tables"]["Tables 6.1-6.3: problem (6.64)"]
    assert [row["case"] for row in table] == list(study.CASES)
    prob, v_fea, _ = thesis_example_664()
    assert table[0]["f_u(u)"] == pytest.approx(prob.cost(allocate(prob, v_fea, method="epa").u), rel=1e-9)
    exterior, gp = table[2]["iterations: exterior (gradient projection)"].rstrip(")").split(" (")
    assert int(exterior) >= 1 and int(gp) >= 1 and set(out["figures"]) == {f"exterior_path_{c}" for c in study.CASES}
    for row, record in zip(table, records):
        assert row["||Wv(Bu-v)||"] == pytest.approx(np.sqrt(record["d"]))


def test_epa_examples_frame_holds_the_feasible_polygon():
    """Fig 6.3: every vertex of the feasible region lies inside the plotted frame."""
    from studies import epa_examples as study

    record = study.run_task({"id": "table_6_1_v_fea", "grid": 9})
    figure, _ = study._figure(record, 9)
    axes = figure.axes[0]
    prob, v, _ = study._setup(record["id"])
    u0, N = study.initial_solution(prob.W, -2.0 * prob.W @ prob.up, prob.B, v)
    rng = np.random.default_rng(0)
    x = rng.uniform(-50, 50, size=(200000, 2))
    inside = x[np.all((u0 + x @ N.T >= prob.umin) & (u0 + x @ N.T <= prob.umax), axis=1)]
    (x0, x1), (y0, y1) = axes.get_xlim(), axes.get_ylim()
    assert len(inside) and inside[:, 0].min() >= x0 and inside[:, 0].max() <= x1
    assert inside[:, 1].min() >= y0 and inside[:, 1].max() <= y1


def test_epa_hotstart_study_small():
    from studies import epa_hotstart as study

    cfg = study.Config(duration=0.06, dt=0.002)
    records = [study.run_task(spec) for spec in study.tasks(cfg)]
    json.dumps(records)
    rows = study.summarize(records, cfg)["tables"]["(6.66) closed loop: EPA and EPA-HS vs WLS"]
    assert {row["method"] for row in rows} == {"epa", "epa-hs"}
    assert all(row["max |u - u_WLS|"] < 1e-3 for row in rows)


def test_epa_benchmark_study_small():
    from studies import epa_benchmark as study

    cfg = study.Config(cases=2, sizes=[[10, 5]], weights=["identity"], inequality_n=20, inequality_cases=1,
                       loop_steps=3, repeats=1, solvers=["epa"])
    records = [study.run_task(spec) for spec in study.tasks(cfg)]
    json.dumps(records)
    rows = study.summarize(records, cfg)["tables"]["solve_qp wall time per cell"]
    epa_rows = {row["cell"]: row for row in rows if row["solver"] == "epa"}
    assert set(epa_rows) == {"10x5-fea-identity", "10x5-bnd-identity", "10x5-inf-identity", "ineq20-identity"}
    assert all(row["solved"] == row["cases"] for row in epa_rows.values())
    assert np.isfinite(epa_rows["10x5-fea-identity"]["loop_median_us"])  # the loop runs on the interior cells
    assert not np.isfinite(epa_rows["10x5-bnd-identity"]["loop_median_us"])
    with pytest.raises(ValueError, match="placements"):
        list(study.tasks(study.Config(placements=["edge"])))


def test_missing_core_falls_back_to_the_reference_with_a_warning(monkeypatch):
    monkeypatch.setattr(epa_engine, "_CORE", None)
    monkeypatch.setattr(epa_engine, "_CORE_ERROR", "")
    monkeypatch.setitem(sys.modules, "solvers.epa.core", None)  # makes the import fail
    monkeypatch.delattr(solvers.epa, "core", raising=False)
    with pytest.warns(RuntimeWarning, match="NumPy reference"):
        eng = epa_engine.EPAEngine(5, 3, 0, EPAOptions())
    assert eng.core is None
    prob, v_fea, _ = thesis_example_664()
    out = eng.solve(prob.W, 1.0, np.zeros(5), prob.B, v_fea, prob.umin, prob.umax, np.zeros((0, 5)), np.zeros(0),
                    prob.B, v_fea)
    assert out.status == "solved"
    np.testing.assert_allclose(prob.B @ out.u, v_fea, atol=1e-8)


def test_epa_benchmark_judges_each_solver_against_the_reference_not_the_loosest_peer():
    """A loose solver whose 5e-5 violation buys a lower cost must not make the exact solvers 'unsolved'."""
    from studies import epa_benchmark as study

    exact, loose = 10.0, 10.0 - 5e-3
    rec = {"id": "cell", "timing": {n: {"time": [1e-5], "loop_time": [np.nan]} for n in ("exact", "loose", "wrong")},
           "results": {"exact": {"iterations": [1], "gp_iterations": [], "value": [exact], "violation": [0.0]},
                       "loose": {"iterations": [1], "gp_iterations": [], "value": [loose], "violation": [5e-5]},
                       "wrong": {"iterations": [1], "gp_iterations": [], "value": [exact * 1.01], "violation": [0.0]}},
           "reference": [exact]}
    rows = study.summarize([rec], study.Config())["tables"]["solve_qp wall time per cell"]
    solved = {row["solver"]: row["solved"] for row in rows}
    assert solved == {"exact": 1, "loose": 1, "wrong": 0}


def test_epa_benchmark_ratio_table_compares_with_the_fastest_peer_that_solved_everything():
    from studies import epa_benchmark as study

    def row(cell, solver, us, solved=4, loop=np.nan):
        return {"cell": cell, "solver": solver, "median_us": us, "solved": solved, "cases": 4, "loop_median_us": loop}

    rows = [row("a", "epa", 10.0, loop=3.0), row("a", "daqp", 8.0, solved=3), row("a", "piqp", 20.0, loop=4.0),
            row("a", "epa-wls", 1.0), row("b", "epa", 10.0), row("b", "daqp", 5.0)]
    table = {r["cell"]: r for r in study._epa_versus_best_peer(rows)}
    assert table["a"]["best_peer"] == "piqp" and table["a"]["ratio"] == 0.5 and table["a"]["epa_fastest"] == "yes"
    assert table["a"]["loop_ratio"] == 0.75
    assert table["b"]["best_peer"] == "daqp" and table["b"]["ratio"] == 2.0 and table["b"]["epa_fastest"] == "no"
