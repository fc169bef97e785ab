"""Study hover-allocation (section 8.3.7, Table 8.6) at a tiny size: protocol, metrics, references."""

import json

import numpy as np
import pytest

from problems.hover_control import LoopLog
from studies import hover_allocation as study


def test_metrics_are_the_definitions():
    t = np.arange(4) * 1e-3
    x = np.zeros((4, 6))
    x[:, 0] = np.radians([1.0, 2.0, 3.0, 4.0])
    ref = np.zeros((4, 3))
    v = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [1.0, 1.0, 0]])
    achieved = v.copy()
    achieved[2] = 0.0                                    # one step allocates nothing
    log = LoopLog(t=t, x=x, reference=ref, U=np.ones((4, 4)), v=v, achieved=achieved,
                  saturated=np.array([True, False, False, True]), allocation_time=np.array([9.0, 1.0, 2.0, 3.0]) * 1e-6)
    m = study.metrics(log)
    np.testing.assert_allclose(m["e_abs_deg"], [2.5, 0.0, 0.0])                        # (8.51)
    assert m["e_v"] == pytest.approx(3.0 / (1 + 2 + 3 + np.sqrt(2)))
    assert m["saturated_share"] == 0.5
    assert study.metrics(log, t_from=2e-3)["e_abs_deg"][0] == pytest.approx(3.5)
    tm = study.timing(log)
    assert tm["allocation_median_us"] == pytest.approx(2.0) and tm["allocation_max_us"] == pytest.approx(3.0)
    assert "allocation_cpu_median_us" not in tm  # a log without CPU times
    log.allocation_cpu_time = np.array([8.0, 4.0, 1.0, 2.0]) * 1e-6
    tm = study.timing(log)
    assert tm["allocation_cpu_median_us"] == pytest.approx(2.0) and tm["allocation_cpu_max_us"] == pytest.approx(4.0)


def test_references():
    t = np.linspace(0, 4, 4001)
    r, dr, ddr = study.reference("sine", [10, 10, 20], 4.0, (0.1, 0.2))(t)
    np.testing.assert_allclose(r[0], [0.1, 0.2, 0.0])
    np.testing.assert_allclose(np.gradient(r[:, 2], t)[5:-5], dr[5:-5, 2], atol=1e-4)
    np.testing.assert_allclose(np.gradient(dr[:, 1], t)[5:-5], ddr[5:-5, 1], atol=1e-4)
    assert np.degrees(r[:, 1] - 0.2).min() == pytest.approx(-10, abs=1e-3)
    r, dr, _ = study.reference("square", [10, 10, 20], 4.0, (0.0, 0.0))(t)
    assert set(np.round(np.degrees(r[:, 0]), 9)) == {10.0, -10.0} and not dr.any()
    with pytest.raises(ValueError, match="scenario"):
        study.reference("zigzag", [1, 1, 1], 1.0, (0, 0))


@pytest.fixture(scope="module")
def run():
    cfg = study.Config(t_end=0.2, methods=["TA", "DA", "NINV", "WLS"], scenarios=["sine"], log_every=50)
    specs = list(study.tasks(cfg))
    return cfg, specs, [study.run_task(s) for s in specs]


def test_protocol_and_report(run):
    cfg, specs, records = run
    assert study.NAME == "hover-allocation" and len(specs) == 4
    json.dumps(specs), json.dumps(records)
    for rec in records:
        assert not rec["diverged"] and rec["non_finite_voltages"] == 0
        assert 0.0 < rec["timing"]["allocation_cpu_median_us"] <= rec["timing"]["allocation_cpu_max_us"]
        lo, hi = rec["voltage_range"]
        assert 0.0 <= lo <= hi <= 4.0
    again = study.run_task(specs[3])
    strip = lambda r: {k: v for k, v in r.items() if k != "timing"}
    assert strip(again) == strip(records[3])
    out = study.summarize(records, cfg)
    table = out["tables"]["Table 8.6 analogue: summed tracking error, allocation error, saturation"]
    assert [row["method"] for row in table] == ["TA", "NINV", "DA", "WLS"]
    assert table[0]["sine thesis sum e_abs"] == 34.43
    assert "motor-inputs-sine-da-rpinv" in out["figures"]
    assert any("Spearman" in note for note in out["notes"])


def test_run_ca_loop_for_reuse():
    result, log = study.run_ca_loop("RPINV", "square", t_end=0.2, amplitude_deg=[5, 5, 10], period=4.0)
    assert log.steps == 200 and result["samples"] == 200
    assert {"e_abs_deg", "e_abs_sum_deg", "e_v", "saturated_share", "timing", "diverged"} <= set(result)
    assert result["effort_V2"] == pytest.approx(np.mean(np.sum(log.U**2, axis=1)))


def test_bad_method():
    with pytest.raises(ValueError, match="unknown"):
        list(study.tasks(study.Config(methods=["MAGIC"])))
