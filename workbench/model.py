"""Symbolic plant models on CasADi SX: dynamics, outputs, Jacobians, B_u(x), discretisation.

API (stable; later changes are additions only)
----------------------------------------------
Build a model either with the builder (named scalar symbols) or from symbol vectors::

    from workbench.model import Model, ModelBuilder, Signal, Parameter

    b = ModelBuilder("pendulum")
    theta = b.state("theta", "rad"); omega = b.state("omega", "rad/s")
    tau = b.input("tau", "N m")
    g = b.parameter("g", 9.81, "m/s^2"); l = b.parameter("l", 1.0, "m")
    model = b.build(f={"theta": omega, "omega": -g / l * ca.sin(theta) + tau},
                    outputs={"angle": theta},                # optional, default y = x
                    expressions={"energy": 0.5 * omega**2 - g / l * ca.cos(theta)})   # optional

    model = Model("pendulum", x, u, f, p=p, h=None, states=["theta", "omega"], inputs=["tau"],
                  parameters=[Parameter("g", 9.81, "m/s^2"), Parameter("l", 1.0, "m")])

Numeric evaluation (NumPy in, NumPy out; ``p`` is ``None`` = the defaults, a mapping of overrides
by name, or a full vector; x, u are 1-D arrays)::

    model.f(x, u, p=None)            -> (nx,)       dx/dt = f(x, u, p)
    model.h(x, p=None)               -> (ny,)       y = h(x, p)
    model.linearize(x, u, p=None)    -> (A, B)      A = df/dx, B = df/du (exact Jacobians)
    model.output_matrix(x, p=None)   -> C           dh/dx
    model.input_matrix(x, p=None)    -> B_u(x)      (nx, nu) for input-affine f = a(x) + B_u(x) u;
                                                    NotInputAffineError otherwise
    model.drift(x, p=None)           -> a(x)        f(x, 0, p) of an input-affine model
    model.discretize(Ts, x=None, u=None, p=None, method="exact"|"taylor", order=4) -> (A, B, z)
                                                    (8.68)-(8.74); x, u default to zero
    model.expression(name, x, u, p=None)            a named extra expression (energy, thrust, ...)
    model.parameter_vector(p=None)   -> (np,)       defaults with overrides; unknown names rejected

CasADi Functions (built once per model and cached; they accept SX/MX too, for building
bigger expressions such as MPC QPs)::

    model.function("f")          (x, u, p) -> xdot
    model.function("h")          (x, p) -> y
    model.function("jacobian")   (x, u, p) -> (A, B)
    model.function("input_matrix")  (x, p) -> B_u      model.function("drift")  (x, p) -> a
    model.function("discretize", method="taylor", order=4)  (x, u, p, Ts) -> (A, B, z)
    model.function("rk4", dt=1e-3, substeps=1)   (x, u, p) -> x(t + dt)   (classical RK4)
    model.function("cvodes", dt=1e-3)             (x, u, p) -> x(t + dt)   (CasADi integrator)
    model.function("expression:NAME")             (x, u, p) -> value

Every numeric method above goes through a :class:`FastFunction` (``Function.buffer()`` with
preallocated arrays), a few us per call instead of the 6-25 us of a plain CasADi call.
``model.fast(name, **options)`` gives that evaluator for any of the Functions above; its
``args`` / ``evaluate()`` / ``results`` avoid even the copies (zero-copy hot loops), and
``model.fast(name, compiled=True, ...)`` evaluates generated, gcc-compiled C code instead.

Names: states, inputs, outputs and parameters are :class:`Signal` / :class:`Parameter` records
(name, unit, description; parameters also a default); ``model.state_names``, ``.input_names``,
``.output_names``, ``.parameter_names``, ``.parameter_defaults`` (dict), ``.nx, .nu, .ny, .np``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from workbench.errors import (
    ArgumentTypeError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    UnknownNameError,
    UnknownOptionError,
    WorkbenchError,
)

__all__ = [
    "Signal",
    "Parameter",
    "Model",
    "ModelBuilder",
    "FastFunction",
    "NotInputAffineError",
    "DISCRETIZATION_METHODS",
    "check_vector",
]

DISCRETIZATION_METHODS = ("exact", "taylor")

#: Taylor degree and squarings of the CasADi form of the "exact" discretisation (fixed, so the
#: Function has no data-dependent branches): the truncation error is below 1e-16 relative for
#: ||[A B z] Ts|| <= 2**EXACT_SQUARINGS = 64 and about 1e-13 at twice that.
EXACT_TAYLOR_DEGREE = 20
EXACT_SQUARINGS = 6


class NotInputAffineError(WorkbenchError, ValueError):
    """B_u(x) was asked of a model whose f is not affine in u."""


@dataclass(frozen=True)
class Signal:
    """A named state, input or output with its unit."""

    name: str
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class Parameter:
    """A named model parameter with its default value and unit."""

    name: str
    default: float
    unit: str = ""
    description: str = ""


def check_vector(name: str, value: Any, size: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size`` or raise a clear error."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,):
        arr = value  # the hot path of closed loops: no conversion
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ArgumentTypeError(f"{name}: expected a numeric vector of length {size}, "
                                    f"got {type(value).__name__}") from exc
        if arr.ndim > 1 and arr.size == size and max(arr.shape) == size:
            arr = arr.reshape(size)  # accept column / row vectors
        if arr.ndim != 1 or arr.shape[0] != size:
            raise DimensionError(f"{name}: expected a vector of length {size}, got shape {arr.shape}")
    # a finite sum implies finite entries (NaN and inf propagate); the full test only on suspicion
    if not math.isfinite(arr.sum()) and not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name}: entries must be finite, got {arr}")
    return arr


def parameter_set(cls: type, params: Any, label: str):
    """A plant's parameter dataclass from None (defaults), an instance, or a dict of overrides
    (unknown names rejected, naming them); the dataclass validates the values itself."""
    if params is None:
        return cls()
    if isinstance(params, cls):
        return params
    if isinstance(params, dict):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise UnknownNameError(f"params: unknown {label} parameter(s) {unknown}; known: {sorted(known)}")
        return dataclasses.replace(cls(), **params)
    raise ArgumentTypeError(f"params: expected None, a dict or {cls.__name__}, got {type(params).__name__}")


def check_positive(name: str, value: Any) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name}: expected a positive number, got {value!r}") from exc
    if not math.isfinite(val) or val <= 0:
        raise InvalidValueError(f"{name}: expected a positive finite number, got {value!r}")
    return val


class FastFunction:
    """Low-overhead evaluator of a casadi.Function with dense inputs/outputs (``Function.buffer()``).

    Arguments are copied into preallocated arrays, the Function runs on them, and the outputs are
    returned as fresh NumPy arrays shaped like the Function's outputs (column outputs as 1-D arrays
    unless flagged in ``matrix_outputs``).
    Not thread-safe (one set of buffers per instance).

    Zero-copy use in hot loops: write into ``args[i]`` (flat, column-major arrays), call
    :meth:`evaluate`, read ``results[i]`` (views in the output shapes, overwritten by the next call).
    """

    def __init__(self, function: ca.Function, matrix_outputs: Sequence[bool] | None = None):
        self.function = _dense_outputs(function)
        matrix = list(matrix_outputs) if matrix_outputs is not None else [False] * self.function.n_out()
        self._args = [np.zeros(self.function.nnz_in(i)) for i in range(self.function.n_in())]
        self._res = [np.zeros(self.function.nnz_out(i)) for i in range(self.function.n_out())]
        self._matrix_in = [self.function.size2_in(i) > 1 for i in range(self.function.n_in())]
        # views of the result buffers in the output shapes (column-major, as CasADi stores them)
        self._views = [r.reshape(self.function.size_out(i) if matrix[i] else self._shape(self.function.size_out(i)),
                                 order="F") for i, r in enumerate(self._res)]
        self._single = self.function.n_out() == 1
        self._buffer, self._eval = self.function.buffer()
        for i, arr in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._res):
            self._buffer.set_res(i, memoryview(arr))

    @staticmethod
    def _shape(size: tuple[int, int]) -> tuple[int, ...]:
        rows, cols = size
        return (rows,) if cols == 1 else (rows, cols)

    @property
    def args(self) -> list[np.ndarray]:
        """The input buffers (flat, column-major)."""
        return self._args

    @property
    def results(self) -> list[np.ndarray]:
        """The outputs of the last :meth:`evaluate`, as views in the output shapes."""
        return self._views

    def evaluate(self) -> None:
        """Run the Function on the current input buffers."""
        self._eval()

    def __call__(self, *args):
        """Evaluate; returns one array for a single-output Function, else a tuple."""
        if len(args) != len(self._args):
            raise ArgumentTypeError(f"{self.function.name()}: expected {len(self._args)} arguments, got {len(args)}")
        for dst, src, matrix in zip(self._args, args, self._matrix_in):
            dst[:] = np.ravel(src, order="F") if matrix else src
        self._eval()
        if self._single:
            return self._views[0].copy()
        return tuple(v.copy() for v in self._views)


def _dense_outputs(function: ca.Function) -> ca.Function:
    """``function`` itself if its outputs are dense, else a wrapper with densified outputs."""
    if all(function.sparsity_out(i).is_dense() for i in range(function.n_out())):
        return function
    args = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    outputs = [ca.densify(o) for o in function.call(args)]
    return ca.Function(function.name(), args, outputs, function.name_in(), function.name_out())


def _as_signals(kind: str, items: Sequence[str | Signal] | None, size: int, prefix: str) -> tuple[Signal, ...]:
    if items is None:
        return tuple(Signal(f"{prefix}{i}") for i in range(size))
    signals = tuple(s if isinstance(s, Signal) else Signal(str(s)) for s in items)
    if len(signals) != size:
        raise DimensionError(f"{kind}: expected {size} names, got {len(signals)}")
    names = [s.name for s in signals]
    if len(set(names)) != len(names):
        raise InvalidValueError(f"{kind}: names must be unique, got {names}")
    return signals


def _as_parameters(items: Sequence[Parameter] | Mapping[str, float] | None, size: int) -> tuple[Parameter, ...]:
    if items is None:
        if size:
            raise InvalidValueError("parameters: p has entries, so their names and defaults are required")
        return ()
    if isinstance(items, Mapping):
        items = [Parameter(k, float(v)) for k, v in items.items()]
    params = tuple(items)
    if len(params) != size:
        raise DimensionError(f"parameters: expected {size} parameters (size of p), got {len(params)}")
    names = [q.name for q in params]
    if len(set(names)) != len(names):
        raise InvalidValueError(f"parameters: names must be unique, got {names}")
    for q in params:
        if not math.isfinite(float(q.default)):
            raise NonFiniteError(f"parameters: default of {q.name!r} must be finite, got {q.default}")
    return params


def _column(name: str, value, allow_empty: bool = True) -> ca.SX:
    if value is None:
        return ca.SX(0, 1)
    if isinstance(value, (list, tuple)):
        value = ca.vertcat(*value) if value else ca.SX(0, 1)
    if not isinstance(value, ca.SX):
        raise ArgumentTypeError(f"{name}: expected a casadi.SX column, got {type(value).__name__}")
    if value.size2() != 1 and value.numel() > 0:
        raise DimensionError(f"{name}: expected a column vector, got shape {value.shape}")
    if not allow_empty and value.numel() == 0:
        raise DimensionError(f"{name}: must not be empty")
    return value


class Model:
    """A continuous-time plant dx/dt = f(x, u, p), y = h(x, p) over CasADi SX.

    Parameters
    ----------
    name : str
        Model name (used for generated Function and C symbol names).
    x, u, p : casadi.SX
        Column vectors of purely symbolic states, inputs and parameters (p may be None).
    f : casadi.SX
        Right-hand side, same length as x.
    h : casadi.SX, optional
        Outputs as a function of x and p; default y = x.
    states, inputs, outputs : sequence of str or Signal, optional
        Names and units; defaults x0.., u0.., y0.. (outputs default to the state names if h is None).
    parameters : sequence of Parameter or mapping name -> default
        Names and default values of p.
    expressions : mapping name -> casadi.SX, optional
        Further named expressions of (x, u, p) (energy, thrust, ...) available as Functions.
    """

    def __init__(self, name: str, x, u, f, *, p=None, h=None, states=None, inputs=None, outputs=None,
                 parameters=None, expressions: Mapping[str, Any] | None = None, description: str = ""):
        if not isinstance(name, str) or not name.isidentifier():
            raise InvalidValueError(f"name: expected an identifier (it names C symbols), got {name!r}")
        self.name = name
        self.description = description
        self.x = _column("x", x, allow_empty=False)
        self.u = _column("u", u)
        self.p = _column("p", p)
        self.rhs = _column("f", f)
        for label, vec in (("x", self.x), ("u", self.u), ("p", self.p)):
            if not vec.is_valid_input():
                raise ArgumentTypeError(f"{label}: must consist of pure symbols (casadi.SX.sym)")
        if self.rhs.numel() != self.x.numel():
            raise DimensionError(f"f: expected {self.x.numel()} entries (one per state), got {self.rhs.numel()}")
        self.states = _as_signals("states", states, self.nx, "x")
        self.inputs = _as_signals("inputs", inputs, self.nu, "u")
        self.parameters = _as_parameters(parameters, self.np)
        if h is None:
            self.out = self.x
            outputs = outputs if outputs is not None else self.states
        else:
            self.out = _column("h", h)
            if self.nu and ca.depends_on(self.out, self.u):
                raise InvalidValueError("h: outputs must not depend on the inputs u")
        self.outputs = _as_signals("outputs", outputs, self.out.numel(), "y")
        self.expressions = {str(k): ca.SX(v) for k, v in (expressions or {}).items()}
        self._p0 = np.array([q.default for q in self.parameters], dtype=float)
        self._functions: dict[tuple, ca.Function] = {}
        self._fast: dict[tuple, FastFunction] = {}

    # ----------------------------------------------------------------------------------------
    # names and sizes
    # ----------------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        return self.x.numel()

    @property
    def nu(self) -> int:
        return self.u.numel()

    @property
    def np(self) -> int:
        return self.p.numel()

    @property
    def ny(self) -> int:
        return self.out.numel()

    @property
    def state_names(self) -> list[str]:
        return [s.name for s in self.states]

    @property
    def input_names(self) -> list[str]:
        return [s.name for s in self.inputs]

    @property
    def output_names(self) -> list[str]:
        return [s.name for s in self.outputs]

    @property
    def parameter_names(self) -> list[str]:
        return [q.name for q in self.parameters]

    @property
    def parameter_defaults(self) -> dict[str, float]:
        return {q.name: float(q.default) for q in self.parameters}

    def __repr__(self) -> str:
        return f"Model({self.name!r}, nx={self.nx}, nu={self.nu}, np={self.np}, ny={self.ny})"

    def parameter_vector(self, p=None) -> np.ndarray:
        """Numeric parameter vector: defaults (None), defaults with overrides (mapping), or a full vector."""
        if p is None:
            return self._p0.copy()
        if isinstance(p, Mapping):
            unknown = sorted(set(p) - set(self.parameter_names))
            if unknown:
                raise UnknownNameError(f"p: unknown parameter(s) {unknown} of model {self.name!r}; "
                                       f"known: {self.parameter_names}")
            vec = self._p0.copy()
            index = {n: i for i, n in enumerate(self.parameter_names)}
            for key, val in p.items():
                vec[index[key]] = val
            return check_vector("p", vec, self.np)
        return check_vector("p", p, self.np)

    def with_defaults(self, values: Mapping[str, float]) -> Model:
        """A copy of this model whose parameter defaults are replaced by ``values`` (by name)."""
        vec = self.parameter_vector(values)
        params = [Parameter(q.name, float(v), q.unit, q.description) for q, v in zip(self.parameters, vec)]
        return Model(self.name, self.x, self.u, self.rhs, p=self.p, h=None if self.out is self.x else self.out,
                     states=self.states, inputs=self.inputs, outputs=self.outputs, parameters=params,
                     expressions=self.expressions, description=self.description)

    # ----------------------------------------------------------------------------------------
    # symbolic pieces
    # ----------------------------------------------------------------------------------------
    def is_input_affine(self) -> bool:
        """True if f is affine in u, i.e. df/du does not depend on u."""
        return self.nu == 0 or not ca.depends_on(self._input_jacobian(), self.u)

    def _input_jacobian(self) -> ca.SX:
        """df/du in reverse mode: exact through look-up-table calls, whose forward-mode Jacobian keeps
        terms like u * (derivative with zero seed) that never simplify and would make an input-affine
        model look non-affine."""
        return ca.jacobian(self.rhs, self.u, {"allow_forward": False})

    def _require_input_affine(self) -> None:
        if not self.is_input_affine():
            raise NotInputAffineError(f"model {self.name!r}: f is not affine in the inputs u, so B_u(x) "
                                      "(df/du independent of u) does not exist; use linearize(x, u) instead")

    def _build(self, kind: str, options: dict) -> ca.Function:
        x, u, p, f = self.x, self.u, self.p, self.rhs
        n = self.name
        if kind == "f":
            return ca.Function(f"{n}_f", [x, u, p], [f], ["x", "u", "p"], ["xdot"])
        if kind == "h":
            return ca.Function(f"{n}_h", [x, p], [self.out], ["x", "p"], ["y"])
        if kind == "output_matrix":
            return ca.Function(f"{n}_C", [x, p], [ca.densify(ca.jacobian(self.out, x))], ["x", "p"], ["C"])
        if kind == "jacobian":
            return ca.Function(f"{n}_jacobian", [x, u, p], [ca.densify(ca.jacobian(f, x)),
                                                              ca.densify(ca.jacobian(f, u))],
                               ["x", "u", "p"], ["A", "B"])
        if kind == "input_matrix":
            self._require_input_affine()
            Bu = ca.densify(self._input_jacobian())
            return ca.Function(f"{n}_input_matrix", [x, p], [Bu], ["x", "p"], ["Bu"])
        if kind == "drift":
            self._require_input_affine()
            a = ca.substitute(f, u, ca.DM.zeros(self.nu)) if self.nu else f
            return ca.Function(f"{n}_drift", [x, p], [a], ["x", "p"], ["a"])
        if kind == "discretize":
            return self._build_discretize(**options)
        if kind == "rk4":
            return self._build_rk4(**options)
        if kind == "cvodes":
            return self._build_cvodes(**options)
        if kind.startswith("expression:"):
            key = kind.split(":", 1)[1]
            if key not in self.expressions:
                raise UnknownNameError(f"expression {key!r} not defined for model {self.name!r}; "
                                       f"known: {sorted(self.expressions)}")
            return ca.Function(f"{n}_{key}", [x, u, p], [self.expressions[key]], ["x", "u", "p"], [key])
        raise UnknownNameError(f"function {kind!r} unknown; expected one of f, h, output_matrix, jacobian, "
                               "input_matrix, drift, discretize, rk4, cvodes, expression:NAME")

    _OPTIONS = {"discretize": {"method", "order"}, "rk4": {"dt", "substeps"},
                "cvodes": {"dt", "abstol", "reltol"}}

    def function(self, kind: str, **options) -> ca.Function:
        """The cached CasADi Function ``kind`` (see the module docstring for the list)."""
        allowed = self._OPTIONS.get(kind, set())
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise UnknownOptionError(f"function {kind!r}: unknown option(s) {unknown}; allowed {sorted(allowed)}")
        key = (kind, tuple(sorted(options.items())))
        if key not in self._functions:
            self._functions[key] = self._build(kind, options)
        return self._functions[key]

    def fast(self, kind: str, *, compiled: bool = False, **options) -> FastFunction:
        """Low-overhead NumPy evaluator of ``function(kind, **options)`` (cached).

        ``compiled=True`` evaluates generated C instead (compiled once with the system C compiler,
        see :func:`workbench.codegen.compile_function`; not for "cvodes").
        """
        key = (kind, tuple(sorted(options.items())), bool(compiled))
        if key not in self._fast:
            fun = self.function(kind, **options)
            if compiled:
                if kind == "cvodes":
                    raise InvalidValueError("compiled: CasADi cannot generate C code of the CVODES integrator; use rk4")
                from workbench.codegen import compile_function  # codegen builds on this module

                fun = compile_function(_dense_outputs(fun))
            self._fast[key] = FastFunction(fun, _MATRIX_OUTPUTS.get(kind))
        return self._fast[key]

    # ----------------------------------------------------------------------------------------
    # numeric evaluation
    # ----------------------------------------------------------------------------------------
    def _xup(self, x, u, p):
        return check_vector("x", x, self.nx), check_vector("u", u, self.nu), self._parameters(p)

    def _parameters(self, p) -> np.ndarray:
        # the defaults are passed without a copy: FastFunction copies its arguments
        return self._p0 if p is None else self.parameter_vector(p)

    def f(self, x, u, p=None) -> np.ndarray:
        """dx/dt = f(x, u, p)."""
        return self.fast("f")(*self._xup(x, u, p))

    def h(self, x, p=None) -> np.ndarray:
        """y = h(x, p)."""
        return self.fast("h")(check_vector("x", x, self.nx), self._parameters(p))

    def output_matrix(self, x=None, p=None) -> np.ndarray:
        """C = dh/dx at x (default the origin)."""
        x = np.zeros(self.nx) if x is None else x
        return self.fast("output_matrix")(check_vector("x", x, self.nx), self._parameters(p))

    def linearize(self, x, u, p=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact Jacobians A = df/dx, B = df/du at (x, u) (first-order terms of (8.56) / (8.64))."""
        return self.fast("jacobian")(*self._xup(x, u, p))

    def input_matrix(self, x, p=None) -> np.ndarray:
        """B_u(x) of an input-affine model f = a(x) + B_u(x) u (8.24); NotInputAffineError otherwise."""
        fun = self.fast("input_matrix")
        return fun(check_vector("x", x, self.nx), self._parameters(p))

    def drift(self, x, p=None) -> np.ndarray:
        """a(x) = f(x, 0, p) of an input-affine model."""
        return self.fast("drift")(check_vector("x", x, self.nx), self._parameters(p))

    def expression(self, name: str, x, u, p=None):
        """Value of the named extra expression at (x, u, p)."""
        return self.fast(f"expression:{name}")(*self._xup(x, u, p))

    def discretize(self, Ts, x=None, u=None, p=None, *, method: str = "exact", order: int = 4):
        """Discrete-time affine model x+ = A x + B u + z of the linearisation at (x, u) (8.66)-(8.74).

        With Â, B̂ the Jacobians and ẑ = f(x, u) (8.64), A = Φ(Ts) (8.68a), B = Γ B̂ (8.68b) and
        z = Γ ẑ (8.72), where Γ = ∫_0^Ts Φ(t) dt. Deviations x̂ = x - x_k, û = u - u_k as in (8.62).

        method="exact" evaluates Φ and Γ through the matrix exponential of the augmented matrix
        [[Â, B̂, ẑ], [0, 0, 0]] Ts (scipy.linalg.expm); method="taylor" uses the truncated series
        (8.69) and (8.74) with ``order`` = n_d terms beyond the identity (n_d = 4 in the thesis).
        ``x`` and ``u`` default to zero (the natural point for a linear model).
        """
        Ts = check_positive("Ts", Ts)
        x = np.zeros(self.nx) if x is None else x
        u = np.zeros(self.nu) if u is None else u
        x, u, p = self._xup(x, u, p)
        if method == "taylor":
            return self.fast("discretize", method="taylor", order=_check_order(order))(x, u, p, Ts)
        if method != "exact":
            raise InvalidValueError(f"method: expected one of {DISCRETIZATION_METHODS}, got {method!r}")
        A_c, B_c = self.linearize(x, u, p)
        z_c = self.f(x, u, p)
        n, m = self.nx, self.nu
        M = np.zeros((n + m + 1, n + m + 1))
        M[:n, :n], M[:n, n:n + m], M[:n, n + m] = A_c, B_c, z_c
        E = scipy.linalg.expm(M * Ts)
        return E[:n, :n], E[:n, n:n + m], E[:n, n + m]

    # ----------------------------------------------------------------------------------------
    # discretisation and one-step integrators as CasADi Functions
    # ----------------------------------------------------------------------------------------
    def _build_discretize(self, method: str = "taylor", order: int = 4) -> ca.Function:
        """(x, u, p, Ts) -> (A, B, z); taylor (8.69)/(8.74), or "exact" by scaling and squaring."""
        if method == "exact":
            return self._build_discretize_exact()
        if method != "taylor":
            raise InvalidValueError(f"method: expected one of {DISCRETIZATION_METHODS}, got {method!r}")
        order = _check_order(order)
        Ts = ca.SX.sym("Ts")
        n = self.nx
        A_c = ca.jacobian(self.rhs, self.x)
        B_c = ca.jacobian(self.rhs, self.u)
        Phi = ca.SX.eye(n)
        Gamma = ca.SX.eye(n) * Ts
        term = ca.SX.eye(n)
        for i in range(1, order + 1):
            term = ca.mtimes(term, A_c) * Ts / i          # (Â Ts)^i / i!
            Phi = Phi + term
            Gamma = Gamma + term * Ts / (i + 1)           # Â^i Ts^(i+1) / (i+1)!   (8.74)
        A, B, z = Phi, ca.mtimes(Gamma, B_c), ca.mtimes(Gamma, self.rhs)
        return ca.Function(f"{self.name}_discretize_taylor", [self.x, self.u, self.p, Ts],
                           [ca.densify(A), ca.densify(B), ca.densify(z)], ["x", "u", "p", "Ts"], ["A", "B", "z"])

    def _build_discretize_exact(self) -> ca.Function:
        """(x, u, p, Ts) -> (A, B, z) from exp([[Â, B̂, ẑ], [0, 0, 0]] Ts) by scaling and squaring.

        Built over MX around the Jacobian Function, so the matrix products stay loops (compact C).
        """
        n, m = self.nx, self.nu
        x, u, p, Ts = (ca.MX.sym(k, s) for k, s in (("x", n), ("u", m), ("p", self.np), ("Ts", 1)))
        A_c, B_c = self.function("jacobian")(x, u, p)
        z_c = self.function("f")(x, u, p)
        M = ca.vertcat(ca.horzcat(A_c, B_c, z_c), ca.MX.zeros(m + 1, n + m + 1))
        E = _expm_scaling_squaring(M * Ts)
        return ca.Function(f"{self.name}_discretize_exact", [x, u, p, Ts],
                           [E[:n, :n], E[:n, n:n + m], E[:n, n + m]], ["x", "u", "p", "Ts"], ["A", "B", "z"])

    def _build_rk4(self, dt: float = 1e-3, substeps: int = 1) -> ca.Function:
        """Classical fourth-order Runge-Kutta over dt with the input held constant."""
        dt = check_positive("dt", dt)
        substeps = int(substeps)
        if substeps < 1:
            raise InvalidValueError(f"substeps: expected a positive integer, got {substeps}")
        f = self.function("f")
        h = dt / substeps
        xk = self.x
        for _ in range(substeps):
            k1 = f(xk, self.u, self.p)
            k2 = f(xk + h / 2 * k1, self.u, self.p)
            k3 = f(xk + h / 2 * k2, self.u, self.p)
            k4 = f(xk + h * k3, self.u, self.p)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function(f"{self.name}_rk4", [self.x, self.u, self.p], [xk], ["x", "u", "p"], ["x_next"])

    def _build_cvodes(self, dt: float = 1e-3, abstol: float = 1e-10, reltol: float = 1e-10) -> ca.Function:
        """CasADi's CVODES integrator over dt with u and p held constant."""
        dt = check_positive("dt", dt)
        up = ca.vertcat(self.u, self.p)
        dae = {"x": self.x, "p": up, "ode": self.rhs}
        integ = ca.integrator(f"{self.name}_cvodes_int", "cvodes", dae, 0.0, dt,
                              {"abstol": abstol, "reltol": reltol})
        xs, us, ps = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu), ca.MX.sym("p", self.np)
        x_next = integ(x0=xs, p=ca.vertcat(us, ps))["xf"]
        return ca.Function(f"{self.name}_cvodes", [xs, us, ps], [x_next], ["x", "u", "p"], ["x_next"])


