"""Electromagnetic clutch actuator (appendix C): maps, springs, equilibria, current dynamics, stops."""

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from problems.clutch import ClutchActuator, ClutchParams, SplineTable
from workbench.errors import DimensionError, NonFiniteError, UnknownNameError


@functools.cache
def _default_clutch() -> ClutchActuator:
    return ClutchActuator()


@pytest.fixture(scope="module")
def clutch() -> ClutchActuator:
    return _default_clutch()


def test_documented_figures_of_the_thesis(clutch):
    p = clutch.params
    assert clutch.resistance == pytest.approx(0.51)  # at 25 C (C.5.1)
    hot = ClutchActuator({"T_coil": 42.0})
    assert hot.resistance == pytest.approx(0.51 * (1 + p.alpha_R * 17.0))
    assert clutch.model.f([0.0, 0.0, 1.0], [0.51])[2] == pytest.approx(0.0, abs=1e-12)  # u = R i at rest
    assert hot.model.f([0.0, 0.0, 1.0], [0.51], {"T_coil": 42.0})[2] < 0.0
    assert p.air_gap == pytest.approx(2.66e-3) and p.s_kp == pytest.approx(1.75e-3) and p.u_max == 10.0
    assert 0.0 < clutch.s2_max - p.s_kp < 0.25e-3  # elasticity region below a quarter millimetre
    assert p.F1_pl >= 2000.0 and p.F1_pl / clutch.spring_force(p.s_kp) > 50  # preload of several kN


def test_tables_reproduce_the_closed_form_circuit(clutch):
    """The bspline tables interpolate the synthetic circuit; off-grid error small."""
    s, i = np.meshgrid(np.linspace(0.0, clutch.params.s1_max, 37), np.linspace(-25.0, 25.0, 41), indexing="ij")
    psi, L, Fm = clutch.circuit(s, i)
    np.testing.assert_allclose(clutch.inductance(s, i), L, rtol=3e-3)
    np.testing.assert_allclose(clutch.magnetic_force(s, i), Fm, rtol=1e-2, atol=1.0)
    np.testing.assert_allclose(clutch.flux(s, i), psi, rtol=3e-3, atol=1e-6)
    # the casadi.interpolant variant samples the same circuit
    other = ClutchActuator(lut="interpolant")
    np.testing.assert_allclose(other.inductance(s, i), L, rtol=3e-3)
    np.testing.assert_allclose(other.magnetic_force(s, i), Fm, rtol=1e-2, atol=1.0)


def test_interpolant_variant_is_the_same_model(clutch, rng):
    """lut="interpolant" (casadi.interpolant bspline tables) agrees with the default within table accuracy."""
    other = ClutchActuator(lut="interpolant").model
    for _ in range(10):
        x = np.array([rng.uniform(0.0, 2.2e-3), rng.uniform(-0.1, 0.1), rng.uniform(1.0, 20.0)])
        u = [rng.uniform(-10.0, 10.0)]
        np.testing.assert_allclose(other.f(x, u), clutch.model.f(x, u), rtol=2e-2, atol=1e-6)
        np.testing.assert_allclose(other.h(x), clutch.model.h(x), rtol=1e-12)
    with pytest.raises(ValueError):
        ClutchActuator(lut="polynomial")


def test_spline_table_is_the_natural_tensor_product_spline(rng):
    """On separable data the table equals the product of SciPy's natural cubic splines, and hits the nodes."""
    x, y = np.linspace(0.0, 2.0, 9), np.linspace(-1.0, 3.0, 7)
    fx, fy = np.sin(2 * x) + x, np.exp(-y) * y
    table = SplineTable("t", x, y, np.outer(fx, fy))
    sx, sy = CubicSpline(x, fx, bc_type="natural"), CubicSpline(y, fy, bc_type="natural")
    for a, b in zip(rng.uniform(0, 2, 30), rng.uniform(-1, 3, 30)):
        assert float(table(a, b)) == pytest.approx(sx(a) * sy(b), rel=1e-10, abs=1e-12)
    for j, k in ((0, 0), (3, 5), (8, 6)):
        assert float(table(x[j], y[k])) == pytest.approx(fx[j] * fy[k], rel=1e-12, abs=1e-14)
    stacked = SplineTable("t2", x, y, np.stack([np.outer(fx, fy), -3.0 * np.outer(fx, fy)]))
    np.testing.assert_allclose(np.asarray(stacked(0.7, 1.1)).ravel(), np.array([1.0, -3.0]) * (sx(0.7) * sy(1.1)),
                               rtol=1e-10)
    with pytest.raises(ValueError):
        SplineTable("t", np.r_[0.0, 1.0, 3.0, 4.0], y, np.zeros((4, 7)))
    with pytest.raises(DimensionError):
        SplineTable("t", x, y, np.zeros((7, 9)))


