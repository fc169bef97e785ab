"""The MPC step in C (generated QP data + C EPA) against the Python MPCController on a closed loop."""

import shutil
import time

import casadi as ca
import numpy as np
import pytest

from problems.hover import SQUARED_VOLTAGE_BOUNDS, Hover
from problems.hover_mpc import hover_mpc, reference
from solvers.embedded.mpc_step import CMPCStep, write_mpc_step
from studies.hover_mpc import EPA_OPTIONS, PLANT_DT, _measured_state
from workbench.cli import main
from workbench.model import FastFunction
from workbench.mpc import MPCController
from workbench.simulate import simulate

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")


def closed_loop(mpc, step: CMPCStep, seconds: float, kind: str = "square"):
    """The hover-mpc study's loop (plant: the full hover model, EPA with the study's options), driven by
    the Python controller; the C step is called on the same data. Returns per-step records."""
    plant = Hover()
    ctrl = MPCController(mpc, solver="epa", policy="send", **EPA_OPTIONS)
    n = int(round(seconds / mpc.Ts)) + mpc.np + 1
    R_samples = reference(kind, np.arange(n) * mpc.Ts, plant.equilibrium)
    lo, hi = SQUARED_VOLTAGE_BOUNDS
    state = {"u": np.full(4, 2.25), "k": 0}
    log = {"x": [], "u_prev": [], "r": [], "u_py": [], "u_c": [], "status_py": [], "status_c": [],
           "iterations_py": [], "iterations_c": []}

    def controller(t, x):
        k = state["k"]
        x = _measured_state(x, 0.06)
        r = R_samples[np.minimum(np.arange(k + 1, k + 1 + mpc.np), n - 1)]
        u_py = ctrl.step(x, state["u"], r)
        u_c, status_c = step(x, state["u"], r)
        for key, value in (("x", x), ("u_prev", state["u"]), ("r", r), ("u_py", u_py), ("u_c", u_c),
                           ("status_py", ctrl.last.status), ("status_c", str(status_c)),
                           ("iterations_py", ctrl.last.iterations), ("iterations_c", step.iterations)):
            log[key].append(value)
        state["u"], state["k"] = np.clip(u_py, lo, hi), k + 1
        return state["u"]

    simulate(plant.model, plant.x_equilibrium, seconds, PLANT_DT, controller=controller, controller_dt=mpc.Ts,
             u0=state["u"])
    return {key: np.asarray(v) for key, v in log.items()}, ctrl


@pytest.fixture(scope="module")
def config3(tmp_path_factory):
    mpc = hover_mpc(3)
    built = write_mpc_step(mpc, tmp_path_factory.mktemp("mpc3"), epa_options=EPA_OPTIONS)
    return mpc, built


def test_c_step_equals_python_controller_on_a_closed_loop(config3):
    mpc, built = config3
    step = CMPCStep(built.library)
    assert (step.n_variables, step.n_inequalities) == (80, 200)     # Table 8.9's QP size
    log, _ = closed_loop(mpc, step, seconds=3.0)
    assert len(log["u_py"]) >= 20
    np.testing.assert_allclose(log["u_c"], log["u_py"], rtol=0, atol=1e-6)
    assert list(log["status_c"]) == list(log["status_py"])
    assert "solved" in set(log["status_py"])
    # the moves are not trivial: the square wave makes the inputs change by volts^2
    assert np.abs(np.diff(log["u_py"], axis=0)).max() > 0.5
    # replayed in C from a cold start: the same inputs again (the hot-start state is the step's own)
    _, U = step.time_steps(log["x"], log["u_prev"], log["r"], repeats=1)
    np.testing.assert_allclose(U, log["u_py"], rtol=0, atol=1e-6)


