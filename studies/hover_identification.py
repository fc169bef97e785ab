"""hover-identification: the two-step parameter identification of section 8.2 on synthetic lab data.

Truth: the full nonlinear model (8.23) with Table 8.5's full-nonlinear values and the equilibrium
angles of Table 8.2. The experiments are simulated at 1 ms with the estimator's integrator (RK4)
and measured as in the lab: the angles pass through optical encoders of ``encoder_counts`` counts
per revolution (default 8192, i.e. 0.77 mrad = 0.044 deg per count; our assumption, the thesis
does not state it) after white noise of ``noise`` rad has been added (it dithers the quantisation).

Experiments (8.2):

* librate: the hover is deflected from (phi_e, theta_e) by up to +-0.3 rad, the yaw is given a
  push (|dpsi| up to 1 rad/s), the rotors are off and the measurement starts at the release;
* actuated, in turn: voltage steps about single axes (square waves of one axis' voltage pair about
  2 V), random piecewise-constant voltages (held 0.25 s, 0.5-3.5 V), and smooth operator-like inputs
  (sums of sines per axis mixed onto the four rotors like a joystick); the voltages stay in
  [0, 4] V (8.30) and the model inputs are their squares (8.21).

The two-step procedure: step 1 fits the inertias and the friction coefficients (8.18) to the
librate experiments; step 2 fits all of them and the gains k_phi, k_theta, k_psi to the actuated
fitting experiments, started from step 1. The initial states of every experiment are estimated
with them (their guesses: the measured angles, Savitzky-Golay rates). One start of the chain is one
task, so ``--workers`` runs the multistart in parallel; the best start by its step-2 cost is kept.

Choice (tested): the equations of motion are homogeneous in (J, m_g,z, d_.,1, d_psi,2, k), so
angle data cannot fix their common scale; m_g,z is held at its true value (in the lab it is
measured statically) and every other parameter of Table 8.5 is estimated. In the linear variant
only the slopes of the friction at rest enter (d_phi,1, d_theta,1, d_psi,1 + d_psi,2+), so it
estimates J, d_phi,1, d_theta,1, d_psi,1 and the gains, d_psi,2+ held at its starting value.

The estimator models the encoder (``model_encoder``, default on; our addition, the thesis does
not discuss it): it compares the readings with their expectation E[Q(angle + noise)], a smooth
periodic function of the angle (:func:`workbench.identify.quantiser_bias`), because the rounding
error of a resting or slow angle is a bias, not white noise, and least squares on the raw readings
is biased with intervals that miss the truth. The readings' spread depends on where the angle sits
within a count, which the sandwich covariance accounts for (``covariance = "robust"``, in the
coverage config; the default ``"gauss-newton"`` s^2 (J'J)^-1 costs 0.2 s instead of 16 s). Only the
full variant models the encoder: the small-angle and linear models miss the angles by their structural
error, far more than a count, and the expectation's ripple of a count's period only makes their fit
harder (the linear step 1 ended in a numerical error with it). The ``coverage-NNN`` tasks measure the
coverage of the 95 % intervals over noise realisations (Monte Carlo), with and without the encoder
modelled.

Besides the tables of the thesis the report measures: noise-free recovery of the full model's
parameters, the truth inside the 95 % intervals, the time of one step-2 identification against
scipy.optimize.least_squares with finite-difference Jacobians on the same simulation, and the
success share of multiple and single shooting over the same starts.

The shooting comparison (``shooting_starts`` > 0) is designed for the case where single shooting
is known to fail: step 1 (inertias and friction, initial states free) on ``shooting_experiments``
librate experiments of ``shooting_duration`` s, i.e. several periods of a lightly damped free
oscillation (roll about 5.4 s, pitch about 3.8 s, damping ratios about 0.1), from starts far off:
a Latin hypercube log-uniform within [truth / shooting_spread, truth x shooting_spread] (and the
bounds) over all step-1 parameters. A wrong inertia detunes the simulated oscillation and its phase
drifts by a further fraction of a period every period, so the single-shooting cost over the
parameters has many local minima (and far parameters can make the simulation diverge). Multiple
shooting starts its node states from the measurements (the encoder angles and their Savitzky-Golay
rates, :func:`state_guess`), not from a simulation with the start's parameters, so every segment
starts on the data. Both methods get the same starts, data, bounds and IPOPT options. A reference
task solves from the truth. Success (:func:`shooting_success`): IPOPT converged, the cost is within
1e-6 (relative) of the lowest cost found by any task of either method, and Jx, Jy, Jz are within
1 % of the truth (the lowest cost is then the true minimum, not a local one both reached; their
standard errors at this noise are about 1e-4 relative). The report lists, per start, both
costs, statuses, iterations and times.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.stats
from scipy.signal import savgol_filter

from problems.hover import TABLE_8_2, TABLE_8_5, VOLTAGE_BOUNDS, Hover, linear_model
from workbench.errors import InvalidValueError
from workbench.identify import (
    METHODS,
    MIN_DITHER,
    Experiment,
    estimate,
    estimate_least_squares,
    expected_covariance,
    latin_hypercube,
    quantiser_bias,
    simulate,
)
from workbench.identify import validate as validate_fit
from workbench.model import Model

NAME = "hover-identification"

VARIANTS = ("full", "small_angle", "linear")
TRUTH = dict(TABLE_8_5["full"])
MECHANICAL = ["Jx", "Jy", "Jz", "d_phi0", "d_phi1", "d_theta0", "d_theta1", "d_psi0", "d_psi1", "d_psi2_pos",
              "d_psi2_neg"]
GAINS = ["k_phi", "k_theta", "k_psi"]
LINEAR_MECHANICAL = ["Jx", "Jy", "Jz", "d_phi1", "d_theta1", "d_psi1"]
#: physical bounds of the estimates
BOUNDS = {"Jx": (0.01, 3.0), "Jy": (0.01, 3.0), "Jz": (0.01, 3.0), "d_phi0": (0.0, 50.0), "d_phi1": (1e-4, 5.0),
          "d_theta0": (0.0, 50.0), "d_theta1": (1e-4, 5.0), "d_psi0": (1.0, 2000.0), "d_psi1": (0.0, 500.0),
          "d_psi2_pos": (1e-4, 5.0), "d_psi2_neg": (1e-4, 5.0), "k_phi": (1e-4, 1.0), "k_theta": (1e-4, 1.0),
          "k_psi": (1e-4, 1.0)}
ACTUATED_KINDS = ("steps", "random", "operator")
#: IPOPT options of both methods in the shooting comparison. The monotone (Fiacco-McCormick) barrier
#: update: with the adaptive one, multiple shooting stalled at a barrier parameter of 0.06 with
#: line-search steps of 1e-3 when the start's segments were far from continuous (one start of an
#: earlier 20-start design ran into the iteration limit) or ended in a failed restoration phase
SHOOTING_IPOPT = {"max_iter": 300, "mu_strategy": "monotone"}
#: success in the shooting comparison: cost within this of the lowest found (relative) ...
SHOOTING_COST_TOLERANCE = 1e-6
#: ... and the inertias within this of the truth (relative)
SHOOTING_INERTIA_TOLERANCE = 0.01
RAD2DEG = 180.0 / np.pi


@dataclass
class Config:
    seed: int = 0
    duration: float = 1.0
    librate_duration: float = 2.0
    dt: float = 1e-3
    librate: int = 2
    fitting: int = 2
    validation: int = 2
    noise: float = 2e-4
    encoder_counts: int = 8192
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))
    starts: int = 1
    start_spread: float = 1.5
    method: str = "multiple_shooting"
    shooting_interval: int = 100
    jit: bool = True
    noise_free: bool = True
    baseline: bool = True
    shooting_starts: int = 0
    shooting_spread: float = 3.0
    shooting_experiments: int = 1
    shooting_duration: float = 3.0
    coverage_realisations: int = 2
    coverage_from_truth: bool = False
    coverage_white: bool = False
    coverage_unmodelled: bool = False
    coverage_robust: bool = False
    model_encoder: bool = True
    covariance: str = "gauss-newton"


# ---------------------------------------------------------------------------------------------
# synthetic experiments
# ---------------------------------------------------------------------------------------------


def _voltages(kind: str, t: np.ndarray, rng: np.random.Generator, axis: int) -> np.ndarray:
    """(N, 4) rotor voltages of an actuated experiment."""
    lo, hi = VOLTAGE_BOUNDS
    if kind == "steps":
        U = np.full((t.size, 4), 2.0)
        amplitude = rng.uniform(0.6, 1.4)
        square = amplitude * np.sign(np.sin(2 * np.pi * t / (t[-1] / 2) + 1e-9))
        pairs = {0: ([1], [3]), 1: ([0], [2]), 2: ([0, 2], [1, 3])}[axis]  # roll, pitch, yaw (8.17)
        U[:, pairs[0]] += square[:, None]
        U[:, pairs[1]] -= square[:, None]
    elif kind == "random":
        hold = 250
        levels = rng.uniform(0.5, 3.5, size=(t.size // hold + 1, 4))
        U = np.repeat(levels, hold, axis=0)[:t.size]
    else:  # operator: smooth roll / pitch / yaw commands mixed like a joystick
        command = np.zeros((t.size, 3))
        for j in range(3):
            for _ in range(3):
                frequency, phase = rng.uniform(0.1, 1.0), rng.uniform(0, 2 * np.pi)
                command[:, j] += rng.uniform(0.2, 0.5) * np.sin(2 * np.pi * frequency * t + phase)
        r, p, y = command.T
        U = 2.0 + np.column_stack([p + y, r - y, -p + y, -r - y])
    return np.clip(U, lo, hi)


def _measure(X: np.ndarray, rng: np.random.Generator, noise: float, counts: int) -> np.ndarray:
    """Encoder readings of the angles: white noise, then quantisation to 2 pi / counts."""
    if counts <= 0:
        return X[:, :3] + noise * rng.normal(size=(X.shape[0], 3))
    q = 2 * np.pi / counts
    return q * np.round((X[:, :3] + noise * rng.normal(size=(X.shape[0], 3))) / q)


def experiments(kind: str, count: int, config: Config, offset: int = 0, noisy: bool = True,
                realisation: int | None = None) -> list[Experiment]:
    """Synthetic experiments of ``kind`` ("librate" or "actuated"), reproducible from the config's seed.

    Experiment ``i`` uses the seed (seed, kind, offset + i); actuated experiments cycle through
    steps (roll, pitch, yaw), random and operator inputs. ``x0`` is left free (None). A
    ``realisation`` r draws the measurement noise anew from the seed (seed, kind, offset + i, r):
    the same inputs and true motion, another noise and hence another quantisation error.
    """
    truth = Hover().model
    duration = config.librate_duration if kind == "librate" else config.duration
    t = np.arange(int(round(duration / config.dt)) + 1) * config.dt
    x_e = np.array([TABLE_8_2["phi_e"], TABLE_8_2["theta_e"], 0, 0, 0, 0])
    out = []
    for i in range(offset, offset + count):
        rng = np.random.default_rng([config.seed, 0 if kind == "librate" else 1, i])
        if kind == "librate":
            u = np.zeros((t.size, 4))
            x0 = x_e + np.array([*rng.uniform(-0.3, 0.3, 2), 0, 0, 0, rng.uniform(-1, 1)])
            label = f"librate-{i}"
        else:
            sub = ACTUATED_KINDS[i % 3]
            u = _voltages(sub, t, rng, axis=(i // 3 + 2) % 3) ** 2  # squared voltages (8.21); yaw first
            x0 = x_e.copy()
            label = f"{sub}-{i}"
        X = _states(truth, t, u, x0)
        if realisation is not None:
            rng = np.random.default_rng([config.seed, 0 if kind == "librate" else 1, i, realisation])
        y = _measure(X, rng, config.noise, config.encoder_counts) if noisy else X[:, :3]
        out.append(Experiment(t, u, y, name=label))
    return out


def _states(model: Model, t, u, x0) -> np.ndarray:
    """The true states, simulated with the estimator's integrator (RK4, one step per sample)."""
    return simulate(model, Experiment(t, u, np.zeros((t.size, model.ny)), x0=x0), states=True)


