"""Every fenced ``python`` block of the README runs as pasted, each in a fresh namespace."""

import re
from pathlib import Path

import matplotlib
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"^```python\n(.*?)^```", re.MULTILINE | re.DOTALL)


def python_blocks() -> list[tuple[int, str]]:
    text = README.read_text()
    return [(text[: match.start()].count("\n") + 1, match.group(1)) for match in BLOCK.finditer(text)]


def test_the_readme_has_python_examples():
    assert len(python_blocks()) >= 5


@pytest.mark.parametrize("line, code", python_blocks(), ids=lambda item: f"line{item}" if isinstance(item, int) else "")
def test_readme_example_runs_as_pasted(line, code, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)                # examples that write files write them here
    exec(compile(code, f"README.md:{line}", "exec"), {"__name__": "__readme__"})
