"""Position controllers of the clutch actuator (appendix C.2-C.3): reference, force-map inversion, feedback
linearisation, flatness-based feedforward, PID, actuator limits; the plant's wear and force-error parameters."""

import functools

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from problems.clutch import WEAR_KISS_POINTS, ClutchActuator
from problems.clutch_control import (
    ApproachReference,
    FeedbackLinearization,
    FlatnessBasedController,
    PIDController,
    closed_loop,
    invert_force_table,
    transition,
)
from workbench.errors import DimensionError

MARGIN = 50e-6  # targets 50 um before the kiss point, as in the study


@functools.cache
def _clutch(s_kp: float = WEAR_KISS_POINTS["moderate"], Fm_scale: float = 1.0) -> ClutchActuator:
    return ClutchActuator({"s_kp": s_kp, "Fm_scale": Fm_scale})


def _reference(case: str = "moderate", **kwargs) -> ApproachReference:
    return ApproachReference(WEAR_KISS_POINTS[case] - MARGIN, **kwargs)


# --- plant additions: wear cases, force error, mechanics ------------------------------------------


def test_force_scale_and_mechanics_of_the_plant():
    nominal, strong = _clutch(), _clutch(Fm_scale=1.25)
    x, u = [1.2e-3, 0.01, 3.0], [2.0]
    Fm = float(nominal.magnetic_force(x[0], x[2]))
    assert strong.model.expression("Fm", x, u) == pytest.approx(1.25 * Fm, rel=1e-12)
    assert nominal.model.expression("Fm", x, u) == pytest.approx(Fm, rel=1e-12)
    # the stronger magnet holds the same position with less current: sqrt(1.25) less at small currents
    assert strong.equilibrium(1.0e-3)[0] < nominal.equilibrium(1.0e-3)[0] / 1.1
    Fsp, slope, m, d = (float(v) for v in nominal.mechanics(1.2e-3))
    p = nominal.params
    assert Fsp == pytest.approx(float(nominal.spring_force(1.2e-3)))
    assert slope == pytest.approx(p.k2) and m == pytest.approx(p.m1 + p.m2) and d == pytest.approx(p.d2)
    Fsp3, slope3, m3, d3 = (float(v) for v in nominal.mechanics(2.2e-3))  # beyond s2_max: case 3
    assert slope3 == pytest.approx(p.k1) and m3 == pytest.approx(p.m1) and d3 == pytest.approx(p.d1)
    for s_kp in WEAR_KISS_POINTS.values():
        assert _clutch(s_kp).s2_max < _clutch(s_kp).params.s1_max
    with pytest.raises(ValueError):
        ClutchActuator({"Fm_scale": 0.0})


# --- reference (C.39) ------------------------------------------------------------------------------


def test_transition_c39_boundary_conditions_and_derivatives():
    T, z0, zT = 0.1, 0.2e-3, 1.7e-3
    ends = transition(np.array([0.0, T]), z0, zT, T)
    np.testing.assert_allclose(ends[:, 0], [z0, zT], rtol=1e-14)
    np.testing.assert_allclose(ends[:, 1:], 0.0, atol=1e-12)  # 3 times continuously differentiable
    t, h = np.linspace(0.005, 0.095, 19), 1e-6
    for order in range(3):  # each derivative is the central difference of the one below
        fd = (transition(t + h, z0, zT, T)[:, order] - transition(t - h, z0, zT, T)[:, order]) / (2 * h)
        np.testing.assert_allclose(fd, transition(t, z0, zT, T)[:, order + 1], rtol=1e-6, atol=1e-9)
    assert np.all(np.diff(transition(np.linspace(0, T, 200), z0, zT, T)[:, 0]) > 0)
    assert transition(T / 2, z0, zT, T)[0] == pytest.approx((z0 + zT) / 2, rel=1e-12)  # odd symmetry


