"""The first EPA call compiles the numba core for tens of seconds: it says so on stderr."""

from solvers.epa import engine


def test_an_empty_numba_cache_is_detected(tmp_path, monkeypatch):
    monkeypatch.setattr(engine, "__file__", str(tmp_path / "engine.py"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert engine._core_cache_is_empty()
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "core.epa_core-10.py311.nbi").write_bytes(b"")
    assert not engine._core_cache_is_empty()


def test_the_compile_is_announced_once(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(engine, "__file__", str(tmp_path / "engine.py"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(engine, "_CORE", None)
    monkeypatch.setattr(engine, "_CORE_ERROR", "")
    assert engine._load_core() is not None
    assert "compiling the EPA core" in capsys.readouterr().err
    engine._load_core()
    assert capsys.readouterr().err == ""
