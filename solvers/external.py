"""Adapters of the external QP solvers to the workbench QP interface (:mod:`workbench.qp`).

Each backend solves the dense convex QP of :class:`workbench.qp.QP`,

    min 1/2 x'Hx + g'x   s.t.   A_eq x = b_eq,   A_in x <= b_in,   lb <= x <= ub,

through the solver's own Python API, maps the solver's status to :class:`~workbench.qp.Status`,
reports its iteration count, and never raises on an infeasible problem (status "infeasible"; a
dual-infeasible, i.e. unbounded, problem is reported as "infeasible" too, with
``info["infeasibility"] = "dual"``).

Defaults
--------
The solvers' own defaults are often loose (OSQP: eps 1e-3, residuals up to 1e-2; proxsuite: eps_abs
1e-5), which makes side-by-side comparisons meaningless. Every backend therefore has documented
defaults (its ``defaults`` attribute) that agree with a high-accuracy reference to 1e-6 on
well-conditioned problems; any option passes through to the solver and overrides them; an option the
solver does not know raises :class:`~workbench.errors.UnknownOptionError` (a ``TypeError``).

Sessions
--------
``backend.session(qp, **options)`` converts the matrices once and keeps the solver's workspace;
``update(qp, changed)`` writes only the changed fields through the solver's own update path and
``solve()`` warm/hot-starts from the previous solve: OSQP (update + warm start, factorisation kept
while H and A stay), PIQP (data update), qpOASES (hot start of its active set), DAQP (update, working
set kept), proxsuite (update, warm start from the previous result), Clarabel (data update of b or q;
any other change builds a new solver). quadprog re-solves from scratch with its inputs kept built
(only the changed block rewritten); cvxpy re-solves (:class:`workbench.qp.ResolveSession`). An
update of b_eq or g alone (the closed loop) takes a path without set algebra, and every solver call
is positional where keywords cost more. ``solve_time`` is always the solver's solve call alone;
``setup_time`` is that of the setup in a one-shot solve and 0.0 in a session solve (the session was
set up once, ``QPSolver.setup_time``; updates are not timed: two clock reads would cost ~10 % of a
DAQP update + solve, and the qp-overhead study measures them from outside).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
from importlib.metadata import PackageNotFoundError, version
from time import perf_counter
from typing import Any

import numpy as np

from workbench.errors import UnknownOptionError
from workbench.qp import CHANGED_ONE, QP, Capabilities, ResolveSession, Solution, Status

__all__ = [
    "OSQPBackend",
    "PIQPBackend",
    "QPOASESBackend",
    "DAQPBackend",
    "ProxQPBackend",
    "QuadprogBackend",
    "ClarabelBackend",
    "CvxpyBackend",
]

SOLVED, INFEASIBLE, MAX_ITER = Status.SOLVED, Status.INFEASIBLE, Status.MAX_ITER
NUMERICAL_ERROR = Status.NUMERICAL_ERROR
_DUAL = {"infeasibility": "dual"}
_FAILED = (NUMERICAL_ERROR, None)  # (status, info) of a status code a map does not know
_RHS = frozenset(("b_eq", "b_in", "lb", "ub"))
_MATRICES = frozenset(("A_eq", "A_in"))
_ONLY_B_EQ, _ONLY_G = CHANGED_ONE["b_eq"], CHANGED_ONE["g"]
_solved = Solution.solved  # bound once: a class attribute lookup less per solve


# ---------------------------------------------------------------------------------------------
# Common machinery
# ---------------------------------------------------------------------------------------------


class _Backend:
    """Base of the adapters: availability, version, option checking, one-shot solve via a session."""

    name = ""
    module = ""  # import name, for available()
    distribution = ""  # PyPI name, for version()
    capabilities = Capabilities()
    defaults: dict[str, Any] = {}
    _session_class: type  # the _NativeSession subclass that drives the solver
    native_session = True  # False: sessions re-solve through workbench.qp.ResolveSession

    def version(self) -> str:
        try:
            return version(self.distribution)
        except PackageNotFoundError:
            return ""

    def available(self) -> tuple[bool, str]:
        """(True, "") if usable here, else (False, why); checked once (get_backend asks every call)."""
        cached = self.__dict__.get("_availability")
        if cached is None:
            cached = self._availability = self._check_available()
        return cached

    def _check_available(self) -> tuple[bool, str]:
        try:
            importlib.import_module(self.module)
        except ImportError as exc:
            return False, f"cannot import {self.module}: {exc}"
        return True, ""

    def known_options(self) -> frozenset[str]:
        """Every option name the solver accepts (asked of the solver once)."""
        cached = self.__dict__.get("_known")
        if cached is None:
            cached = self._known = self._known_options()
        return cached

    def _known_options(self) -> frozenset[str]:
        raise NotImplementedError

    def _options(self, options: dict) -> dict:
        """The documented defaults overridden by ``options``; unknown names are a TypeError."""
        if options:
            unknown = set(options) - self.known_options()
            if unknown:
                raise UnknownOptionError(f"{self.name}: unknown option(s) {sorted(unknown)}; "
                                         f"known: {', '.join(sorted(self.known_options()))}")
            return {**self.defaults, **options}
        return self.defaults

    def solve(self, qp: QP, warm_start: np.ndarray | None = None, **options) -> Solution:
        start = perf_counter()
        session = self._session_class(self, qp, self._options(options), warm_start)
        setup_time = perf_counter() - start
        sol = session.solve()
        sol.setup_time = setup_time
        return sol

    def session(self, qp: QP, **options):
        merged = self._options(options)  # unknown options fail here, not at the first solve
        if not self.native_session:
            return ResolveSession(self, qp, **options)
        return self._session_class(self, qp, merged, None)


class _NativeSession:
    """A solver workspace for one problem structure: ``_build`` once, ``_write`` changed fields,
    ``solve`` (the solver's solve call). Subclasses implement those three. The sessions of the fast
    solvers also override ``update`` with the update of b_eq or g alone (the closed-loop case)
    written out, taken when ``changed`` is the very set of :data:`workbench.qp.CHANGED_ONE` (as
    QPSolver passes it: an identity test; any other set takes ``_write``): at an update + solve of
    ~3-15 us at n = 10 even one Python call more is measurable."""

    def __init__(self, backend: _Backend, qp: QP, options: dict, warm_start: np.ndarray | None) -> None:
        self.name = backend.name
        self.qp = qp
        self.options = options
        self._build(qp, options, warm_start)

    def update(self, qp: QP, changed: frozenset[str]) -> None:
        self._write(qp, changed)
        self.qp = qp

    def _build(self, qp: QP, options: dict, warm_start) -> None:
        raise NotImplementedError

    def _write(self, qp: QP, changed: frozenset[str]) -> None:
        raise NotImplementedError

    def solve(self) -> Solution:
        raise NotImplementedError


def _solution_x(x, status: Status, copy: bool = False) -> np.ndarray | None:
    """The iterate to report: as returned (copied if the solver reuses its memory) when solved,
    else only if it is finite (solvers fill NaN on some failures)."""
    if status is SOLVED:
        return np.array(x, dtype=float) if copy else x
    if x is None:
        return None
    x = np.array(x, dtype=float)
    return x if np.isfinite(x).all() else None


_ENUM_MAPS: dict[type, dict] = {}


def _enum_map(enum_type, by_name: dict) -> dict:
    """``by_name`` (solver status name -> (Status, info)) keyed by the solver's enum members, built
    once per enum type (hashing a member is cheaper than asking its name on every solve)."""
    mapping = _ENUM_MAPS.get(enum_type)
    if mapping is None:
        mapping = _ENUM_MAPS[enum_type] = {getattr(enum_type, k): v for k, v in by_name.items()}
    return mapping


def _attribute_names(obj) -> frozenset[str]:
    return frozenset(a for a in dir(obj) if not a.startswith("_"))


# ---------------------------------------------------------------------------------------------
# OSQP
# ---------------------------------------------------------------------------------------------


class _OSQPSession(_NativeSession):
    """OSQP on ``l <= [A_eq; A_in; I] x <= u`` with P = triu(H), both in the sparsity pattern of
    the data (a dense pattern of a diagonal H makes OSQP's factorisation ~10x slower). An update
    of H or A whose nonzeros stay in the pattern goes through ``update(Px=/Ax=)``; one that leaves
    it rebuilds the solver, warm-started from the last x."""

    def _build(self, qp, options, warm_start):
        import osqp
        import scipy.sparse as sp

        self._osqp, self._sp = osqp, sp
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
        self._status_map = _osqp_status_map()
        self._x_last = None
        self._setup(qp, warm_start)

    def _stacked(self, qp) -> np.ndarray:
        return np.vstack([qp.A_eq, qp.A_in, np.eye(qp.n)])

    def _setup(self, qp, warm_start):
        sp = self._sp
        P = sp.csc_matrix(np.triu(qp.H))
        A = sp.csc_matrix(self._stacked(qp))
        self._P_index = (P.indices, np.repeat(np.arange(qp.n), np.diff(P.indptr)))
        self._A_index = (A.indices, np.repeat(np.arange(qp.n), np.diff(A.indptr)))
        self.solver = self._osqp.OSQP(algebra=self._algebra)
        self.solver.setup(P, qp.g, A, self._l, self._u, **self._settings)
        if warm_start is not None:
            self.solver.warm_start(x=warm_start)
        self._ext = _osqp_extension(self.solver)

    @staticmethod
    def _in_pattern(dense: np.ndarray, index) -> np.ndarray | None:
        """The values of ``dense`` at ``index`` (CSC order), or None if it has nonzeros elsewhere."""
        values = dense[index]
        return values if np.count_nonzero(values) == np.count_nonzero(dense) else None

    def update(self, qp, changed):
        ext = self._ext
        if changed is _ONLY_B_EQ:  # finite (validated): _l, _u stay clipped
            self._l_eq[...] = qp.b_eq
            self._u_eq[...] = qp.b_eq
            if ext is not None:
                ext.update_data_vec(None, self._l, self._u)
            else:
                self.solver.update(l=self._l, u=self._u)
        elif changed is _ONLY_G:
            if ext is not None:
                ext.update_data_vec(qp.g, None, None)
            else:
                self.solver.update(q=qp.g)
        else:
            self._write(qp, changed)
        self.qp = qp

    def _write(self, qp, changed):
        data = {}
        if "g" in changed:
            data["q"] = qp.g
        if not changed.isdisjoint(_RHS):
            self._l_eq[...] = self._u_eq[...] = qp.b_eq
            self._u_in[...] = qp.b_in
            self._l_x[...], self._u_x[...] = qp.lb, qp.ub
            np.maximum(self._l, -self._inf, out=self._l)
            np.minimum(self._u, self._inf, out=self._u)
            data["l"], data["u"] = self._l, self._u
        if "H" in changed:
            data["Px"] = self._in_pattern(np.triu(qp.H), self._P_index)
        if not changed.isdisjoint(_MATRICES):
            data["Ax"] = self._in_pattern(self._stacked(qp), self._A_index)
        if data.get("Px", 0) is None or data.get("Ax", 0) is None:  # the pattern changed
            self._setup(qp, self._x_last)
            return
        self.solver.update(**data)

    def solve(self):
        ext = self._ext
        start = perf_counter()
        if ext is not None:
            ext.solve()
            solve_time = perf_counter() - start
            info, x = ext.info, ext.solution.x  # solution.x: a new array at every access
        else:
            res = self.solver.solve(raise_error=False)
            solve_time = perf_counter() - start
            info, x = res.info, res.x
        status, extra = self._status_map.get(info.status_val, _FAILED)
        if status is SOLVED:
            self._x_last = x
            return _solved(x, info.iter, solve_time, self.name, info, self.qp)
        self._x_last = None
        return Solution(_solution_x(x, status), status, info.iter, solve_time, 0.0, self.name, info, extra, None,
                        self.qp)


def _osqp_extension(solver):
    """OSQP's C extension object behind ``solver`` (the ``osqp.OSQP`` wrapper), or None if this
    OSQP version has none with the methods used. Sessions call it directly: per solve the wrapper
    copies its ~25 info fields into a new SimpleNamespace and per update it clips l and u again,
    ~10 us of Python at n = 10 (more than the adapter's own overhead). Private in OSQP 1.x, hence
    the check and the fallback to the wrapper."""
    ext = getattr(solver, "_solver", None)
    needed = ("update_data_vec", "solve", "info", "solution")
    return ext if ext is not None and all(hasattr(ext, name) for name in needed) else None


@functools.cache
def _osqp_status_map() -> dict[int, tuple[Status, dict | None]]:
    import osqp

    names = {
        "OSQP_SOLVED": (SOLVED, None),
        "OSQP_SOLVED_INACCURATE": (MAX_ITER, None),  # only at the iteration / time limit
        "OSQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": (INFEASIBLE, None),
        "OSQP_DUAL_INFEASIBLE": (INFEASIBLE, _DUAL),
        "OSQP_DUAL_INFEASIBLE_INACCURATE": (INFEASIBLE, _DUAL),
        "OSQP_MAX_ITER_REACHED": (MAX_ITER, None),
        "OSQP_TIME_LIMIT_REACHED": (MAX_ITER, None),
    }
    return {int(getattr(osqp.SolverStatus, k)): v for k, v in names.items()}


class OSQPBackend(_Backend):
    """OSQP (ADMM, sparse), ``osqp.OSQP(algebra="builtin")``.

    Defaults: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``, ``max_iter = 100000``,
    ``verbose = False`` (OSQP's own eps 1e-3 leaves residuals up to 1e-2). Options: OSQP's settings,
    plus ``algebra`` (default "builtin": ~5 us to construct instead of ~85 us). Sessions (and the
    one-shot solve) drive OSQP's C extension object directly where this OSQP version has it (see
    :func:`_osqp_extension`: ~2x faster than the ``osqp.OSQP`` wrapper at n = 10); ``Solution.raw``
    is OSQP's info object (status, iter, obj_val, residuals).

    Measured limitation: on (6.1) at QCAT's gamma = 1e6 (cond(H) ~ 1e7) these defaults stop
    "solved" up to 0.3 away from the minimiser (the relative criterion scales with |g| ~ 1e6, and
    polishing is skipped when no bound is active); ``eps_rel=0, eps_abs=1e-6`` reaches 5e-7 at
    ~50 000 iterations.
    """

    name, module, distribution = "osqp", "osqp", "osqp"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=True, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "max_iter": 100000, "verbose": False}
    _session_class = _OSQPSession

    def _known_options(self):
        import osqp

        names = {k for k in osqp.OSQP(algebra="builtin").ext.OSQPSettings.__dict__ if not k.startswith("_")}
        return frozenset(names | {"algebra", "solver_type", "cg_preconditioner"})



# ---------------------------------------------------------------------------------------------
# PIQP (dense interface)
# ---------------------------------------------------------------------------------------------


class _PIQPSession(_NativeSession):
    """PIQP's DenseSolver on ``A_eq x = b_eq, G x <= h_u, x_l <= x <= x_u``. Rows of A_in with
    ``b_in = +inf`` are left out (PIQP warns about them); if that set changes the solver is rebuilt."""

    def _build(self, qp, options, warm_start):
        import piqp

        self._status_map = _piqp_status_map()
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
        self._views()

    def _views(self):
        """PIQP's result, its info and x, fetched once per setup: pybind11 returns views of the
        solver's own memory, which later solves overwrite in place (x keeps its size n), and each
        fetch builds a new wrapper (~0.35 us of a solve at n = 10 for ``result.info`` and ``result.x``)."""
        result = self._result = self.solver.result
        self._info, self._x = result.info, result.x

    # PIQP's update(P, c, A, b, G, h_l, h_u, x_l, x_u), positional (keywords cost ~0.7 us more); None = unchanged
    def update(self, qp, changed):
        if changed is _ONLY_B_EQ:
            if self._has_eq:
                self.solver.update(None, None, None, qp.b_eq)
        elif changed is _ONLY_G:
            self.solver.update(None, qp.g)
        else:
            self._write(qp, changed)
        self.qp = qp

    def _write(self, qp, changed):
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
        code = self.solver.solve()
        solve_time = perf_counter() - start
        status, extra = self._status_map.get(code.value, _FAILED)
        if status is SOLVED:  # self._x is PIQP's own memory, overwritten by the next solve
            return _solved(self._x.copy(), self._info.iter, solve_time, self.name, self._result, self.qp)
        return Solution(_solution_x(self._x, status), status, self._info.iter, solve_time, 0.0, self.name,
                        self._result, extra, None, self.qp)


@functools.cache
def _piqp_status_map() -> dict[int, tuple[Status, dict | None]]:
    """:data:`_PIQP_STATUS` keyed by the int values of PIQP's status members (hashing a pybind11
    enum member costs 0.15 us, its ``.value`` 0.07); built once (a one-shot solve builds a session)."""
    import piqp

    return {getattr(piqp.Status, name).value: mapped for name, mapped in _PIQP_STATUS.items()}


_PIQP_STATUS = {
    "PIQP_SOLVED": (SOLVED, None),
    "PIQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
    "PIQP_DUAL_INFEASIBLE": (INFEASIBLE, _DUAL),
    "PIQP_MAX_ITER_REACHED": (MAX_ITER, None),
}


class PIQPBackend(_Backend):
    """PIQP (proximal interior point), dense interface ``piqp.DenseSolver``.

    Defaults: ``eps_abs = eps_duality_gap_abs = 1e-10``, ``eps_rel = eps_duality_gap_rel = 1e-12``
    (PIQP's 1e-8 / 1e-9 leave errors of ~6e-6 in x on (6.1) with cond(H) ~ 1e3), ``verbose = False``,
    ``compute_timings = False``.
    Options: the attributes of ``piqp.Settings``.
    """

    name, module, distribution = "piqp", "piqp", "piqp"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-10, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-12,
                "verbose": False, "compute_timings": False}
    _session_class = _PIQPSession

    def _known_options(self):
        import piqp

        return _attribute_names(piqp.DenseSolver().settings)


# ---------------------------------------------------------------------------------------------
# qpOASES through CasADi's conic interface
# ---------------------------------------------------------------------------------------------


def _silenced(call):
    """Run ``call()`` with standard output discarded: qpOASES prints its licence banner whenever
    CasADi allocates a memory for it (Function construction, ``buffer()``), and no option turns
    that off. CasADi routes its plugins' output to Python's ``sys.stdout``, so swapping that is enough."""
    with contextlib.redirect_stdout(io.StringIO()):
        return call()


class _QPOASESSession(_NativeSession):
    """qpOASES (CasADi ``conic(..., "qpoases")``) evaluated through ``Function.buffer()`` on
    preallocated arrays, so a call costs well under a microsecond of CasADi overhead. The buffers
    keep one qpOASES memory, so every solve after the first is a hot start of the last active set.

    Linear constraints are ``lba <= [A_eq; A_in] x <= uba`` (equalities as lba = uba). A problem
    without any gets one zero row with infinite bounds, because CasADi's qpOASES does not hot-start
    a problem without linear constraints.
    """

    def _build(self, qp, options, warm_start):
        import casadi

        n, ne, ni = qp.n, qp.n_eq, qp.n_in
        self._nc = nc = max(ne + ni, 1)
        sparsity = {"h": casadi.Sparsity.dense(n, n), "a": casadi.Sparsity.dense(nc, n)}
        self.function = _silenced(lambda: casadi.conic("qpoases", "qpoases", sparsity, options))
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
        self._write(qp, frozenset(("H", "A_eq", "A_in", "b_eq", "b_in")))
        self._x = np.zeros(n)
        # the buffers write into these arrays: they must live as long as the session
        self._results = results = {"x": self._x, "cost": np.zeros(1), "lam_a": np.zeros(nc), "lam_x": np.zeros(n)}
        self._buffer, self._evaluate = _silenced(self.function.buffer)
        for i, name in enumerate(self.function.name_in()):
            self._buffer.set_arg(i, memoryview(self._args[name]))
        for i, name in enumerate(self.function.name_out()):
            self._buffer.set_res(i, memoryview(results[name]))

    def _write(self, qp, changed):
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

    def _status(self, message: str) -> Status:
        """From qpOASES' own return message, never CasADi's unified status (UNKNOWN on infeasible
        problems). A "successful return" is also checked against the residual of the linear
        constraints (one matrix-vector product; the bounds are kept exactly by the active set)."""
        text = message.lower()
        if text.startswith("successful return"):
            ax = self._x @ self._a
            worst = max(float((self._lba - ax).max()), float((ax - self._uba).max()))
            return SOLVED if worst <= 1e-6 * (1.0 + float(np.abs(ax).max())) else NUMERICAL_ERROR
        if "infeasib" in text or "unbounded" in text:
            return INFEASIBLE
        if "maximum number of working set" in text or "nwsr" in text:
            return MAX_ITER
        return NUMERICAL_ERROR


class QPOASESBackend(_Backend):
    """qpOASES (online active set) through CasADi's ``conic`` plugin (the binding shipped and
    maintained with CasADi; the other PyPI wrappers are single-maintainer or C++-only packages).

    Defaults: ``printLevel = "none"``, ``initialStatusBounds = "inactive"`` (the default initial
    bound status costs ~20x more iterations on MPC problems), ``error_on_fail = False`` (status is
    mapped from qpOASES' own message), ``nWSR = 100000``. Options: CasADi's qpoases conic options.
    A singular (semidefinite) H needs ``enableRegularisation=True``; without it qpOASES fails to
    initialise ("numerical_error").
    """

    name, module, distribution = "qpoases", "casadi", "casadi"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults = {"printLevel": "none", "initialStatusBounds": "inactive", "error_on_fail": False, "nWSR": 100000}
    _session_class = _QPOASESSession
    _GENERIC = frozenset({"error_on_fail", "print_time", "print_problem", "record_time", "verbose", "dump_in",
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

        return frozenset(casadi.conic_options("qpoases")) | self._GENERIC


# ---------------------------------------------------------------------------------------------
# DAQP
# ---------------------------------------------------------------------------------------------


_DAQP_EQUALITY = 5  # ACTIVE + IMMUTABLE in DAQP's sense flags


def _daqp_arrays(qp: QP, min_rows: int):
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
    sense[n:n + ne] = _DAQP_EQUALITY
    return A, bu, bl, sense


_DAQP_SENSE: dict[tuple[int, int, int], np.ndarray] = {}  # (n, n_eq, n_in) -> sense flags


def _daqp_oneshot_arrays(qp: QP):
    """:func:`_daqp_arrays` without padding, built by concatenation (the one-shot hot path: ~1.5 us
    instead of ~4 at n = 10); A is ``qp.A_eq`` or ``qp.A_in`` itself when the other is empty
    (``daqp.solve`` does not write its inputs)."""
    n, ne, ni = qp.n, qp.A_eq.shape[0], qp.A_in.shape[0]
    sense = _DAQP_SENSE.get((n, ne, ni))
    if sense is None:
        sense = _DAQP_SENSE[(n, ne, ni)] = np.zeros(n + ne + ni, dtype=np.int32)
        sense[n:n + ne] = _DAQP_EQUALITY
    if not ni:
        return qp.A_eq, np.concatenate((qp.ub, qp.b_eq)), np.concatenate((qp.lb, qp.b_eq)), sense.copy()
    A = qp.A_in if not ne else np.concatenate((qp.A_eq, qp.A_in))
    bl = np.concatenate((qp.lb, qp.b_eq, np.full(ni, -np.inf)))
    return A, np.concatenate((qp.ub, qp.b_eq, qp.b_in)), bl, sense.copy()


def _daqp_failure(name, qp, result, solve_time, setup_time) -> Solution:
    """The Solution of a DAQP solve with exitflag <= 0 (the solved case is built inline)."""
    x, _, exitflag, info = result
    status, extra = _DAQP_STATUS.get(exitflag, _FAILED)
    return Solution(_solution_x(x, status), status, info["iterations"], solve_time, setup_time, name, result, extra,
                    qp=qp)


class _DAQPSession(_NativeSession):
    """DAQP's ``Model`` (see :func:`_daqp_arrays`). A problem without linear constraints gets one
    zero row with infinite bounds, because ``Model.update`` raises IndexError on a 0-row matrix."""

    def _build(self, qp, options, warm_start):
        import daqp

        self._A, self._bu, self._bl, sense = _daqp_arrays(qp, 1)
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

    def update(self, qp, changed):
        # Model.update(H, f, A, bupper, blower), positional: cheaper than keywords; None = unchanged
        if changed is _ONLY_B_EQ:
            self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
            flag = self.model.update(None, None, None, self._bu, self._bl)
        elif changed is _ONLY_G:
            flag = self.model.update(None, qp.g, None, None, None)
        else:
            flag = self._write(qp, changed)
        if flag < 0:
            self._setup_flag = flag
        self.qp = qp

    def _write(self, qp, changed):
        H = qp.H if "H" in changed else None
        f = qp.g if "g" in changed else None
        A = bupper = blower = None
        if not changed.isdisjoint(_MATRICES):
            self._A_eq[...], self._A_in[...] = qp.A_eq, qp.A_in
            A = self._A
        if not changed.isdisjoint(_RHS):
            if "b_eq" in changed:
                self._bu_eq[...] = self._bl_eq[...] = qp.b_eq
            if "b_in" in changed:
                self._bu_in[...] = qp.b_in
            if "ub" in changed:
                self._bu_x[...] = qp.ub
            if "lb" in changed:
                self._bl_x[...] = qp.lb
            bupper, blower = self._bu, self._bl
        return self.model.update(H, f, A, bupper, blower)

    def solve(self):
        if self._setup_flag < 0:
            return Solution(None, NUMERICAL_ERROR, 0, 0.0, 0.0, self.name, (None, None, self._setup_flag, {}),
                            qp=self.qp)
        start = perf_counter()
        result = self.model.solve()
        solve_time = perf_counter() - start
        x, _, exitflag, info = result
        if exitflag > 0:  # the hot path: x as returned (a new array per solve), no status lookup
            return _solved(x, info["iterations"], solve_time, self.name, result, self.qp)
        return _daqp_failure(self.name, self.qp, result, solve_time, 0.0)


_DAQP_STATUS = {-1: (INFEASIBLE, None), -3: (INFEASIBLE, _DUAL), -4: (MAX_ITER, None)}


class DAQPBackend(_Backend):
    """DAQP (dual active set), ``daqp.Model``.

    Defaults: DAQP's own (primal_tol 1e-6 on the constraints, exact active-set solution otherwise).
    Options: the keys of ``daqp.Model().settings``. exitflag > 0 -> solved, -1 -> infeasible,
    -3 (unbounded) -> infeasible (dual), -4 -> max_iter, other -> numerical_error.
    ``Solution.raw`` is DAQP's own return value ``(x, fval, exitflag, info)`` (kept as returned:
    adding the exitflag to its 5-key info dict made the dict grow, ~0.2 us of a session solve).
    """

    name, module, distribution = "daqp", "daqp", "daqp"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=True, hot_start=True, data_update=True,
                                infeasibility_detection=True)
    defaults: dict[str, Any] = {}
    _session_class = _DAQPSession

    def solve(self, qp, warm_start=None, **options):
        """One shot through ``daqp.solve`` (setup and solve in one C call, no Model object)."""
        import daqp

        settings = self._options(options)
        start = perf_counter()
        A, bu, bl, sense = _daqp_oneshot_arrays(qp)
        setup_time = perf_counter() - start
        start = perf_counter()
        result = daqp.solve(qp.H, qp.g, A, bu, bl, sense, primal_start=warm_start, **settings)
        solve_time = perf_counter() - start
        x, _, exitflag, info = result
        if exitflag > 0:
            sol = _solved(x, info["iterations"], solve_time, self.name, result, qp)
            sol.setup_time = setup_time
            return sol
        return _daqp_failure(self.name, qp, result, solve_time, setup_time)

    def _known_options(self):
        import daqp

        return frozenset(daqp.Model().settings)


# ---------------------------------------------------------------------------------------------
# proxsuite (ProxQP, dense)
# ---------------------------------------------------------------------------------------------


class _ProxQPSession(_NativeSession):
    """proxsuite's dense ProxQP with box constraints: ``A_eq x = b_eq, -inf <= A_in x <= b_in,
    lb <= x <= ub``. Sessions warm-start from the previous result."""

    def _build(self, qp, options, warm_start):
        import proxsuite  # `from proxsuite.proxqp import dense` does not work

        proxqp = proxsuite.proxqp
        self._status_map = _enum_map(proxqp.QPSolverOutput, _PROXQP_STATUS)
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
        self.solver = proxqp.dense.QP(qp.n, qp.n_eq, qp.n_in, True)
        settings = self.solver.settings
        for key, value in options.items():
            setattr(settings, key, value)
        self._l_in = np.full(qp.n_in, -np.inf)
        self.solver.init(qp.H, qp.g, qp.A_eq, qp.b_eq, qp.A_in, self._l_in, qp.b_in, qp.lb, qp.ub)
        # fetched once: views of proxsuite's own memory, which solves overwrite in place (each
        # fetch of results / info / x builds a new wrapper: ~0.4 us of a solve at n = 10)
        results = self._results = self.solver.results
        self._info, self._x = results.info, results.x
        self._warm_start = warm_start
        # WARM_START_WITH_PREVIOUS_RESULT before any result exists segfaults (proxsuite 0.8): set
        # it after the first solve, unless the caller chose an initial guess
        self._previous = None if "initial_guess" in options else proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        if warm_start is not None:
            settings.initial_guess = proxqp.InitialGuess.WARM_START
        self._first = True

    # update(H, g, A, b, C, l, u, l_box, u_box), positional (keywords cost ~0.8 us more); None = unchanged
    def update(self, qp, changed):
        if changed is _ONLY_B_EQ:
            self.solver.update(None, None, None, qp.b_eq)
        elif changed is _ONLY_G:
            self.solver.update(None, qp.g)
        else:
            self._write(qp, changed)
        self.qp = qp

    def _write(self, qp, changed):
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

    def solve(self):
        if self._first:
            solve_time = self._first_solve()
        else:
            start = perf_counter()
            self.solver.solve()
            solve_time = perf_counter() - start
        info = self._info
        if info.status is self._solved:  # an enum.Enum member (hashing one runs Python code: ~0.2 us)
            # self._x is proxsuite's own memory, overwritten by the next solve
            return _solved(self._x.copy(), info.iter, solve_time, self.name, self._results, self.qp)
        status, extra = self._status_map.get(info.status, _FAILED)
        return Solution(_solution_x(self._x, status), status, info.iter, solve_time, 0.0, self.name, self._results,
                        extra, None, self.qp)

    def _first_solve(self) -> float:
        """The first solve (from the caller's warm start, if any); then warm starts from the previous result."""
        start = perf_counter()
        if self._warm_start is not None:
            self.solver.solve(self._warm_start, None, None)
        else:
            self.solver.solve()
        solve_time = perf_counter() - start
        if self._previous is not None:
            self.solver.settings.initial_guess = self._previous
        self._first, self._warm_start = False, None
        return solve_time

_PROXQP_STATUS = {
    "PROXQP_SOLVED": (SOLVED, None),
    "PROXQP_PRIMAL_INFEASIBLE": (INFEASIBLE, None),
    "PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE": (INFEASIBLE, None),
    "PROXQP_DUAL_INFEASIBLE": (INFEASIBLE, _DUAL),
    "PROXQP_MAX_ITER_REACHED": (MAX_ITER, None),
}


class ProxQPBackend(_Backend):
    """ProxQP (proximal augmented Lagrangian), ``proxsuite.proxqp.dense.QP`` with box constraints.

    Defaults: ``eps_abs = 1e-7`` (proxsuite's 1e-5 is loose; x then agrees with an exact
    active-set solution to ~5e-8, also on (6.1) with gamma = 1e6, where 1e-8 is out of reach and
    runs into max_iter), ``eps_rel = 0``, ``check_duality_gap = True`` (without it a warm start
    whose constraints were relaxed stops at once with the old, now suboptimal x: primal and dual
    residuals alone do not see the stale multipliers), ``verbose = False``, ``max_iter = 10000``.
    Options: the attributes of ``proxsuite.proxqp.Settings``.
    """

    name, module, distribution = "proxqp", "proxsuite", "proxsuite"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=True, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"eps_abs": 1e-7, "eps_rel": 0.0, "check_duality_gap": True, "verbose": False, "max_iter": 10000}
    _session_class = _ProxQPSession

    def _known_options(self):
        import proxsuite

        return _attribute_names(proxsuite.proxqp.dense.QP(1, 0, 0).settings)


# ---------------------------------------------------------------------------------------------
# quadprog
# ---------------------------------------------------------------------------------------------


class _QuadprogSession(_NativeSession):
    """quadprog (Goldfarb-Idnani dual active set): ``min 1/2 x'Gx - a'x s.t. C'x >= b`` with
    ``C = [A_eq; -A_in; -I; I]'`` and ``b = [b_eq; -b_in; -ub; lb]``, the first ``meq`` rows
    equalities; rows with an infinite right-hand side are left out. quadprog keeps no state
    between calls (each solve starts from scratch), so a session only keeps C, b and -g built:
    an update of b_eq or g writes that block alone, any other rebuilds them (~10 us at n = 10)."""

    def _build(self, qp, options, warm_start):
        import quadprog

        self._solve_qp = quadprog.solve_qp
        self._factorized = options.get("factorized", False)
        self._meq = qp.n_eq
        self._assemble(qp)

    def _assemble(self, qp):
        fin_in, fin_ub, fin_lb = np.isfinite(qp.b_in), np.isfinite(qp.ub), np.isfinite(qp.lb)
        eye = np.eye(qp.n)
        self._C = np.vstack([qp.A_eq, -qp.A_in[fin_in], -eye[fin_ub], eye[fin_lb]]).T
        self._b = np.concatenate([qp.b_eq, -qp.b_in[fin_in], -qp.ub[fin_ub], qp.lb[fin_lb]])
        self._b_eq = self._b[:qp.n_eq]  # the view that b_eq updates overwrite
        self._neg_g = -qp.g
        self._H = qp.H  # kept: qp.H is a property reading the QP's shared part

    def update(self, qp, changed):
        if changed is _ONLY_B_EQ:
            self._b_eq[...] = qp.b_eq
        elif changed is _ONLY_G:
            self._neg_g = -qp.g
        else:
            self._assemble(qp)
        self.qp = qp

    def _write(self, qp, changed):
        self._assemble(qp)

    def solve(self):
        qp = self.qp
        start = perf_counter()
        try:
            x, _, _, iterations, _, _ = self._solve_qp(self._H, self._neg_g, self._C, self._b, self._meq,
                                                       self._factorized)
        except ValueError as exc:  # quadprog reports failures only by raising
            solve_time = perf_counter() - start
            status = INFEASIBLE if "inconsistent" in str(exc) else NUMERICAL_ERROR
            return Solution(None, status, -1, solve_time, 0.0, self.name, str(exc), qp=qp)
        solve_time = perf_counter() - start
        return _solved(x, iterations.item(0), solve_time, self.name, None, qp)  # item: a Python int


class QuadprogBackend(_Backend):
    """quadprog (Goldfarb-Idnani). Needs H positive definite (else status numerical_error).

    Defaults: none (an exact active-set method). Options: ``factorized`` (H holds R^-1 of H = R'R).
    "constraints are inconsistent" -> infeasible.
    """

    name, module, distribution = "quadprog", "quadprog", "quadprog"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=False, data_update=False,
                                infeasibility_detection=True)
    defaults: dict[str, Any] = {}
    _session_class = _QuadprogSession

    def _known_options(self):
        return frozenset({"factorized"})



# ---------------------------------------------------------------------------------------------
# Clarabel (native API)
# ---------------------------------------------------------------------------------------------


class _ClarabelSession(_NativeSession):
    """Clarabel's ``DefaultSolver`` on ``[A_eq; A_in; I; -I] x + s = [b_eq; b_in; ub; -lb]``,
    s in {0} x R+ (rows with infinite right-hand side left out). An update of b_eq or g alone goes
    through Clarabel's data update (``solver.update(b=...)`` / ``update(q=...)``, ~2 us instead of
    ~140 us for a new solver at n = 10) when Clarabel allows one (not after its presolve removed
    rows: those with |b| >= ``presolve_infbound``, 1e20); any other update builds a new solver. An
    interior-point method: every solve starts cold."""

    def _build(self, qp, options, warm_start):
        import clarabel
        import scipy.sparse as sp

        self._clarabel, self._sp = clarabel, sp
        self._status_map = _enum_map(clarabel.SolverStatus, _CLARABEL_STATUS)
        self._settings = clarabel.DefaultSettings()
        for key, value in options.items():
            setattr(self._settings, key, value)
        self._write(qp, frozenset())

    def update(self, qp, changed):
        if changed is _ONLY_B_EQ and self._updatable:
            self._b_eq[...] = qp.b_eq
            self.solver.update(b=self._b)
        elif changed is _ONLY_G and self._updatable:
            self.solver.update(q=qp.g)
        else:
            self._write(qp, changed)
        self.qp = qp

    def _write(self, qp, changed):
        sp, clarabel = self._sp, self._clarabel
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
        status, info = self._status_map.get(sol.status, _FAILED)
        if status is SOLVED:  # sol.x is a new list at every access: one array of it
            return _solved(np.array(sol.x), sol.iterations, solve_time, self.name, sol, self.qp)
        return Solution(_solution_x(sol.x, status), status, sol.iterations, solve_time, 0.0, self.name, sol, info,
                        qp=self.qp)


_CLARABEL_STATUS = {
    "Solved": (SOLVED, None),
    "PrimalInfeasible": (INFEASIBLE, None),
    "AlmostPrimalInfeasible": (INFEASIBLE, None),
    "DualInfeasible": (INFEASIBLE, _DUAL),
    "AlmostDualInfeasible": (INFEASIBLE, _DUAL),
    "MaxIterations": (MAX_ITER, None),
    "MaxTime": (MAX_ITER, None),
}


class ClarabelBackend(_Backend):
    """Clarabel (interior point, sparse), native API ``clarabel.DefaultSolver``.

    Defaults: ``tol_gap_abs = tol_gap_rel = 1e-12``, ``tol_feas = 1e-10`` (the default gaps 1e-8 leave
    errors of ~1e-6 in x on (6.1) with cond(H) ~ 1e3), ``direct_solve_method = "qdldl"``
    (the automatic choice can be 4x slower), ``verbose = False``. "AlmostSolved" (only the reduced
    tolerances met) -> numerical_error. Options: the attributes of ``clarabel.DefaultSettings``.
    """

    name, module, distribution = "clarabel", "clarabel", "clarabel"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=False, hot_start=False, data_update=True,
                                infeasibility_detection=True)
    defaults = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-10, "direct_solve_method": "qdldl",
                "verbose": False}
    _session_class = _ClarabelSession

    def _known_options(self):
        import clarabel

        return _attribute_names(clarabel.DefaultSettings())



