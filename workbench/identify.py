"""Parameter identification of a :class:`~workbench.model.Model` as NLPs (grey-box estimation).

The thesis identifies the hover (section 8.2) by minimising the sum of squared errors between
measured and simulated outputs over a set of experiments, with bounded physical parameters and
several starting points. This module builds that problem for any Model::

    from workbench.identify import Experiment, estimate, validate
    exp = Experiment(t, u, y, x0=None, name="step1")     # u (N, nu), y (N, ny) of the model's outputs
    res = estimate(model, [exp], params=["k", "d"], bounds={"k": (0, 10)},
                   method="multiple_shooting", starts=1)
    res.estimates, res.stderr, res.intervals, res.cost, res.status, res.metrics

Conventions (the choices where one has to be made):

* Sampling: ``t`` is uniform with step dt; ``u[k]`` is held over [t_k, t_k+1) (zero-order hold) and
  ``y[k]`` is measured at t_k. The simulation x_k+1 = F(x_k, u_k, p) uses the model's one-step RK4
  (``integrator="rk4"``, ``substeps``) or CVODES Function over dt; y_k = h(x_k, p).
* Cost: the sum of squared errors, weighted per output, over the cost samples (every ``decimate``-th
  sample) of all experiments: cost = sum_e sum_k sum_i w_i (y_ik - yhat_ik)^2. IPOPT minimises
  cost / cost(start), so that its tolerances act relative to the misfit; a start whose cost falls
  by more than a factor 1000 is solved once more from its solution, scaled by the cost there.
  ``result.cost`` is the sum itself.
* Free parameters are scaled by their starting values (or by their bounds when that value is zero),
  so the NLP's variables are of order one. Fixed parameters keep the model's defaults or ``fixed``.
* Initial states: an experiment's ``x0`` is used as given; ``x0=None`` makes every initial state a
  free variable of the NLP; ``free_x0`` frees given initial states too (True, or a list of names).
* Single shooting: the simulation is the NLP's function (``Function.mapaccum`` over the samples).
  Multiple shooting: the states at shooting nodes every ``shooting_interval`` samples are NLP
  variables, each segment is simulated from its node (``Function.map`` over the segments), and
  continuity constraints join the segments. Node states start from ``state_guess`` (a callable
  experiment -> (N, nx) array) or from the simulation with the start parameters, with the states
  that are outputs replaced by their measurements.
* Derivatives are exact. ``hessian="gauss-newton"`` (default) gives IPOPT the gradient 2 J'r and
  the Gauss-Newton Hessian 2 J'J of the residuals r (J = dr/dw; the continuity constraints'
  curvature left out) and the constraint Jacobian, all from forward sensitivities propagated with
  the states through each shooting segment (:class:`_Segments`), computed once per iterate;
  ``hessian="exact"`` lets CasADi differentiate the simulation for the exact Hessian of the
  Lagrangian. ``jit=True`` compiles the Functions to C (a library cache shared by later processes,
  :func:`compile_cache`).
* Uncertainty: the Gauss-Newton covariance cov = s^2 (J'J)^-1 of the single-shooting residuals at
  the estimate, J with respect to the free parameters and free initial states (physical units),
  s^2 = cost / (n - n_free). Standard errors are its diagonal's roots, the 95 % intervals use
  Student's t with n - n_free degrees of freedom; parameter pairs with |correlation| > 0.95 are
  flagged as poorly identifiable. ``covariance="robust"`` gives the sandwich (J'J)^-1 J' diag(e^2) J
  (J'J)^-1 n / (n - n_free) instead, for independent errors of unequal variance.
* Quantised outputs: an encoder reads Q(y + n), Q rounding to its step, n Gaussian noise. Its error
  is not white noise about y: its mean E[Q(y + n)] - y is a smooth periodic function of y
  (:func:`quantiser_bias`), the same whenever the output passes the same place, so on slow or
  resting signals it is a bias that no amount of samples averages out, and least squares on
  y - Q(y + n) is biased with too narrow intervals. ``quantisation`` makes the model's prediction
  the reading's expectation y + E[Q(y + n)] - y; the residuals are then independent, zero-mean given
  the motion (the noise is white and the quantiser has no memory), as the covariance assumes.
* Fit per output: MSE and the fit % 100 (1 - ||y - yhat|| / ||y - mean(y)||) (the normalised RMSE
  of the usual system-identification tools), over all samples of an experiment.
* Multistart: ``starts=N`` runs the model's defaults and N - 1 Latin-hypercube points within the
  bounds (:func:`latin_hypercube`); every start is kept in ``result.starts``, the best is the
  result. A study runs one start per task (``initial=...``, ``starts=1``) so that the runner
  parallelises them.
* Peer baseline: :func:`estimate_least_squares` solves the same single-shooting problem with
  scipy.optimize.least_squares and finite-difference Jacobians, evaluating the same simulation.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import subprocess
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.optimize
import scipy.stats
from scipy.stats import qmc

from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    UnknownNameError,
    UnknownOptionError,
    WorkbenchError,
)
from workbench.model import Model

__all__ = [
    "Experiment",
    "ExperimentDataError",
    "IdentificationResult",
    "StartRecord",
    "METHODS",
    "CORRELATION_FLAG",
    "estimate",
    "estimate_least_squares",
    "expected_covariance",
    "compile_cache",
    "quantiser_bias",
    "simulate",
    "validate",
    "fit_metrics",
    "latin_hypercube",
    "load_npz",
    "load_csv",
    "save_npz",
]

METHODS = ("multiple_shooting", "single_shooting")
HESSIANS = ("gauss-newton", "exact")
#: the covariance of the estimates: True (Gauss-Newton), "robust" (sandwich) or False (none)
COVARIANCES = (True, False, "gauss-newton", "robust")
INTEGRATORS = ("rk4", "cvodes")
#: |correlation| above which a pair of estimates is flagged as poorly identifiable.
CORRELATION_FLAG = 0.95
#: relative tolerance of the uniform-sampling check.
UNIFORM_TOLERANCE = 1e-6
#: a start whose cost fell below this share of its starting cost is solved once more, scaled anew
POLISH_DROP = 1e-3
#: IPOPT options of that second solve, which starts at the first one's primal-dual solution; its
#: objective is 1 at the minimum, where a dual infeasibility of 1e-8 moves the cost by ~1e-16 relative
#: (a tighter tol only meets the rounding floor and ends "acceptable")
WARM_START = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-9, "ipopt.warm_start_bound_push": 1e-9,
              "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.tol": 1e-8}


class ExperimentDataError(WorkbenchError, ValueError):
    """Experiment data that cannot be used: bad time vector, missing columns or keys, bad file."""


# ---------------------------------------------------------------------------------------------
# experiments and loaders
# ---------------------------------------------------------------------------------------------


def _matrix(label: str, value: Any, rows: int | None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{label}: expected a numeric array, got {type(value).__name__}") from exc
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DimensionError(f"{label}: expected a 2-D array (samples x signals), got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise DimensionError(f"{label}: expected {rows} samples (one per time in t), got {arr.shape[0]}")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise NonFiniteError(f"{label}: {int(bad.sum())} non-finite entries (NaN/inf), first at sample {row}, "
                             f"column {col}")
    return arr


@dataclass(frozen=True, eq=False)
class Experiment:
    """One experiment: sample times, inputs, measured outputs, optional initial state.

    Parameters
    ----------
    t : (N,) array
        Strictly increasing sample times (s); the estimator needs them uniform.
    u : (N, nu) array
        Input samples, held constant until the next sample. A model without inputs takes (N, 0).
    y : (N, ny) array
        Measured outputs; columns in the order of ``outputs`` (default: the model's outputs).
    x0 : (nx,) array, optional
        Initial state; None lets the estimator identify it.
    name : str
        Label in reports.
    outputs : sequence of str, optional
        Names of the columns of ``y`` (checked against the model's output names by the estimator).
    """

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    x0: np.ndarray | None = None
    name: str = "experiment"
    outputs: tuple[str, ...] | None = None

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise DimensionError(f"t: expected a 1-D time vector of at least 2 samples, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise NonFiniteError(f"t ({self.name}): time vector holds NaN or inf")
        steps = np.diff(t)
        if np.any(steps <= 0):
            k = int(np.argmax(steps <= 0))
            raise ExperimentDataError(f"t ({self.name}): time must increase strictly; t[{k + 1}] = {t[k + 1]} "
                                      f"after t[{k}] = {t[k]}")
        u = _matrix(f"u ({self.name})", self.u, t.size) if np.size(self.u) else np.zeros((t.size, 0))
        y = _matrix(f"y ({self.name})", self.y, t.size)
        x0 = None if self.x0 is None else _matrix(f"x0 ({self.name})", self.x0, None).ravel()
        outputs = None if self.outputs is None else tuple(str(n) for n in self.outputs)
        if outputs is not None and len(outputs) != y.shape[1]:
            raise DimensionError(f"outputs ({self.name}): {len(outputs)} names for {y.shape[1]} columns of y")
        for key, val in (("t", t), ("u", u), ("y", y), ("x0", x0), ("outputs", outputs)):
            object.__setattr__(self, key, val)

    @property
    def samples(self) -> int:
        return self.t.size

    def sample_time(self) -> float:
        """dt of a uniform time vector; ExperimentDataError if the sampling is not uniform."""
        steps = np.diff(self.t)
        dt = float(np.mean(steps))
        worst = float(np.max(np.abs(steps - dt)))
        if worst > UNIFORM_TOLERANCE * dt:
            raise ExperimentDataError(f"t ({self.name}): the estimator needs uniform sampling; steps vary by "
                                      f"{worst:.3g} s about dt = {dt:.6g} s")
        return dt

    def __repr__(self) -> str:
        return f"Experiment({self.name!r}, N={self.samples}, nu={self.u.shape[1]}, ny={self.y.shape[1]})"


def save_npz(experiment: Experiment, path: str | Path) -> None:
    """Write an experiment as NPZ (keys t, u, y, name, optional x0 and outputs)."""
    data = {"t": experiment.t, "u": experiment.u, "y": experiment.y, "name": np.array(experiment.name)}
    if experiment.x0 is not None:
        data["x0"] = experiment.x0
    if experiment.outputs is not None:
        data["outputs"] = np.array(experiment.outputs)
    np.savez(path, **data)


def load_npz(path: str | Path, name: str | None = None) -> Experiment:
    """An experiment from an NPZ file with keys t, u, y (required), x0, name, outputs (optional)."""
    path = Path(path)
    if not path.is_file():
        raise ExperimentDataError(f"path: no such file {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as data:
            content = {key: data[key] for key in data.files}
    except (OSError, ValueError) as exc:
        raise ExperimentDataError(f"path: {str(path)!r} is not a readable NPZ file ({exc})") from exc
    missing = [key for key in ("t", "u", "y") if key not in content]
    if missing:
        raise ExperimentDataError(f"{path.name}: missing key(s) {missing}; found {sorted(content)}")
    label = name or (str(content["name"]) if "name" in content else path.stem)
    outputs = [str(n) for n in content["outputs"]] if "outputs" in content else None
    return Experiment(content["t"], content["u"], content["y"], x0=content.get("x0"), name=label, outputs=outputs)


def load_csv(path: str | Path, *, inputs: Sequence[str], outputs: Sequence[str], time: str = "t",
             name: str | None = None, x0=None) -> Experiment:
    """An experiment from a CSV file with a header row: column ``time``, the ``inputs`` and ``outputs``."""
    path = Path(path)
    if not path.is_file():
        raise ExperimentDataError(f"path: no such file {str(path)!r}")
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration as exc:
            raise ExperimentDataError(f"{path.name}: empty file") from exc
        rows = [row for row in reader if row]
    wanted = [time, *inputs, *outputs]
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ExperimentDataError(f"{path.name}: missing column(s) {missing}; header {header}")
    index = [header.index(c) for c in wanted]
    try:
        table = np.array([[float(row[i]) for i in index] for row in rows])
    except (ValueError, IndexError) as exc:
        raise ExperimentDataError(f"{path.name}: a row is short or not numeric ({exc})") from exc
    if table.shape[0] < 2:
        raise ExperimentDataError(f"{path.name}: expected at least 2 data rows, got {table.shape[0]}")
    nu = len(inputs)
    return Experiment(table[:, 0], table[:, 1:1 + nu], table[:, 1 + nu:], x0=x0, name=name or path.stem,
                      outputs=list(outputs))


# ---------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------


def fit_metrics(y: np.ndarray, y_sim: np.ndarray, output_names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per output: MSE and fit % = 100 (1 - ||y - y_sim|| / ||y - mean(y)||)."""
    metrics = {}
    for i, name in enumerate(output_names):
        error = y[:, i] - y_sim[:, i]
        spread = np.linalg.norm(y[:, i] - y[:, i].mean())
        fit = 100.0 * (1.0 - np.linalg.norm(error) / spread) if spread > 0 else float("nan")
        metrics[name] = {"mse": float(np.mean(error**2)), "fit": float(fit)}
    return metrics


# ---------------------------------------------------------------------------------------------
# the estimation problem
# ---------------------------------------------------------------------------------------------


def _check_names(label: str, names: Sequence[str], known: Sequence[str]) -> list[str]:
    names = [str(n) for n in names]
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise UnknownNameError(f"{label}: unknown name(s) {unknown}; known: {list(known)}")
    if len(set(names)) != len(names):
        raise InvalidValueError(f"{label}: names must be unique, got {names}")
    return names


def _bounds(params: list[str], bounds: Mapping | None) -> tuple[np.ndarray, np.ndarray]:
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(params))
    if unknown:
        raise UnknownNameError(f"bounds: name(s) {unknown} are not among the free params {params}")
    lower, upper = np.full(len(params), -np.inf), np.full(len(params), np.inf)
    for i, name in enumerate(params):
        if name in bounds:
            try:
                lo, hi = (float(v) for v in bounds[name])
            except (TypeError, ValueError) as exc:
                raise ArgumentTypeError(f"bounds[{name!r}]: expected a pair (lower, upper), "
                                        f"got {bounds[name]!r}") from exc
            if math.isnan(lo) or math.isnan(hi) or lo >= hi:
                raise BoundsError(f"bounds[{name!r}]: expected lower < upper, got ({lo}, {hi})")
            lower[i], upper[i] = lo, hi
    return lower, upper


def _scales(start: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Nominal magnitudes: |start|, else the larger finite bound, else 1."""
    scales = np.abs(start).astype(float)
    for i in np.flatnonzero(scales == 0):
        finite = [abs(b) for b in (lower[i], upper[i]) if np.isfinite(b) and b != 0]
        scales[i] = max(finite) if finite else 1.0
    return scales


def latin_hypercube(bounds: Mapping[str, tuple[float, float]], count: int, seed: int = 0,
                    log: Sequence[str] = ()) -> list[dict[str, float]]:
    """``count`` Latin-hypercube starting points within finite ``bounds`` (names in ``log`` are
    sampled uniformly in log scale, for positive bounds spanning decades)."""
    names = list(bounds)
    if count < 1:
        return []
    lower = np.array([float(bounds[n][0]) for n in names])
    upper = np.array([float(bounds[n][1]) for n in names])
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))) or np.any(lower >= upper):
        raise BoundsError(f"bounds: Latin-hypercube starts need finite lower < upper for every name, got {bounds}")
    logged = np.array([n in log for n in names])
    if np.any(logged & (lower <= 0)):
        raise BoundsError("log: log-scale sampling needs positive lower bounds")
    lo = np.where(logged, np.log(np.where(logged, lower, 1.0)), lower)
    hi = np.where(logged, np.log(np.where(logged, upper, 1.0)), upper)
    sample = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(seed)).random(count)
    points = lo + sample * (hi - lo)
    points = np.where(logged, np.exp(points), points)
    return [{n: float(v) for n, v in zip(names, row)} for row in points]


@dataclass
class StartRecord:
    """One start of a multistart estimation."""

    start: dict[str, float]
    estimates: dict[str, float]
    cost: float
    status: str
    iterations: int
    seconds: float
    solver_status: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class IdentificationResult:
    """The best start's estimates with their uncertainty and fit (see the module docstring)."""

    estimates: dict[str, float]
    stderr: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    correlation: np.ndarray
    poorly_identifiable: list[tuple[str, str, float]]
    cost: float
    status: str
    iterations: int
    seconds: float
    method: str
    x0: dict[str, np.ndarray]
    metrics: list[dict]
    starts: list[StartRecord]
    dof: int
    solver_status: str = ""

    @property
    def parameters(self) -> list[str]:
        return list(self.estimates)

    def to_dict(self) -> dict:
        """A JSON-serialisable record (for study stores)."""
        return {"estimates": self.estimates, "stderr": self.stderr,
                "intervals": {k: list(v) for k, v in self.intervals.items()},
                "correlation": np.asarray(self.correlation).tolist(),
                "poorly_identifiable": [list(p) for p in self.poorly_identifiable], "cost": self.cost,
                "status": self.status, "iterations": self.iterations, "seconds": self.seconds,
                "method": self.method, "x0": {k: v.tolist() for k, v in self.x0.items()},
                "metrics": self.metrics, "starts": [s.to_dict() for s in self.starts], "dof": self.dof,
                "solver_status": self.solver_status}


_IPOPT_STATUS = {"Solve_Succeeded": "solved", "Solved_To_Acceptable_Level": "acceptable",
                 "Maximum_Iterations_Exceeded": "max_iter", "Maximum_CpuTime_Exceeded": "max_iter",
                 "Maximum_WallTime_Exceeded": "max_iter", "Infeasible_Problem_Detected": "infeasible"}


#: relative size of the last Fourier term kept in the expected reading of a quantiser
QUANTISATION_TOLERANCE = 1e-12
#: smallest noise before a quantiser, in steps, for which its expected reading is smooth enough
MIN_DITHER = 0.02


def quantiser_bias(x, step: float, noise: float):
    """E[Q(x + n)] - x for the rounding quantiser Q(v) = step round(v / step) and Gaussian noise n of
    standard deviation ``noise`` (CasADi or NumPy x): the Fourier series of the rounding error
    (a sawtooth), each harmonic damped by the noise's characteristic function,
    sum_k (step / (pi k)) (-1)^k exp(-2 pi^2 k^2 noise^2 / step^2) sin(2 pi k x / step).
    It is periodic in x with the step and smooth; without noise it would be the staircase itself."""
    ratio = noise / step
    terms = int(np.ceil(np.sqrt(np.log(1 / QUANTISATION_TOLERANCE) / 2) / (np.pi * ratio)))
    sin = ca.sin if isinstance(x, (ca.SX, ca.MX, ca.DM)) else np.sin
    return sum(step / (np.pi * k) * (-1) ** k * np.exp(-2 * (np.pi * k * ratio) ** 2) * sin(2 * np.pi * k * x / step)
               for k in range(1, terms + 1))


def _expected_readings(model: Model, quantisation: Mapping[str, tuple[float, float]] | None) -> ca.Function:
    """The model's output Function h, with each output of ``quantisation`` (name -> (step, noise))
    replaced by the expectation of its quantised, noisy reading h + quantiser_bias(h)."""
    h = model.function("h")
    if not quantisation:
        return h
    unknown = sorted(set(quantisation) - set(model.output_names))
    if unknown:
        raise UnknownNameError(f"quantisation: unknown output(s) {unknown}; outputs: {model.output_names}")
    x, p = ca.SX.sym("x", model.nx), ca.SX.sym("p", model.np)
    y = h(x, p)
    readings = []
    for i, name in enumerate(model.output_names):
        if name not in quantisation:
            readings.append(y[i])
            continue
        try:
            step, noise = (float(v) for v in quantisation[name])
        except (TypeError, ValueError) as exc:
            raise ArgumentTypeError(f"quantisation[{name!r}]: expected (step, noise), got "
                                    f"{quantisation[name]!r}") from exc
        if not (np.isfinite(step) and step > 0 and np.isfinite(noise) and noise >= MIN_DITHER * step):
            raise InvalidValueError(f"quantisation[{name!r}]: expected a positive step and a noise of at least "
                                    f"{MIN_DITHER} steps (the expected reading of a noise-free quantiser is a "
                                    f"staircase), got ({step}, {noise})")
        readings.append(y[i] + quantiser_bias(y[i], step, noise))
    return ca.Function("h", [x, p], [ca.vertcat(*readings)], ["x", "p"], ["y"])


class _Problem:
    """The symbolic pieces shared by both formulations, the baseline and the covariance."""

    def __init__(self, model: Model, experiments: Sequence[Experiment], params: Sequence[str], *,
                 fixed: Mapping[str, float] | None, bounds: Mapping | None, free_x0, weights, decimate: int,
                 integrator: str, substeps: int, jit: bool = False,
                 quantisation: Mapping[str, tuple[float, float]] | None = None):
        if not isinstance(model, Model):
            raise ArgumentTypeError(f"model: expected a workbench.model.Model, got {type(model).__name__}")
        experiments = list(experiments) if not isinstance(experiments, Experiment) else [experiments]
        if not experiments or not all(isinstance(e, Experiment) for e in experiments):
            raise ArgumentTypeError("experiments: expected a non-empty sequence of Experiment")
        self.model = model
        self.experiments = experiments
        self.params = _check_names("params", params, model.parameter_names)
        if not self.params:
            raise InvalidValueError("params: name at least one free parameter")
        fixed = dict(fixed or {})
        clash = sorted(set(fixed) & set(self.params))
        if clash:
            raise InvalidValueError(f"fixed: {clash} are also free params")
        self.base = model.parameter_vector(fixed)
        self.index = [model.parameter_names.index(n) for n in self.params]
        self.lower, self.upper = _bounds(self.params, bounds)
        if integrator not in INTEGRATORS:
            raise InvalidValueError(f"integrator: expected one of {INTEGRATORS}, got {integrator!r}")
        if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) or decimate < 1:
            raise InvalidValueError(f"decimate: expected a positive integer, got {decimate!r}")
        self.decimate = int(decimate)
        self.weights = self._weights(weights)
        self._check_experiments()
        self.free_x0 = [self._free_states(e, free_x0) for e in experiments]
        dts = {round(e.sample_time(), 12) for e in experiments}
        self.integrator, self.substeps = integrator, int(substeps)
        self.jit = bool(jit)
        if self.jit and integrator != "rk4":
            raise InvalidValueError("jit: only the SX-based RK4 step can be compiled (not CVODES)")
        self.sx_steps, self.steps = {}, {}
        for dt in dts:
            options = {"dt": dt, "substeps": substeps} if integrator == "rk4" else {"dt": dt}
            self.sx_steps[dt] = model.function(integrator, **options)
            self.steps[dt] = _jitted(self.sx_steps[dt]) if jit else self.sx_steps[dt]
        self.h = _expected_readings(model, quantisation)

    def _weights(self, weights) -> np.ndarray:
        names = self.model.output_names
        if weights is None:
            return np.ones(len(names))
        unknown = sorted(set(weights) - set(names))
        if unknown:
            raise UnknownNameError(f"weights: unknown output(s) {unknown}; outputs: {names}")
        values = np.array([float(weights.get(n, 1.0)) for n in names])
        if np.any(~np.isfinite(values)) or np.any(values < 0):
            raise InvalidValueError(f"weights: expected finite non-negative weights, got {dict(weights)}")
        return values

    def _check_experiments(self) -> None:
        m = self.model
        for e in self.experiments:
            if e.u.shape[1] != m.nu:
                raise DimensionError(f"u ({e.name}): expected {m.nu} input columns {m.input_names}, got {e.u.shape[1]}")
            if e.outputs is not None and list(e.outputs) != m.output_names:
                unknown = sorted(set(e.outputs) - set(m.output_names))
                detail = f"unknown output name(s) {unknown}" if unknown else f"order {list(e.outputs)}"
                raise UnknownNameError(f"outputs ({e.name}): {detail}; the model's outputs are {m.output_names}")
            if e.y.shape[1] != m.ny:
                raise DimensionError(f"y ({e.name}): expected {m.ny} output columns {m.output_names}, "
                                     f"got {e.y.shape[1]}")
            if e.x0 is not None and e.x0.size != m.nx:
                raise DimensionError(f"x0 ({e.name}): expected {m.nx} states {m.state_names}, got {e.x0.size}")

    def _free_states(self, experiment: Experiment, free_x0) -> np.ndarray:
        names = self.model.state_names
        if experiment.x0 is None or free_x0 is True:
            return np.arange(self.model.nx)
        if free_x0 is False or free_x0 is None:
            return np.arange(0)
        return np.array([names.index(n) for n in _check_names("free_x0", free_x0, names)], dtype=int)

    # --- symbolic building blocks -----------------------------------------------------------
    def full_parameters(self, theta):
        """p with the free entries replaced by theta (SX/MX or numbers)."""
        selection = np.zeros((self.model.np, len(self.params)))
        selection[self.index, range(len(self.params))] = 1.0
        mask = np.ones(self.model.np)
        mask[self.index] = 0.0
        return ca.DM(self.base * mask) + ca.mtimes(ca.DM(selection), theta)

    def step(self, experiment: Experiment) -> ca.Function:
        return self.steps[round(experiment.sample_time(), 12)]

    def cost_samples(self, experiment: Experiment) -> np.ndarray:
        return np.arange(0, experiment.samples, self.decimate)

    def initial_state(self, k: int, x0_free):
        """x0 of experiment k: the given values with the free entries replaced."""
        e = self.experiments[k]
        base = np.zeros(self.model.nx) if e.x0 is None else e.x0.copy()
        free = self.free_x0[k]
        if free.size == 0:
            return ca.DM(base)
        selection = np.zeros((self.model.nx, free.size))
        selection[free, range(free.size)] = 1.0
        base[free] = 0.0
        return ca.DM(base) + ca.mtimes(ca.DM(selection), x0_free)

    def trajectory(self, k: int, x0, p) -> ca.MX:
        """States (nx x N) of experiment k simulated from x0 (single shooting)."""
        e = self.experiments[k]
        sim = self.step(e).mapaccum(f"sim_{k}", e.samples - 1)
        return ca.horzcat(x0, sim(x0, ca.DM(e.u[:-1].T), p))

    def residuals(self, k: int, X, p) -> ca.MX:
        """Weighted output errors of experiment k at its cost samples, flattened."""
        e = self.experiments[k]
        idx = self.cost_samples(e)
        Y = self.h.map(idx.size)(X[:, idx.tolist()], p)
        E = (Y - ca.DM(e.y[idx].T)) * ca.DM(np.sqrt(self.weights))
        return ca.vec(E)

    @property
    def residual_count(self) -> int:
        return sum(self.cost_samples(e).size * self.model.ny for e in self.experiments)

    def single_shooting_function(self) -> ca.Function:
        """(theta, x0_free stacked) -> residuals of all experiments (physical units)."""
        theta = ca.MX.sym("theta", len(self.params))
        x0s = [ca.MX.sym(f"x0_{k}", free.size) for k, free in enumerate(self.free_x0)]
        p = self.full_parameters(theta)
        r = [self.residuals(k, self.trajectory(k, self.initial_state(k, x0s[k]), p), p)
             for k in range(len(self.experiments))]
        return ca.Function("residuals", [theta, ca.vertcat(*x0s)], [ca.vertcat(*r)])

    def simulation_function(self, k: int) -> ca.Function:
        """(theta, x0) -> states (nx x N) of experiment k."""
        theta = ca.MX.sym("theta", len(self.params))
        x0 = ca.MX.sym("x0", self.model.nx)
        return ca.Function(f"simulate_{k}", [theta, x0], [self.trajectory(k, x0, self.full_parameters(theta))])

    def guess_states(self, k: int, theta: np.ndarray, x0_free: np.ndarray,
                     state_guess: Callable | None) -> np.ndarray:
        """(N, nx) state guess of experiment k for multiple-shooting nodes."""
        e = self.experiments[k]
        if state_guess is not None:
            X = np.asarray(state_guess(e), dtype=float)
            if X.shape != (e.samples, self.model.nx):
                raise DimensionError(f"state_guess ({e.name}): expected shape {(e.samples, self.model.nx)}, "
                                     f"got {X.shape}")
            return X
        x0 = np.array(self.initial_state(k, x0_free)).ravel()
        X = np.array(self.simulation_function(k)(theta, x0)).T
        if not np.all(np.isfinite(X)):
            X = np.tile(x0, (e.samples, 1))
        for i, name in enumerate(self.model.output_names):
            if name in self.model.state_names:
                X[:, self.model.state_names.index(name)] = e.y[:, i]
        return X

    def x0_guess(self, k: int, state_guess: Callable | None) -> np.ndarray:
        """Starting values of the free initial states of experiment k."""
        e = self.experiments[k]
        free = self.free_x0[k]
        if state_guess is not None:
            return self.guess_states(k, None, None, state_guess)[0, free]
        x0 = np.zeros(self.model.nx) if e.x0 is None else e.x0.copy()
        for i, name in enumerate(self.model.output_names):
            if name in self.model.state_names and e.x0 is None:
                x0[self.model.state_names.index(name)] = e.y[0, i]
        return x0[free]


#: flags of the C compiler for the compiled Functions
COMPILER_FLAGS = ("-O2", "-fPIC", "-shared")
#: compiled Functions of this process, keyed by the hash of what they compute
_COMPILED: dict[str, ca.Function] = {}


def compile_cache() -> Path:
    """Directory of the compiled Functions (``$WORKBENCH_CACHE/identify``, default the system's
    temporary directory): a compiled Function is reused by every later process on the machine."""
    root = os.environ.get("WORKBENCH_CACHE") or os.path.join(tempfile.gettempdir(), f"workbench-{os.getuid()}")
    return Path(root) / "identify"


_JIT_OPTIONS = {"jit": True, "compiler": "shell", "jit_temp_suffix": True,
                "jit_options": {"flags": ["-O2"], "verbose": False}}


def _jitted(fun: ca.Function) -> ca.Function:
    """``fun`` compiled by CasADi's just-in-time compiler, once per process (keyed like
    :func:`_compiled`); unlike a loaded library it keeps its derivatives (CasADi differentiates
    the expressions and compiles the derivatives when asked), which IPOPT's set-up asks of the
    objective. For the small one-step and per-sample Functions."""
    key = "jit " + hashlib.sha256(fun.serialize().encode()).hexdigest()
    if key not in _COMPILED:
        args = fun.sx_in()
        # CasADi's jit writes its sources to the compiler's directory, by default the current one, also
        # for the derivatives it compiles later (when IPOPT asks): keep the user's folder clean
        scratch = compile_cache() / "jit"
        scratch.mkdir(parents=True, exist_ok=True)
        options = {**_JIT_OPTIONS, "jit_options": {**_JIT_OPTIONS["jit_options"], "directory": str(scratch) + os.sep}}
        _COMPILED[key] = ca.Function(f"{fun.name()}_jit", args, fun.call(args), fun.name_in(), fun.name_out(), options)
    return _COMPILED[key]


def _compiled(fun: ca.Function) -> ca.Function:
    """``fun`` as C code generated by CasADi, compiled by the system compiler and loaded back.

    The shared library is named by the hash of the Function's serialisation (and the CasADi
    version and flags), so that every estimation, start and study task that needs the same
    expressions, in this process or a later one (pool workers), loads it instead of compiling it
    again. Compiled Functions have no derivatives; the estimator never asks them for any."""
    digest = hashlib.sha256(f"{ca.__version__} {COMPILER_FLAGS}".encode() + fun.serialize().encode()).hexdigest()[:20]
    if digest not in _COMPILED:
        name = f"{fun.name()}_{digest}"
        directory = compile_cache()
        library = directory / f"{name}.so"
        if not library.is_file():
            directory.mkdir(parents=True, exist_ok=True)
            renamed = ca.Function(name, fun.sx_in() if fun.is_a("SXFunction") else fun.mx_in(),
                                  fun.call(fun.sx_in() if fun.is_a("SXFunction") else fun.mx_in()),
                                  fun.name_in(), fun.name_out())
            with tempfile.TemporaryDirectory(dir=directory) as work:
                generator = ca.CodeGenerator(f"{name}.c")
                generator.add(renamed)
                generator.generate(work + os.sep)
                target = Path(work) / f"{name}.so"
                try:
                    subprocess.run([os.environ.get("CC", "cc"), *COMPILER_FLAGS, str(Path(work) / f"{name}.c"), "-o",
                                    str(target), "-lm"], check=True, capture_output=True, text=True)
                except (OSError, subprocess.CalledProcessError) as exc:
                    detail = getattr(exc, "stderr", "") or str(exc)
                    raise WorkbenchError(f"jit: compiling {name} failed: {detail[-400:]}") from exc
                os.replace(target, library)  # atomic: a concurrent worker sees the whole library or none
        _COMPILED[digest] = ca.external(name, str(library))
    return _COMPILED[digest]


class _Segments:
    """Simulated segments of one problem and their least-squares pieces, as CasADi Functions.

    A segment starts from a state s, simulates L steps with inputs U (nu x L) and parameters p,
    and compares the outputs at its L + 1 samples with Y (ny x (L + 1)) under the sample mask M
    (1 x (L + 1), the decimation and the samples owned by the segment). ``plain(L)`` returns
    (end state, sum of squares); ``normal(L)`` also returns the forward sensitivities of the end
    state with respect to q = (free parameters, s) and the Gauss-Newton pieces J'e and J'J of the
    segment's residuals e (J = de/dq), from the sensitivity recursion S+ = F_x S + F_p of the
    one-step map F, evaluated in one pass with the states (the structure the single- and
    multiple-shooting NLPs share; no derivative of the simulation is formed by AD at run time).
    """

    def __init__(self, problem: _Problem, dt: float, compile: bool):
        model = problem.model
        step = problem.sx_steps[dt]
        self.nx, self.nu, self.ny, self.np = model.nx, model.nu, model.ny, model.np
        self.n = len(problem.params)
        self.nq = self.n + self.nx
        # sensitivities with respect to every parameter of the model: the compiled Functions are
        # then the same for every choice of free parameters (one compilation per model and
        # sampling time); the free columns are selected per segment
        self.selection = list(problem.index) + [self.np + i for i in range(self.nx)]
        nq = self.np + self.nx
        self.compile = compile and step.is_a("SXFunction")
        sym = ca.SX if step.is_a("SXFunction") else ca.MX
        x, u, p = sym.sym("x", self.nx), sym.sym("u", self.nu), sym.sym("p", self.np)
        S = sym.sym("S", self.nx, nq)
        x_next = step(x, u, p)
        if problem.integrator == "rk4":
            S_next = self._rk4_sensitivities(problem, dt, x, S, u, p)
        else:
            F_p = ca.jacobian(x_next, p)
            S_next = ca.mtimes(ca.jacobian(x_next, x), S) + ca.horzcat(F_p, sym(self.nx, self.nx))
        self.step = ca.Function("step", [x, u, p], [x_next])
        self.sensitivity_step = ca.Function("sensitivity_step", [x, S, u, p], [x_next, S_next])
        y, mask = sym.sym("y", self.ny), sym.sym("mask")
        out = problem.h(x, p)
        root = ca.diag(ca.DM(np.sqrt(problem.weights)))
        e = ca.mtimes(root, out - y)
        J = ca.mtimes(root, ca.mtimes(ca.jacobian(out, x), S)
                      + ca.horzcat(ca.jacobian(out, p), sym(self.ny, self.nx)))
        self.sample = ca.Function("sample_cost", [x, p, y, mask], [mask * ca.sumsqr(e)])
        # the upper triangle of J'J only (symmetric; IPOPT takes the upper triangle too)
        self.normal_sample = ca.Function("sample_normal", [x, S, p, y, mask],
                                         [mask * ca.sumsqr(e), mask * ca.mtimes(J.T, e),
                                          mask * ca.triu(ca.mtimes(J.T, J))])
        if self.compile:
            # the plain step and sample keep their derivatives (IPOPT's set-up differentiates the
            # objective once); the large sensitivity Functions are loaded from the library cache
            self.step = problem.steps[dt] if problem.jit else _jitted(step)
            self.sample = _jitted(self.sample)
            self.sensitivity_step, self.normal_sample = (_compiled(f) for f in (self.sensitivity_step,
                                                                                 self.normal_sample))
        self.start_sensitivity = ca.DM(np.hstack([np.zeros((self.nx, self.np)), np.eye(self.nx)]))
        self._built: dict[tuple[int, bool], ca.Function] = {}

    def _rk4_sensitivities(self, problem: _Problem, dt: float, x, S, u, p):
        """S+ = dx+/dq of the classical RK4 step (the model's "rk4" Function), differentiated
        stage by stage: dk_i = f_x(x_i) dx_i/dq + f_p(x_i) (the exact derivative of the same discrete
        map, with the sparsity of f_x, f_p; two thirds of the operations of the step's full Jacobian
        times S for the hover)."""
        model = problem.model
        derivative = ca.Function("rhs_derivative", [model.x, model.u, model.p],
                                 [model.rhs, ca.jacobian(model.rhs, model.x), ca.jacobian(model.rhs, model.p)])
        h = dt / problem.substeps
        zero = ca.SX(self.nx, self.nx)

        def stage(xi, Di):
            k, f_x, f_p = derivative(xi, u, p)
            return k, ca.mtimes(f_x, Di) + ca.horzcat(f_p, zero)

        xk, Sk = x, S
        for _ in range(problem.substeps):
            k1, d1 = stage(xk, Sk)
            k2, d2 = stage(xk + h / 2 * k1, Sk + h / 2 * d1)
            k3, d3 = stage(xk + h / 2 * k2, Sk + h / 2 * d2)
            k4, d4 = stage(xk + h * k3, Sk + h * d3)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            Sk = Sk + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)
        return Sk

    def _symbols(self, L: int):
        return (ca.MX.sym("s", self.nx), ca.MX.sym("U", self.nu, L), ca.MX.sym("p", self.np),
                ca.MX.sym("Y", self.ny, L + 1), ca.MX.sym("M", 1, L + 1))

    def plain(self, L: int) -> ca.Function:
        if (L, False) not in self._built:
            s, U, p, Y, M = self._symbols(L)
            X = self.step.mapaccum("simulate", L)(s, U, p)
            cost = self.sample.map(L + 1, [False, True, False, False], [True])(ca.horzcat(s, X), p, Y, M)
            self._finish(L, False, [s, U, p, Y, M], [X[:, -1], cost], ["end", "cost"])
        return self._built[L, False]

    def normal(self, L: int) -> ca.Function:
        if (L, True) not in self._built:
            s, U, p, Y, M = self._symbols(L)
            S0 = self.start_sensitivity
            X, S = self.sensitivity_step.mapaccum("simulate_sensitivities", L, 2)(s, S0, U, p)
            cost, Jte, JtJ = self.normal_sample.map(L + 1, [False, False, True, False, False], [True] * 3)(
                ca.horzcat(s, X), ca.horzcat(S0, S), p, Y, M)
            sel = self.selection
            JtJ = JtJ + ca.triu(JtJ, False).T  # the symmetric matrix from its upper triangle
            self._finish(L, True, [s, U, p, Y, M], [X[:, -1], S[:, -S0.size2():][:, sel], cost, Jte[sel],
                                                    JtJ[sel, sel]],
                         ["end", "end_sensitivity", "cost", "Jte", "JtJ"])
        return self._built[L, True]

    def _finish(self, L: int, normal: bool, inputs, outputs, names) -> None:
        fun = ca.Function(f"segment_{'normal' if normal else 'plain'}_{L}", inputs, outputs,
                          ["s", "U", "p", "Y", "M"], names)
        self._built[L, normal] = fun


