"""Study execution: discovery, configuration, executors, resume (``workbench run``).

The study protocol
------------------
A study is a module (``studies/<name>.py``, registered in the entry-point group
``workbench.studies`` of pyproject.toml as ``name = "studies.module"``) with::

    NAME = "toy"                                   # the CLI name
    @dataclass
    class Config: ...                              # defaults = a small configuration that runs in seconds
    def tasks(config) -> Iterable[dict]: ...       # JSON-serialisable specs, each with a unique str "id"
    def run_task(spec) -> dict: ...                # JSON-serialisable record, deterministic except
                                                   # the values under record["timing"]
    def summarize(records, config) -> dict: ...    # {"tables": {title: [row, ...]},
                                                   #  "figures": {name: (Figure, [row, ...])},
                                                   #  "notes": [markdown, ...]}

``studies/toy.py`` is the runner's demo. ``run_task`` runs in another process (a pool worker or a
Dask worker) for the parallel executors, so a task may depend only on its spec.

Configuration
-------------
``Config()`` defaults, then a TOML file (``--config F``; top-level keys = config fields), then
``--set key=value`` (value parsed as a TOML value, a bare word as a string). Every value is checked
against the field's annotation (int, float, bool, str, list[...], tuple[...], dict[str, ...],
unions); an unknown key or a wrong type raises :class:`ConfigError` naming the key.

Executors
---------
``serial`` (in this process), ``pool`` (``--workers N`` spawned processes), ``dask``
(``--scheduler tcp://HOST:PORT`` joins a running cluster whose workers have this package installed;
``--scheduler local:N`` starts a LocalCluster of N single-threaded worker processes). All give the
same records: a task's result depends only on its spec. Dask workers run with one BLAS thread
(Dask's default), so a study must not depend on bit-level BLAS reduction order.

Results are committed by this process, one transaction per finished task (:mod:`workbench.store`);
Ctrl-C stops the workers, keeps every finished record and marks the run "interrupted";
``--resume`` continues it.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import multiprocessing
import os
import signal
import sys
import time
import traceback
import types
import typing
import uuid
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from workbench.errors import UnknownNameError, WorkbenchError
from workbench.store import DB_NAME, Store, canonical_json

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "Study",
    "ConfigError",
    "RunnerError",
    "RunResult",
    "discover_studies",
    "load_study",
    "build_config",
    "config_to_dict",
    "config_from_dict",
    "run_study",
    "cli_list",
    "cli_run",
    "cli_show",
    "validate_config",
    "resolve_config_file",
]

ENTRY_POINT_GROUP = "workbench.studies"
#: Seconds to wait for a Dask scheduler (``--scheduler tcp://...``) before calling it unreachable.
SCHEDULER_TIMEOUT = 10.0
_REQUIRED = ("NAME", "Config", "tasks", "run_task", "summarize")


class ConfigError(WorkbenchError, TypeError):
    """A configuration key is unknown or its value has the wrong type."""


class RunnerError(WorkbenchError, ValueError):
    """A run cannot start or continue (output folder, resume mismatch, scheduler, bad study)."""


# ---------------------------------------------------------------------------------------------
# Discovery
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Study:
    """A loaded study module and the name it is registered under."""

    name: str
    module_name: str
    module: types.ModuleType

    @property
    def summary(self) -> str:
        """The docstring's first sentence (its first paragraph joined, up to the first full stop)."""
        paragraph = " ".join((self.module.__doc__ or "").strip().split("\n\n")[0].split())
        sentence, stop, _ = paragraph.partition(". ")
        sentence = sentence + "." if stop else paragraph
        prefix = f"{self.name}: "
        return sentence[len(prefix):] if sentence.startswith(prefix) else sentence  # the list shows the name

    @property
    def config_directory(self) -> Path | None:
        """Where the study's shipped configs live: ``configs/`` beside its module."""
        source = getattr(self.module, "__file__", None)
        return Path(source).resolve().parent / "configs" if source else None

    def shipped_configs(self) -> list[Path]:
        """The study's packaged TOML files (``configs/NAME.toml`` and ``configs/NAME-*.toml``)."""
        folder = self.config_directory
        if folder is None:
            return []
        found = [folder / f"{self.name}.toml"] + sorted(folder.glob(f"{self.name}-*.toml"))
        return [path for path in found if path.is_file()]


