"""DAQP (dual active set) behind the workbench QP interface."""

from __future__ import annotations

from time import perf_counter
from typing import Any

import numpy as np

from solvers.qp._base import (
    DEFAULT_TIME_LIMIT,
    DUAL,
    INFEASIBLE,
    MATRICES,
    MAX_ITER,
    NUMERICAL_ERROR,
    ONLY_B_EQ,
    ONLY_G,
    RHS,
    BackendBase,
    NativeSession,
    failed_solution,
    solved,
)
from workbench.qp import QP, Capabilities, Solution

#: DAQP's exitflags other than the solved ones (> 0) -> (Status, info); any other is a numerical error.
STATUS = {-1: (INFEASIBLE, None), -3: (INFEASIBLE, DUAL), -4: (MAX_ITER, None)}
EQUALITY_SENSE = 5  # ACTIVE + IMMUTABLE in DAQP's sense flags


def session_arrays(qp: QP, min_rows: int):
    """DAQP's ``A`` (at least ``min_rows`` rows: zero rows with infinite bounds pad it), ``bupper``,
    ``blower`` and ``sense`` for ``blower <= [x; A_eq x; A_in x] <= bupper`` (the first n rows are
    simple bounds, the A_eq rows equalities)."""
    n, ne, ni = qp.n, qp.n_eq, qp.n_in
    rows = max(ne + ni, min_rows)
    A = np.zeros((rows, n))
    A[:ne], A[ne:ne + ni] = qp.A_eq, qp.A_in
    bu, bl = np.full(n + rows, np.inf), np.full(n + rows, -np.inf)
    bu[:n], bl[:n] = qp.ub, qp.lb
    bu[n:n + ne] = bl[n:n + ne] = qp.b_eq
    bu[n + ne:n + ne + ni] = qp.b_in
    sense = np.zeros(n + rows, dtype=np.int32)
    sense[n:n + ne] = EQUALITY_SENSE
    return A, bu, bl, sense


_SENSE: dict[tuple[int, int, int], np.ndarray] = {}  # (n, n_eq, n_in) -> sense flags


def oneshot_arrays(qp: QP):
    """:func:`session_arrays` without padding, built by concatenation (the one-shot hot path: ~1.5 us
    instead of ~4 at n = 10); A is ``qp.A_eq`` or ``qp.A_in`` itself when the other is empty
    (``daqp.solve`` does not write its inputs)."""
    n, ne, ni = qp.n, qp.A_eq.shape[0], qp.A_in.shape[0]
    sense = _SENSE.get((n, ne, ni))
    if sense is None:
        sense = _SENSE[(n, ne, ni)] = np.zeros(n + ne + ni, dtype=np.int32)
        sense[n:n + ne] = EQUALITY_SENSE
    if not ni:
        return qp.A_eq, np.concatenate((qp.ub, qp.b_eq)), np.concatenate((qp.lb, qp.b_eq)), sense.copy()
    A = qp.A_in if not ne else np.concatenate((qp.A_eq, qp.A_in))
    bl = np.concatenate((qp.lb, qp.b_eq, np.full(ni, -np.inf)))
    return A, np.concatenate((qp.ub, qp.b_eq, qp.b_in)), bl, sense.copy()


def _solution(name: str, qp: QP, result, solve_time: float, setup_time: float) -> Solution:
    """The Solution of DAQP's return value ``(x, fval, exitflag, info)``."""
    x, _, exitflag, info = result
    if exitflag > 0:  # the hot path: x as returned (a new array per solve), no status lookup
        sol = solved(x, info["iterations"], solve_time, name, result, qp)
        sol.setup_time = setup_time
        return sol
    return failed_solution(x, exitflag, STATUS, info["iterations"], solve_time, setup_time, name, result, qp)


