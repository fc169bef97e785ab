"""The layering of DESIGN.md, checked on the import statements of the source tree: workbench/ imports
none of problems/, solvers/, studies/; problems/ imports no solvers/ (controllers take the allocator
or QP solver as an argument). Also the named slots through which Python talks to the EPA core."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"workbench": {"problems", "solvers", "studies"}, "problems": {"solvers", "studies"}}


def _imported_packages(path: Path) -> set[str]:
    """Top-level package names of every import in a file (also those inside functions)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_respect_the_layering(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found under {package}/"
    offences = {str(f.relative_to(ROOT)): sorted(_imported_packages(f) & FORBIDDEN[package]) for f in files}
    assert {f: bad for f, bad in offences.items() if bad} == {}


def test_the_check_sees_imports_inside_functions(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("import os\n\ndef f():\n    from solvers.epa import core\n    import studies.toy as t\n")
    assert _imported_packages(source) == {"os", "solvers", "studies"}


def test_epa_slots_are_distinct_and_the_options_fill_theirs():
    from solvers.epa import options as o

    ints = [o.I_MAX_ITER, o.I_NEWTON_STEPS, o.I_WINDOW, o.I_GP_MAX_ITER, o.I_REFACTOR, o.I_GP_MODE, o.I_S_VALID,
            o.I_N_VALID, o.I_HOT, o.I_DIAGONAL, o.I_M_VALID, o.I_C_VALID, o.I_FACTOR_GIVEN]
    assert sorted(ints) == list(range(o.IOPT_LEN))
    ints_packed, floats_packed = o.DEFAULT_OPTIONS.pack()
    assert len(ints_packed) == o.I_GP_MAX_ITER + 1 and len(floats_packed) == o.FOPT_LEN
    assert ints_packed[o.I_WINDOW] == o.DEFAULT_OPTIONS.progress_window
    assert floats_packed[o.F_EQUAL_SV_TOL] == o.DEFAULT_OPTIONS.equal_sv_tol
    assert floats_packed[o.F_HOT_ALPHA_FACTOR] == o.DEFAULT_OPTIONS.hot_alpha_factor
    assert o.WSCALE == o.FOPT_LEN and o.HEAD == o.INFO + o.INFO_LEN


def test_epa_workspace_layout_sizes_what_it_carves():
    from solvers.epa import core

    for m, k, p, window in [(10, 5, 0, 2), (50, 25, 3, 4), (7, 0, 7, 1)]:
        lay = core.workspace_layout(m, k, p, window)
        offsets = list(lay)
        assert offsets[0] > 0 and all(a <= b for a, b in zip(offsets, offsets[1:])), (m, k, p)
        assert core.workspace_size(m, k, p, window) == lay.size
        assert lay.free - lay.gather == max(m * m, (m + p) * (m - k))