def discover_studies() -> dict[str, str]:
    """Registered studies: CLI name -> module path (entry-point group ``workbench.studies``)."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_study(name: str) -> Study:
    """Import the study registered as ``name`` and check that it follows the protocol."""
    known = discover_studies()
    if name not in known:
        listing = ", ".join(sorted(known)) or "none registered"
        raise UnknownNameError(f"unknown study {name!r}; known: {listing}")
    module_name = known[name]
    module = importlib.import_module(module_name)
    missing = [attr for attr in _REQUIRED if not hasattr(module, attr)]
    if missing:
        raise RunnerError(f"study {name!r} ({module_name}) lacks {', '.join(missing)} (see workbench.runner)")
    if not dataclasses.is_dataclass(module.Config):
        raise RunnerError(f"study {name!r}: Config must be a dataclass")
    return Study(name, module_name, module)


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) if not typing.get_args(hint) else str(hint).replace("typing.", "")


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """``value`` converted to the annotation ``hint`` (lists to tuples, ints to floats), or ConfigError."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    expected = _type_name(hint)
    fail = ConfigError(f"config key {key!r}: expected {expected}, got {type(value).__name__} {value!r}")
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _coerce(value, option, key)
            except ConfigError:
                continue
        raise fail
    if hint is type(None):
        if value is None:
            return None
        raise fail
    if origin is typing.Literal:
        if value in args:
            return value
        raise ConfigError(f"config key {key!r}: expected one of {list(args)}, got {value!r}")
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise fail
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise fail
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise fail
    if hint is str:
        if isinstance(value, str):
            return value
        raise fail
    if origin in (list, tuple, typing.Sequence) or hint in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise fail
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise fail
            return tuple(_coerce(v, a, key) for v, a in zip(value, args))
        item = args[0] if args else Any
        items = [_coerce(v, item, key) for v in value]
        return tuple(items) if origin is tuple or hint is tuple else items
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise fail
        key_hint, value_hint = args if args else (Any, Any)
        return {_coerce(k, key_hint, key): _coerce(v, value_hint, key) for k, v in value.items()}
    if isinstance(hint, type):
        if isinstance(value, hint):
            return value
        raise fail
    raise ConfigError(f"config key {key!r}: unsupported annotation {hint!r} in the study's Config")


def _apply(study: Study, config: Any, values: dict[str, Any], source: str) -> Any:
    hints = typing.get_type_hints(study.module.Config)
    fields = {f.name for f in dataclasses.fields(study.module.Config)}
    changes = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f"unknown config key {key!r} ({source}) for study {study.name!r}; "
                              f"known: {', '.join(sorted(fields))}")
        changes[key] = _coerce(value, hints[key], key)
    return dataclasses.replace(config, **changes)


def _field(config_class: type, key: str) -> dataclasses.Field:
    return next(f for f in dataclasses.fields(config_class) if f.name == key)


def _check_field_metadata(config_class: type, key: str, value: Any) -> None:
    """Range and enumeration declared in the field's metadata (``min``, ``max``, ``choices``); for a
    list or dict value they apply to each item (a dict's values)."""
    meta = _field(config_class, key).metadata
    if not any(name in meta for name in ("min", "max", "choices")):
        return
    items = list(value.values()) if isinstance(value, dict) else list(value) if isinstance(value, (list, tuple)) \
        else [value]
    for item in items:
        if "choices" in meta and item not in meta["choices"]:
            raise ConfigError(f"config key {key!r}: {item!r} is not one of {list(meta['choices'])}")
        if "min" in meta and item < meta["min"]:
            raise ConfigError(f"config key {key!r}: {item!r} is below the minimum {meta['min']!r}")
        if "max" in meta and item > meta["max"]:
            raise ConfigError(f"config key {key!r}: {item!r} is above the maximum {meta['max']!r}")


def validate_config(study: Study, config: Any) -> Any:
    """Every field against its metadata, then the study's own ``validate(config)`` (if it has one),
    so a bad value is refused before any task runs. A ``ValueError``/``TypeError`` from ``validate``
    becomes a :class:`ConfigError`."""
    for item in dataclasses.fields(config):
        _check_field_metadata(type(config), item.name, getattr(config, item.name))
    check = getattr(study.module, "validate", None)
    if check is not None:
        try:
            check(config)
        except ConfigError:
            raise
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"study {study.name!r}: {exc}") from None
    return config


