"""Model: Jacobians, B_u(x), discretisation (8.68)-(8.74), bad input."""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from workbench.errors import DimensionError, NonFiniteError, UnknownNameError, UnknownOptionError
from workbench.model import Model, ModelBuilder, NotInputAffineError, Parameter


def pendulum() -> Model:
    b = ModelBuilder("pendulum")
    theta, omega = b.state("theta", "rad"), b.state("omega", "rad/s")
    tau = b.input("tau", "N m")
    g, l, d = b.parameter("g", 9.81, "m/s^2"), b.parameter("l", 0.7, "m"), b.parameter("d", 0.3, "1/s")
    return b.build(f={"theta": omega, "omega": -g / l * ca.sin(theta) - d * omega + tau},
                   outputs={"angle": theta}, expressions={"energy": 0.5 * omega**2 - g / l * ca.cos(theta)})


def nonaffine() -> Model:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return Model("nonaffine", x, u, ca.vertcat(x[1], -x[0] + u**2))


def test_f_and_jacobians_against_hand_derivation():
    m = pendulum()
    x, u = np.array([0.4, -0.2]), np.array([0.5])
    g, l, d = 9.81, 0.7, 0.3
    np.testing.assert_allclose(m.f(x, u), [x[1], -g / l * np.sin(x[0]) - d * x[1] + u[0]], rtol=1e-15)
    A, B = m.linearize(x, u)
    np.testing.assert_allclose(A, [[0, 1], [-g / l * np.cos(x[0]), -d]], rtol=1e-15)
    np.testing.assert_allclose(B, [[0], [1]])
    np.testing.assert_allclose(m.h(x), [0.4])
    np.testing.assert_allclose(m.output_matrix(x), [[1, 0]])
    np.testing.assert_allclose(m.expression("energy", x, u), [0.02 - g / l * np.cos(0.4)])


def test_parameter_overrides_by_name_and_vector():
    m = pendulum()
    x, u = np.array([0.4, 0.0]), np.zeros(1)
    np.testing.assert_allclose(m.f(x, u, {"l": 1.0})[1], -9.81 * np.sin(0.4))
    np.testing.assert_allclose(m.f(x, u, [9.81, 1.0, 0.3])[1], -9.81 * np.sin(0.4))
    assert m.parameter_defaults == {"g": 9.81, "l": 0.7, "d": 0.3}
    assert m.with_defaults({"g": 1.0}).parameter_defaults["g"] == 1.0


def test_input_matrix_and_drift_of_affine_model():
    m = pendulum()
    x = np.array([1.0, 2.0])
    np.testing.assert_allclose(m.input_matrix(x), [[0], [1]])
    np.testing.assert_allclose(m.drift(x), m.f(x, [0.0]))
    assert m.is_input_affine()


def test_non_affine_model_rejects_input_matrix():
    m = nonaffine()
    assert not m.is_input_affine()
    with pytest.raises(NotInputAffineError, match="not affine"):
        m.input_matrix([0, 0])
    A, B = m.linearize([0, 0], [2.0])  # the linearisation still exists
    np.testing.assert_allclose(B, [[0], [4]])


