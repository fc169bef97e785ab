"""OSQP (ADMM, sparse) behind the workbench QP interface."""

from __future__ import annotations

import functools
import io
import sys
from time import perf_counter

import numpy as np

from solvers.qp._base import (
    DEFAULT_TIME_LIMIT,
    DUAL,
    FAILED,
    INFEASIBLE,
    MATRICES,
    MAX_ITER,
    NUMERICAL_ERROR,
    ONLY_B_EQ,
    ONLY_G,
    RHS,
    SOLVED,
    BackendBase,
    NativeSession,
    failed_solution,
    keyed_status_map,
    solved,
)
from workbench.qp import Capabilities, Solution

#: The relative tolerance of our own test of OSQP's primal infeasibility certificate (see
#: :func:`certificate_holds`): OSQP's default eps_prim_inf, applied relative to the data.
CERTIFICATE_TOL = 1e-4
#: OSQP's default eps_prim_inf, and the one of the re-solve that confirms a primal infeasibility
#: claim (see :meth:`OSQPSession.solve`)
DEFAULT_EPS_PRIM_INF, CONFIRM_EPS_PRIM_INF = 1e-4, 1e-9
DEFAULT_RHO = 0.1  # OSQP's initial rho, which the re-solve starts from again (adaptive rho moved it)
_SINK = io.StringIO()  # where OSQP's unconditional "Polishing not needed" line goes when not verbose

#: OSQP's status names -> (Status, info).
STATUS = {
    "OSQP_SOLVED": (SOLVED, None),
    "OSQP_SOLVED_INACCURATE": (MAX_ITER, None),  # only at the iteration / time limit
    "OSQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": (INFEASIBLE, None),
    "OSQP_DUAL_INFEASIBLE": (INFEASIBLE, DUAL),
    "OSQP_DUAL_INFEASIBLE_INACCURATE": (INFEASIBLE, DUAL),
    "OSQP_MAX_ITER_REACHED": (MAX_ITER, None),
    "OSQP_TIME_LIMIT_REACHED": (MAX_ITER, None),
}


@functools.cache
def status_map() -> dict:
    """:data:`STATUS` keyed by the int codes OSQP's info reports."""
    import osqp

    return keyed_status_map(STATUS, lambda name: int(getattr(osqp.SolverStatus, name)))


def osqp_extension(solver):
    """OSQP's C extension object behind ``solver`` (the ``osqp.OSQP`` wrapper), or None if this
    OSQP version has none with the methods used. Sessions call it directly: per solve the wrapper
    copies its ~25 info fields into a new SimpleNamespace and per update it clips l and u again,
    ~10 us of Python at n = 10 (more than the adapter's own overhead). Private in OSQP 1.x, hence
    the check and the fallback to the wrapper."""
    ext = getattr(solver, "_solver", None)
    needed = ("update_data_vec", "solve", "info", "solution")
    return ext if ext is not None and all(hasattr(ext, name) for name in needed) else None


def certificate_holds(y, A: np.ndarray, l: np.ndarray, u: np.ndarray, inf: float) -> bool:
    """Whether ``y`` certifies that ``l <= A x <= u`` has no solution (Farkas): with y scaled to
    ``|y|_inf = 1``, ``|A'y|_inf <= CERTIFICATE_TOL max|A|`` and ``u'y+ + l'y- < -CERTIFICATE_TOL
    max(1, |l|, |u|)`` (finite entries), and y uses no infinite side. OSQP's own test is the same
    with absolute tolerances (``eps_prim_inf``) on an ADMM iterate, so it does not follow the data's
    scale; a certificate that fails this one is not trusted (the status becomes numerical_error)."""
    y = np.asarray(y, dtype=float)
    if y.shape != (A.shape[0],) or not np.isfinite(y).all() or not np.abs(y).max(initial=0.0) > 0:
        return False
    y = y / np.abs(y).max()
    pos, neg = np.maximum(y, 0.0), np.minimum(y, 0.0)
    if (pos[u >= inf].any()) or (neg[l <= -inf].any()):  # a certificate cannot use an infinite side
        return False
    scale = max(1.0, float(np.abs(A).max(initial=0.0)))
    support = float(u[u < inf] @ pos[u < inf] + l[l > -inf] @ neg[l > -inf])
    rhs_scale = max(1.0, float(np.abs(np.concatenate([u[u < inf], l[l > -inf]])).max(initial=0.0)))
    return (float(np.abs(A.T @ y).max(initial=0.0)) <= CERTIFICATE_TOL * scale
            and support < -CERTIFICATE_TOL * rhs_scale)