def resolve_config_file(study: Study, name: str | Path) -> Path:
    """``--config`` as given: an existing file, or the name of a shipped config (``thesis`` finds
    ``configs/qp-solvers-thesis.toml`` for qp-solvers; the full file name works too)."""
    path = Path(name)
    if path.is_file() or len(path.parts) > 1:
        return path  # a path: read as given (a missing file is reported when it is read)
    for candidate in study.shipped_configs():
        if str(name) in (candidate.name, candidate.stem, _config_label(study, candidate)):
            return candidate
    shipped = ", ".join(_config_label(study, p) for p in study.shipped_configs()) or "none"
    raise ConfigError(f"--config {name}: no such file, and not a shipped config of {study.name!r} "
                      f"(shipped: {shipped})")


def _config_label(study: Study, path: Path) -> str:
    """The short name ``--config`` accepts for a shipped file."""
    stem = path.stem
    return stem[len(study.name) + 1:] if stem.startswith(study.name + "-") else stem


def _parse_override(item: str) -> tuple[str, Any]:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()  # a bare word: a string (the type check decides whether that fits)
    return key, value


def build_config(study: Study, config_file: Path | None = None, overrides: Iterable[str] = ()) -> Any:
    """The study's Config: defaults, then the TOML file, then ``--set KEY=VALUE`` items."""
    config = study.module.Config()
    if config_file is not None:
        config_file = resolve_config_file(study, config_file)
        try:
            values = tomllib.loads(Path(config_file).read_text())
        except OSError as exc:
            raise ConfigError(f"--config {config_file}: cannot read ({exc.strerror or exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {config_file}: not valid TOML ({exc})") from None
        config = _apply(study, config, values, f"in {config_file}")
    for item in overrides:
        key, value = _parse_override(item)
        config = _apply(study, config, {key: value}, "--set")
    return validate_config(study, config)


def config_to_dict(config: Any) -> dict:
    """The config as plain JSON data (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def config_from_dict(study: Study, values: dict) -> Any:
    """The inverse of :func:`config_to_dict` (type-checked like a TOML file)."""
    return _apply(study, study.module.Config(), values, "in the stored run")


# ---------------------------------------------------------------------------------------------
# Tasks and executors
# ---------------------------------------------------------------------------------------------

def execute_task(module_name: str, spec: dict) -> tuple[str, dict | None, str | None]:
    """Run one task (in any process): (id, record, None) or (id, None, one-line error)."""
    try:
        record = importlib.import_module(module_name).run_task(spec)  # sys.modules caches the import
        json.dumps(record, allow_nan=True)  # fail here, in the worker, with the task named
        return spec["id"], record, None
    except Exception as exc:  # a failing task is reported, not fatal to the run
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return spec["id"], None, f"{type(exc).__name__}: {exc} ({Path(where.filename).name}:{where.lineno})"


def study_tasks(study: Study, config: Any) -> list[dict]:
    """The study's task specs, checked: dicts with unique string ids."""
    specs = list(study.module.tasks(config))
    seen: set[str] = set()
    for spec in specs:
        if not isinstance(spec, dict) or not isinstance(spec.get("id"), str):
            raise RunnerError(f"study {study.name!r}: every task spec must be a dict with a string 'id'")
        if spec["id"] in seen:
            raise RunnerError(f"study {study.name!r}: task id {spec['id']!r} occurs twice")
        seen.add(spec["id"])
    return specs


def _serial(module_name: str, specs: list[dict]) -> Iterator[tuple]:
    for spec in specs:
        yield execute_task(module_name, spec)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's business


def _pool(module_name: str, specs: list[dict], workers: int) -> Iterator[tuple]:
    """A process pool ("spawn": fresh interpreters, as on a cluster). A worker that dies (a solver's
    segfault, the OOM killer) breaks the pool: the run stops with a RunnerError instead of hanging."""
    executor = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_ignore_sigint)
    try:
        futures = {executor.submit(execute_task, module_name, spec): spec["id"] for spec in specs}
        for future in as_completed(futures):
            try:
                yield future.result()
            except BrokenProcessPool:
                raise RunnerError(f"a worker process died while running task {futures[future]!r} or another; "
                                  "the finished tasks are stored, continue with --resume") from None
    finally:
        executor.shutdown(wait=False, cancel_futures=True)
        _terminate_workers(executor)


