"""hover-identification: synthetic lab data, the linear variant, and the study at a tiny size."""

import numpy as np
import pytest

import studies.hover_identification as study
from problems.hover import Hover, linear_model
from workbench.errors import InvalidValueError


def test_linear_variant_has_the_full_models_jacobians_at_rest():
    hover, linear = Hover(), linear_model()
    A_full, B_full = hover.model.linearize(hover.x_equilibrium, np.zeros(4))
    A_lin, B_lin = linear.linearize(np.zeros(6), np.ones(4))  # constant Jacobians
    np.testing.assert_allclose(A_lin, A_full, atol=1e-14)
    np.testing.assert_allclose(B_lin, B_full, atol=1e-14)
    np.testing.assert_allclose(linear.f(hover.x_equilibrium, np.zeros(4)), 0.0, atol=1e-15)
    # friction slopes at rest only: d_psi,2- and the exponents do not enter
    assert np.allclose(linear.linearize(np.zeros(6), np.zeros(4), {"d_psi2_neg": 9.0, "d_phi0": 3.0})[0], A_lin)


def test_measurements_are_quantised_and_inputs_within_the_voltage_limits():
    config = study.Config(duration=0.5)
    exps = study.experiments("actuated", 3, config) + study.experiments("librate", 1, config)
    q = 2 * np.pi / config.encoder_counts
    for exp in exps:
        counts = exp.y / q
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert exp.u.min() >= 0.0 and exp.u.max() <= 16.0  # (0..4 V)^2
        assert exp.sample_time() == pytest.approx(1e-3)
    assert np.all(exps[-1].u == 0)  # librate: rotors off
    again = study.experiments("actuated", 3, config)
    np.testing.assert_array_equal(again[1].y, exps[1].y)  # reproducible from the seed


def test_start_points_lie_in_the_bounds():
    for point in study.start_points(5, 3.0, seed=1):
        for name, value in point.items():
            lo, hi = study.BOUNDS[name]
            assert lo <= value <= hi


@pytest.mark.slow
def test_study_at_a_tiny_size():
    config = study.Config(duration=0.25, librate=1, fitting=1, validation=1, variants=["full", "linear"],
                          shooting_interval=50, shooting_starts=1, baseline=True, noise_free=True,
                          coverage_realisations=1, coverage_white=True, coverage_unmodelled=True)
    specs = list(study.tasks(config))
    assert [s["id"] for s in specs] == ["chain-full-000", "chain-linear-000", "noise-free", "baseline",
                                        "shooting-reference", "shooting-000", "coverage-000"]
    records = [study.run_task(s) for s in specs]
    full = records[0]
    # at this size multiple shooting may stop at IPOPT's iteration limit; the record must say so
    assert full["step2"]["status"] in ("solved", "acceptable", "max_iter") and np.isfinite(full["step2"]["cost"])
    for name, value in full["step2"]["estimates"].items():
        assert study.BOUNDS[name][0] <= value <= study.BOUNDS[name][1]
    assert set(full["step2"]["estimates"]) == set(study.free_parameters("full", 2))
    assert "mgz" not in records[1]["step2"]["estimates"] and "d_phi0" not in records[1]["step2"]["estimates"]
    assert records[2]["cost"] < 1e-12  # noise-free data: the truth is a zero-residual minimiser
    report = study.summarize(records, config)
    titles = " ".join(report["tables"])
    for key in ("Table 8.3", "Table 8.4", "Table 8.5", "Noise-free", "scipy", "Multiple against single",
                "Monte Carlo coverage of the 95 % intervals (full model, chain)",
                "Monte Carlo coverage of the 95 % intervals (full model, chain, white noise)",
                "Monte Carlo coverage of the 95 % intervals (full model, chain, encoder not modelled)"):
        assert key in titles
    coverage = records[-1]["fits"]["chain"]
    assert set(coverage["intervals"]) == set(study.free_parameters("full", 2)) and coverage["yaw_probe"] >= 0
    assert {"librate_experiment", "fitting_experiment", "validation_experiment"} <= set(report["figures"])
    fitting = report["tables"]["MSE sums on the fitting experiments (Table 8.3 analogue, deg^2)"]
    assert {row["model variant"] for row in fitting} == {"full", "linear"}


def test_measurement_sigma_adds_the_quantisation():
    config = study.Config(noise=0.0, encoder_counts=8192)
    assert study.measurement_sigma(config) == pytest.approx(2 * np.pi / 8192 / np.sqrt(12))
    assert study.measurement_sigma(study.Config(noise=3e-4, encoder_counts=0)) == pytest.approx(3e-4)


