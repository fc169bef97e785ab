"""EPA as a backend of :mod:`workbench.qp` (entry point ``epa``).

The QP ``min 1/2 x'Hx + g'x s.t. A_eq x = b_eq, A_in x <= b_in, lb <= x <= ub`` is (6.2) with
(6.65) for W = H/2 and c_u = g. EPA needs H positive definite (a strictly convex QP) and A_eq of
full row rank; otherwise it raises NotConvexError / RankError. Equalities + box + general
inequalities are handled; when the constraints are inconsistent the status is "infeasible" and x is
the compromise of 6.2.4: x*_E projected onto the box (6.15), followed by the gradient projection
(6.33) to the box-feasible x minimising ||A_eq x - b_eq||^2 (Wv = I) when the singular values of A_eq
are not all equal (option ``infeasible="auto"``, default; ``"projection"``: only (6.15);
``"gradient_projection"``: always both). The gradient projection ignores general inequalities,
which may then be violated.

Options: ``infeasible`` and every field of :class:`solvers.epa.options.EPAOptions`.
``Solution.info`` holds ``exterior_iterations``, ``gp_iterations``, ``newton_steps`` and ``alpha``.
"""

from __future__ import annotations

import time

import numpy as np

from solvers.epa.engine import EPAEngine, cold_engine, core_available, counts_info
from solvers.epa.options import DEFAULT_OPTIONS, INFO_EXTERIOR, INFO_GP, STATUS_NAMES, EPAOptions
from workbench.qp import CHANGED_ONE, QP, Capabilities, Solution

__all__ = ["EPABackend", "EPASession"]


def _split_options(options: dict) -> tuple[EPAOptions, str]:
    if not options:
        return DEFAULT_OPTIONS, "auto"
    options = dict(options)
    infeasible = options.pop("infeasible", "auto")
    return EPAOptions.build(**options), infeasible


class EPABackend:
    """The Exterior Point Algorithm of thesis chapter 6 behind the Backend protocol."""

    name = "epa"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=True, data_update=True,
                                infeasibility_detection=True, general_inequalities=True)

    def __init__(self) -> None:
        self._plain: dict[tuple, EPAEngine] = {}  # default options, keyed by size only (the hot path)

    def version(self) -> str:
        from importlib.metadata import PackageNotFoundError, version

        try:
            own = version("ca-workbench")
        except PackageNotFoundError:  # running from a source tree that is not installed
            own = "unknown"
        ok, _ = core_available()
        return f"{own} ({'numba core' if ok else 'NumPy reference'})"

    def available(self) -> tuple[bool, str]:
        return True, ""

    def solve(self, qp: QP, warm_start: np.ndarray | None = None, **options) -> Solution:
        """One cold solve (the workspace of this size is reused, nothing else). ``warm_start`` is
        accepted and ignored: EPA starts from its own initial solution (6.36)."""
        start = time.perf_counter()
        if not options:
            size = qp.A_eq.shape + qp.A_in.shape  # (k, n, p, n)
            engine = self._plain.get(size)
            if engine is None:
                engine = self._plain[size] = _plain_engine(size[1], size[0], size[2])
            if engine.core is not None:
                A_eq, b_eq = qp.A_eq, qp.b_eq
                u, code, counts = engine.direct(qp.H, qp.g, A_eq, b_eq, qp.lb, qp.ub, qp.A_in, qp.b_in, A_eq, b_eq)
                return _lazy_solution(u, code, counts, time.perf_counter() - start, qp)
        else:
            engine = cold_engine(qp.n, qp.A_eq.shape[0], qp.A_in.shape[0], *_split_options(options))
        out = engine.solve(qp.H, 0.5, qp.g, qp.A_eq, qp.b_eq, qp.lb, qp.ub, qp.A_in, qp.b_in, qp.A_eq, qp.b_eq)
        return _solution(out, qp, time.perf_counter() - start)

    def session(self, qp: QP, **options) -> EPASession:
        return EPASession(qp, **options)


def _plain_engine(m: int, k: int, p: int) -> EPAEngine:
    """A cold engine with the default options whose direct calls refactorise all, W = 0.5 H."""
    engine = EPAEngine(m, k, p, DEFAULT_OPTIONS)
    if engine.core is not None:
        engine.prepare_direct(0.5, refactor_each_call=True)
    return engine


def _lazy_solution(u, code: int, counts: list, solve_time: float, qp: QP) -> Solution:
    """The :class:`_LazySolution` of a direct core call."""
    sol = _new_solution(_LazySolution)
    sol.x, sol.status, sol.iterations, sol.solve_time, sol.setup_time = (
        u, _STATUS_OF_CODE[code], int(counts[INFO_EXTERIOR] + counts[INFO_GP]), solve_time, 0.0)
    sol.solver, sol.raw, sol._info, sol._qp, sol._objective, sol._residual = "epa", None, None, qp, None, None
    sol._counts = counts
    return sol


