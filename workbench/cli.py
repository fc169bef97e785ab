"""The ``workbench`` command line.

    workbench solvers                      QP backends: name, version, available (or why not)
    workbench list                         studies
    workbench show STUDY                   a study's config keys, defaults and shipped configs
    workbench run STUDY [--config F.toml] [--set key=value ...] [--out DIR] [--workers N]
                        [--scheduler ADDRESS|local:N] [--resume]
    workbench report DIR                   re-render DIR/report.md from DIR's results database
    workbench codegen MODEL --out DIR      C code of a model's functions, compiled and verified
    workbench codegen mpc --config F --out DIR   C code of an MPC's QP data (8.104) and mpc_step (QP data + C EPA)
    workbench codegen allocator --method M --m M --k K --out DIR   portable C99 allocator

Errors the user can fix (unknown names, bad values, unreachable scheduler, unwritable folder) are
the package's own exception classes (:class:`workbench.errors.WorkbenchError`): they end with a
one-line message on stderr and exit status 2, never a traceback. Any other exception is a bug and
surfaces as one (traceback, exit status 1).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from workbench import __version__
from workbench.errors import WorkbenchError

EXIT_USAGE = 2


def _cmd_solvers(args: argparse.Namespace) -> int:
    from workbench.qp import solver_info

    rows = solver_info()
    width = max([len(r["name"]) for r in rows] + [6])
    vwidth = max([len(r["version"]) for r in rows] + [7])
    print(f"{'solver'.ljust(width)}  {'version'.ljust(vwidth)}  available  capabilities")
    for r in rows:
        if r["available"] == "yes":
            print(f"{r['name'].ljust(width)}  {r['version'].ljust(vwidth)}  {'yes'.ljust(9)}  {r['capabilities']}")
        else:
            print(f"{r['name'].ljust(width)}  {r['version'].ljust(vwidth)}  no: {r['reason']}")
    for r in rows:
        if r.get("variants"):
            print(f"\n{r['name']} variants: {r['variants']}")
    return 0


def _delegate(module: str, function: str):
    """Subcommands live beside what they drive; import them only when used (fast --help)."""

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), function)(args)

    return run


class _Parser(argparse.ArgumentParser):
    """argparse with the workbench's one-line errors (argparse prints the usage too)."""

    def error(self, message: str):
        print(f"workbench: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="workbench",
        description="Optimisation-modelling workbench for over-actuated systems (control allocation, "
        "QP solvers, MPC, identification) on CasADi.",
    )
    parser.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("solvers", help="list the QP solvers: name, version, available or why not")
    p.set_defaults(func=_cmd_solvers)

    p = sub.add_parser("list", help="list the studies")
    p.set_defaults(func=_delegate("workbench.runner", "cli_list"))

    p = sub.add_parser("show", help="a study's config keys (type, default, meaning) and shipped configs")
    p.add_argument("study", help="study name (see `workbench list`)")
    p.set_defaults(func=_delegate("workbench.runner", "cli_show"))

    p = sub.add_parser("run", help="run a study")
    p.add_argument("study", help="study name (see `workbench list`)")
    p.add_argument("--config", help="TOML file overriding the study's defaults, or a shipped config's name "
                   "(see `workbench show STUDY`)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value (repeatable); VALUE is parsed as TOML")
    p.add_argument("--out", type=Path, help="run directory (default runs/STUDY-TIMESTAMP)")
    p.add_argument("--workers", type=int, help="local worker processes (default: number of cores)")
    p.add_argument("--scheduler", help="Dask scheduler address tcp://HOST:PORT, or local:N for a LocalCluster")
    p.add_argument("--resume", action="store_true", help="continue the run in --out, skipping finished tasks")
    p.set_defaults(func=_delegate("workbench.runner", "cli_run"))

    p = sub.add_parser("report", help="re-render a run's report from its results database")
    p.add_argument("dir", type=Path, help="run directory")
    p.set_defaults(func=_delegate("workbench.report", "cli_report"))

    p = sub.add_parser("codegen", help="generate, compile and verify C code of a model")
    p.add_argument("model", help="model name (hover, hev, clutch, ...), mpc (with --config) or allocator")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--config", type=Path, help="for `codegen mpc`: TOML description of the MPC")
    p.add_argument("--solver", default="epa",
                   help="for `codegen mpc`: QP solver joined with the QP data in one C step (default epa; "
                        "none: the QP data alone)")
    # options of `codegen allocator` (a generator of the entry-point group workbench.codegen_targets)
    p.add_argument("--method", help="allocator: epa, wpinv, rpinv, erpinv or wls")
    p.add_argument("--m", type=int, help="allocator: number of actuators (variables)")
    p.add_argument("--k", type=int, help="allocator: number of virtual controls (equalities)")
    p.add_argument("--p", type=int, default=0, help="allocator epa: room for general inequality rows (default 0)")
    p.add_argument("--no-build", action="store_true", help="allocator: write the sources only")
    p.set_defaults(func=_delegate("workbench.codegen", "cli_codegen"))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("workbench: interrupted", file=sys.stderr)
        return 130
    except WorkbenchError as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"workbench: error: {message}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
