"""One EPA problem structure: the workspace, the cached factorisations and the hot-start state.

:class:`EPAEngine` is what the QP backend and the allocator share. It calls the compiled core
(:mod:`solvers.epa.core`) or, when numba is missing or the core fails to compile, the NumPy
reference (:mod:`solvers.epa.reference`) after a one-time warning.
"""

from __future__ import annotations

import warnings

import numpy as np

from solvers.epa.options import NOT_POSITIVE_DEFINITE, RANK_DEFICIENT, STATUS_NAMES, EPAOptions, infeasible_code
from workbench.errors import NotConvexError, RankError

__all__ = ["EPAEngine", "cold_engine", "core_available", "EPAOutcome"]

_CORE = None
_CORE_ERROR = ""


def _load_core():
    """The compiled core function, or None (with a warning once) if it cannot be built/loaded."""
    global _CORE, _CORE_ERROR
    if _CORE is None and not _CORE_ERROR:
        try:
            from solvers.epa import core

            _CORE = core
        except Exception as exc:  # numba missing or broken: fall back to the reference  # noqa: BLE001
            _CORE_ERROR = f"{type(exc).__name__}: {exc}"
            warnings.warn(f"EPA: compiled core unavailable ({_CORE_ERROR}); using the NumPy reference",
                          RuntimeWarning, stacklevel=3)
    return _CORE


def core_available() -> tuple[bool, str]:
    """(True, "") if the compiled core is in use, else (False, reason)."""
    return _load_core() is not None, _CORE_ERROR


class EPAOutcome:
    """Plain result record (cheap to build in the hot path)."""

    __slots__ = ("u", "status", "exterior_iterations", "gp_iterations", "newton_steps", "alpha", "x")

    def __init__(self, u, status, exterior_iterations, gp_iterations, newton_steps, alpha, x):
        self.u, self.status = u, status
        self.exterior_iterations, self.gp_iterations = exterior_iterations, gp_iterations
        self.newton_steps = newton_steps
        self.alpha, self.x = alpha, x


class EPAEngine:
    """EPA for one structure (m variables, k equalities, p general inequalities).

    ``solve`` takes W as ``wscale * H`` (the QP form passes H and 0.5, the allocation form W and 1)
    and refactorises only what ``changed`` names ("W", "B", "A_in"; everything on the first call).
    With ``hot_start`` the final x and alpha of the last solve initialise the next one (6.3.5).
    """

    def __init__(self, m: int, k: int, p: int, options: EPAOptions, infeasible: str = "auto",
                 hot_start: bool = False, use_core: bool = True) -> None:
        self.m, self.k, self.p = m, k, p
        self.options = options
        mode = infeasible_code(infeasible)
        self.infeasible = infeasible
        self.hot_start = hot_start
        self.core = _load_core() if use_core else None
        ints, floats = options.pack()
        self._factored = False
        if self.core is not None:
            core = self.core
            self._run = core.epa_core
            self._ws = np.zeros(core.workspace_size(m, k, p, options.progress_window))
            self._iws = np.zeros(core.int_workspace_size(m), dtype=np.int64)
            self._ws[:core.FOPT_LEN] = floats
            self._info = self._ws[core.INFO:core.HEAD]  # the state the core keeps between calls (views)
            self._x = self._ws[core.HEAD:core.HEAD + m - k]
            self._iopt = self._iws[:core.IOPT_LEN]
            self._wscale_at = core.WSCALE
        else:
            self._info, self._x, self._iopt = np.zeros(5), np.zeros(m - k), np.zeros(10, dtype=np.int64)
            self._ws = self._iws = None  # the reference keeps its state in _info and _x
        self._iopt[:4] = ints
        self._iopt[5] = mode
        self._iopt[8] = 1 if hot_start else 0

    def reset(self) -> None:
        """Forget the hot-start state."""
        self._info[0] = 0.0
        self._x[:] = 0.0

    def solve(self, H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv, changed=None) -> EPAOutcome:
        if changed is None or not self._factored:
            refactor = 3
        elif not changed:
            refactor = 0
        else:
            refactor = 3 if "W" in changed or "B" in changed else (2 if "A_in" in changed else 0)
        if self.core is None:
            return self._solve_reference(H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv)
        self._iopt[4] = refactor
        ws = self._ws
        ws[self._wscale_at] = wscale
        u = np.empty(self.m)
        code = self._run(H, c_u, B, v, lb, ub, A_in, b_in, GB, Gv, ws, self._iws, u)
        if code >= NOT_POSITIVE_DEFINITE:
            self._factored = False
            self._raise(code)
        self._factored = True
        alpha, _, ext, gp, newton = self._info.tolist()
        return EPAOutcome(u, STATUS_NAMES[code], int(ext), int(gp), int(newton), alpha, self._x.copy())

    @staticmethod
    def _raise(code: int) -> None:
        if code == NOT_POSITIVE_DEFINITE:
            raise NotConvexError("H (W): expected a positive definite matrix; EPA solves strictly convex QPs only")
        if code == RANK_DEFICIENT:
            raise RankError("A_eq (B): expected full row rank; the equality constraints are linearly dependent")

    def _solve_reference(self, H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv) -> EPAOutcome:
        from solvers.epa.reference import solve_reference

        alpha_start = self._info[0] if self.hot_start else 0.0
        res = solve_reference(wscale * np.asarray(H), c_u, B, v, lb, ub, A_in, b_in, G_B=GB, G_v=Gv,
                              infeasible=self.infeasible, x_start=self._x.copy(), alpha_start=alpha_start,
                              options=self.options)
        self._factored = True
        self._info[0] = res.alpha
        self._x[:] = res.x
        return EPAOutcome(res.u, res.status, res.exterior_iterations, res.gp_iterations, res.newton_steps,
                          res.alpha, res.x)


_COLD_ENGINES: dict[tuple, EPAEngine] = {}


def cold_engine(m: int, k: int, p: int, options: EPAOptions, infeasible: str = "auto") -> EPAEngine:
    """The engine without hot start for one (size, options, mode), shared by one-shot solves in this
    process: a solve called with ``changed=None`` refactorises everything and uses no state of an
    earlier one, so only the workspace (set up once, ~10 us at (10, 5)) is reused."""
    key = (m, k, p, options, infeasible)
    engine = _COLD_ENGINES.get(key)
    if engine is None:
        engine = _COLD_ENGINES[key] = EPAEngine(m, k, p, options, infeasible)
    return engine
