"""proxsuite's ProxQP (proximal augmented Lagrangian, dense) behind the workbench QP interface."""

from __future__ import annotations

import functools
from time import perf_counter

import numpy as np

from solvers.qp._base import (
    DEFAULT_TIME_LIMIT,
    DUAL,
    INFEASIBLE,
    MAX_ITER,
    ONLY_B_EQ,
    ONLY_G,
    SOLVED,
    BackendBase,
    NativeSession,
    attribute_names,
    failed_solution,
    jacobi_scaling,
    keyed_status_map,
    scaled_hessian,
    solved,
)
from workbench.qp import Capabilities

#: proxsuite's status names -> (Status, info).
STATUS = {
    "PROXQP_SOLVED": (SOLVED, None),
    "PROXQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
    "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE": (INFEASIBLE, None),
    "PROXQP_DUAL_INFEASIBLE": (INFEASIBLE, DUAL),
    "PROXQP_MAX_ITER_REACHED": (MAX_ITER, None),
}


@functools.cache
def status_map() -> dict:
    """:data:`STATUS` keyed by proxsuite's QPSolverOutput members."""
    import proxsuite

    return keyed_status_map(STATUS, lambda name: getattr(proxsuite.proxqp.QPSolverOutput, name))


#: The iterations of the first call to proxsuite when a time limit is set; later calls are sized
#: from the measured time per iteration to use at most half of the remaining budget each.
FIRST_CHUNK = 100
MIN_CHUNK = 10
#: The infeasibility tolerance and least iteration budget of the confirming solve (see ProxQPSession._confirmed).
CONFIRM_EPS_PRIMAL_INF = 1e-10
CONFIRM_MIN_ITER = 200


def _row_scaling(A: np.ndarray) -> np.ndarray:
    """1 / the largest magnitude in each row of A (1 for a zero row)."""
    top = np.abs(A).max(axis=1, initial=0.0)
    return 1.0 / np.where(top > 0, top, 1.0)