def state_guess(experiment: Experiment) -> np.ndarray:
    """Measured angles and their Savitzky-Golay derivatives (31 ms window) as the state guess."""
    dt = experiment.t[1] - experiment.t[0]
    window = min(31, experiment.samples - (1 - experiment.samples % 2))
    rates = savgol_filter(experiment.y, window, 3, deriv=1, delta=dt, axis=0)
    return np.column_stack([experiment.y, rates])


# ---------------------------------------------------------------------------------------------
# models and the two-step procedure
# ---------------------------------------------------------------------------------------------


def model_of(variant: str) -> Model:
    if variant == "full":
        return Hover().model
    if variant == "small_angle":
        return Hover(TABLE_8_5["full"], variant="small_angle").model
    if variant == "linear":
        return linear_model()
    raise InvalidValueError(f"variants: unknown variant {variant!r}; expected {VARIANTS}")


def free_parameters(variant: str, step: int) -> list[str]:
    mechanical = LINEAR_MECHANICAL if variant == "linear" else MECHANICAL
    return list(mechanical) + (GAINS if step == 2 else [])


def start_points(count: int, spread: float, seed: int) -> list[dict[str, float]]:
    """Latin-hypercube starts, log-uniform in [truth / spread, truth * spread] (within the bounds)."""
    box = {n: (max(v / spread, BOUNDS[n][0] or v / spread), min(v * spread, BOUNDS[n][1])) for n, v in TRUTH.items()
           if n != "mgz"}
    return latin_hypercube(box, count, seed=seed, log=list(box))