def test_approach_reference_phases():
    ref = ApproachReference(1.7e-3, delay=0.01)
    assert ref.duration == pytest.approx(0.29)
    assert ref(0.005) == 0.0 and ref(0.11) == pytest.approx(1.7e-3) and ref(0.15) == pytest.approx(1.7e-3)
    assert ref(0.29) == pytest.approx(0.0, abs=1e-15) and ref(0.24) == pytest.approx(1.7e-3 / 2, rel=1e-12)
    assert ref.active(0.0) and ref.active(0.289) and not ref.active(0.29)
    with pytest.raises(ValueError):
        ApproachReference(-1e-3)
    with pytest.raises(ValueError):
        ApproachReference(1e-3, start=2e-3)
    with pytest.raises(ValueError):
        ApproachReference(1e-3, delay=-0.1)


# --- force-map inversion (C.33)-(C.37) ------------------------------------------------------------


def test_force_table_inversion_is_exact_on_a_bilinear_table():
    positions, currents = np.linspace(0.0, 1.0, 5), np.linspace(0.0, 4.0, 9)
    forces = np.outer(1.0 + positions, currents)  # linear in each argument: linear interpolation is exact
    x1, i = np.array([0.1, 0.37, 0.8, 0.99]), np.array([0.3, 1.7, 2.2, 3.9])
    np.testing.assert_allclose(invert_force_table(positions, currents, forces, x1, (1.0 + x1) * i), i, rtol=1e-12)


def test_flatness_current_reference_inverts_the_force_map():
    """x3,ref of (C.33)-(C.37) against a root finder on the model's force map."""
    clutch = _clutch()
    controller = FlatnessBasedController(clutch, _reference())
    plan = controller.plan
    picks = np.linspace(0, plan["t"].size - 1, 12).astype(int)
    for k in picks:
        s, F = plan["x1"][k], plan["Fm"][k]
        exact = scipy.optimize.brentq(lambda i, s=s, F=F: float(clutch.magnetic_force(s, i)) - F, 0.0, 20.0,
                                      xtol=1e-12)
        assert plan["x3"][k] == pytest.approx(exact, rel=2e-4, abs=1e-4)
    # the preload enters filtered: the demanded force starts near zero, and holding the target it is
    # the spring force there (C.32) with the filter settled
    assert plan["Fm"][0] < 0.05 * clutch.params.F2_pl
    hold = np.argmin(np.abs(plan["t"] - 0.14))
    assert plan["Fm"][hold] == pytest.approx(float(clutch.spring_force(controller.reference.target)), rel=1e-9)


# --- feedback linearisation (C.21)-(C.29) ---------------------------------------------------------


def test_compensation_makes_the_third_derivative_of_the_position_equal_v(rng):
    """Independent check of (C.21): with u = u~(x, v), d3x1/dt3 = (d f2/dx) f(x, u) = v (model Jacobian)."""
    clutch = _clutch()
    controller = FeedbackLinearization(clutch, _reference())
    model = clutch.model
    for _ in range(25):
        x = np.array([rng.uniform(0.2e-3, 1.65e-3), rng.uniform(-0.05, 0.05), rng.uniform(0.3, 6.0)])
        x[2] *= rng.choice([-1.0, 1.0])  # the mirrored form (C.29) for negative currents too
        v = rng.uniform(-3e4, 3e4)
        u = float(controller.compensation(x, [v])[0])
        A, _ = model.linearize(x, [u])
        jerk = A[1] @ model.f(x, [u])
        assert jerk == pytest.approx(v, rel=1e-6, abs=1e-6 * 3e4)


def test_compensation_at_rest_on_stop_1_ignores_the_preload():
    """(C.23): resting on stop 1 with Fm below the return spring, v = 0 only holds the current (u = R i)."""
    clutch = _clutch()
    controller = FeedbackLinearization(clutch, _reference())
    held = clutch.resistance * 0.5
    assert float(controller.compensation([0.0, 0.0, 0.5], [0.0])[0]) == pytest.approx(held, rel=1e-9)
    # off the stop the model's acceleration (Fm - Fsp) / m < 0 enters through the damping: less voltage
    assert float(controller.compensation([0.1e-3, 0.0, 0.5], [0.0])[0]) < held - 0.05


