"""HEV driving shaft (thesis 1.2, chapter 7): clutch torques, energy, mode logic, dc gains, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.hev import MODEL_NAMES, ClutchModeLogic, HEVDriveline, HEVParams, mode_changes
from workbench.errors import BoundsError, DimensionError, NonFiniteError, UnknownNameError

TABLE_7_1 = {"J1": 0.25, "J2": 0.2, "k1": 0.5, "k2": 0.5, "tau1": 0.12, "tau2": 0.05, "tau_ax": 0.01,
             "mu_slip": 0.2, "mu_stick": 0.3, "r_a": 0.125, "n_s": 8.0}

finite = st.floats(-200.0, 200.0, allow_nan=False)
positive = st.floats(0.05, 5.0, allow_nan=False)


@pytest.fixture(scope="module")
def hev() -> HEVDriveline:
    return HEVDriveline()


def test_defaults_are_table_7_1_and_bounds_7_1(hev):
    assert hev.params.values() == TABLE_7_1
    np.testing.assert_array_equal(hev.umin, [0.0, -250.0, 0.0])
    np.testing.assert_array_equal(hev.umax, [140.0, 250.0, 3000.0])
    assert hev.model("slip").parameter_defaults["tau_ax"] == 0.01


def _direct_locked_torque(p: HEVParams, T1, T2, w, Tload):
    """Solve (1.5) with the constraint dw1/dt = dw2/dt for (dw1, dw2, Tc): a 3 x 3 linear system."""
    M = np.array([[p.J1, 0.0, 1.0], [0.0, p.J2, -1.0], [1.0, -1.0, 0.0]])
    rhs = np.array([T1 - p.k1 * w, T2 - p.k2 * w - Tload, 0.0])
    return np.linalg.solve(M, rhs)


@settings(max_examples=60, deadline=None)
@given(T1=finite, T2=finite, w=finite, Tload=finite, Fax=st.floats(0.0, 3000.0))
def test_locked_torque_1_9_1_10_against_direct_solution(T1, T2, w, Tload, Fax):
    hev = HEVDriveline()
    dw1, dw2, Tc = _direct_locked_torque(hev.params, T1, T2, w, Tload)
    assert hev.locked_torque_demand(T1, T2, w, Tload=Tload) == pytest.approx(Tc, rel=1e-12, abs=1e-9)
    limit = 0.3 * 0.125 * 8 * Fax
    assert hev.clutch_torque_max(Fax) == pytest.approx(limit)
    assert hev.locked_torque(T1, T2, w, Fax, Tload) == pytest.approx(np.clip(Tc, -limit, limit), abs=1e-9)
    # the locked plant moves both shafts as (1.5) does with that torque; (1.11) with w1 = w2
    xdot = hev.model("plant_lock").f([T1, T2, Fax, w, w], [0.0, 0.0, 0.0], {"Tload": Tload})
    np.testing.assert_allclose(xdot[3:], [dw1, dw2], rtol=1e-12, atol=1e-9)
    y = hev.model("plant_lock").h([T1, T2, Fax, w, w], {"Tload": Tload})
    assert y[2] == pytest.approx(Tc, abs=1e-9) and y[3] == pytest.approx(T2 + Tc, abs=1e-9)  # (1.6)


@settings(max_examples=40, deadline=None)
@given(x=st.lists(finite, min_size=5, max_size=5), Tload=finite)
def test_power_balance_slipping(x, Tload):
    """d/dt of the kinetic energy = motor powers - friction - clutch dissipation - load power (1.5), (1.7)."""
    hev = HEVDriveline()
    T1, T2, Fax, w1, w2 = x
    Fax = abs(Fax)
    s = 1.0 if w1 >= w2 else -1.0
    model = hev.model("plant_slip")
    xdot = model.f([T1, T2, Fax, w1, w2], [0.0, 0.0, 0.0], {"s_slip": s, "Tload": Tload})
    p = hev.params
    dE = p.J1 * w1 * xdot[3] + p.J2 * w2 * xdot[4]
    Tc = hev.clutch_torque_slip(Fax, s)
    dissipated = Tc * (w1 - w2)
    assert dissipated >= 0.0
    expected = T1 * w1 + T2 * w2 - p.k1 * w1**2 - p.k2 * w2**2 - dissipated - Tload * w2
    assert dE == pytest.approx(expected, rel=1e-10, abs=1e-8)


def test_energy_balance_along_a_slipping_simulation(hev):
    """Kinetic energy change over a simulated slipping run equals the integrated power flows."""
    res = hev.simulate([50.0, 20.0, 100.0, 10.0, 300.0], 0.5, 1e-4, u0=[20.0, 100.0, 100.0], Tload=5.0)
    assert set(res.mode) == {"slip-"}
    p = hev.params
    T1, T2, Fax, w1, w2 = res.x.T
    E = 0.5 * p.J1 * w1**2 + 0.5 * p.J2 * w2**2
    power = T1 * w1 + T2 * w2 - p.k1 * w1**2 - p.k2 * w2**2 - hev.mu(-1) * Fax * (w1 - w2) - 5.0 * w2
    integral = np.trapezoid(power, res.t)
    assert E[-1] - E[0] == pytest.approx(integral, rel=1e-5)


def _start_up_scenario(hev, t_open=1.5, tol=1e-3):
    """ICE at rest, EM at 100 rad/s: the clutch closes (lock), later it opens (slip)."""
    u = lambda t: [20.0, 60.0, 600.0 if t < t_open else 0.0]
    return hev.simulate([0.0, 0.0, 0.0, 0.0, 100.0], 3.0, 1e-3, u0=u, tol=tol)


def test_slip_lock_slip_with_bounded_mode_changes(hev):
    res = _start_up_scenario(hev)
    assert res.status == "ok"
    assert mode_changes(res.mode) == 2
    lock = np.flatnonzero(res.mode == "lock")
    assert res.mode[0] == "slip-" and res.mode[-1] == "slip-"
    assert 0.0 < res.t[lock[0]] < 1.5 < res.t[lock[-1]] + 0.05
    np.testing.assert_array_equal(res.x[lock, 3], res.x[lock, 4])  # one DOF while locked
    for k in lock[:-1]:
        demand, limit = hev.clutch_demand(res.x[k])
        assert abs(demand) <= limit
    # momentum is conserved by the speed reset at lock-up
    k = lock[0]
    before = hev.params.J1 * res.x[k - 1, 3] + hev.params.J2 * res.x[k - 1, 4]
    assert (hev.params.J1 + hev.params.J2) * res.x[k, 3] == pytest.approx(before, rel=1e-2)
    # slipping again after lock-up: the EM side runs ahead (Tc_bar < 0)
    assert res.x[-1, 4] > res.x[-1, 3] + 10.0


@pytest.mark.parametrize("tol", [1e-6, 1e-3, 0.5])
def test_lock_up_does_not_depend_on_hitting_the_tolerance_band(hev, tol):
    """A speed crossing within one step also locks (the band may be missed by a coarse step)."""
    res = _start_up_scenario(hev, tol=tol)
    assert mode_changes(res.mode) == 2


def test_no_chattering_when_the_holding_force_fades(hev):
    """Locked clutch whose axial force ramps slowly through the holding limit: it unlocks once."""
    u = lambda t: [60.0, 20.0, max(400.0 - 100.0 * t, 0.0)]
    x0 = [60.0, 20.0, 400.0, 80.0, 80.0]
    res = hev.simulate(x0, 4.0, 1e-3, u0=u, mode="lock")
    assert mode_changes(res.mode) == 1 and res.mode[-1] == "slip+"


def test_no_chattering_with_a_noisy_holding_force(hev):
    """Axial force jittering around the holding limit with a wide speed band (0.5 rad/s): after the
    clutch lets go it must not re-lock while the speeds are still inside the band (it would chatter
    about twenty times here without the arming rule)."""
    T1, T2, w = 60.0, 20.0, 80.0
    F0 = hev.locked_torque_demand(T1, T2, w) / hev.clutch_torque_max(1.0)  # holds exactly Tc_bar
    noise = np.random.default_rng(1).normal(0.0, 0.05 * F0, 4001)
    u = lambda t: [T1, T2, 1.02 * F0 + noise[int(round(t / 1e-3))]]
    res = hev.simulate([T1, T2, 1.02 * F0, w, w], 4.0, 1e-3, u0=u, mode="lock", tol=0.5)
    assert mode_changes(res.mode) == 1 and res.mode[-1] == "slip+"


def test_locked_start_from_unequal_speeds_conserves_momentum(hev):
    res = hev.simulate([10.0, 10.0, 2000.0, 40.0, 60.0], 0.01, 1e-3, u0=[10.0, 10.0, 2000.0], mode="lock")
    assert res.x[0, 3] == res.x[0, 4] == pytest.approx((0.25 * 40.0 + 0.2 * 60.0) / 0.45)
    assert set(res.mode) == {"lock"}


def test_speeds_cross_without_locking_when_the_clutch_is_open(hev):
    """Fax = 0: Tc_max = 0 cannot hold the shafts together; the slip direction flips once."""
    res = hev.simulate([100.0, 0.0, 0.0, 0.0, 50.0], 2.0, 1e-3, u0=[100.0, 0.0, 0.0])
    assert "lock" not in set(res.mode)
    assert mode_changes(res.mode) == 1 and res.mode[-1] == "slip+"


# --- control-oriented models and dc gains -------------------------------------------------------------


def _mu(p: HEVParams, s: float) -> float:
    return p.mu_slip * p.r_a * p.n_s * s


def test_input_matrix_1_14(hev):
    p = hev.params
    for w, s in (([3.0, 1.0], 1.0), ([1.0, 3.0], -1.0)):
        expected = [[1 / p.J1, 0.0, -_mu(p, s) / p.J1], [0.0, 1 / p.J2, _mu(p, s) / p.J2]]
        np.testing.assert_allclose(hev.input_matrix(w), expected, rtol=1e-14)
    assert np.linalg.matrix_rank(hev.input_matrix([3.0, 1.0])) == 2  # strongly input redundant


@settings(max_examples=25, deadline=None)
@given(J1=positive, J2=positive, k1=positive, k2=positive, mu=st.floats(0.05, 0.5), r_a=positive,
       s=st.sampled_from([-1.0, 1.0]))
def test_dc_gains_against_1_16_7_17_7_19(J1, J2, k1, k2, mu, r_a, s):
    hev = HEVDriveline({"J1": J1, "J2": J2, "k1": k1, "k2": k2, "mu_slip": mu, "mu_stick": mu, "r_a": r_a})
    m = _mu(hev.params, s)
    np.testing.assert_allclose(hev.dc_gain("speed", sign=s), [[1 / k1, 0, -m / k1], [0, 1 / k2, m / k2]],
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(hev.dc_gain("slip", sign=s), [[1 / k1, 0, -m / k1], [0, 1, m]],
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(hev.dc_gain("lock"), [[k2 / (k1 + k2), k2 / (k1 + k2)]], rtol=1e-10)


def test_dc_gains_for_table_7_1_and_nullspaces(hev):
    np.testing.assert_allclose(hev.dc_gain("lock"), [[0.5, 0.5]], rtol=1e-13)  # text after (7.19)
    np.testing.assert_allclose(hev.dc_gain("slip", sign=1), [[2.0, 0.0, -0.4], [0.0, 1.0, 0.2]], rtol=1e-13)
    for kind, sign, shape in (("slip", 1, (3, 1)), ("slip", -1, (3, 1)), ("speed", 1, (3, 1)), ("lock", None, (2, 1))):
        N = hev.dc_gain_nullspace(kind, sign=sign)
        assert N.shape == shape  # weak input redundancy: N_r(P*) != 0
        np.testing.assert_allclose(hev.dc_gain(kind, sign=sign) @ N, 0.0, atol=1e-13)
        np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-13)


def test_slip_dc_gain_is_the_simulated_steady_state(hev):
    """Steady state of the simulated plant (1.5)-(1.12) under constant commands equals P*_slip u."""
    u = np.array([100.0, 10.0, 100.0])  # steady speeds w1 = 160 > w2 = 60: slipping, s = +1
    res = hev.simulate([0.0, 0.0, 0.0, 100.0, 0.0], 12.0, 1e-3, u0=u)
    assert set(res.mode) == {"slip+"}
    w1, Teff = res.y[-1, 0], res.y[-1, 3]
    np.testing.assert_allclose([w1, Teff], hev.dc_gain("slip", sign=1) @ u, rtol=1e-6)


def test_lock_dc_gain_is_the_simulated_steady_state(hev):
    u = np.array([30.0, 10.0, 2000.0])
    res = hev.simulate([0.0, 0.0, 2000.0, 10.0, 10.0], 12.0, 1e-3, u0=u, mode="lock")
    assert set(res.mode) == {"lock"}
    Teff = res.y[-1, 3]
    assert Teff == pytest.approx((hev.dc_gain("lock") @ u[:2])[0], rel=1e-6)
    # and the control-oriented model (7.18) reproduces the plant's Teff
    lock = hev.model("lock")
    T1, T2, _, w, _ = res.x[-1]
    assert lock.h([T1, T2, w])[0] == pytest.approx(Teff, rel=1e-12)


def test_virtual_model_7_3_with_factorization_7_2_equals_1_14(hev, rng):
    p = hev.params
    for _ in range(5):
        w = rng.normal(size=2) * 50
        u = rng.normal(size=3) * 100
        s = np.sign(w[0] - w[1])
        B = np.array([[1.0, 0.0, -_mu(p, s)], [0.0, 1.0, _mu(p, s)]])
        np.testing.assert_allclose(hev.model("virtual").f(w, B @ u), hev.model("speed").f(w, u), rtol=1e-12)
        x = np.concatenate([[u[0], u[1], u[2]], w])
        np.testing.assert_allclose(hev.model("speed_actuators").f(x, np.zeros(3))[3:], hev.model("speed").f(w, u),
                                   rtol=1e-12)


def test_lock_model_output_matrix_7_18b(hev):
    p = hev.params
    J = p.J1 + p.J2
    np.testing.assert_allclose(hev.model("lock").output_matrix(),
                               [[p.J2 / J, 1 - p.J1 / J, (p.k2 * p.J1 - p.k1 * p.J2) / J]], rtol=1e-13)
    A, B = hev.model("lock").linearize(np.zeros(3), np.zeros(2))
    np.testing.assert_allclose(A, [[-1 / p.tau1, 0, 0], [0, -1 / p.tau2, 0], [1 / J, 1 / J, -(p.k1 + p.k2) / J]],
                               rtol=1e-13)
    np.testing.assert_allclose(B, [[1 / p.tau1, 0], [0, 1 / p.tau2], [0, 0]], rtol=1e-13)


def test_every_model_builds_and_is_input_affine(hev):
    for name in MODEL_NAMES:
        assert hev.model(name).is_input_affine()


# --- bad input --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("override", "error"), [
    ({"J1": -0.25}, ValueError), ({"J2": 0.0}, ValueError), ({"tau1": 0.0}, ValueError),
    ({"tau_ax": -1.0}, ValueError), ({"k1": -0.1}, ValueError), ({"J1": float("nan")}, NonFiniteError),
    ({"umin": (0.0, 300.0, 0.0)}, BoundsError), ({"umax": (140.0, 250.0)}, DimensionError),
    ({"mu_stick": 0.1}, ValueError), ({"inertia": 1.0}, UnknownNameError), ({"J1": "heavy"}, TypeError),
])
def test_parameters_out_of_range_are_rejected(override, error):
    with pytest.raises(error):
        HEVDriveline(override)


def test_bad_states_inputs_and_names(hev):
    with pytest.raises(DimensionError):
        hev.input_matrix([1.0, 2.0, 3.0])
    with pytest.raises(NonFiniteError):
        hev.input_matrix([1.0, np.nan])
    with pytest.raises(DimensionError):
        hev.simulate([0.0, 0.0, 0.0, 0.0], 0.1, 1e-3)
    with pytest.raises(NonFiniteError):
        hev.simulate([0.0] * 5, 0.1, 1e-3, u0=[np.inf, 0.0, 0.0])
    with pytest.raises(NonFiniteError):
        hev.simulate([0.0] * 5, 0.1, 1e-3, u0=lambda t: [0.0, np.nan, 0.0])
    with pytest.raises(DimensionError):
        hev.model("slip").f(np.zeros(4), np.zeros(3))
    with pytest.raises(UnknownNameError):
        hev.model("hybrid")
    with pytest.raises(UnknownNameError):
        hev.dc_gain("open")
    with pytest.raises(TypeError):
        hev.dc_gain("slip")
    with pytest.raises(TypeError):
        hev.dc_gain("lock", sign=1)
    with pytest.raises(ValueError):
        hev.dc_gain("slip", sign=2)
    with pytest.raises(ValueError):
        ClutchModeLogic(hev, tol=0.0)
    with pytest.raises(UnknownNameError):
        ClutchModeLogic(hev)(0.0, np.zeros(5), np.zeros(3), "open")


def test_commands_are_saturated_to_7_1(hev):
    res = hev.simulate([0.0] * 5, 0.01, 1e-3, u0=[500.0, -500.0, -10.0])
    np.testing.assert_array_equal(res.u[0], [140.0, -250.0, 0.0])


# --- code generation ---------------------------------------------------------------------------------


def test_codegen_round_trip(tmp_path, rng):
    """`workbench codegen hev`: the compiled (1.14) matches the symbolic model; its C client prints B_u1(w)."""
    import subprocess

    import casadi as ca

    from workbench.cli import main
    from workbench.codegen import generate_model_code, load_model

    hev = HEVDriveline()
    model = load_model("hev")
    assert model.name == "hev_speed" and model.nx == 2 and model.nu == 3
    assert main(["codegen", "hev", "--out", str(tmp_path)]) == 0
    compiled = ca.external("hev_f", str(tmp_path / "hev.so"))
    for _ in range(5):
        x, u = rng.normal(size=2) * 50, rng.normal(size=3) * 100
        out = np.asarray(compiled(x, u, model.parameter_vector())).ravel()
        np.testing.assert_allclose(out, model.f(x, u), rtol=1e-14, atol=1e-12)
    for w in ([50.0, 80.0], [80.0, 50.0]):
        printed = subprocess.run([str(tmp_path / "hev_client"), *map(str, w)], capture_output=True,
                                 text=True, check=True).stdout
        B = np.array([[float(v) for v in line.split()] for line in printed.strip().splitlines()])
        np.testing.assert_allclose(B, hev.input_matrix(w), rtol=1e-15)
    # the actuated slipping model (7.16) generates and verifies the same way
    result = generate_model_code(hev.model("slip"), tmp_path / "slip")
    assert all(err <= 1e-12 for err in result.max_relative_error.values())


def test_compiled_simulation_matches(hev):
    """simulate(compiled=True) (the RK4 step as generated C) reproduces the hybrid run."""
    a = _start_up_scenario(hev)
    b = hev.simulate([0.0, 0.0, 0.0, 0.0, 100.0], 3.0, 1e-3, u0=lambda t: [20.0, 60.0, 600.0 if t < 1.5 else 0.0],
                     compiled=True)
    assert list(a.mode) == list(b.mode)
    np.testing.assert_allclose(b.x, a.x, rtol=1e-12, atol=1e-9)
