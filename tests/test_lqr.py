"""LQR with prefilter (2.44)-(2.51) against closed forms and a Riccati recursion."""

import numpy as np
import pytest
import scipy.linalg

from workbench.errors import DimensionError, NonFiniteError, NotConvexError, RankError
from workbench.lqr import RiccatiError, lqr

A2 = np.array([[0.0, 1.0], [0.0, 0.0]])
B2 = np.array([[0.0], [1.0]])
C2 = np.array([[1.0, 0.0]])


@pytest.mark.parametrize("q1, q2, r", [(1.0, 0.0, 1.0), (4.0, 1.0, 0.5), (100.0, 3.0, 2.0)])
def test_double_integrator_closed_form(q1, q2, r):
    d = lqr(A2, B2, np.diag([q1, q2]), [[r]], C=C2)
    k1 = np.sqrt(q1 / r)
    k2 = np.sqrt(q2 / r + 2 * k1)
    np.testing.assert_allclose(d.K, [[k1, k2]], rtol=1e-10)
    # L = -C (A - BK)^-1 B = 1 / k1, so V = k1
    np.testing.assert_allclose(d.V, [[k1]], rtol=1e-10)
    assert np.all(d.poles.real < 0)
    # the steady state for a constant reference is y = r (2.50)
    r_inf = 0.7
    x_inf = np.linalg.solve(A2 - B2 @ d.K, -B2 @ d.V @ [r_inf])
    assert (C2 @ x_inf)[0] == pytest.approx(r_inf, rel=1e-12)


def test_discrete_against_riccati_recursion_and_steady_state():
    Ts = 0.1
    Ad = scipy.linalg.expm(A2 * Ts)
    Bd = np.array([[Ts**2 / 2], [Ts]])
    Q, R = np.diag([10.0, 1.0]), np.array([[0.1]])
    d = lqr(Ad, Bd, Q, R, C=C2, Ts=Ts)
    P = Q.copy()
    for _ in range(5000):  # value iteration of the discrete Riccati equation
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ K)
    np.testing.assert_allclose(d.K, K, rtol=1e-9)
    x = np.zeros(2)
    for _ in range(400):
        x = Ad @ x + Bd @ d.control(x, [1.5])
    assert x[0] == pytest.approx(1.5, rel=1e-9)


def test_mimo_prefilter_is_right_inverse(rng):
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 3))
    C = rng.normal(size=(2, 4))
    d = lqr(A, B, np.eye(4), np.eye(3), C=C)
    np.testing.assert_allclose(d.L @ d.V, np.eye(2), atol=1e-10)
    x_inf = np.linalg.solve(A - B @ d.K, -B @ d.V @ np.array([1.0, -2.0]))
    np.testing.assert_allclose(C @ x_inf, [1.0, -2.0], atol=1e-9)


def test_bad_input():
    with pytest.raises(DimensionError, match="B"):
        lqr(A2, np.ones((3, 1)), np.eye(2), [[1]])
    with pytest.raises(NotConvexError, match="R: must be positive definite"):
        lqr(A2, B2, np.eye(2), [[0.0]])
    with pytest.raises(NotConvexError, match="Q: must be symmetric"):
        lqr(A2, B2, [[1, 1], [0, 1]], [[1]])
    with pytest.raises(NonFiniteError, match="A"):
        lqr(np.full((2, 2), np.nan), B2, np.eye(2), [[1]])
    with pytest.raises(RiccatiError):
        lqr(np.eye(2), np.array([[1.0], [0.0]]), np.eye(2), [[1]])  # second mode unstable, uncontrollable
    with pytest.raises(RankError, match="no more outputs"):
        lqr(A2, B2, np.eye(2), [[1]], C=np.eye(2))
    with pytest.raises(ValueError, match="prefilter"):
        lqr(A2, B2, np.eye(2), [[1]]).control([0, 0], [1])
