"""The MPC step in C: the generated QP data of a :class:`workbench.mpc.CondensedMPC` joined with the C EPA.

    from solvers.embedded.mpc_step import write_mpc_step, CMPCStep
    built = write_mpc_step(mpc, "build/mpc", epa_options={"progress_tol": 1e-9})
    step = CMPCStep(built.library)            # ctypes; one static workspace per loaded library
    u, status = step(x, u_prev, r_preview)     # as MPCController(mpc, "epa", policy="send").step

The C function (``mpc_step.h``)::

    int mpc_step(const double *x, const double *u_prev, const double *r_preview, double *u_out);

evaluates the CasADi-generated QP data (8.104) in EPA's form (W_delta, c_u = 2 c_delta, the rows of A_iq
that depend on the state row-major, b_iq; the Function :func:`epa_data_function`; the constant input rows
are set once, :func:`first_varying_row`), solves min u'W u + c_u'u s.t. A_iq u <= b_iq with the C
EPA built for (n variables, no equalities, n_in rows) and the given options (hot start from the last
step, 6.3.5), and returns u = u_prev + first move (8.86). Statuses and fallbacks are those of
:class:`workbench.mpc.MPCController` with ``policy="send"``: a QP that is not solved sends the computed
first input clipped to the input bounds; non-finite QP data, or W_delta not positive definite in
floating point, hold u_prev with status numerical_error. ``r_preview`` is row-major (np, ny): r_{k+1}
first. The workspace is static (no malloc in a step); the sizes are fixed at generation in
``wb_config.h`` (EPA) and ``mpc_config.h`` (the MPC).

CLI: ``workbench codegen mpc --config F.toml --out DIR`` (``--solver epa``, the default); the EPA options
come from the table ``[epa]`` of F (fields of :class:`solvers.epa.options.EPAOptions` and ``hot_start``).
"""

from __future__ import annotations

import ctypes
import os
import subprocess
from dataclasses import dataclass
from importlib.resources import files as package_files
from pathlib import Path

import casadi as ca
import numpy as np

from solvers.embedded.generate import CCompilerError, compiler, write_sources
from solvers.epa.options import STATUS_NAMES, EPAOptions
from workbench.codegen import CodegenError, generate_mpc_code, print_mpc_result, read_mpc_description
from workbench.errors import DimensionError, UnknownOptionError
from workbench.qp import Status

__all__ = ["MPCStepBuild", "CMPCStep", "epa_data_function", "first_varying_row", "constant_rows", "write_mpc_step",
           "cli_codegen_mpc_epa", "BUILD_FLAGS"]

#: Compiler flags of the step's shared library (a host build, for this machine: -march=native).
#: Reassociation lets the compiler vectorise the dot products (rounding changes only), and unrolling
#: with variable expansion splits each dot product into independent partial sums (the factorisation
#: and the triangular solves of the C EPA are otherwise bound by the latency of one chain of
#: additions); inf and NaN keep their meaning (no -ffinite-math-only). A target build chooses its own flags.
BUILD_FLAGS = ("-std=c99", "-O3", "-march=native", "-fassociative-math", "-fno-signed-zeros",
               "-fno-trapping-math", "-funroll-loops", "-fvariable-expansion-in-unroller", "-fPIC")
_VERIFY_TOLERANCE = 1e-12


@dataclass
class MPCStepBuild:
    """Files of a generated MPC step."""

    directory: Path
    sources: list[Path]
    library: Path
    data_function: str
    max_relative_error: float


def first_varying_row(mpc) -> int:
    """Index of the first row of A_iq that depends on an argument (x, u_prev, r, p), from the structural
    Jacobian sparsity: the rows before it are constant (the input rows (8.95) of the rate form), set once
    in the C step instead of being evaluated and copied at every step."""
    fun, rows = mpc.function, mpc.n_inequalities
    varying = set()
    for i in range(fun.n_in()):
        varying.update(int(nz) % rows for nz in fun.jac_sparsity(2, i).row())  # nz of vec(A_iq), by columns
    return min(varying, default=rows)


def epa_data_function(mpc, first_row: int = 0) -> ca.Function:
    """(x, u_prev, r (ny, np): the preview r_preview transposed, p) -> (W, c_u, A_rows', b_iq): the QP data
    (8.104) in the C EPA's form, min u'W u + c_u'u s.t. A_iq u <= b_iq with c_u = 2 c and A_rows = rows
    first_row.. of A_iq; A_rows' stored by columns is A_rows by rows, r by columns is r_preview by rows.
    The Function of the MPC is inlined, so the generated C computes only what these outputs need."""
    fun = mpc.function
    x, u_prev = ca.MX.sym("x", mpc.model.nx), ca.MX.sym("u_prev", mpc.nu)
    r, p = ca.MX.sym("r", mpc.ny, mpc.np), ca.MX.sym("p", mpc.model.np)
    W, c, A, b = fun.call([x, u_prev, r.T, p], True, False)
    return ca.Function(f"{fun.name()}_epa_data", [x, u_prev, r, p], [W, 2 * c, A[first_row:, :].T, b],
                       ["x", "u_prev", "r", "p"], ["W", "c_u", "A_rows_T", "b_iq"])