def _solution(out, qp: QP, solve_time: float) -> Solution:
    """The Solution of an engine outcome (the plain constructor: measured 0.43 us against 0.54 through
    ``Solution.solved`` plus setting status and info)."""
    info = counts_info((out.alpha, None, out.exterior_iterations, out.gp_iterations, out.newton_steps))
    return Solution(out.u, out.status, out.exterior_iterations + out.gp_iterations, solve_time, 0.0, "epa", out,
                    info, None, qp)


class _LazySolution(Solution):
    """The Solution of a direct core call (one-shot solves with the default options, a session's solves
    after its first): ``info`` is built from the core's counts when first read (a closed loop rarely
    reads it); ``raw`` is None (the engine's outcome record is not built)."""

    __slots__ = ("_counts",)

    @property
    def info(self) -> dict:
        if self._info is None:
            self._info = counts_info(self._counts)
        return self._info

    @info.setter
    def info(self, value: dict) -> None:
        self._info = value


class EPASession:
    """A persistent EPA workspace: factorisations are kept while H and A_eq are unchanged and each
    solve hot-starts from the last x and alpha (6.3.5) unless ``hot_start=False``.

    A solve with nothing structural changed since the last one (the closed loop: g, b_eq, b_in, lb, ub)
    calls the compiled core directly (no engine call, no outcome record, ``info`` built lazily):
    measured 4.6 -> 2.7 us per solve at (10, 5)."""

    def __init__(self, qp: QP, hot_start: bool = True, **options) -> None:
        opts, infeasible = _split_options(options)
        self.qp = qp
        self.engine = EPAEngine(qp.n, qp.A_eq.shape[0], qp.A_in.shape[0], opts, infeasible, hot_start=hot_start)
        self._changed: frozenset[str] = _NOTHING  # engine names ("W", "B", "A_in") since the last solve
        self._fast = False  # set after a successful engine solve: the workspace is factored for direct calls
        self._direct = self.engine.direct if self.engine.core is not None else None
        self._fixed = self._fixed_arrays(qp)  # the arrays other than g and b_eq, read once per structural update

    def update(self, qp: QP, changed: frozenset[str]) -> None:
        self.qp = qp
        if changed is _ONLY_B_EQ or changed is _ONLY_G:  # the closed loop: the fixed arrays stay
            return
        self._fixed = self._fixed_arrays(qp)
        if not changed.isdisjoint(_ENGINE_NAMES):  # vectors need no refactorisation
            self._changed = self._changed.union(_ENGINE_NAMES[c] for c in changed if c in _ENGINE_NAMES)

    @staticmethod
    def _fixed_arrays(qp: QP) -> tuple:
        """What the fast path reads besides g and b_eq: the QP's other arrays."""
        return qp.H, qp.A_eq, qp.lb, qp.ub, qp.A_in, qp.b_in

    def solve(self) -> Solution:
        qp = self.qp
        if self._fast and not self._changed:  # the closed loop: the engine's direct call
            H, A_eq, lb, ub, A_in, b_in = self._fixed
            start = time.perf_counter()
            b_eq = qp.b_eq
            u, code, counts = self._direct(H, qp.g, A_eq, b_eq, lb, ub, A_in, b_in, A_eq, b_eq)
            return _lazy_solution(u, code, counts, time.perf_counter() - start, qp)
        self._fast = False
        start = time.perf_counter()
        out = self.engine.solve(qp.H, 0.5, qp.g, qp.A_eq, qp.b_eq, qp.lb, qp.ub, qp.A_in, qp.b_in, qp.A_eq,
                                qp.b_eq, self._changed)
        solve_time = time.perf_counter() - start
        self._changed = _NOTHING
        if self._direct is not None:  # the next solves refactorise nothing unless told: the fast path's state
            self.engine.prepare_direct(0.5, refactor_each_call=False)
            self._fast = True
        return _solution(out, qp, solve_time)


#: QP fields whose change the engine must know about (to refactorise), by its names for them.
_ENGINE_NAMES = {"H": "W", "A_eq": "B", "A_in": "A_in"}
_NOTHING: frozenset[str] = frozenset()
_ONLY_G = CHANGED_ONE["g"]
_new_solution = object.__new__

_STATUS_OF_CODE = tuple(STATUS_NAMES[code] for code in range(len(STATUS_NAMES)))
_ONLY_B_EQ = CHANGED_ONE["b_eq"]  # the closed loop's update, by identity (see workbench.qp.Session.update)
