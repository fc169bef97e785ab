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
    jacobi_scaling,
    scaled_hessian,
    solved,
)
from workbench.qp import QP, RESIDUAL_TOL, Capabilities, Solution, checked
from workbench.qp_fastpath import TwoSidedData, two_sided_check

#: DAQP's exitflags other than the solved ones (> 0) -> (Status, info); any other is a numerical error.
STATUS = {-1: (INFEASIBLE, None), -3: (INFEASIBLE, DUAL), -4: (MAX_ITER, None)}
EQUALITY_SENSE = 5  # ACTIVE + IMMUTABLE in DAQP's sense flags
#: :func:`workbench.qp_fastpath.two_sided_check`, fetched by the first session (not at import)
_CHECK: Any = None


def session_arrays(qp: QP, min_rows: int):
    """DAQP's ``A`` (at least ``min_rows`` rows: zero rows with infinite bounds pad it), ``bupper``,
    ``blower`` and ``sense`` for ``blower <= [x; A_eq x; A_in x] <= bupper`` (the first n rows are
    simple bounds, the A_eq rows equalities), and the :class:`workbench.qp_fastpath.TwoSidedData`
    whose views A, bupper and blower are."""
    n, ne, ni = qp.n, qp.n_eq, qp.n_in
    rows = max(ne + ni, min_rows)
    data = TwoSidedData(n, rows)
    A, bu, bl = data.A, data.upper, data.lower
    A[:ne], A[ne:ne + ni] = qp.A_eq, qp.A_in
    bu[:], bl[:] = np.inf, -np.inf
    bu[:n], bl[:n] = qp.ub, qp.lb
    bu[n:n + ne] = bl[n:n + ne] = qp.b_eq
    bu[n + ne:n + ne + ni] = qp.b_in
    sense = np.zeros(n + rows, dtype=np.int32)
    sense[n:n + ne] = EQUALITY_SENSE
    return A, bu, bl, sense, data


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


def scaled_arrays(qp: QP, d: np.ndarray, A, bu, bl):
    """DAQP's (H, g, A, bupper, blower) in the Jacobi-scaled variables y = x / d (see
    :func:`solvers.qp._base.jacobi_scaling`): new arrays, the rows' bounds unchanged."""
    n = qp.n
    bu, bl = bu.copy(), bl.copy()
    bu[:n], bl[:n] = qp.ub / d, qp.lb / d
    return scaled_hessian(qp.H, d), qp.g * d, A * d, bu, bl


def _solution(name: str, qp: QP, result, solve_time: float, setup_time: float, d=None) -> Solution:
    """The Solution of DAQP's return value ``(x, fval, exitflag, info)`` (x = d y if solved in y = x / d)."""
    x, _, exitflag, info = result
    if d is not None and x is not None:
        x = x * d
    if exitflag > 0:  # the hot path: x as returned (a new array per solve), no status lookup
        sol = solved(x, info["iterations"], solve_time, name, result, qp)
        sol.setup_time = setup_time
        return sol
    return failed_solution(x, exitflag, STATUS, info["iterations"], solve_time, setup_time, name, result, qp)


