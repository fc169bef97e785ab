"""EPA as a control allocator: ``allocate(prob, v, method="epa")`` and ``make_allocator("epa", prob)``.

The allocation problem (6.2) is solved with W = Wu'Wu, c_u = -2 W up (gamma plays no role: EPA
treats B u = v as a hard constraint). The core gets W as its factor L = R' from the QR of Wu
(Wu = Q R, so L L' = Wu'Wu), not W itself: a Cholesky factorisation of the formed W would square
the condition number of Wu (a Wu of condition 1e8 gives a W of 1e16, "not positive definite" in
floating point), while (6.35)-(6.38) need only a factor. When v is unattainable the status is "infeasible" and u is
the compromise of 6.2.4: the projection (6.15) of u*_E, followed by the gradient projection
(6.33)-(6.54) minimising ||Wv (B u - v)||^2 over the box when the singular values of Wv B are not all
equal (``infeasible="auto"``, default: the thesis' path, Theorem 6.2.1 with (6.32)); or always only
the projection (``"projection"``) or always both (``"gradient_projection"``). u is always inside
[umin, umax]; "max_iter" when an iteration limit was reached (u is then the last iterate projected into the box).
"""

from __future__ import annotations

import copy
import time

import numpy as np

from solvers.epa.engine import EPAEngine, cold_engine, counts_info
from solvers.epa.options import INFO_EXTERIOR, INFO_GP, STATUS_NAMES, EPAOptions
from workbench.allocation import AllocationProblem, AllocationResult
from workbench.allocation_fastpath import checked_result, clean_array, fast_results_apply
from workbench.errors import ArgumentTypeError, NotConvexError, RankError

__all__ = ["epa_allocate", "EPAAllocator", "weight_factor"]

_NO_INEQUALITIES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


_NOTHING: frozenset = frozenset()
_B_CHANGED: frozenset = frozenset({"B"})


def _no_inequalities(m: int) -> tuple[np.ndarray, np.ndarray]:
    if m not in _NO_INEQUALITIES:
        _NO_INEQUALITIES[m] = (np.zeros((0, m)), np.zeros(0))
    return _NO_INEQUALITIES[m]


