"""The hover-mpc study at a tiny size: tasks, run_task, summarize, and the shipped configurations."""

from pathlib import Path

import numpy as np
import pytest

from studies import hover_mpc as study
from workbench.runner import build_config, load_study

CONFIGS = Path(__file__).resolve().parents[1] / "studies" / "configs"


def test_tiny_run_reports_summary_ratio_and_timing():
    config = study.Config(t_end=0.8, solvers=["epa", "daqp"], references=["square"], timing=False, horizons=[6])
    specs = list(study.tasks(config))
    ids = [s["id"] for s in specs]
    assert ids == ["c1-square-epa", "c1-square-daqp", "c1-square-epa-np6", "c1-square-epa-unpredictable",
                   "c1-square-paired"]
    records = [study.run_task(s) for s in specs]
    # the compiled-C timing task compiles for ~10 s: summarised here from a record of its shape
    records.append({"id": "c1-timing", "kind": "timing", "configuration": 1,
                    "timing": {"symbolic_s": [2e-3, 3e-3], "compiled_s": [1e-3, 4e-3], "compile_s": 9.0}})
    loops = [r for r in records if r.get("kind") not in ("timing", "paired")]
    for rec in loops:
        assert rec["status"] == "ok" and rec["steps"] == 11 and len(rec["iterations"]) == 11   # t = 0 .. 0.8 s
        assert np.all(np.isfinite(rec["e_abs_deg"]))
    assert records[2]["np"] == 6
    # the same QPs: DAQP and EPA (where it solved) apply the same inputs, so the angles agree closely
    np.testing.assert_allclose(records[0]["y_deg"], records[1]["y_deg"], atol=0.5)
    out = study.summarize(records, config)
    summary = out["tables"]["Summary: configuration x solver (closed loop)"]
    assert {row["solver"] for row in summary} == {"epa", "daqp"}
    ratio = out["tables"]["EPA (hot start) against the fastest external backend (median solve time per step)"]
    assert ratio[0]["fastest external"] == "daqp" and ratio[0]["EPA / fastest"] > 0
    timing = out["tables"]["QP data (8.104) per step: symbolic CasADi Function vs compiled C"]
    assert (timing[0]["compiled median [ms]"], timing[0]["compiled max [ms]"]) == (2.5, 4.0)
    assert "solvers-c1-square" in out["figures"]
    side = out["tables"]["EPA against the fastest external backend, side by side on the same QPs (paired steps)"]
    assert side[0]["steps"] == 11 and side[0]["max |u_EPA - u_applied| [V^2]"] < 1e-3   # the same QPs, solved alike


def test_shipped_configurations_parse():
    mod = load_study("hover-mpc")
    for name in ("hover-mpc-1.toml", "hover-mpc-2.toml", "hover-mpc-3.toml", "hover-mpc-thesis.toml"):
        config = build_config(mod, CONFIGS / name)
        assert config.t_end == 30.0 and list(study.tasks(config))


def test_peer_baseline_in_do_mpc_tracks_like_ours():
    pytest.importorskip("do_mpc")
    config = study.Config(t_end=0.3, configurations=[3], solvers=["daqp"], unpredictable=False, timing=False,
                          peer=True)
    specs = list(study.tasks(config))
    assert [s["solver"] for s in specs] == ["daqp", "do-mpc"]
    ours, peer = (study.run_task(s) for s in specs)
    assert peer["steps"] == 3 and peer["infeasible_steps"] == 0
    # the same configuration: the first inputs (and so the angles over 0.3 s) nearly agree
    np.testing.assert_allclose(peer["y_deg"], ours["y_deg"], atol=0.5)
