"""Fixed-step closed-loop simulation of :class:`workbench.model.Model` plants, hybrid modes, logging.

API (stable; later changes are additions only)
----------------------------------------------
::

    from workbench.simulate import simulate, Rollout

    res = simulate(model, x0, t_end=10.0, dt=1e-3,
                   controller=ctrl,            # ctrl(t, x) -> u  or  (u, {"name": value, ...}) to log
                   controller_dt=1e-2,         # its own sample time (a multiple of dt); default dt
                   u0=None,                    # input before the first controller call / without one;
                                               # may also be a callable u(t) for open-loop runs
                   p=None,                     # parameters: None, {name: value}, or a vector
                   method="rk4",               # or "cvodes" (CasADi's CVODES over each step)
                   substeps=1,                 # RK4 substeps per dt
                   compiled=False)             # True: the RK4 step as gcc-compiled generated C
    res.t (N+1,), res.x (N+1, nx), res.u (N+1, nu) (input held on [t_k, t_k+1)), res.y (N+1, ny),
    res.mode (N+1,) or None, res.log {"t": ..., name: array} (one row per controller sample),
    res.status ("ok" | "diverged": the state became non-finite; arrays end at the last finite state)

Hybrid plants (e.g. a clutch that slips or is locked): pass ``plant={mode: Model, ...}`` (same
states and inputs in every mode), ``mode=initial_mode`` and ``switch(t, x, u, mode)`` returning the
next mode, or ``(next_mode, x_reset)`` to also reset the state; it is called between steps, after
the controller, before each integration step.  ``on_step(t, x, u, mode)`` is an optional observer.

For long runs with a controller expressible in CasADi, :class:`Rollout` compiles the whole loop
into one Function (``mapaccum`` over the samples: no Python per step)::

    roll = Rollout(model, dt=1e-3, n_samples=30000, controller=K_fun, substeps=1, compiled=False)
    X, U = roll(x0, R, p=None)     # R: (n_samples, n_r) controller inputs beside x (references)

``K_fun`` is a casadi.Function (x, r) -> u; without a controller, R are the plant inputs.
``compiled=True`` generates C of the whole loop, compiles it (gcc) and runs that.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError, NonFiniteError, UnknownNameError
from workbench.model import Model, check_positive, check_vector

__all__ = ["SimulationResult", "simulate", "saturate_commands", "Rollout", "STEP_METHODS"]

STEP_METHODS = ("rk4", "cvodes")


@dataclass
class SimulationResult:
    """Trajectories of a fixed-step simulation (rows are time samples)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    mode: np.ndarray | None = None
    log: dict[str, np.ndarray] = field(default_factory=dict)
    status: str = "ok"
    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (lists of floats)."""
        out = {"t": self.t.tolist(), "x": self.x.tolist(), "u": self.u.tolist(), "y": self.y.tolist(),
               "status": self.status, "state_names": self.state_names, "input_names": self.input_names,
               "output_names": self.output_names,
               "log": {k: np.asarray(v).tolist() for k, v in self.log.items()}}
        if self.mode is not None:
            out["mode"] = [str(m) for m in self.mode]
        return out


def _steps(name: str, total: float, dt: float) -> int:
    ratio = total / dt
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise InvalidValueError(f"{name}: expected a positive integer multiple of dt = {dt}, got {total}")
    return n


def _plants(plant, mode) -> tuple[dict[Any, Model], Any]:
    if isinstance(plant, Model):
        return {None: plant}, None
    if not isinstance(plant, Mapping) or not plant:
        raise ArgumentTypeError("plant: expected a Model or a non-empty mapping mode -> Model")
    models = dict(plant)
    first = next(iter(models.values()))
    for key, m in models.items():
        if not isinstance(m, Model):
            raise ArgumentTypeError(f"plant[{key!r}]: expected a Model, got {type(m).__name__}")
        if (m.nx, m.nu, m.ny) != (first.nx, first.nu, first.ny):
            raise DimensionError(f"plant[{key!r}]: every mode needs the same nx, nu, ny as the first "
                                 f"({first.nx}, {first.nu}, {first.ny}), got ({m.nx}, {m.nu}, {m.ny})")
    if mode not in models:
        raise UnknownNameError(f"mode: initial mode {mode!r} is not one of {list(models)}")
    return models, mode


def saturate_commands(saturate: Callable, controller: Callable | None = None, u0=None):
    """``(controller, u0)`` for :func:`simulate` with every command passed through ``saturate``
    (a plant's actuator limits): the controller's u (or the u of its ``(u, log)`` pair), and u0
    whether it is a constant or a function of time."""
    if controller is not None:
        inner = controller

        def controller(t, x):
            out = inner(t, x)
            return (saturate(out[0]), out[1]) if isinstance(out, tuple) else saturate(out)

    if callable(u0):
        inner_u0 = u0
        u0 = lambda t: saturate(inner_u0(t))
    elif u0 is not None:
        u0 = saturate(u0)
    return controller, u0


def simulate(plant, x0, t_end: float, dt: float, *, controller: Callable | None = None,
             controller_dt: float | None = None, u0=None, p=None, method: str = "rk4", substeps: int = 1,
             mode=None, switch: Callable | None = None, on_step: Callable | None = None,
             compiled: bool = False) -> SimulationResult:
    """Fixed-step simulation of a (possibly hybrid) plant in closed loop with a sampled controller.

    The controller runs at t = 0, controller_dt, 2 controller_dt, ... and its output is held in
    between (zero-order hold); the plant advances by ``dt`` per step with RK4 (``substeps`` per
    step) or CVODES. ``compiled=True`` runs the RK4 step as generated, compiled C (compiled once per
    model and step options). See the module docstring for the other arguments.
    """
    models, mode = _plants(plant, mode)
    first = next(iter(models.values()))
    dt = check_positive("dt", dt)
    n_steps = _steps("t_end", check_positive("t_end", t_end), dt)
    ratio = 1 if controller_dt is None else _steps("controller_dt", check_positive("controller_dt", controller_dt), dt)
    if method not in STEP_METHODS:
        raise InvalidValueError(f"method: expected one of {STEP_METHODS}, got {method!r}")
    if controller is not None and not callable(controller):
        raise ArgumentTypeError("controller: expected a callable controller(t, x) -> u")
    if switch is not None and len(models) == 1 and None in models:
        raise InvalidValueError("switch: needs a hybrid plant (a mapping mode -> Model)")
    step_options = {"dt": dt, "substeps": int(substeps)} if method == "rk4" else {"dt": dt}
    steppers = {k: m.fast(method, compiled=compiled, **step_options) for k, m in models.items()}
    params = {k: m.parameter_vector(p) for k, m in models.items()}

    u_signal = u0 if callable(u0) else None
    u = np.zeros(first.nu) if u0 is None or u_signal is not None else check_vector("u0", u0, first.nu)
    x = check_vector("x0", x0, first.nx).copy()
    t_grid = np.arange(n_steps + 1) * dt
    X = np.full((n_steps + 1, first.nx), np.nan)
    U = np.full((n_steps + 1, first.nu), np.nan)
    modes = [] if len(models) > 1 or None not in models else None
    log: dict[str, list] = {"t": []}
    status, last = "ok", n_steps
    for k in range(n_steps + 1):
        t = t_grid[k]
        if u_signal is not None:
            u = check_vector("u0(t)", u_signal(t), first.nu)
        if controller is not None and k % ratio == 0:
            u = _call_controller(controller, t, x, first.nu, log)
        if switch is not None:
            mode, x = _switch(switch, t, x, u, mode, models, first.nx)
        X[k], U[k] = x, u
        if modes is not None:
            modes.append(mode)
        if on_step is not None:
            on_step(t, x, u, mode)
        if k == n_steps:
            break
        x = steppers[mode](x, u, params[mode])
        if not math.isfinite(x.sum()):  # NaN / inf propagate into the sum
            status, last = "diverged", k
            break
    keep = slice(0, last + 1)
    X, U = X[keep], U[keep]
    mode_array = None
    if modes is not None:
        mode_array = np.empty(len(modes), dtype=object)  # element-wise, whatever the mode keys are
        mode_array[:] = modes
    Y = _outputs(models, params, X, mode_array)
    return SimulationResult(t=t_grid[keep], x=X, u=U, y=Y, mode=mode_array,
                            log={key: np.asarray(v) for key, v in log.items()}, status=status,
                            state_names=first.state_names, input_names=first.input_names,
                            output_names=first.output_names)


def _outputs(models: dict, params: dict, X: np.ndarray, modes: np.ndarray | None) -> np.ndarray:
    """y = h(x) of every sample, one mapped CasADi call per mode (not one call per step)."""
    first = next(iter(models.values()))
    Y = np.empty((X.shape[0], first.ny))
    for key, model in models.items():
        rows = np.arange(X.shape[0]) if modes is None else np.nonzero(modes == key)[0]
        if rows.size:
            Y[rows] = np.asarray(model.function("h").map(rows.size)(X[rows].T, params[key])).T.reshape(rows.size, -1)
    return Y


def _call_controller(controller, t, x, nu, log) -> np.ndarray:
    out = controller(t, x.copy())
    info = None
    if isinstance(out, tuple):
        if len(out) != 2 or not isinstance(out[1], Mapping):
            raise ArgumentTypeError("controller: must return u or (u, info_dict)")
        out, info = out
    u = check_vector("controller output u", out, nu)
    log["t"].append(t)
    if info:
        for key, val in info.items():
            log.setdefault(key, []).append(val)
    return u


def _switch(switch, t, x, u, mode, models, nx):
    out = switch(t, x.copy(), u.copy(), mode)
    if isinstance(out, tuple):
        new_mode, x = out
        x = check_vector("switch reset state", x, nx)
    else:
        new_mode = out
    if new_mode not in models:
        raise UnknownNameError(f"switch returned mode {new_mode!r}; known modes {list(models)}")
    return new_mode, x


class Rollout:
    """A whole fixed-step simulation as one CasADi Function (``mapaccum`` over the samples).

    Parameters
    ----------
    model : Model
        The plant.
    dt : float
        Sample time of the controller (or of the input sequence); the plant takes ``substeps``
        RK4 steps per sample with the input held.
    n_samples : int
        Number of samples simulated per call.
    controller : casadi.Function, optional
        (x, r) -> u evaluated once per sample; without it the per-sample inputs are u itself.
    substeps : int
        RK4 steps per sample.
    compiled : bool
        Generate C code of the whole rollout, compile it with the system C compiler and evaluate
        that (a few seconds once; then several times faster than CasADi's virtual machine).
    """

    def __init__(self, model: Model, dt: float, n_samples: int, controller: ca.Function | None = None,
                 substeps: int = 1, compiled: bool = False):
        dt = check_positive("dt", dt)
        if int(n_samples) < 1:
            raise InvalidValueError(f"n_samples: expected a positive integer, got {n_samples}")
        self.model, self.n_samples = model, int(n_samples)
        step = model.function("rk4", dt=dt, substeps=int(substeps))
        x = ca.SX.sym("x", model.nx)
        p = ca.SX.sym("p", model.np)
        if controller is None:
            self.nr = model.nu
            r = ca.SX.sym("u", model.nu)
            u = r
        else:
            if controller.n_in() != 2 or controller.n_out() != 1:
                raise ArgumentTypeError("controller: expected a casadi.Function (x, r) -> u")
            if controller.nnz_in(0) != model.nx or controller.nnz_out(0) != model.nu:
                raise DimensionError(f"controller: expected x of size {model.nx} in and u of size "
                                     f"{model.nu} out, got {controller.nnz_in(0)} and {controller.nnz_out(0)}")
            self.nr = controller.nnz_in(1)
            r = ca.SX.sym("r", self.nr)
            u = controller(x, r)
        one = ca.Function("sample", [x, r, p], [step(x, u, p), u], ["x", "r", "p"], ["x_next", "u"])
        self.function = one.mapaccum(f"{model.name}_rollout", self.n_samples, [0], [0])
        if compiled:
            from workbench.codegen import compile_function

            self.function = compile_function(self.function)

    def __call__(self, x0, R, p=None) -> tuple[np.ndarray, np.ndarray]:
        """States X (n_samples + 1, nx) from x0 and inputs U (n_samples, nu) applied per sample."""
        x0 = check_vector("x0", x0, self.model.nx)
        R = np.asarray(R, dtype=float)
        if R.ndim == 1 and self.nr == 1:
            R = R.reshape(-1, 1)
        if R.shape != (self.n_samples, self.nr):
            raise DimensionError(f"R: expected shape ({self.n_samples}, {self.nr}), got {R.shape}")
        if not np.all(np.isfinite(R)):
            raise NonFiniteError("R: entries must be finite")
        pv = self.model.parameter_vector(p)
        X, U = self.function(x0, R.T, pv)
        X = np.vstack([x0, np.asarray(X).T])
        return X, np.asarray(U).T