# ---------------------------------------------------------------------------------------------
# cvxpy
# ---------------------------------------------------------------------------------------------


#: Tight defaults for the solvers cvxpy may pick (names as in cvxpy.installed_solvers()).
CVXPY_DEFAULTS: dict[str, dict[str, Any]] = {
    "OSQP": {"eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True, "max_iter": 200000},
    "CLARABEL": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-10},
    "PIQP": {"eps_abs": 1e-10, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-12},
    "PROXQP": {"eps_abs": 1e-7, "eps_rel": 0.0, "check_duality_gap": True},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000},
}

#: Keyword arguments of cvxpy's Problem.solve itself (not solver settings).
_CVXPY_SOLVE_KWARGS = frozenset({"verbose", "warm_start", "ignore_dpp", "canon_backend", "enforce_dpp"})


class _CvxpySession(_NativeSession):
    """The QP as a cvxpy Problem (infinite rows left out), solved by ``self.solver_name``."""

    def _build(self, qp, options, warm_start):
        import cvxpy as cp

        self._cp = cp
        self._options = dict(options)
        self._solver_name = self._options.pop("__solver__")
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
        cp = self._cp
        start = perf_counter()
        try:
            self.problem.solve(solver=self._solver_name, **self._options)
        except (TypeError, ValueError, cp.error.SolverError) as exc:
            solve_time = perf_counter() - start
            text = str(exc)
            if any(word in text.lower() for word in ("unrecognized", "unknown", "unexpected keyword", "invalid")):
                raise UnknownOptionError(f"cvxpy:{self._solver_name}: rejected option(s) "
                                         f"{sorted(self._options)}: {text}") from None
            return Solution(None, NUMERICAL_ERROR, -1, solve_time, 0.0, self.name, text, qp=self.qp)
        solve_time = perf_counter() - start
        status, info = _CVXPY_STATUS.get(self.problem.status, (NUMERICAL_ERROR, None))
        iterations = self.problem.solver_stats.num_iters
        x = _solution_x(self._x.value, status, copy=True) if status is SOLVED else None
        return Solution(x, status, -1 if iterations is None else iterations, solve_time, 0.0, self.name,
                        self.problem.solver_stats, info, qp=self.qp)