def _terminate_workers(executor: ProcessPoolExecutor) -> None:
    """Stop the tasks still running (Ctrl-C): Python >= 3.14 has the method, before that the
    processes are reached through the executor's attribute."""
    if hasattr(executor, "terminate_workers"):
        executor.terminate_workers()
        return
    for process in list((getattr(executor, "_processes", None) or {}).values()):
        process.terminate()


def _dask_client(scheduler: str):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise RunnerError("--scheduler needs dask[distributed] (pip install 'ca-workbench[cluster]')") from None
    if scheduler.startswith("local:"):
        count = scheduler.partition(":")[2]
        if not count.isdigit() or int(count) < 1:
            raise RunnerError(f"--scheduler {scheduler!r}: expected local:N with N >= 1 workers")
        cluster = LocalCluster(n_workers=int(count), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=40)
        return Client(cluster), cluster
    if not scheduler.startswith(("tcp://", "tls://", "ucx://", "inproc://")):
        raise RunnerError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT or local:N")
    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT), None
    except (OSError, TimeoutError) as exc:
        raise RunnerError(f"--scheduler {scheduler}: unreachable ({str(exc).splitlines()[0]})") from None


def _dask(module_name: str, specs: list[dict], client) -> Iterator[tuple]:
    from distributed import as_completed as dask_as_completed

    token = uuid.uuid4().hex[:8]
    futures = client.map(execute_task, [module_name] * len(specs), specs,
                         key=[f"{spec['id']}-{token}" for spec in specs], pure=False)
    task_of = {future.key: spec["id"] for future, spec in zip(futures, specs)}
    try:
        # results come back in the background; a lost worker (KilledWorker) fails only its tasks
        for future, result in dask_as_completed(futures, with_results=True, raise_errors=False):
            if isinstance(result, BaseException):
                yield task_of[future.key], None, f"{type(result).__name__}: {result}"
            else:
                yield result
    finally:
        client.cancel(futures)


def _close_dask(dask: tuple | None) -> None:
    if dask is None:
        return
    client, cluster = dask
    client.close()
    if cluster is not None:
        cluster.close()


def executor_label(workers: int | None, scheduler: str | None) -> str:
    if scheduler:
        return f"dask {scheduler}"
    count = workers if workers is not None else (os.cpu_count() or 1)
    return "serial" if count <= 1 else f"pool {count}"


def _execute(module_name: str, specs: list[dict], workers: int | None, dask: tuple | None) -> Iterator[tuple]:
    if dask is not None:
        return _dask(module_name, specs, dask[0])
    count = workers if workers is not None else (os.cpu_count() or 1)
    if count <= 1 or len(specs) <= 1:
        return _serial(module_name, specs)
    return _pool(module_name, specs, min(count, len(specs)))


# ---------------------------------------------------------------------------------------------
# A run
# ---------------------------------------------------------------------------------------------


@dataclass
class RunResult:
    """What a run did: its directory, task counts and failures (id, message)."""

    directory: Path
    total: int
    skipped: int
    finished: int
    failures: list[tuple[str, str]]
    seconds: float


def default_out(study_name: str) -> Path:
    return Path("runs") / f"{study_name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _prepare_directory(directory: Path) -> None:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RunnerError(f"--out {directory}: cannot write there ({exc.strerror or exc})") from None


def _config_difference(stored: dict, current: dict) -> str:
    keys = sorted(set(stored) | set(current))
    diffs = [f"{k}: {json.dumps(stored.get(k))} -> {json.dumps(current.get(k))}" for k in keys
             if canonical_json(stored.get(k)) != canonical_json(current.get(k))]
    return "; ".join(diffs)


