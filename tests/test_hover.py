"""The 3-DOF hover (chapter 8, appendix D): structure, equilibrium, B_u(x), linearisation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.hover import TABLE_8_5, VARIANTS, Hover, kinetic_energy, potential_energy
from workbench.errors import DimensionError, NonFiniteError, UnknownNameError
from workbench.simulate import Rollout, simulate

HOVERS = {v: Hover(variant=v) for v in VARIANTS}
SMALL_WITH_FULL_PARAMETERS = Hover(params="full", variant="small_angle")
angles = st.floats(-np.pi / 4 + 1e-3, np.pi / 4 - 1e-3)
rates = st.floats(-5, 5)
state = st.tuples(angles, angles, st.floats(-4, 4), rates, rates, rates).map(np.array)


def bu_d1(x, P):
    """B_u(x) of (D.1b)-(D.1c), typed from the thesis."""
    c1, s1, t2, se2 = np.cos(x[0]), np.sin(x[0]), np.tan(x[1]), 1 / np.cos(x[1])
    kx, ky, kz = P["k_phi"] / P["Jx"], P["k_theta"] / P["Jy"], P["k_psi"] / P["Jz"]
    return np.array([
        [(kz * c1 + ky * s1) * t2, kx - kz * c1 * t2, (kz * c1 - ky * s1) * t2, -kx - kz * c1 * t2],
        [ky * c1 - kz * s1, kz * s1, -ky * c1 - kz * s1, kz * s1],
        [se2 * (kz * c1 + ky * s1), -kz * c1 * se2, se2 * (kz * c1 - ky * s1), -kz * c1 * se2],
    ])


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("u0", [0.0, 1.5, 2.0])
def test_equilibrium_is_a_fixed_point(variant, u0):
    hv = HOVERS[variant]
    np.testing.assert_allclose(hv.f(hv.x_equilibrium, np.full(4, u0**2)), 0, atol=1e-15)
    assert hv.equilibrium == (-0.05997, 0.15064)
    # and not a fixed point elsewhere: the test can fail
    assert np.abs(hv.f(hv.x_equilibrium + [0.05, 0, 0, 0, 0, 0], np.full(4, u0**2))).max() > 1e-3


@settings(max_examples=60, deadline=None)
@given(state)
def test_input_matrix_nullspace_is_ones(x):
    for hv in HOVERS.values():
        Bu = hv.input_matrix(x)
        assert Bu.shape == (3, 4)
        np.testing.assert_allclose(Bu @ np.ones(4), 0, atol=1e-14)
        assert np.linalg.matrix_rank(Bu) == 3  # so the nullspace is exactly span(1) (D.2)


@settings(max_examples=40, deadline=None)
@given(state)
def test_lagrange_input_matrix_equals_appendix_d1(x):
    for variant in ("full", "small_angle_drift"):
        hv = HOVERS[variant]
        np.testing.assert_allclose(hv.input_matrix(x), bu_d1(x, hv.params), rtol=1e-12, atol=1e-14)


def test_small_angle_input_matrix_is_constant_825():
    hv = HOVERS["small_angle"]
    P = hv.params
    kx, ky, kz = P["k_phi"] / P["Jx"], P["k_theta"] / P["Jy"], P["k_psi"] / P["Jz"]
    expected = np.array([[0, kx, 0, -kx], [ky, 0, -ky, 0], [kz, -kz, kz, -kz]])
    for x in ([0.3, -0.2, 1, 0, 0, 0], [0, 0, 0, 1, 2, 3]):
        np.testing.assert_allclose(hv.input_matrix(x), expected, rtol=1e-15)


def test_small_angle_drift_table_8_1():
    hv = HOVERS["small_angle"]
    P = hv.params
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    Jx, Jy, Jz = P["Jx"], P["Jy"], P["Jz"]
    se_p, se_t = 1 / np.cos(P["phi_e"]), 1 / np.cos(P["theta_e"])
    expected = [
        (Jx + Jy - Jz) / Jx * x[4] * x[5] - P["d_phi1"] / Jx * np.exp(-P["d_phi0"] * 0.4) * 0.4
        + P["mgz"] * se_p / Jx * np.sin(P["phi_e"] - 0.1),
        (Jz - Jy - Jx) / Jy * x[3] * x[5] - P["d_theta1"] / Jy * np.exp(-P["d_theta0"] * 0.5) * -0.5
        + P["mgz"] * se_p * se_t / Jy * np.sin(P["theta_e"] + 0.2),
        (Jx - Jy + Jz) / Jz * x[3] * x[4]
        - (P["d_psi2_pos"] / Jz + P["d_psi1"] / Jz * np.exp(-P["d_psi0"] * 0.6)) * 0.6,
    ]
    np.testing.assert_allclose(hv.drift(x), expected, rtol=1e-13)


@settings(max_examples=40, deadline=None)
@given(st.floats(-3, 3), rates, rates, rates, st.lists(st.floats(0, 16), min_size=4, max_size=4))
def test_small_angle_equals_full_at_zero_angles(psi, r1, r2, r3, u):
    """Same parameters: equal values and rate/input derivatives at phi = theta = 0 (module docstring)."""
    full, small = HOVERS["full"], SMALL_WITH_FULL_PARAMETERS
    x, u = np.array([0, 0, psi, r1, r2, r3]), np.array(u)
    np.testing.assert_allclose(small.f(x, u), full.f(x, u), rtol=1e-11, atol=1e-12)
    A_f, B_f = full.model.linearize(x, u)
    A_s, B_s = small.model.linearize(x, u)
    np.testing.assert_allclose(A_s[:, 2:], A_f[:, 2:], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(B_s, B_f, rtol=1e-12, atol=1e-14)


def test_small_angle_gravity_slopes():
    """At rest and without input: the roll gravity slope agrees, pitch differs by sec(phi_e) (8.26)."""
    full, small = HOVERS["full"], SMALL_WITH_FULL_PARAMETERS
    A_f, _ = full.model.linearize(np.zeros(6), np.zeros(4))
    A_s, _ = small.model.linearize(np.zeros(6), np.zeros(4))
    assert A_s[3, 0] == pytest.approx(A_f[3, 0], rel=1e-12)
    assert A_s[4, 1] / A_f[4, 1] == pytest.approx(1 / np.cos(full.params["phi_e"]), rel=1e-12)


def test_yaw_friction_is_direction_dependent():
    hv = HOVERS["full"]
    P = hv.params
    w = 0.5
    x_pos, x_neg = np.array([0, 0, 0, 0, 0, w]), np.array([0, 0, 0, 0, 0, -w])
    stribeck = P["d_psi1"] * np.exp(-P["d_psi0"] * w)
    # at phi = theta = 0 the mass matrix is diag(J), so the yaw row is the friction alone
    base = hv.f(np.zeros(6), np.zeros(4))[5]
    assert hv.f(x_pos, np.zeros(4))[5] - base == pytest.approx(-(P["d_psi2_pos"] + stribeck) * w / P["Jz"], rel=1e-12)
    assert hv.f(x_neg, np.zeros(4))[5] - base == pytest.approx((P["d_psi2_neg"] + stribeck) * w / P["Jz"], rel=1e-12)


def test_linearisation_with_voltage_inputs_858():
    hv = HOVERS["full"]
    xe = hv.x_equilibrium
    A, B, C = hv.linearize_at_equilibrium(1.5)
    np.testing.assert_allclose(C, np.hstack([np.eye(3), np.zeros((3, 3))]))
    np.testing.assert_allclose(A[:3], np.hstack([np.zeros((3, 3)), np.eye(3)]))
    np.testing.assert_allclose(B[:3], 0)
    # B_u of (8.56) for voltages: d(B_u(x) U^2)/dU = 2 u0 B_u(x_e): proportional to u0 (D.2 text)
    np.testing.assert_allclose(B[3:], 2 * 1.5 * hv.input_matrix(xe), rtol=1e-14)
    np.testing.assert_allclose(hv.linearize_at_equilibrium(2.0)[1], B * 2.0 / 1.5, rtol=1e-14)
    # A does not depend on u0 because B_u(x) [1 1 1 1]' = 0 for every x
    np.testing.assert_allclose(hv.linearize_at_equilibrium(3.0)[0], A, rtol=1e-13, atol=1e-15)
    # A against central differences of f (friction kinks excluded: rates of +-1e-7 stay in one branch)
    h = 1e-6
    for j in range(3):
        e = np.zeros(6)
        e[j] = h
        fd = (hv.f(xe + e, np.full(4, 2.25)) - hv.f(xe - e, np.full(4, 2.25))) / (2 * h)
        np.testing.assert_allclose(A[:, j], fd, rtol=1e-6, atol=1e-8)


def test_body_jacobian_matches_rotation_kinematics():
    """omega_b from (8.7) equals the skew part of R' dR/dt (8.5)-(8.6)."""
    import casadi as ca

    from problems.hover import body_jacobian

    def R(q):
        phi, th, psi = q
        Rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        Ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
        return Rz @ Ry @ Rx

    q, dq, h = np.array([0.3, -0.4, 1.1]), np.array([0.7, -0.2, 0.5]), 1e-6
    Omega = R(q).T @ (R(q + h * dq) - R(q - h * dq)) / (2 * h)
    omega = np.array([Omega[2, 1], Omega[0, 2], Omega[1, 0]])
    np.testing.assert_allclose(np.asarray(ca.DM(body_jacobian(ca.DM(q)))) @ dq, omega, rtol=1e-8)
    # (8.11) written out
    qs, dqs = ca.SX.sym("q", 3), ca.SX.sym("dq", 3)
    Jx, Jy, Jz = 0.3, 0.2, 0.4
    T = float(ca.Function("T", [qs, dqs], [kinetic_energy(qs, dqs, Jx, Jy, Jz)])(q, dq))
    p_, t_ = q[0], q[1]
    T811 = 0.5 * (Jx * (dq[0] - np.sin(t_) * dq[2]) ** 2
                  + Jy * (np.cos(p_) * dq[1] + np.cos(t_) * np.sin(p_) * dq[2]) ** 2
                  + Jz * (np.sin(p_) * dq[1] - np.cos(t_) * np.cos(p_) * dq[2]) ** 2)
    assert T == pytest.approx(T811, rel=1e-14)
    # the potential (8.16) has a critical point at (phi_e, theta_e) (8.15)
    Vf = ca.Function("V", [qs], [ca.gradient(potential_energy(qs, 0.44, -0.06, 0.15), qs)])
    np.testing.assert_allclose(np.asarray(Vf([-0.06, 0.15, 2.0])).ravel(), 0, atol=1e-15)


