"""Study clutch-control (appendix C.3) at a tiny size: protocol, metrics, report, the wear comparison."""

import json

import numpy as np
import pytest

from problems.clutch import WEAR_KISS_POINTS, ClutchActuator
from problems.clutch_control import ApproachReference, PIDController, closed_loop
from studies import clutch_control
from workbench.simulate import SimulationResult


@pytest.fixture(scope="module")
def study():
    config = clutch_control.Config(controllers=["pid", "fbl1", "flatness"], wear_cases=["moderate", "high"],
                                   force_errors=[0.25], integrator_check=False, log_every=50)
    specs = list(clutch_control.tasks(config))
    return config, specs, [clutch_control.run_task(s) for s in specs]


def test_protocol_records_and_report(study):
    config, specs, records = study
    assert clutch_control.NAME == "clutch-control"
    assert [s["id"] for s in specs] == [f"{c}-{case}" for c in ("pid", "fbl1", "flatness")
                                        for case in ("moderate", "high", "force+25%")]
    json.dumps(specs), json.dumps(records)
    again = clutch_control.run_task(specs[0])
    assert {k: v for k, v in again.items() if k != "timing"} == {k: v for k, v in records[0].items() if k != "timing"}
    assert all(r["status"] == "ok" and r["finite"] for r in records)
    assert all(r["max_voltage_V"] <= 10.0 for r in records)
    out = clutch_control.summarize(records, config)
    rows = out["tables"]["Controller x case (C.3)"]
    assert len(rows) == 9 and {"RMS error [um]", "overshoot past kiss point [um]", "settling time [ms]",
                               "peak current [A]", "energy [J]"} <= set(rows[0])
    robustness = {r["controller"]: r for r in out["tables"]["Robustness to wear: errors relative to moderate wear"]}
    assert robustness["flatness-based"]["within a factor 2"]
    assert set(out["figures"]) == {f"clutch-{c}-{kind}" for c in ("pid", "fbl1", "flatness")
                                   for kind in ("wear", "force-error")}
    assert "Agreement with the thesis" in out["notes"][0]
    verdicts = out["notes"][1]
    assert "stay accurate across wear (Figs C.11-C.16): agrees" in verdicts
    assert "hits the kiss point at +25 % force (Fig C.18): does not agree" in verdicts


def test_flatness_tracks_best_and_the_pid_overshoot_grows_with_wear(study):
    _, _, records = study
    rms = {(r["controller"], r["case"]): r["rms_error_um"] for r in records}
    for case in ("moderate", "high"):
        assert rms[("flatness", case)] < min(rms[("fbl1", case)], rms[("pid", case)])
        # the PID tuned to approach as fast as the model-based controllers: below variant 1's error
        assert rms[("pid", case)] < rms[("fbl1", case)]
    # the PID's overshoot past the target grows with wear (Fig C.10: there it reaches the kiss point)
    over = {(r["controller"], r["case"]): r["overshoot_target_um"] for r in records}
    assert over[("pid", "high")] > over[("pid", "moderate")] > 0


def test_wear_cases_change_kiss_point_air_gap_and_springs():
    rows = {r["wear"]: r for r in clutch_control.wear_characteristics(["low", "moderate", "high"], 50e-6)}
    gap = {w: r["air gap at the target [mm]"] for w, r in rows.items()}
    for worse, better in (("moderate", "low"), ("high", "moderate")):
        assert rows[worse]["kiss point [mm]"] == pytest.approx(rows[better]["kiss point [mm]"] + 0.2)
        assert gap[worse] == pytest.approx(gap[better] - 0.2)
        # the elasticity and the main spring start 0.2 mm later (the same compression of the discs)
        assert rows[worse]["s2_max [mm]"] == pytest.approx(rows[better]["s2_max [mm]"] + 0.2, abs=1e-3)
        # a smaller gap: more force per ampere, a stiffer magnet, a faster unstable pole
        assert rows[worse]["dFm/di [N/A]"] > rows[better]["dFm/di [N/A]"]
        assert rows[worse]["dFm/ds1 [kN/m]"] > rows[better]["dFm/ds1 [kN/m]"]
        assert rows[worse]["unstable pole [1/s]"] > rows[better]["unstable pole [1/s]"] > 0
    # unsaturated magnet: dFm/di ~ 1/gap at the same spring force (within the spring's 10 % change)
    ratio = rows["high"]["dFm/di [N/A]"] / rows["low"]["dFm/di [N/A]"]
    assert ratio == pytest.approx(gap["low"] / gap["high"], rel=0.1)


