"""EPA as a backend of :mod:`workbench.qp` (entry point ``epa``).

The QP ``min 1/2 x'Hx + g'x s.t. A_eq x = b_eq, A_in x <= b_in, lb <= x <= ub`` is (6.2) with
(6.65) for W = H/2 and c_u = g. EPA needs H positive definite (a strictly convex QP): a
semidefinite H raises NotConvexError (EPA's nullspace method needs the Cholesky factor of W, (6.35);
a proximal-point loop around it was not built), and so does a badly scaled H unless the presolve's
scaling or Jacobi scaling makes it well conditioned (:meth:`EPABackend.solve`). "solved" is claimed
only with the optimality certificate of step 5 (:func:`solvers.epa.reference.certified_optimum`);
a feasible end it cannot certify is "numerical_error". Dependent equality rows are dropped when
consistent ("infeasible" when not, one-shot solves; a session raises RankError). Equalities + box + general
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
import scipy.linalg

from solvers.epa.engine import EPAEngine, cold_engine, core_available, counts_info
from solvers.epa.options import DEFAULT_OPTIONS, INFO_EXTERIOR, INFO_GP, STATUS_NAMES, EPAOptions
from solvers.qp._base import jacobi_scaling, scaled_hessian
from workbench.errors import NotConvexError, RankError
from workbench.qp import CHANGED_ONE, QP, Capabilities, Solution, Status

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
        self._presolving = False  # inside _presolved: a NotConvexError there is not presolved again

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
        accepted and ignored: EPA starts from its own initial solution (6.36). Two inputs that the
        core rejects are solved after a transformation (no cost on the other calls): a positive H whose
        Cholesky factor the core finds numerically singular, through the interface's presolve (its
        scaling of H and of the rows, :meth:`_presolved`) when the QP has general inequalities, else
        after Jacobi scaling (x = d y, :func:`solvers.qp._base.jacobi_scaling`); the optimality
        certificate of the core's step 5 keeps "solved" honest on the transformed QP (on the medium
        qp-robustness corpus the 40 badly scaled QPs with inequalities that raised NotConvexError are
        all "solved" within the corpus' tolerances); dependent
        equality rows, without the dependent rows when they are consistent, else "infeasible"
        (:func:`independent_rows`)."""
        start = time.perf_counter()
        try:
            return self._confirmed(self._solve(qp, options, start), qp, options, start)
        except NotConvexError:
            if qp.A_in.shape[0] and not self._presolving:  # badly scaled rows too: the interface's scaling
                return self._presolved(qp, options)
            d = jacobi_scaling(qp.H)
            if d is None:  # not positive, or not badly scaled
                raise
            return _unscaled(self._solve(_jacobi_scaled(qp, d), options, start), d, qp)
        except RankError:
            return self._solve_independent(qp, options, start)

    def _presolved(self, qp: QP, options: dict) -> Solution:
        """``qp`` through the interface's presolve (workbench.presolve: its scaling of H and of the rows),
        mapped back; a NotConvexError of the presolved QP's solve is raised."""
        from workbench.qp import solve_qp

        self._presolving = True
        try:
            return solve_qp(qp, self.name, presolve=True, **options)
        finally:
            self._presolving = False

    def _confirmed(self, sol: Solution, qp: QP, options: dict, start: float) -> Solution:
        """``sol``, unless it claims "infeasible" for a QP with equality or general inequality rows and a
        re-solve at CONFIRM_PROGRESS_TOL ends feasible: "solved", or "numerical_error" when its end is
        feasible but the optimality certificate fails (that status then stands). The minimum-progress
        stop measures progress in the nullspace coordinates, so on an ill-conditioned H it can end a
        feasible QP's exterior path short of feasibility (6.8e8-conditioned corpus QPs); only such claims
        pay the second solve."""
        if sol.status is not Status.INFEASIBLE or not (qp.A_eq.shape[0] or qp.A_in.shape[0]) \
                or options.get("progress_tol", 1.0) <= CONFIRM_PROGRESS_TOL:
            return sol
        retry = self._solve(qp, {**options, "progress_tol": CONFIRM_PROGRESS_TOL}, start)
        if retry.status not in _FEASIBLE_ENDS:  # confirmed, or the re-solve ran out of iterations
            return sol
        info = {**retry.info, "first_status": "infeasible"}
        return Solution(retry.x, retry.status, sol.iterations + retry.iterations, time.perf_counter() - start,
                        retry.setup_time, "epa", retry.raw, info, None, qp)

    def _solve(self, qp: QP, options: dict, start: float) -> Solution:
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

    def _solve_independent(self, qp: QP, options: dict, start: float) -> Solution:
        """The QP without its dependent equality rows (RankError from the core): solved when the rows
        dropped are consistent with the kept ones, "infeasible" (with the reduced problem's point, in
        the box) when they are not; a RankError again if no row can be dropped."""
        keep, consistent = independent_rows(qp.A_eq, qp.b_eq)
        if keep.size == qp.A_eq.shape[0]:
            raise RankError("A_eq: expected full row rank; the equality constraints are linearly dependent "
                            "at the core's tolerance but not at the rank-revealing QR's")
        reduced = QP(qp.H, qp.g, qp.A_eq[keep], qp.b_eq[keep], qp.A_in, qp.b_in, qp.lb, qp.ub, check_convexity=False)
        sol = self.solve(reduced, **options)
        status = sol.status if consistent else Status.INFEASIBLE
        return Solution(sol.x, status, sol.iterations, time.perf_counter() - start, 0.0, "epa", sol.raw,
                        {**sol.info, "dropped_equality_rows": int(qp.A_eq.shape[0] - keep.size)}, None, qp)

    def session(self, qp: QP, **options) -> EPASession:
        return EPASession(qp, **options)