def _subset(point: dict, names: list[str]) -> dict:
    return {n: point[n] for n in names}


def _clipped(values: dict) -> dict:
    """IPOPT may end a hair outside a bound (its bound relaxation): a start inside them."""
    return {n: float(np.clip(v, *BOUNDS[n])) for n, v in values.items()}


def two_step(variant: str, start: dict, librate: list[Experiment], fitting: list[Experiment], method: str,
             interval: int, jit: bool = False, quantisation: dict | None = None,
             covariance: str = "gauss-newton") -> tuple:
    """Step 1 on the librate experiments, step 2 on the fitting experiments from step 1's estimates;
    ``quantisation`` (see :func:`encoder`) lets both compare the readings with their expectation,
    ``covariance`` is step 2's ("gauss-newton" or "robust", see :func:`workbench.identify.estimate`)."""
    model = model_of(variant)
    fixed = {"mgz": TRUTH["mgz"]}
    if variant == "linear":
        fixed["d_psi2_pos"] = start["d_psi2_pos"]
    common = dict(bounds=BOUNDS, method=method, fixed=fixed, shooting_interval=interval, state_guess=state_guess,
                  jit=jit, quantisation=quantisation)
    names1 = free_parameters(variant, 1)
    step1 = estimate(model, librate, params=names1, initial=_subset(start, names1),
                     **{**common, "bounds": _subset(BOUNDS, names1)})
    names2 = free_parameters(variant, 2)
    initial2 = _clipped({**_subset(start, names2), **step1.estimates})
    step2 = estimate(model, fitting, params=names2, initial=initial2, covariance=covariance,
                     **{**common, "bounds": _subset(BOUNDS, names2)})
    return model, step1, step2


def encoder(config: Config) -> dict[str, tuple[float, float]] | None:
    """The angles' encoder as the estimator models it (``model_encoder``): output -> (count, noise
    before the quantiser); None when the estimator takes the readings for the angles themselves."""
    if not config.model_encoder or config.encoder_counts <= 0:
        return None
    return {angle: (2 * np.pi / config.encoder_counts, config.noise) for angle in ("phi", "theta", "psi")}


def _mse_deg2(metrics: list[dict]) -> dict[str, dict[str, float]]:
    return {m["experiment"]: {k: v["mse"] * RAD2DEG**2 for k, v in m["outputs"].items()} for m in metrics}


# ---------------------------------------------------------------------------------------------
# study protocol
# ---------------------------------------------------------------------------------------------


def validate(config: Config) -> None:
    """Refuse a configuration before any task runs (the runner calls this)."""
    unknown = sorted(set(config.variants) - set(VARIANTS))
    if unknown:
        raise InvalidValueError(f"variants: unknown {unknown}; expected {list(VARIANTS)}")
    if config.covariance not in ("gauss-newton", "robust"):
        raise InvalidValueError(f"covariance: expected 'gauss-newton' or 'robust', got {config.covariance!r}")
    if config.method not in METHODS:
        raise InvalidValueError(f"method: expected one of {list(METHODS)}, got {config.method!r}")
    count = 2 * np.pi / config.encoder_counts if config.encoder_counts > 0 else 0.0
    if config.model_encoder and count > 0 and config.noise < MIN_DITHER * count:
        raise InvalidValueError(f"noise: the estimator models the encoder's readings through the noise before the "
                                f"quantiser, which needs at least {MIN_DITHER} counts (got {config.noise} rad); "
                                f"set model_encoder = false to fit the readings as the angles")
    for key in ("librate", "fitting", "validation"):
        if getattr(config, key) < 1:
            raise InvalidValueError(f"{key}: expected at least one experiment, got {getattr(config, key)}")


def tasks(config: Config) -> Iterable[dict]:
    validate(config)
    base = {"config": {k: v for k, v in config.__dict__.items()}}
    for start in range(config.starts):
        for variant in config.variants:
            yield {"id": f"chain-{variant}-{start:03d}", "kind": "chain", "variant": variant, "start": start, **base}
    if config.noise_free:
        yield {"id": "noise-free", "kind": "noise_free", **base}
    if config.baseline:
        yield {"id": "baseline", "kind": "baseline", **base}
    if config.shooting_starts:
        yield {"id": "shooting-reference", "kind": "shooting", "start": None, **base}
    for start in range(config.shooting_starts):
        yield {"id": f"shooting-{start:03d}", "kind": "shooting", "start": start, **base}
    for realisation in range(config.coverage_realisations):
        yield {"id": f"coverage-{realisation:03d}", "kind": "coverage", "realisation": realisation, **base}


def _config(spec: dict) -> Config:
    return Config(**spec["config"])


def run_task(spec: dict) -> dict:
    config = _config(spec)
    tic = time.perf_counter()
    record = {"noise_free": _noise_free, "baseline": _baseline, "shooting": _shooting,
              "coverage": _coverage}.get(spec["kind"], _chain)(spec, config)
    record["timing"] = {**record.get("timing", {}), "seconds": time.perf_counter() - tic}
    return record


def _chain(spec: dict, config: Config) -> dict:
    start = start_points(config.starts, config.start_spread, config.seed)[spec["start"]]
    librate = experiments("librate", config.librate, config)
    fitting = experiments("actuated", config.fitting, config)
    validating = experiments("actuated", config.validation, config, offset=config.fitting)
    quantisation = encoder(config) if spec["variant"] == "full" else None
    model, step1, step2 = two_step(spec["variant"], start, librate, fitting, config.method, config.shooting_interval,
                                   config.jit, quantisation, config.covariance)
    x0s = {}
    for e in validating:  # validation: initial state from the measurement (at rest)
        x0s[e.name] = state_guess(e)[0]
    checked = validate_fit(model, validating, {**step2.estimates, "mgz": TRUTH["mgz"]}, x0=x0s)
    return {"kind": "chain", "variant": spec["variant"], "start": spec["start"], "initial": start,
            "step1": _summary(step1), "step2": _summary(step2), "fitting_mse": _mse_deg2(step2.metrics),
            "validation_mse": _mse_deg2(checked), "librate_mse": _mse_deg2(step1.metrics),
            "yaw_probe": _yaw_probe(step2, fitting) if spec["variant"] == "full" else None,
            "timing": {"step1": step1.seconds, "step2": step2.seconds}}


