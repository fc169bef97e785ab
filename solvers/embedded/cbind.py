"""The generated C allocators loaded into Python through ctypes (for tests, studies and users).

    from solvers.embedded.cbind import CEPA
    epa = CEPA(m=10, k=5)                          # compiles the C EPA for this size (once per process)
    epa.set_problem(W, B, umin, umax, c_u=None, Wv=None)
    u, status = epa.solve(v)                       # status: a workbench.qp.Status

Arrays are converted to C-contiguous arrays of the build's precision ("double" or "float"); the C
workspace lives in a ctypes buffer owned by the object.
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

from solvers.embedded.generate import build_library
from solvers.epa.options import STATUS_NAMES, EPAOptions, infeasible_code
from workbench.errors import DimensionError, InvalidValueError, NotConvexError, RankError, WorkbenchError
from workbench.qp import Status

__all__ = ["CEPA", "CPinv", "CWLS", "c_status"]

_ERRORS = {10: NotConvexError, 11: RankError}


def c_status(code: int, method: str):
    """The workbench.qp.Status of a C status code; the input-error codes raise the package's errors."""
    if code in STATUS_NAMES:
        return STATUS_NAMES[code]
    if code == 10:
        raise NotConvexError(f"{method}: W: expected a positive definite matrix")
    if code == 11:
        raise RankError(f"{method}: B: expected full row rank")
    raise WorkbenchError(f"{method}: C code returned status {code}")


def python_status_in_c_terms(py, method: str):
    """The status the C code gives for the Python result ``py`` of ``method``: the C allocators report
    their method's own claim and have no attainability certificate, so where Python says "inexact" (u
    misses v and unattainability was not shown) C's pseudoinverses say "infeasible" (they saturated)
    and C's WLS "solved" (it met its optimality conditions at the finite gamma)."""
    if py.status is not Status.INEXACT:
        return py.status
    return Status.SOLVED if method == "wls" else Status.INFEASIBLE


def _real(precision: str):
    return ctypes.c_float if precision == "float" else ctypes.c_double


@functools.cache
def _epa_structs(precision: str):
    real = _real(precision)

    class Options(ctypes.Structure):
        _fields_ = ([(n, ctypes.c_int) for n in ("max_iter", "newton_steps", "gp_max_iter")]
                    + [(n, real) for n in ("grad_tol", "progress_tol", "violation_tol", "kappa_max", "alpha_init",
                                           "f_offset", "hot_shrink", "hot_alpha_factor", "hot_alpha_min", "feas_tol",
                                           "gp_tol", "gp_shift", "rank_tol", "equal_sv_tol")]
                    + [("infeasible", ctypes.c_int), ("hot_start", ctypes.c_int), ("polish", ctypes.c_int)])

    class Info(ctypes.Structure):
        _fields_ = [("status", ctypes.c_int), ("exterior_iterations", ctypes.c_int),
                    ("gp_iterations", ctypes.c_int), ("newton_steps", ctypes.c_int), ("alpha", real)]

    class Head(ctypes.Structure):
        _fields_ = [("opt", Options), ("info", Info)]

    return Head


class _CArrays:
    """Conversion of NumPy arrays to the build's C type, checked for shape."""

    def __init__(self, precision: str) -> None:
        self.dtype = np.float32 if precision == "float" else np.float64
        self.pointer = ctypes.POINTER(_real(precision))

    def __call__(self, name: str, a, shape: tuple[int, ...]):
        arr = np.ascontiguousarray(a, dtype=self.dtype)
        if arr.shape != shape:
            raise DimensionError(f"{name}: expected shape {shape}, got {arr.shape}")
        return arr

    def ptr(self, arr: np.ndarray):
        return arr.ctypes.data_as(self.pointer)