def _linear_closed_loop(controller, reference, t, x0):
    """(C.24) / (C.25) as a continuous linear system driven by r(t)."""
    c = controller.coefficients
    if controller.variant == 1:
        A = np.array([[0, 1, 0], [0, 0, 1], [-c[2], -c[1], -c[0]]])
        B = np.array([[0], [0], [c[2]]])
    else:
        A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [-c[2], -c[1], -c[0], c[3]], [-1, 0, 0, 0]])
        B = np.array([[0], [0], [0], [1]])
    C = np.eye(A.shape[0])[:1]
    r = np.array([reference(tk) for tk in t])
    _, y, _ = scipy.signal.lsim((A, B, C, np.zeros((1, 1))), r, t, X0=x0)
    return y


@pytest.mark.parametrize("variant", [1, 2])
def test_feedback_linearisation_closed_loop_equals_the_designed_linear_dynamics(variant):
    """Perfect model, away from the stops: the sampled loop follows the linear dynamics (C.24)/(C.25)."""
    clutch = _clutch()
    start = 0.8e-3
    reference = ApproachReference(1.5e-3, start=start, approach=0.05, hold=0.03, retract=0.05)
    poles = (-200.0,) * (2 + variant)  # slower than the defaults: the difference quotient stays accurate
    controller = FeedbackLinearization(clutch, reference, variant=variant, poles=poles)
    i0, _ = clutch.equilibrium(start)
    x_linear0 = [start, 0.0, 0.0]
    if variant == 2:  # the integrator state that holds the start position
        controller.integral = controller.coefficients[2] * start / controller.coefficients[3]
        x_linear0.append(controller.integral)
    res = closed_loop(clutch, controller, x0=[start, 0.0, i0], t_end=reference.duration)
    assert res.status == "ok" and np.all(np.abs(res.log["duty"]) < 1.0)  # no saturation: the design holds
    expected = _linear_closed_loop(controller, reference, res.t, x_linear0)
    assert np.max(np.abs(res.x[:, 0] - expected)) < 0.005 * (1.5e-3 - start)
    # and the designed dynamics lag the reference: the comparison is not trivially r itself
    assert np.max(np.abs(expected - [reference(tk) for tk in res.t])) > 0.05 * (1.5e-3 - start)


# --- flatness-based control (C.30)-(C.40) ---------------------------------------------------------


def test_flatness_feedforward_alone_reproduces_the_reference_on_the_nominal_plant():
    """Without feedback, the feedforward tracks the approach (the preload built during a short delay)."""
    clutch = _clutch()
    reference = _reference(delay=0.03)
    controller = FlatnessBasedController(clutch, reference, kp=0.0, kd=0.0, u_sat=0.0, feedforward_dt=1e-4)
    res = closed_loop(clutch, controller, t_end=reference.delay + reference.approach)
    assert res.status == "ok"
    approach = res.log["t"] >= reference.delay
    assert np.max(np.abs(res.log["error"][approach])) < 0.005 * reference.target
    # a 10 % force error on the plant is not tracked without feedback
    wrong = closed_loop(_clutch(Fm_scale=1.1), FlatnessBasedController(clutch, reference, kp=0.0, kd=0.0, u_sat=0.0,
                                                                        feedforward_dt=1e-4),
                        t_end=reference.delay + reference.approach)
    assert np.max(np.abs(wrong.log["error"])) > 0.05 * reference.target


def test_flatness_saturation_c40():
    controller = FlatnessBasedController(_clutch(), _reference(), u_sat=0.5, band=20e-6)
    assert controller.saturation(10e-6) == pytest.approx(0.25)
    assert controller.saturation(-1e-3) == -0.5 and controller.saturation(30e-6) == 0.5


# --- all controllers: limits, nominal accuracy ----------------------------------------------------


def _controllers(model, reference):
    return {"PID": PIDController(model, reference), "FBL 1": FeedbackLinearization(model, reference, variant=1),
            "FBL 2": FeedbackLinearization(model, reference, variant=2),
            "flatness": FlatnessBasedController(model, reference)}