#: Statuses of a re-solve that end the exterior path feasible, refuting an "infeasible" claim.
_FEASIBLE_ENDS = (Status.SOLVED, Status.NUMERICAL_ERROR)
#: The minimum-progress tolerance of the re-solve that confirms an "infeasible" claim (:meth:`EPABackend._confirmed`).
CONFIRM_PROGRESS_TOL = 1e-13

#: Relative tolerances of :func:`independent_rows`: a row of A_eq is dependent when its pivot in the
#: rank-revealing QR is below DEPENDENT_ROW_TOL of the largest; the dropped rows are consistent when
#: their right-hand side is the combination of the kept ones' to CONSISTENT_ROW_TOL of its magnitude.
DEPENDENT_ROW_TOL = 1e-10
CONSISTENT_ROW_TOL = 1e-9


def independent_rows(A_eq: np.ndarray, b_eq: np.ndarray) -> tuple[np.ndarray, bool]:
    """(indices of a maximal set of independent rows of A_eq, in their order; whether the other rows'
    b_eq agree). The rows come from the column-pivoted QR of A_eq' (rank-revealing: |R_jj| decrease);
    a dropped row a_d = C A_k (least squares) is consistent when |b_d - C b_k| <= CONSISTENT_ROW_TOL
    (|b_d| + |C| |b_k|), i.e. to rounding of the data, whatever its scale."""
    _, R, pivots = scipy.linalg.qr(A_eq.T, mode="economic", pivoting=True)
    pivot_size = np.abs(np.diagonal(R))
    rank = int(np.sum(pivot_size > DEPENDENT_ROW_TOL * pivot_size[0])) if pivot_size.size else 0
    keep, drop = np.sort(pivots[:rank]), np.sort(pivots[rank:])
    if drop.size == 0:
        return keep, True
    C = np.linalg.lstsq(A_eq[keep].T, A_eq[drop].T, rcond=None)[0].T
    miss = np.abs(b_eq[drop] - C @ b_eq[keep])
    size = np.abs(b_eq[drop]) + np.abs(C) @ np.abs(b_eq[keep])
    return keep, bool(np.all(miss <= CONSISTENT_ROW_TOL * np.maximum(size, np.finfo(float).tiny)))


def _jacobi_scaled(qp: QP, d: np.ndarray) -> QP:
    """The QP in y = x / d (d from jacobi_scaling): Hessian dHd, gradient d g, columns of the constraint
    matrices times d, bounds divided by d."""
    return QP(scaled_hessian(qp.H, d), d * qp.g, qp.A_eq * d, qp.b_eq, qp.A_in * d, qp.b_in, qp.lb / d, qp.ub / d,
              check_convexity=False)


def _unscaled(sol: Solution, d: np.ndarray, qp: QP) -> Solution:
    """The Solution of the Jacobi-scaled QP mapped back to x = d y (for the original qp)."""
    x = None if sol.x is None else d * sol.x
    return Solution(x, sol.status, sol.iterations, sol.solve_time, 0.0, "epa", sol.raw,
                    {**sol.info, "jacobi_scaled": True}, None, qp)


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
