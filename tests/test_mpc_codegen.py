"""`workbench codegen mpc`: the QP-data Function of an MPC described in TOML, compiled and verified."""

from workbench.cli import main

DESCRIPTION = """
model = "hover_small_angle"
Ts = 0.08
np = 3
nc = 2
ni = 2
Q = [1300.0, 1500.0, 1000.0]
Ru = [1.0, 1.0, 1.0, 1.0]
Rdelta = [0.01, 0.01, 0.01, 0.01]
umin = 0.0
umax = 16.0
[output_bounds]
phi = [-0.67, 0.67]
[tracking]
O = [[1.0, 1.0, 1.0, 1.0]]
gamma = 1.0
target = [9.0]
"""


def test_codegen_mpc_writes_compiles_and_verifies(tmp_path, capsys):
    config = tmp_path / "mpc.toml"
    config.write_text(DESCRIPTION)
    out = tmp_path / "c"
    assert main(["codegen", "mpc", "--config", str(config), "--out", str(out)]) == 0
    for suffix in (".c", ".h", ".so"):
        assert (out / f"hover_small_angle_mpc{suffix}").exists()
    printed = capsys.readouterr().out
    assert "8 variables" in printed and "max relative error" in printed


def test_codegen_mpc_errors_are_one_line(tmp_path, capsys):
    assert main(["codegen", "mpc", "--out", str(tmp_path)]) == 2
    assert "--config" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(DESCRIPTION.replace("Ts = 0.08", "Ts = 0.08\nhorizon = 3"))
    assert main(["codegen", "mpc", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "horizon" in capsys.readouterr().err
