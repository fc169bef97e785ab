"""C code of a model's CasADi Functions: generate, compile, load back, verify; a C client program.

    from workbench.codegen import generate_model_code
    result = generate_model_code(model, out_dir)     # writes NAME.c, NAME.h, NAME.so, NAME_client.c
    result.library, result.header, result.functions  # paths, C function names
    result.max_relative_error                        # {name: error} of the compiled vs symbolic code

The generated functions (C symbols ``{model}_{kind}``, CasADi's calling convention, see the header):

    {model}_f                (x, u, p) -> xdot
    {model}_jacobian         (x, u, p) -> (A, B)
    {model}_input_matrix     (x, p) -> B_u           (input-affine models only)
    {model}_drift            (x, p) -> a             (input-affine models only)
    {model}_discretize_taylor, {model}_discretize_exact   (x, u, p, Ts) -> (A, B, z)  (8.68)-(8.74)

The library is built with the system C compiler (``$CC``, default gcc: ``-O2 -shared -fPIC``),
loaded with ``casadi.external`` and compared with the symbolic Functions at random points
(relative error <= 1e-12, else :class:`CodegenError`). For input-affine models a small C program
(``{model}_client.c``) that evaluates the generated B_u(x) at a state given on its command line
and prints it is written and compiled as well: a real client of the generated code.

CLI: ``workbench codegen MODEL --out DIR`` (models from the entry-point group ``workbench.models``);
``workbench codegen mpc --config F.toml --out DIR``: the QP-data Function of an MPC described in F
(:func:`workbench.mpc.mpc_from_description`), by :func:`generate_mpc_code`, joined with the C EPA
in one ``mpc_step`` (the generator ``mpc-epa`` of the group ``workbench.codegen_targets``;
``--solver none``: the QP data alone).
Per-call timings of the symbolic and the compiled Functions: ``python -m workbench.codegen MODEL``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.errors import UnknownNameError, WorkbenchError
from workbench.model import Model

__all__ = ["CodegenError", "CodegenResult", "generate_model_code", "model_functions", "compile_shared",
           "compile_function",
           "compile_client", "verify", "available_models", "load_model", "cli_codegen", "TAYLOR_ORDER",
           "generate_mpc_code", "read_mpc_description", "print_mpc_result", "SOLVER_TABLES"]

#: n_d of the generated Taylor discretisation (8.74), the thesis' choice.
TAYLOR_ORDER = 4
VERIFY_TOLERANCE = 1e-12


class CodegenError(WorkbenchError, RuntimeError):
    """Generating, compiling or verifying C code failed."""


@dataclass
class CodegenResult:
    """Files written and the verification outcome."""

    source: Path
    header: Path
    library: Path
    functions: list[str]
    max_relative_error: dict[str, float] = field(default_factory=dict)
    client_source: Path | None = None
    client: Path | None = None


def model_functions(model: Model, prefix: str | None = None) -> dict[str, ca.Function]:
    """The Functions that are generated, by C name (``PREFIX_kind``, the prefix defaults to the
    model's name), with dense outputs."""
    prefix = prefix or model.name
    funs = {"f": model.function("f"), "jacobian": model.function("jacobian")}
    if model.is_input_affine():
        funs["input_matrix"] = model.function("input_matrix")
        funs["drift"] = model.function("drift")
    funs["discretize_taylor"] = model.function("discretize", method="taylor", order=TAYLOR_ORDER)
    funs["discretize_exact"] = model.function("discretize", method="exact")
    out = {}
    for kind, fun in funs.items():
        name = f"{prefix}_{kind}"
        args = fun.sx_in() if fun.is_a("SXFunction") else fun.mx_in()
        out[name] = ca.Function(name, args, [ca.densify(o) for o in fun.call(args)], fun.name_in(), fun.name_out())
    return out


def _compiler() -> str:
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise CodegenError(f"C compiler {cc!r} not found (set CC to a C compiler)")
    return cc


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CodegenError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[:400]}")


def compile_shared(source: Path, library: Path) -> Path:
    """Compile generated C into a shared library with the system compiler."""
    _run([_compiler(), "-O2", "-shared", "-fPIC", "-o", str(library), str(source), "-lm"])
    return library