class EPAAllocator:
    """Stateful EPA allocator ``alloc(v, B=None, umin=None, umax=None)`` with hot start (6.3.5).

    B, umin and umax may change between calls (B keeps its shape); the factorisations of W and B
    (6.35)-(6.38) are redone only when B changes. After the first call every call is one call of the
    compiled core (:meth:`EPAEngine.direct`), refactorising in the same call when B is new. With
    ``hot_start`` each call starts from the final nullspace point and penalty parameter of the previous one.

    Parameters
    ----------
    prob : the allocation problem (weights, preferred u, initial B and bounds).
    hot_start : reuse x* and alpha of the last call (6.3.5).
    infeasible : "auto" (default), "projection" (6.15) or "gradient_projection" (6.33).
    **options : fields of :class:`solvers.epa.options.EPAOptions` (unknown names: TypeError).
    """

    def __init__(self, prob: AllocationProblem, hot_start: bool = True, infeasible: str = "auto",
                 _one_shot: bool = False, **options) -> None:
        if not isinstance(prob, AllocationProblem):
            raise ArgumentTypeError(f"prob: expected a workbench.allocation.AllocationProblem, "
                                    f"got {type(prob).__name__}")
        self.options = EPAOptions.build(**options)
        if _one_shot:  # a single cold solve: the process-wide engine of this size will do
            self.engine = cold_engine(prob.m, prob.k, 0, self.options, infeasible, factor_given=True)
        else:
            self.engine = EPAEngine(prob.m, prob.k, 0, self.options, infeasible, hot_start=hot_start,
                                    factor_given=True)
        self._weight_factor = _kept_weight_factor(prob)  # the weights stay: new problems come from with_data
        self.infeasible = infeasible
        self._set_problem(copy.copy(prob))  # its own copy: a new B replaces the copy's B in place
        self._changed: frozenset | None = None  # None until the first solve has factorised
        self._refactor_each_call = False  # what the engine's direct calls refactorise (prepare_direct)

    def _set_problem(self, prob: AllocationProblem) -> None:
        self.prob = prob
        self._c_u = -2.0 * prob.W @ prob.up
        self._Wv = prob.Wv
        # Wv = I (the default): G_B = B and G_v = v are passed as they are, no product per call
        self._Wv_identity = bool(np.array_equal(prob.Wv, np.eye(prob.k)))
        self._v_shape = (prob.k,)
        self._fast_results = fast_results_apply(prob)
        self._set_B(prob.B)

    def _set_B(self, B: np.ndarray) -> None:
        self._B = np.ascontiguousarray(B)
        self._WvB = self._B if self._Wv_identity else np.ascontiguousarray(self._Wv @ B)

    def __call__(self, v, B=None, umin=None, umax=None) -> AllocationResult:
        changed = self._changed
        if umin is not None or umax is not None:
            self._set_problem(self.prob.with_data(B=B, umin=umin, umax=umax))
        elif B is not None:  # only B: replaced in the allocator's own problem, no new problem each call
            if not clean_array(B, self.prob.B.shape):  # the plain check converts or names the error
                B = self.prob.check_B(B)
            self.prob.B = B
            self._set_B(B)
        prob = self.prob
        if not clean_array(v, self._v_shape):
            v = prob.check_v(v)
        A_in, b_in = _no_inequalities(prob.m)
        engine = self.engine
        if engine.core is not None and changed is not None:
            # the closed loop: the core called directly; a new B refactorises in the same call
            return self._solve_fast(prob, v, A_in, b_in, refactor=B is not None)
        if B is not None and changed is not None:
            changed = _B_CHANGED
        start = time.perf_counter()
        out = engine.solve(self._weight_factor, 1.0, self._c_u, self._B, v, prob.umin, prob.umax, A_in, b_in, self._WvB,
                           self._Gv(v), changed=changed)  # None on the first call: factorise all
        elapsed = time.perf_counter() - start
        self._changed = _NOTHING
        if engine.core is not None:
            self._refactor_each_call = False
            engine.prepare_direct(1.0, refactor_each_call=False)  # _solve_fast's calls: W as given
        info = counts_info((out.alpha, None, out.exterior_iterations, out.gp_iterations, out.newton_steps))
        info["x"] = out.x
        return AllocationResult.build(prob, v, out.u, method="epa", status=out.status,
                                      iterations=out.exterior_iterations + out.gp_iterations, solve_time=elapsed,
                                      info=info)

    def _Gv(self, v: np.ndarray) -> np.ndarray:
        return v if self._Wv_identity else self._Wv @ v

    def _solve_fast(self, prob: AllocationProblem, v, A_in, b_in, refactor: bool) -> AllocationResult:
        """A call with W and the weights unchanged: the engine's direct call on its workspace, without the
        outcome record; ``refactor`` (a new B) factorises (6.35)-(6.38) afresh in the same call, as
        :meth:`EPAEngine.solve` does for a changed B."""
        engine = self.engine
        if refactor != self._refactor_each_call:
            engine.prepare_direct(1.0, refactor_each_call=refactor)
            self._refactor_each_call = refactor
        start = time.perf_counter()
        try:
            u, code, counts = engine.direct(self._weight_factor, self._c_u, self._B, v, prob.umin, prob.umax, A_in,
                                            b_in, self._WvB, self._Gv(v))
        except (NotConvexError, RankError):
            self._changed = None  # the workspace holds no valid factorisation: the next call factorises all
            raise
        elapsed = time.perf_counter() - start
        info = counts_info(counts)
        info["x"] = engine.x.copy()
        iterations = int(counts[INFO_EXTERIOR] + counts[INFO_GP])
        if self._fast_results:  # the loop's result: one compiled pass, the statuses of AllocationResult.build
            return checked_result(prob, v, u, "epa", STATUS_NAMES[code], iterations, elapsed, info)
        return AllocationResult.build(prob, v, u, method="epa", status=STATUS_NAMES[code], iterations=iterations,
                                      solve_time=elapsed, info=info)


def weight_factor(Wu: np.ndarray) -> np.ndarray:
    """L, lower triangular with a positive diagonal, with L L' = Wu'Wu = W: R' of the QR of Wu, each row
    of R signed so that its diagonal entry is positive. Backward stable in Wu (the condition number of L
    is that of Wu); a diagonal Wu gives L = |Wu| exactly."""
    Wu = np.asarray(Wu, dtype=float)
    if not np.any(Wu - np.diag(np.diag(Wu))):  # diagonal (the default I): no QR needed
        return np.diag(np.abs(np.diag(Wu)))
    R = np.linalg.qr(Wu, mode="r")
    signs = np.where(np.diag(R) < 0.0, -1.0, 1.0)
    return np.ascontiguousarray((R * signs[:, None]).T)


#: (Wu, weight_factor(Wu)) of the last problem seen: the copies that ``with_data`` makes share Wu, so the
#: one-shot solves of a loop, ``allocate(prob.with_data(B=B), v, "epa")``, factorise it once. Holding Wu
#: keeps its identity from being reused by another array.
_LAST_FACTOR: list = [None, None]


def _kept_weight_factor(prob: AllocationProblem) -> np.ndarray:
    """:func:`weight_factor` of prob.Wu, kept for the last Wu (by identity)."""
    if _LAST_FACTOR[0] is not prob.Wu:
        _LAST_FACTOR[:] = prob.Wu, weight_factor(prob.Wu)
    return _LAST_FACTOR[1]


def epa_allocate(prob: AllocationProblem, v, *, infeasible: str = "auto", **options) -> AllocationResult:
    """Allocate v with EPA (Algorithm 1), one cold solve; see :class:`EPAAllocator` for the options."""
    return EPAAllocator(prob, hot_start=False, infeasible=infeasible, _one_shot=True, **options)(v)
