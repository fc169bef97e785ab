"""What the adapters of :mod:`solvers.qp` share: availability, version, option checking against the
solver's own option list, the one-shot solve through a session, status maps as data."""

from __future__ import annotations

import importlib
import math
from importlib.metadata import PackageNotFoundError, version
from time import perf_counter
from typing import Any

import numpy as np

from workbench.errors import InvalidValueError, UnknownOptionError
from workbench.qp import CHANGED_ONE, QP, Capabilities, ResolveSession, Solution, Status
from workbench.qp_fastpath import solved  # noqa: F401 - the adapters' constructor of a solved Solution

SOLVED, INFEASIBLE, MAX_ITER = Status.SOLVED, Status.INFEASIBLE, Status.MAX_ITER
NUMERICAL_ERROR = Status.NUMERICAL_ERROR
#: ``Solution.info`` of a dual-infeasible (unbounded) problem, reported as "infeasible".
DUAL = {"infeasibility": "dual"}
#: (status, info) of a status code a map does not know.
FAILED = (NUMERICAL_ERROR, None)
RHS = frozenset(("b_eq", "b_in", "lb", "ub"))
MATRICES = frozenset(("A_eq", "A_in"))
#: The closed loop's one-field updates, by identity (see :class:`workbench.qp.Session`).
ONLY_B_EQ, ONLY_G = CHANGED_ONE["b_eq"], CHANGED_ONE["g"]
#: The per-call time limit (seconds) every backend's defaults set where the solver has a limit of
#: its own (a degenerate QP must not hang a closed loop); pass the backend's option to change it.
DEFAULT_TIME_LIMIT = 10.0
#: Above this ratio of the largest to the smallest diagonal entry of H an adapter that calls
#: :func:`jacobi_scaling` solves in y = x / d, d = diag(H)^-1/2: the active-set solvers lose
#: accuracy with cond(H) and stopped "solved" up to 1e-3 (relative) above the optimum of badly
#: scaled corpus QPs (cond ~1e12), against ~1e-11 scaled.
SCALING_SPREAD = 1e4

#: Kinds of numeric option values (see BackendBase.value_rules): the test and what it expects.
_VALUE_KINDS = {
    "positive": (lambda v: v > 0 and math.isfinite(v), "a positive finite number"),
    "nonnegative": (lambda v: v >= 0 and math.isfinite(v), "a finite number >= 0"),
    "positive_int": (lambda v: float(v).is_integer() and v >= 1, "a positive integer"),
    "time": (lambda v: v >= 0 and not math.isnan(v), "a number of seconds >= 0"),
}


def check_value(solver: str, name: str, value, kind: str) -> None:
    """Raise InvalidValueError unless ``value`` is a real number of ``kind`` (see _VALUE_KINDS)."""
    test, expected = _VALUE_KINDS[kind]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind == "positive_int"
                                                                          and not float(value).is_integer()):
        raise InvalidValueError(f"{solver}: option {name}: expected {expected}, got {value!r}")
    if not test(value):
        raise InvalidValueError(f"{solver}: option {name}: expected {expected}, got {value!r}")


#: (H, jacobi_scaling(H)) of the last H decided: one-shot solves in a loop share H (QP.replace), so
#: they decide once (an identity test, against ~1.4 us for the diagonal's min and max at n = 10).
#: One tuple, rebound whole, so that a reader never pairs one H with another's d.
_LAST_SCALING: tuple = (None, None)


def jacobi_scaling(H: np.ndarray) -> np.ndarray | None:
    """d = diag(H)^-1/2 (Jacobi scaling, x = d y: the QP in y has the unit-diagonal Hessian dHd,
    gradient d g, constraint matrices with columns times d, bounds lb / d and ub / d, and the same
    b_eq and b_in) if H's diagonal is positive and spread by more than SCALING_SPREAD, else None
    (no scaling: a well-scaled or semidefinite H is solved as given). H must not be written into
    afterwards (as for any QP field): the decision is kept for the same array."""
    global _LAST_SCALING
    last = _LAST_SCALING
    if H is last[0]:
        return last[1]
    diag = H.diagonal()
    low = diag.min() if diag.size else 0.0
    d = 1.0 / np.sqrt(diag) if low > 0 and diag.max() > SCALING_SPREAD * low else None
    _LAST_SCALING = (H, d)
    return d