@pytest.mark.parametrize("Fm_scale", [1.0, 1.25])
def test_every_command_stays_within_the_supply_voltage(Fm_scale):
    model, reference = _clutch(), _reference()
    for name, controller in _controllers(model, reference).items():
        res = closed_loop(_clutch(Fm_scale=Fm_scale), controller)
        assert res.status == "ok", name
        assert np.all(np.abs(res.u) <= model.params.u_max), name
        assert np.all(np.abs(res.log["duty"]) <= 1.0), name
        demand = res.log["u_demand"]
        np.testing.assert_allclose(res.log["duty"] * model.params.u_max, np.clip(demand, -10.0, 10.0))
        assert np.all(res.u[res.t >= reference.duration] == 0.0), name  # switched off back at stop 1
    # a state far from the reference gets a saturated, not an unbounded, command
    for controller in _controllers(model, reference).values():
        u, log = controller(0.05, np.array([2.2e-3, -0.3, 15.0]))
        assert abs(u[0]) <= model.params.u_max and abs(log["duty"]) <= 1.0


def test_model_based_controllers_track_the_nominal_plant():
    model, reference = _clutch(), _reference()
    rms = {}
    for name, controller in _controllers(model, reference).items():
        res = closed_loop(model, controller)
        rms[name] = float(np.sqrt(np.mean(res.log["error"] ** 2)))
        assert res.x[:, 0].max() < model.params.s_kp, name  # no contact at the kiss point
    assert rms["flatness"] < 5e-6
    assert rms["FBL 1"] < rms["FBL 2"]  # the integrating variant responds more slowly (C.3)


def test_pid_is_tuned_at_moderate_wear():
    """The tuning rule of PIDController: no single gain change of +-20 % lowers the RMS tracking error at
    moderate wear by more than 1 % while keeping the armature 25 um from the kiss point and the demand
    inside the supply limit (the tuning's constraints); the tuned PID approaches as fast as the
    feedback linearisation does (its RMS error is below variant 1's)."""
    model, reference = _clutch(), _reference()
    base = PIDController(model, reference)
    gains = {"kp": base.kp, "ki": base.ki, "kd": base.kd}
    clearance = model.params.s_kp - 25e-6

    def run(**changed):
        res = closed_loop(model, PIDController(model, reference, **(gains | changed)))
        error = res.log["error"][res.log["t"] < reference.duration]
        feasible = res.x[:, 0].max() <= clearance and np.all(np.abs(res.log["u_demand"]) < model.params.u_max)
        return float(np.sqrt(np.mean(error**2))), feasible

    nominal, feasible = run()
    assert feasible
    for name, value in gains.items():
        for factor in (0.8, 1.2):
            objective, feasible = run(**{name: factor * value})
            assert objective > 0.99 * nominal or not feasible, (name, factor)
    fbl = closed_loop(model, FeedbackLinearization(model, reference, variant=1))
    assert nominal < np.sqrt(np.mean(fbl.log["error"][fbl.log["t"] < reference.duration] ** 2))


def test_bad_arguments_are_rejected():
    model, reference = _clutch(), _reference()
    with pytest.raises(ValueError):
        FeedbackLinearization(model, reference, variant=3)
    with pytest.raises(DimensionError):
        FeedbackLinearization(model, reference, variant=2, poles=[-100.0] * 3)
    with pytest.raises(ValueError):
        FeedbackLinearization(model, reference, poles=[-100.0, -100.0, 5.0])
    with pytest.raises(TypeError):
        PIDController(model.model, reference)
    with pytest.raises(TypeError):
        PIDController(model, lambda t: 0.0)
    with pytest.raises(ValueError):
        PIDController(model, reference, kp=-1.0)
    with pytest.raises(ValueError):
        FlatnessBasedController(model, reference, band=0.0)
    with pytest.raises(DimensionError):
        PIDController(model, reference)(0.0, [0.0, 0.0])