_CVXPY_STATUS = {
    "optimal": (SOLVED, None),
    "infeasible": (INFEASIBLE, None),
    "infeasible_inaccurate": (INFEASIBLE, None),
    "unbounded": (INFEASIBLE, _DUAL),
    "unbounded_inaccurate": (INFEASIBLE, _DUAL),
    "user_limit": (MAX_ITER, None),
}


class CvxpyBackend(_Backend):
    """cvxpy, as "cvxpy" (the solver cvxpy itself picks for a QP: the first installed one of its
    ``QP_SOLVERS`` list) or "cvxpy:NAME" (any installed solver, via :meth:`variant`).

    Defaults: the tight settings of :data:`CVXPY_DEFAULTS` for the chosen solver. Options: cvxpy's
    ``Problem.solve`` keywords and the solver's settings; a setting the solver rejects raises
    UnknownOptionError. "optimal_inaccurate" -> numerical_error. Costs >= 1 ms per solve (problem
    compilation): for references and LPs, not for timing comparisons.
    """

    module, distribution = "cvxpy", "cvxpy"
    capabilities = Capabilities(dense=True, sparse=True, warm_start=False, hot_start=False, data_update=False,
                                infeasibility_detection=True)
    _session_class = _CvxpySession
    native_session = False

    def __init__(self, solver: str | None = None) -> None:
        self._solver = None if solver is None else solver.upper()
        self._defaults: dict | None = None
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
        if self._defaults is None:
            self._defaults = {"__solver__": self.solver_name, **CVXPY_DEFAULTS.get(self.solver_name, {})}
        return self._defaults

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

    def _options(self, options):
        if "__solver__" in options:
            raise UnknownOptionError(f"{self.name}: unknown option '__solver__'")
        return {**self.defaults, **options}