class OSQPSession(NativeSession):
    """OSQP on ``l <= [A_eq; A_in; I] x <= u`` with P = triu(H), both in the sparsity pattern of
    the data (a dense pattern of a diagonal H makes OSQP's factorisation ~10x slower). An update
    of H or A whose nonzeros stay in the pattern goes through ``update(Px=/Ax=)``; one that leaves
    it rebuilds the solver, warm-started from the last x."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import osqp

        self._osqp = osqp
        settings = dict(options)
        self._algebra = settings.pop("algebra", "builtin")
        self._settings = settings
        # infinite bounds as OSQP's +-OSQP_INFTY (its wrapper clips them; its C extension needs them clipped)
        self._inf = osqp.constant("OSQP_INFTY", algebra=self._algebra)
        self._l = np.maximum(np.concatenate([qp.b_eq, np.full(qp.n_in, -np.inf), qp.lb]), -self._inf)
        self._u = np.minimum(np.concatenate([qp.b_eq, qp.b_in, qp.ub]), self._inf)
        ne, ni = qp.n_eq, qp.n_in
        # views of the blocks that updates overwrite (no index arithmetic on the hot path)
        self._l_eq, self._u_eq, self._u_in = self._l[:ne], self._u[:ne], self._u[ne:ne + ni]
        self._l_x, self._u_x = self._l[ne + ni:], self._u[ne + ni:]
        self._status_map = status_map()
        self._quiet = not settings.get("verbose", False)
        self._x_last = None
        self._confirming = False
        self._eps_prim_inf = float(settings.get("eps_prim_inf", DEFAULT_EPS_PRIM_INF))
        self._setup(qp, warm_start)

    @staticmethod
    def _stacked(qp) -> np.ndarray:
        return np.vstack([qp.A_eq, qp.A_in, np.eye(qp.n)])

    def _setup(self, qp, warm_start):
        import scipy.sparse as sp

        P = sp.csc_matrix(np.triu(qp.H))
        A = sp.csc_matrix(self._stacked(qp))
        self._P_index = (P.indices, np.repeat(np.arange(qp.n), np.diff(P.indptr)))
        self._A_index = (A.indices, np.repeat(np.arange(qp.n), np.diff(A.indptr)))
        self.solver = self._osqp.OSQP(algebra=self._algebra)
        self.solver.setup(P, qp.g, A, self._l, self._u, **self._settings)
        if warm_start is not None:
            self.solver.warm_start(x=warm_start)
        self._ext = osqp_extension(self.solver)

    @staticmethod
    def _in_pattern(dense: np.ndarray, index) -> np.ndarray | None:
        """The values of ``dense`` at ``index`` (CSC order), or None if it has nonzeros elsewhere."""
        values = dense[index]
        return values if np.count_nonzero(values) == np.count_nonzero(dense) else None

    def update(self, qp, changed):
        self.qp = qp
        ext = self._ext
        if changed is ONLY_B_EQ and ext is not None:  # finite (validated): _l, _u stay clipped
            self._l_eq[...] = qp.b_eq
            self._u_eq[...] = qp.b_eq
            ext.update_data_vec(None, self._l, self._u)
            return
        if changed is ONLY_G and ext is not None:
            ext.update_data_vec(qp.g, None, None)
            return
        data = {}
        if "g" in changed:
            data["q"] = qp.g
        if not changed.isdisjoint(RHS):
            self._l_eq[...] = self._u_eq[...] = qp.b_eq
            self._u_in[...] = qp.b_in
            self._l_x[...], self._u_x[...] = qp.lb, qp.ub
            np.maximum(self._l, -self._inf, out=self._l)
            np.minimum(self._u, self._inf, out=self._u)
            data["l"], data["u"] = self._l, self._u
        if "H" in changed:
            data["Px"] = self._in_pattern(np.triu(qp.H), self._P_index)
        if not changed.isdisjoint(MATRICES):
            data["Ax"] = self._in_pattern(self._stacked(qp), self._A_index)
        if data.get("Px", 0) is None or data.get("Ax", 0) is None:  # the pattern changed
            self._setup(qp, self._x_last)
            return
        self.solver.update(**data)

    def solve(self):
        ext = self._ext
        if self._quiet:  # OSQP prints "Polishing not needed ..." through Python's stdout whatever verbose says
            stdout, sys.stdout = sys.stdout, _SINK
        start = perf_counter()
        try:
            if ext is not None:
                ext.solve()
                solve_time = perf_counter() - start
                info, solution = ext.info, ext.solution
            else:
                solution = self.solver.solve(raise_error=False)
                solve_time = perf_counter() - start
                info = solution.info
        finally:
            if self._quiet:
                sys.stdout = stdout
                _SINK.seek(0)
                _SINK.truncate()
        x = solution.x  # ext.solution.x: a new array at every access
        status, _ = self._status_map.get(info.status_val, FAILED)
        if status is SOLVED:
            self._x_last = x
            return solved(x, info.iter, solve_time, self.name, info, self.qp)
        self._x_last = None
        if status is INFEASIBLE and info.status_val == self._primal_infeasible:
            if not self._certified(solution):
                return Solution(None, NUMERICAL_ERROR, info.iter, solve_time, 0.0, self.name, info,
                                {"backend_status": "infeasible", "certificate": "rejected"}, qp=self.qp)
            if not self._confirming and self._eps_prim_inf > CONFIRM_EPS_PRIM_INF:
                return self._confirmed(info.iter, solve_time)
        return failed_solution(x, info.status_val, self._status_map, info.iter, solve_time, 0.0, self.name, info,
                               self.qp)

    def _confirmed(self, iterations: int, solve_time: float) -> Solution:
        """The answer to a primal infeasibility claim made at eps_prim_inf = 1e-4 (OSQP's default),
        re-solved from a cold start (x = y = 0, the initial rho) at :data:`CONFIRM_EPS_PRIM_INF`.
        OSQP's test accepts an ADMM iterate's difference dy as a certificate when
        ``|A'dy| <= eps_prim_inf |dy|`` and ``u'dy+ + l'dy- <= -eps_prim_inf |dy|`` (tolerances
        scaled by its problem scaling): a feasible QP whose feasible points are large against the
        data (an MPC QP with an ill-conditioned prediction matrix) can pass it before ADMM reaches
        them. The re-solve's own status is returned (an infeasibility
        it claims again, certified, is kept), its iterations and time added to the first solve's;
        ``info["infeasibility_claim"]`` records the first claim. Each solve has the time limit."""
        self._confirming = True
        self.solver.update_settings(eps_prim_inf=CONFIRM_EPS_PRIM_INF, rho=self._settings.get("rho", DEFAULT_RHO))
        self.solver.warm_start(x=np.zeros(self.qp.n), y=np.zeros(len(self._l)))
        try:
            sol = self.solve()
        finally:
            self.solver.update_settings(eps_prim_inf=self._eps_prim_inf)
            self._confirming = False
        sol.iterations += iterations
        sol.solve_time += solve_time
        sol.info = {**sol.info, "infeasibility_claim": f"at eps_prim_inf={self._eps_prim_inf:g}, re-solved at "
                                                      f"{CONFIRM_EPS_PRIM_INF:g}"}
        return sol

    @property
    def _primal_infeasible(self) -> int:
        return int(self._osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE)

    def _certified(self, solution) -> bool:
        """:func:`certificate_holds` for OSQP's primal infeasibility certificate of the current data."""
        return certificate_holds(getattr(solution, "prim_inf_cert", None), self._stacked(self.qp), self._l, self._u,
                                 self._inf)