class ProxQPSession(NativeSession):
    """proxsuite's dense ProxQP with box constraints: ``A_eq x = b_eq, -inf <= A_in x <= b_in,
    lb <= x <= ub``. Sessions warm-start from the previous result.

    A badly scaled H (see :func:`solvers.qp._base.jacobi_scaling`) is solved in y = x / d, with the
    rows of A_eq d and A_in d divided by their largest entries (and b_eq, b_in with them): proxsuite
    then holds dHd, d g, the scaled rows and the box divided by d. The Jacobi scaling alone left
    proxsuite claiming "infeasible" after 2 iterations on corpus QPs whose rows differ in scale by
    1e6. Decided when the session is made and again when an update changes H; an update of b_eq
    then costs one product more."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import proxsuite  # `from proxsuite.proxqp import dense` does not work

        proxqp = proxsuite.proxqp
        self._status_map = status_map()
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self._max_iter_reached = proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED
        self._primal_infeasible = proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE
        self.options = dict(options)
        self._time_limit = self.options.pop("time_limit", DEFAULT_TIME_LIMIT) or np.inf  # 0 = no limit
        self._max_iter = int(self.options.get("max_iter", 10000))
        # a claim of infeasibility is confirmed (see _confirmed) unless the caller set the tolerance
        self._confirm = "eps_primal_inf" not in self.options
        self._eps_primal_inf = proxqp.dense.QP(1, 0, 0).settings.eps_primal_inf
        self._l_in = np.full(qp.n_in, -np.inf)
        self._init(qp)
        self._warm_start = warm_start if warm_start is None or self._d is None else warm_start / self._d
        # WARM_START_WITH_PREVIOUS_RESULT before any result exists segfaults (proxsuite 0.8): set
        # it after the first solve, unless the caller chose an initial guess (kept between solves;
        # the time limit's further calls within one solve continue from the previous result)
        self._proxqp = proxqp
        self._previous = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._between = options.get("initial_guess", self._previous)
        if warm_start is not None:
            self.solver.settings.initial_guess = proxqp.InitialGuess.WARM_START
        self._first = True

    def _init(self, qp):
        """A proxsuite solver set up with the QP (in y = x / d if H is badly scaled)."""
        import proxsuite

        self.solver = proxsuite.proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        settings = self.solver.settings
        for key, value in self.options.items():
            setattr(settings, key, value)
        self._first_chunk = min(self._max_iter, FIRST_CHUNK) if self._time_limit < np.inf else self._max_iter
        settings.max_iter = self._first_chunk
        self._d = jacobi_scaling(qp.H)
        if self._d is None:
            self._r_eq = self._r_in = None
            self.solver.init(qp.H, qp.g, qp.A_eq, qp.b_eq, qp.A_in, self._l_in, qp.b_in, qp.lb, qp.ub)
        else:
            self._init_scaled(qp, self._d)
        # fetched once: views of proxsuite's own memory, which solves overwrite in place (each
        # fetch of results / info / x builds a new wrapper: ~0.4 us of a solve at n = 10)
        results = self._results = self.solver.results
        self._info, self._x = results.info, results.x

    def _init_scaled(self, qp, d):
        A_eq, A_in = qp.A_eq * d, qp.A_in * d
        self._r_eq, self._r_in = _row_scaling(A_eq), _row_scaling(A_in)
        self.solver.init(scaled_hessian(qp.H, d), qp.g * d, A_eq * self._r_eq[:, None], qp.b_eq * self._r_eq,
                         A_in * self._r_in[:, None], self._l_in, qp.b_in * self._r_in, qp.lb / d, qp.ub / d)

    # update(H, g, A, b, C, l, u, l_box, u_box), positional (keywords cost ~0.8 us more); None = unchanged
    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ:
            self.solver.update(None, None, None, qp.b_eq if self._r_eq is None else qp.b_eq * self._r_eq)
            return
        if changed is ONLY_G:
            self.solver.update(None, qp.g if self._d is None else qp.g * self._d)
            return
        d = self._d
        if "H" in changed and (d is not None or jacobi_scaling(qp.H) is not None):
            self._reinit(qp)  # the scaling decided anew: every field changes in y = x / d
            return
        if d is not None:
            self._scaled_update(qp, changed, d)
            return
        box = "lb" in changed or "ub" in changed  # proxsuite's update needs both box sides together
        b_in = "b_in" in changed
        self.solver.update(
            qp.H if "H" in changed else None,
            qp.g if "g" in changed else None,
            qp.A_eq if "A_eq" in changed else None,
            qp.b_eq if "b_eq" in changed else None,
            qp.A_in if "A_in" in changed else None,
            self._l_in if b_in else None,
            qp.b_in if b_in else None,
            qp.lb if box else None,
            qp.ub if box else None)

    def _scaled_update(self, qp, changed, d):
        """The general update in y = x / d (the box, the gradient, the matrices and their rows scaled;
        the row scaling kept from the setup)."""
        box = "lb" in changed or "ub" in changed
        b_in = "b_in" in changed
        r_eq, r_in = self._r_eq[:, None], self._r_in[:, None]
        self.solver.update(
            None,
            qp.g * d if "g" in changed else None,
            qp.A_eq * d * r_eq if "A_eq" in changed else None,
            qp.b_eq * self._r_eq if "b_eq" in changed else None,
            qp.A_in * d * r_in if "A_in" in changed else None,
            self._l_in if b_in else None,
            qp.b_in * self._r_in if b_in else None,
            qp.lb / d if box else None,
            qp.ub / d if box else None)

    def _reinit(self, qp):
        """A new solver for the changed H; its first solve starts cold, as a new session's."""
        self._init(qp)
        self._first, self._warm_start = True, None

    def solve(self):
        start = perf_counter()
        if self._first:
            self._first_solve()
        else:
            self.solver.solve()
        iterations = self._info.iter
        if self._info.status is self._max_iter_reached and iterations < self._max_iter:
            iterations = self._continue(start, iterations)
        if self._info.status is self._primal_infeasible and self._confirm:
            iterations += self._confirmed(iterations)
            if self._info.status is not self._solved:
                return self._solution(self._info, iterations, perf_counter() - start, self._primal_infeasible)
        return self._solution(self._info, iterations, perf_counter() - start)

    def _confirmed(self, iterations: int) -> int:
        """A claim of primal infeasibility checked by a new proxsuite solver (a cold start) with the
        infeasibility tolerance ``CONFIRM_EPS_PRIMAL_INF`` and at most ``max(CONFIRM_MIN_ITER,
        10 x iterations)`` iterations; the new solver's iterations. Two causes of false claims:
        proxsuite's default ``eps_primal_inf = 1e-4`` accepted certificates of feasible QPs after
        7-16 iterations (3 of 960 corpus QPs: primal residual 3e-4 to 4e-3 when it stopped), and a
        warm start from the previous result carries that result's multipliers and proximal
        parameters: after a step whose data was infeasible proxsuite claimed infeasibility on
        feasible QPs within a few iterations (51 of 180 session steps); setting the cold initial
        guess on the same solver did not help. The tight tolerance as a default would not do: it
        ran 2 of 120 infeasible corpus QPs into the time limit. If the new solver does not solve
        the QP the claim stands."""
        self._init(self.qp)
        settings = self.solver.settings
        settings.eps_primal_inf = CONFIRM_EPS_PRIMAL_INF
        settings.max_iter = int(min(self._max_iter, max(CONFIRM_MIN_ITER, 10 * iterations)))
        self._first = True
        self._first_solve()
        settings.eps_primal_inf = self._eps_primal_inf
        settings.max_iter = self._first_chunk
        return self._info.iter

    def _continue(self, start: float, iterations: int) -> int:
        """More iterations from the previous result while the time limit and max_iter allow (proxsuite
        has no time limit of its own); each call is sized to use at most half the remaining time."""
        settings, info = self.solver.settings, self._info
        while info.status is self._max_iter_reached and iterations < self._max_iter:
            elapsed = perf_counter() - start
            remaining = self._time_limit - elapsed
            if remaining <= 0:
                break
            rate = iterations / max(elapsed, 1e-9)
            settings.max_iter = int(min(self._max_iter - iterations, max(MIN_CHUNK, 0.5 * rate * remaining)))
            settings.initial_guess = self._previous
            self.solver.solve()
            iterations += info.iter
        settings.initial_guess = self._between
        settings.max_iter = self._first_chunk
        return iterations

    def _solution(self, info, iterations: int, solve_time: float, status=None):
        """The Solution of the last solve (``iterations`` over every call to proxsuite; ``status``:
        proxsuite's status to report instead of the last one)."""
        status = info.status if status is None else status
        # self._x is proxsuite's own memory, overwritten by the next solve: copied (or scaled to x)
        x = self._x.copy() if self._d is None else self._x * self._d
        if status is self._solved:  # an enum.Enum member (hashing one runs Python code: ~0.2 us)
            return solved(x, iterations, solve_time, self.name, self._results, self.qp)
        return failed_solution(x, status, self._status_map, iterations, solve_time, 0.0, self.name,
                               self._results, self.qp)

    def _first_solve(self) -> None:
        """The first solve (from the caller's warm start, if any); then warm starts from the previous
        result (also the time limit's further calls need that setting)."""
        if self._warm_start is not None:
            self.solver.solve(self._warm_start, None, None)
        else:
            self.solver.solve()
        self.solver.settings.initial_guess = self._between
        self._first, self._warm_start = False, None


