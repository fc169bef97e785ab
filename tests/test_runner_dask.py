"""The Dask executor: a LocalCluster joined by address (one per module) and ``--scheduler local:2``."""

import pytest

pytest.importorskip("distributed")

from test_runner_qp_solvers import REAL, TINY, registered_everywhere, without_timing  # noqa: E402

from workbench.cli import main  # noqa: E402
from workbench.runner import build_config, load_study, run_study  # noqa: E402
from workbench.store import Store  # noqa: E402


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """tcp address of a 2-worker LocalCluster whose workers know the test QP solvers."""
    from distributed import LocalCluster

    with registered_everywhere(tmp_path_factory.mktemp("site")):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=40)
        yield cluster.scheduler_address
        cluster.close()


def _records(directory):
    with Store.open(directory) as store:
        return without_timing(store.records())


REAL_TINY = ["sizes=[[10, 5]]", "cases=4", "cases_per_task=2", "nullspace_cases=0", f"solvers={REAL}"]


@pytest.mark.parametrize("name, overrides", [
    ("toy", ["tasks=9", "samples=300"]),
    ("qp-solvers", TINY),
    pytest.param("qp-solvers", REAL_TINY, marks=pytest.mark.skipif(not REAL, reason="no QP adapter installed")),
])
def test_dask_gives_the_serial_records(scheduler, tmp_path, name, overrides):
    study = load_study(name)
    config = build_config(study, overrides=overrides)
    run_study(study, config, tmp_path / "serial", workers=1, progress=False)
    run_study(study, config, tmp_path / "dask", scheduler=scheduler, progress=False)
    assert _records(tmp_path / "dask") == _records(tmp_path / "serial")
    with Store.open(tmp_path / "dask") as store:
        assert store.runs()[0]["executor"] == f"dask {scheduler}"


def test_dask_run_resumes_a_partial_run(scheduler, tmp_path):
    study = load_study("toy")
    run_study(study, build_config(study, overrides=["tasks=4", "samples=50", "fail=[1, 3]"]), tmp_path, workers=1,
              progress=False)
    # the failures were not stored; a resume on the cluster (same config) retries exactly them
    result = run_study(study, None, tmp_path, scheduler=scheduler, resume=True, progress=False)
    assert (result.skipped, result.finished, len(result.failures)) == (2, 0, 2)


def test_local_cluster_from_the_command_line(tmp_path, capsys):
    args = ["--set", "tasks=6", "--set", "samples=100"]
    assert main(["run", "toy", *args, "--workers", "1", "--out", str(tmp_path / "serial")]) == 0
    assert main(["run", "toy", *args, "--scheduler", "local:2", "--out", str(tmp_path / "local")]) == 0
    assert _records(tmp_path / "local") == _records(tmp_path / "serial")