def _coverage(spec: dict, config: Config) -> dict:
    """One noise realisation of the experiments: the full model's two-step chain from the first
    start (as ``chain-full-000``); with ``coverage_from_truth`` also step 2 from the truth (which
    minimum the chain finds), with ``coverage_unmodelled`` also the chain that takes the readings for
    the angles, with ``coverage_robust`` the chain's step 2 again with the other covariance
    (Gauss-Newton or sandwich), and with ``coverage_white`` the chain on unquantised white noise of
    the same standard deviation (what the encoder's quantisation does to the intervals)."""
    realisation = spec["realisation"]
    fitting = experiments("actuated", config.fitting, config, realisation=realisation)
    fits = {"chain": (_coverage_chain(config, realisation), fitting)}
    if config.coverage_from_truth:
        names = free_parameters("full", 2)
        fits["truth start"] = (estimate(Hover().model, fitting, params=names, initial=_subset(TRUTH, names),
                                        bounds=_subset(BOUNDS, names), fixed={"mgz": TRUTH["mgz"]},
                                        method=config.method, shooting_interval=config.shooting_interval,
                                        state_guess=state_guess, jit=config.jit, quantisation=encoder(config)),
                              fitting)
    if config.coverage_unmodelled:
        plain = Config(**{**config.__dict__, "model_encoder": False})
        fits["chain, encoder not modelled"] = (_coverage_chain(plain, realisation), fitting)
    if config.coverage_robust:
        chain = fits["chain"][0]
        other = "gauss-newton" if config.covariance == "robust" else "robust"
        fits[f"chain, {other} covariance"] = (estimate(
            Hover().model, fitting, params=list(chain.estimates), initial=_clipped(chain.estimates),
            bounds=_subset(BOUNDS, list(chain.estimates)), fixed={"mgz": TRUTH["mgz"]}, method=config.method,
            shooting_interval=config.shooting_interval, state_guess=state_guess, jit=config.jit,
            quantisation=encoder(config), covariance=other), fitting)
    if config.coverage_white:
        white = Config(**{**config.__dict__, "noise": measurement_sigma(config), "encoder_counts": 0})
        fits["chain, white noise"] = (_coverage_chain(white, realisation),
                                      experiments("actuated", white.fitting, white, realisation=realisation))
    keys = ("estimates", "stderr", "intervals", "cost", "status", "dof")
    return {"kind": "coverage", "realisation": realisation,
            "fits": {label: {**{key: res.to_dict()[key] for key in keys}, "yaw_probe": _yaw_probe(res, data)}
                     for label, (res, data) in fits.items()}}


def _coverage_chain(config: Config, realisation: int):
    librate = experiments("librate", config.librate, config, realisation=realisation)
    fitting = experiments("actuated", config.fitting, config, realisation=realisation)
    start = start_points(max(config.starts, 1), config.start_spread, config.seed)[0]
    return two_step("full", start, librate, fitting, config.method, config.shooting_interval, config.jit,
                    encoder(config), config.covariance)[2]


#: relative change of d_psi,0 of the stick-slip probe
YAW_PROBE_STEP = 1e-3
#: probe value (cost rise in noise variances) above which a fit sits at a stick-slip edge
EDGE_PROBE = 100.0


def _yaw_probe(result, fitting: list[Experiment]) -> float:
    """How sharply the fit depends on the yaw friction: the rise of the cost, in units of the noise
    variance s^2 = cost / dof, when d_psi,0 alone changes by 0.1 % (the larger of up and down; the
    initial states and the other parameters held, the angles simulated without the encoder). A smooth
    minimum gives a value of the order of 1 (d_psi,0's standard error is some 10 % of it); a minimum at
    the edge of the yaw's sticking, where a small change lets the yaw break away or stick and moves its
    final angle by counts, gives orders of magnitude more."""
    params = {**result.estimates, "mgz": TRUTH["mgz"]}

    def cost(values: dict) -> float:
        return sum(float(np.sum((simulate(Hover().model, e, values, result.x0[e.name]) - e.y) ** 2)) for e in fitting)

    base = cost(params)
    rises = [cost({**params, "d_psi0": params["d_psi0"] * factor}) - base
             for factor in (1 + YAW_PROBE_STEP, 1 - YAW_PROBE_STEP)]
    return float(max(rises) / (result.cost / max(result.dof, 1)))


def _summary(result) -> dict:
    record = result.to_dict()
    record["starts"] = [{k: v for k, v in s.items() if k != "seconds"} for s in record["starts"]]
    record.pop("seconds")
    return record


def measurement_sigma(config: Config) -> float:
    """Standard deviation of an angle measurement: the white noise and the encoder's quantisation
    (uniform over one count, q^2 / 12)."""
    q2 = (2 * np.pi / config.encoder_counts) ** 2 if config.encoder_counts > 0 else 0.0
    return float(np.sqrt(config.noise**2 + q2 / 12))


def identifiability(config: Config, names: list[str]) -> dict[str, float]:
    """Relative standard errors at the truth that the actuated fitting experiments give at the study's
    measurement noise (Gauss-Newton covariance, initial states estimated too)."""
    x_e = np.array([TABLE_8_2["phi_e"], TABLE_8_2["theta_e"], 0, 0, 0, 0])
    known = [Experiment(e.t, e.u, e.y, x0=x_e, name=e.name)
             for e in experiments("actuated", config.fitting, config, noisy=False)]
    cov = expected_covariance(Hover().model, known, names, measurement_sigma(config), values=TRUTH, free_x0=True,
                              jit=config.jit)
    return {n: float(np.sqrt(max(cov[i, i], 0.0)) / abs(TRUTH[n])) for i, n in enumerate(names)}


def _noise_free(spec: dict, config: Config) -> dict:
    """Step 2 of the full model on noise-free, unquantised data from a start 20 % off the truth, and
    which parameters these experiments identify at the study's noise level."""
    fitting = experiments("actuated", config.fitting, config, noisy=False)
    names = free_parameters("full", 2)
    relative_stderr = identifiability(config, names)
    start = {n: TRUTH[n] * (1.2 if i % 2 else 0.8) for i, n in enumerate(names)}
    start["d_theta0"] = 0.002
    res = estimate(Hover().model, fitting, params=names, initial=start, bounds=_subset(BOUNDS, names),
                   fixed={"mgz": TRUTH["mgz"]}, method=config.method, shooting_interval=config.shooting_interval,
                   state_guess=state_guess, ipopt_options={"tol": 1e-14, "acceptable_tol": 1e-12}, jit=config.jit)
    return {"kind": "noise_free", "estimates": res.estimates, "status": res.status, "cost": res.cost,
            "iterations": res.iterations, "relative_stderr": relative_stderr, "sigma": measurement_sigma(config)}