def _open_for_resume(directory: Path, study: Study, config: Any | None) -> tuple[Store, Any]:
    store = Store.open(directory)
    stored_name, stored_config = store.study_and_config()
    if stored_name != study.name:
        store.close()
        raise RunnerError(f"--resume: {directory} holds a run of {stored_name!r}, not {study.name!r}")
    if config is None:
        return store, config_from_dict(study, stored_config)
    difference = _config_difference(stored_config, config_to_dict(config))
    if difference:
        store.close()
        raise RunnerError(f"--resume refused: the config differs from the run in {directory} ({difference}); "
                          "resume with the same config, or start a new run with another --out")
    return store, config


def _open_store(study: Study, config: Any | None, directory: Path, resume: bool) -> tuple[Store, Any, list[dict]]:
    """The run's store, config and task list; a new run's tasks are made before its folder is touched
    (a study that refuses its config leaves nothing behind)."""
    if resume:
        if not (directory / DB_NAME).exists():
            raise RunnerError(f"--resume: {directory} holds no run to resume (no {DB_NAME})")
        store, config = _open_for_resume(directory, study, config)
        try:
            return store, config, study_tasks(study, config)
        except BaseException:
            store.close()
            raise
    config = study.module.Config() if config is None else config
    if (directory / DB_NAME).exists():
        raise RunnerError(f"--out {directory}: holds a run already; pass --resume to continue it, "
                          "or choose another --out")
    specs = study_tasks(study, config)
    _prepare_directory(directory)
    return Store.create(directory), config, specs


def _run_tasks(study: Study, store: Store, todo: list[tuple[int, dict]], workers: int | None, dask: tuple | None,
               progress: bool | None) -> tuple[int, list[tuple[str, str]]]:
    """Execute ``todo`` ((position, spec) pairs), committing each record as it arrives; the run's
    outcome goes to the store."""
    from tqdm import tqdm

    spec_of = {spec["id"]: (position, spec) for position, spec in todo}
    failures: list[tuple[str, str]] = []
    finished = 0
    outcome = "failed"  # unless the loop ends or Ctrl-C says otherwise
    results = _execute(study.module_name, [spec for _, spec in todo], workers, dask)
    disable = None if progress is None else not progress  # None: a bar only on a terminal
    try:
        with tqdm(total=len(todo), desc=study.name, unit="task", disable=disable, file=sys.stderr,
                  dynamic_ncols=True, smoothing=0.05) as bar:
            for task_id, record, error in results:
                if error is None:
                    store.add_record(task_id, *spec_of[task_id], record)
                    finished += 1
                else:
                    failures.append((task_id, error))
                    bar.write(f"workbench: task {task_id} failed: {error}", file=sys.stderr)
                bar.update(1)
        outcome = "failed" if failures else "finished"
    except KeyboardInterrupt:
        outcome = "interrupted"
        raise
    finally:
        results.close()  # stops the pool's or the cluster's remaining work
        store.end_run(outcome)
    return finished, failures


def run_study(
    study: Study | str,
    config: Any | None = None,
    out: Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool | None = None,
    report: bool = True,
) -> RunResult:
    """Run (or, with ``resume``, continue) a study into the run directory ``out``.

    ``config=None`` means the defaults, or on resume the stored config. ``workers`` (default: the
    number of cores; 1 = serial) selects the local pool, ``scheduler`` Dask. ``progress=None`` shows
    the bar only on a terminal. The report is rendered when the loop ends (not on Ctrl-C).
    Pool workers are spawned, so a script that calls this with ``workers > 1`` needs the usual
    ``if __name__ == "__main__":`` guard.
    """
    study = load_study(study) if isinstance(study, str) else study
    if workers is not None and workers < 1:
        raise RunnerError(f"--workers: expected a positive number, got {workers}")
    directory = Path(out) if out is not None else default_out(study.name)
    dask = _dask_client(scheduler) if scheduler else None  # unreachable: fail before touching the folder
    started = time.perf_counter()
    try:
        store, config, specs = _open_store(study, config, directory, resume)
        with store:
            done = store.finished_ids()
            todo = [(position, s) for position, s in enumerate(specs) if s["id"] not in done]
            store.begin_run(study.name, config_to_dict(config), executor_label(workers, scheduler), len(specs))
            try:
                finished, failures = _run_tasks(study, store, todo, workers, dask, progress)
            except KeyboardInterrupt:
                print(f"workbench: {store.count()} of {len(specs)} tasks are stored in {directory}; continue with: "
                      f"workbench run {study.name} --out {directory} --resume", file=sys.stderr)
                raise
    finally:
        _close_dask(dask)
    if report:
        from workbench.report import render_report

        render_report(directory)
    return RunResult(directory, len(specs), len(done), finished, failures, time.perf_counter() - started)