def test_energy_is_conserved_without_friction_and_input():
    frictionless = Hover(params={n: 0.0 for n in ("d_phi1", "d_theta1", "d_psi1", "d_psi2_pos", "d_psi2_neg")})
    m = frictionless.model
    x0 = np.array([0.4, -0.3, 0.2, 0.5, -0.8, 1.2])
    res = simulate(m, x0, t_end=5.0, dt=1e-3, u0=np.zeros(4))
    energy = np.array([m.expression("energy", x, np.zeros(4))[0] for x in res.x[::50]])
    assert np.ptp(energy) < 1e-9 * abs(energy[0])
    assert np.ptp(res.x[:, 0]) > 0.3  # it does move
    # with friction, energy is dissipated
    damped = simulate(HOVERS["full"].model, x0, t_end=5.0, dt=1e-3, u0=np.zeros(4))
    e_end = HOVERS["full"].model.expression("energy", damped.x[-1], np.zeros(4))[0]
    assert e_end < energy[0] - 0.05


def test_unactuated_hover_returns_to_equilibrium():
    hv = HOVERS["full"]
    roll = Rollout(hv.model, dt=1e-3, n_samples=40000)
    X, _ = roll(hv.x_equilibrium + [0.3, -0.25, 0, 0, 0, 0], np.zeros((40000, 4)))
    np.testing.assert_allclose(X[-1, :2], hv.equilibrium, atol=2e-3)


