"""Euler-Lagrange (8.20) against independently derived equations of motion."""

import casadi as ca
import numpy as np
import pytest

from workbench.errors import DimensionError
from workbench.lagrange import euler_lagrange, lagrangian_model
from workbench.model import Parameter


def test_pendulum_matches_newton(rng):
    q, dq, u = ca.SX.sym("q"), ca.SX.sym("dq"), ca.SX.sym("u")
    m, l, g, b = 0.8, 0.6, 9.81, 0.05
    eqs = euler_lagrange(q, dq, 0.5 * m * l**2 * dq**2, -m * g * l * ca.cos(q), u - b * dq)
    F = ca.Function("ddq", [q, dq, u], [eqs.ddq])
    for _ in range(10):
        th, om, tau = rng.uniform(-3, 3, 3)
        expected = (tau - b * om - m * g * l * np.sin(th)) / (m * l**2)
        assert float(F(th, om, tau)) == pytest.approx(expected, rel=1e-13, abs=1e-13)


def test_cart_pole_matches_textbook_equations(rng):
    # generalised coordinates: cart position s, pole angle th from the downward vertical
    q, dq, force = ca.SX.sym("q", 2), ca.SX.sym("dq", 2), ca.SX.sym("F")
    M, m, l, g = 1.5, 0.4, 0.7, 9.81
    s_dot, th, th_dot = dq[0], q[1], dq[1]
    v2 = (s_dot + l * th_dot * ca.cos(th)) ** 2 + (l * th_dot * ca.sin(th)) ** 2
    T = 0.5 * M * s_dot**2 + 0.5 * m * v2
    V = -m * g * l * ca.cos(th)
    eqs = euler_lagrange(q, dq, T, V, ca.vertcat(force, 0))
    F = ca.Function("ddq", [q, dq, force], [eqs.ddq])
    for _ in range(10):
        _, th_v, sd, thd, f = rng.uniform(-2, 2, 5)
        # (M + m) s'' + m l cos(th) th'' = F + m l th'^2 sin(th);  cos(th) s'' + l th'' = -g sin(th)
        lhs = np.array([[M + m, m * l * np.cos(th_v)], [np.cos(th_v), l]])
        rhs = np.array([f + m * l * thd**2 * np.sin(th_v), -g * np.sin(th_v)])
        np.testing.assert_allclose(np.asarray(F([0.0, th_v], [sd, thd], f)).ravel(), np.linalg.solve(lhs, rhs),
                                   rtol=1e-12, atol=1e-12)


def _body_jacobian(phi, theta):
    # (8.8), typed independently of problems.hover
    return np.array([[1, 0, -np.sin(theta)],
                     [0, np.cos(phi), np.cos(theta) * np.sin(phi)],
                     [0, -np.sin(phi), np.cos(theta) * np.cos(phi)]])


def test_free_rigid_body_matches_euler_equations(rng):
    """Euler angles of a torqued rigid body: Lagrange vs Euler's equations J w' + w x J w = tau_b."""
    q, dq, tau_b = ca.SX.sym("q", 3), ca.SX.sym("dq", 3), ca.SX.sym("tau", 3)
    J = np.array([0.3, 0.5, 0.7])
    Jb = ca.vertcat(ca.horzcat(1, 0, -ca.sin(q[1])),
                    ca.horzcat(0, ca.cos(q[0]), ca.cos(q[1]) * ca.sin(q[0])),
                    ca.horzcat(0, -ca.sin(q[0]), ca.cos(q[1]) * ca.cos(q[0])))
    w = ca.mtimes(Jb, dq)
    T = 0.5 * ca.dot(w, J * w)
    eqs = euler_lagrange(q, dq, T, 0, ca.mtimes(Jb.T, tau_b))
    F = ca.Function("ddq", [q, dq, tau_b], [eqs.ddq])
    for _ in range(10):
        qv = rng.uniform(-1, 1, 3)
        dqv, tv = rng.normal(size=3), rng.normal(size=3)
        Jbv = _body_jacobian(*qv[:2])
        omega = Jbv @ dqv
        omega_dot = (tv - np.cross(omega, J * omega)) / J
        h = 1e-6  # d/dt J_b(q(t)) along dq by central differences
        Jb_dot = (_body_jacobian(*(qv + h * dqv)[:2]) - _body_jacobian(*(qv - h * dqv)[:2])) / (2 * h)
        expected = np.linalg.solve(Jbv, omega_dot - Jb_dot @ dqv)
        np.testing.assert_allclose(np.asarray(F(qv, dqv, tv)).ravel(), expected, rtol=1e-7, atol=1e-8)


def test_lagrangian_model_states_and_energy():
    q, dq, u, p = ca.SX.sym("q"), ca.SX.sym("dq"), ca.SX.sym("u"), ca.SX.sym("k")
    model = lagrangian_model("spring", q, dq, 0.5 * dq**2, 0.5 * p * q**2, u, u=u, p=p,
                             parameters=[Parameter("k", 4.0)])
    assert model.state_names == ["q0", "dq0"] and model.nx == 2
    np.testing.assert_allclose(model.f([1.0, 2.0], [0.5]), [2.0, -4.0 + 0.5])
    np.testing.assert_allclose(model.expression("energy", [1.0, 2.0], [0.0]), [2.0 + 2.0])


def test_bad_input():
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    with pytest.raises(DimensionError, match="tau"):
        euler_lagrange(q, dq, ca.sumsqr(dq), 0, ca.SX.sym("t", 3))
    with pytest.raises(DimensionError, match="T: expected a scalar"):
        euler_lagrange(q, dq, dq, 0, dq)
    with pytest.raises(DimensionError, match="q, dq"):
        euler_lagrange(q, ca.SX.sym("dq", 3), 0, 0, dq)
    with pytest.raises(TypeError, match="symbols"):
        euler_lagrange(2 * q, dq, ca.sumsqr(dq), 0, dq)
