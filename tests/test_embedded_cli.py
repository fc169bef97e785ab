"""`workbench codegen allocator`: sources written, demo built and run; bad arguments are one-line errors."""

from __future__ import annotations

from workbench.cli import main


def test_codegen_allocator_writes_builds_and_runs_the_demo(tmp_path, capsys):
    assert main(["codegen", "allocator", "--method", "epa", "--m", "4", "--k", "3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "EPA m=4 k=3 attainable v: status 0" in out and "unattainable v: status 1" in out
    for name in ("wb_config.h", "epa.h", "epa.c", "epa_demo.c", "Makefile", "epa_demo"):
        assert (tmp_path / name).exists()
    assert "#define WB_M 4" in (tmp_path / "wb_config.h").read_text()


def test_codegen_allocator_errors(tmp_path, capsys):
    assert main(["codegen", "allocator", "--m", "4", "--out", str(tmp_path)]) == 2
    assert "--method, --k required" in capsys.readouterr().err
    assert main(["codegen", "allocator", "--method", "nope", "--m", "4", "--k", "3", "--out", str(tmp_path)]) == 2
    assert "method: expected one of" in capsys.readouterr().err
    assert main(["codegen", "allocator", "--method", "rpinv", "--m", "3", "--k", "3", "--out", str(tmp_path)]) == 2
    assert "1 <= k < m" in capsys.readouterr().err
