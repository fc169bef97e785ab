"""Toy study, the runner's demo: a Monte-Carlo estimate of pi from independent seeded tasks.

Each task draws ``samples`` points uniformly in the unit square and counts those inside the quarter
circle; the summary combines the counts into pi ~ 4 hits / draws. It exercises every part of the
runner (TOML config, ``--set``, parallel executors, resume, report with a table and a figure) in
seconds: ``workbench run toy --set tasks=200``. With ``samples = 0`` the tasks do nothing, which
measures the runner's own overhead per task; ``sleep`` makes tasks slow (to try Ctrl-C and
``--resume``); ``fail`` lists task indices that raise (to see failure handling); ``crash`` lists
task indices whose process dies at once (``os._exit``: a crashing solver; with ``--workers 1`` that
ends the run itself).
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import InvalidValueError

NAME = "toy"


@dataclass
class Config:
    tasks: int = field(default=20, metadata={"help": "number of independent tasks", "min": 0})
    samples: int = field(default=10_000, metadata={"help": "random points per task", "min": 0})
    seed: int = field(default=0, metadata={"help": "seed of every task's generator"})
    sleep: float = field(default=0.0, metadata={"help": "seconds each task sleeps (to try Ctrl-C)", "min": 0.0})
    fail: list[int] = field(default_factory=list, metadata={"help": "task indices that raise on purpose", "min": 0})
    crash: list[int] = field(default_factory=list, metadata={"help": "task indices whose process dies", "min": 0})


def validate(config: Config) -> None:
    """Refuse task indices that do not exist (they would silently do nothing)."""
    for key in ("fail", "crash"):
        missing = [index for index in getattr(config, key) if index >= config.tasks]
        if missing:
            raise InvalidValueError(f"config key {key!r}: task indices {missing} do not exist (tasks = {config.tasks})")


def tasks(config: Config):
    for index in range(config.tasks):
        yield {"id": f"toy-{index:05d}", "index": index, "seed": config.seed, "samples": config.samples,
               "sleep": config.sleep, "fail": index in config.fail, "crash": index in config.crash}


def run_task(spec: dict) -> dict:
    start = time.perf_counter()
    if spec["crash"]:
        os._exit(70)
    if spec["fail"]:
        raise RuntimeError(f"task {spec['index']} fails on purpose (config 'fail')")
    if spec["sleep"]:
        time.sleep(spec["sleep"])
    rng = np.random.default_rng((spec["seed"], spec["index"]))
    points = rng.random((spec["samples"], 2))
    hits = int((np.einsum("ij,ij->i", points, points) <= 1.0).sum())
    return {"index": spec["index"], "samples": spec["samples"], "hits": hits,
            "timing": {"seconds": time.perf_counter() - start}}


def summarize(records: list[dict], config: Config) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = sorted(records, key=lambda r: r["index"])
    draws = np.cumsum([r["samples"] for r in records])
    hits = np.cumsum([r["hits"] for r in records])
    estimate = 4.0 * hits / np.maximum(draws, 1)
    rows = [{"tasks": i + 1, "draws": int(d), "estimate": float(e), "error": float(e - np.pi)}
            for i, (d, e) in enumerate(zip(draws, estimate))]
    figure, axes = plt.subplots(figsize=(5, 3))
    axes.semilogx(draws, estimate, marker=".")
    axes.axhline(np.pi, color="k", lw=0.8)
    axes.set_xlabel("draws")
    axes.set_ylabel("estimate of pi")
    final = rows[-1] if rows else {"tasks": 0, "draws": 0, "estimate": float("nan"), "error": float("nan")}
    return {"tables": {"Estimate of pi": [final]}, "figures": {"convergence": (figure, rows)},
            "notes": [f"{len(records)} tasks of {config.samples} draws each (seed {config.seed})."]}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
