"""Option parsing and problem checks shared by the optimisation-based allocators (wls, fxp, ip, dynamic)."""

from __future__ import annotations

import numpy as np

from workbench.allocation import AllocationProblem
from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError, NonFiniteError, UnknownOptionError

__all__ = [
    "take_options",
    "check_problem",
    "positive_number",
    "iteration_limit",
    "max_control_cost",
    "certified_unattainable",
    "start_point",
]


def take_options(method: str, options: dict, defaults: dict) -> dict:
    """``defaults`` updated by ``options``; unknown names raise UnknownOptionError naming them."""
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise UnknownOptionError(f"{method}: unknown option(s) {', '.join(unknown)}; "
                                 f"accepted: {', '.join(sorted(defaults))}")
    return {**defaults, **options}


def check_problem(method: str, prob) -> None:
    if not isinstance(prob, AllocationProblem):
        raise ArgumentTypeError(f"{method}: prob: expected a workbench.allocation.AllocationProblem, "
                        f"got {type(prob).__name__}")


def positive_number(name: str, value) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise InvalidValueError(f"{name}: expected a finite positive number, got {value}")
    return value


def iteration_limit(value) -> int:
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise InvalidValueError(f"max_iter: expected a positive integer, got {value!r}")
    return int(value)


def max_control_cost(prob: AllocationProblem) -> float:
    """An upper bound of ||Wu (u - up)||^2 over the box: ||Wu||_F^2 max_box ||u - up||^2."""
    far = np.maximum(np.abs(prob.umin - prob.up), np.abs(prob.umax - prob.up))
    return float(np.sum(prob.Wu * prob.Wu) * (far @ far))


def certified_unattainable(prob: AllocationProblem, u, v, gamma: float, control_bound: float | None = None) -> bool:
    """True when gamma ||Wv (B u - v)||^2 of a (6.1) solution proves v outside the AMS (module doc).
    ``control_bound``: an upper bound of the control cost over the box; default
    :func:`max_control_cost`, computed only when the cost of u itself does not already decide."""
    r = prob.Wv @ (prob.B @ u - v)
    penalty = gamma * float(r @ r)
    if control_bound is None:
        e = prob.Wu @ (u - prob.up)
        if penalty <= float(e @ e):  # below the cost of u itself, hence below the bound: no proof
            return False
        control_bound = max_control_cost(prob)
    return penalty > control_bound * (1.0 + 1e-9) + 1e-12


def start_point(prob: AllocationProblem, u0, ws0) -> tuple[np.ndarray, np.ndarray]:
    """A feasible start consistent with its working set: u0 clipped into the box, working-set
    members moved onto their bounds. Defaults (QCAT): the box centre and an empty working set."""
    m = prob.m
    if u0 is None:
        u = 0.5 * (prob.umin + prob.umax)
    else:
        u = np.asarray(u0, dtype=float).copy()
        if u.shape != (m,):
            raise DimensionError(f"u0: expected shape ({m},), got {u.shape}")
        if not np.isfinite(u).all():
            raise NonFiniteError("u0: expected finite entries, found NaN or inf")
        np.clip(u, prob.umin, prob.umax, out=u)
    if ws0 is None:
        ws = np.zeros(m)
    else:
        ws = np.asarray(ws0, dtype=float).copy()
        if ws.shape != (m,) or not np.isin(ws, (-1.0, 0.0, 1.0)).all():
            raise InvalidValueError(f"ws0: expected a working set of shape ({m},) with entries -1, 0, +1")
    ws[(ws == 0) & (prob.umin == prob.umax)] = 1.0  # stuck actuators start (and stay) in the working set
    u[ws < 0] = prob.umin[ws < 0]
    u[ws > 0] = prob.umax[ws > 0]
    return u, ws
