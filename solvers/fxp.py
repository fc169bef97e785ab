"""Fixed-point allocation (QCAT ``fxp_alloc``, Burken et al. [34]) for problem (6.1).

With x = u - up and Burken's weight eps = 1 / (gamma + 1), (6.1) is, up to the factor 1 / (1 + gamma),

    min_x (1 - eps) ||Wv (B x - (v - B up))||^2 + eps ||Wu x||^2   s.t.  umin - up <= x <= umax - up.

Its Hessian (halved) is H = (1 - eps) B'Wv'Wv B + eps Wu'Wu; with omega = 1 / ||H||_F the fixed-point
iteration is the projected gradient step of length omega,

    x <- sat( (1 - eps) omega B'Wv'Wv (v - B up) - (omega H - I) x ),

which converges because omega ||H||_2 <= 1 (section 6: "conceptually simple ... finds approximate
solutions"; its linear rate 1 - lambda_min(H) / ||H||_F is slow for large gamma).

Choices (documented deviations from QCAT):

* gamma defaults to the problem's gamma (default 1e6, as for WLS) so that every method solves the
  same (6.1); QCAT's standalone default is 1e3 - pass ``gamma=1e3`` to get it.
* the preferred position enters as v - B up (QCAT uses v, which is only right for up = 0).
* QCAT always runs ``imax`` iterations (default 100; the thesis used 200, 300 and 400 in Tables
  6.1-6.4). Here the iteration also stops early, with status "solved", once a step changes no
  actuator by more than ``tol`` times the largest box width; ``tol=0`` gives QCAT's behaviour
  (always ``max_iter`` iterations).
  Stopping at ``max_iter`` gives status "max_iter" (an approximate, feasible u).
* statuses: a converged u is the (6.1) optimum, which misses v by the finite gamma's term; the check
  (``AllocationProblem.checked_status``) reports "solved" when that miss is within SOLVED_RTOL of the
  scale, "infeasible" when v is shown unattainable, "inexact" otherwise (with gamma = 1 on (6.64):
  a miss of 1.06 on an attainable v).
"""

from __future__ import annotations

import time

import numpy as np

from solvers._common import (
    certified_unattainable,
    check_problem,
    iteration_limit,
    positive_number,
    start_point,
    take_options,
)
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.errors import InvalidValueError
from workbench.qp import Status

__all__ = ["fxp"]

#: QCAT fxp_alloc's iteration limit.
DEFAULT_MAX_ITER = 100

_OPTIONS = {"gamma": None, "u0": None, "max_iter": DEFAULT_MAX_ITER, "tol": 1e-12}


def fxp(prob: AllocationProblem, v, **options) -> AllocationResult:
    """Fixed-point iteration [34] for (6.1) (module docstring).

    Parameters
    ----------
    prob : the allocation problem (B, box, Wu, Wv, up, gamma).
    v : (k,) demanded virtual control.
    gamma : override of ``prob.gamma``.
    u0 : (m,) initial point (clipped into the box); default the box centre (QCAT).
    max_iter : iteration limit (QCAT's imax, default 100).
    tol : early stop when max |x_new - x| <= tol * max(1, max(umax - umin)); 0 disables it (QCAT).

    Returns
    -------
    AllocationResult; ``info["step"]`` is the last step's size.
    """
    check_problem("fxp", prob)
    opts = take_options("fxp", options, _OPTIONS)
    v = prob.check_v(v)
    gamma = prob.gamma if opts["gamma"] is None else positive_number("gamma", opts["gamma"])
    max_iter = iteration_limit(opts["max_iter"])
    tol = float(opts["tol"])
    if not (np.isfinite(tol) and tol >= 0):
        raise InvalidValueError(f"tol: expected a finite number >= 0, got {tol}")
    u, _ = start_point(prob, opts["u0"], None)

    t0 = time.perf_counter()
    eps = 1.0 / (gamma + 1.0)
    BtQ = prob.B.T @ (prob.Wv.T @ prob.Wv)
    H = (1.0 - eps) * (BtQ @ prob.B) + eps * prob.W
    omega = 1.0 / np.linalg.norm(H, "fro")
    F = (1.0 - eps) * omega * (BtQ @ (v - prob.B @ prob.up))
    G = omega * H - np.eye(prob.m)
    x = u - prob.up
    xmin, xmax = prob.umin - prob.up, prob.umax - prob.up
    threshold = tol * max(1.0, float(np.max(prob.umax - prob.umin)))
    status, step, iterations = Status.MAX_ITER, np.inf, max_iter
    x_new = np.empty_like(x)
    for it in range(1, max_iter + 1):
        np.dot(G, x, out=x_new)  # x_new = sat(F - G x) in place: no allocation per iteration
        np.subtract(F, x_new, out=x_new)
        np.maximum(x_new, xmin, out=x_new)
        np.minimum(x_new, xmax, out=x_new)
        if tol > 0:
            step = float(np.abs(x_new - x).max())
        x, x_new = x_new, x
        if tol > 0 and step <= threshold:
            status, iterations = Status.SOLVED, it
            break
    if tol == 0:
        step = float(np.abs(x - x_new).max())  # after the swap x_new holds the previous iterate
    u = np.clip(x + prob.up, prob.umin, prob.umax)
    elapsed = time.perf_counter() - t0

    if status is Status.SOLVED:  # converged to the (6.1) optimum, which misses v by the finite gamma's term
        status = Status.INFEASIBLE if certified_unattainable(prob, u, v, gamma) else Status.INEXACT
    return AllocationResult.build(prob, v, u, method="fxp", status=status, iterations=iterations,
                                  solve_time=elapsed, info={"step": step, "gamma": gamma})