def test_maps_are_monotone_and_saturate(clutch):
    s, i = np.meshgrid(np.linspace(0.0, clutch.params.s1_max, 60), np.linspace(0.25, 25.0, 100), indexing="ij")
    Fm = clutch.magnetic_force(s, i)
    L = clutch.inductance(s, i)
    dL_ds, dL_di = clutch.inductance_derivatives(s, i)
    assert np.all(np.diff(Fm, axis=1) > 0)  # grows with the current
    assert np.all(np.diff(Fm, axis=0) > 0)  # grows as the air gap closes
    assert np.all(np.diff(L, axis=1) < 0)  # (C.50): decreasing in i
    assert np.all(np.diff(L, axis=0) > 0)  # larger for a smaller gap
    assert np.all(dL_di < 0) and np.all(dL_ds > 0)  # (C.51)
    assert np.all(L + dL_di * i > 0)  # L~ (C.17) > 0: (C.13c) well defined
    # saturation: the last 5 A add far less force than the first 5 A above the knee
    top = clutch.magnetic_force(clutch.params.s1_max, [15.0, 20.0, 25.0])
    assert top[2] - top[1] < 0.5 * (top[1] - top[0])
    # even in the current (force ~ flux^2, inductance of |i|)
    np.testing.assert_allclose(clutch.magnetic_force(s, -i), Fm, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(clutch.inductance(s, -i), L, rtol=1e-9)


def test_spring_and_axial_force_pieces(clutch):
    p = clutch.params
    s2 = clutch.s2_max
    eps = 1e-9
    assert clutch.spring_force(0.0) == pytest.approx(p.F2_pl)  # return spring preload
    jump = abs(clutch.spring_force(s2 - eps) - clutch.spring_force(s2 + eps))
    assert jump <= 2 * eps * p.k_el * 1.001  # continuous: no more than the steepest slope allows
    assert clutch.spring_force(s2 + eps) == pytest.approx(p.F1_pl, rel=1e-6)  # main spring preload at s2_max
    assert clutch.axial_force([p.s_kp - eps, 0.0, 0.0]) == 0.0  # (C.18) before the kiss point
    s = 0.5 * (p.s_kp + s2)
    assert clutch.axial_force([s, 0.0, 0.0]) == pytest.approx(p.k_el * (s - p.s_kp))  # Fel in case 2
    jump = abs(clutch.axial_force([s2 - eps, 0.0, 0.0]) - clutch.axial_force([s2 + eps, 0.0, 0.0]))
    assert jump <= 2 * eps * p.k_el * 1.001
    # case 3 (C.19): main spring + damping - return spring at the plate position
    x = [2.1e-3, 0.01, 5.0]
    expected = p.F1_pl + p.k1 * (2.1e-3 - s2) + p.d1 * 0.01 - (p.F2_pl + p.k2 * s2)
    assert clutch.axial_force(x) == pytest.approx(expected)
    # piecewise mass and damping (C.14), (C.16): the same net force accelerates m1 + m2 before, m1 after
    m = clutch.model
    below = m.f([s2 - 1e-6, 0.0, 0.0], [0.0])[1] * (p.m1 + p.m2)
    assert below == pytest.approx(-clutch.spring_force(s2 - 1e-6) + clutch.magnetic_force(s2 - 1e-6, 0.0), rel=1e-9)
    above = m.f([s2 + 1e-6, 0.0, 0.0], [0.0])[1] * p.m1
    assert above == pytest.approx(-clutch.spring_force(s2 + 1e-6), rel=1e-9)


@pytest.mark.parametrize("s1", [0.5e-3, 1.5e-3, 1.78e-3, 1.82e-3, 1.87e-3, 2.2e-3, 2.3e-3])
def test_static_equilibria_magnetic_force_equals_spring_force(clutch, s1):
    i, u = clutch.equilibrium(s1)
    assert u == pytest.approx(clutch.resistance * i)
    x = [s1, 0.0, i]
    assert clutch.model.expression("Fm", x, [u]) == pytest.approx(clutch.model.expression("Fsp", x, [u]), rel=1e-9)
    np.testing.assert_allclose(clutch.model.f(x, [u]), 0.0, atol=1e-6)
    assert abs(u) <= clutch.params.u_max


def test_elasticity_region_equilibrium_is_reached_from_a_perturbation(clutch):
    """Inside the stiff region the equilibrium is stable: the simulation settles where Fm = Fsp."""
    s1 = 1.82e-3
    i, u = clutch.equilibrium(s1)
    res = clutch.simulate([s1 + 5e-6, 0.0, i], 0.25, 1e-4, u0=[u])
    assert res.status == "ok" and set(res.mode) == {"free"}
    assert np.max(np.abs(res.x[:, 0] - s1)) <= 5.1e-6  # never leaves the neighbourhood
    assert res.x[-1, 0] == pytest.approx(s1, abs=1e-7) and abs(res.x[-1, 1]) < 1e-5
    assert res.x[-1, 2] == pytest.approx(i, rel=1e-3)
    assert res.y[-1, 1] == pytest.approx(clutch.params.k_el * (s1 - clutch.params.s_kp), rel=1e-3)


def test_current_dynamics_c3_against_finite_differences_of_the_flux(clutch, rng):
    """Pointwise: dPsi/dt along the model's (ds1, di) equals u - R i (C.1)."""
    m = clutch.model
    for _ in range(20):
        x = np.array([rng.uniform(0.1e-3, 2.2e-3), rng.uniform(-0.2, 0.2), rng.uniform(-20.0, 20.0)])
        u = rng.uniform(-10.0, 10.0)
        xdot = m.f(x, [u])
        h = 1e-7
        dpsi = (clutch.flux(x[0] + h * xdot[0], x[2] + h * xdot[2])
                - clutch.flux(x[0] - h * xdot[0], x[2] - h * xdot[2])) / (2 * h)
        assert dpsi == pytest.approx(u - clutch.resistance * x[2], rel=1e-5, abs=1e-5)


def test_voltage_balance_along_a_closing_simulation(clutch):
    """Along a simulated closing stroke, u = R i + dPsi/dt with dPsi/dt from central differences."""
    res = clutch.simulate([0.0, 0.0, 0.0], 0.06, 2e-5, u0=[10.0])
    free = res.mode == "free"
    psi = clutch.flux(res.x[:, 0], res.x[:, 2])
    dpsi = (psi[2:] - psi[:-2]) / (res.t[2:] - res.t[:-2])
    inner = free[2:] & free[1:-1] & free[:-2]
    assert inner.sum() > 1000 and np.ptp(res.x[inner.nonzero()[0] + 1, 0]) > 1e-3  # the armature moved
    residual = 10.0 - clutch.resistance * res.x[1:-1, 2] - dpsi
    assert np.max(np.abs(residual[inner])) < 1e-3 * 10.0


def test_stops_are_respected(clutch):
    p = clutch.params
    low = clutch.simulate([0.0, 0.0, 0.0], 0.2, 1e-4, u0=[1.0])  # too weak for the return spring preload
    assert np.all(low.x[:, 0] == 0.0) and set(low.mode) == {"stop1"}
    high = clutch.simulate([0.0, 0.0, 0.0], 0.4, 1e-4, u0=[25.0])  # saturated to 10 V
    np.testing.assert_array_equal(high.u[:, 0], 10.0)
    assert high.x[:, 0].min() >= 0.0 and high.x[:, 0].max() <= p.s1_max
    assert high.mode[-1] == "stop2" and high.x[-1, 0] == p.s1_max and high.x[-1, 1] == 0.0
    # held at stop 2 by a current below the one needed inside the elasticity region
    assert clutch.equilibrium(p.s1_max)[0] < clutch.equilibrium(clutch.s2_max)[0]
    # and released: with u = -10 V the current decays and the return spring opens the clutch
    release = clutch.simulate(high.x[-1], 0.4, 1e-4, u0=lambda t: [-10.0 if t < 0.02 else 0.0])
    assert release.mode[-1] == "stop1" and release.x[:, 0].max() <= p.s1_max


@settings(max_examples=10, deadline=None)
@given(s0=st.floats(0.0, 2.3e-3), v0=st.floats(-0.2, 0.2), i0=st.floats(-20.0, 20.0),
       volts=st.lists(st.floats(-15.0, 15.0), min_size=4, max_size=4))
def test_stops_hold_for_any_voltage_sequence(s0, v0, i0, volts):
    clutch = _default_clutch()
    u = lambda t: [volts[min(int(t / 0.01), 3)]]
    res = clutch.simulate([s0, v0, i0], 0.04, 1e-4, u0=u)
    assert res.status == "ok"
    assert res.x[:, 0].min() >= 0.0 and res.x[:, 0].max() <= clutch.params.s1_max
    assert np.all(np.abs(res.u) <= clutch.params.u_max)


def test_input_matrix_is_one_over_the_differential_inductance(clutch):
    """(C.20): input-affine with b(x) = [0, 0, 1 / L~(x1, x3)]."""
    x = [1e-3, 0.0, 2.0]
    B = clutch.model.input_matrix(x)
    L_tilde = float(clutch.maps(x[0], x[2])[5])
    np.testing.assert_allclose(B, [[0.0], [0.0], [1.0 / L_tilde]], rtol=1e-12)


@pytest.mark.parametrize(("override", "error"), [
    ({"m1": -0.35}, ValueError), ({"m2": 0.0}, ValueError), ({"R25": 0.0}, ValueError),
    ({"d1": -1.0}, ValueError), ({"s_kp": 2.5e-3}, ValueError), ({"F1_pl": 1e5}, ValueError),
    ({"T_coil": -400.0}, ValueError), ({"B_sat": float("inf")}, NonFiniteError),
    ({"grid_positions": 2}, ValueError), ({"mass": 1.0}, UnknownNameError), ({"m1": None}, TypeError),
])
def test_parameters_out_of_range_are_rejected(override, error):
    with pytest.raises(error):
        ClutchParams(**override) if "mass" not in override else ClutchActuator(override)


def test_bad_states_and_inputs(clutch):
    with pytest.raises(DimensionError):
        clutch.model.f([0.0, 0.0], [1.0])
    with pytest.raises(DimensionError):
        clutch.simulate([0.0, 0.0], 0.01, 1e-4)
    with pytest.raises(NonFiniteError):
        clutch.simulate([0.0, 0.0, 0.0], 0.01, 1e-4, u0=[np.nan])
    with pytest.raises(NonFiniteError):
        clutch.magnetic_force(np.inf, 1.0)
    with pytest.raises(ValueError):
        clutch.equilibrium(3e-3)
    with pytest.raises(TypeError):
        ClutchActuator([1.0])


# --- code generation ---------------------------------------------------------------------------------


def _check_generated_clutch(model, out_dir, rng):
    import subprocess

    import casadi as ca

    compiled = ca.external("clutch_f", str(out_dir / "clutch.so"))
    for _ in range(5):
        x = np.array([rng.uniform(0.0, 2.3e-3), rng.uniform(-0.1, 0.1), rng.uniform(-15.0, 15.0)])
        u = np.array([rng.uniform(-10.0, 10.0)])
        out = np.asarray(compiled(x, u, model.parameter_vector())).ravel()
        np.testing.assert_allclose(out, model.f(x, u), rtol=1e-13, atol=1e-9)
    x = np.array([1.8e-3, 0.01, 7.5])
    printed = subprocess.run([str(out_dir / "clutch_client"), *(f"{v:.17g}" for v in x)], capture_output=True,
                             text=True, check=True).stdout
    B = np.array([[float(v) for v in line.split()] for line in printed.strip().splitlines()])
    np.testing.assert_allclose(B, model.input_matrix(x), rtol=1e-14)


def test_codegen_round_trip_small_tables(tmp_path, rng):
    """The generated C of (C.13) (coarse tables: same code path, quick to compile) matches the model."""
    from workbench.codegen import generate_model_code

    model = ClutchActuator({"grid_positions": 6, "grid_currents": 7}).model
    result = generate_model_code(model, tmp_path)
    assert "clutch_input_matrix" in result.functions
    assert all(err <= 1e-12 for err in result.max_relative_error.values())
    _check_generated_clutch(model, tmp_path, rng)


@pytest.mark.slow
def test_codegen_cli_default_clutch(tmp_path, rng):
    """`workbench codegen clutch` with the default tables (a few MB of C: tens of seconds to compile)."""
    from workbench.cli import main
    from workbench.codegen import load_model

    assert main(["codegen", "clutch", "--out", str(tmp_path)]) == 0
    _check_generated_clutch(load_model("clutch"), tmp_path, rng)