def print_serial_run(module: types.ModuleType, config: Any = None) -> None:
    """Run a study module's tasks serially in this process (default config unless given) and print
    its tables and notes as markdown: the quick check behind ``python -m studies.NAME``."""
    from workbench.report import markdown_table

    config = module.Config() if config is None else config
    summary = module.summarize([module.run_task(spec) for spec in module.tasks(config)], config)
    for title, rows in summary.get("tables", {}).items():
        print(f"## {title}\n\n{markdown_table(rows)}\n")
    for note in summary.get("notes", []):
        print(note)


# ---------------------------------------------------------------------------------------------
# CLI entry points (see workbench.cli)
# ---------------------------------------------------------------------------------------------


def cli_list(args) -> int:
    """``workbench list``: registered studies and the first line of their docstrings."""
    studies = discover_studies()
    if not studies:
        print("no studies registered (entry-point group workbench.studies)")
        return 0
    width = max(len(name) for name in studies)
    for name in sorted(studies):
        try:
            summary = load_study(name).summary
        except Exception as exc:  # a broken study must not hide the others
            summary = f"(cannot load: {type(exc).__name__}: {exc})"
        print(f"{name.ljust(width)}  {summary}")
    return 0


def _default_text(item: dataclasses.Field) -> str:
    if item.default is not dataclasses.MISSING:
        return json.dumps(item.default)
    if item.default_factory is not dataclasses.MISSING:
        return json.dumps(item.default_factory(), default=list)
    return "(required)"


def _limits_text(meta: Any) -> str:
    parts = []
    if "choices" in meta:
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    if "min" in meta:
        parts.append(f">= {meta['min']}")
    if "max" in meta:
        parts.append(f"<= {meta['max']}")
    return "; ".join(parts)


def cli_show(args) -> int:
    """``workbench show STUDY``: what the study does, its config keys and its shipped configs."""
    study = load_study(args.study)
    hints = typing.get_type_hints(study.module.Config)
    print(f"{study.name}: {study.summary}\n")
    rows = []
    for item in dataclasses.fields(study.module.Config):
        limits = _limits_text(item.metadata)
        meaning = item.metadata.get("help", "")
        rows.append((item.name, _type_name(hints[item.name]), _default_text(item),
                     f"{meaning} ({limits})" if limits and meaning else meaning or limits))
    widths = [max(len(row[i]) for row in rows + [("key", "type", "default", "")]) for i in range(3)]
    print("  ".join(title.ljust(w) for title, w in zip(("key", "type", "default"), widths)) + "  meaning")
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)) + "  " + row[3])
    shipped = study.shipped_configs()
    print("\nshipped configs (--config NAME):" if shipped else "\nno shipped configs")
    for path in shipped:
        print(f"  {_config_label(study, path).ljust(12)} {path}")
    scalar = next((row for row in rows if row[1] in ("int", "float", "bool")), None)
    if scalar:
        print(f"\nchange a value with --set KEY=VALUE (TOML syntax), e.g. workbench run {study.name} "
              f"--set {scalar[0]}={scalar[2]}")
    return 0


def cli_run(args) -> int:
    """``workbench run STUDY ...``; exit status 0, or 1 if some tasks failed."""
    study = load_study(args.study)
    explicit = args.config is not None or bool(args.overrides)
    config = build_config(study, args.config, args.overrides) if explicit or not args.resume else None
    if args.resume and args.out is None:
        raise RunnerError("--resume needs --out DIR (the run directory to continue)")
    result = run_study(study, config, args.out, workers=args.workers, scheduler=args.scheduler,
                       resume=args.resume, progress=None)
    print(f"{study.name}: {result.finished} tasks run, {result.skipped} already stored, "
          f"{len(result.failures)} failed, {result.seconds:.1f} s -> {result.directory / 'report.md'}")
    if result.failures:
        print(f"workbench: {len(result.failures)} task(s) failed; fix and continue with --resume", file=sys.stderr)
        return 1
    return 0
