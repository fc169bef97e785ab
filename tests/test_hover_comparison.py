"""Study hover-comparison (section 8.6, Table 8.10): CA vs LQR vs MPC on one plant and one reference set."""

import json

import numpy as np
import pytest

from problems.hover import Hover
from problems.hover_control import LoopLog, closed_loop
from studies import hover_comparison as hc
from studies import hover_lqr


@pytest.fixture(scope="module")
def run():
    cfg = hc.Config(t_end=0.4, log_every=1)
    specs = list(hc.tasks(cfg))
    return cfg, specs, [hc.run_task(s) for s in specs]


def test_every_controller_runs_within_the_voltage_limits(run):
    cfg, specs, records = run
    assert hc.NAME == "hover-comparison"
    assert [s["id"] for s in specs] == [f"{r}-{c}" for r in ("sine", "square") for c in ("CA", "LQR", "MPC")]
    json.dumps(specs), json.dumps(records)
    for rec in records:
        U = np.asarray(rec["U"])
        assert rec["steps"] == 400 and not rec["diverged"], rec["id"]
        assert np.isfinite(U).all() and np.isfinite(rec["y_deg"]).all() and np.isfinite(rec["e_abs_deg"]).all()
        assert U.min() >= 0.0 and U.max() <= 4.0, rec["id"]
        assert rec["non_finite_voltages"] == 0
        assert rec["timing"]["median_us"] > 0


def test_mpc_input_is_held_over_its_sample_time(run):
    _, _, records = run
    rec = next(r for r in records if r["controller"] == "MPC")
    U = np.asarray(rec["U"])                       # log_every = 1: one row per 1 ms step, Ts = 80 ms
    for block in range(0, 400, 80):
        np.testing.assert_array_equal(U[block:block + 80], np.broadcast_to(U[block], (80, 4)))
    assert not np.array_equal(U[0], U[80])
    assert rec["timing"]["samples"] == 5 and rec["mpc_steps"] == 5


def test_summary_has_the_three_controllers_and_a_figure_per_reference(run):
    cfg, _, records = run
    out = hc.summarize(records, cfg)
    table = out["tables"]["Table 8.10 analogue: the thesis' criteria with measured values"]
    labels = {"CA (ERPINV13)", "LQR", "MPC (config 1, EPA)"}
    assert labels <= set(table[0])
    assert [r["criterion"] for r in table][:4] == list(hc.THESIS_TABLE_8_10)
    assert len(out["tables"]["Per controller and reference: tracking, effort, computation"]) == 6
    assert set(out["figures"]) == {"angles-sine", "angles-square"}
    fig, data = out["figures"]["angles-sine"]
    assert [ax.get_ylabel() for ax in fig.axes] == ["phi [deg]", "theta [deg]", "psi [deg]"]
    assert len(fig.axes[0].get_legend().get_texts()) == 4          # three controllers and the reference
    assert any("Performance, sine" in n for n in out["notes"])


