"""Multiple against single shooting: node initialisation, a known local-minimum case, the polishing
re-solve, and the hover shooting comparison at a tiny size."""

import numpy as np
import pytest

import studies.hover_identification as study
from workbench.identify import _NLP, Experiment, _Problem, estimate, simulate
from workbench.model import ModelBuilder

STIFFNESS, DAMPING = 4.0, 0.1


def oscillator():
    """x'' = -k x - d x: lightly damped (zeta 0.025), period 3.1 s."""
    b = ModelBuilder("oscillator")
    x, v = b.state("x", "m"), b.state("v", "m/s")
    k, d = b.parameter("k", STIFFNESS), b.parameter("d", DAMPING)
    return b.build(f={"x": v, "v": -k * x - d * v}, outputs={"x": x})


def free_oscillation(model, seconds=20.0, noise=1e-3, known_x0=True):
    """Released from x = 1 m at rest; x0 given to the estimator or (``known_x0=False``) free."""
    t = np.arange(int(round(seconds / 0.01)) + 1) * 0.01
    template = Experiment(t, np.zeros((t.size, 0)), np.zeros((t.size, 1)), x0=(1.0, 0.0))
    y = simulate(model, template) + noise * np.random.default_rng(0).normal(size=(t.size, 1))
    return Experiment(t, np.zeros((t.size, 0)), y, x0=(1.0, 0.0) if known_x0 else None, name="free")


def measured_states(experiment):
    """Measured position and its finite-difference rate."""
    return np.column_stack([experiment.y[:, 0], np.gradient(experiment.y[:, 0], experiment.t)])


@pytest.fixture(scope="module")
def model():
    return oscillator()


@pytest.mark.parametrize("k0", [0.5, 15.0])
def test_multiple_shooting_converges_where_single_shooting_stops_in_a_local_minimum(model, k0):
    # 6 periods: a wrong stiffness shifts the simulated phase by more than a period, and the
    # single-shooting cost in k has a local minimum between every two of its phase slips
    exp = free_oscillation(model)
    common = dict(params=["k"], bounds={"k": (0.1, 20.0)}, initial={"k": k0}, state_guess=measured_states,
                  covariance=False)
    multiple = estimate(model, [exp], method="multiple_shooting", shooting_interval=20, **common)
    single = estimate(model, [exp], method="single_shooting", **common)
    assert multiple.status == "solved"
    assert abs(multiple.estimates["k"] / STIFFNESS - 1) < 1e-3
    assert single.cost > 100 * multiple.cost  # a local minimum (or no convergence) far from the fit
    assert abs(single.estimates["k"] / STIFFNESS - 1) > 0.1


def test_multiple_shooting_nodes_start_from_the_measurements_not_from_a_simulation(model):
    exp = free_oscillation(model, seconds=4.0)
    problem = _Problem(model, [exp], ["k"], fixed=None, bounds={"k": (0.1, 20.0)}, free_x0=False, weights=None,
                       decimate=1, integrator="rk4", substeps=1)
    far = np.array([15.0])
    nlp = _NLP(problem, "multiple_shooting", 50, "gauss-newton", measured_states, far, far, {})
    w0 = nlp.initial_guess(far)
    a, b = nlp.node_slices[0]
    nodes = (w0[a:b].reshape(-1, 2) * nlp.state_scales[0])
    np.testing.assert_allclose(nodes, measured_states(exp)[50::50][:nodes.shape[0]], rtol=1e-12)
    # without a state guess the measured outputs still replace the simulated states of the same name
    plain = _NLP(problem, "multiple_shooting", 50, "gauss-newton", None, far, far, {})
    nodes = plain.initial_guess(far)[a:b].reshape(-1, 2) * plain.state_scales[0]
    np.testing.assert_allclose(nodes[:, 0], exp.y[50::50, 0][:nodes.shape[0]], rtol=1e-12)


def test_a_far_start_reaches_the_truth_started_cost_to_the_last_digits(model):
    # the objective is scaled by the start's cost; a start 1e5 times worse than the fit is solved
    # once more, scaled at its solution, so that it stops where the truth-started solve does
    exp = free_oscillation(model, seconds=6.0, known_x0=False)
    common = dict(params=["k", "d"], bounds={"k": (0.1, 20.0), "d": (0.0, 5.0)}, state_guess=measured_states,
                  covariance=False, method="single_shooting")
    near = estimate(model, [exp], initial={"k": STIFFNESS, "d": DAMPING}, **common)
    far = estimate(model, [exp], initial={"k": 2.5, "d": 1.0}, **common)
    assert far.status in ("solved", "acceptable")
    assert far.cost == pytest.approx(near.cost, rel=1e-9)


def test_shooting_success_needs_convergence_the_lowest_cost_and_the_inertias():
    truth = {n: study.TRUTH[n] for n in study.free_parameters("full", 1)}
    good = {"status": "solved", "cost": 1.0, "estimates": truth}
    assert study.shooting_success(good, 1.0)
    assert study.shooting_success({**good, "cost": 1.0 + 5e-7}, 1.0)
    assert not study.shooting_success({**good, "cost": 1.0 + 2e-6}, 1.0)
    assert not study.shooting_success({**good, "status": "max_iter"}, 1.0)
    assert not study.shooting_success({**good, "cost": float("nan")}, 1.0)
    off = {**truth, "Jy": truth["Jy"] * 1.02}
    assert not study.shooting_success({**good, "estimates": off}, 1.0)


@pytest.mark.slow  # compiles the segment Functions of new lengths (about 20-40 s)
def test_shooting_comparison_at_a_tiny_size():
    config = study.Config(starts=0, noise_free=False, baseline=False, shooting_starts=1, shooting_duration=0.5,
                          shooting_interval=100)
    specs = list(study.tasks(config))
    assert [s["id"] for s in specs] == ["shooting-reference", "shooting-000"]
    records = [study.run_task(s) for s in specs]
    for record in records:
        for method in ("multiple_shooting", "single_shooting"):
            result = record["methods"][method]
            assert result["status"] in ("solved", "acceptable", "max_iter", "numerical_error")
            assert set(result["estimates"]) == set(study.free_parameters("full", 1))
    report = study.summarize(records, config)
    summary = report["tables"]["Multiple against single shooting from the same far starts (librate, step 1)"]
    assert [row["starts"] for row in summary] == [1, 1]
    per_start = report["tables"]["Shooting comparison per start (MS multiple, SS single shooting)"]
    assert [row["start"] for row in per_start] == ["truth", 0]
    best = min(m["cost"] for r in records for m in r["methods"].values())
    for row, record in zip(per_start, records):
        for short, method in (("MS", "multiple_shooting"), ("SS", "single_shooting")):
            expected = study.shooting_success(record["methods"][method], best)
            assert row[f"{short} success"] == ("yes" if expected else "no")
    assert "shooting_costs" in report["figures"]
    assert any("Shooting comparison" in note for note in report["notes"])


def test_derivatives_of_jit_compiled_functions_keep_the_working_folder_clean(tmp_path, monkeypatch):
    import casadi as ca

    from workbench import identify

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(identify, "_COMPILED", {})
    x = ca.SX.sym("x", 2)
    fun = identify._jitted(ca.Function("product", [x], [ca.sin(x[0]) * x[1]]))
    adjoint = fun.reverse(1)  # compiled when asked, after the Function was built
    np.testing.assert_allclose(np.array(adjoint(ca.DM([1.0, 2.0]), 0, 1)).ravel(), [2 * np.cos(1.0), np.sin(1.0)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]