class ProxQPBackend(BackendBase):
    """ProxQP (proximal augmented Lagrangian), ``proxsuite.proxqp.dense.QP`` with box constraints.

    Defaults: ``eps_abs = 1e-7`` (proxsuite's 1e-5 is loose; x then agrees with an exact
    active-set solution to ~5e-8, also on (6.1) with gamma = 1e6, where 1e-8 is out of reach and
    runs into max_iter), ``eps_rel = 0``, ``check_duality_gap = True`` (without it a warm start
    whose constraints were relaxed stops at once with the old, now suboptimal x: primal and dual
    residuals alone do not see the stale multipliers), ``verbose = False``, ``max_iter = 10000``.
    Options: the attributes of ``proxsuite.proxqp.Settings``, and ``time_limit`` (seconds, default
    10; 0 = none): proxsuite has only ``max_iter``, so a solve runs at most ``FIRST_CHUNK``
    iterations, then continues from its previous result in calls sized to use at most half of the
    remaining time, until it converges, reaches ``max_iter`` in total, or the time is used (status
    "max_iter"). The limit is checked between calls, so one call's overrun (one outer iteration
    with up to ``max_iter_in`` inner ones) can exceed it.
    """

    name, module, distribution = "proxqp", "proxsuite", "proxsuite"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=True, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-7, "eps_rel": 0.0, "check_duality_gap": True, "verbose": False, "max_iter": 10000,
                "time_limit": DEFAULT_TIME_LIMIT}
    value_rules = {"eps_abs": "positive", "eps_rel": "nonnegative", "eps_primal_inf": "positive",
                   "eps_dual_inf": "positive", "max_iter": "positive_int", "max_iter_in": "positive_int",
                   "time_limit": "time"}
    session_class = ProxQPSession
    presolve_default = True

    def _known_options(self):
        import proxsuite

        return attribute_names(proxsuite.proxqp.dense.QP(1, 0, 0).settings) | {"time_limit"}
