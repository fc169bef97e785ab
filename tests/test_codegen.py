"""C code generation: compile, load back, verify; a C client of the generated B_u(x); the CLI."""

import subprocess

import casadi as ca
import numpy as np
import pytest

from problems.hover import Hover
from workbench.cli import main
from workbench.codegen import CodegenError, generate_model_code, model_functions, verify
from workbench.model import Model, ModelBuilder


@pytest.fixture(scope="module")
def hover_code(tmp_path_factory):
    hv = Hover()
    return hv, generate_model_code(hv.model, tmp_path_factory.mktemp("hover_c"))


def test_round_trip_of_hover_functions(hover_code):
    hv, result = hover_code
    assert set(result.functions) == {"hover_f", "hover_jacobian", "hover_input_matrix", "hover_drift",
                                     "hover_discretize_taylor", "hover_discretize_exact"}
    assert all(err <= 1e-12 for err in result.max_relative_error.values())
    header = result.header.read_text()
    assert all(f"int {name}(" in header for name in result.functions)
    # the loaded library is usable on its own
    compiled = ca.external("hover_f", str(result.library))
    x, u = np.array([0.1, -0.2, 0.3, 0.4, 0.5, -0.6]), np.array([1.0, 2.0, 3.0, 0.5])
    np.testing.assert_allclose(np.asarray(compiled(x, u, hv.model.parameter_vector())).ravel(), hv.f(x, u),
                               rtol=1e-14)


def test_c_client_prints_input_matrix(hover_code, rng):
    hv, result = hover_code
    for _ in range(3):
        x = rng.uniform(-0.7, 0.7, 6)
        argv = [str(result.client), *(f"{v:.17g}" for v in x)]
        out = subprocess.run(argv, capture_output=True, text=True, check=True)
        printed = np.array([[float(v) for v in line.split()] for line in out.stdout.strip().splitlines()])
        assert printed.shape == (6, 4)
        np.testing.assert_allclose(printed[3:], hv.input_matrix(x), rtol=1e-15, atol=1e-300)
        np.testing.assert_allclose(printed[:3], 0)
    bad = subprocess.run([str(result.client), "1.0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "usage" in bad.stderr


def _pendulum(sign: float) -> Model:
    b = ModelBuilder("pend")
    th, om = b.state("theta"), b.state("omega")
    tau = b.input("tau")
    g = b.parameter("g", 9.81)
    return b.build(f=[om, sign * g * ca.sin(th) + tau])


def test_verification_detects_a_different_model(tmp_path):
    result = generate_model_code(_pendulum(-1.0), tmp_path)
    errors = verify(model_functions(_pendulum(+1.0)), result.library, _pendulum(+1.0), points=5)
    assert errors["pend_f"] > 1e-3


def test_non_affine_model_has_no_input_matrix(tmp_path):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    model = Model("cubic", x, u, ca.vertcat(x[1], u**3 - x[0]))
    result = generate_model_code(model, tmp_path)
    assert "cubic_input_matrix" not in result.functions and result.client is None


def test_cli(tmp_path, capsys):
    assert main(["codegen", "hover", "--out", str(tmp_path / "c")]) == 0
    assert "hover_input_matrix" in capsys.readouterr().out
    assert main(["codegen", "nosuchmodel", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown model 'nosuchmodel'" in err and "hover" in err


def test_missing_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(CodegenError, match="no-such-cc"):
        generate_model_code(_pendulum(-1.0), tmp_path)


def test_cli_names_the_files_as_the_command_line_does(tmp_path, capsys):
    """The HEV model is called hev_speed inside; `workbench codegen hev` still writes hev.*."""
    assert main(["codegen", "hev", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"hev.c", "hev.h", "hev.so"} <= names and not any(n.startswith("hev_speed") for n in names)
    assert "hev_f" in (tmp_path / "hev.h").read_text()