def test_pid_linearised_loop_predicts_the_ringing_in_the_hold():
    """The least damped pole pair of the linearised PID loop is the voltage ringing of the simulated hold."""
    plant = ClutchActuator({"s_kp": WEAR_KISS_POINTS["moderate"]})
    reference = ApproachReference(WEAR_KISS_POINTS["moderate"] - 50e-6)
    pid = PIDController(plant, reference)
    poles = clutch_control.pid_closed_loop_poles(plant, reference.target, pid)
    damping, frequency = clutch_control._least_damped(poles)
    assert 0 < damping < 0.1
    res = closed_loop(plant, pid)
    hold = (res.t >= 0.12) & (res.t < 0.18)
    u = res.u[hold, 0] - res.u[hold, 0].mean()
    spectrum = np.abs(np.fft.rfft(u * np.hanning(u.size)))
    ringing = np.fft.rfftfreq(u.size, res.t[1] - res.t[0])[np.argmax(spectrum)]
    assert 2 * np.pi * ringing == pytest.approx(frequency, rel=0.1)


def test_metrics_of_a_known_trajectory():
    """Closed forms: a position that follows the reference exactly but for a plateau 20 um too high."""
    reference = ApproachReference(1.0e-3)
    t = np.arange(0, 3001) * 1e-4
    x1 = reference.derivatives(t)[:, 0].copy()
    late = (t >= 0.12) & (t < 0.14)
    x1[late] += 20e-6
    res = SimulationResult(t=t, x=np.column_stack([x1, 0 * t, np.full_like(t, 2.0)]),
                           u=np.full((t.size, 1), 1.5), y=np.zeros((t.size, 2)))
    m = clutch_control.metrics(res, reference, s_kp=1.05e-3, settle_band=10e-6)
    assert m["peak_error_um"] == pytest.approx(20.0)
    assert m["rms_error_um"] == pytest.approx(20.0 * np.sqrt(late.sum() / (t < 0.28).sum()), rel=1e-9)
    assert m["overshoot_target_um"] == pytest.approx(20.0) and not m["contact"]
    assert m["settling_time_ms"] == pytest.approx(140.0, abs=0.11)  # back inside the band at 140 ms
    assert m["energy_J"] == pytest.approx(1.5 * 2.0 * 0.3) and m["peak_current_A"] == 2.0


def test_bad_configuration():
    with pytest.raises(ValueError, match="controllers"):
        list(clutch_control.tasks(clutch_control.Config(controllers=["lqr"])))
    with pytest.raises(ValueError, match="wear_cases"):
        list(clutch_control.tasks(clutch_control.Config(wear_cases=["extreme"])))
    with pytest.raises(ValueError, match="force_errors"):
        list(clutch_control.tasks(clutch_control.Config(force_errors=[-1.0])))


def test_cli_run_at_a_tiny_size(tmp_path):
    from workbench.cli import main

    out = tmp_path / "run"
    assert main(["run", "clutch-control", "--out", str(out), "--workers", "1", "--set", 'controllers=["fbl2"]',
                 "--set", 'wear_cases=["moderate"]', "--set", "force_errors=[]"]) == 0
    report = (out / "report.md").read_text()
    assert "integrating state controller" in report and "Agreement with the thesis" in report