class DAQPSession(NativeSession):
    """DAQP's ``Model`` (see :func:`session_arrays`). A problem without linear constraints gets one
    zero row with infinite bounds, because ``Model.update`` raises IndexError on a 0-row matrix."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import daqp

        self._A, self._bu, self._bl, sense = session_arrays(qp, 1)
        n, ne, ni = qp.n, qp.n_eq, qp.n_in
        # views of the blocks that updates overwrite (no index arithmetic on the hot path)
        self._bu_x, self._bl_x = self._bu[:n], self._bl[:n]
        self._bu_eq, self._bl_eq = self._bu[n:n + ne], self._bl[n:n + ne]
        self._bu_in = self._bu[n + ne:n + ne + ni]
        self._A_eq, self._A_in = self._A[:ne], self._A[ne:ne + ni]
        self.model = daqp.Model()
        if options:
            self.model.settings = options
        exitflag = self.model.setup(qp.H, qp.g, self._A, self._bu, self._bl, sense,
                                    **({} if warm_start is None else {"primal_start": warm_start}))[0]
        self._setup_flag = exitflag  # < 0: setup failed (e.g. H not positive definite)

    # Model.update(H, f, A, bupper, blower), positional: cheaper than keywords; None = unchanged
    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ:
            self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
            flag = self.model.update(None, None, None, self._bu, self._bl)
        elif changed is ONLY_G:
            flag = self.model.update(None, qp.g, None, None, None)
        else:
            flag = self.model.update(qp.H if "H" in changed else None, qp.g if "g" in changed else None,
                                     self._matrix(qp, changed), *self._bounds(qp, changed))
        if flag < 0:
            self._setup_flag = flag

    def _matrix(self, qp, changed):
        """DAQP's A with the changed matrices written, or None if none changed."""
        if changed.isdisjoint(MATRICES):
            return None
        self._A_eq[...], self._A_in[...] = qp.A_eq, qp.A_in
        return self._A

    def _bounds(self, qp, changed):
        """DAQP's (bupper, blower) with the changed right-hand sides written, or (None, None)."""
        if changed.isdisjoint(RHS):
            return None, None
        if "b_eq" in changed:
            self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
        if "b_in" in changed:
            self._bu_in[...] = qp.b_in
        if "ub" in changed:
            self._bu_x[...] = qp.ub
        if "lb" in changed:
            self._bl_x[...] = qp.lb
        return self._bu, self._bl

    def solve(self):
        if self._setup_flag < 0:
            return Solution(None, NUMERICAL_ERROR, 0, 0.0, 0.0, self.name, (None, None, self._setup_flag, {}),
                            qp=self.qp)
        start = perf_counter()
        result = self.model.solve()
        solve_time = perf_counter() - start
        x, _, exitflag, info = result
        if exitflag > 0:  # the hot path (a closed loop's step): no setup time to set, no status lookup
            return solved(x, info["iterations"], solve_time, self.name, result, self.qp)
        return failed_solution(x, exitflag, STATUS, info["iterations"], solve_time, 0.0, self.name, result, self.qp)


class DAQPBackend(BackendBase):
    """DAQP (dual active set), ``daqp.Model``.

    Defaults: DAQP's own (primal_tol 1e-6 on the constraints, exact active-set solution otherwise)
    and ``time_limit = 10`` s. Options: the keys of ``daqp.Model().settings`` (tolerances, iter_limit
    and time_limit checked: DAQP itself accepts negative ones). exitflag > 0 -> solved, -1 -> infeasible,
    -3 (unbounded) -> infeasible (dual), -4 -> max_iter, other -> numerical_error.
    ``Solution.raw`` is DAQP's own return value ``(x, fval, exitflag, info)`` (kept as returned:
    adding the exitflag to its 5-key info dict made the dict grow, ~0.2 us of a session solve).
    """

    name, module, distribution = "daqp", "daqp", "daqp"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=True, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults: dict[str, Any] = {"time_limit": DEFAULT_TIME_LIMIT}
    value_rules = {"primal_tol": "positive", "dual_tol": "positive", "zero_tol": "positive", "pivot_tol": "positive",
                   "progress_tol": "positive", "iter_limit": "positive_int", "time_limit": "time"}
    session_class = DAQPSession

    def solve(self, qp, warm_start=None, **options):
        """One shot through ``daqp.solve`` (setup and solve in one C call, no Model object)."""
        import daqp

        settings = self.options(options)
        start = perf_counter()
        A, bu, bl, sense = oneshot_arrays(qp)
        setup_time = perf_counter() - start
        start = perf_counter()
        result = daqp.solve(qp.H, qp.g, A, bu, bl, sense, primal_start=warm_start, **settings)
        return _solution(self.name, qp, result, perf_counter() - start, setup_time)

    def _known_options(self):
        import daqp

        return frozenset(daqp.Model().settings)