class DAQPSession(NativeSession):
    """DAQP's ``Model`` (see :func:`session_arrays`). A problem without linear constraints gets one
    zero row with infinite bounds, because ``Model.update`` raises IndexError on a 0-row matrix.

    A badly scaled H (see :func:`solvers.qp._base.jacobi_scaling`) is solved in y = x / d, decided
    when the session is made and again only when an update changes H: DAQP then holds dHd, d g, the
    matrices' columns times d and the simple bounds divided by d; b_eq and b_in are unchanged, so
    the closed loop's update of b_eq costs the same scaled or not.

    DAQP's arrays are the views of one :class:`workbench.qp_fastpath.TwoSidedData`, so that
    :meth:`checked_solve` (QPSolver's solve of this session) checks a solved x against the data
    DAQP was given with one compiled call."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        global _CHECK
        if _CHECK is None:
            _CHECK = two_sided_check()
        self._setup(qp, warm_start)

    def _setup(self, qp, warm_start):
        """Build DAQP's arrays (scaled if H is badly scaled) and a model set up with them."""
        import daqp

        self.model = daqp.Model()
        if self.options:
            self.model.settings = self.options
        self._A, self._bu, self._bl, sense, self._data = session_arrays(qp, 1)
        self._check_address = self._data.address  # read by checked_solve at every step
        self._d = d = jacobi_scaling(qp.H)
        H, g = qp.H, qp.g
        if d is not None:
            H, g, self._A, self._bu, self._bl = scaled_arrays(qp, d, self._A, self._bu, self._bl)
            warm_start = None if warm_start is None else warm_start / d
        n, ne, ni = qp.n, qp.n_eq, qp.n_in
        # views of the blocks that updates overwrite (no index arithmetic on the hot path)
        self._bu_x, self._bl_x = self._bu[:n], self._bl[:n]
        self._bu_eq, self._bl_eq = self._bu[n:n + ne], self._bl[n:n + ne]
        self._bu_in = self._bu[n + ne:n + ne + ni]
        self._A_eq, self._A_in = self._A[:ne], self._A[ne:ne + ni]
        exitflag = self.model.setup(H, g, self._A, self._bu, self._bl, sense,
                                    **({} if warm_start is None else {"primal_start": warm_start}))[0]
        self._setup_flag = exitflag  # < 0: setup failed (e.g. H not positive definite)

    # Model.update(H, f, A, bupper, blower), positional: cheaper than keywords; None = unchanged
    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ:
            self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
            flag = self.model.update(None, None, None, self._bu, self._bl)
        elif changed is ONLY_G:
            flag = self.model.update(None, qp.g if self._d is None else qp.g * self._d, None, None, None)
        elif "H" in changed and (self._d is not None or jacobi_scaling(qp.H) is not None):
            self._setup(qp, None)  # the scaling decided anew: every field changes in y = x / d
            return
        else:
            flag = self.model.update(qp.H if "H" in changed else None, self._gradient(qp, changed),
                                     self._matrix(qp, changed), *self._bounds(qp, changed))
        if flag < 0:
            self._setup_flag = flag

    def _gradient(self, qp, changed):
        """DAQP's (scaled) g if it changed, else None."""
        if "g" not in changed:
            return None
        return qp.g if self._d is None else qp.g * self._d

    def _matrix(self, qp, changed):
        """DAQP's A with the changed matrices written (columns scaled), or None if none changed."""
        if changed.isdisjoint(MATRICES):
            return None
        self._A_eq[...], self._A_in[...] = qp.A_eq, qp.A_in
        if self._d is not None:
            self._A *= self._d
        return self._A

    def _bounds(self, qp, changed):
        """DAQP's (bupper, blower) with the changed right-hand sides written, or (None, None)."""
        if changed.isdisjoint(RHS):
            return None, None
        if "b_eq" in changed:
            self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
        if "b_in" in changed:
            self._bu_in[...] = qp.b_in
        d = 1.0 if self._d is None else self._d
        if "ub" in changed:
            self._bu_x[...] = qp.ub / d
        if "lb" in changed:
            self._bl_x[...] = qp.lb / d
        return self._bu, self._bl

    def solve(self):
        if self._setup_flag < 0:
            return Solution(None, NUMERICAL_ERROR, 0, 0.0, 0.0, self.name, (None, None, self._setup_flag, {}),
                            qp=self.qp)
        start = perf_counter()
        result = self.model.solve()
        solve_time = perf_counter() - start
        x, _, exitflag, info = result
        if self._d is not None and x is not None:
            x = x * self._d
        if exitflag > 0:  # the hot path (a closed loop's step): no setup time to set, no status lookup
            return solved(x, info["iterations"], solve_time, self.name, result, self.qp)
        return failed_solution(x, exitflag, STATUS, info["iterations"], solve_time, 0.0, self.name, result, self.qp)


    def checked_solve(self):
        """:meth:`solve` and then the interface's check of :func:`workbench.qp.checked`, in one
        call: ``QPSolver.solve`` of a DAQP session (a closed loop's step). A solved x (a new 1-D
        float64 array, as the compiled check needs) is accepted by
        :func:`workbench.qp_fastpath.two_sided_check` on DAQP's own arrays, the same numbers as the
        plain check; whatever it does not accept, and every other case (scaled, failed), goes
        through ``checked`` itself."""
        if self._setup_flag < 0 or self._d is not None:
            return checked(self.solve(), self.qp)
        start = perf_counter()
        result = self.model.solve()
        solve_time = perf_counter() - start
        x, _, exitflag, info = result
        if exitflag > 0:
            sol = solved(x, info["iterations"], solve_time, self.name, result, self.qp)
            if _CHECK(self._check_address, x) <= RESIDUAL_TOL:
                return sol
            return checked(sol, self.qp)
        return checked(failed_solution(x, exitflag, STATUS, info["iterations"], solve_time, 0.0, self.name, result,
                                       self.qp), self.qp)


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
        H, g, d = qp.H, qp.g, jacobi_scaling(qp.H)
        if d is not None:
            H, g, A, bu, bl = scaled_arrays(qp, d, A, bu, bl)
            warm_start = None if warm_start is None else warm_start / d
        setup_time = perf_counter() - start
        start = perf_counter()
        result = daqp.solve(H, g, A, bu, bl, sense, primal_start=warm_start, **settings)
        return _solution(self.name, qp, result, perf_counter() - start, setup_time, d)

    def _known_options(self):
        import daqp

        return frozenset(daqp.Model().settings)