@pytest.mark.parametrize("point", [(0.3, -0.1, 0.2), (2.0, 1.5, -1.0)])
def test_exact_discretisation_matches_expm(point):
    m = pendulum()
    x, u, Ts = np.array(point[:2]), np.array(point[2:]), 0.05
    A_c, B_c = m.linearize(x, u)
    z_c = m.f(x, u)
    A, B, z = m.discretize(Ts, x, u)
    np.testing.assert_allclose(A, scipy.linalg.expm(A_c * Ts), rtol=1e-13, atol=1e-15)
    # Gamma by Gauss-Legendre quadrature of expm(A t), independently of the augmented-matrix trick
    nodes, weights = np.polynomial.legendre.leggauss(12)
    Gamma = sum(w * Ts / 2 * scipy.linalg.expm(A_c * Ts / 2 * (1 + s)) for s, w in zip(nodes, weights))
    np.testing.assert_allclose(B, Gamma @ B_c, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(z, Gamma @ z_c, rtol=1e-13, atol=1e-16)
    # the CasADi (scaling-and-squaring) form of "exact" agrees with SciPy
    Af, Bf, zf = m.function("discretize", method="exact")(x, u, m.parameter_vector(), Ts)
    np.testing.assert_allclose(np.asarray(Af), A, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(np.asarray(Bf), B, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(zf).ravel(), z, rtol=1e-12, atol=1e-15)


def test_taylor_discretisation_converges_to_expm():
    m = pendulum()
    x, u, Ts = np.array([0.3, -0.4]), np.array([0.1]), 0.2
    A_ex, B_ex, z_ex = m.discretize(Ts, x, u, method="exact")
    errors = []
    for nd in (1, 2, 4, 6, 8, 12, 20):
        A, B, z = m.discretize(Ts, x, u, method="taylor", order=nd)
        errors.append(max(np.abs(A - A_ex).max(), np.abs(B - B_ex).max(), np.abs(z - z_ex).max()))
    assert all(b < a for a, b in zip(errors, errors[1:-1]))
    assert errors[-1] < 1e-13
    # nd = 1: A = I + Â Ts exactly (8.69)
    A1, _, _ = m.discretize(Ts, x, u, method="taylor", order=1)
    np.testing.assert_allclose(A1, np.eye(2) + m.linearize(x, u)[0] * Ts, rtol=1e-15)


def test_functions_are_cached_and_accept_symbols():
    m = pendulum()
    assert m.function("f") is m.function("f")
    xs = ca.SX.sym("x", 2)
    expr = m.function("f")(xs, ca.DM([0]), ca.DM(m.parameter_vector()))
    assert isinstance(expr, ca.SX)


@pytest.mark.parametrize(
    "call, error, match",
    [
        (lambda m: m.f([0, 0, 0], [0]), DimensionError, "x: expected a vector of length 2"),
        (lambda m: m.f([0, 0], [0, 1]), DimensionError, "u: expected"),
        (lambda m: m.f([np.nan, 0], [0]), NonFiniteError, "x: entries must be finite"),
        (lambda m: m.f([0, 0], [0], {"mass": 1.0}), UnknownNameError, "unknown parameter"),
        (lambda m: m.f([0, 0], [0], {"g": np.inf}), NonFiniteError, "p: entries"),
        (lambda m: m.f([0, 0], [0], [1.0]), DimensionError, "p: expected"),
        (lambda m: m.discretize(-1.0, [0, 0], [0]), ValueError, "Ts"),
        (lambda m: m.discretize(0.1, [0, 0], [0], method="euler"), ValueError, "method"),
        (lambda m: m.discretize(0.1, [0, 0], [0], method="taylor", order=0), ValueError, "order"),
        (lambda m: m.function("rk4", dt=0.1, steps=3), UnknownOptionError, "steps"),
        (lambda m: m.function("hessian"), UnknownNameError, "hessian"),
        (lambda m: m.expression("power", [0, 0], [0]), UnknownNameError, "power"),
        (lambda m: m.f("ab", [0]), TypeError, "x"),
    ],
)
def test_bad_input(call, error, match):
    with pytest.raises(error, match=match):
        call(pendulum())


def test_bad_construction():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    with pytest.raises(DimensionError, match="f: expected 2"):
        Model("m", x, u, ca.vertcat(x[0]))
    with pytest.raises(ValueError, match="identifier"):
        Model("my model", x, u, x)
    with pytest.raises(TypeError, match="pure symbols"):
        Model("m", 2 * x, u, x)
    with pytest.raises(ValueError, match="defaults are required"):
        Model("m", x, u, x, p=ca.SX.sym("p"))
    with pytest.raises(NonFiniteError, match="default"):
        Model("m", x, u, x, p=ca.SX.sym("p"), parameters=[Parameter("k", np.nan)])
    with pytest.raises(ValueError, match="must not depend on the inputs"):
        Model("m", x, u, x, h=u)
    b = ModelBuilder("m")
    b.state("a")
    with pytest.raises(ValueError, match="already declared"):
        b.input("a")
    with pytest.raises(UnknownNameError, match="missing"):
        b.build(f={"b": 0})


def test_fast_function_zero_copy_interface():
    m = pendulum()
    fast = m.fast("jacobian")
    x, u, p = np.array([0.4, -0.2]), np.array([0.5]), m.parameter_vector()
    for buf, val in zip(fast.args, (x, u, p)):
        buf[:] = val
    fast.evaluate()
    A, B = fast.results
    np.testing.assert_allclose(A, m.linearize(x, u)[0])
    assert B.shape == (2, 1)
    with pytest.raises(TypeError, match="expected 3 arguments"):
        fast(x, u)


def test_discretize_of_linear_model_defaults_to_origin():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    m = Model("lin", x, u, ca.mtimes(ca.DM(A), x) + ca.vertcat(0, u))
    Ad, Bd, z = m.discretize(0.1)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * 0.1), rtol=1e-14)
    np.testing.assert_allclose(z, 0)
    np.testing.assert_allclose(Bd, np.linalg.solve(A, (Ad - np.eye(2))) @ [[0], [1]], rtol=1e-12)
