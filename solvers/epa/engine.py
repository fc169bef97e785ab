"""One EPA problem structure: the workspace, the cached factorisations and the hot-start state.

:class:`EPAEngine` is what the QP backend and the allocator share. It calls the compiled core
(:mod:`solvers.epa.core`) or, when numba is missing or the core fails to compile, the NumPy
reference (:mod:`solvers.epa.reference`) after a one-time warning.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import numpy as np

from solvers.epa.options import (
    FOPT_LEN,
    HEAD,
    I_FACTOR_GIVEN,
    I_GP_MODE,
    I_HOT,
    I_REFACTOR,
    INFO,
    INFO_ALPHA,
    INFO_LEN,
    IOPT_LEN,
    NOT_POSITIVE_DEFINITE,
    RANK_DEFICIENT,
    REFACTOR_ALL,
    REFACTOR_INEQUALITIES,
    REFACTOR_NONE,
    STATUS_NAMES,
    WSCALE,
    EPAOptions,
    infeasible_code,
)
from workbench.errors import NotConvexError, RankError

__all__ = ["EPAEngine", "cold_engine", "core_available", "EPAOutcome", "counts_info"]

_CORE = None
_CORE_ERROR = ""


def _core_cache_is_empty() -> bool:
    """True if numba has no cached machine code of the core yet (its index files ``core.*.nbi`` live
    in ``__pycache__`` beside the source, or under ``NUMBA_CACHE_DIR``)."""
    folders = [Path(__file__).with_name("__pycache__")]
    if os.environ.get("NUMBA_CACHE_DIR"):
        folders.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    return not any(any(folder.rglob("core.*.nbi")) for folder in folders if folder.is_dir())


def _load_core():
    """The compiled core function, or None (with a warning once) if it cannot be built/loaded."""
    global _CORE, _CORE_ERROR
    if _CORE is None and not _CORE_ERROR:
        if _core_cache_is_empty():  # the first call compiles for tens of seconds: say so, even without a terminal
            print("workbench: compiling the EPA core with numba (first use only: about 25 s on 2 cores; "
                  "cached afterwards)", file=sys.stderr, flush=True)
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


def counts_info(counts) -> dict:
    """The ``info`` dict of a solve from the core's info slots ``[alpha, status, exterior, gp, newton]``
    (:data:`solvers.epa.options.INFO_ALPHA` ...)."""
    alpha, _, ext, gp, newton = counts
    return {"exterior_iterations": int(ext), "gp_iterations": int(gp), "newton_steps": int(newton), "alpha": alpha}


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

    :meth:`direct` is the closed loop's call: the compiled core on the workspace as it stands, after
    :meth:`prepare_direct` has set W's scale and what each call refactorises.

    With ``factor_given`` the H passed is not W / wscale but a lower-triangular factor L of it with a
    positive diagonal (W = wscale L L'), used as the core's Cholesky factor: the allocator passes R' of
    the QR of Wu, so W = Wu'Wu (condition number squared) is never formed.
    """

    def __init__(self, m: int, k: int, p: int, options: EPAOptions, infeasible: str = "auto",
                 hot_start: bool = False, use_core: bool = True, factor_given: bool = False) -> None:
        self.m, self.k, self.p = m, k, p
        self.factor_given = factor_given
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
            self._ws[:FOPT_LEN] = floats
            self._info = self._ws[INFO:INFO + INFO_LEN]  # the state the core keeps between calls (views)
            self._x = self._ws[HEAD:HEAD + m - k]
            self._iopt = self._iws[:IOPT_LEN]
        else:
            self._info, self._x = np.zeros(INFO_LEN), np.zeros(m - k)
            self._iopt = np.zeros(IOPT_LEN, dtype=np.int64)
            self._ws = self._iws = None  # the reference keeps its state in _info and _x
        self._iopt[:len(ints)] = ints
        self._iopt[I_GP_MODE] = mode
        self._iopt[I_HOT] = 1 if hot_start else 0
        self._iopt[I_FACTOR_GIVEN] = 1 if factor_given else 0

    @property
    def x(self) -> np.ndarray:
        """The nullspace point the last solve ended at (the hot start's x, 6.3.5): a view of the workspace."""
        return self._x

    def reset(self) -> None:
        """Forget the hot-start state."""
        self._info[INFO_ALPHA] = 0.0
        self._x[:] = 0.0

    def prepare_direct(self, wscale: float, refactor_each_call: bool) -> None:
        """Set up the workspace for :meth:`direct`: W = ``wscale`` H, and each call refactorises
        everything (a cold engine's one-shot solves) or nothing (the factorisation the last
        :meth:`solve` left: a session or an allocator whose W and B stay). Compiled core only."""
        self._ws[WSCALE] = wscale
        self._iopt[I_REFACTOR] = REFACTOR_ALL if refactor_each_call else REFACTOR_NONE

    def direct(self, H, c_u, B, v, lb, ub, A_in, b_in, GB, Gv) -> tuple[np.ndarray, int, list]:
        """One call of the compiled core as :meth:`prepare_direct` set it up: (u, status code, counts),
        counts the core's info slots ``[alpha, status, exterior, gp, newton]`` (:func:`counts_info`).
        Raises NotConvexError / RankError for the error codes of a factorisation. The hot path: no
        outcome record, no refactorisation logic."""
        u = np.empty(self.m)
        code = self._run(H, c_u, B, v, lb, ub, A_in, b_in, GB, Gv, self._ws, self._iws, u)
        if code >= NOT_POSITIVE_DEFINITE:
            self._factored = False
            self._raise(code)
        return u, code, self._info.tolist()

    def solve(self, H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv, changed=None) -> EPAOutcome:
        if self.core is None:
            return self._solve_reference(H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv)
        self._iopt[I_REFACTOR] = self._refactor_code(changed)
        self._ws[WSCALE] = wscale
        u, code, (alpha, _, ext, gp, newton) = self.direct(H, c_u, B, v, lb, ub, A_in, b_in, GB, Gv)
        self._factored = True
        return EPAOutcome(u, STATUS_NAMES[code], int(ext), int(gp), int(newton), alpha, self._x.copy())

    def _refactor_code(self, changed) -> int:
        """What the core refactorises: everything on the first call (``changed`` None or nothing
        factored yet) or when W or B changed, A_in N when A_in changed, else nothing."""
        if changed is None or not self._factored:
            return REFACTOR_ALL
        if "W" in changed or "B" in changed:
            return REFACTOR_ALL
        return REFACTOR_INEQUALITIES if "A_in" in changed else REFACTOR_NONE

    @staticmethod
    def _raise(code: int) -> None:
        if code == NOT_POSITIVE_DEFINITE:
            raise NotConvexError("H (W): expected a positive definite matrix; EPA solves strictly convex QPs only")
        if code == RANK_DEFICIENT:
            raise RankError("A_eq (B): expected full row rank; the equality constraints are linearly dependent")

    def _solve_reference(self, H, wscale, c_u, B, v, lb, ub, A_in, b_in, GB, Gv) -> EPAOutcome:
        from solvers.epa.reference import solve_reference

        alpha_start = self._info[INFO_ALPHA] if self.hot_start else 0.0
        H = np.asarray(H)
        W = wscale * (H @ H.T if self.factor_given else H)  # the reference factorises W itself
        res = solve_reference(W, c_u, B, v, lb, ub, A_in, b_in, G_B=GB, G_v=Gv,
                              infeasible=self.infeasible, x_start=self._x.copy(), alpha_start=alpha_start,
                              options=self.options)
        self._factored = True
        self._info[INFO_ALPHA] = res.alpha
        self._x[:] = res.x
        return EPAOutcome(res.u, res.status, res.exterior_iterations, res.gp_iterations, res.newton_steps,
                          res.alpha, res.x)


_COLD_ENGINES: dict[tuple, EPAEngine] = {}


def cold_engine(m: int, k: int, p: int, options: EPAOptions, infeasible: str = "auto",
                factor_given: bool = False) -> EPAEngine:
    """The engine without hot start for one (size, options, mode, form of H), shared by one-shot solves
    in this process: a solve called with ``changed=None`` refactorises everything and uses no state of
    an earlier one, so only the workspace (set up once, ~10 us at (10, 5)) is reused."""
    key = (m, k, p, options, infeasible, factor_given)
    engine = _COLD_ENGINES.get(key)
    if engine is None:
        engine = _COLD_ENGINES[key] = EPAEngine(m, k, p, options, infeasible, factor_given=factor_given)
    return engine
