"""The chapter 7 start-up studies at a tiny size: protocol, records, metrics and report pieces."""

from __future__ import annotations

import json

import numpy as np

from studies import hev_startup_dynamic as dynamic
from studies import hev_startup_speed as speed


def _run(module, config):
    records = [module.run_task(spec) for spec in module.tasks(config)]
    json.dumps(records)  # records are stored as JSON
    return records, module.summarize(records, config)


def test_speed_study_short_run_before_lock_up():
    config = speed.Config(t_end=0.4, t_start=0.1, t_ramp=0.2, scenarios=["acceleration"], log_every=10)
    records, summary = _run(speed, config)
    assert {r["method"] for r in records} == {"wpinv", "modified-da"}
    for rec in records:
        assert rec["finite"] and rec["status"] == "ok" and rec["command_violation"] == 0.0
        assert rec["t_lock"] is None and not rec["locked_at_end"]  # 0.3 s of start-up is too short
        assert rec["slip_energy"] > 0 and rec["peak_jerk"] >= rec["peak_jerk_window"] > 0
    rows = summary["tables"]["Start-up metrics (section 7.1)"]
    assert len(rows) == 2 and rows[0]["lock-up at [s]"] == "n/a"
    assert set(summary["figures"]) == {"startup-wpinv-acceleration", "startup-modified-da-acceleration",
                                       "teff-acceleration"}
    assert "did not reach lock-up" in " ".join(summary["notes"])


def test_speed_study_default_run_locks_and_reports_the_comparison():
    """The default scenario of Fig 7.1 to lock-up: modified DA locks near the thesis' 1.8 s."""
    config = speed.Config(t_end=1.9, scenarios=["constant"], log_every=50)
    (wp, rec), summary = _run(speed, config)
    assert rec["method"] == "modified-da" and wp["method"] == "wpinv"
    assert rec["locked_at_end"] and abs(rec["t_lock"] - speed.THESIS_LOCK_DA) < 0.1
    for r in (wp, rec):
        assert r["mode_changes"] <= 2 and r["command_violation"] == 0.0
        assert 0 < r["teff_step_at_lock"] < 0.5  # N m: the slip torque meets (1.9) at the lock
    # the thesis (7.1.2): slightly longer start-up, smaller torque jerks, much smoother clutch torque
    assert wp["startup_duration"] < rec["startup_duration"] < wp["startup_duration"] + 0.1
    assert rec["peak_jerk"] < wp["peak_jerk"] and rec["peak_jerk_window"] < wp["peak_jerk_window"]
    assert rec["clutch_torque_peak_rate"] < wp["clutch_torque_peak_rate"]
    # the driver's demand is J2 r2' + k2 r2 = 50 N m for a constant 100 rad/s
    np.testing.assert_allclose(rec["demand"], 50.0)
    (ratios,) = summary["tables"]["Modified DA against WPINV"]
    assert ratios["peak jerk DA / WPINV"] < 1 and ratios["peak clutch torque rate DA / WPINV"] < 1


def test_dynamic_study_short_runs_both_references():
    config = dynamic.Config(t_end=0.5, t_start=0.2, t_vary=0.1, log_every=10)
    records, summary = _run(dynamic, config)
    assert [r["scenario"] for r in records] == ["constant", "variable"]
    for rec in records:
        assert rec["finite"] and rec["command_violation"] == 0.0 and rec["t_lock"] is None
    assert records[0]["teff_rms_deviation"] < records[1]["teff_rms_deviation"]  # the sine is harder to follow
    (rows,) = summary["tables"].values()
    assert len(rows) == 2 and set(summary["figures"]) == {"dynamic-constant", "dynamic-variable"}
    assert "no lock-up within t_end" in summary["notes"][1]


def test_a_diverged_run_is_reported_as_such():
    rec = {"status": "diverged", "finite": False, "t_sync": None, "t_lock": None, "startup_duration": None,
           "locked_at_end": False, "teff_peak_deviation": 1.0, "teff_rms_deviation": 1.0, "peak_jerk": 1.0,
           "peak_jerk_window": 1.0, "clutch_torque_variation": 1.0, "clutch_torque_peak_rate": 1.0,
           "slip_energy": 1.0, "mode_changes": 0, "command_violation": 0.0}
    row = speed.metric_row(rec)
    assert row["status"] == "diverged" and row["lock-up at [s]"] == "n/a"
    other = {**rec, "status": "ok", "finite": True, "t_sync": 1.7, "t_lock": 1.8, "startup_duration": 0.8}
    by = {("modified-da", "constant"): rec, ("wpinv", "constant"): other}
    assert "diverged" in speed._agreement(by)[0]
