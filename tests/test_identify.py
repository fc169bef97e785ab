"""Parameter identification NLPs: recovery, uncertainty against closed forms, baseline, bad input."""

import casadi as ca
import numpy as np
import pytest

from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    UnknownNameError,
    UnknownOptionError,
)
from workbench.identify import (
    Experiment,
    ExperimentDataError,
    estimate,
    estimate_least_squares,
    expected_covariance,
    latin_hypercube,
    load_csv,
    load_npz,
    save_npz,
    simulate,
    validate,
)
from workbench.model import ModelBuilder

TRUTH = {"k": 4.0, "d": 0.8, "m": 1.3}
BOUNDS = {"k": (0.1, 20.0), "d": (0.01, 5.0), "m": (0.1, 5.0)}


def mass_spring_damper():
    b = ModelBuilder("msd")
    x, v = b.state("x", "m"), b.state("v", "m/s")
    F = b.input("F", "N")
    k, d, m = b.parameter("k", 2.0), b.parameter("d", 0.5), b.parameter("m", 1.0)
    return b.build(f={"x": v, "v": (F - k * x - d * v) / m}, outputs={"pos": x})


def linear_in_parameters():
    """x1' = a u1, x2' = b u2, y = x: RK4 is exact for held inputs, so y is linear in (a, b)."""
    bld = ModelBuilder("lip")
    x1, x2 = bld.state("x1"), bld.state("x2")
    u1, u2 = bld.input("u1"), bld.input("u2")
    a, b = bld.parameter("a", 1.0), bld.parameter("b", 1.0)
    return bld.build(f={"x1": a * u1, "x2": b * u2}, outputs={"y1": x1, "y2": x2})


