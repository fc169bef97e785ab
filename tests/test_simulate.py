"""Fixed-step simulation: RK4 vs CVODES vs closed form, sampled controller, hybrid modes, Rollout."""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from workbench.errors import DimensionError, UnknownNameError
from workbench.model import ModelBuilder
from workbench.simulate import Rollout, simulate


def oscillator(omega=2.0, zeta=0.1):
    b = ModelBuilder("oscillator")
    pos, vel = b.state("pos", "m"), b.state("vel", "m/s")
    force = b.input("force", "N")
    w, z = b.parameter("w", omega), b.parameter("zeta", zeta)
    return b.build(f=[vel, -(w**2) * pos - 2 * z * w * vel + force])


def exact_response(x0, u, t, w=2.0, zeta=0.1):
    A = np.array([[0, 1], [-(w**2), -2 * zeta * w]])
    B = np.array([0, 1.0])
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B * u
    return (scipy.linalg.expm(M * t) @ np.r_[x0, 1.0])[:2]


@pytest.mark.parametrize("method", ["rk4", "cvodes"])
def test_open_loop_matches_closed_form(method):
    m = oscillator()
    res = simulate(m, [1.0, 0.0], t_end=3.0, dt=0.01, u0=[0.5], method=method)
    np.testing.assert_allclose(res.x[-1], exact_response([1.0, 0.0], 0.5, 3.0), atol=1e-8)
    assert res.x.shape == (301, 2) and res.t[-1] == pytest.approx(3.0)
    np.testing.assert_allclose(res.y, res.x)


def test_sampled_controller_holds_its_output():
    m = oscillator()
    calls = []

    def ctrl(t, x):
        calls.append(t)
        return np.array([-3.0 * x[0]]), {"pos": x[0]}

    res = simulate(m, [1.0, 0.0], t_end=1.0, dt=0.01, controller=ctrl, controller_dt=0.1)
    assert len(calls) == 11 and np.allclose(np.diff(calls), 0.1)
    assert res.log["pos"].shape == (11,)
    # held between samples: u only changes at multiples of 10 steps
    changes = np.nonzero(np.diff(res.u[:, 0]))[0] + 1
    assert set(changes) <= set(range(0, 101, 10))


def test_hybrid_switch_and_reset():
    stiff, soft = oscillator(omega=4.0), oscillator(omega=1.0)

    def switch(t, x, u, mode):
        if mode == "stiff" and x[0] < 0:
            return "soft", np.array([0.0, x[1]])  # reset the position on the switch
        return mode

    res = simulate({"stiff": stiff, "soft": soft}, [1.0, 0.0], 2.0, 1e-3, mode="stiff", switch=switch)
    first_soft = int(np.argmax(res.mode == "soft"))
    assert 0 < first_soft and res.x[first_soft, 0] == 0.0
    assert all(res.mode[first_soft:] == "soft")
    with pytest.raises(UnknownNameError, match="initial mode"):
        simulate({"a": stiff}, [1.0, 0.0], 1.0, 0.1, mode="b")


def test_divergence_is_reported():
    b = ModelBuilder("blowup")
    x = b.state("x")
    m = b.build(f=[x**3])
    res = simulate(m, [10.0], t_end=5.0, dt=0.1)
    assert res.status == "diverged" and np.all(np.isfinite(res.x))


def test_rollout_equals_python_loop():
    m = oscillator()
    xs, rs = ca.SX.sym("x", 2), ca.SX.sym("r")
    K = ca.Function("K", [xs, rs], [-4.0 * (xs[0] - rs) - 1.0 * xs[1]])
    n = 200
    R = np.where(np.arange(n) < 100, 1.0, -0.5).reshape(-1, 1)
    X, U = Rollout(m, dt=0.01, n_samples=n, controller=K, substeps=2)([0.2, 0.0], R)

    def ctrl(t, x):
        k = int(round(t / 0.01))
        return np.array([-4.0 * (x[0] - R[min(k, n - 1), 0]) - x[1]])

    res = simulate(m, [0.2, 0.0], t_end=n * 0.01, dt=0.01, controller=ctrl, substeps=2)
    np.testing.assert_allclose(X, res.x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(U[:, 0], res.u[:-1, 0], rtol=1e-12, atol=1e-14)


def test_bad_arguments():
    m = oscillator()
    with pytest.raises(ValueError, match="controller_dt"):
        simulate(m, [0, 0], 1.0, 0.01, controller=lambda t, x: [0.0], controller_dt=0.015)
    with pytest.raises(ValueError, match="method"):
        simulate(m, [0, 0], 1.0, 0.01, method="euler")
    with pytest.raises(DimensionError, match="controller output"):
        simulate(m, [0, 0], 1.0, 0.01, controller=lambda t, x: [0.0, 1.0])
    with pytest.raises(DimensionError, match="x0"):
        simulate(m, [0, 0, 0], 1.0, 0.01)
    with pytest.raises(ValueError, match="dt"):
        simulate(m, [0, 0], 1.0, -0.01)
    with pytest.raises(DimensionError, match="R: expected shape"):
        Rollout(m, 0.01, 10)([0, 0], np.zeros((5, 1)))


def test_compiled_rollout_equals_virtual_machine():
    m = oscillator()
    U = np.sin(np.arange(50) * 0.1).reshape(-1, 1)
    X_vm, _ = Rollout(m, dt=0.02, n_samples=50)([0.3, 0.1], U)
    X_c, _ = Rollout(m, dt=0.02, n_samples=50, compiled=True)([0.3, 0.1], U)
    np.testing.assert_allclose(X_c, X_vm, rtol=1e-14, atol=1e-15)


def test_compiled_step_equals_virtual_machine():
    m = oscillator()
    ctrl = lambda t, x: np.array([-2.0 * x[0]])
    a = simulate(m, [1.0, 0.0], 1.0, 0.01, controller=ctrl)
    b = simulate(m, [1.0, 0.0], 1.0, 0.01, controller=ctrl, compiled=True)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="CVODES"):
        simulate(m, [1.0, 0.0], 1.0, 0.01, method="cvodes", compiled=True)