class CEPA:
    """The generated C EPA (``epa.h``) for m variables, k equalities and up to p inequality rows.

    Parameters
    ----------
    m, k, p : sizes of the build (p: capacity for rows A_in u <= b_in).
    precision : "double" or "float" (``-DWB_FLOAT``).
    hot_start : start each solve from the last one's x and alpha (6.3.5).
    infeasible : "auto", "projection" or "gradient_projection", as for the Python EPA.
    polish : re-solve a solved allocation on its final active set (``epa.c``, polish); None: the build's
        default (on in the float build, where EPA alone ends about 1e-4 from the solution; off in double).
    **options : fields of :class:`solvers.epa.options.EPAOptions`; the iteration limits and tolerances
        are set in the C workspace (progress_window is a size, fixed by the build).
    """

    def __init__(self, m: int, k: int, p: int = 0, precision: str = "double", hot_start: bool = True,
                 infeasible: str = "auto", polish: bool | None = None, **options) -> None:
        self.m, self.k, self.p, self.precision = m, k, p, precision
        opts = EPAOptions.build(**options)
        # the progress window sizes a buffer: a non-default one is a build of its own
        build_options = None if opts.progress_window == EPAOptions().progress_window else opts
        self.library = build_library("epa", m, k, p, precision, build_options)
        lib = ctypes.CDLL(str(self.library))
        self._lib = lib
        self._arrays = _CArrays(precision)
        ptr = self._arrays.pointer
        lib.epa_workspace_size.restype = ctypes.c_ulong
        self._ws = ctypes.create_string_buffer(lib.epa_workspace_size())
        for name, args in (("epa_init", []), ("epa_reset", []), ("epa_set_weights", [ptr, ptr, ptr]),
                           ("epa_set_linear", [ptr]), ("epa_set_B", [ptr]), ("epa_set_bounds", [ptr, ptr]),
                           ("epa_set_inequalities", [ctypes.c_int, ptr, ptr]), ("epa_solve", [ptr, ptr])):
            fn = getattr(lib, name)
            fn.argtypes = [ctypes.c_void_p, *args]
            fn.restype = ctypes.c_int if name in ("epa_set_inequalities", "epa_solve") else None
        lib.epa_time_solve.argtypes = [ctypes.c_void_p, ptr, ptr, ctypes.c_int, ctypes.c_int]
        lib.epa_time_solve.restype = ctypes.c_double
        lib.epa_init(self._ws)
        self._head = _epa_structs(precision).from_buffer(self._ws)
        self._set_options(opts, hot_start, infeasible)
        if polish is not None:
            self._head.opt.polish = 1 if polish else 0
        self._u = np.zeros(m, dtype=self._arrays.dtype)

    def _set_options(self, opts: EPAOptions, hot_start: bool, infeasible: str) -> None:
        o = self._head.opt
        defaults = EPAOptions()
        for name, _ in o._fields_:
            value = getattr(opts, name, None)
            # in the float build a default keeps the float build's own tolerance (wb_config.h)
            if value is not None and (self.precision == "double" or value != getattr(defaults, name)):
                setattr(o, name, value)
        o.infeasible = infeasible_code(infeasible)
        o.hot_start = 1 if hot_start else 0

    @property
    def info(self) -> dict:
        """Status code, exterior / gradient-projection iterations, Newton steps and alpha of the last solve."""
        i = self._head.info
        return {"status": i.status, "exterior_iterations": i.exterior_iterations,
                "gp_iterations": i.gp_iterations, "newton_steps": i.newton_steps, "alpha": i.alpha}

    def set_problem(self, W, B, umin, umax, c_u=None, Wv=None) -> None:
        """Weights, B and bounds (a refactorisation at the next solve)."""
        m, k, a = self.m, self.k, self._arrays
        W = a("W", W, (m, m))
        c_u = a("c_u", np.zeros(m) if c_u is None else c_u, (m,))
        Wv = a("Wv", np.eye(k) if Wv is None else Wv, (k, k))
        self._lib.epa_set_weights(self._ws, a.ptr(W), a.ptr(c_u), a.ptr(Wv) if k else None)
        self.set_B(B)
        self.set_bounds(umin, umax)

    def set_B(self, B) -> None:
        B = self._arrays("B", B, (self.k, self.m))
        self._lib.epa_set_B(self._ws, self._arrays.ptr(B))

    def set_linear(self, c_u) -> None:
        c_u = self._arrays("c_u", c_u, (self.m,))
        self._lib.epa_set_linear(self._ws, self._arrays.ptr(c_u))

    def set_bounds(self, umin, umax) -> None:
        a = self._arrays
        lb, ub = a("umin", umin, (self.m,)), a("umax", umax, (self.m,))
        self._lib.epa_set_bounds(self._ws, a.ptr(lb), a.ptr(ub))

    def set_inequalities(self, A_in, b_in) -> None:
        """Rows A_in u <= b_in (at most p of them)."""
        A_in = np.atleast_2d(np.asarray(A_in, dtype=float))
        rows = A_in.shape[0] if A_in.size else 0
        if rows > self.p:
            raise DimensionError(f"A_in: at most p = {self.p} rows in this build, got {rows}")
        a = self._arrays
        A_in = a("A_in", A_in.reshape(rows, self.m), (rows, self.m))
        b_in = a("b_in", b_in, (rows,))
        self._lib.epa_set_inequalities(self._ws, rows, a.ptr(A_in), a.ptr(b_in))

    def reset(self) -> None:
        """Forget the hot-start state."""
        self._lib.epa_reset(self._ws)

    def solve(self, v):
        """(u, status) for the demand v (k,); u is a new float64 array."""
        v = self._arrays("v", v, (self.k,))
        code = self._lib.epa_solve(self._ws, self._arrays.ptr(v), self._arrays.ptr(self._u))
        return self._u.astype(np.float64), c_status(code, "epa")

    def time_solve(self, v, samples: int = 201, batch: int = 10) -> float:
        """Median time in seconds of a C solve of a new problem (factorisation, cold start) with the
        current data, measured in C with clock_gettime."""
        v = self._arrays("v", v, (self.k,))
        return 1e-9 * self._lib.epa_time_solve(self._ws, self._arrays.ptr(v), self._arrays.ptr(self._u),
                                               samples, batch)