def test_recovery_note_separates_the_parameters_the_noise_hides():
    record = {"estimates": {"Jx": study.TRUTH["Jx"] * (1 + 5e-4), "d_theta0": study.TRUTH["d_theta0"] * 3},
              "relative_stderr": {"Jx": 0.01, "d_theta0": 900.0}, "status": "solved", "iterations": 9,
              "sigma": 3e-4}
    rows = {r["parameter"]: r for r in study._recovery_rows(record)}
    assert rows["Jx"]["identifiable"] == "yes" and rows["d_theta0"]["identifiable"] == "no"
    note = study._recovery_note(record)
    assert "1 of the 1 identifiable parameters are recovered within 0.1 %" in note
    assert "1 of all 2" in note and "Not identifiable from these experiments: d_theta0" in note


def test_noise_realisations_redraw_the_noise_only():
    config = study.Config(duration=0.5)
    default = study.experiments("actuated", 2, config)
    clean = study.experiments("actuated", 2, config, noisy=False)
    first, again, second = (study.experiments("actuated", 2, config, realisation=r) for r in (0, 0, 1))
    q = 2 * np.pi / config.encoder_counts
    for d, c, a, b, b2 in zip(default, clean, first, again, second):
        np.testing.assert_array_equal(a.u, d.u)  # the same inputs
        np.testing.assert_array_equal(a.y, b.y)  # reproducible
        assert not np.array_equal(a.y, d.y) and not np.array_equal(a.y, b2.y)  # another noise
        error = a.y - c.y  # about the truth by the measurement's sigma, on the encoder's counts
        assert np.std(error) == pytest.approx(study.measurement_sigma(config), rel=0.15)
        np.testing.assert_allclose(a.y / q, np.round(a.y / q), atol=1e-9)
    assert np.array_equal(study.experiments("actuated", 2, config)[1].y, default[1].y)  # default data unchanged


def _fit(estimates, stderr):
    return {"estimates": estimates, "stderr": stderr, "status": "solved", "cost": 1.0, "dof": 10, "yaw_probe": 0.01,
            "intervals": {n: (v - 1.96 * stderr[n], v + 1.96 * stderr[n]) for n, v in estimates.items()}}


def test_monte_carlo_coverage_counts_pairs_and_z_scores():
    jx, jz = study.TRUTH["Jx"], study.TRUTH["Jz"]
    records = [{"kind": "coverage", "realisation": r, "fits": {"chain": _fit(
        {"Jx": jx + dz_x * 0.01, "Jz": jz + dz_z * 0.01}, {"Jx": 0.01, "Jz": 0.01})}}
        for r, (dz_x, dz_z) in enumerate([(0.5, -1.0), (3.0, 0.0), (-1.5, 2.5), (0.0, 0.2)])]
    rows = {r["parameter"]: r for r in study._coverage_rows(records, "chain")}
    assert rows["Jx"]["truth inside"] == 0.75 and rows["Jz"]["truth inside"] == 0.75
    assert rows["Jx"]["mean |z|"] == pytest.approx((0.5 + 3 + 1.5 + 0) / 4)
    assert rows["Jz"]["RMS z"] == pytest.approx(np.sqrt((1 + 0 + 6.25 + 0.04) / 4))
    assert rows["all (parameter, realisation) pairs"]["truth inside"] == 0.75
    records[1]["fits"]["chain"]["yaw_probe"] = 5e5  # the realisation with Jx 3 standard errors off
    note = study._monte_carlo_note(records)
    assert "75.0 % of 8 (parameter, realisation) pairs, 4 of 4 fits solved, 1 at a stick-slip edge" in note
    assert "(the others: 83.3 %)" in note and "at least 2 of 2 parameters are covered with probability 0.90" in note


def test_the_estimator_models_the_encoder_of_the_study():
    config = study.Config(noise=2e-4, encoder_counts=8192)
    q = 2 * np.pi / 8192
    assert study.encoder(config) == {"phi": (q, 2e-4), "theta": (q, 2e-4), "psi": (q, 2e-4)}
    assert study.encoder(study.Config(model_encoder=False)) is None
    assert study.encoder(study.Config(encoder_counts=0)) is None
    with pytest.raises(InvalidValueError, match="model_encoder = false"):
        study.validate(study.Config(noise=1e-6))
    study.validate(study.Config(noise=1e-6, model_encoder=False))


def test_reading_spread_of_the_encoder():
    q = 2 * np.pi / 8192
    low, high = study._reading_spread(study.Config(noise=2 * q))  # much dither: the classical q^2 / 12 added
    assert low == pytest.approx(np.sqrt((2 * q) ** 2 + q**2 / 12), rel=1e-3) and high == pytest.approx(low, rel=1e-3)
    low, high = study._reading_spread(study.Config(noise=0.26 * q))
    assert low < 0.25 * q and high == pytest.approx(q / 2, rel=0.01)  # between two counts: a coin flip of one count