class OSQPBackend(BackendBase):
    """OSQP (ADMM, sparse), ``osqp.OSQP(algebra="builtin")``.

    Defaults: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``, ``max_iter = 100000``,
    ``verbose = False`` (OSQP's own eps 1e-3 leaves residuals up to 1e-2; its "Polishing not
    needed" line is then discarded too), ``time_limit = 10`` s. A primal infeasibility claim is
    kept only if OSQP's certificate passes our own relative test (:func:`certificate_holds`), else
    numerical_error, and only if a cold re-solve at ``eps_prim_inf = 1e-9`` claims it again (see
    :meth:`OSQPSession._confirmed`: at OSQP's default 1e-4 it claimed infeasibility on feasible MPC
    QPs of 16 inputs and 32 output bounds, 4 of 480 in tests/test_qp_regressions.py's family); an
    ``eps_prim_inf`` of the user's at or below 1e-9 is trusted as it is.
    Tolerances, max_iter and time_limit are checked before OSQP sees them. Options: OSQP's settings,
    plus ``algebra`` (default "builtin": ~5 us to construct instead of ~85 us). Sessions (and the
    one-shot solve) drive OSQP's C extension object directly where this OSQP version has it (see
    :func:`osqp_extension`: ~2x faster than the ``osqp.OSQP`` wrapper at n = 10); ``Solution.raw``
    is OSQP's info object (status, iter, obj_val, residuals).

    Measured limitation: on (6.1) at QCAT's gamma = 1e6 (cond(H) ~ 1e7) these defaults stop
    "solved" up to 0.3 away from the minimiser (the relative criterion scales with |g| ~ 1e6, and
    polishing is skipped when no bound is active); ``eps_rel=0, eps_abs=1e-6`` reaches 5e-7 at
    ~50 000 iterations.
    """

    name, module, distribution = "osqp", "osqp", "osqp"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=True, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "max_iter": 100000, "verbose": False,
                "time_limit": DEFAULT_TIME_LIMIT}
    value_rules = {"eps_abs": "nonnegative", "eps_rel": "nonnegative", "eps_prim_inf": "positive",
                   "eps_dual_inf": "positive", "max_iter": "positive_int", "time_limit": "time", "rho": "positive",
                   "sigma": "positive"}
    session_class = OSQPSession
    presolve_default = True

    def _known_options(self):
        import osqp

        names = {k for k in osqp.OSQP(algebra="builtin").ext.OSQPSettings.__dict__ if not k.startswith("_")}
        return frozenset(names | {"algebra", "solver_type", "cg_preconditioner"})