class CPinv:
    """The generated C WPINV / RPINV / ERPINV (``pinv.h``) for m actuators and k virtual controls.

    ``method``: "wpinv", "rpinv" or "erpinv"; ``priority`` (ERPINV): 0-based components, most important
    first (default 0..k-2, as :func:`solvers.pinv.erpinv`); ``max_iter``: pseudoinverses (default m + 1).
    """

    _CODES = {"wpinv": 0, "rpinv": 1, "erpinv": 2}

    def __init__(self, method: str, m: int, k: int, precision: str = "double", priority=None,
                 max_iter: int | None = None) -> None:
        if method not in self._CODES:
            raise InvalidValueError(f"method: expected one of {sorted(self._CODES)}, got {method!r}")
        self.method, self.m, self.k, self.precision = method, m, k, precision
        self.library = build_library(method, m, k, 0, precision)
        lib = self._lib = ctypes.CDLL(str(self.library))
        self._arrays = _CArrays(precision)
        ptr = self._arrays.pointer
        lib.pinv_workspace_size.restype = ctypes.c_ulong
        self._ws = ctypes.create_string_buffer(lib.pinv_workspace_size())
        for name, args, res in (("pinv_init", [], None), ("pinv_set_weights", [ptr], None),
                                ("pinv_set_B", [ptr], None), ("pinv_set_bounds", [ptr, ptr], None),
                                ("pinv_set_preferred", [ptr], None),
                                ("pinv_set_priority", [ctypes.c_int, ctypes.POINTER(ctypes.c_int)], ctypes.c_int),
                                (f"{method}_solve", [ptr, ptr], ctypes.c_int),
                                ("pinv_time_solve", [ctypes.c_int, ptr, ptr, ctypes.c_int, ctypes.c_int],
                                 ctypes.c_double)):
            fn = getattr(lib, name)
            fn.argtypes = [ctypes.c_void_p, *args]
            fn.restype = res
        self._solve = getattr(lib, f"{method}_solve")
        lib.pinv_init(self._ws)
        # max_iter is the first int of the workspace (pinv_workspace.max_iter)
        self._head = ctypes.c_int.from_buffer(self._ws)
        self._iterations = ctypes.c_int.from_buffer(self._ws, ctypes.sizeof(ctypes.c_int))
        if max_iter is not None:
            self._head.value = int(max_iter)
        if priority is not None:
            prio = (ctypes.c_int * len(priority))(*[int(p) for p in priority])
            if lib.pinv_set_priority(self._ws, len(priority), prio) != 0:
                raise InvalidValueError(f"priority: expected distinct 0-based indices below k = {k}, got {priority!r}")
        self._u = np.zeros(m, dtype=self._arrays.dtype)

    @property
    def iterations(self) -> int:
        """Pseudoinverses computed by the last RPINV / ERPINV solve."""
        return self._iterations.value

    def set_problem(self, W, B, umin, umax, up=None) -> None:
        m, k, a = self.m, self.k, self._arrays
        W = a("W", W, (m, m))
        B = a("B", B, (k, m))
        lb, ub = a("umin", umin, (m,)), a("umax", umax, (m,))
        up = a("up", np.zeros(m) if up is None else up, (m,))
        lib = self._lib
        lib.pinv_set_weights(self._ws, a.ptr(W))
        lib.pinv_set_B(self._ws, a.ptr(B))
        lib.pinv_set_bounds(self._ws, a.ptr(lb), a.ptr(ub))
        lib.pinv_set_preferred(self._ws, a.ptr(up))

    def solve(self, v):
        """(u, status) for the demand v (k,)."""
        v = self._arrays("v", v, (self.k,))
        code = self._solve(self._ws, self._arrays.ptr(v), self._arrays.ptr(self._u))
        return self._u.astype(np.float64), c_status(code, self.method)

    def time_solve(self, v, samples: int = 201, batch: int = 10) -> float:
        """Median time in seconds of one C solve with the current data (clock_gettime in C)."""
        v = self._arrays("v", v, (self.k,))
        return 1e-9 * self._lib.pinv_time_solve(self._ws, self._CODES[self.method], self._arrays.ptr(v),
                                                self._arrays.ptr(self._u), samples, batch)


