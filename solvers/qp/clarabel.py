"""Clarabel (interior point, sparse; native API) behind the workbench QP interface."""

from __future__ import annotations

import functools
from time import perf_counter

import numpy as np

from solvers.qp._base import (
    DEFAULT_TIME_LIMIT,
    DUAL,
    FAILED,
    INFEASIBLE,
    MAX_ITER,
    ONLY_B_EQ,
    ONLY_G,
    SOLVED,
    BackendBase,
    NativeSession,
    attribute_names,
    failed_solution,
    keyed_status_map,
    solved,
)
from workbench.qp import Capabilities

#: Clarabel's status names -> (Status, info); "AlmostSolved" (only the reduced tolerances met) is
#: not listed, hence a numerical error.
STATUS = {
    "Solved": (SOLVED, None),
    "PrimalInfeasible": (INFEASIBLE, None),
    "AlmostPrimalInfeasible": (INFEASIBLE, None),
    "DualInfeasible": (INFEASIBLE, DUAL),
    "AlmostDualInfeasible": (INFEASIBLE, DUAL),
    "MaxIterations": (MAX_ITER, None),
    "MaxTime": (MAX_ITER, None),
}


@functools.cache
def status_map() -> dict:
    """:data:`STATUS` keyed by Clarabel's SolverStatus members (hashing a member is cheaper than
    asking its name on every solve)."""
    import clarabel

    return keyed_status_map(STATUS, lambda name: getattr(clarabel.SolverStatus, name))


class ClarabelSession(NativeSession):
    """Clarabel's ``DefaultSolver`` on ``[A_eq; A_in; I; -I] x + s = [b_eq; b_in; ub; -lb]``,
    s in {0} x R+ (rows with infinite right-hand side left out). An update of b_eq or g alone goes
    through Clarabel's data update (``solver.update(b=...)`` / ``update(q=...)``, ~2 us instead of
    ~140 us for a new solver at n = 10) when Clarabel allows one (not after its presolve removed
    rows: those with |b| >= ``presolve_infbound``, 1e20); any other update builds a new solver. An
    interior-point method: every solve starts cold."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import clarabel

        self._clarabel = clarabel
        self._status_map = status_map()
        self._settings = clarabel.DefaultSettings()
        for key, value in options.items():
            setattr(self._settings, key, value)
        self._new_solver(qp)

    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ and self._updatable:
            self._b_eq[...] = qp.b_eq
            self.solver.update(b=self._b)
        elif changed is ONLY_G and self._updatable:
            self.solver.update(q=qp.g)
        else:
            self._new_solver(qp)

    def _new_solver(self, qp):
        import scipy.sparse as sp

        clarabel = self._clarabel
        fin_in, fin_ub, fin_lb = np.isfinite(qp.b_in), np.isfinite(qp.ub), np.isfinite(qp.lb)
        eye = np.eye(qp.n)
        A = np.vstack([qp.A_eq, qp.A_in[fin_in], eye[fin_ub], -eye[fin_lb]])
        b = np.concatenate([qp.b_eq, qp.b_in[fin_in], qp.ub[fin_ub], -qp.lb[fin_lb]])
        cones = []
        if qp.n_eq:
            cones.append(clarabel.ZeroConeT(qp.n_eq))
        if A.shape[0] > qp.n_eq:
            cones.append(clarabel.NonnegativeConeT(A.shape[0] - qp.n_eq))
        P = sp.csc_matrix(np.triu(qp.H))  # dense -> CSC directly (scipy's sparse triu costs ~50 us)
        self.solver = clarabel.DefaultSolver(P, qp.g, sp.csc_matrix(A), b, cones, self._settings)
        self._b, self._b_eq = b, b[:qp.n_eq]  # the view that b_eq updates overwrite
        self._updatable = self.solver.is_data_update_allowed()

    def solve(self):
        start = perf_counter()
        sol = self.solver.solve()
        solve_time = perf_counter() - start
        status, _ = self._status_map.get(sol.status, FAILED)
        if status is SOLVED:  # sol.x is a new list at every access: one array of it
            return solved(np.array(sol.x), sol.iterations, solve_time, self.name, sol, self.qp)
        return failed_solution(sol.x, sol.status, self._status_map, sol.iterations, solve_time, 0.0, self.name, sol,
                               self.qp)


class ClarabelBackend(BackendBase):
    """Clarabel (interior point, sparse), native API ``clarabel.DefaultSolver``.

    Defaults: ``tol_gap_abs = tol_gap_rel = 1e-12``, ``tol_feas = 1e-10`` (the default gaps 1e-8 leave
    errors of ~1e-6 in x on (6.1) with cond(H) ~ 1e3), ``direct_solve_method = "qdldl"``
    (the automatic choice can be 4x slower), ``verbose = False``, ``time_limit = 10`` s. "AlmostSolved"
    (only the reduced tolerances met) -> numerical_error. Options: the attributes of ``clarabel.DefaultSettings``.
    """

    name, module, distribution = "clarabel", "clarabel", "clarabel"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=False, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-10, "direct_solve_method": "qdldl",
                "verbose": False, "time_limit": DEFAULT_TIME_LIMIT}
    value_rules = {"tol_gap_abs": "positive", "tol_gap_rel": "positive", "tol_feas": "positive",
                   "max_iter": "positive_int", "time_limit": "time"}
    session_class = ClarabelSession
    presolve_default = True

    def _known_options(self):
        import clarabel

        return attribute_names(clarabel.DefaultSettings())