def scaled_hessian(H: np.ndarray, d: np.ndarray) -> np.ndarray:
    """dHd, the Hessian in the Jacobi-scaled variables y = x / d (see :func:`jacobi_scaling`)."""
    return H * d[:, None] * d


class BackendBase:
    """Base of the adapters. A subclass names its solver (``name``, ``module``, ``distribution``),
    declares ``capabilities``, its documented ``defaults``, its session class, and the option list
    it accepts (``_known_options``, asked of the solver once)."""

    name = ""
    module = ""  # import name, for available()
    distribution = ""  # PyPI name, for version()
    capabilities = Capabilities()
    defaults: dict[str, Any] = {}
    #: option name -> kind of value it takes ("positive", "nonnegative", "positive_int", "time"):
    #: checked before the solver sees it (several solvers accept a negative tolerance or a NaN silently)
    value_rules: dict[str, str] = {}
    session_class: type  # the session class that drives the solver
    native_session = True  # False: sessions re-solve through workbench.qp.ResolveSession
    #: whether ``solve_qp`` runs :mod:`workbench.presolve` by default. Chosen from the qp-robustness
    #: study's one-shot table (presolve on / off): on where the corpus showed false claims without it
    #: and a solve costs several times the presolve's analysis of a new QP (~50-100 us at n <= 30);
    #: off for DAQP and PIQP, whose claims were true without it and whose one-shot solves of small
    #: QPs cost about as much as that analysis.
    presolve_default = False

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

    def options(self, options: dict) -> dict:
        """The documented defaults overridden by ``options``; a name not in :meth:`known_options` is
        an UnknownOptionError (a TypeError)."""
        if not options:
            return self.defaults
        unknown = set(options) - self.known_options()
        if unknown:
            raise UnknownOptionError(f"{self.name}: unknown option(s) {sorted(unknown)}; "
                                     f"known: {', '.join(sorted(self.known_options()))}")
        for name, value in options.items():
            kind = self.value_rules.get(name)
            if kind is not None:
                check_value(self.name, name, value, kind)
        return {**self.defaults, **options}

    def solve(self, qp: QP, warm_start: np.ndarray | None = None, **options) -> Solution:
        start = perf_counter()
        session = self.session_class(self, qp, self.options(options), warm_start)
        setup_time = perf_counter() - start
        sol = session.solve()
        sol.setup_time = setup_time
        return sol

    def session(self, qp: QP, **options):
        merged = self.options(options)  # unknown options fail here, not at the first solve
        if not self.native_session:
            return ResolveSession(self, qp, **options)
        return self.session_class(self, qp, merged, None)


class NativeSession:
    """A solver workspace for one problem structure. Subclasses build it in ``__init__`` (after
    calling this one), write changed fields in ``update(qp, changed)`` (one method: the closed
    loop's update of b_eq or g alone first, by the identity of ``changed``, then the general case)
    and call the solver in ``solve``."""

    def __init__(self, backend: BackendBase, qp: QP, options: dict, warm_start: np.ndarray | None) -> None:
        self.name = backend.name
        self.qp = qp
        self.options = options


def solution_x(x, status: Status, copy: bool = False) -> np.ndarray | None:
    """The iterate to report: as returned (copied if the solver reuses its memory) when solved,
    else only if it is finite (solvers fill NaN on some failures)."""
    if status is SOLVED:
        return np.array(x, dtype=float) if copy else x
    if x is None:
        return None
    x = np.array(x, dtype=float)
    return x if np.isfinite(x).all() else None


def failed_solution(x, code, status_map: dict, iterations: int, solve_time: float, setup_time: float, name: str,
                    raw, qp: QP) -> Solution:
    """The Solution of a solve whose status ``code`` is not the solved one (``status_map``: code ->
    (Status, info); an unknown code is a numerical error)."""
    status, info = status_map.get(code, FAILED)
    return Solution(solution_x(x, status), status, iterations, solve_time, setup_time, name, raw, info, qp=qp)


def keyed_status_map(by_name: dict[str, tuple[Status, dict | None]], key_of) -> dict:
    """``by_name`` (the solver's status names -> (Status, info)) keyed by ``key_of(name)``: the code the
    solver returns (an int or an enum member; looked up once, not per solve)."""
    return {key_of(name): mapped for name, mapped in by_name.items()}


def attribute_names(obj) -> frozenset[str]:
    """The public attribute names of a solver's settings object: its option list."""
    return frozenset(a for a in dir(obj) if not a.startswith("_"))