class CWLS:
    """The generated C active-set WLS (``wls.h``) for m actuators and k virtual controls; ``hot_start``
    as :class:`solvers.wls.WLSAllocator` (off: every solve starts at the box centre, as
    :func:`solvers.wls.wls`)."""

    def __init__(self, m: int, k: int, precision: str = "double", hot_start: bool = False,
                 max_iter: int | None = None) -> None:
        self.m, self.k, self.precision = m, k, precision
        self.library = build_library("wls", m, k, 0, precision)
        lib = self._lib = ctypes.CDLL(str(self.library))
        self._arrays = _CArrays(precision)
        ptr, real = self._arrays.pointer, _real(precision)
        lib.wls_workspace_size.restype = ctypes.c_ulong
        self._ws = ctypes.create_string_buffer(lib.wls_workspace_size())
        for name, args, res in (("wls_init", [], None), ("wls_set_weights", [ptr, ptr, real], None),
                                ("wls_set_B", [ptr], None), ("wls_set_bounds", [ptr, ptr], None),
                                ("wls_set_preferred", [ptr], None), ("wls_reset", [], None),
                                ("wls_solve", [ptr, ptr], ctypes.c_int),
                                ("wls_time_solve", [ptr, ptr, ctypes.c_int, ctypes.c_int], ctypes.c_double)):
            fn = getattr(lib, name)
            fn.argtypes = [ctypes.c_void_p, *args]
            fn.restype = res
        lib.wls_init(self._ws)
        # the head of wls_workspace: int max_iter, hot_start, iterations
        ints = (ctypes.c_int * 3).from_buffer(self._ws)
        self._ints = ints
        ints[1] = 1 if hot_start else 0
        if max_iter is not None:
            ints[0] = int(max_iter)
        self._u = np.zeros(m, dtype=self._arrays.dtype)

    @property
    def iterations(self) -> int:
        return self._ints[2]

    def set_problem(self, Wu, Wv, gamma: float, B, umin, umax, up=None) -> None:
        m, k, a = self.m, self.k, self._arrays
        Wu, Wv, B = a("Wu", Wu, (m, m)), a("Wv", Wv, (k, k)), a("B", B, (k, m))
        lb, ub = a("umin", umin, (m,)), a("umax", umax, (m,))
        up = a("up", np.zeros(m) if up is None else up, (m,))
        lib = self._lib
        lib.wls_set_weights(self._ws, a.ptr(Wu), a.ptr(Wv), float(gamma))
        lib.wls_set_B(self._ws, a.ptr(B))
        lib.wls_set_bounds(self._ws, a.ptr(lb), a.ptr(ub))
        lib.wls_set_preferred(self._ws, a.ptr(up))
        lib.wls_reset(self._ws)

    def solve(self, v):
        v = self._arrays("v", v, (self.k,))
        code = self._lib.wls_solve(self._ws, self._arrays.ptr(v), self._arrays.ptr(self._u))
        return self._u.astype(np.float64), c_status(code, "wls")

    def time_solve(self, v, samples: int = 201, batch: int = 10) -> float:
        """Median time in seconds of a cold C solve with the current data (clock_gettime in C)."""
        v = self._arrays("v", v, (self.k,))
        return 1e-9 * self._lib.wls_time_solve(self._ws, self._arrays.ptr(v), self._arrays.ptr(self._u),
                                               samples, batch)
