"""The common QP interface: problem, solution, status, backend registry, one-shot and persistent solves.

Every solver in the workbench (EPA and the external ones) is reached through this module::

    qp = QP(H, g, A_eq=None, b_eq=None, A_in=None, b_in=None, lb=None, ub=None)
    sol = solve_qp(qp, solver="daqp")          # min 1/2 x'Hx + g'x  s.t.  A_eq x = b_eq, A_in x <= b_in, lb <= x <= ub
    session = QPSolver("osqp", qp)             # keeps the solver's workspace
    session.update(g=new_g); session.solve()   # warm start from the last solution

Backends are found through the entry-point group ``workbench.qp_solvers`` (declared in
pyproject.toml) or registered at run time with :func:`register_solver`; this module never imports an
implementation. A backend is an object with the :class:`Backend` interface.

The allocation problems (6.1) and (6.2) of the thesis become QPs through
:meth:`workbench.allocation.AllocationProblem.to_qp`.

What is hand-tuned for the closed loop (the cheap finiteness test, the update of g or b_eq alone,
the adapters' Solution constructor) lives in :mod:`workbench.qp_fastpath`; this module is the
plain, validated path.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from importlib.metadata import entry_points
from operator import attrgetter
from typing import Any, Protocol

import numpy as np

from workbench import presolve as _presolve
from workbench import qp_fastpath
from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    NotConvexError,
    SolverUnavailableError,
    UnknownNameError,
    UnknownOptionError,
)
from workbench.qp_fastpath import (
    ONLY_B_EQ,
    ONLY_G,
    UNCHANGED,
    all_finite,
    check_pack,
    relative_violation,
    solver_update,
    vector_check,
)

__all__ = [
    "QP",
    "Status",
    "Solution",
    "Capabilities",
    "Backend",
    "Session",
    "ResolveSession",
    "PresolvedSession",
    "solve_qp",
    "QPSolver",
    "register_solver",
    "get_backend",
    "available_solvers",
    "solver_info",
]

#: Relative tolerance of the symmetry and positive-semidefiniteness checks of H.
SYMMETRY_TOL = 1e-9
PSD_TOL = 1e-10
#: The post-solve check of every backend's "solved" (and of the x it returns with "infeasible"):
#: x finite and its largest constraint violation (equalities, inequalities, bounds) at most
#: RESIDUAL_TOL times the data's scale, ``max(|b_eq|, |b_in|, |lb|, |ub|, max_i sum_j |a_ij x_j|)``
#: over the finite entries (so the check is invariant to a common scaling of the constraints).
RESIDUAL_TOL = 1e-6

_FIELDS = ("H", "g", "A_eq", "b_eq", "A_in", "b_in", "lb", "ub")
_FIELD_SET = frozenset(_FIELDS)
_FINITE_FIELDS = frozenset(("H", "g", "A_eq", "b_eq", "A_in"))
_FLOAT64 = np.dtype(np.float64)
_VECTOR_FIELDS = frozenset(("g", "b_eq"))  # checked for finiteness only (no bound order, no PSD)
#: The ``changed`` set of a one-field update, built once (QPSolver.update passes these very objects,
#: so sessions can dispatch on them by identity or as cheap dict keys: a frozenset caches its hash).
CHANGED_ONE = {name: frozenset((name,)) for name in _FIELDS} | {"g": ONLY_G, "b_eq": ONLY_B_EQ}


_KEEP: Any = UNCHANGED  # QPSolver.update's default: "not given"


class Status(str, enum.Enum):
    """Outcome of a solve, common to all backends (the rules every backend is held to are those of
    :func:`checked`):

    * ``SOLVED``: x is finite and satisfies the constraints to :data:`RESIDUAL_TOL` of the data's
      scale (checked by the interface, whatever the backend says);
    * ``INFEASIBLE``: the backend certified (primal or dual) infeasibility; x is None or a point
      inside the bounds (the backend's compromise);
    * ``MAX_ITER``: an iteration or time limit was reached; x is the last iterate if finite;
    * ``NUMERICAL_ERROR``: anything else, including a backend's "solved" or "infeasible" that the
      check refuted (``info["backend_status"]`` then holds the claim); x as for MAX_ITER;
    * ``INEXACT`` (allocation results only; a QP backend never returns it): the allocation method's
      u, inside the box, misses v beyond the "solved" tolerance, and v was not shown to be
      unattainable (a saturating generalised inverse, a regularisation, a finite gamma in (6.1)).
      See :meth:`workbench.allocation.AllocationProblem.checked_status` for the exact rule.
    """

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL_ERROR = "numerical_error"
    INEXACT = "inexact"

    def __str__(self) -> str:
        return self.value


_SOLVED = Status.SOLVED


# ---------------------------------------------------------------------------------------------
# The problem
# ---------------------------------------------------------------------------------------------


def _as_float_array(name: str, value: Any, ndim: int) -> np.ndarray:
    """``value`` as a C-contiguous float64 array of ``ndim`` dimensions (a copy if it was not one):
    backends hand the arrays to C code, some of which ignores strides (OSQP's update reads a
    strided vector as if it were contiguous). Complex data is refused (NumPy would drop the
    imaginary part with a warning)."""
    if np.iscomplexobj(value):
        raise ArgumentTypeError(f"{name}: expected a real array, got complex entries")
    try:
        arr = np.ascontiguousarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DimensionError(f"{name}: expected a real array, got {type(value).__name__} ({exc})") from None
    if ndim == 1 and arr.ndim == 0:
        arr = arr.reshape(1)
    if ndim == 2 and arr.ndim == 1 and name.startswith("A_"):
        arr = arr.reshape(1, -1)
    if arr.ndim != ndim:
        raise DimensionError(f"{name}: expected a {ndim}-D array, got shape {arr.shape}")
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name}: expected finite entries, found NaN or inf")


def _check_no_nan(name: str, arr: np.ndarray) -> None:
    if np.isnan(arr).any():
        raise NonFiniteError(f"{name}: expected numbers, found NaN")


def _check_psd(H: np.ndarray) -> None:
    scale = max(1.0, float(np.abs(H).max(initial=0.0)))
    if not np.allclose(H, H.T, rtol=0.0, atol=SYMMETRY_TOL * scale):
        raise NotConvexError("H: expected a symmetric matrix (|H - H'| <= 1e-9 max|H|)")
    if H.shape[0] and np.linalg.eigvalsh(H)[0] < -PSD_TOL * scale * H.shape[0]:
        raise NotConvexError("H: expected a positive semidefinite matrix, found a negative eigenvalue")


class _Rest:
    """The fields of a QP other than g and b_eq, in one object that the snapshots of a closed loop
    (which change only g or b_eq) share: such a snapshot then references 4 objects, not 9. That
    matters on the hot path: every reference taken or dropped touches the referenced object, and
    after a solve those are out of cache (measured: ~1 us of a DAQP update + solve at n = 10)."""

    __slots__ = ("H", "A_eq", "A_in", "b_in", "lb", "ub", "check_pack", "reduction")

    def __init__(self) -> None:
        self.check_pack = None  # the constraints packed for the post-solve check, made at the first check
        self.reduction = None  # the presolve's Reduction (workbench.presolve), made at the first presolved solve


_REST_FIELDS = ("H", "A_eq", "A_in", "b_in", "lb", "ub")


def _shared(name: str, doc: str) -> property:
    """A read-only QP field kept in the shared part (an attrgetter property reads it in C: ~0.04 us
    less per read than a Python-level property, and the adapters read several per solve)."""
    return property(attrgetter(f"_rest.{name}"), doc=doc)


class QP:
    """Dense convex QP ``min 1/2 x'Hx + g'x  s.t.  A_eq x = b_eq, A_in x <= b_in, lb <= x <= ub``.

    Validated when constructed: shapes agree, entries are finite (bounds and ``b_in`` may be
    infinite in the direction where that means "no constraint"), H is symmetric and positive
    semidefinite, ``lb <= ub``. Every violation raises a ``ValueError`` subclass naming the field.
    Missing parts are stored as empty arrays (0 rows) and infinite bounds, so that backends never
    need to test for ``None``. A changed QP is a new one (:meth:`replace`, ``QPSolver.update``)
    that shares the unchanged arrays with the old one, so do not assign to the fields (H, A_eq,
    A_in, b_in, lb and ub are read-only properties; g, b_eq and n plain slots) nor write into them.

    Parameters
    ----------
    check_convexity
        Run the O(n^3) symmetry / PSD test of H (default True). A caller that has already checked
        the same H (a closed loop that only changes g) may skip it.
    """

    __slots__ = ("g", "b_eq", "n", "_rest")

    H = _shared("H", "Hessian (n, n).")
    A_eq = _shared("A_eq", "Equality constraint matrix (n_eq, n).")
    A_in = _shared("A_in", "Inequality constraint matrix (n_in, n).")
    b_in = _shared("b_in", "Inequality right-hand side (n_in,), +inf allowed.")
    lb = _shared("lb", "Lower bounds (n,), -inf allowed.")
    ub = _shared("ub", "Upper bounds (n,), +inf allowed.")

    def __init__(
        self,
        H,
        g,
        A_eq=None,
        b_eq=None,
        A_in=None,
        b_in=None,
        lb=None,
        ub=None,
        *,
        check_convexity: bool = True,
    ) -> None:
        H = _as_float_array("H", H, 2)
        n = H.shape[0]
        if H.shape != (n, n):
            raise DimensionError(f"H: expected a square matrix, got shape {H.shape}")
        g = _as_float_array("g", g, 1)
        if g.shape != (n,):
            raise DimensionError(f"g: expected shape ({n},) to match H, got {g.shape}")
        rest = self._rest = _Rest()
        rest.A_eq, self.b_eq = self._constraint_pair("A_eq", "b_eq", A_eq, b_eq, n)
        rest.A_in, rest.b_in = self._constraint_pair("A_in", "b_in", A_in, b_in, n)
        rest.lb = self._bound("lb", lb, n, -np.inf)
        rest.ub = self._bound("ub", ub, n, np.inf)
        rest.H, self.g, self.n = H, g, n
        self._check_values(_FIELDS if check_convexity else tuple(f for f in _FIELDS if f != "H"))
        if not check_convexity:
            _check_finite("H", H)

    def _check_values(self, names) -> None:
        """Finiteness, bound order and (for H) symmetry / PSD of the named fields.

        One cheap NumPy reduction per field decides that all is well; only a field that fails it
        gets the detailed diagnosis (so a valid update costs ~1-2 us per field, not ~5)."""
        for name in names:
            arr = getattr(self, name)
            if name in _FINITE_FIELDS:
                if not all_finite(arr):
                    _check_finite(name, arr)
            elif name == "b_in":
                if arr.size and not arr.min() > -np.inf:  # False for NaN and -inf
                    _check_no_nan("b_in", arr)
                    raise NonFiniteError("b_in: expected finite or +inf entries, found -inf (infeasible row)")
        if "lb" in names or "ub" in names:
            with np.errstate(invalid="ignore"):  # inf - inf is NaN, diagnosed below
                gap = self.ub - self.lb  # >= 0 everywhere unless NaN, lb = +inf, ub = -inf or lb > ub
            if gap.size and not gap.min() >= 0.0:
                self._diagnose_bounds()
        if "H" in names:
            _check_psd(self.H)

    def _diagnose_bounds(self) -> None:
        """Raise the specific error for bounds that failed the cheap test in _check_values."""
        _check_no_nan("lb", self.lb)
        _check_no_nan("ub", self.ub)
        if np.isposinf(self.lb).any():
            raise NonFiniteError("lb: expected finite or -inf entries, found +inf")
        if np.isneginf(self.ub).any():
            raise NonFiniteError("ub: expected finite or +inf entries, found -inf")
        i = int(np.flatnonzero(self.lb > self.ub)[0])
        raise BoundsError(f"lb, ub: expected lb <= ub, but lb[{i}] = {self.lb[i]} > ub[{i}] = {self.ub[i]}")

    @staticmethod
    def _constraint_pair(a_name, b_name, A, b, n):
        if A is None and b is None:
            return np.zeros((0, n)), np.zeros(0)
        if A is None or b is None:
            missing = a_name if A is None else b_name
            raise DimensionError(f"{missing}: expected an array because {a_name}/{b_name} come in pairs")
        A = _as_float_array(a_name, A, 2)
        if A.shape[1] != n:
            raise DimensionError(f"{a_name}: expected {n} columns to match H, got shape {A.shape}")
        b = _as_float_array(b_name, b, 1)
        if b.shape != (A.shape[0],):
            raise DimensionError(f"{b_name}: expected shape ({A.shape[0]},) to match {a_name}, got {b.shape}")
        return A, b

    @staticmethod
    def _bound(name, value, n, default):
        if value is None:
            return np.full(n, default)
        arr = _as_float_array(name, value, 1)
        if arr.shape == (1,) and n != 1:
            arr = np.full(n, arr[0])
        if arr.shape != (n,):
            raise DimensionError(f"{name}: expected shape ({n},) to match H, got {arr.shape}")
        return arr

    # -- derived sizes -----------------------------------------------------------------------
    @property
    def n_eq(self) -> int:
        return self.A_eq.shape[0]

    @property
    def n_in(self) -> int:
        return self.A_in.shape[0]

    @property
    def has_bounds(self) -> bool:
        return bool(np.isfinite(self.lb).any() or np.isfinite(self.ub).any())

    def replace(self, **fields) -> QP:
        """A new QP with some fields changed (same shapes); checks only the changed fields, the
        PSD test only if H changed. A float64 array of the right shape, C-contiguous, is taken as
        it is (no copy) and checked by one cheap test."""
        return self._replaced(fields)

    def _replaced(self, fields: dict) -> QP:
        """:meth:`replace` with the fields as a dict (saves re-packing keyword arguments)."""
        new = object.__new__(QP)  # a shallow copy: the arrays and the shared part shared
        new.g, new.b_eq, new.n, new._rest = self.g, self.b_eq, self.n, self._rest
        rest = None  # a new shared part, made when one of its fields changes
        for name, value in fields.items():
            if name not in _FIELD_SET:
                unknown = sorted(set(fields) - _FIELD_SET)
                raise UnknownOptionError(f"QP.replace: unknown field(s) {unknown}; expected some of {_FIELDS}")
            old = getattr(self, name)
            if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.flags.c_contiguous:
                arr = value
            else:
                arr = _as_float_array(name, value, old.ndim)
            if arr.shape != old.shape:
                raise DimensionError(f"{name}: expected shape {old.shape} (the structure is fixed), got {arr.shape}")
            if name in _VECTOR_FIELDS:
                setattr(new, name, arr)
            else:
                if rest is None:
                    rest = new._rest = _Rest()
                    for field in _REST_FIELDS:
                        setattr(rest, field, getattr(self._rest, field))
                setattr(rest, name, arr)
        if _VECTOR_FIELDS.issuperset(fields):  # the closed-loop case: finiteness is all to check
            for name in fields:
                arr = getattr(new, name)
                if not all_finite(arr):
                    _check_finite(name, arr)
        else:
            new._check_values(fields)
        return new

    def objective(self, x: np.ndarray) -> float:
        """1/2 x'Hx + g'x."""
        return float(0.5 * x @ self.H @ x + self.g @ x)

    def primal_residual(self, x: np.ndarray) -> float:
        """Largest violation of any constraint (equalities, inequalities, bounds) at x; 0 if feasible."""
        worst = 0.0
        if self.A_eq.shape[0]:
            worst = max(worst, float(np.abs(self.A_eq @ x - self.b_eq).max()))
        if self.A_in.shape[0]:
            worst = max(worst, float((self.A_in @ x - self.b_in).max()))
        worst = max(worst, float((self.lb - x).max(initial=0.0)), float((x - self.ub).max(initial=0.0)))
        return worst

    def __repr__(self) -> str:
        return f"QP(n={self.n}, n_eq={self.n_eq}, n_in={self.n_in}, bounds={self.has_bounds})"


# ---------------------------------------------------------------------------------------------
# The solution
# ---------------------------------------------------------------------------------------------


class Solution:
    """Result of a solve.

    Attributes
    ----------
    x : ndarray or None
        The primal solution when "solved"; when "infeasible" None or a point inside the bounds (the
        backend's compromise, e.g. EPA's), never one outside; the last iterate, if finite, for
        "max_iter" and "numerical_error" (see :func:`checked`).
    status : Status
    objective : float
        1/2 x'Hx + g'x at ``x`` (computed on first access if the solver did not report it).
    iterations : int
        The solver's own iteration count (-1 if it does not report one).
    solve_time, setup_time : float
        Seconds, ``time.perf_counter()`` around the solve call and around the setup alone.
    primal_residual : float
        Largest constraint violation at ``x``, computed by the interface (not by the solver) on
        first access, so that every backend is judged alike and the hot path pays nothing for it.
    solver : str
    raw : Any
        The solver's own result object, for anything not mapped here.
    info : dict
        Backend-specific extras (e.g. EPA's exterior and gradient-projection iteration counts);
        an empty dict is made on first access (most solves have none to report).
    """

    __slots__ = ("x", "status", "iterations", "solve_time", "setup_time", "solver", "raw", "_info",
                 "_qp", "_objective", "_residual")

    def __init__(self, x, status, iterations=-1, solve_time=0.0, setup_time=0.0, solver="", raw=None,
                 info=None, objective=None, qp: QP | None = None) -> None:
        self.x = x
        self.status = status if type(status) is Status else Status(status)
        self.iterations = int(iterations)
        self.solve_time = solve_time
        self.setup_time = setup_time
        self.solver = solver
        self.raw = raw
        self._info = info
        self._qp = qp
        self._objective = objective
        self._residual = None

    @property
    def info(self) -> dict:
        if self._info is None:
            self._info = {}
        return self._info

    @info.setter
    def info(self, value: dict) -> None:
        self._info = value

    @property
    def objective(self) -> float:
        if self._objective is None:
            self._objective = np.nan if self.x is None or self._qp is None else self._qp.objective(self.x)
        return float(self._objective)

    @property
    def primal_residual(self) -> float:
        if self._residual is None:
            self._residual = np.inf if self.x is None or self._qp is None else self._qp.primal_residual(self.x)
        return self._residual

    @property
    def total_time(self) -> float:
        return self.setup_time + self.solve_time

    def __repr__(self) -> str:
        return (f"Solution(solver={self.solver!r}, status={self.status.value!r}, iterations={self.iterations}, "
                f"solve_time={self.solve_time:.3g})")


qp_fastpath.bind(QP, Solution, Status.SOLVED)


# ---------------------------------------------------------------------------------------------
# Backends and the registry
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do, declared as data and asserted by the tests."""

    dense: bool = True
    sparse: bool = False
    warm_start: bool = False  # accepts a primal (and/or dual) starting point
    hot_start: bool = False  # reuses its factorisation / active set across solves
    data_update: bool = False  # updates its workspace in place instead of rebuilding
    infeasibility_detection: bool = False  # reports "infeasible" reliably
    general_inequalities: bool = True  # handles A_in x <= b_in (EPA: yes, via (6.65))


class Session(Protocol):
    """A backend's persistent workspace for one problem structure.

    ``update`` gets the new (validated) QP and the names of the fields that changed. QPSolver
    passes a one-field change as the very set ``CHANGED_ONE[name]``, so that a session may take a
    fast path by identity (``changed is CHANGED_ONE["b_eq"]``); any equal set must work as well.

    A session may also offer ``checked_solve()``: its solve followed by the rules of
    :func:`checked` for its current QP, in one call (DAQP's, whose check runs on the data it
    holds); QPSolver.solve is then that method."""

    def update(self, qp: QP, changed: frozenset[str]) -> None: ...

    def solve(self) -> Solution: ...


class Backend(Protocol):
    """The interface every QP backend offers (see solvers/qp/ for the adapters)."""

    name: str
    capabilities: Capabilities

    def version(self) -> str: ...

    def available(self) -> tuple[bool, str]:
        """(True, "") if usable here, else (False, reason)."""
        ...

    def solve(self, qp: QP, warm_start: np.ndarray | None = None, **options) -> Solution: ...

    def session(self, qp: QP, **options) -> Session: ...


class ResolveSession:
    """Session for a backend without an update path: each solve is a fresh solve warm-started from
    the previous solution where the backend accepts a starting point."""

    def __init__(self, backend: Backend, qp: QP, **options) -> None:
        self.backend, self.qp, self.options = backend, qp, options
        self.last_x: np.ndarray | None = None

    def update(self, qp: QP, changed: frozenset[str]) -> None:
        self.qp = qp

    def solve(self) -> Solution:
        warm = self.last_x if self.backend.capabilities.warm_start else None
        sol = self.backend.solve(self.qp, warm_start=warm, **self.options)
        if sol.x is not None and sol.status is Status.SOLVED:
            self.last_x = sol.x
        return sol


@dataclass
class _Entry:
    factory: Any  # an entry point or a callable
    backend: Backend | None = None
    error: str = ""
    loaded: bool = False


_REGISTRY: dict[str, _Entry] = {}
_RESOLVED: dict[str, Backend] = {}  # solver name (with variant) -> usable backend
_ENTRY_POINTS_READ = False


def register_solver(name: str, backend: Backend | Any, *, replace: bool = False) -> None:
    """Register a backend (or a zero-argument factory of one) under ``name``."""
    _read_entry_points()
    if name in _REGISTRY and not replace:
        raise InvalidValueError(f"solver {name!r} is already registered; pass replace=True to override")
    _RESOLVED.clear()
    if callable(backend) and not hasattr(backend, "solve"):
        _REGISTRY[name] = _Entry(factory=backend)
    else:
        _REGISTRY[name] = _Entry(factory=None, backend=backend, loaded=True)


def _read_entry_points() -> None:
    global _ENTRY_POINTS_READ
    if _ENTRY_POINTS_READ:
        return
    _ENTRY_POINTS_READ = True
    for ep in entry_points(group="workbench.qp_solvers"):
        _REGISTRY.setdefault(ep.name, _Entry(factory=ep))


def _load(entry: _Entry) -> None:
    if entry.loaded:
        return
    entry.loaded = True
    try:
        factory = entry.factory.load() if hasattr(entry.factory, "load") else entry.factory
        entry.backend = factory()
    except Exception as exc:  # a broken plug-in must not break the registry
        entry.error = f"failed to load: {type(exc).__name__}: {exc}"


def registered_solvers() -> list[str]:
    """Every registered solver name, usable here or not."""
    _read_entry_points()
    return sorted(_REGISTRY)


def get_backend(solver: str) -> Backend:
    """The backend for ``solver``; ``"base:variant"`` names (e.g. ``"cvxpy:CLARABEL"``) are passed to
    the base backend's ``variant(name)``. A usable backend is remembered, so later calls cost a
    dictionary lookup (``register_solver`` forgets them)."""
    backend = _RESOLVED.get(solver)
    if backend is not None:
        return backend
    _read_entry_points()
    base, _, variant = solver.partition(":")
    entry = _REGISTRY.get(base)
    if entry is None:
        raise UnknownNameError(f"unknown solver {solver!r}; registered: {', '.join(registered_solvers())}")
    _load(entry)
    if entry.backend is None:
        raise SolverUnavailableError(f"solver {base!r} is not usable here: {entry.error}")
    backend = entry.backend
    if variant:
        if not hasattr(backend, "variant"):
            raise UnknownNameError(f"solver {base!r} has no variants (asked for {solver!r})")
        backend = backend.variant(variant)
    ok, why = backend.available()
    if not ok:
        raise SolverUnavailableError(f"solver {solver!r} is not usable here: {why}")
    _RESOLVED[solver] = backend
    return backend


_CAPABILITY_FLAGS = ("warm_start", "hot_start", "data_update", "infeasibility_detection", "sparse")


def solver_info() -> list[dict[str, str]]:
    """One row per registered solver (for ``workbench solvers``): name, version, available ("yes" /
    "no"), reason (why not), capabilities (the true flags of :class:`Capabilities`, comma-separated)
    and variants (``"base:NAME"`` names it accepts, e.g. the cvxpy solvers installed here)."""
    rows = []
    for name in registered_solvers():
        entry = _REGISTRY[name]
        _load(entry)
        row = {"name": name, "version": "", "available": "no", "reason": entry.error, "capabilities": "",
               "variants": ""}
        backend = entry.backend
        if backend is not None:
            ok, why = backend.available()
            caps = getattr(backend, "capabilities", None)
            row.update(available="yes" if ok else "no", reason=why, version=backend.version() if ok else "",
                       capabilities=", ".join(f for f in _CAPABILITY_FLAGS if getattr(caps, f, False)))
            if ok and hasattr(backend, "variants"):
                row["variants"] = ", ".join(f"{name}:{v}" for v in backend.variants())
        rows.append(row)
    return rows


def available_solvers() -> list[str]:
    """Names of the solvers usable here, in registry order (alphabetical)."""
    return [row["name"] for row in solver_info() if row["available"] == "yes"]


# ---------------------------------------------------------------------------------------------
# Solving
# ---------------------------------------------------------------------------------------------


def _check_warm_start(qp: QP, warm_start) -> np.ndarray | None:
    if warm_start is None:
        return None
    x0 = np.asarray(warm_start, dtype=float)
    if x0.shape != (qp.n,):
        raise DimensionError(f"warm_start: expected shape ({qp.n},), got {x0.shape}")
    _check_finite("warm_start", x0)
    return x0


_NDARRAY = np.ndarray
#: :func:`workbench.qp_fastpath.vector_check`, fetched by the first check (QPSolver.solve calls it
#: only for a QP whose pack exists, that is after one)
_VECTOR_CHECK: Any = None


def _violation(qp: QP, x) -> float:
    """:func:`workbench.qp_fastpath.relative_violation` of ``x`` (inf if x is not a finite vector of
    length n); the packed constraints are made once per shared part of the QP."""
    global _VECTOR_CHECK
    rest = qp._rest
    pack = rest.check_pack
    if pack is None:
        pack = check_pack(qp)
        if _VECTOR_CHECK is None:
            _VECTOR_CHECK = vector_check()
        rest.check_pack = pack
    if not (type(x) is np.ndarray and x.dtype is _FLOAT64 and x.ndim == 1):
        x = np.asarray(x, dtype=float) if x is not None else np.full(qp.n, np.nan)
    if x.shape != (qp.n,):
        return np.inf
    return relative_violation(pack, qp.b_eq, x)


def _demoted(sol: Solution, qp: QP, violation: float) -> Solution:
    """``sol`` as a numerical error: the backend's claim and the measured violation go to ``info``;
    x is kept if it is a finite vector (the best iterate the backend returned), else None."""
    info = dict(sol.info)
    info.update(backend_status=sol.status.value, relative_violation=violation)
    finite = violation < np.inf
    if finite:
        info["primal_residual"] = qp.primal_residual(np.asarray(sol.x, dtype=float))
    sol.info = info
    sol.status = Status.NUMERICAL_ERROR
    if not finite:
        sol.x = None
    sol._objective = sol._residual = None
    return sol


def checked(sol: Solution, qp: QP) -> Solution:
    """The interface's rules applied to a backend's Solution of ``qp`` (every path returns through
    this, or its inlined copy in :meth:`QPSolver.solve`):

    * "solved" is kept only if x passes the check of :data:`RESIDUAL_TOL` (finite, constraint
      violation at most 1e-6 of the data's scale); otherwise the status is "numerical_error" with
      ``info["backend_status"] = "solved"`` and the measured ``info["relative_violation"]`` (and the
      absolute ``info["primal_residual"]`` when x is finite);
    * "infeasible" comes with x None or with the backend's compromise inside the bounds (EPA's
      least-squares point of (6.2), thesis 6.3), on every backend: a point outside the bounds (OSQP's
      ~2e9, DAQP's last iterate) is replaced by None. A backend that claims infeasibility while the x
      it returned passes the check of "solved" (a feasible point: the claim is false) gets
      "numerical_error" instead, with ``info["backend_status"] = "infeasible"`` and x kept;
    * "max_iter" and "numerical_error" keep the backend's last iterate if it is finite, else None.
    """
    status = sol.status
    if status is Status.SOLVED:
        violation = _violation(qp, sol.x)
        return sol if violation <= RESIDUAL_TOL else _demoted(sol, qp, violation)
    if sol.x is None:
        return sol
    violation = _violation(qp, sol.x)
    if status is Status.INFEASIBLE:
        if violation <= RESIDUAL_TOL:
            return _demoted(sol, qp, violation)
        if not _inside_bounds(qp, sol.x):
            sol.x = None
            sol._objective = sol._residual = None
    elif not violation < np.inf:
        sol.x = None
    return sol


def _inside_bounds(qp: QP, x) -> bool:
    """Whether x is a finite vector with ``lb <= x <= ub`` to RESIDUAL_TOL of the bounds' scale."""
    x = np.asarray(x, dtype=float)
    if x.shape != (qp.n,) or not np.isfinite(x).all():
        return False
    finite = np.concatenate((qp.lb[np.isfinite(qp.lb)], qp.ub[np.isfinite(qp.ub)]))
    tol = RESIDUAL_TOL * max(float(np.abs(finite).max(initial=0.0)), 1e-300)
    return bool((qp.lb - x <= tol).all() and (x - qp.ub <= tol).all())


def solve_qp(qp: QP, solver: str = "daqp", warm_start=None, presolve: bool | None = None, **options) -> Solution:
    """Solve ``qp`` with the named backend. Options pass through to the solver (unknown ones are
    rejected with a ``TypeError``, invalid values with a ``ValueError``, both the package's named
    errors). Never raises on an infeasible problem: returns status ``"infeasible"`` (x None or a
    point inside the bounds).
    Every backend's result passes the post-solve check (:func:`checked`): "solved" means x is finite
    and satisfies the constraints to :data:`RESIDUAL_TOL` of the data's scale.

    ``presolve``: run :mod:`workbench.presolve` (fixed variables, redundant and dependent rows,
    scaling) before the backend and map x back; None (default) = the backend's own default
    (``backend.presolve_default``: on where the backend needs it and its solve costs far more than
    the presolve, see the README). The structural part is made once per shared part of a QP, so a
    loop of ``qp.replace(g=...)`` / ``replace(b_eq=...)`` solves pays for it once; a QP with nothing
    to reduce is then solved as it is. ``info["presolve"]`` says what was reduced."""
    if not isinstance(qp, QP):
        raise ArgumentTypeError(f"qp: expected a workbench.qp.QP, got {type(qp).__name__}")
    if not isinstance(solver, str):
        raise ArgumentTypeError(f"solver: expected a solver name (str), got {type(solver).__name__}")
    backend = get_backend(solver)
    warm = _check_warm_start(qp, warm_start)
    if _presolve_wanted(backend, presolve):
        start = time.perf_counter()
        reduction = _reduction_of(qp)
        if not reduction.trivial:
            return checked(_solve_reduced(backend, qp, reduction, warm, options, start), qp)
    return checked(backend.solve(qp, warm_start=warm, **options), qp)


def _presolve_wanted(backend: Backend, presolve) -> bool:
    if presolve is None:
        return bool(getattr(backend, "presolve_default", False))
    if not isinstance(presolve, bool):
        raise ArgumentTypeError(f"presolve: expected True, False or None (the backend's default), got {presolve!r}")
    return presolve


def _reduction_of(qp: QP) -> _presolve.Reduction:
    """The presolve's structural reductions of ``qp``, made once per shared part of the QP."""
    rest = qp._rest
    reduction = rest.reduction
    if reduction is None:
        reduction = rest.reduction = _presolve.reduction(qp)
    return reduction


def _solve_reduced(backend: Backend, qp: QP, reduction, warm, options: dict, start: float) -> Solution:
    """The backend's solve of the presolved ``qp``, mapped back (or the presolve's own verdict)."""
    reduced, reason = reduction.reduce(qp)
    if reduced is None:
        if options and hasattr(backend, "options"):
            backend.options(options)  # unknown or invalid options fail as they would with a backend call
        return _decided_by_presolve(qp, reduction, reason, backend.name, time.perf_counter() - start)
    presolve_time = time.perf_counter() - start
    sol = backend.solve(reduced, warm_start=None if warm is None else reduction.reduce_point(warm), **options)
    return _restored(sol, reduction, qp, presolve_time)


def _restored(sol: Solution, reduction, qp: QP, presolve_time: float) -> Solution:
    """A Solution of the reduced QP as one of ``qp``: x mapped back, the presolve's time added to the setup."""
    info = dict(sol.info)
    info["presolve"] = reduction.summary
    return Solution(reduction.restore(sol.x), sol.status, sol.iterations, sol.solve_time,
                    sol.setup_time + presolve_time, sol.solver, sol.raw, info, qp=qp)


def _decided_by_presolve(qp: QP, reduction, reason: str, solver: str, presolve_time: float) -> Solution:
    """The Solution when no backend is needed: a certificate of infeasibility (``reason``), or every
    variable fixed (x is then the only point: "solved" if it passes the check, else "infeasible")."""
    if reason:
        return Solution(None, Status.INFEASIBLE, 0, 0.0, presolve_time, solver, None, {"presolve": reason}, qp=qp)
    x = reduction.restore(np.zeros(0))
    if _violation(qp, x) <= RESIDUAL_TOL:
        return Solution(x, Status.SOLVED, 0, 0.0, presolve_time, solver, None, {"presolve": reduction.summary}, qp=qp)
    return Solution(x, Status.INFEASIBLE, 0, 0.0, presolve_time, solver, None,
                    {"presolve": "every variable fixed, and that point violates a constraint"}, qp=qp)


class PresolvedSession:
    """A backend's session on the presolved QP (``QPSolver(..., presolve=True)``).

    The reductions are made once per structure: an update of g or b_eq alone (a closed loop's) maps
    the two vectors through the same :class:`workbench.presolve.Reduction` and updates the
    backend's workspace; an update of another field makes the reduction anew, and updates the
    workspace if the same variables and rows are kept with the same scaling, else builds a new one
    (its warm start is then lost). Each solve's x is mapped back to the original variables."""

    def __init__(self, backend: Backend, qp: QP, **options) -> None:
        self.backend, self.options = backend, options
        self.qp = qp
        self.reduction = _reduction_of(qp)
        self.inner: Session | None = None
        self.reason = ""
        self._presolve_time = 0.0
        self._build(qp)

    def _build(self, qp: QP) -> None:
        if self.reduction.trivial:
            self.inner, self.reason = self.backend.session(qp, **self.options), ""
            return
        reduced, self.reason = self.reduction.reduce(qp)
        self.inner = None if reduced is None else self.backend.session(reduced, **self.options)

    def update(self, qp: QP, changed: frozenset[str]) -> None:
        start = time.perf_counter()
        old = self.reduction
        if qp._rest is not self.qp._rest:  # a field other than g and b_eq changed: reduce anew
            self.reduction = _reduction_of(qp)
        self.qp = qp
        if self.inner is None or not (self.reduction is old or self.reduction.same_structure(old)):
            self._build(qp)
        elif self.reduction.trivial:
            self.inner.update(qp, changed)
        else:
            reduced, self.reason = self.reduction.reduce(qp)
            if reduced is not None:
                fixed = self.reduction.fixed is not None and self.reduction.fixed.size
                self.inner.update(reduced, changed | _SHIFTED if fixed and changed - _VECTOR_FIELDS else changed)
        self._presolve_time = time.perf_counter() - start

    def solve(self) -> Solution:
        presolve_time = self._presolve_time
        if self.inner is None or self.reason:
            return _decided_by_presolve(self.qp, self.reduction, self.reason, self.backend.name, presolve_time)
        sol = self.inner.solve()
        if self.reduction.trivial:
            return sol
        return _restored(sol, self.reduction, self.qp, presolve_time)


#: The reduced fields a change of the bounds or matrices can shift through the fixed variables' values.
_SHIFTED = frozenset(("g", "b_eq", "b_in"))


class QPSolver:
    """A persistent solve session: the backend's workspace is built once, ``update`` changes data
    (through the solver's own update path where it has one) and ``solve`` warm-starts.

    ``update`` validates only what changed: shapes and finiteness always, the PSD test of H only
    when H changes; the sparsity / size structure may not change (build a new QPSolver for that).

    ``solve()`` returns the Solution with the current data, warm-started where the solver can, after
    the post-solve check of :func:`checked` (the same rules as :func:`solve_qp`).

    ``presolve`` (default False): solve through :class:`PresolvedSession` (the reductions of
    :mod:`workbench.presolve`, made once per structure). Off by default in sessions: a closed loop's
    update writes g or b_eq straight into the backend's workspace (~1 us), and the presolve's map of
    the two vectors costs a few microseconds more per step; turn it on for degenerate structures
    (duplicate rows, fixed variables) and badly scaled data.

    Attributes
    ----------
    setup_time : float
        Seconds the backend took to build the session.
    """

    def __init__(self, solver: str, qp: QP, presolve: bool = False, **options) -> None:
        if not isinstance(qp, QP):
            raise ArgumentTypeError(f"qp: expected a workbench.qp.QP, got {type(qp).__name__}")
        if not isinstance(solver, str):
            raise ArgumentTypeError(f"solver: expected a solver name (str), got {type(solver).__name__}")
        self.solver = solver
        self.backend = get_backend(solver)
        self.qp = qp
        self._n, self._n_eq = qp.n, qp.n_eq  # fixed, like every size
        if not isinstance(presolve, bool):
            raise ArgumentTypeError(f"presolve: expected True or False, got {presolve!r}")
        start = time.perf_counter()
        self._session = (PresolvedSession(self.backend, qp, **options) if presolve
                         else self.backend.session(qp, **options))
        self.setup_time = time.perf_counter() - start
        self._session_update = self._session.update  # bound once
        self._session_solve = self._session.solve
        checked_solve = getattr(self._session, "checked_solve", None)
        if checked_solve is not None:  # the session solves and applies checked() in one call
            self.solve = checked_solve

    def solve(self) -> Solution:
        """Solve with the current data; the result passes :func:`checked` (the case of a solved x,
        the closed loop's, written out here: one compiled call on the shared packed constraints).
        For a session with ``checked_solve`` (see :class:`Session`), this is that method."""
        sol = self._session_solve()
        qp = self.qp
        if sol.status is _SOLVED:
            pack = qp._rest.check_pack  # made by the first check (which also set _VECTOR_CHECK)
            x = sol.x
            # the compiled check without numba's dispatch, for the x it is made for (see vector_check)
            if pack is not None and x.__class__ is _NDARRAY and x.dtype is _FLOAT64 and x.ndim == 1:
                violation = _VECTOR_CHECK(pack, qp.b_eq, x)
                return sol if violation <= RESIDUAL_TOL else _demoted(sol, qp, violation)
        return checked(sol, qp)

    @property
    def capabilities(self) -> Capabilities:
        return self.backend.capabilities

    #: ``update(*, g=..., b_eq=..., **fields)``: see :func:`workbench.qp_fastpath.solver_update` (the
    #: closed loop's update of one vector is hand-tuned there; every other update is _update_fields).
    update = solver_update

    def _update_fields(self, g, b_eq, fields: dict) -> None:
        """:meth:`update` through :meth:`QP.replace`, which validates the changed fields and keeps the shapes."""
        if g is not _KEEP:
            fields["g"] = g
        if b_eq is not _KEEP:
            fields["b_eq"] = b_eq
        if not fields:
            return
        qp = self.qp._replaced(fields)
        self._session_update(qp, CHANGED_ONE[next(iter(fields))] if len(fields) == 1 else frozenset(fields))
        self.qp = qp