def compile_function(function: ca.Function, directory: Path | None = None, flags: tuple[str, ...] = ("-O2",)
                     ) -> ca.Function:
    """``function`` as generated C, compiled to a shared library and loaded back with casadi.external.

    The files go to ``directory`` (default: a fresh temporary directory that lives as long as the
    process); the returned Function evaluates the compiled code.
    """
    directory = Path(directory) if directory is not None else Path(tempfile.mkdtemp(prefix="workbench_cg_"))
    directory.mkdir(parents=True, exist_ok=True)
    name = function.name()
    gen = ca.CodeGenerator(f"{name}.c", {"casadi_real": "double"})
    gen.add(function)
    gen.generate(str(directory) + os.sep)
    library = directory / f"{name}.so"
    _run([_compiler(), *flags, "-shared", "-fPIC", "-o", str(library), str(directory / f"{name}.c"), "-lm"])
    return ca.external(name, str(library))


def verify(symbolic: dict[str, ca.Function], library: Path, model: Model, points: int = 20,
           seed: int = 0) -> dict[str, float]:
    """Largest relative error of the compiled Functions against the symbolic ones at random points.

    States and inputs are drawn from N(0, 0.5^2), parameters within +-10 % of the defaults and
    sample times from [1 ms, 20 ms]; the error of an output is max|c - s| / max(max|s|, 1e-300).
    """
    rng = np.random.default_rng(seed)
    errors: dict[str, float] = {}
    for name, fun in symbolic.items():
        compiled = ca.external(name, str(library))
        worst = 0.0
        for _ in range(points):
            args = []
            for label in fun.name_in():
                size = fun.nnz_in(label)
                if label == "p":
                    args.append(model.parameter_vector() * rng.uniform(0.9, 1.1, size))
                elif label == "Ts":
                    args.append(rng.uniform(1e-3, 2e-2))
                else:
                    args.append(rng.normal(0.0, 0.5, size))
            for s, c in zip(fun.call(args), compiled.call(args)):
                s, c = np.asarray(s, dtype=float), np.asarray(c, dtype=float)
                worst = max(worst, float(np.abs(c - s).max() / max(np.abs(s).max(), 1e-300)))
        errors[name] = worst
    return errors


_CLIENT = r"""/* A client of the generated code: the input matrix df/du(x) of model {model} (one row per state, one
   column per input) at the state given on the command line.
   Usage: {model}_client x_1 ... x_{nx}   (the parameters are the model's defaults) */
#include <stdio.h>
#include <stdlib.h>
#include "{header}"

int main(int argc, char **argv) {{
  const casadi_real p[{np_alloc}] = {{{defaults}}};
  casadi_real x[{nx}], Bu[{nx} * {nu}];
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  int i, j;
  if (argc != {nx} + 1) {{
    fprintf(stderr, "usage: %s x_1 ... x_{nx}\n", argv[0]);
    return 2;
  }}
  for (i = 0; i < {nx}; ++i) x[i] = strtod(argv[i + 1], NULL);
  {fun}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  {{
    const casadi_real *arg[{fun}_SZ_ARG > 0 ? {fun}_SZ_ARG : 1];
    casadi_real *res[{fun}_SZ_RES > 0 ? {fun}_SZ_RES : 1];
    casadi_int *iw = (casadi_int *)malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
    casadi_real *w = (casadi_real *)malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
    arg[0] = x;
    arg[1] = p;
    res[0] = Bu;
    if ({fun}(arg, res, iw, w, 0)) return 1;
    free(iw);
    free(w);
  }}
  /* CasADi stores matrices column by column; print row by row */
  for (i = 0; i < {nx}; ++i) {{
    for (j = 0; j < {nu}; ++j) printf("%s%.17g", j ? " " : "", Bu[i + j * {nx}]);
    printf("\n");
  }}
  return 0;
}}
"""


def compile_client(model: Model, out: Path, header: Path, source: Path, prefix: str | None = None
                   ) -> tuple[Path, Path]:
    """Write and compile the client program printing the input matrix df/du(x) (nx x nu); returns
    (client source, executable)."""
    prefix = prefix or model.name
    fun = f"{prefix}_input_matrix"
    defaults = ", ".join(repr(float(v)) for v in model.parameter_vector()) or "0"
    text = _CLIENT.format(model=prefix, header=header.name, nx=model.nx, nu=model.nu,
                          np_alloc=max(model.np, 1), defaults=defaults, fun=fun)
    client_source = out / f"{prefix}_client.c"
    client_source.write_text(text)
    client = out / f"{prefix}_client"
    _run([_compiler(), "-O2", "-o", str(client), str(client_source), str(source), "-I", str(out), "-lm"])
    return client_source, client