class _Cached(ca.Callback):
    """``fun`` evaluated once per point: IPOPT asks for the gradient, the constraint Jacobian and
    the Hessian at the same iterate, and all of them come from one sensitivity pass."""

    def __init__(self, fun: ca.Function):
        ca.Callback.__init__(self)
        self.fun, self.point, self.values = fun, None, None
        self.construct(f"cached_{fun.name()}", {})

    def get_n_in(self):
        return self.fun.n_in()

    def get_n_out(self):
        return self.fun.n_out()

    def get_sparsity_in(self, i):
        return self.fun.sparsity_in(i)

    def get_sparsity_out(self, i):
        return self.fun.sparsity_out(i)

    def eval(self, arg):
        point = b"".join(np.array(a).tobytes() for a in arg)
        if point != self.point:
            self.values, self.point = self.fun.call(arg), point
        return self.values


def _segments(samples: int, interval: int) -> list[tuple[int, int]]:
    """(first sample, steps) of the shooting segments covering samples - 1 steps."""
    steps = samples - 1
    return [(start, min(interval, steps - start)) for start in range(0, steps, interval)]


@dataclass
class _Segment:
    experiment: int
    first: int
    steps: int
    start: Any  # MX expression of the start state in w
    T: np.ndarray  # d q / d w, q = (free parameters, start state) in physical units
    owned: np.ndarray  # mask of the samples whose errors this segment counts
    next_start: int | None = None  # index of the next segment of the same experiment


