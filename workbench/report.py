"""Reports of study runs: ``DIR/report.md`` with markdown tables, PNG figures and their data as CSV.

Everything is rendered from the run's results database (:mod:`workbench.store`) through the study's
``summarize(records, config)``, so ``workbench report DIR`` reproduces the report of a finished run
without re-running anything, and without calling the study's ``tasks`` (the machine that renders
needs the study's summary code, not its solvers); an unfinished run gives a partial report. Records
are passed in the order of the study's task list. Every file is written atomically (temporary file in
the same folder, then ``os.replace``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from workbench.store import Store

__all__ = ["render_report", "markdown_table", "write_atomic", "cli_report"]


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never a part."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o666 & ~_current_umask())  # mkstemp creates 0600; readers expect the user's umask
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        return f"{value:.4g}"
    return str(value).replace("|", "\\|")


def _columns(rows: list[dict]) -> list[str]:
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    return list(columns)


def markdown_table(rows: list[dict]) -> str:
    """A GitHub-markdown table of row dicts (columns in order of first appearance)."""
    if not rows:
        return "(no rows)\n"
    columns = _columns(rows)
    header = [str(c).replace("|", "\\|") for c in columns]  # a '|' in a header would split the column
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row.get(c)) for c in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _csv_bytes(rows: list[dict]) -> bytes:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=_columns(rows), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue().encode()


def _png_bytes(figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    return buffer.getvalue()


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _run_lines(store: Store, done: int, total: int) -> list[str]:
    runs = store.runs()
    first = runs[0]
    lines = [f"- study: `{first['study']}`; tasks stored: {done} of {total}"
             + ("" if done == total else " (**partial**: continue with `--resume`)"),
             f"- config: `{json.dumps(json.loads(first['config']), sort_keys=True)}`",
             "", "| run | started (UTC) | finished | outcome | executor | host | version | git revision |",
             "|---|---|---|---|---|---|---|---|"]
    for run in runs:
        lines.append(f"| {run['id']} | {run['started']} | {run['finished'] or '-'} | {run['outcome']} | "
                     f"{run['executor']} | {run['host']} | {run['package_version']} | {run['git_revision'] or '-'} |")
    return lines


def render_report(directory: Path) -> Path:
    """(Re-)render ``directory/report.md`` (and its figures and CSV files) from the stored records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.runner import config_from_dict, load_study

    directory = Path(directory)
    with Store.open(directory) as store:
        name, stored_config = store.study_and_config()
        study = load_study(name)
        config = config_from_dict(study, stored_config)
        records = [record for _, record in store.records()]
        header = _run_lines(store, len(records), store.total_tasks())
    summary = study.module.summarize(records, config)

    lines = [f"# {study.name}: report", "", (study.summary + "\n") if study.summary else "", *header, ""]
    for title, rows in summary.get("tables", {}).items():
        lines += [f"## {title}", "", markdown_table(rows)]
    for name, (figure, rows) in summary.get("figures", {}).items():
        stem = _safe_name(name)
        write_atomic(directory / f"{stem}.png", _png_bytes(figure))
        plt.close(figure)
        write_atomic(directory / f"{stem}.csv", _csv_bytes(rows))
        lines += [f"## {name}", "", f"![{name}]({stem}.png)", "", f"Data: [{stem}.csv]({stem}.csv)", ""]
    notes = summary.get("notes", [])
    if notes:
        lines += ["## Notes", ""] + [f"{note}\n" for note in notes]
    path = directory / "report.md"
    write_atomic(path, ("\n".join(lines).rstrip() + "\n").encode())
    return path


def cli_report(args) -> int:
    """``workbench report DIR``."""
    path = render_report(args.dir)
    print(f"report: {path}")
    return 0