def generate_model_code(model: Model, out: Path, *, verify_points: int = 20, seed: int = 0,
                        prefix: str | None = None) -> CodegenResult:
    """Generate, compile, load and verify the C code of ``model`` in directory ``out``; files and C
    functions are named ``PREFIX.c``, ``PREFIX_f``, ... (default: the model's name)."""
    out = Path(out)
    prefix = prefix or model.name
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CodegenError(f"--out: cannot create directory {out}: {exc}") from exc
    symbolic = model_functions(model, prefix)
    gen = ca.CodeGenerator(f"{prefix}.c", {"with_header": True, "casadi_real": "double"})
    for fun in symbolic.values():
        gen.add(fun)
    gen.generate(str(out) + os.sep)
    source, header = out / f"{prefix}.c", out / f"{prefix}.h"
    library = compile_shared(source, out / f"{prefix}.so")
    errors = verify(symbolic, library, model, points=verify_points, seed=seed)
    bad = {k: v for k, v in errors.items() if not v <= VERIFY_TOLERANCE}
    if bad:
        raise CodegenError(f"compiled code differs from the symbolic Functions: {bad}")
    result = CodegenResult(source=source, header=header, library=library, functions=list(symbolic),
                           max_relative_error=errors)
    if model.is_input_affine():
        result.client_source, result.client = compile_client(model, out, header, source, prefix)
    return result


def available_models() -> dict[str, str]:
    """Model names -> entry-point values of the group ``workbench.models``."""
    return {ep.name: ep.value for ep in entry_points(group="workbench.models")}


def load_model(name: str) -> Model:
    """The Model registered as ``name`` in the entry-point group ``workbench.models``."""
    for ep in entry_points(group="workbench.models"):
        if ep.name == name:
            model = ep.load()()
            if not isinstance(model, Model):
                raise CodegenError(f"model entry point {name!r} returned {type(model).__name__}, not a Model")
            return model
    raise UnknownNameError(f"unknown model {name!r}; known: {', '.join(sorted(available_models())) or 'none'}")