def test_c_step_reset_and_argument_errors(config3):
    mpc, built = config3
    step = CMPCStep(built.library)
    x = Hover().x_equilibrium.copy()
    x[5] = 0.06
    r = np.array([0.1, -0.1, 0.5])
    step.reset()
    u1, s1 = step(x, np.full(4, 2.25), r)
    step.reset()
    u2, s2 = step(x, np.full(4, 2.25), np.tile(r, (mpc.np, 1)))      # a held row = the whole preview
    np.testing.assert_array_equal(u1, u2)
    assert s1 == s2 == "solved"
    cold = MPCController(mpc, solver="epa", **EPA_OPTIONS).step(x, np.full(4, 2.25), r)
    np.testing.assert_allclose(u1, cold, atol=1e-6)
    from workbench.errors import DimensionError

    with pytest.raises(DimensionError, match="r_preview"):
        step(x, np.full(4, 2.25), np.zeros((3, 3)))
    with pytest.raises(DimensionError, match="x"):
        step(x[:3], np.full(4, 2.25), r)


def test_c_step_holds_on_non_finite_data(config3):
    _, built = config3
    step = CMPCStep(built.library)
    x = np.full(step.nx, np.nan)
    u, status = step(x, np.full(4, 2.25), np.zeros(3))
    assert status == "numerical_error"
    np.testing.assert_array_equal(u, np.full(4, 2.25))


def test_cli_codegen_mpc_writes_the_joined_step(tmp_path, capsys):
    config = tmp_path / "mpc.toml"
    config.write_text("\n".join([
        'model = "hover_small_angle"', "Ts = 0.15", "np = 4", "nc = 3", "ni = 2",
        "Q = [1300.0, 1500.0, 1000.0]", "Ru = [1.0, 1.0, 1.0, 1.0]", "Rdelta = [0.01, 0.01, 0.01, 0.01]",
        "umin = 0.0", "umax = 16.0", "[output_bounds]", "phi = [-0.67, 0.67]", "[epa]", "progress_tol = 1e-9"]))
    out = tmp_path / "c"
    assert main(["codegen", "mpc", "--config", str(config), "--out", str(out)]) == 0
    assert "mpc_step" in capsys.readouterr().out
    step = CMPCStep(out / "libmpc_step.so")
    assert (step.n_variables, step.n_inequalities) == (12, 2 * 12 + 2 * 2)
    assert (out / "mpc_step.h").read_text().count("int mpc_step(const double *x") == 1
    assert main(["codegen", "mpc", "--config", str(config), "--out", str(tmp_path / "d"), "--solver", "qpoases"]) == 2
    assert "no C step generator" in capsys.readouterr().err
    assert main(["codegen", "mpc", "--config", str(config), "--out", str(tmp_path / "e"), "--solver", "none"]) == 0
    assert not (tmp_path / "e" / "libmpc_step.so").exists()


@pytest.mark.slow
@pytest.mark.parametrize("configuration", [1, 3])
def test_c_step_speed_against_python_pipeline(configuration, tmp_path, capsys):
    """Per-step time of the C step (clock_gettime in C, replaying a closed loop) and of the Python
    pipeline (MPCController.step: QP data + EPA session) on the same steps, in one process."""
    mpc = hover_mpc(configuration)
    built = write_mpc_step(mpc, tmp_path, epa_options=EPA_OPTIONS)
    step = CMPCStep(built.library)
    log, ctrl = closed_loop(mpc, step, seconds=4.0)
    np.testing.assert_allclose(log["u_c"], log["u_py"], rtol=0, atol=1e-6)
    assert list(log["status_c"]) == list(log["status_py"])
    cpu = time.thread_time()       # CPU time of this thread: the C loop runs in it; load-independent
    c_time, _ = step.time_steps(log["x"], log["u_prev"], log["r"], repeats=21)
    c_cpu = (time.thread_time() - cpu) / (21 * len(log["x"]))
    python, python_cpu = [], []
    for _ in range(5):
        ctrl.reset()
        start, cpu = time.perf_counter(), time.thread_time()
        for x, u, r in zip(log["x"], log["u_prev"], log["r"]):
            ctrl.step(x, u, r)
        python.append((time.perf_counter() - start) / len(log["x"]))
        python_cpu.append((time.thread_time() - cpu) / len(log["x"]))
    py_time, py_cpu = float(np.median(python)), float(np.median(python_cpu))
    data = FastFunction(ca.external(built.data_function, str(built.library)))   # the QP data alone, in C
    for buf, value in zip(data.args, (log["x"][0], log["u_prev"][0], log["r"][0].T, mpc.model.parameter_vector())):
        buf[:] = np.ravel(value, order="F")
    data_time = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(50):
            data.evaluate()
        data_time.append((time.perf_counter() - start) / 50)
    with capsys.disabled():
        print(f"\nconfiguration {configuration} ({mpc.n_variables} variables, {mpc.n_inequalities} rows), "
              f"{len(log['x'])} steps: C mpc_step {c_time * 1e6:.0f} us/step, Python MPCController.step "
              f"{py_time * 1e6:.0f} us/step, ratio {py_time / c_time:.1f} (CPU time: C {c_cpu * 1e6:.0f}, Python "
              f"{py_cpu * 1e6:.0f} us/step, ratio {py_cpu / c_cpu:.1f}); of the C step the QP data alone "
              f"{np.median(data_time) * 1e6:.0f} us; statuses {sorted(set(log['status_c']))}, "
              f"iterations C {log['iterations_c'].mean():.1f} / Python {log['iterations_py'].mean():.1f} mean")


