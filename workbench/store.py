"""Results of a study run: one SQLite file per run directory (``DIR/results.sqlite``).

Tables
------
``meta``     key/value: ``format = workbench-results``, ``schema = 1`` (identifies our files).
``runs``     one row per invocation (the first run and every ``--resume``): study, config JSON,
             package version, git revision (when the package is in a git checkout), start and finish
             times (UTC ISO 8601), host, executor, the number of tasks of the study's task list,
             outcome ("running", "finished", "interrupted", "failed").
``records``  one row per finished task: task id (unique), its position in the study's task list
             (records are read back in that order, whatever order they finished in), the task spec
             and the record as JSON, the finish time and the run row that produced it.

One writer (the runner's main process) commits each record in its own transaction as its task
finishes, in WAL mode, so a run killed at any instant keeps every record committed before the kill
and never a partial one. A file that is not SQLite, or SQLite that is not ours, raises
:class:`StoreError` with a message naming the file.
"""

from __future__ import annotations

import json
import socket
import sqlite3
import subprocess
import time
from pathlib import Path
from typing import Any

from workbench import __version__
from workbench.errors import WorkbenchError

__all__ = ["Store", "StoreError", "DB_NAME", "canonical_json"]

DB_NAME = "results.sqlite"
FORMAT = "workbench-results"
SCHEMA = "1"

_SCHEMA_SQL = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    study TEXT NOT NULL,
    config TEXT NOT NULL,
    package_version TEXT NOT NULL,
    git_revision TEXT,
    started TEXT NOT NULL,
    finished TEXT,
    host TEXT NOT NULL,
    executor TEXT NOT NULL,
    tasks INTEGER NOT NULL,
    outcome TEXT NOT NULL
);
CREATE TABLE records (
    task_id TEXT PRIMARY KEY,
    position INTEGER NOT NULL,
    spec TEXT NOT NULL,
    record TEXT NOT NULL,
    finished TEXT NOT NULL,
    run_id INTEGER NOT NULL REFERENCES runs(id)
);
"""


class StoreError(WorkbenchError, ValueError):
    """The results database is missing, corrupt, foreign, or does not match the run asked for."""


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace: equal values give equal strings (config comparison)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def git_revision() -> str | None:
    """The commit of the checkout the package is imported from (with ``+dirty``), or None."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{rev}+dirty" if dirty else rev or None


class Store:
    """An open results database. Use :meth:`create` for a new run, :meth:`open` for an existing one."""

    def __init__(self, connection: sqlite3.Connection, path: Path) -> None:
        self._db = connection
        self.path = path
        self.run_id: int | None = None

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def create(cls, directory: Path) -> Store:
        """A new, empty database in ``directory`` (which must not already hold one)."""
        path = Path(directory) / DB_NAME
        if path.exists():
            raise StoreError(f"{path}: already exists (resume the run or choose another --out)")
        db = cls._connect(path)
        with db:
            db.executescript(_SCHEMA_SQL)
            db.executemany("INSERT INTO meta VALUES (?, ?)", [("format", FORMAT), ("schema", SCHEMA)])
        return cls(db, path)

    @classmethod
    def open(cls, directory: Path) -> Store:
        """The existing database of ``directory``; a clear :class:`StoreError` if it is missing,
        corrupt or not a workbench results database."""
        path = Path(directory) / DB_NAME
        if not path.is_file():
            raise StoreError(f"{path}: no results database here (is {directory} a run directory?)")
        db = cls._connect(path)
        try:
            meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as exc:
            db.close()
            reason = "not a workbench results database" if "no such table" in str(exc) else f"unreadable ({exc})"
            raise StoreError(f"{path}: {reason}") from None
        if meta.get("format") != FORMAT:
            db.close()
            raise StoreError(f"{path}: not a workbench results database")
        if meta.get("schema") != SCHEMA:
            db.close()
            raise StoreError(f"{path}: results schema {meta.get('schema')!r}, this workbench reads {SCHEMA!r}")
        return cls(db, path)

    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        try:
            db = sqlite3.connect(path, timeout=30.0)
            db.execute("PRAGMA journal_mode=WAL")
            db.execute("PRAGMA synchronous=NORMAL")
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{path}: not a readable SQLite database ({exc})") from None
        return db

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- runs ----------------------------------------------------------------------------------
    def begin_run(self, study: str, config: dict, executor: str, tasks: int) -> int:
        """Insert a ``runs`` row for this invocation (``tasks``: the length of its task list)."""
        with self._db:
            cur = self._db.execute(
                "INSERT INTO runs (study, config, package_version, git_revision, started, host, executor, tasks,"
                " outcome) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'running')",
                (study, canonical_json(config), __version__, git_revision(), _now(), socket.gethostname(), executor,
                 tasks),
            )
        self.run_id = int(cur.lastrowid)
        return self.run_id

    def end_run(self, outcome: str) -> None:
        if self.run_id is None:
            return
        with self._db:
            self._db.execute("UPDATE runs SET finished = ?, outcome = ? WHERE id = ?", (_now(), outcome, self.run_id))

    def runs(self) -> list[dict]:
        cur = self._db.execute("SELECT * FROM runs ORDER BY id")
        names = [c[0] for c in cur.description]
        return [dict(zip(names, row)) for row in cur.fetchall()]

    def total_tasks(self) -> int:
        """The length of the task list of the latest run row (0 if there is none)."""
        row = self._db.execute("SELECT tasks FROM runs ORDER BY id DESC LIMIT 1").fetchone()
        return int(row[0]) if row else 0

    def study_and_config(self) -> tuple[str, dict]:
        """The study name and config of the run (from its first ``runs`` row)."""
        row = self._db.execute("SELECT study, config FROM runs ORDER BY id LIMIT 1").fetchone()
        if row is None:
            raise StoreError(f"{self.path}: holds no run")
        return row[0], json.loads(row[1])

    # -- records -------------------------------------------------------------------------------
    def add_record(self, task_id: str, position: int, spec: dict, record: dict) -> None:
        """Commit one finished task (its own transaction)."""
        with self._db:
            self._db.execute("INSERT INTO records VALUES (?, ?, ?, ?, ?, ?)",
                             (task_id, position, canonical_json(spec), json.dumps(record, allow_nan=True), _now(),
                              self.run_id))

    def finished_ids(self) -> set[str]:
        return {row[0] for row in self._db.execute("SELECT task_id FROM records")}

    def records(self) -> list[tuple[str, dict]]:
        """(task id, record) pairs in task-list order."""
        rows = self._db.execute("SELECT task_id, record FROM records ORDER BY position, task_id")
        return [(task_id, json.loads(record)) for task_id, record in rows]

    def count(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM records").fetchone()[0])
