"""clutch-identification: the C.5 fits against the synthetic truth, the constrained split, the study."""

import numpy as np
import pytest

import studies.clutch_identification as study
from workbench.qp import QP, solve_qp


def test_force_map_and_resistance_from_1540_stationary_points():
    config = study.Config()
    assert study.duty_sequence(config).size * config.positions == 1540  # 0..95 % and back in 2.5 % steps
    result = study.force_and_resistance(config)
    assert result["points"] == 1540
    assert result["truth_rms_error"] < 0.005 * result["F_max"]
    assert result["R25"] == pytest.approx(0.51, rel=2e-3)
    assert result["alpha_R"] == pytest.approx(3.93e-3, rel=5e-2)


def test_polynomial_fit_reproduces_a_polynomial():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 2, 200), rng.uniform(-1, 3, 200)
    z = 1 + x**3 * y**2 - 2 * y**5
    fit = study.polynomial_fit(x, y, z, 5)
    np.testing.assert_allclose(fit(x, y), z, atol=1e-9)


def test_constrained_split_meets_the_constraints_and_a_second_solver():
    x_hat = np.concatenate([np.linspace(0.5, 10, 12), np.linspace(9, 0.5, 11)])
    rng = np.random.default_rng(2)
    L_hat = 0.05 - 0.002 * x_hat + 1e-4 * rng.normal(size=x_hat.size)
    L1, L2, status = study.constrained_split(L_hat, x_hat)
    assert status == "solved"
    tol = 1e-7
    assert np.all(L1 > 0) and np.all(L1 <= np.mean(L_hat[:3]) + tol) and np.all(L2 < tol)  # (C.49), (C.51)
    rising = x_hat[1:] > x_hat[:-1]
    dL1, dL2 = np.diff(L1), np.diff(L2)
    assert np.all(dL1[rising] <= tol) and np.all(dL1[~rising] >= -tol)  # (C.50)
    assert np.all(dL2[rising] >= -tol) and np.all(dL2[~rising] <= tol)  # (C.52)
    # same QP objective from another solver
    n = x_hat.size
    A = np.hstack([np.eye(n), np.diag(x_hat)])
    ours = np.sum((L_hat - L1 - x_hat * L2) ** 2)
    x = solve_qp(QP(2 * A.T @ A + 1e-12 * np.eye(2 * n), -2 * A.T @ L_hat,
                    lb=np.concatenate([np.full(n, 1e-9), np.full(n, -np.inf)]),
                    ub=np.concatenate([np.full(n, np.mean(L_hat[:3])), np.full(n, -1e-9)])), solver="clarabel").x
    relaxed = np.sum((L_hat - x[:n] - x_hat * x[n:]) ** 2)
    assert relaxed <= ours + 1e-12  # dropping (C.50)/(C.52) cannot do worse


def test_springs_recover_the_truth():
    result = study.springs(study.Config())
    for name, value in result["estimates"].items():
        assert value == pytest.approx(result["truth"][name], rel=0.02), name


def test_damping_nlp_recovers_d2():
    result = study.damping(study.Config())
    assert result["status"] == "solved" and result["stays_below_s2_max"]
    assert result["estimate"] == pytest.approx(300.0, rel=1e-3)
    lo, hi = result["interval"]
    assert lo < 300.0 < hi


def test_study_at_a_tiny_size():
    config = study.Config(positions=2, step_samples=40, spring_points=60, damping_duration=0.03)
    records = [study.run_task(spec) for spec in study.tasks(config)]
    assert [r["part"] for r in records] == list(study.PARTS)
    assert records[1]["qp_status"] == ["solved"] and records[1]["steps"] == 2 * 76
    report = study.summarize(records, config)
    assert len(report["tables"]) == 4 and report["notes"]
    assert set(report["figures"]) == {"force_map", "springs"}
