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
  cost / (number of residuals); ``result.cost`` is the sum itself.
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
* Derivatives are exact (CasADi's algorithmic differentiation). ``hessian="gauss-newton"``
  (default) gives IPOPT the Gauss-Newton Hessian 2 J'J / n of the residuals J = dr/dw, which
  ignores the continuity constraints' curvature; ``hessian="exact"`` uses the exact Hessian of
  the Lagrangian.
* Uncertainty: the Gauss-Newton covariance cov = s^2 (J'J)^-1 of the single-shooting residuals at
  the estimate, J with respect to the free parameters and free initial states (physical units),
  s^2 = cost / (n - n_free). Standard errors are its diagonal's roots, the 95 % intervals use
  Student's t with n - n_free degrees of freedom; parameter pairs with |correlation| > 0.95 are
  flagged as poorly identifiable.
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
import math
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
INTEGRATORS = ("rk4", "cvodes")
#: |correlation| above which a pair of estimates is flagged as poorly identifiable.
CORRELATION_FLAG = 0.95
#: relative tolerance of the uniform-sampling check.
UNIFORM_TOLERANCE = 1e-6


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


class _Problem:
    """The symbolic pieces shared by both formulations, the baseline and the covariance."""

    def __init__(self, model: Model, experiments: Sequence[Experiment], params: Sequence[str], *,
                 fixed: Mapping[str, float] | None, bounds: Mapping | None, free_x0, weights, decimate: int,
                 integrator: str, substeps: int, jit: bool = False):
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
        self.steps = {}
        for dt in dts:
            options = {"dt": dt, "substeps": substeps} if integrator == "rk4" else {"dt": dt}
            step = model.function(integrator, **options)
            self.steps[dt] = _compiled(step) if jit else step
        self.h = model.function("h")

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


_COMPILED: dict[int, tuple[ca.Function, ca.Function]] = {}


def _compiled(step: ca.Function) -> ca.Function:
    """The one-step Function just-in-time compiled to C (its derivatives too, as CasADi builds them),
    via the system compiler; kept per step Function so that later estimations reuse the binaries."""
    if step.is_a("MXFunction"):
        raise InvalidValueError("jit: only the SX-based RK4 step can be compiled (not CVODES)")
    if id(step) not in _COMPILED:
        args = step.sx_in()
        jitted = ca.Function(f"{step.name()}_jit", args, step.call(args), step.name_in(), step.name_out(),
                             {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}})
        _COMPILED[id(step)] = (step, jitted)  # the step itself is kept so that its id stays unique
    return _COMPILED[id(step)][1]


# ---------------------------------------------------------------------------------------------
# the NLP formulations
# ---------------------------------------------------------------------------------------------


def _segments(samples: int, interval: int) -> list[tuple[int, int]]:
    """(first sample, steps) of the shooting segments covering samples - 1 steps."""
    steps = samples - 1
    return [(start, min(interval, steps - start)) for start in range(0, steps, interval)]


class _NLP:
    """The NLP of one estimation (variables scaled), built once and solved from several starts."""

    def __init__(self, problem: _Problem, method: str, interval: int, hessian: str, state_guess,
                 scales: np.ndarray, start_theta: np.ndarray, ipopt_options: Mapping):
        self.problem, self.method, self.interval, self.state_guess = problem, method, interval, state_guess
        self.theta_scale = scales
        nth = len(problem.params)
        z = ca.MX.sym("z", nth)
        theta = z * ca.DM(scales)
        p = problem.full_parameters(theta)
        variables, residuals, constraints = [z], [], []
        self.x0_slices, self.node_slices, self.state_scales = [], [], []
        offset = nth
        for k in range(len(problem.experiments)):
            free = problem.free_x0[k]
            x0_guess = problem.x0_guess(k, state_guess)
            X_guess = problem.guess_states(k, start_theta, x0_guess, state_guess) if method == METHODS[0] else None
            sx = (np.maximum(np.max(np.abs(X_guess), axis=0), 1e-2) if X_guess is not None
                  else np.maximum(np.abs(x0_guess), 1e-2) if free.size else np.ones(0))
            self.state_scales.append(sx)
            xi0 = ca.MX.sym(f"x0_{k}", free.size)
            x0_scale = sx[free] if method == METHODS[0] else sx
            variables.append(xi0)
            self.x0_slices.append((offset, offset + free.size, x0_scale))
            offset += free.size
            x0 = problem.initial_state(k, xi0 * ca.DM(x0_scale))
            if method == METHODS[1]:
                X = problem.trajectory(k, x0, p)
                self.node_slices.append(None)
            else:
                X, nodes, g = self._shooting(k, x0, p, sx)
                variables.append(nodes)
                self.node_slices.append((offset, offset + nodes.numel()))
                offset += nodes.numel()
                constraints.append(g)
            residuals.append(problem.residuals(k, X, p))
        w = ca.vertcat(*variables)
        r = ca.vertcat(*residuals)
        g = ca.vertcat(*constraints) if constraints else ca.MX(0, 1)
        self.n_res = problem.residual_count
        f = ca.sumsqr(r) / self.n_res
        nlp = {"x": w, "f": f, "g": g}
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
                   "ipopt.max_iter": 200, "ipopt.mu_strategy": "adaptive"}
        if hessian == "gauss-newton":
            lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
            J = ca.jacobian(r, w)
            H = ca.triu(2 * lam_f / self.n_res * ca.mtimes(J.T, J))
            options["hess_lag"] = ca.Function("hess_gn", [w, ca.MX(0, 1), lam_f, lam_g], [H],
                                              ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        options.update({(key if key.startswith(("ipopt.", "print_time")) else f"ipopt.{key}"): val
                        for key, val in ipopt_options.items()})
        self.solver = ca.nlpsol("identify", "ipopt", nlp, options)
        self.nw, self.ng = w.numel(), g.numel()

    def _shooting(self, k: int, x0, p, sx: np.ndarray):
        """States (nx x N), node variables (scaled) and continuity constraints (scaled) of experiment k."""
        problem = self.problem
        e = problem.experiments[k]
        step = problem.step(e)
        nx = problem.model.nx
        segments = _segments(e.samples, self.interval)
        nodes = ca.MX.sym(f"nodes_{k}", nx, len(segments) - 1)
        starts = ca.horzcat(x0, nodes * ca.DM(np.tile(sx[:, None], (1, len(segments) - 1))))
        pieces = []
        # one mapped Function over the full-length segments, one call for a shorter last one
        full = [j for j, (_, n) in enumerate(segments) if n == self.interval]
        if full:
            acc = step.mapaccum(f"seg_{k}", self.interval)
            xs, us = ca.MX.sym("x", nx), ca.MX.sym("u", problem.model.nu, self.interval)
            ps = ca.MX.sym("p", p.numel())
            seg = ca.Function(f"segment_{k}", [xs, us, ps], [acc(xs, us, ps)])
            U = np.hstack([e.u[s:s + n].T for s, n in (segments[j] for j in full)])
            X_full = seg.map(len(full))(starts[:, full], ca.DM(U), p)
            pieces += [X_full[:, i * self.interval:(i + 1) * self.interval] for i in range(len(full))]
        if len(full) < len(segments):
            s, n = segments[-1]
            pieces.append(step.mapaccum(f"last_{k}", n)(starts[:, -1], ca.DM(e.u[s:s + n].T), p))
        ends = [piece[:, -1] for piece in pieces[:-1]]
        g = (ca.vec((ca.horzcat(*ends) - starts[:, 1:]) / ca.DM(np.tile(sx[:, None], (1, len(ends)))))
             if ends else ca.MX(0, 1))
        # the states at samples: each segment's start node then its simulated steps (the end of a
        # segment is the next node, so the node is used and the simulated end enters continuity only)
        columns = [x0]
        for j, piece in enumerate(pieces):
            columns.append(piece[:, :-1] if j < len(pieces) - 1 else piece)
            if j < len(pieces) - 1:
                columns.append(starts[:, j + 1])
        X = ca.horzcat(*columns)
        return X, ca.vec(nodes), g

    def initial_guess(self, theta: np.ndarray) -> np.ndarray:
        problem = self.problem
        w0 = [theta / self.theta_scale]
        for k, e in enumerate(problem.experiments):
            start, stop, x0_scale = self.x0_slices[k]
            free = problem.free_x0[k]
            x0_guess = problem.x0_guess(k, self.state_guess)
            w0.append(x0_guess / x0_scale if free.size else np.zeros(0))
            if self.node_slices[k] is not None:
                X = problem.guess_states(k, theta, x0_guess, self.state_guess)
                idx = [s for s, _ in _segments(e.samples, self.interval)][1:]
                w0.append((X[idx] / self.state_scales[k]).ravel())  # column-major vec of nx x K
        return np.concatenate(w0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lbw, ubw = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        n = len(self.problem.params)
        lbw[:n], ubw[:n] = self.problem.lower / self.theta_scale, self.problem.upper / self.theta_scale
        return lbw, ubw

    def solve(self, theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], dict, float]:
        lbw, ubw = self.bounds()
        w0 = np.clip(self.initial_guess(theta), lbw, ubw)
        tic = time.perf_counter()
        sol = self.solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        seconds = time.perf_counter() - tic
        w = np.array(sol["x"]).ravel()
        n = len(self.problem.params)
        x0s = [w[a:b] * s for a, b, s in self.x0_slices]
        return w[:n] * self.theta_scale, x0s, float(sol["f"]) * self.n_res, self.solver.stats(), seconds


# ---------------------------------------------------------------------------------------------
# covariance, metrics, result
# ---------------------------------------------------------------------------------------------


def _covariance(problem: _Problem, theta: np.ndarray, x0s: list[np.ndarray]):
    """Gauss-Newton covariance of (theta, free x0) at the estimate; (cov of theta, cost, dof)."""
    fun = problem.single_shooting_function()
    a, b = fun.mx_in()
    r = fun(a, b)
    jac = ca.Function("residual_jacobian", [a, b], [r, ca.horzcat(ca.jacobian(r, a), ca.jacobian(r, b))])
    x0 = np.concatenate(x0s) if x0s else np.zeros(0)
    r, J = (np.array(v) for v in jac(theta, x0))
    cost = float(r.ravel() @ r.ravel())
    dof = max(r.size - J.shape[1], 1)
    sigma2 = cost / dof
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    n = len(problem.params)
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
            covariance: bool) -> IdentificationResult:
    names = problem.params
    if covariance:
        cov, cost, dof = _covariance(problem, theta, x0s)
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
             covariance: bool = True, ipopt_options: Mapping[str, Any] | None = None, jit: bool = False,
             **unknown) -> IdentificationResult:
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
    jit : compile the RK4 step and its derivatives to C first (a few times faster per iteration for
        long experiments, at a compile time of tens of seconds).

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
    if isinstance(shooting_interval, bool) or not isinstance(shooting_interval, (int, np.integer)) \
            or shooting_interval < 1:
        raise InvalidValueError(f"shooting_interval: expected a positive integer, got {shooting_interval!r}")
    problem = _Problem(model, experiments, params, fixed=fixed, bounds=bounds, free_x0=free_x0, weights=weights,
                       decimate=decimate, integrator=integrator, substeps=substeps, jit=jit)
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
                       dict(ipopt_options or {}))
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


def estimate_least_squares(model: Model, experiments: Sequence[Experiment], params: Sequence[str],
                           bounds: Mapping[str, tuple[float, float]] | None = None, *,
                           initial: Mapping[str, float] | None = None, fixed: Mapping[str, float] | None = None,
                           free_x0: bool | Sequence[str] = False, weights: Mapping[str, float] | None = None,
                           decimate: int = 1, integrator: str = "rk4", substeps: int = 1,
                           state_guess: Callable[[Experiment], np.ndarray] | None = None,
                           ftol: float = 1e-12, xtol: float = 1e-12, gtol: float = 1e-12,
                           max_nfev: int | None = None, covariance: bool = True,
                           jit: bool = False) -> IdentificationResult:
    """The peer baseline: scipy.optimize.least_squares (trust-region reflective, 2-point
    finite-difference Jacobians) on the same single-shooting residuals (the same simulation
    Function, evaluated numerically), scaled like :func:`estimate`."""
    problem = _Problem(model, experiments, params, fixed=fixed, bounds=bounds, free_x0=free_x0, weights=weights,
                       decimate=decimate, integrator=integrator, substeps=substeps, jit=jit)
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