def _baseline(spec: dict, config: Config) -> dict:
    """One single-start step 2 (full model, the fitting experiments): IPOPT against scipy least_squares."""
    fitting = experiments("actuated", config.fitting, config)
    names = free_parameters("full", 2)
    start = _subset(start_points(1, config.start_spread, config.seed + 1)[0], names)
    common = dict(params=names, bounds=_subset(BOUNDS, names), initial=start, fixed={"mgz": TRUTH["mgz"]},
                  state_guess=state_guess, jit=config.jit)
    model = Hover().model
    # compile (or load) the model's Functions first: the times below are those of the solves
    estimate(model, fitting[:1], method="single_shooting", **common, covariance=False, ipopt_options={"max_iter": 1})
    tic = time.perf_counter()
    ours = estimate(model, fitting, method=config.method, shooting_interval=config.shooting_interval, **common,
                    covariance=False)
    ours_wall = time.perf_counter() - tic
    tic = time.perf_counter()
    single = estimate(model, fitting, method="single_shooting", **common, covariance=False)
    single_wall = time.perf_counter() - tic
    tic = time.perf_counter()
    peer = estimate_least_squares(model, fitting, covariance=False, **common)
    peer_wall = time.perf_counter() - tic
    rows = []
    for label, res in ((f"IPOPT, {config.method.replace('_', ' ')}", ours),
                           ("IPOPT, single shooting", single),
                           ("scipy least_squares (2-point FD)", peer)):
        rows.append({"solver": label, "status": res.status, "cost": res.cost, "iterations": res.iterations,
                     "max_rel_error": max(abs(res.estimates[n] / TRUTH[n] - 1) for n in names if n != "d_theta0")})
    return {"kind": "baseline", "rows": rows,
            "timing": {"ours": ours_wall, "single": single_wall, "scipy": peer_wall}}


def shooting_experiments(config: Config) -> list[Experiment]:
    """The librate experiments of the shooting comparison: the first ``shooting_experiments`` librate
    experiments, ``shooting_duration`` long (free, lightly damped oscillations, initial states free)."""
    long = replace(config, librate_duration=config.shooting_duration)
    return experiments("librate", config.shooting_experiments, long)


def shooting_starts(config: Config) -> list[dict[str, float]]:
    """The comparison's starts: a Latin hypercube, log-uniform in [truth / spread, truth * spread]
    (within the bounds), over step 1's parameters."""
    names = free_parameters("full", 1)
    return [_subset(p, names) for p in start_points(config.shooting_starts, config.shooting_spread, config.seed + 2)]


def _shooting(spec: dict, config: Config) -> dict:
    """Step 1 of the full model on the comparison's librate experiments from one start (``start``
    None: the truth, the reference), by multiple and by single shooting with the same options."""
    names = free_parameters("full", 1)
    start = _subset(TRUTH, names) if spec["start"] is None else shooting_starts(config)[spec["start"]]
    data = shooting_experiments(config)
    rows = {}
    for method in METHODS:
        tic = time.perf_counter()
        res = estimate(Hover().model, data, params=names, initial=start, bounds=_subset(BOUNDS, names),
                       fixed={"mgz": TRUTH["mgz"]}, method=method, shooting_interval=config.shooting_interval,
                       state_guess=state_guess, covariance=False, ipopt_options=SHOOTING_IPOPT, jit=config.jit)
        rows[method] = {"status": res.status, "solver_status": res.solver_status, "cost": res.cost,
                        "iterations": res.iterations, "seconds": time.perf_counter() - tic,
                        "estimates": res.estimates}
    return {"kind": "shooting", "start": spec["start"], "initial": start, "methods": rows,
            "ipopt_options": dict(SHOOTING_IPOPT)}


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------


def _best(records: list[dict], variant: str) -> dict | None:
    chains = [r for r in records if r.get("kind") == "chain" and r["variant"] == variant]
    converged = [r for r in chains if r["step2"]["status"] in ("solved", "acceptable")] or chains
    return min(converged, key=lambda r: r["step2"]["cost"]) if converged else None


def _mse_sum(table: dict) -> float:
    return float(sum(sum(row.values()) for row in table.values()))


def summarize(records: list[dict], config: Config) -> dict:
    tables, notes, figures = {}, [], {}
    best = {v: _best(records, v) for v in config.variants}
    best = {v: r for v, r in best.items() if r is not None}
    if best:
        tables["MSE sums on the fitting experiments (Table 8.3 analogue, deg^2)"] = [
            {"model variant": v, "MSE sum": _mse_sum(r["fitting_mse"]), "step-2 cost (rad^2)": r["step2"]["cost"],
             "status": r["step2"]["status"], "starts": sum(1 for x in records if x.get("variant") == v)}
            for v, r in best.items()]
        tables["MSE sums on the validation experiments (Table 8.4 analogue, deg^2)"] = [
            {"model variant": v, "MSE sum": _mse_sum(r["validation_mse"])} for v, r in best.items()]
        tables["Estimates (Table 8.5 analogue)"] = _estimate_rows(best)
        if "full" in best:
            notes.append(_coverage_note(best["full"]))
            flagged = best["full"]["step2"]["poorly_identifiable"]
            notes.append("Poorly identifiable pairs (|correlation| > 0.95) of the full model's step 2: "
                         + (", ".join(f"{a}/{b} ({c:+.3f})" for a, b, c in flagged) if flagged else "none") + ".")
        figures.update(_figures(best, config))
    for r in records:
        if r.get("kind") == "noise_free":
            tables["Noise-free recovery (full model, step 2)"] = _recovery_rows(r)
            notes.append(_recovery_note(r))
        if r.get("kind") == "baseline":
            rows = []
            for row, seconds in zip(r["rows"], (r["timing"]["ours"], r["timing"]["single"], r["timing"]["scipy"])):
                rows.append({**row, "seconds": seconds, "scipy time / this": r["timing"]["scipy"] / seconds})
            tables["One step-2 identification: IPOPT (exact derivatives) against scipy least_squares"] = rows
            notes.append(_speed_note(r, config))
    shooting = [r for r in records if r.get("kind") == "shooting"]
    if shooting:
        tables.update(_shooting_tables(shooting))
        notes.append(_shooting_note(shooting, config))
        figures["shooting_costs"] = _shooting_figure(shooting)
    coverage = [r for r in records if r.get("kind") == "coverage"]
    if coverage:
        for label in coverage[0]["fits"]:
            tables[f"Monte Carlo coverage of the 95 % intervals (full model, {label})"] = _coverage_rows(coverage,
                                                                                                          label)
        notes.append(_monte_carlo_note(coverage))
        notes.append(_quantisation_note(config))
    if best:
        notes.append(_thesis_note(best))
    return {"tables": tables, "figures": figures, "notes": notes}


def _speed_note(record: dict, config: Config) -> str:
    single, peer = record["rows"][1], record["rows"][2]
    ours, scipy = record["timing"]["single"], record["timing"]["scipy"]
    return (f"Speed, one step-2 identification of the full model ({config.fitting} experiments of "
            f"{config.duration:g} s, the same start, measured one after the other in one process): IPOPT single "
            f"shooting with the Gauss-Newton Hessian from compiled forward sensitivities took {ours:.2f} s and "
            f"reached the cost {single['cost']:.7g}; scipy least_squares with 2-point finite differences on the "
            f"same compiled simulation took {scipy:.2f} s and reached {peer['cost']:.7g} ({scipy / ours:.1f}x; "
            f"cost difference {single['cost'] / peer['cost'] - 1:+.2e} relative). The compilation of the model's "
            f"Functions is not in these times (it is done once per machine and reused).")