def generate_mpc_code(mpc, out: Path, *, verify_points: int = 10, seed: int = 0) -> CodegenResult:
    """C code of an MPC's QP-data Function (x, u_prev, r, p) -> (W, c, A_iq, b_iq) (8.104) in ``out``:
    generated with a header, compiled, loaded back and compared with the symbolic Function at random
    points (states and inputs N(0, 0.5^2), references N(0, 0.3^2), default parameters)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CodegenError(f"--out: cannot create directory {out}: {exc}") from exc
    fun = mpc.function
    name = fun.name()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double"})
    gen.add(fun)
    gen.generate(str(out) + os.sep)
    source, header = out / f"{name}.c", out / f"{name}.h"
    library = compile_shared(source, out / f"{name}.so")
    compiled = ca.external(name, str(library))
    rng = np.random.default_rng(seed)
    worst = {label: 0.0 for label in fun.name_out()}
    for _ in range(verify_points):
        args = [rng.normal(0.0, 0.5, fun.nnz_in(0)), rng.normal(0.0, 0.5, fun.nnz_in(1)),
                rng.normal(0.0, 0.3, fun.size_in(2)), mpc.model.parameter_vector()]
        for label, a, b in zip(fun.name_out(), fun.call(args), compiled.call(args)):
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            worst[label] = max(worst[label], float(np.abs(b - a).max() / max(np.abs(a).max(), 1e-300)))
    bad = {k: v for k, v in worst.items() if not v <= VERIFY_TOLERANCE}
    if bad:
        raise CodegenError(f"compiled MPC code differs from the symbolic Function: {bad}")
    return CodegenResult(source=source, header=header, library=library, functions=[name],
                         max_relative_error=worst)


#: Tables of an MPC description that configure a solver of the joined step, not the MPC.
SOLVER_TABLES = ("epa",)


def read_mpc_description(path) -> tuple:
    """(CondensedMPC, solver options) of the TOML file ``path``: the MPC description
    (:func:`workbench.mpc.mpc_from_description`, optionally under ``[mpc]``) and the tables of
    :data:`SOLVER_TABLES` ({"epa": {option: value}}: the options of the joined step's QP solver)."""
    from workbench.mpc import mpc_from_description
    from workbench.runner import tomllib

    if path is None:
        raise CodegenError("codegen mpc: --config F.toml (the MPC description) is required")
    try:
        values = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CodegenError(f"--config {path}: not valid TOML: {exc}") from exc
    solver_options = {name: dict(values.pop(name, {})) for name in SOLVER_TABLES}
    values = values.get("mpc", values)
    if "model" not in values:
        raise CodegenError(f"--config {path}: the MPC description needs a 'model' key "
                           f"(one of {', '.join(sorted(available_models()))})")
    return mpc_from_description(values, load_model(values["model"])), solver_options


def print_mpc_result(mpc, result: CodegenResult) -> None:
    """The summary lines of ``workbench codegen mpc`` for the QP-data code."""
    print(f"{mpc!r}: {result.source} {result.header} {result.library}")
    for label, err in result.max_relative_error.items():
        print(f"  {label:<6s} compiled vs symbolic: max relative error {err:.1e}")


def _cli_codegen_mpc(args) -> int:
    """``workbench codegen mpc --config F.toml --out DIR [--solver epa|none]``: F describes the MPC (see
    :func:`read_mpc_description`). With a solver (default epa) the generator ``mpc-SOLVER`` of the
    entry-point group ``workbench.codegen_targets`` writes the QP data joined with that solver in one
    C step function; ``--solver none`` writes the QP data alone."""
    solver = getattr(args, "solver", None) or "none"
    if solver != "none":
        targets = {ep.name: ep for ep in entry_points(group="workbench.codegen_targets")}
        name = f"mpc-{solver}"
        if name not in targets:
            known = sorted(t[4:] for t in targets if t.startswith("mpc-"))
            raise UnknownNameError(f"--solver: no C step generator for {solver!r}; known: "
                                   f"{', '.join([*known, 'none'])}")
        return int(targets[name].load()(args) or 0)
    mpc, _ = read_mpc_description(args.config)
    print_mpc_result(mpc, generate_mpc_code(mpc, Path(args.out)))
    return 0


def cli_codegen(args) -> int:
    """``workbench codegen MODEL --out DIR``: generate, compile, verify; print a summary. ``mpc`` (with
    ``--config``) generates an MPC's QP data; a name of the entry-point group
    ``workbench.codegen_targets`` (e.g. ``allocator``) is handed to that generator."""
    if args.model == "mpc":
        return _cli_codegen_mpc(args)
    targets = {ep.name: ep for ep in entry_points(group="workbench.codegen_targets")}
    if args.model in targets:
        return int(targets[args.model].load()(args) or 0)
    model = load_model(args.model)
    result = generate_model_code(model, Path(args.out), prefix=args.model)  # files named as on the command line
    print(f"{args.model}: {result.source} {result.header} {result.library}")
    for name, err in result.max_relative_error.items():
        print(f"  {name:<32s} compiled vs symbolic: max relative error {err:.1e}")
    if result.client is not None:
        print(f"  client program: {result.client} (prints the input matrix df/du, {model.nx} x {model.nu}, "
              "at a state given on the command line)")
    return 0


def benchmark_calls(model: Model, kinds: tuple[str, ...] = ("f", "input_matrix"), calls: int = 20000,
                    repeats: int = 7) -> list[dict]:
    """Median per-call time (us) of model Functions: symbolic / compiled, NumPy call / FastFunction / raw."""
    from workbench.model import FastFunction

    result = generate_model_code(model, Path(tempfile.mkdtemp(prefix="workbench_bench_")), verify_points=2)
    rng = np.random.default_rng(0)
    values = {"x": rng.normal(0, 0.3, model.nx), "u": rng.uniform(0, 2, model.nu), "p": model.parameter_vector()}

    def median_us(fn) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times.append((time.perf_counter() - t0) / calls * 1e6)
        return float(np.median(times))

    rows = []
    for kind in kinds:
        symbolic = model.function(kind)
        compiled = ca.external(f"{model.name}_{kind}", str(result.library))
        args = [values[n] for n in symbolic.name_in()]
        for label, fun in (("symbolic", symbolic), ("compiled", compiled)):
            fast = FastFunction(fun)
            for buf, val in zip(fast.args, args):
                buf[:] = val
            rows.append({"function": kind, "code": label,
                         "casadi call, NumPy args [us]": median_us(lambda f=fun, a=args: f(*a)),
                         "FastFunction call [us]": median_us(lambda f=fast, a=args: f(*a)),
                         "buffer evaluate only [us]": median_us(fast.evaluate)})
    return rows


if __name__ == "__main__":
    for _row in benchmark_calls(load_model(sys.argv[1] if len(sys.argv) > 1 else "hover")):
        print("  ".join(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}" for k, v in _row.items()))
