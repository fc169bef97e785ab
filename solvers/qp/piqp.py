"""PIQP (proximal interior point, dense interface) behind the workbench QP interface."""

from __future__ import annotations

import functools
from time import perf_counter

import numpy as np

from solvers.qp._base import (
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

#: PIQP's status names -> (Status, info).
STATUS = {
    "PIQP_SOLVED": (SOLVED, None),
    "PIQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
    "PIQP_DUAL_INFEASIBLE": (INFEASIBLE, DUAL),
    "PIQP_MAX_ITER_REACHED": (MAX_ITER, None),
}


@functools.cache
def status_map() -> dict:
    """:data:`STATUS` keyed by the int values of PIQP's status members (hashing a pybind11 enum
    member costs 0.15 us, its ``.value`` 0.07)."""
    import piqp

    return keyed_status_map(STATUS, lambda name: getattr(piqp.Status, name).value)


class PIQPSession(NativeSession):
    """PIQP's DenseSolver on ``A_eq x = b_eq, G x <= h_u, x_l <= x <= x_u``. Rows of A_in with
    ``b_in = +inf`` are left out (PIQP warns about them); if that set changes the solver is rebuilt."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import piqp

        self._status_map = status_map()
        self.solver = piqp.DenseSolver()
        for key, value in options.items():
            setattr(self.solver.settings, key, value)
        self._setup(qp)

    def _setup(self, qp):
        self._keep = np.isfinite(qp.b_in)
        G = np.asfortranarray(qp.A_in[self._keep]) if self._keep.any() else None
        h = qp.b_in[self._keep] if self._keep.any() else None
        A = np.asfortranarray(qp.A_eq) if qp.n_eq else None
        b = qp.b_eq if qp.n_eq else None
        self.solver.setup(qp.H.T, qp.g, A, b, G, None, h, qp.lb, qp.ub)
        self._has_eq, self._has_in = b is not None, h is not None
        # PIQP's result, its info and x, fetched once per setup: pybind11 returns views of the
        # solver's own memory, which later solves overwrite in place (x keeps its size n), and each
        # fetch builds a new wrapper (~0.35 us of a solve at n = 10 for ``result.info`` and ``result.x``)
        result = self._result = self.solver.result
        self._info, self._x = result.info, result.x

    # PIQP's update(P, c, A, b, G, h_l, h_u, x_l, x_u), positional (keywords cost ~0.7 us more); None = unchanged
    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ:
            if self._has_eq:
                self.solver.update(None, None, None, qp.b_eq)
            return
        if changed is ONLY_G:
            self.solver.update(None, qp.g)
            return
        if "b_in" in changed and not np.array_equal(np.isfinite(qp.b_in), self._keep):
            self._setup(qp)
            return
        has_eq, has_in = self._has_eq, self._has_in
        self.solver.update(
            qp.H.T if "H" in changed else None,  # symmetric: H' is the F-contiguous view PIQP wants
            qp.g if "g" in changed else None,
            np.asfortranarray(qp.A_eq) if has_eq and "A_eq" in changed else None,
            qp.b_eq if has_eq and "b_eq" in changed else None,
            np.asfortranarray(qp.A_in[self._keep]) if has_in and "A_in" in changed else None,
            None,
            qp.b_in[self._keep] if has_in and "b_in" in changed else None,
            qp.lb if "lb" in changed else None,
            qp.ub if "ub" in changed else None)

    def solve(self):
        start = perf_counter()
        code = self.solver.solve().value
        solve_time = perf_counter() - start
        status, _ = self._status_map.get(code, FAILED)
        if status is SOLVED:  # self._x is PIQP's own memory, overwritten by the next solve
            return solved(self._x.copy(), self._info.iter, solve_time, self.name, self._result, self.qp)
        return failed_solution(self._x, code, self._status_map, self._info.iter, solve_time, 0.0, self.name,
                               self._result, self.qp)


class PIQPBackend(BackendBase):
    """PIQP (proximal interior point), dense interface ``piqp.DenseSolver``.

    Defaults: ``eps_abs = eps_duality_gap_abs = 1e-10``, ``eps_rel = eps_duality_gap_rel = 1e-12``
    (PIQP's 1e-8 / 1e-9 leave errors of ~6e-6 in x on (6.1) with cond(H) ~ 1e3), ``verbose = False``,
    ``compute_timings = False``.
    Options: the attributes of ``piqp.Settings`` (tolerances and max_iter checked). PIQP has no
    time limit of its own: an interior-point method, bounded by ``max_iter`` (PIQP's default 250).
    """

    name, module, distribution = "piqp", "piqp", "piqp"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-10, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-12,
                "verbose": False, "compute_timings": False}
    value_rules = {"eps_abs": "positive", "eps_rel": "nonnegative", "eps_duality_gap_abs": "positive",
                   "eps_duality_gap_rel": "nonnegative", "eps_primal_inf": "positive", "eps_dual_inf": "positive",
                   "max_iter": "positive_int"}
    session_class = PIQPSession

    def _known_options(self):
        import piqp

        return attribute_names(piqp.DenseSolver().settings)