def _identifiable(relative_stderr: float) -> bool:
    """Identifiable from the experiments: the 95 % interval at the study's noise excludes zero."""
    return 1.96 * relative_stderr < 1.0


def _recovery_rows(record: dict) -> list[dict]:
    return [{"parameter": n, "truth": TRUTH[n], "estimate": v, "relative error": v / TRUTH[n] - 1,
             "relative standard error at the noise": record["relative_stderr"][n],
             "identifiable": "yes" if _identifiable(record["relative_stderr"][n]) else "no"}
            for n, v in record["estimates"].items()]


def _recovery_note(record: dict) -> str:
    rows = _recovery_rows(record)
    good = [x for x in rows if x["identifiable"] == "yes"]
    bad = [x["parameter"] for x in rows if x["identifiable"] == "no"]
    worst = max((abs(x["relative error"]) for x in good), default=float("nan"))
    recovered = sum(abs(x["relative error"]) <= 1e-3 for x in good)
    overall = sum(abs(x["relative error"]) <= 1e-3 for x in rows)
    text = (f"Noise-free data: {recovered} of the {len(good)} identifiable parameters are recovered within 0.1 % "
            f"(largest relative error {worst:.2e}), and {overall} of all {len(rows)} "
            f"(status {record['status']}, {record['iterations']} iterations). "
            f"Identifiable means that the Gauss-Newton covariance at the truth, at the study's measurement noise "
            f"(sigma = {record['sigma']:.2e} rad: white noise and the encoder's quantisation), gives a 95 % "
            f"interval that excludes zero (1.96 x relative standard error < 1).")
    if bad:
        text += (f" Not identifiable from these experiments: {', '.join(bad)} (relative standard errors "
                 + ", ".join(f"{record['relative_stderr'][n]:.3g}" for n in bad)
                 + "): their effect on the angles is of the order of the measurement noise or below, so "
                 "noisy data cannot fix them, although noise-free data do.")
    return text


def _estimate_rows(best: dict) -> list[dict]:
    rows = []
    for name in list(TRUTH):
        row = {"parameter": name, "truth": TRUTH[name], "Table 8.5 small angle": TABLE_8_5["small_angle"][name]}
        for variant, record in best.items():
            est = record["step2"]["estimates"]
            if name in est:
                lo, hi = record["step2"]["intervals"][name]
                row[variant] = est[name]
                row[f"{variant} 95% interval"] = f"[{lo:.5g}, {hi:.5g}]"
            else:
                row[variant] = "fixed" if name == "mgz" or variant != "linear" else "-"
        rows.append(row)
    return rows


def _coverage_note(record: dict) -> str:
    intervals = record["step2"]["intervals"]
    inside = [n for n, (lo, hi) in intervals.items() if lo <= TRUTH[n] <= hi]
    share = len(inside) / len(intervals)
    outside = sorted(set(intervals) - set(inside))
    tail = f"; outside: {', '.join(outside)}." if outside else "."
    text = (f"Noisy, quantised data: the truth lies inside the 95 % interval for {len(inside)} of {len(intervals)} "
            f"parameters ({100 * share:.0f} %; intervals true to the data's noise hold it for about 95 %)" + tail)
    probe = record.get("yaw_probe")
    if probe is not None:
        text += (f" A 0.1 % change of d_psi,0 alone raises this fit's cost by {probe:.3g} noise variances: "
                 + ("the minimum lies at a stick-slip edge of the yaw (see the Monte Carlo coverage below)."
                    if probe > EDGE_PROBE else "a smooth minimum."))
    return text


def _z_scores(fit: dict) -> dict[str, float]:
    """|estimate - truth| / standard error per parameter (inf for a zero standard error)."""
    with np.errstate(divide="ignore"):
        return {n: float(abs(v - TRUTH[n]) / fit["stderr"][n]) if fit["stderr"][n] > 0 else float("inf")
                for n, v in fit["estimates"].items()}


def _inside(fit: dict) -> dict[str, bool]:
    return {n: bool(lo <= TRUTH[n] <= hi) for n, (lo, hi) in fit["intervals"].items()}


def _coverage_rows(records: list[dict], label: str) -> list[dict]:
    """Per parameter over the noise realisations: the share with the truth inside the 95 % interval
    and the z-scores |estimate - truth| / standard error (about 0.8 mean, 1 RMS for true intervals)."""
    fits = [r["fits"][label] for r in records]
    names = list(fits[0]["estimates"])
    inside = np.array([[_inside(f)[n] for n in names] for f in fits])
    z = np.array([[_z_scores(f)[n] for n in names] for f in fits])
    rows = [{"parameter": n, "realisations": len(fits), "truth inside": float(inside[:, j].mean()),
             "mean |z|": float(np.mean(z[:, j])), "RMS z": float(np.sqrt(np.mean(z[:, j] ** 2))),
             "largest |z|": float(np.max(z[:, j]))} for j, n in enumerate(names)]
    rows.append({"parameter": "all (parameter, realisation) pairs", "realisations": len(fits),
                 "truth inside": float(inside.mean()), "mean |z|": float(np.mean(z)),
                 "RMS z": float(np.sqrt(np.mean(z**2))), "largest |z|": float(np.max(z))})
    return rows


def _at_edge(fit: dict) -> bool:
    return fit["yaw_probe"] > EDGE_PROBE


def _monte_carlo_note(records: list[dict]) -> str:
    parts = []
    for label in records[0]["fits"]:
        fits = [r["fits"][label] for r in records]
        inside = np.array([list(_inside(f).values()) for f in fits])
        solved = sum(f["status"] in ("solved", "acceptable") for f in fits)
        edge = np.array([_at_edge(f) for f in fits])
        text = (f"{label}: {100 * inside.mean():.1f} % of {inside.size} (parameter, realisation) pairs, {solved} of "
                f"{len(fits)} fits solved, {int(edge.sum())} at a stick-slip edge")
        if edge.any() and not edge.all():
            text += f" (the others: {100 * inside[~edge].mean():.1f} %)"
        parts.append(text)
    n = len(records[0]["fits"]["chain"]["estimates"])
    least = int(np.ceil(0.9 * n))
    chance = scipy.stats.binom.sf(least - 1, n, 0.95)
    return (f"Monte Carlo coverage over {len(records)} noise realisations (the same inputs and true motion, the "
            f"white noise and so the quantisation error drawn anew): the truth lies inside the 95 % interval for "
            + "; ".join(parts) + f". A fit is at a stick-slip edge when a 0.1 % change of d_psi,0 alone raises the "
            f"cost by more than {EDGE_PROBE:g} noise variances (a smooth minimum: of the order of 1). One realisation "
            f"cannot show 90 % coverage: with exact 95 % intervals, at least {least} of {n} parameters are covered "
            f"with probability {chance:.2f} only.")