def test_tracking_error_and_effort_against_closed_forms():
    """Synthetic log over two full periods: phi = r + A sin -> e_abs = 2 A / pi; theta offset c -> c; psi 0.
    Motor 1 at 2 V; motor 2 at 4 V for a quarter of the steps and 1 V otherwise; motors 3, 4 at 3 V."""
    n, A, c = 20_000, np.radians(5.0), np.radians(1.5)
    t = np.arange(n) * 1e-3
    r = np.tile([0.1, -0.2, 0.3], (n, 1))
    x = np.zeros((n, 6))
    x[:, :3] = r
    x[:, 0] += A * np.sin(2 * np.pi * t / 10.0)
    x[:, 1] += c
    U = np.full((n, 4), 3.0)
    U[:, 0] = 2.0
    U[:, 1] = np.where(np.arange(n) < n // 4, 4.0, 1.0)
    empty = np.zeros((n, 3))
    log = LoopLog(t=t, x=x, reference=r, U=U, v=empty, achieved=empty, saturated=np.zeros(n, bool),
                  allocation_time=np.zeros(n))
    np.testing.assert_allclose(hc.tracking_error(log), [2 * 5.0 / np.pi, 1.5, 0.0], rtol=1e-6, atol=1e-12)
    effort = hc.actuator_effort(U)
    np.testing.assert_allclose(effort["rms_voltage_per_motor"], [2.0, np.sqrt(0.25 * 16 + 0.75), 3.0, 3.0])
    np.testing.assert_allclose(effort["rms_voltage"], np.sqrt((4 + 4.75 + 9 + 9) / 4))
    assert effort["saturated_share"] == 0.25 and effort["voltage_range"] == [1.0, 4.0]


def test_step_times_take_the_controller_samples_without_the_first():
    times = np.array([9.0, 1.0, 1.0, 2.0, 1.0, 1.0, 4.0, 1.0, 1.0]) * 1e-6
    out = hc.step_times(times, [0, 3, 6], sample_time=3e-6, dt=1e-6)
    assert out["samples"] == 3 and out["median_us"] == pytest.approx(3.0) and out["max_us"] == pytest.approx(4.0)
    assert out["share_of_sample_time_max"] == pytest.approx(4 / 3)
    assert out["load_ms_per_s"] == pytest.approx(1e3 * 12 / 9)       # calls 2..9 over 9 us simulated


def test_lqr_reproduces_the_hover_lqr_study():
    """The comparison's LQR in closed_loop against hover-lqr's own Rollout on its sine scenario."""
    spec = {"id": "nonlinear-sine", "plant": "nonlinear", "scenario": "sine", "t_end": 0.5, "dt": 1e-3,
            "u0": 1.5, "q": [100.0, 100.0, 50.0, 0.0, 0.0, 0.0], "r": 1.0, "log_every": 10}
    theirs = hover_lqr.run_task(spec)
    hv = Hover()

    def signals(t):
        zero = np.zeros((t.size, 3))
        return hover_lqr.reference("sine", t, hv.equilibrium), zero, zero

    ctrl = hc.LQRController(spec["u0"], spec["q"], spec["r"], hv)
    log = closed_loop(ctrl, signals, spec["t_end"], dt=spec["dt"], plant=hv)
    np.testing.assert_allclose(np.degrees(log.x[::10, :3]), theirs["y_deg"], atol=1e-9)
    np.testing.assert_allclose(log.U[::10], theirs["u"], atol=1e-9)


def test_tuning_parameters_match_the_thesis_counts():
    base = next(hc.tasks(hc.Config()))
    assert hc.tuning_parameters({**base, "controller": "MPC"})[0] == 393       # section 8.6, configuration 1
    assert "19 if the weights are kept constant" in hc.tuning_parameters({**base, "controller": "MPC"})[1]
    assert hc.tuning_parameters({**base, "controller": "LQR"})[0] == 10
    assert hc.tuning_parameters({**base, "controller": "CA", "ca_method": "WLS"})[0] == 9 + 7
    assert hc.tuning_parameters({**base, "controller": "CA", "ca_method": "DA"})[0] == 9


def test_bad_config_is_refused_by_name():
    with pytest.raises(ValueError, match="controllers"):
        list(hc.tasks(hc.Config(controllers=["PID"])))
    with pytest.raises(ValueError, match="ca_method"):
        list(hc.tasks(hc.Config(ca_method="ERPINV99")))


def test_encoder_option_feeds_lqr_and_mpc_quantised_angles():
    seen = []

    class Recorder:
        def reset(self, x0):
            pass

        def __call__(self, x, r, dr, ddr):
            seen.append(np.array(x))
            return hc._step(np.full(4, 1.5))

    hv = Hover()
    wrapped = hc.Measured(Recorder(), 1e-3)
    signals = hc.hover_allocation.reference("sine", [15.0, 15.0, 30.0], 8.0, hv.equilibrium)
    closed_loop(wrapped, signals, 0.05, plant=hv)
    angles = np.array(seen)[:, :3]
    step = 2 * np.pi / 8192
    np.testing.assert_allclose(angles / step, np.round(angles / step), atol=1e-9)
    spec = next(s for s in hc.tasks(hc.Config(t_end=0.2, measurement="encoders")) if s["controller"] == "LQR")
    rec = hc.run_task(spec)
    assert not rec["diverged"] and 0.0 <= min(rec["voltage_range"]) and max(rec["voltage_range"]) <= 4.0
    with pytest.raises(ValueError, match="measurement"):
        list(hc.tasks(hc.Config(measurement="ideal")))