_MATRIX_OUTPUTS = {"jacobian": (True, True), "input_matrix": (True,), "output_matrix": (True,),
                   "discretize": (True, True, False)}


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise InvalidValueError(f"order: expected a positive integer n_d, got {order!r}")
    return int(order)


def _expm_scaling_squaring(M: ca.MX) -> ca.MX:
    """exp(M) by a degree-EXACT_TAYLOR_DEGREE Taylor polynomial of M / 2**s, squared s times."""
    n = M.size1()
    S = M / 2.0**EXACT_SQUARINGS
    E = ca.MX.eye(n)
    term = ca.MX.eye(n)
    for i in range(1, EXACT_TAYLOR_DEGREE + 1):
        term = ca.mtimes(term, S) / i
        E = E + term
    for _ in range(EXACT_SQUARINGS):
        E = ca.mtimes(E, E)
    return E


class ModelBuilder:
    """Declare named scalar states, inputs and parameters, then :meth:`build` a :class:`Model`."""

    def __init__(self, name: str, description: str = ""):
        self.name = name
        self.description = description
        self._states: list[tuple[Signal, ca.SX]] = []
        self._inputs: list[tuple[Signal, ca.SX]] = []
        self._params: list[tuple[Parameter, ca.SX]] = []

    def _new(self, store, record, name):
        if any(r.name == name for r, _ in self._states + self._inputs + self._params):
            raise InvalidValueError(f"name {name!r} already declared in model {self.name!r}")
        sym = ca.SX.sym(name)
        store.append((record, sym))
        return sym

    def state(self, name: str, unit: str = "", description: str = "") -> ca.SX:
        return self._new(self._states, Signal(name, unit, description), name)

    def input(self, name: str, unit: str = "", description: str = "") -> ca.SX:
        return self._new(self._inputs, Signal(name, unit, description), name)

    def parameter(self, name: str, default: float, unit: str = "", description: str = "") -> ca.SX:
        return self._new(self._params, Parameter(name, float(default), unit, description), name)

    def build(self, f, outputs=None, output_units: Mapping[str, str] | None = None,
              expressions: Mapping[str, Any] | None = None) -> Model:
        """The Model with right-hand side ``f`` (mapping state name -> expression, or a sequence in
        declaration order) and optional ``outputs`` (mapping output name -> expression)."""
        names = [s.name for s, _ in self._states]
        if isinstance(f, Mapping):
            missing, extra = sorted(set(names) - set(f)), sorted(set(f) - set(names))
            if missing or extra:
                raise UnknownNameError(f"f: expected one expression per state {names}; "
                                       f"missing {missing}, unknown {extra}")
            f = [f[n] for n in names]
        h, out_signals = None, None
        if outputs is not None:
            units = dict(output_units or {})
            out_signals = [Signal(k, units.get(k, "")) for k in outputs]
            h = ca.vertcat(*[ca.SX(v) for v in outputs.values()])
        return Model(self.name, ca.vertcat(*[s for _, s in self._states]),
                     ca.vertcat(*[s for _, s in self._inputs]) if self._inputs else None,
                     ca.vertcat(*[ca.SX(e) for e in f]),
                     p=ca.vertcat(*[s for _, s in self._params]) if self._params else None,
                     h=h, states=[s for s, _ in self._states], inputs=[s for s, _ in self._inputs],
                     outputs=out_signals, parameters=[q for q, _ in self._params],
                     expressions=expressions, description=self.description)