def experiment(model, params, seed=0, samples=600, dt=0.01, noise=0.0, x0=(0.1, 0.0), name="e"):
    rng = np.random.default_rng(seed)
    t = np.arange(samples) * dt
    u = np.repeat(rng.normal(size=(samples // 20 + 1, model.nu)), 20, axis=0)[:samples]
    template = Experiment(t, u, np.zeros((samples, model.ny)), x0=x0)
    y = simulate(model, template, params)
    return Experiment(t, u, y + noise * rng.normal(size=y.shape), x0=x0, name=name)


@pytest.fixture(scope="module")
def msd():
    return mass_spring_damper()


@pytest.mark.parametrize("method", ["single_shooting", "multiple_shooting"])
def test_noise_free_recovery(msd, method):
    exps = [experiment(msd, TRUTH, seed=s, name=f"e{s}") for s in range(2)]
    res = estimate(msd, exps, params=list(TRUTH), bounds=BOUNDS, method=method, shooting_interval=40)
    assert res.status == "solved"
    for name, value in TRUTH.items():
        assert abs(res.estimates[name] / value - 1) <= 1e-3, name
    assert res.cost < 1e-12
    assert all(m["outputs"]["pos"]["fit"] > 99.9 for m in res.metrics)


def test_exact_hessian_and_free_initial_state(msd):
    exp = experiment(msd, TRUTH, x0=(0.3, -0.2))
    blind = Experiment(exp.t, exp.u, exp.y, x0=None)  # every initial state estimated
    res = estimate(msd, [blind], params=list(TRUTH), bounds=BOUNDS, hessian="exact")
    assert res.status == "solved"
    np.testing.assert_allclose(res.x0["experiment"], [0.3, -0.2], rtol=1e-5)
    np.testing.assert_allclose([res.estimates[n] for n in TRUTH], list(TRUTH.values()), rtol=1e-5)


def _ols(exps):
    """Closed-form least squares of y = [a S1, b S2], S the running sums of u dt."""
    rows_a, rows_b, ys_a, ys_b = [], [], [], []
    for e in exps:
        dt = e.t[1] - e.t[0]
        S = np.vstack([np.zeros((1, 2)), np.cumsum(e.u[:-1] * dt, axis=0)])
        rows_a.append(S[:, 0]), rows_b.append(S[:, 1])
        ys_a.append(e.y[:, 0]), ys_b.append(e.y[:, 1])
    # the two parameters decouple; pooled residual variance over both outputs
    Sa, Sb, ya, yb = (np.concatenate(v) for v in (rows_a, rows_b, ys_a, ys_b))
    a, b = Sa @ ya / (Sa @ Sa), Sb @ yb / (Sb @ Sb)
    sse = np.sum((ya - a * Sa) ** 2) + np.sum((yb - b * Sb) ** 2)
    s2 = sse / (2 * Sa.size - 2)
    return np.array([a, b]), np.sqrt(s2 / np.array([Sa @ Sa, Sb @ Sb])), sse


@pytest.mark.parametrize("method", ["single_shooting", "multiple_shooting"])
def test_stderr_matches_closed_form(method):
    model = linear_in_parameters()
    exps = [experiment(model, {"a": 2.0, "b": -0.5}, seed=s, noise=0.05, x0=(0.0, 0.0), name=f"e{s}")
            for s in range(2)]
    res = estimate(model, exps, params=["a", "b"], method=method, shooting_interval=100)
    theta, stderr, sse = _ols(exps)
    np.testing.assert_allclose([res.estimates["a"], res.estimates["b"]], theta, rtol=1e-7)
    np.testing.assert_allclose([res.stderr["a"], res.stderr["b"]], stderr, rtol=1e-6)
    np.testing.assert_allclose(res.cost, sse, rtol=1e-7)
    lo, hi = res.intervals["a"]
    assert lo < theta[0] < hi and hi - lo == pytest.approx(2 * 1.96 * stderr[0], rel=1e-3)


def test_product_parameters_flagged_as_poorly_identifiable():
    bld = ModelBuilder("product")
    x = bld.state("x")
    u = bld.input("u")
    a, b = bld.parameter("a", 1.0), bld.parameter("b", 2.0)
    model = bld.build(f={"x": a * b * u - x})
    exp = experiment(model, {"a": 1.5, "b": 2.0}, noise=0.01, x0=(0.0,))
    res = estimate(model, [exp], params=["a", "b"], bounds={"a": (0.1, 10), "b": (0.1, 10)})
    assert [p[:2] for p in res.poorly_identifiable] == [("a", "b")]
    assert res.estimates["a"] * res.estimates["b"] == pytest.approx(3.0, rel=1e-2)


def test_multistart_keeps_every_start_and_the_best(msd):
    exp = experiment(msd, TRUTH, noise=1e-3)
    res = estimate(msd, [exp], params=list(TRUTH), bounds=BOUNDS, starts=3, seed=1)
    assert len(res.starts) == 3
    assert res.starts[0].start == {"k": 2.0, "d": 0.5, "m": 1.0}  # the model's defaults first
    assert res.cost == pytest.approx(min(s.cost for s in res.starts), rel=1e-8)
    for start in res.starts[1:]:
        assert all(BOUNDS[n][0] <= v <= BOUNDS[n][1] for n, v in start.start.items())


def test_latin_hypercube_strata():
    points = latin_hypercube({"a": (0.0, 1.0), "b": (1.0, 100.0)}, 10, seed=3, log=["b"])
    a = np.sort([p["a"] for p in points])
    assert np.all(np.floor(a * 10) == np.arange(10))  # one point per stratum
    b = np.sort(np.log10([p["b"] for p in points]))
    assert np.all(np.floor(b / 0.2) == np.arange(10))  # one per stratum of log10(b) in [0, 2]


def test_scipy_baseline_reaches_the_same_cost(msd):
    exp = experiment(msd, TRUTH, noise=1e-3)
    ours = estimate(msd, [exp], params=list(TRUTH), bounds=BOUNDS, method="single_shooting")
    peer = estimate_least_squares(msd, [exp], params=list(TRUTH), bounds=BOUNDS)
    assert peer.status == "solved"
    assert peer.cost == pytest.approx(ours.cost, rel=1e-6)
    quick = estimate(msd, [exp], params=list(TRUTH), bounds=BOUNDS, covariance=False)
    assert quick.cost == pytest.approx(ours.cost, rel=1e-6) and np.isnan(quick.stderr["k"])
    np.testing.assert_allclose(list(peer.estimates.values()), list(ours.estimates.values()), rtol=1e-4)


def test_validate_on_another_experiment(msd):
    other = experiment(msd, TRUTH, seed=7)
    good, bad = validate(msd, [other], TRUTH), validate(msd, [other], {"k": 3.0})
    assert good[0]["outputs"]["pos"]["fit"] == pytest.approx(100.0)
    assert bad[0]["outputs"]["pos"]["fit"] < 90.0 and bad[0]["outputs"]["pos"]["mse"] > 0


def test_cvodes_integrator(msd):
    exp = experiment(msd, TRUTH, samples=200)
    res = estimate(msd, [exp], params=["k"], fixed={"d": 0.8, "m": 1.3}, integrator="cvodes",
                   method="single_shooting")
    assert res.estimates["k"] == pytest.approx(4.0, rel=1e-4)  # RK4 data, CVODES model: O(dt^4) apart


def test_loaders_round_trip(tmp_path, msd):
    exp = experiment(msd, TRUTH, samples=50)
    save_npz(Experiment(exp.t, exp.u, exp.y, x0=exp.x0, name="run1", outputs=["pos"]), tmp_path / "a.npz")
    back = load_npz(tmp_path / "a.npz")
    assert back.name == "run1" and back.outputs == ("pos",)
    np.testing.assert_array_equal(back.y, exp.y)
    np.testing.assert_array_equal(back.x0, exp.x0)
    table = np.column_stack([exp.t, exp.u, exp.y])
    (tmp_path / "b.csv").write_text("t,F,pos\n" + "\n".join(",".join(f"{v:.17g}" for v in row) for row in table))
    csv_exp = load_csv(tmp_path / "b.csv", inputs=["F"], outputs=["pos"], x0=exp.x0)
    np.testing.assert_allclose(csv_exp.y, exp.y, rtol=1e-15)
    res = estimate(msd, [csv_exp], params=["k"], fixed={"d": 0.8, "m": 1.3}, method="single_shooting")
    assert res.estimates["k"] == pytest.approx(4.0)


def test_loader_errors(tmp_path):
    with pytest.raises(ExperimentDataError, match="no such file"):
        load_npz(tmp_path / "missing.npz")
    np.savez(tmp_path / "partial.npz", t=np.arange(3.0), u=np.zeros((3, 1)))
    with pytest.raises(ExperimentDataError, match=r"missing key\(s\) \['y'\]"):
        load_npz(tmp_path / "partial.npz")
    (tmp_path / "bad.npz").write_text("not a zip")
    with pytest.raises(ExperimentDataError, match="not a readable NPZ"):
        load_npz(tmp_path / "bad.npz")
    (tmp_path / "c.csv").write_text("t,F\n0,1\n1,2\n")
    with pytest.raises(ExperimentDataError, match=r"missing column\(s\) \['pos'\]"):
        load_csv(tmp_path / "c.csv", inputs=["F"], outputs=["pos"])
    (tmp_path / "d.csv").write_text("t,F,pos\n0,1,x\n1,2,3\n")
    with pytest.raises(ExperimentDataError, match="not numeric"):
        load_csv(tmp_path / "d.csv", inputs=["F"], outputs=["pos"])


def test_experiment_errors(msd):
    t = np.arange(5.0)
    with pytest.raises(ExperimentDataError, match="increase strictly"):
        Experiment([0, 1, 1, 2, 3], np.zeros((5, 1)), np.zeros((5, 1)))
    with pytest.raises(NonFiniteError, match="y"):
        Experiment(t, np.zeros((5, 1)), [0, 1, np.nan, 0, 0])
    with pytest.raises(DimensionError, match="expected 5 samples"):
        Experiment(t, np.zeros((4, 1)), np.zeros((5, 1)))
    uneven = Experiment([0, 1, 2, 4, 5], np.zeros((5, 1)), np.zeros((5, 1)), x0=[0, 0])
    with pytest.raises(ExperimentDataError, match="uniform sampling"):
        estimate(msd, [uneven], params=["k"])
    named = Experiment(t, np.zeros((5, 1)), np.zeros((5, 1)), x0=[0, 0], outputs=["angle"])
    with pytest.raises(UnknownNameError, match=r"unknown output name\(s\) \['angle'\]"):
        estimate(msd, [named], params=["k"])
    wrong_u = Experiment(t, np.zeros((5, 2)), np.zeros((5, 1)), x0=[0, 0])
    with pytest.raises(DimensionError, match="input columns"):
        estimate(msd, [wrong_u], params=["k"])


def test_estimate_argument_errors(msd):
    exp = experiment(msd, TRUTH, samples=50)
    with pytest.raises(UnknownNameError, match="params"):
        estimate(msd, [exp], params=["spring"])
    with pytest.raises(BoundsError, match="bounds\\['k'\\]"):
        estimate(msd, [exp], params=["k"], bounds={"k": (5.0, 1.0)})
    with pytest.raises(BoundsError, match="outside their bounds"):
        estimate(msd, [exp], params=["k"], bounds={"k": (5.0, 9.0)})  # default 2.0 outside
    with pytest.raises(UnknownOptionError, match="solver"):
        estimate(msd, [exp], params=["k"], solver="snopt")
    with pytest.raises(ValueError, match="method"):
        estimate(msd, [exp], params=["k"], method="collocation")
    with pytest.raises(BoundsError, match="finite"):
        estimate(msd, [exp], params=["k"], starts=2)  # Latin hypercube needs finite bounds
    with pytest.raises(TypeError, match="experiments"):
        estimate(msd, [exp.y], params=["k"])


def _ad_jacobian(model, exps, params, values, free_x0):
    """Residuals and their Jacobian by CasADi's AD of the plain single-shooting simulation."""
    from workbench import identify

    problem = identify._Problem(model, exps, params, fixed=None, bounds=None, free_x0=free_x0, weights=None,
                                decimate=1, integrator="rk4", substeps=1)
    fun = problem.single_shooting_function()
    a, b = fun.mx_in()
    jac = ca.Function("J", [a, b], [ca.horzcat(ca.jacobian(fun(a, b), a), ca.jacobian(fun(a, b), b))])
    x0 = np.concatenate([e.x0[problem.free_x0[k]] for k, e in enumerate(exps)])
    return np.array(jac(values, x0))


@pytest.mark.parametrize("jit", [False, True])
def test_expected_covariance_from_sensitivities_equals_ad_jacobian(msd, jit):
    exps = [experiment(msd, TRUTH, seed=s, samples=200, name=f"e{s}") for s in range(2)]
    values = np.array(list(TRUTH.values()))
    J = _ad_jacobian(msd, exps, list(TRUTH), values, True)
    expected = (0.01**2 * np.linalg.inv(J.T @ J))[:3, :3]
    cov = expected_covariance(msd, exps, list(TRUTH), 0.01, values=TRUTH, free_x0=True, jit=jit)
    np.testing.assert_allclose(cov, expected, rtol=1e-8)


def test_expected_covariance_of_a_parameter_without_effect():
    bld = ModelBuilder("idle")
    x = bld.state("x")
    u = bld.input("u")
    a, b = bld.parameter("a", 1.0), bld.parameter("b", 1.0)
    model = bld.build(f={"x": a * u - x + 0 * b})
    exp = experiment(model, {"a": 1.0}, samples=100, x0=(0.0,))
    cov = expected_covariance(model, [exp], ["a", "b"], 0.01)
    assert np.isfinite(cov[0, 0]) and cov[0, 0] > 0 and cov[1, 1] == np.inf  # no information about b
    with pytest.raises(ValueError, match="sigma"):
        expected_covariance(model, [exp], ["a"], 0.0)
    with pytest.raises(ValueError, match="no x0"):
        expected_covariance(model, [Experiment(exp.t, exp.u, exp.y)], ["a"], 0.01)


def test_compiled_estimate_equals_virtual_machine(msd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # CasADi's jit would write its scratch sources here: they go to the cache
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path / "cache"))
    from workbench import identify

    monkeypatch.setattr(identify, "_COMPILED", {})  # compile afresh in this process
    exps = [experiment(msd, TRUTH, seed=s, noise=1e-3, name=f"e{s}") for s in range(2)]
    plain = estimate(msd, exps, params=list(TRUTH), bounds=BOUNDS, method="single_shooting")
    compiled = estimate(msd, exps, params=list(TRUTH), bounds=BOUNDS, method="single_shooting", jit=True)
    assert compiled.status == plain.status == "solved"
    np.testing.assert_allclose(list(compiled.estimates.values()), list(plain.estimates.values()), rtol=1e-9)
    np.testing.assert_allclose(list(compiled.stderr.values()), list(plain.stderr.values()), rtol=1e-7)
    # also the derivatives of jitted Functions, compiled when IPOPT first asks for them, went to the cache
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]


def test_a_diverged_estimate_has_no_covariance_but_a_record(msd):
    from workbench import identify

    exp = experiment(msd, TRUTH, samples=100)
    problem = identify._Problem(msd, [exp], list(TRUTH), fixed=None, bounds=None, free_x0=False, weights=None,
                                decimate=1, integrator="rk4", substeps=1)
    cov, cost, _ = identify._covariance(problem, np.array([1e300, 1.0, 1e-300]), [])
    assert np.all(np.isnan(cov)) and not np.isfinite(cost)
    cov, cost, _ = identify._robust_covariance(problem, np.array([1e300, 1.0, 1e-300]), [])
    assert np.all(np.isnan(cov)) and not np.isfinite(cost)
    with np.errstate(over="ignore", invalid="ignore"):  # residuals finite, their Jacobian's products not
        cov, cost, _ = identify._robust_covariance(problem, np.array([1e160, 1.0, 1e160]), [])
    assert np.all(np.isnan(cov))


def _encoder(y, rng, noise, q):
    """White noise, then rounding to multiples of q (a dithered encoder, as the hover study measures)."""
    return q * np.round((y + noise * rng.normal(size=y.shape)) / q)


def test_intervals_cover_the_truth_under_dithered_quantisation(msd):
    """Monte Carlo reference for the Gauss-Newton intervals: 40 measurement realisations of one
    mass-spring-damper experiment (free initial state too), read through a dithered encoder whose
    count is 1.5 noise standard deviations. Across realisations the spread of the estimates must
    match the reported standard errors (RMS z-score near 1; intervals 2x too narrow give 2) and the
    95 % intervals must hold the truth in about 95 % of the (parameter, realisation) pairs."""
    clean = experiment(msd, TRUTH, seed=3, samples=400, x0=(0.3, 0.0))
    rng = np.random.default_rng(11)
    names = ["k", "d", "m"]
    z, inside = [], []
    for r in range(40):
        y = _encoder(clean.y, rng, noise=0.004, q=0.006)
        exp = Experiment(clean.t, clean.u, y, x0=None, name=f"r{r}")
        res = estimate(msd, [exp], params=names, bounds=BOUNDS, method="single_shooting")
        assert res.status == "solved"
        z.append([(res.estimates[n] - TRUTH[n]) / res.stderr[n] for n in names])
        inside.append([res.intervals[n][0] <= TRUTH[n] <= res.intervals[n][1] for n in names])
    z = np.array(z)
    assert 0.75 < np.sqrt(np.mean(z**2)) < 1.3
    assert np.mean(inside) >= 0.88
    assert np.all(np.abs(np.mean(z, axis=0)) < 0.6)  # no bias from the quantisation


def test_quantiser_bias_equals_the_sum_over_the_counts():
    """E[Q(x + n)] - x in closed form against the expectation summed over the counts k with their
    probabilities Phi((k + 1/2) q - x) - Phi((k - 1/2) q - x) (Gaussian noise of standard deviation s)."""
    from scipy.stats import norm

    from workbench.identify import quantiser_bias

    for q, s in ((1.0, 0.26), (7.7e-4, 2e-4), (0.5, 0.05)):
        x = np.linspace(-3 * q, 3 * q, 61)
        k = np.arange(-40, 41)[:, None]
        exact = (k * q * (norm.cdf(((k + 0.5) * q - x) / s) - norm.cdf(((k - 0.5) * q - x) / s))).sum(axis=0) - x
        np.testing.assert_allclose(quantiser_bias(x, q, s), exact, atol=1e-12 * q)
        sym = ca.SX.sym("x")
        value = ca.Function("b", [sym], [quantiser_bias(sym, q, s)])(x[7])
        assert float(value) == pytest.approx(exact[7], abs=1e-12 * q)
    assert np.max(np.abs(quantiser_bias(np.linspace(0, 1, 101), 1.0, 0.26))) == pytest.approx(0.084, abs=2e-3)


def constant_output():
    bld = ModelBuilder("level")
    x = bld.state("x")
    c = bld.parameter("c", 0.0)
    return bld.build(f={"x": 0 * x}, outputs={"y": x + c})


def test_modelled_quantiser_removes_the_bias_of_a_resting_signal():
    """A level at rest read by a dithered encoder (count q, noise 0.26 q before the rounding): the
    mean reading misses the level by the quantiser's bias (0.08 q at 0.33 q), which 800 samples do not
    average out, so least squares on the readings puts the truth some 6 standard errors away. With
    the encoder modelled the estimates scatter about the truth by their standard errors (20 noise
    realisations: RMS z-score near 1, coverage about 95 %)."""
    model = constant_output()
    q, noise, level = 1e-3, 2.6e-4, 3.3e-4
    t = np.arange(800) * 1e-3
    rng = np.random.default_rng(5)
    z = {"plain": [], "modelled": []}
    for _ in range(20):
        y = _encoder(np.full((t.size, 1), level), rng, noise, q)
        exp = Experiment(t, np.zeros((t.size, 0)), y, x0=[0.0])
        for label, quantisation in (("plain", None), ("modelled", {"y": (q, noise)})):
            res = estimate(model, [exp], params=["c"], bounds={"c": (-5 * q, 5 * q)}, initial={"c": 0.1 * q},
                           method="single_shooting", quantisation=quantisation)
            z[label].append((res.estimates["c"] - level) / res.stderr["c"])
    plain, modelled = np.array(z["plain"]), np.array(z["modelled"])
    assert np.mean(plain) < -3 and np.all(np.abs(plain) > 1.96)  # the bias: E[Q(x + n)] - x = -0.08 q here
    assert 0.7 < np.sqrt(np.mean(modelled**2)) < 1.35
    assert np.mean(np.abs(modelled) < 1.96) >= 0.84


def test_quantisation_argument_errors(msd):
    exp = experiment(msd, TRUTH, noise=0.01)
    with pytest.raises(UnknownNameError, match="quantisation"):
        estimate(msd, [exp], params=["k"], quantisation={"speed": (1e-3, 1e-3)})
    with pytest.raises(InvalidValueError, match="at least 0.02 steps"):
        estimate(msd, [exp], params=["k"], quantisation={"pos": (1e-3, 0.0)})
    with pytest.raises(ArgumentTypeError, match="step, noise"):
        estimate(msd, [exp], params=["k"], quantisation={"pos": 1e-3})


@pytest.mark.parametrize("method", ["single_shooting", "multiple_shooting"])
def test_robust_stderr_matches_the_closed_form_sandwich(method):
    """y = [a S1, b S2] + noise whose standard deviation grows with time: the heteroscedasticity-
    consistent standard error of least squares is sqrt(n / (n - 2) sum S_i^2 e_i^2) / sum S_i^2."""
    model = linear_in_parameters()
    rng = np.random.default_rng(4)
    exps = []
    for s in range(2):
        clean = experiment(model, {"a": 2.0, "b": -0.5}, seed=s, x0=(0.0, 0.0), name=f"e{s}")
        scale = 0.002 + 0.3 * (clean.t[:, None] / clean.t[-1]) ** 3
        exps.append(Experiment(clean.t, clean.u, clean.y + scale * rng.normal(size=clean.y.shape), x0=(0.0, 0.0),
                               name=f"e{s}"))
    res = estimate(model, exps, params=["a", "b"], method=method, shooting_interval=100, covariance="robust")
    theta, _, _ = _ols(exps)
    n = 2 * sum(e.samples for e in exps)
    expected = []
    for j, value in enumerate(theta):
        S = np.concatenate([np.vstack([np.zeros((1, 2)), np.cumsum(e.u[:-1] * (e.t[1] - e.t[0]), axis=0)])[:, j]
                            for e in exps])
        y = np.concatenate([e.y[:, j] for e in exps])
        expected.append(np.sqrt(n / (n - 2) * np.sum(S**2 * (y - value * S) ** 2)) / np.sum(S**2))
    np.testing.assert_allclose([res.stderr["a"], res.stderr["b"]], expected, rtol=1e-6)
    plain = estimate(model, exps, params=["a", "b"], method=method, shooting_interval=100)
    assert abs(res.stderr["a"] / plain.stderr["a"] - 1) > 0.05  # unequal variances: not the Gauss-Newton value
    with pytest.raises(InvalidValueError, match="covariance"):
        estimate(model, exps, params=["a"], covariance="sandwich")