def constant_rows(mpc, first_row: int) -> np.ndarray:
    """Rows 0..first_row-1 of A_iq (constant: see :func:`first_varying_row`), evaluated once."""
    args = [np.zeros(mpc.model.nx), np.zeros(mpc.nu), np.zeros((mpc.np, mpc.ny)), mpc.model.parameter_vector()]
    return np.asarray(mpc.function(*args)[2], dtype=float)[:first_row]


def _c_array(values) -> str:
    return "{" + ", ".join(f"{float(v):.17g}" for v in np.ravel(values)) + "}" if np.size(values) else "{0}"


def _split_epa_options(options: dict | None) -> tuple[EPAOptions, bool]:
    options = dict(options or {})
    hot_start = bool(options.pop("hot_start", True))
    if options.pop("infeasible", "auto") not in ("auto", "projection", "gradient_projection"):
        raise UnknownOptionError("epa infeasible: expected 'auto', 'projection' or 'gradient_projection'")
    return EPAOptions.build(**options), hot_start  # infeasible: no equalities, so no gradient projection


def _config_header(mpc, data: str, hot_start: bool, first_row: int) -> str:
    lines = ["/* Generated by `workbench codegen mpc`: sizes and data of this MPC step. */",
             "#ifndef MPC_CONFIG_H", "#define MPC_CONFIG_H", f'#include "{data}.h"', "",
             f"#define MPC_DATA {data}", f"#define MPC_NX {mpc.model.nx}", f"#define MPC_NU {mpc.nu}",
             f"#define MPC_NP {mpc.np}", f"#define MPC_NY {mpc.ny}", f"#define MPC_N {mpc.n_variables}",
             f"#define MPC_NIN {mpc.n_inequalities}", f"#define MPC_NPAR {mpc.model.np}",
             "/* rows 0..MPC_NCONST-1 of A_iq are constant (row-major), the data function gives the others */",
             f"#define MPC_NCONST {first_row}", f"#define MPC_A_CONST {_c_array(constant_rows(mpc, first_row))}",
             f"#define MPC_HOT_START {int(hot_start)}",
             f"#define MPC_PARAMETERS {_c_array(mpc.model.parameter_vector())}",
             f"#define MPC_UMIN {_c_array(mpc.umin)}".replace("inf", "HUGE_VAL"),
             f"#define MPC_UMAX {_c_array(mpc.umax)}".replace("inf", "HUGE_VAL"), "", "#endif", ""]
    return "\n".join(lines)


def _verify(fun: ca.Function, library: Path, mpc, points: int, seed: int) -> float:
    """Largest relative error of the compiled data function against the symbolic one at random points."""
    compiled = ca.external(fun.name(), str(library))
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(points):
        args = [rng.normal(0.0, 0.5, mpc.model.nx), rng.normal(0.0, 0.5, mpc.nu),
                rng.normal(0.0, 0.3, (mpc.ny, mpc.np)), mpc.model.parameter_vector()]
        for a, b in zip(fun.call(args), compiled.call(args)):
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            worst = max(worst, float(np.abs(b - a).max() / max(np.abs(a).max(), 1e-300)))
    return worst


def write_mpc_step(mpc, out, *, epa_options: dict | None = None, verify_points: int = 3, seed: int = 0,
                   flags: tuple[str, ...] = BUILD_FLAGS) -> MPCStepBuild:
    """Write the MPC step's C (the data function, the EPA for (n, 0, n_in), ``mpc_step.{c,h}``,
    ``mpc_config.h``) into ``out``, compile ``libmpc_step.so`` (with the timing harness,
    ``-DWB_TIMING``) and verify the compiled data function against the symbolic one."""
    out = Path(out)
    opts, hot_start = _split_epa_options(epa_options)
    paths = write_sources("epa", mpc.n_variables, 0, out, p=mpc.n_inequalities, options=opts)
    first_row = first_varying_row(mpc)
    fun = epa_data_function(mpc, first_row)
    data = fun.name()
    gen = ca.CodeGenerator(f"{data}.c", {"with_header": True, "casadi_real": "double"})
    gen.add(fun)
    gen.generate(str(out) + os.sep)
    here = package_files("solvers.embedded")
    for name in ("mpc_step.h", "mpc_step.c"):
        (out / name).write_text(here.joinpath(name).read_text())
    (out / "mpc_config.h").write_text(_config_header(mpc, data, hot_start, first_row))
    sources = [out / "mpc_step.c", out / "epa.c", out / f"{data}.c"]
    library = out / "libmpc_step.so"
    cmd = [compiler(), *flags, "-shared", "-DWB_TIMING", "-o", str(library), *map(str, sources), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CCompilerError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[:600]}")
    error = _verify(fun, library, mpc, verify_points, seed)
    if not error <= _VERIFY_TOLERANCE:
        raise CodegenError(f"compiled MPC step data differ from the symbolic Function: {error:.3g}")
    written = [*paths, out / f"{data}.h", out / "mpc_config.h", out / "mpc_step.h", *sources]
    return MPCStepBuild(out, sorted(set(written)), library, data, error)


