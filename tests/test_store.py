"""workbench.store: the SQLite results database of a run directory."""

import sqlite3

import pytest

from workbench import __version__
from workbench.store import DB_NAME, Store, StoreError


def test_records_round_trip_in_the_given_order(tmp_path):
    with Store.create(tmp_path) as store:
        store.begin_run("toy", {"tasks": 3, "sizes": [[1, 2]]}, "serial", 4)
        for position, tid in ((1, "b"), (2, "a"), (0, "c")):
            store.add_record(tid, position, {"id": tid}, {"value": tid, "x": [1.5, float("inf")]})
        store.end_run("finished")
    with Store.open(tmp_path) as store:
        assert store.finished_ids() == {"a", "b", "c"}
        assert [tid for tid, _ in store.records()] == ["c", "b", "a"]  # task-list order, not finish order
        assert store.records()[2] == ("a", {"value": "a", "x": [1.5, float("inf")]})
        assert store.total_tasks() == 4
        assert store.study_and_config() == ("toy", {"tasks": 3, "sizes": [[1, 2]]})
        (run,) = store.runs()
        assert (run["study"], run["executor"], run["outcome"]) == ("toy", "serial", "finished")
        assert run["package_version"] == __version__ and run["host"] and run["started"] and run["finished"]


def test_database_is_in_wal_mode(tmp_path):
    Store.create(tmp_path).close()
    with sqlite3.connect(tmp_path / DB_NAME) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_a_task_id_is_stored_once(tmp_path):
    with Store.create(tmp_path) as store:
        store.begin_run("toy", {}, "serial", 1)
        store.add_record("a", 0, {"id": "a"}, {})
        with pytest.raises(sqlite3.IntegrityError):
            store.add_record("a", 0, {"id": "a"}, {})
        assert store.count() == 1


def test_create_refuses_an_existing_database(tmp_path):
    Store.create(tmp_path).close()
    with pytest.raises(StoreError, match="already exists"):
        Store.create(tmp_path)


def test_corrupt_file_gives_a_clear_error(tmp_path):
    (tmp_path / DB_NAME).write_bytes(b"this is not sqlite at all, just some bytes" * 100)
    with pytest.raises(StoreError, match="not a readable SQLite database|unreadable") as info:
        Store.open(tmp_path)
    assert DB_NAME in str(info.value)


def test_foreign_sqlite_database_gives_a_clear_error(tmp_path):
    with sqlite3.connect(tmp_path / DB_NAME) as db:
        db.execute("CREATE TABLE people (name TEXT)")
    with pytest.raises(StoreError, match="not a workbench results database"):
        Store.open(tmp_path)


def test_foreign_meta_table_is_not_ours(tmp_path):
    with sqlite3.connect(tmp_path / DB_NAME) as db:
        db.execute("CREATE TABLE meta (key TEXT, value TEXT)")
        db.execute("INSERT INTO meta VALUES ('format', 'something-else')")
    with pytest.raises(StoreError, match="not a workbench results database"):
        Store.open(tmp_path)


def test_missing_database_names_the_folder(tmp_path):
    with pytest.raises(StoreError, match="no results database"):
        Store.open(tmp_path / "nowhere")
