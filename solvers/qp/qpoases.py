"""qpOASES (online active set) through CasADi's conic interface, behind the workbench QP interface."""

from __future__ import annotations

import contextlib
import io
from time import perf_counter

import numpy as np

from solvers.qp._base import (
    DEFAULT_TIME_LIMIT,
    INFEASIBLE,
    MAX_ITER,
    NUMERICAL_ERROR,
    SOLVED,
    BackendBase,
    NativeSession,
)
from workbench.qp import Capabilities, Solution

#: qpOASES reports its status as a message (CasADi's unified status is UNKNOWN on infeasible
#: problems). A message starting with SUCCESS is "solved"; else the first of STATUS_PHRASES found in
#: the lower-cased message decides, and none found is a numerical error.
SUCCESS = "successful return"
STATUS_PHRASES = (
    ("infeasib", INFEASIBLE),
    ("unbounded", INFEASIBLE),
    ("maximum number of working set", MAX_ITER),
    ("nwsr", MAX_ITER),
)


def silenced(call):
    """Run ``call()`` with standard output discarded: qpOASES prints its licence banner whenever
    CasADi allocates a memory for it (Function construction, ``buffer()``), and no option turns
    that off. CasADi routes its plugins' output to Python's ``sys.stdout``, so swapping that is enough."""
    with contextlib.redirect_stdout(io.StringIO()):
        return call()


class QPOASESSession(NativeSession):
    """qpOASES (CasADi ``conic(..., "qpoases")``) evaluated through ``Function.buffer()`` on
    preallocated arrays, so a call costs well under a microsecond of CasADi overhead. The buffers
    keep one qpOASES memory, so every solve after the first is a hot start of the last active set.

    Linear constraints are ``lba <= [A_eq; A_in] x <= uba`` (equalities as lba = uba). A problem
    without any gets one zero row with infinite bounds, because CasADi's qpOASES does not hot-start
    a problem without linear constraints.
    """

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import casadi

        n, ne, ni = qp.n, qp.n_eq, qp.n_in
        self._nc = nc = max(ne + ni, 1)
        sparsity = {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(nc, n)}
        self.function = silenced(lambda: casadi.conic("qpoases", "qpoases", sparsity, options))
        self._h = np.empty(n * n)
        self._a = np.zeros((n, nc))  # column-major storage of the (nc, n) matrix
        self._lba, self._uba = np.full(nc, -np.inf), np.full(nc, np.inf)
        self._args = {"h": self._h, "g": qp.g.copy(), "a": self._a, "lba": self._lba, "uba": self._uba,
                      "lbx": qp.lb.copy(), "ubx": qp.ub.copy(), "x0": np.zeros(n) if warm_start is None else
                      warm_start.copy(), "lam_x0": np.zeros(n), "lam_a0": np.zeros(nc), "q": np.zeros(0),
                      "p": np.zeros(0)}
        # views of the blocks that updates overwrite (no index arithmetic on the hot path)
        self._g, self._lbx, self._ubx = self._args["g"], self._args["lbx"], self._args["ubx"]
        self._a_eq, self._a_in = self._a[:, :ne], self._a[:, ne:ne + ni]
        self._lba_eq, self._uba_eq, self._uba_in = self._lba[:ne], self._uba[:ne], self._uba[ne:ne + ni]
        self.update(qp, frozenset(("H", "A_eq", "A_in", "b_eq", "b_in")))
        self._x = np.zeros(n)
        # the buffers write into these arrays: they must live as long as the session
        self._results = results = {"x": self._x, "cost": np.zeros(1), "lam_a": np.zeros(nc), "lam_x": np.zeros(n)}
        self._buffer, self._evaluate = silenced(self.function.buffer)
        for i, name in enumerate(self.function.name_in()):
            self._buffer.set_arg(i, memoryview(self._args[name]))
        for i, name in enumerate(self.function.name_out()):
            self._buffer.set_res(i, memoryview(results[name]))

    def update(self, qp, changed):
        """Writes the changed fields into the buffers' arrays (one path: each is a block copy)."""
        self.qp = qp
        if "H" in changed:
            self._h[...] = qp.H.ravel()  # symmetric: row- and column-major agree
        if "g" in changed:
            self._g[...] = qp.g
        if "A_eq" in changed:
            self._a_eq[...] = qp.A_eq.T
        if "A_in" in changed:
            self._a_in[...] = qp.A_in.T
        if "b_eq" in changed:
            self._lba_eq[...] = self._uba_eq[...] = qp.b_eq
        if "b_in" in changed:
            self._uba_in[...] = qp.b_in
        if "lb" in changed:
            self._lbx[...] = qp.lb
        if "ub" in changed:
            self._ubx[...] = qp.ub

    def solve(self):
        start = perf_counter()
        self._evaluate()
        solve_time = perf_counter() - start
        stats = self._buffer.stats()
        status = self._status(stats["return_status"])
        return Solution(self._x.copy(), status, stats.get("iter_count", -1), solve_time, 0.0, self.name,
                        stats, qp=self.qp)

    def _status(self, message: str):
        """The Status of qpOASES' return message (a "successful return" is then checked by the
        interface, like every backend's "solved": workbench.qp.checked)."""
        text = message.lower()
        if text.startswith(SUCCESS):
            return SOLVED
        return next((mapped for phrase, mapped in STATUS_PHRASES if phrase in text), NUMERICAL_ERROR)


class QPOASESBackend(BackendBase):
    """qpOASES (online active set) through CasADi's ``conic`` plugin (the binding shipped and
    maintained with CasADi; the other PyPI wrappers are single-maintainer or C++-only packages).

    Defaults: ``printLevel = "none"``, ``initialStatusBounds = "inactive"`` (the default initial
    bound status costs ~20x more iterations on MPC problems), ``error_on_fail = False`` (status is
    mapped from qpOASES' own message), ``nWSR = 100000``, ``CPUtime = 10`` s (per solve).
    Options: CasADi's qpoases conic options (nWSR, CPUtime and the tolerances checked).
    A singular (semidefinite) H needs ``enableRegularisation=True``; without it qpOASES fails to
    initialise ("numerical_error").
    """

    name, module, distribution = "qpoases", "casadi", "casadi"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults = {"printLevel": "none", "initialStatusBounds": "inactive", "error_on_fail": False, "nWSR": 100000,
                "CPUtime": DEFAULT_TIME_LIMIT}
    value_rules = {"nWSR": "positive_int", "CPUtime": "positive", "terminationTolerance": "positive",
                   "boundTolerance": "positive"}
    session_class = QPOASESSession
    presolve_default = True
    #: CasADi's options of every conic Function (not listed by conic_options("qpoases")).
    GENERIC_OPTIONS = frozenset({"error_on_fail", "print_time", "print_problem", "record_time", "verbose", "dump_in",
                                 "dump_out", "dump", "discrete", "equality", "print_in", "print_out"})

    def version(self) -> str:
        return f"casadi {super().version()}"

    def _check_available(self):
        ok, why = super()._check_available()
        if not ok:
            return ok, why
        import casadi

        return (True, "") if casadi.has_conic("qpoases") else (False, "casadi has no qpoases plugin")

    def _known_options(self):
        import casadi

        return frozenset(casadi.conic_options("qpoases")) | self.GENERIC_OPTIONS