def _quantisation_note(config: Config) -> str:
    """Why the encoder must be modelled, with its numbers at this configuration."""
    if config.encoder_counts <= 0:
        return "The angles are measured without an encoder (white noise only)."
    count = 2 * np.pi / config.encoder_counts
    dither = max(config.noise, MIN_DITHER * count)
    bias = float(np.max(np.abs(quantiser_bias(np.linspace(0, count, 401), count, dither))))
    samples = int(round(config.duration / config.dt)) + 1
    averaged = measurement_sigma(config) / np.sqrt(samples)
    low, high = _reading_spread(config)
    return (f"Cause of intervals that miss the truth: the encoder's error is not white noise about the angle. The "
            f"reading Q(angle + noise) rounds to a count of {count:.3g} rad after white noise of {config.noise:g} rad "
            f"({config.noise / count:.2f} counts); its error has the standard deviation "
            f"{measurement_sigma(config):.3g} rad per sample, but its mean E[Q(angle + noise)] - angle is a periodic "
            f"function of the angle, up to "
            f"{bias:.3g} rad ({bias / count:.3f} counts), the same whenever the angle passes the same place. On an "
            f"angle at rest or moving slowly, and the hover's angles rest at the start of every actuated experiment, "
            f"it is a bias that the samples do not average out (the noise of a mean over one experiment's "
            f"{samples} samples is {averaged:.2g} rad). Least squares that takes the readings for the angles then "
            f"fits the bias: the estimates move by several standard errors, and the yaw's friction at low speed, "
            f"which decides whether the yaw sticks or slips by a fraction of a count, is pushed to the edge of "
            f"sticking, where the Gauss-Newton standard errors collapse. The estimator therefore compares the "
            f"readings with their expectation (workbench.identify.quantiser_bias, model_encoder = true); the "
            f"residuals are then zero-mean and independent given the motion. Their spread still depends on where "
            f"the angle sits within a count (standard deviation {low:.3g} to {high:.3g} rad), which the sandwich "
            f"covariance (covariance = \"robust\") accounts for and s^2 (J'J)^-1 does not; this run uses "
            f"{config.covariance}. With unquantised white noise of the same standard deviation the plain least "
            f"squares holds the truth in about 95 % (the white-noise rows of the Monte Carlo, when run).")


def _reading_spread(config: Config) -> tuple[float, float]:
    """Smallest and largest standard deviation of an encoder reading given the angle (over one
    count), from the probabilities of the neighbouring counts."""
    count = 2 * np.pi / config.encoder_counts
    angle = np.linspace(0, count, 201)
    k = np.arange(-8, 9)[:, None]
    noise = max(config.noise, MIN_DITHER * count)
    p = scipy.stats.norm.cdf(((k + 0.5) * count - angle) / noise) - scipy.stats.norm.cdf(((k - 0.5) * count - angle)
                                                                                         / noise)
    mean = (k * count * p).sum(axis=0)
    sd = np.sqrt(np.clip(((k * count) ** 2 * p).sum(axis=0) - mean**2, 0, None))
    return float(sd.min()), float(sd.max())


def shooting_success(record: dict, best_cost: float) -> bool:
    """A start of the shooting comparison succeeds when IPOPT converged (solved or acceptable), its
    cost is within SHOOTING_COST_TOLERANCE (relative) of the lowest cost found by any start of either
    method or the truth-started reference, and each inertia is within SHOOTING_INERTIA_TOLERANCE of
    the truth (so that the lowest cost is the true minimum, not a shared local one)."""
    if record["status"] not in ("solved", "acceptable") or not np.isfinite(record["cost"]):
        return False
    inertias = all(abs(record["estimates"][n] / TRUTH[n] - 1) <= SHOOTING_INERTIA_TOLERANCE for n in ("Jx", "Jy", "Jz"))
    return inertias and record["cost"] <= best_cost * (1 + SHOOTING_COST_TOLERANCE)


def _lowest_cost(records: list[dict]) -> float:
    costs = [m["cost"] for r in records for m in r["methods"].values() if np.isfinite(m["cost"])]
    return min(costs) if costs else float("nan")


def _inertia_error(record: dict) -> float:
    return max(abs(record["estimates"][n] / TRUTH[n] - 1) for n in ("Jx", "Jy", "Jz"))


def _shooting_tables(records: list[dict]) -> dict[str, list[dict]]:
    best = _lowest_cost(records)
    starts = sorted((r for r in records if r["start"] is not None), key=lambda r: r["start"])
    summary = []
    for method in METHODS:
        results = [r["methods"][method] for r in starts]
        success = [shooting_success(m, best) for m in results]
        summary.append({"method": method.replace("_", " "), "starts": len(results), "successes": int(sum(success)),
                        "success share": float(np.mean(success)) if results else float("nan"),
                        "median iterations": float(np.median([m["iterations"] for m in results])) if results else 0,
                        "total seconds": float(sum(m["seconds"] for m in results))})
    per_start = []
    for r in sorted(records, key=lambda r: -1 if r["start"] is None else r["start"]):
        row = {"start": "truth" if r["start"] is None else r["start"],
               **{f"{n}/true at start": r["initial"][n] / TRUTH[n] for n in ("Jx", "Jy", "Jz")}}
        for method, short in zip(METHODS, ("MS", "SS")):
            m = r["methods"][method]
            row.update({f"{short} status": m["status"], f"{short} cost (rad^2)": m["cost"],
                        f"{short} cost / lowest - 1": m["cost"] / best - 1,
                        f"{short} iterations": m["iterations"], f"{short} seconds": m["seconds"],
                        f"{short} max inertia error": _inertia_error(m),
                        f"{short} success": "yes" if shooting_success(m, best) else "no"})
        per_start.append(row)
    return {"Multiple against single shooting from the same far starts (librate, step 1)": summary,
            "Shooting comparison per start (MS multiple, SS single shooting)": per_start}


def _failures(records: list[dict], method: str) -> str:
    best = _lowest_cost(records)
    failed = [r["methods"][method] for r in records if r["start"] is not None
              and not shooting_success(r["methods"][method], best)]
    if not failed:
        return "none"
    counts: dict[str, int] = {}
    for m in failed:
        label = m["status"] if m["status"] not in ("solved", "acceptable") else "converged elsewhere"
        counts[label] = counts.get(label, 0) + 1
    return ", ".join(f"{n} {label}" for label, n in sorted(counts.items()))