def test_thrust_and_hover_voltage():
    assert Hover.thrust([1, 2, 3, 4], kf=0.5) == pytest.approx(5.0)
    u0 = Hover.hover_voltage(9.0, kf=0.25)
    assert Hover.thrust(np.full(4, u0**2), kf=0.25) == pytest.approx(9.0)
    with pytest.raises(ValueError, match="kf"):
        Hover.hover_voltage(1.0, kf=0.0)


def test_parameter_columns():
    assert Hover(variant="small_angle").params["Jx"] == TABLE_8_5["small_angle"]["Jx"]
    assert Hover().params["Jx"] == TABLE_8_5["full"]["Jx"]
    assert Hover(params={"Jx": 0.5}).model.parameter_defaults["Jx"] == 0.5


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: Hover(params={"mass": 1.0}), UnknownNameError, "unknown hover parameter"),
        (lambda: Hover(params={"Jx": np.nan}), NonFiniteError, "Jx"),
        (lambda: Hover(params="linear"), UnknownNameError, "Table 8.5 column"),
        (lambda: Hover(variant="linear"), UnknownNameError, "variant"),
        (lambda: HOVERS["full"].input_matrix(np.zeros(5)), DimensionError, "x: expected a vector of length 6"),
        (lambda: HOVERS["full"].linearize(np.zeros(6), np.zeros(3)), DimensionError, "u: expected"),
        (lambda: HOVERS["full"].linearize(np.full(6, np.inf), np.zeros(4)), NonFiniteError, "x"),
    ],
)
def test_bad_input(make, error, match):
    with pytest.raises(error, match=match):
        make()


@settings(max_examples=30, deadline=None)
@given(state, st.lists(st.floats(0, 16), min_size=4, max_size=4))
def test_input_affine_structure_824(x, u):
    """f(x, u) = [x456; a(x) + B_u(x) u] (8.24) for every variant."""
    u = np.array(u)
    for hv in HOVERS.values():
        f = hv.f(x, u)
        np.testing.assert_allclose(f[:3], x[3:])
        np.testing.assert_allclose(f[3:], hv.drift(x) + hv.input_matrix(x) @ u, rtol=1e-12, atol=1e-12)