class _NLP:
    """The NLP of one estimation (variables scaled), built once and solved from several starts.

    Variables w: the scaled free parameters, per experiment its free initial states and (multiple
    shooting) the states at the shooting nodes. Single shooting is the case of one segment per
    experiment. With ``hessian="gauss-newton"`` IPOPT gets its gradient, constraint Jacobian and
    Hessian 2 J'J / n from the segments' sensitivities (:class:`_Segments`, compiled with
    ``compile``); ``hessian="exact"`` lets CasADi differentiate the plain segments (exact Hessian
    of the Lagrangian, not compiled)."""

    def __init__(self, problem: _Problem, method: str, interval: int, hessian: str, state_guess,
                 scales: np.ndarray, start_theta: np.ndarray, ipopt_options: Mapping, compile: bool = False,
                 unit: bool = False):
        self.problem, self.method, self.interval, self.state_guess = problem, method, interval, state_guess
        self.theta_scale = scales
        n = len(problem.params)
        nx = problem.model.nx
        self.x0_slices, self.node_slices, self.state_scales = [], [], []
        offset = n
        layout = []
        for k, e in enumerate(problem.experiments):
            free = problem.free_x0[k]
            x0_guess = problem.x0_guess(k, state_guess)
            X_guess = problem.guess_states(k, start_theta, x0_guess, state_guess) if method == METHODS[0] else None
            sx = (np.ones(nx) if unit else np.maximum(np.max(np.abs(X_guess), axis=0), 1e-2) if X_guess is not None
                  else np.maximum(np.abs(x0_guess), 1e-2) if free.size else np.ones(nx))
            self.state_scales.append(sx)
            x0_scale = sx[free]
            self.x0_slices.append((offset, offset + free.size, x0_scale))
            offset += free.size
            pieces = _segments(e.samples, interval if method == METHODS[0] else e.samples)
            self.node_slices.append((offset, offset + nx * (len(pieces) - 1)) if method == METHODS[0] else None)
            layout.append((k, pieces, offset, sx))
            offset += nx * (len(pieces) - 1)
        self.nw = offset
        w = ca.MX.sym("w", self.nw)
        self.segments = self._layout(w, layout, scales)
        theta = w[:n] * ca.DM(scales)
        p = problem.full_parameters(theta)
        # the plain segments are differentiated by CasADi for the exact Hessian, so not compiled then
        self.blocks = {dt: _Segments(problem, dt, compile and hessian == "gauss-newton") for dt in problem.steps}
        self.w, self.p = w, p
        if unit:  # the normal equations only (covariance)
            return
        cost, g, _ = self._assemble(w, p, normal=False)
        self.cost = ca.Function("sum_of_squares", [w], [cost])
        scale = ca.MX.sym("objective_scale")  # per solve, see _objective_scale
        nlp = {"x": w, "p": scale, "f": cost / scale, "g": g}
        self.ng = g.numel()
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                   "ipopt.max_iter": 200, "ipopt.mu_strategy": "adaptive"}
        if hessian == "gauss-newton":
            options.update(self._gauss_newton(w, p))
        options.update({(key if key.startswith(("ipopt.", "print_time")) else f"ipopt.{key}"): val
                        for key, val in ipopt_options.items()})
        self.solver = ca.nlpsol("identify", "ipopt", nlp, options)
        self._polish_spec, self._polisher = (nlp, {**options, **WARM_START}), None

    def _objective_scale(self, w0: np.ndarray) -> float:
        """The sum of squares at the start w0 (IPOPT minimises cost / this): the objective starts at
        1, so that IPOPT's absolute tolerances act relative to the misfit, whatever the units and the
        noise level (dividing by the number of residuals left it at the noise variance, 1e-8 rad^2
        for the hover, where IPOPT stopped short of the minimum). Each start has its own scale."""
        value = float(self.cost(w0))
        return value if np.isfinite(value) and value > 0 else float(self.problem.residual_count)

    def _layout(self, w, layout, scales) -> list[_Segment]:
        problem = self.problem
        n, nx = len(problem.params), problem.model.nx
        nq = n + nx
        segments = []
        for k, pieces, node_offset, sx in layout:
            e = problem.experiments[k]
            a, b, x0_scale = self.x0_slices[k]
            free = problem.free_x0[k]
            owned_all = np.zeros(e.samples)
            owned_all[problem.cost_samples(e)] = 1.0
            for j, (first, steps) in enumerate(pieces):
                T = np.zeros((nq, self.nw))
                T[range(n), range(n)] = scales
                if j == 0:
                    start = problem.initial_state(k, w[a:b] * ca.DM(x0_scale) if b > a else None)
                    T[n + free, range(a, b)] = x0_scale
                else:
                    lo = node_offset + nx * (j - 1)
                    start = w[lo:lo + nx] * ca.DM(sx)
                    T[n + np.arange(nx), range(lo, lo + nx)] = sx
                owned = owned_all[first:first + steps + 1].copy()
                if j < len(pieces) - 1:
                    owned[-1] = 0.0  # the next segment's start sample
                segments.append(_Segment(k, first, steps, start, T, owned,
                                         len(segments) + 1 if j < len(pieces) - 1 else None))
        return segments

    def _groups(self) -> dict[tuple[float, int], list[int]]:
        groups: dict[tuple[float, int], list[int]] = {}
        for i, seg in enumerate(self.segments):
            dt = round(self.problem.experiments[seg.experiment].sample_time(), 12)
            groups.setdefault((dt, seg.steps), []).append(i)
        return groups

    def _assemble(self, w, p, normal: bool):
        """Sum of squares, continuity constraints and (normal) the per-segment sensitivities."""
        problem = self.problem
        ends, parts, cost = [None] * len(self.segments), [None] * len(self.segments), 0
        for (dt, L), members in self._groups().items():
            blocks = self.blocks[dt]
            fun = (blocks.normal(L) if normal else blocks.plain(L)).map(len(members))
            data = [self.segments[i] for i in members]
            U = np.hstack([problem.experiments[s.experiment].u[s.first:s.first + L].T for s in data])
            Y = np.hstack([problem.experiments[s.experiment].y[s.first:s.first + L + 1].T for s in data])
            M = np.hstack([s.owned[None, :] for s in data])
            out = fun(ca.horzcat(*[s.start for s in data]), ca.DM(U), p, ca.DM(Y), ca.DM(M))
            cost = cost + ca.sum2(out[2 if normal else 1])
            for c, i in enumerate(members):
                ends[i] = out[0][:, c]
                if normal:
                    nq = blocks.nq
                    parts[i] = (out[1][:, c * nq:(c + 1) * nq], out[3][:, c], out[4][:, c * nq:(c + 1) * nq])
        g = [(ends[i] - self.segments[s.next_start].start) / ca.DM(self.state_scales[s.experiment])
             for i, s in enumerate(self.segments) if s.next_start is not None]
        return cost, (ca.vertcat(*g) if g else ca.MX(0, 1)), parts

    def _normal_equations(self, w, p):
        """(sum of squares, constraints, J'e, J'J, constraint Jacobian) in w, from the sensitivities."""
        cost, g, parts = self._assemble(w, p, normal=True)
        grad, hess, jac = 0, 0, []
        for seg, (S_end, Jte, JtJ) in zip(self.segments, parts):
            T = ca.DM(ca.sparsify(ca.DM(seg.T)))
            grad = grad + ca.mtimes(T.T, Jte)
            hess = hess + ca.mtimes(T.T, ca.mtimes(JtJ, T))
            if seg.next_start is not None:
                nxt = self.segments[seg.next_start].T[len(self.problem.params):]
                scale = ca.DM(1.0 / self.state_scales[seg.experiment])
                jac.append(ca.mtimes(ca.diag(scale), ca.mtimes(S_end, T) - ca.DM(ca.sparsify(ca.DM(nxt)))))
        jac = ca.vertcat(*jac) if jac else ca.MX(0, self.nw)
        return cost, g, grad, hess, jac

    def normal_matrix(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        """(sum of squares, J'J) at w."""
        cost, _, _, hess, _ = self._normal_equations(self.w, self.p)
        out = ca.Function("normal_matrix", [self.w], [cost, hess])(w)
        return float(out[0]), np.array(ca.densify(out[1]))

    def _gauss_newton(self, w, p) -> dict:
        """IPOPT's derivative Functions from the segments' sensitivities: grad f = 2 J'e / n,
        the Gauss-Newton Hessian 2 J'J / n (the continuity constraints' curvature left out) and
        the exact constraint Jacobian."""
        self.normal = _Cached(ca.Function("normal_equations", [w], list(self._normal_equations(w, p))))
        cost, g, grad, hess, jac = self.normal(w)
        scale = ca.MX.sym("objective_scale")
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
        c = 1.0 / scale
        return {"grad_f": ca.Function("grad_f", [w, scale], [c * cost, 2 * c * grad], ["x", "p"], ["f", "grad_f_x"]),
                "jac_g": ca.Function("jac_g", [w, scale], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
                "hess_lag": ca.Function("hess_gn", [w, scale, lam_f, lam_g], [ca.triu(2 * c * lam_f * hess)],
                                        ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])}

    def initial_guess(self, theta: np.ndarray) -> np.ndarray:
        problem = self.problem
        w0 = [theta / self.theta_scale]
        for k, e in enumerate(problem.experiments):
            _, _, x0_scale = self.x0_slices[k]
            free = problem.free_x0[k]
            x0_guess = problem.x0_guess(k, self.state_guess)
            w0.append(x0_guess / x0_scale if free.size else np.zeros(0))
            if self.node_slices[k] is not None:
                X = problem.guess_states(k, theta, x0_guess, self.state_guess)
                idx = [s for s, _ in _segments(e.samples, self.interval)][1:]
                w0.append((X[idx] / self.state_scales[k]).ravel())
        return np.concatenate(w0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lbw, ubw = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        n = len(self.problem.params)
        lbw[:n], ubw[:n] = self.problem.lower / self.theta_scale, self.problem.upper / self.theta_scale
        return lbw, ubw

    @property
    def polisher(self):
        """The solver of the polishing re-solve (built when first needed): it starts at a solution
        with its multipliers, so it has no barrier to rebuild."""
        if self._polisher is None:
            nlp, options = self._polish_spec
            self._polisher = ca.nlpsol("identify_polish", "ipopt", nlp, options)
        return self._polisher

    def solve(self, theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], float, dict, float]:
        """One start: IPOPT from the guess of ``theta``, then, when it converged and the cost fell
        by more than the factor 1 / POLISH_DROP, once more from the solution and its multipliers
        (warm start) with the objective scaled by the cost there: a far start's scale leaves IPOPT's
        tolerances coarse near the minimum. The second solve is kept if it converged at a cost no
        higher; the stats are the kept solve's, with the iterations of both."""
        lbw, ubw = self.bounds()
        w0 = np.clip(self.initial_guess(theta), lbw, ubw)
        tic = time.perf_counter()
        scale = self._objective_scale(w0)
        sol = self.solver(x0=w0, p=scale, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        stats = dict(self.solver.stats())
        w, cost = np.array(sol["x"]).ravel(), float(sol["f"]) * scale
        iterations = int(stats.get("iter_count", 0))
        if stats.get("success") and 0 < cost < POLISH_DROP * scale:
            ratio = scale / cost  # the multipliers scale with the objective
            again = self.polisher(x0=w, p=cost, lam_x0=sol["lam_x"] * ratio, lam_g0=sol["lam_g"] * ratio, lbx=lbw,
                                  ubx=ubw, lbg=0.0, ubg=0.0)
            polished = dict(self.polisher.stats())
            iterations += int(polished.get("iter_count", 0))
            if polished.get("success") and float(again["f"]) * cost <= cost:
                w, cost, stats = np.array(again["x"]).ravel(), float(again["f"]) * cost, polished
        stats["iter_count"] = iterations
        seconds = time.perf_counter() - tic
        n = len(self.problem.params)
        x0s = [w[a:b] * s for a, b, s in self.x0_slices]
        return w[:n] * self.theta_scale, x0s, cost, stats, seconds


# ---------------------------------------------------------------------------------------------
# covariance, metrics, result
# ---------------------------------------------------------------------------------------------


def _covariance(problem: _Problem, theta: np.ndarray, x0s: list[np.ndarray], compile: bool = False):
    """Gauss-Newton covariance of (theta, free x0) at the estimate; (cov of theta, cost, dof).

    J'J of the single-shooting residuals in physical units, from the segments' sensitivities."""
    n = len(problem.params)
    normal = _NLP(problem, METHODS[1], 1, "gauss-newton", None, np.ones(n), theta, {}, compile=compile, unit=True)
    x0 = np.concatenate(x0s) if x0s else np.zeros(0)
    cost, JtJ = normal.normal_matrix(np.concatenate([theta, x0]))
    dof = max(problem.residual_count - JtJ.shape[0], 1)
    if not (np.isfinite(cost) and np.all(np.isfinite(JtJ))):  # a start that diverged: no covariance
        return np.full((n, n), np.nan), cost, dof
    cov = cost / dof * np.linalg.pinv(JtJ)
    return cov[:n, :n], cost, dof


def _robust_covariance(problem: _Problem, theta: np.ndarray, x0s: list[np.ndarray]):
    """Heteroscedasticity-consistent (sandwich) covariance of (theta, free x0) at the estimate;
    (cov of theta, cost, dof).

    cov = n / (n - n_free) (J'J)^-1 (sum_i e_i^2 J_i' J_i) (J'J)^-1 over the single-shooting residuals
    e_i with Jacobian rows J_i (CasADi's forward derivatives of the simulation): right for independent
    errors whose variance differs between samples, such as the readings of a dithered encoder, whose
    variance depends on where the angle sits within a count."""
    n = len(problem.params)
    theta_sym = ca.MX.sym("theta", n)
    x0_sym = ca.MX.sym("x0", sum(x.size for x in x0s))
    r = problem.single_shooting_function()(theta_sym, x0_sym)
    w = ca.vertcat(theta_sym, x0_sym)
    jacobian = ca.Function("residual_jacobian", [theta_sym, x0_sym], [r, ca.jacobian(r, w)])
    e, J = (np.array(v) for v in jacobian(theta, np.concatenate(x0s) if x0s else np.zeros(0)))
    e = e.ravel()
    cost = float(e @ e)
    dof = max(e.size - J.shape[1], 1)
    with np.errstate(over="ignore", invalid="ignore"):
        JtJ, meat = J.T @ J, (J * e[:, None] ** 2).T @ J
    if not (np.isfinite(cost) and np.all(np.isfinite(JtJ)) and np.all(np.isfinite(meat))):
        return np.full((n, n), np.nan), cost, dof  # a start that diverged: no covariance
    bread = np.linalg.pinv(JtJ)
    cov = e.size / dof * bread @ meat @ bread
    return cov[:n, :n], cost, dof


def _uncertainty(names: list[str], theta: np.ndarray, cov: np.ndarray, dof: int):
    stderr = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    quantile = float(scipy.stats.t.ppf(0.975, dof))
    intervals = {n: (float(v - quantile * s), float(v + quantile * s)) for n, v, s in zip(names, theta, stderr)}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(stderr, stderr)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    flagged = [(names[i], names[j], float(corr[i, j])) for i in range(len(names)) for j in range(i + 1, len(names))
               if abs(corr[i, j]) > CORRELATION_FLAG]
    return {n: float(s) for n, s in zip(names, stderr)}, intervals, corr, flagged


def _metrics(problem: _Problem, theta: np.ndarray, x0s: list[np.ndarray]) -> list[dict]:
    rows = []
    for k, e in enumerate(problem.experiments):
        x0 = np.array(problem.initial_state(k, x0s[k])).ravel()
        X = np.array(problem.simulation_function(k)(theta, x0))
        p = np.array(problem.full_parameters(theta)).ravel()
        Y = np.array(problem.h.map(e.samples)(X, p)).T
        rows.append({"experiment": e.name, "outputs": fit_metrics(e.y, Y, problem.model.output_names)})
    return rows


def _result(problem: _Problem, theta, x0s, status, iterations, seconds, method, starts, solver_status,
            covariance: bool | str) -> IdentificationResult:
    names = problem.params
    if covariance == "robust":
        cov, cost, dof = _robust_covariance(problem, theta, x0s)
    elif covariance:
        cov, cost, dof = _covariance(problem, theta, x0s, problem.jit)
    else:  # the cost of the single-shooting simulation, as with the covariance
        r = np.array(problem.single_shooting_function()(theta, np.concatenate(x0s) if x0s else np.zeros(0)))
        cov, cost, dof = np.full((len(names),) * 2, np.nan), float(np.sum(r**2)), 0
    stderr, intervals, corr, flagged = _uncertainty(names, theta, cov, max(dof, 1))
    return IdentificationResult(
        estimates={n: float(v) for n, v in zip(names, theta)}, stderr=stderr, intervals=intervals,
        correlation=corr, poorly_identifiable=flagged, cost=cost, status=status, iterations=iterations,
        seconds=seconds, method=method, x0={e.name: np.array(problem.initial_state(k, x0s[k])).ravel()
                                            for k, e in enumerate(problem.experiments)},
        metrics=_metrics(problem, theta, x0s), starts=starts, dof=dof, solver_status=solver_status)


def _start_points(problem: _Problem, starts: int, initial, seed: int) -> list[np.ndarray]:
    defaults = problem.base[problem.index]
    if initial is not None:
        points = [initial] if isinstance(initial, Mapping) else list(initial)
        vectors = []
        for point in points:
            unknown = sorted(set(point) - set(problem.params))
            if unknown:
                raise UnknownNameError(f"initial: name(s) {unknown} are not among the free params {problem.params}")
            vectors.append(np.array([float(point.get(n, d)) for n, d in zip(problem.params, defaults)]))
        return vectors
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise InvalidValueError(f"starts: expected a positive integer, got {starts!r}")
    extra = latin_hypercube({n: (lo, hi) for n, lo, hi in zip(problem.params, problem.lower, problem.upper)},
                            starts - 1, seed) if starts > 1 else []
    return [defaults] + [np.array([p[n] for n in problem.params]) for p in extra]


def estimate(model: Model, experiments: Sequence[Experiment], params: Sequence[str],
             bounds: Mapping[str, tuple[float, float]] | None = None, method: str = "multiple_shooting",
             starts: int = 1, *, initial: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
             fixed: Mapping[str, float] | None = None, free_x0: bool | Sequence[str] = False,
             weights: Mapping[str, float] | None = None, decimate: int = 1, integrator: str = "rk4",
             substeps: int = 1, shooting_interval: int = 50, hessian: str = "gauss-newton",
             state_guess: Callable[[Experiment], np.ndarray] | None = None, seed: int = 0,
             covariance: bool | str = True, ipopt_options: Mapping[str, Any] | None = None, jit: bool = False,
             quantisation: Mapping[str, tuple[float, float]] | None = None, **unknown) -> IdentificationResult:
    """Estimate the free ``params`` of ``model`` from ``experiments`` (see the module docstring).

    Parameters
    ----------
    params : names of the free parameters; the others stay at their defaults or ``fixed``.
    bounds : name -> (lower, upper) of free parameters (physics); others unbounded.
    method : "multiple_shooting" or "single_shooting".
    starts : number of starting points (the defaults, then Latin-hypercube points; needs bounds).
    initial : one start (mapping) or several (sequence) instead of ``starts``; missing names take defaults.
    free_x0 : also estimate given initial states (True or state names); ``x0=None`` frees all.
    weights : output name -> weight of its squared errors (default 1).
    decimate : use every ``decimate``-th sample in the cost.
    integrator, substeps : the model's one-step Function ("rk4" with substeps, or "cvodes").
    shooting_interval : samples per multiple-shooting segment.
    hessian : "gauss-newton" or "exact".
    state_guess : experiment -> (N, nx) states for node and initial-state guesses.
    ipopt_options : IPOPT options (``tol``, ``max_iter``, ...), with or without the "ipopt." prefix.
    covariance : True or "gauss-newton" for s^2 (J'J)^-1, "robust" for the heteroscedasticity-consistent
        sandwich (J'J)^-1 J' diag(e^2) J (J'J)^-1 (errors of unequal variance, e.g. quantised readings),
        False for none (faster; NaN standard errors).
    jit : compile the RK4 step, its sensitivities and the per-sample least-squares pieces to C (about
        ten times faster per iteration; the first compilation of a model takes some seconds, later
        estimations and processes load the cached libraries, see :func:`compile_cache`).
    quantisation : output name -> (step, noise) of outputs read through a rounding quantiser (an
        encoder) after Gaussian noise of standard deviation ``noise``: the estimator compares the
        readings with their expectation (:func:`quantiser_bias`), not with the output itself.

    Returns
    -------
    IdentificationResult of the start with the lowest cost among those that converged (any start
    if none did); ``.starts`` lists them all.
    """
    if unknown:
        raise UnknownOptionError(f"estimate: unknown option(s) {sorted(unknown)}")
    if method not in METHODS:
        raise InvalidValueError(f"method: expected one of {METHODS}, got {method!r}")
    if hessian not in HESSIANS:
        raise InvalidValueError(f"hessian: expected one of {HESSIANS}, got {hessian!r}")
    if covariance not in COVARIANCES:
        raise InvalidValueError(f"covariance: expected one of {COVARIANCES}, got {covariance!r}")
    if isinstance(shooting_interval, bool) or not isinstance(shooting_interval, (int, np.integer)) \
            or shooting_interval < 1:
        raise InvalidValueError(f"shooting_interval: expected a positive integer, got {shooting_interval!r}")
    problem = _Problem(model, experiments, params, fixed=fixed, bounds=bounds, free_x0=free_x0, weights=weights,
                       decimate=decimate, integrator=integrator, substeps=substeps, jit=jit,
                       quantisation=quantisation)
    points = _start_points(problem, starts, initial, seed)
    for point in points:
        outside = [n for n, v, lo, hi in zip(problem.params, point, problem.lower, problem.upper) if not lo <= v <= hi]
        if outside:
            raise BoundsError(f"initial: starting value(s) of {outside} outside their bounds")
    scales = _scales(points[0], problem.lower, problem.upper)
    nlp = None
    records, solutions = [], []
    for point in points:
        if nlp is None:  # one NLP for all starts (the node guesses are part of each start's w0)
            nlp = _NLP(problem, method, int(shooting_interval), hessian, state_guess, scales, point,
                       dict(ipopt_options or {}), compile=problem.jit)
        theta, x0s, cost, stats, seconds = nlp.solve(point)
        solver_status = str(stats.get("return_status", ""))
        status = _IPOPT_STATUS.get(solver_status, "numerical_error")
        records.append(StartRecord({n: float(v) for n, v in zip(problem.params, point)},
                                   {n: float(v) for n, v in zip(problem.params, theta)}, cost, status,
                                   int(stats.get("iter_count", 0)), seconds, solver_status))
        solutions.append((theta, x0s))
    converged = [i for i, r in enumerate(records) if r.status in ("solved", "acceptable")]
    pool = converged or list(range(len(records)))
    best = min(pool, key=lambda i: records[i].cost if np.isfinite(records[i].cost) else np.inf)
    theta, x0s = solutions[best]
    record = records[best]
    return _result(problem, theta, x0s, record.status, record.iterations, sum(r.seconds for r in records),
                   method, records, record.solver_status, covariance)


def expected_covariance(model: Model, experiments: Sequence[Experiment], params: Sequence[str], sigma: float, *,
                        values: Mapping[str, float] | None = None, free_x0: bool | Sequence[str] = False,
                        weights: Mapping[str, float] | None = None, decimate: int = 1, integrator: str = "rk4",
                        substeps: int = 1, jit: bool = False,
                        quantisation: Mapping[str, tuple[float, float]] | None = None) -> np.ndarray:
    """The Gauss-Newton covariance sigma^2 (J'J)^-1 of the free ``params`` (in their order) that
    experiments like these would give with white measurement noise of standard deviation ``sigma``,
    J the Jacobian of the single-shooting outputs at the parameter ``values`` (default the model's)
    and the experiments' initial states (each needs ``x0``; ``free_x0`` counts estimated initial
    states in, marginalised out of the result). A practical identifiability test before any data:
    a parameter whose standard error is of the order of its value cannot be told from these
    experiments."""
    sigma = float(sigma)
    if not np.isfinite(sigma) or sigma <= 0:
        raise InvalidValueError(f"sigma: expected a positive noise level, got {sigma}")
    missing = [e.name for e in experiments if e.x0 is None]
    if missing:
        raise InvalidValueError(f"experiments: {missing} have no x0; the covariance is taken at given initial states")
    values = dict(values or {})
    free = [str(n) for n in params]
    problem = _Problem(model, experiments, free, fixed={k: v for k, v in values.items() if k not in free},
                       bounds=None, free_x0=free_x0, weights=weights, decimate=decimate, integrator=integrator,
                       substeps=substeps, jit=jit, quantisation=quantisation)
    theta = np.array([float(values.get(n, d)) for n, d in zip(problem.params, problem.base[problem.index])])
    x0s = [e.x0[problem.free_x0[k]] for k, e in enumerate(problem.experiments)]
    normal = _NLP(problem, METHODS[1], 1, "gauss-newton", None, np.ones(theta.size), theta, {}, compile=jit,
                  unit=True)
    _, JtJ = normal.normal_matrix(np.concatenate([theta, *x0s]))
    cov = sigma**2 * np.linalg.pinv(JtJ, hermitian=True)
    # directions without information (J'J singular to rounding, judged on the Jacobi-scaled matrix
    # so that units do not matter) have no finite variance: the parameters in them get inf
    diagonal = np.diag(JtJ).copy()
    seen = diagonal > 0
    root = np.sqrt(diagonal[seen])
    eigenvalues, vectors = np.linalg.eigh(JtJ[np.ix_(seen, seen)] / np.outer(root, root))
    null = vectors[:, eigenvalues <= JtJ.shape[0] * np.finfo(float).eps * eigenvalues.max()]
    blind = ~seen
    blind[np.flatnonzero(seen)[np.any(np.abs(null) > 1e-6, axis=1)]] = True
    cov[blind, :] = cov[:, blind] = np.nan
    cov[blind, blind] = np.inf
    return cov[:theta.size, :theta.size]


def estimate_least_squares(model: Model, experiments: Sequence[Experiment], params: Sequence[str],
                           bounds: Mapping[str, tuple[float, float]] | None = None, *,
                           initial: Mapping[str, float] | None = None, fixed: Mapping[str, float] | None = None,
                           free_x0: bool | Sequence[str] = False, weights: Mapping[str, float] | None = None,
                           decimate: int = 1, integrator: str = "rk4", substeps: int = 1,
                           state_guess: Callable[[Experiment], np.ndarray] | None = None,
                           ftol: float = 1e-12, xtol: float = 1e-12, gtol: float = 1e-12,
                           max_nfev: int | None = None, covariance: bool = True, jit: bool = False,
                           quantisation: Mapping[str, tuple[float, float]] | None = None) -> IdentificationResult:
    """The peer baseline: scipy.optimize.least_squares (trust-region reflective, 2-point
    finite-difference Jacobians) on the same single-shooting residuals (the same simulation
    Function, evaluated numerically), scaled like :func:`estimate`."""
    problem = _Problem(model, experiments, params, fixed=fixed, bounds=bounds, free_x0=free_x0, weights=weights,
                       decimate=decimate, integrator=integrator, substeps=substeps, jit=jit,
                       quantisation=quantisation)
    theta0 = _start_points(problem, 1, initial, 0)[0]
    scales = _scales(theta0, problem.lower, problem.upper)
    x0_parts = [problem.x0_guess(k, state_guess) for k in range(len(problem.experiments))]
    x0_stack = np.concatenate(x0_parts) if x0_parts else np.zeros(0)
    x0_scale = np.maximum(np.abs(x0_stack), 1e-2)
    n = len(problem.params)
    fun = problem.single_shooting_function()

    def residuals(v: np.ndarray) -> np.ndarray:
        return np.array(fun(v[:n] * scales, v[n:] * x0_scale)).ravel()

    v0 = np.concatenate([theta0 / scales, x0_stack / x0_scale])
    lower = np.concatenate([problem.lower / scales, np.full(x0_stack.size, -np.inf)])
    upper = np.concatenate([problem.upper / scales, np.full(x0_stack.size, np.inf)])
    tic = time.perf_counter()
    sol = scipy.optimize.least_squares(residuals, np.clip(v0, lower, upper), bounds=(lower, upper),
                                       jac="2-point", method="trf", ftol=ftol, xtol=xtol, gtol=gtol,
                                       max_nfev=max_nfev)
    seconds = time.perf_counter() - tic
    theta = sol.x[:n] * scales
    x0_all = sol.x[n:] * x0_scale
    splits = np.cumsum([p.size for p in x0_parts])[:-1]
    x0s = np.split(x0_all, splits) if x0_parts else []
    status = "solved" if sol.status > 0 else "max_iter" if sol.status == 0 else "numerical_error"
    record = StartRecord({k: float(v) for k, v in zip(problem.params, theta0)},
                         {k: float(v) for k, v in zip(problem.params, theta)}, float(2 * sol.cost), status,
                         int(sol.nfev), seconds, str(sol.message))
    return _result(problem, theta, x0s, status, int(sol.nfev), seconds, "scipy_least_squares", [record],
                   str(sol.message), covariance)


# ---------------------------------------------------------------------------------------------
# simulation and validation of identified parameters
# ---------------------------------------------------------------------------------------------


def simulate(model: Model, experiment: Experiment, params: Mapping[str, float] | None = None, x0=None, *,
             integrator: str = "rk4", substeps: int = 1, states: bool = False) -> np.ndarray:
    """Outputs (N, ny) of ``model`` with parameters ``params`` (overrides of the defaults) driven by
    the experiment's inputs from ``x0`` (default the experiment's x0); the states (N, nx) with
    ``states=True``."""
    x0 = experiment.x0 if x0 is None else np.asarray(x0, dtype=float).ravel()
    if x0 is None:
        raise InvalidValueError(f"x0: experiment {experiment.name!r} has no initial state; pass x0")
    exp = Experiment(experiment.t, experiment.u, experiment.y, x0=x0, name=experiment.name,
                     outputs=experiment.outputs)
    name = model.parameter_names[0]
    problem = _Problem(model, [exp], [name], fixed={k: v for k, v in (params or {}).items() if k != name},
                       bounds=None, free_x0=False, weights=None, decimate=1, integrator=integrator,
                       substeps=substeps)
    theta = model.parameter_vector(params)[[0]]
    X = np.array(problem.simulation_function(0)(theta, exp.x0))
    if states:
        return X.T
    p = model.parameter_vector(params)
    return np.array(problem.h.map(exp.samples)(X, p)).T


def validate(model: Model, experiments: Sequence[Experiment], params: Mapping[str, float] | None = None, *,
             x0: Mapping[str, Any] | None = None, integrator: str = "rk4", substeps: int = 1) -> list[dict]:
    """Per experiment and output: MSE and fit % of the simulation with ``params`` (e.g. the
    estimates of another data set). ``x0`` maps experiment names to initial states."""
    rows = []
    for e in experiments:
        start = (x0 or {}).get(e.name)
        y_sim = simulate(model, e, params, start, integrator=integrator, substeps=substeps)
        rows.append({"experiment": e.name, "outputs": fit_metrics(e.y, y_sim, model.output_names)})
    return rows