def test_c_epa_without_equalities_forms_rows_on_demand_and_matches_python():
    """k = 0 from EPA_LAZY_FROM variables on (the MPC QPs): rows of A_in N formed when first violated, N
    only when a bound is; with finite bounds and inequalities both are exercised, hot start included."""
    from solvers.embedded.cbind import CEPA
    from workbench.qp import QP, QPSolver, Status

    rng = np.random.default_rng(3)
    m, p = 24, 30
    c = CEPA(m, 0, p=p, hot_start=True)
    session = None
    active_rows = active_bounds = 0
    for _ in range(15):
        R = rng.standard_normal((m, m))
        qp = QP(R @ R.T + m * np.eye(m), 40 * rng.standard_normal(m), A_in=rng.standard_normal((p, m)),
                b_in=rng.uniform(0.5, 2.0, p), lb=-np.full(m, 0.3), ub=np.full(m, 0.3))
        if session is None:
            session = QPSolver("epa", qp)
        else:
            session.update(H=qp.H, g=qp.g, A_in=qp.A_in, b_in=qp.b_in)
        sol = session.solve()
        c.set_problem(qp.H / 2, np.zeros((0, m)), qp.lb, qp.ub, c_u=qp.g)
        c.set_inequalities(qp.A_in, qp.b_in)
        u, status = c.solve(np.zeros(0))
        assert status == sol.status == Status.SOLVED
        np.testing.assert_allclose(u, sol.x, atol=1e-8)
        active_rows += int(np.sum(qp.A_in @ u > qp.b_in - 1e-7))
        active_bounds += int(np.sum(np.abs(u) > 0.3 - 1e-9))
    assert active_rows >= 5 and active_bounds >= 5


def test_c_step_sends_the_clipped_input_when_the_qp_is_not_solved(config3):
    """Roll angle beyond its limit: the output rows cannot hold, the QP is infeasible. Both send the first
    input clipped to the bounds (policy "send"). The statuses may differ between "infeasible" and
    "max_iter": on inconsistent rows the exterior path converges linearly and where the progress stop
    fires (64-100 iterations here) depends on rounding."""
    mpc, built = config3
    step = CMPCStep(built.library)
    x = Hover().x_equilibrium.copy()
    x[5] = 0.06
    for phi, dphi in ((0.9, 0.0), (0.9, 3.0), (1.2, 0.0)):
        x[0], x[3] = phi, dphi
        ctrl = MPCController(mpc, solver="epa", policy="send", **EPA_OPTIONS)
        step.reset()
        u_py = ctrl.step(x, np.full(4, 2.25), np.zeros(3))
        u_c, status = step(x, np.full(4, 2.25), np.zeros(3))
        assert ctrl.last.infeasible and ctrl.last.applied == "send"
        assert ctrl.last.status in ("infeasible", "max_iter") and status in ("infeasible", "max_iter")
        np.testing.assert_allclose(u_c, u_py, atol=1e-6)
        assert np.all((u_c >= 0) & (u_c <= 16))