class CMPCStep:
    """The compiled ``mpc_step`` loaded through ctypes. The C workspace is static: every CMPCStep on the
    same library file shares it (build one library per controller)."""

    def __init__(self, library) -> None:
        lib = self._lib = ctypes.CDLL(str(library))
        dp = ctypes.POINTER(ctypes.c_double)
        for name, args, res in (("mpc_init", [], ctypes.c_int), ("mpc_reset", [], None),
                                ("mpc_set_parameters", [dp], None), ("mpc_step", [dp, dp, dp, dp], ctypes.c_int),
                                ("mpc_iterations", [], ctypes.c_int),
                                ("mpc_dimensions", [ctypes.POINTER(ctypes.c_int)], None),
                                ("mpc_time_steps", [ctypes.c_int, dp, dp, dp, dp, ctypes.c_int], ctypes.c_double)):
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, res
        dims = (ctypes.c_int * 7)()
        lib.mpc_dimensions(dims)
        self.nx, self.nu, self.np, self.ny, self.n_variables, self.n_inequalities, self.n_parameters = list(dims)
        self._u = np.zeros(self.nu)
        lib.mpc_init()

    def _vector(self, name: str, value, size: int) -> np.ndarray:
        arr = np.ascontiguousarray(value, dtype=np.float64)
        if arr.shape != (size,):
            raise DimensionError(f"{name}: expected {size} entries, got shape {arr.shape}")
        return arr

    def _preview(self, r_preview) -> np.ndarray:
        arr = np.asarray(r_preview, dtype=np.float64)
        if arr.shape == (self.ny,):
            arr = np.tile(arr, (self.np, 1))  # held over the horizon, as CondensedMPC.reference_preview
        if arr.shape != (self.np, self.ny):
            raise DimensionError(f"r_preview: expected shape ({self.np}, {self.ny}) or ({self.ny},), got {arr.shape}")
        return np.ascontiguousarray(arr)

    @staticmethod
    def _ptr(arr: np.ndarray):
        return arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def __call__(self, x, u_prev, r_preview) -> tuple[np.ndarray, Status]:
        """(u, status) of one step; the hot-start state carries over to the next call."""
        x = self._vector("x", x, self.nx)
        u_prev = self._vector("u_prev", u_prev, self.nu)
        r = self._preview(r_preview)
        code = self._lib.mpc_step(self._ptr(x), self._ptr(u_prev), self._ptr(r), self._ptr(self._u))
        return self._u.copy(), STATUS_NAMES[code]

    @property
    def iterations(self) -> int:
        """Exterior plus gradient-projection iterations of the last step."""
        return self._lib.mpc_iterations()

    def reset(self) -> None:
        """A cold start at the next step."""
        self._lib.mpc_reset()

    def set_parameters(self, p) -> None:
        self._lib.mpc_set_parameters(self._ptr(self._vector("p", p, self.n_parameters)))

    def time_steps(self, X, U, R, repeats: int = 21) -> tuple[float, np.ndarray]:
        """(median seconds per step, inputs) of replaying the steps (X[k], U[k], R[k]) in C, each repetition
        from a cold start; timed with clock_gettime in C (no Python in the loop)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        steps = X.shape[0]
        U = np.ascontiguousarray(U, dtype=np.float64).reshape(steps, self.nu)
        R = np.ascontiguousarray([self._preview(r) for r in R])
        if X.shape != (steps, self.nx) or R.shape[0] != steps:
            raise DimensionError(f"X, U, R: expected {steps} steps of ({self.nx},), ({self.nu},), "
                                 f"({self.np}, {self.ny})")
        U_out = np.zeros((steps, self.nu))
        ns = self._lib.mpc_time_steps(steps, self._ptr(X), self._ptr(U), self._ptr(R), self._ptr(U_out), repeats)
        return 1e-9 * ns, U_out


def cli_codegen_mpc_epa(args) -> int:
    """``workbench codegen mpc --config F.toml --out DIR`` (``--solver epa``): the QP data (compiled and
    verified) and the MPC step joined with the C EPA."""
    mpc, solver_options = read_mpc_description(args.config)
    out = Path(args.out)
    print_mpc_result(mpc, generate_mpc_code(mpc, out))
    built = write_mpc_step(mpc, out, epa_options=solver_options["epa"])
    print(f"  mpc_step (QP data + C EPA for {mpc.n_variables} variables, {mpc.n_inequalities} inequality rows): "
          f"{built.library}; data compiled vs symbolic: max relative error {built.max_relative_error:.1e}")
    return 0
