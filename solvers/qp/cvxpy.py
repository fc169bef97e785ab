"""cvxpy (any installed solver, through problem compilation) behind the workbench QP interface."""

from __future__ import annotations

from time import perf_counter
from typing import Any

import numpy as np

from solvers.qp._base import (
    DUAL,
    INFEASIBLE,
    MAX_ITER,
    NUMERICAL_ERROR,
    SOLVED,
    BackendBase,
    NativeSession,
    solution_x,
)
from workbench.qp import Capabilities, Solution, get_backend

#: Tight defaults for the solvers cvxpy may pick (names as in cvxpy.installed_solvers()).
CVXPY_DEFAULTS: dict[str, dict[str, Any]] = {
    "OSQP": {"eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True, "max_iter": 200000},
    "CLARABEL": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-10},
    "PIQP": {"eps_abs": 1e-10, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-12},
    "PROXQP": {"eps_abs": 1e-7, "eps_rel": 0.0, "check_duality_gap": True},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000},
}

#: Keyword arguments of cvxpy's Problem.solve itself (not solver settings).
SOLVE_KEYWORDS = frozenset({"verbose", "warm_start", "ignore_dpp", "canon_backend", "enforce_dpp"})

#: cvxpy solvers that the workbench also drives natively (as the lower-case name): that backend's
#: option list is the solver's settings, which cvxpy passes through under the same names.
NATIVE_BACKENDS = frozenset({"OSQP", "CLARABEL", "PIQP", "PROXQP", "DAQP"})

STATUS = {
    "optimal": (SOLVED, None),
    "infeasible": (INFEASIBLE, None),
    "infeasible_inaccurate": (INFEASIBLE, None),
    "unbounded": (INFEASIBLE, DUAL),
    "unbounded_inaccurate": (INFEASIBLE, DUAL),
    "user_limit": (MAX_ITER, None),
}


class CvxpySession(NativeSession):
    """The QP as a cvxpy Problem (infinite rows left out), solved by the backend's ``solver_name``."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import cvxpy as cp

        self._cp = cp
        self._solver_name = backend.solver_name
        x = self._x = cp.Variable(qp.n)
        fin_in, fin_ub, fin_lb = np.isfinite(qp.b_in), np.isfinite(qp.ub), np.isfinite(qp.lb)
        constraints = []
        if qp.n_eq:
            constraints.append(qp.A_eq @ x == qp.b_eq)
        if fin_in.any():
            constraints.append(qp.A_in[fin_in] @ x <= qp.b_in[fin_in])
        # all bounds finite (the common case): x itself, not an index of it (cvxpy compiles an
        # index expression ~10 % slower: measured ~0.5 ms of a ~4.5 ms solve at n = 10)
        if fin_ub.all():
            constraints.append(x <= qp.ub)
        elif fin_ub.any():
            constraints.append(x[np.flatnonzero(fin_ub)] <= qp.ub[fin_ub])
        if fin_lb.all():
            constraints.append(x >= qp.lb)
        elif fin_lb.any():
            constraints.append(x[np.flatnonzero(fin_lb)] >= qp.lb[fin_lb])
        objective = cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(qp.H)) + qp.g @ x)
        self.problem = cp.Problem(objective, constraints)

    def solve(self):
        start = perf_counter()
        try:
            self.problem.solve(solver=self._solver_name, **self.options)
        except self._cp.error.SolverError as exc:
            return Solution(None, NUMERICAL_ERROR, -1, perf_counter() - start, 0.0, self.name, str(exc), qp=self.qp)
        solve_time = perf_counter() - start
        status, info = STATUS.get(self.problem.status, (NUMERICAL_ERROR, None))
        iterations = self.problem.solver_stats.num_iters
        x = solution_x(self._x.value, status, copy=True) if status is SOLVED else None
        return Solution(x, status, -1 if iterations is None else iterations, solve_time, 0.0, self.name,
                        self.problem.solver_stats, info, qp=self.qp)


class CvxpyBackend(BackendBase):
    """cvxpy, as "cvxpy" (the solver cvxpy itself picks for a QP: the first installed one of its
    ``QP_SOLVERS`` list) or "cvxpy:NAME" (any installed solver, via :meth:`variant`).

    Defaults: the tight settings of :data:`CVXPY_DEFAULTS` for the chosen solver. Options:
    :data:`SOLVE_KEYWORDS` and the solver's settings, checked against the option list of the
    workbench's own backend of that solver (:data:`NATIVE_BACKENDS`); for a solver without one
    (SCS, HiGHS, ...) only the names of its defaults are accepted besides the solve keywords. Any other
    name raises UnknownOptionError before cvxpy is called. "optimal_inaccurate" -> numerical_error.
    Costs >= 1 ms per solve (problem compilation): for references and LPs, not for timing comparisons.
    """

    module, distribution = "cvxpy", "cvxpy"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=False, hot_start=False, data_update=False,
                                infeasibility_detection=True)
    session_class = CvxpySession
    native_session = False

    def __init__(self, solver: str | None = None) -> None:
        self._solver = None if solver is None else solver.upper()
        self.name = "cvxpy" if solver is None else f"cvxpy:{self._solver}"

    @property
    def solver_name(self) -> str:
        """The cvxpy solver this backend uses (cvxpy.installed_solvers() takes milliseconds: asked once)."""
        if self._solver is None:
            import cvxpy as cp
            from cvxpy.reductions.solvers.defines import QP_SOLVERS

            installed = cp.installed_solvers()
            self._solver = next((s for s in QP_SOLVERS if s in installed), "CLARABEL")
        return self._solver

    @property
    def defaults(self) -> dict:  # type: ignore[override]
        return CVXPY_DEFAULTS.get(self.solver_name, {})

    def _known_options(self) -> frozenset[str]:
        names = SOLVE_KEYWORDS | set(self.defaults)
        if self.solver_name in NATIVE_BACKENDS:
            names |= get_backend(self.solver_name.lower()).known_options()
        return frozenset(names)

    def variant(self, name: str) -> CvxpyBackend:
        return CvxpyBackend(name)

    def variants(self) -> list[str]:
        """The solver names usable as "cvxpy:NAME" here."""
        import cvxpy as cp

        return list(cp.installed_solvers())

    def version(self) -> str:
        return f"{super().version()} ({self.solver_name})"

    def _check_available(self):
        ok, why = super()._check_available()
        if not ok:
            return ok, why
        import cvxpy as cp

        if self.solver_name not in cp.installed_solvers():
            return False, f"cvxpy solver {self.solver_name!r} is not installed; installed: {cp.installed_solvers()}"
        return True, ""