def _shooting_note(records: list[dict], config: Config) -> str:
    return (f"Shooting comparison: step 1 of the full model ({len(free_parameters('full', 1))} parameters: "
            f"inertias and friction coefficients, m_g,z fixed, initial states free) on "
            f"{config.shooting_experiments} librate experiment(s) of {config.shooting_duration:g} s, from "
            f"{config.shooting_starts} Latin-hypercube starts "
            f"log-uniform within [truth / {config.shooting_spread:g}, truth x {config.shooting_spread:g}] (and the "
            f"bounds), the same starts and IPOPT options for both methods. The free oscillation is lightly damped, "
            f"so a wrong inertia shifts the simulated phase more with every period and the single-shooting cost "
            f"has many local minima, and far parameters can make the simulation diverge; multiple shooting "
            f"({config.shooting_interval} samples per segment) starts its "
            f"node states from the measurements (encoder angles, Savitzky-Golay rates), so each segment starts on "
            f"the data whatever the parameters. A start succeeds when IPOPT converged, its cost is within "
            f"{SHOOTING_COST_TOLERANCE:g} (relative) of the lowest cost found by any start of either method or by "
            f"the reference started at the truth ({_lowest_cost(records):.9g} rad^2), and Jx, Jy, Jz are within "
            f"{100 * SHOOTING_INERTIA_TOLERANCE:g} % of the truth. The cost is the single-shooting sum of "
            f"squares at the estimate for both methods, so a multiple-shooting cost at the lowest one also shows "
            f"that its continuity constraints were met. IPOPT options of both: {records[0].get('ipopt_options')}. "
            f"Failed starts: "
            f"multiple shooting {_failures(records, METHODS[0])}; single shooting {_failures(records, METHODS[1])} "
            f"(numerical_error: IPOPT stopped on a simulation that diverged or a failed restoration phase).")


def _shooting_figure(records: list[dict]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    best = _lowest_cost(records)
    starts = sorted((r for r in records if r["start"] is not None), key=lambda r: r["start"])
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for method, marker in zip(METHODS, ("o", "x")):
        excess = [max(r["methods"][method]["cost"] / best - 1, 1e-12) if np.isfinite(r["methods"][method]["cost"])
                  else np.nan for r in starts]
        ax.semilogy([r["start"] for r in starts], excess, marker, label=method.replace("_", " "))
    ax.axhline(SHOOTING_COST_TOLERANCE, color="k", lw=0.8, ls="--", label="success tolerance")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("start")
    ax.set_ylabel("cost / lowest cost - 1")
    ax.set_title("Final cost per start (floored at 1e-12)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    rows = [{"start": r["start"], **{m: r["methods"][m]["cost"] for m in METHODS}} for r in starts]
    return fig, rows


def _figures(best: dict, config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {}
    librate = experiments("librate", 1, config)
    fitting = experiments("actuated", min(config.fitting, 2), config)
    validating = experiments("actuated", 1, config, offset=config.fitting)
    panels = [("librate", librate[0], "step1", "Fig. 8.6 analogue: librate experiment (step 1)"),
              ("fitting", fitting[-1], "step2", "Fig. 8.8 analogue: an actuated fitting experiment"),
              ("validation", validating[0], "step2", "Fig. 8.9 analogue: a validation experiment")]
    for label, exp, step, title in panels:
        fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        rows = []
        for i in range(3):
            axes[i].plot(exp.t, exp.y[:, i] * RAD2DEG, "k.", ms=1, label="measured")
        for variant, record in best.items():
            if label == "librate" and variant != "full":
                continue
            x0 = record[step]["x0"].get(exp.name) if "x0" in record[step] else None
            x0 = state_guess(exp)[0] if x0 is None else np.asarray(x0)
            params = {**record[step]["estimates"], "mgz": TRUTH["mgz"]}
            y_sim = simulate(model_of(variant), exp, params, x0)
            for i in range(3):
                axes[i].plot(exp.t, y_sim[:, i] * RAD2DEG, lw=1, label=variant.replace("_", " "))
            rows.append({"variant": variant, "experiment": exp.name})
        for i, angle in enumerate(("phi", "theta", "psi")):
            axes[i].set_ylabel(f"{angle} (deg)")
        axes[0].legend(loc="upper right", fontsize=7)
        axes[-1].set_xlabel("time (s)")
        axes[0].set_title(title)
        fig.tight_layout()
        figures[f"{label}_experiment"] = (fig, rows)
    return figures


def _thesis_note(best: dict) -> str:
    fit = {v: _mse_sum(r["fitting_mse"]) for v, r in best.items()}
    order = sorted(fit, key=fit.get)
    return ("Agreement with the thesis: as in Table 8.3 the full nonlinear model " +
            ("has" if order[0] == "full" else "does not have") +
            f" the smallest MSE sum on the fitting data (order: {', '.join(order)}). Our data come from the full "
            "model itself, so its MSE is the measurement noise alone (about 0.02 deg^2 per angle), far below the "
            "thesis' laboratory values (2631.7 deg^2 over eleven experiments); the small-angle and linear "
            "models show their structural error. m_g,z is fixed at its true value (the scale of the "
            "homogeneous equations), so the estimates compare with Table 8.5's full column directly; the "
            "thesis' small-angle column is a different scaling of a different model and is listed for reference.")


def measure_scaling(config_name: str = "multistart", repeats: int = 2) -> list[dict]:
    """Wall time of the same run with ``--workers 1`` and ``--workers 2``, alternated ``repeats``
    times, each into a fresh directory; the model's compiled Functions are built (or loaded) once
    first, as every later run on the machine finds them."""
    import tempfile

    from workbench.runner import build_config, load_study, resolve_config_file, run_study

    study = load_study(NAME)
    config = build_config(study, resolve_config_file(study, config_name))
    one = experiments("actuated", 1, config)
    names = free_parameters("full", 2)
    estimate(Hover().model, one, params=names, bounds=_subset(BOUNDS, names), fixed={"mgz": TRUTH["mgz"]},
             initial=_subset(TRUTH, names), method="single_shooting", covariance=False, jit=config.jit,
             ipopt_options={"max_iter": 1})
    rows = []
    with tempfile.TemporaryDirectory() as root:
        for repeat in range(repeats):
            times = {}
            for workers in (1, 2):
                result = run_study(study, config, Path(root) / f"w{workers}-{repeat}", workers=workers, progress=False,
                                   report=False)
                times[workers] = result.seconds
            rows.append({"repeat": repeat, "workers 1 [s]": times[1], "workers 2 [s]": times[2],
                         "speed-up": times[1] / times[2]})
            print(rows[-1], flush=True)
    return rows


if __name__ == "__main__":
    # python -m studies.hover_identification scaling [REPEATS]: the multistart's speed-up from a second worker
    if sys.argv[1:2] == ["scaling"]:
        measure_scaling(repeats=int(sys.argv[2]) if len(sys.argv) > 2 else 2)
    else:
        from workbench.runner import print_serial_run

        print_serial_run(sys.modules[__name__], Config())
