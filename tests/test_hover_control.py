"""The hover's CA-based attitude control (section 8.3): measurement, Super-Twisting, input mappings, loop."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import lfilter

from problems.hover import Hover
from problems.hover_control import (
    DEFAULT_GAINS,
    DerivativeFilter,
    EncoderMeasurement,
    HoverCAController,
    SuperTwistingController,
    SuperTwistingGains,
    allocation_bounds,
    closed_loop,
    nullspace_correction,
    quantize,
)
from workbench.errors import BoundsError, UnknownNameError

CONTROL = Hover(variant="small_angle_drift")
PHI_E, THETA_E = CONTROL.equilibrium


class PseudoInverse:
    """Minimum-norm allocator u = B^+ v clipped to the box it was last given (an independent reference)."""

    def __init__(self, umin, umax, sign=1.0):
        self.umin, self.umax, self.sign, self.B, self.calls = umin, umax, sign, None, []

    def __call__(self, v, B=None, umin=None, umax=None):
        if B is not None:
            self.B = B
        if umin is not None:
            self.umin, self.umax = umin, umax
        self.calls.append((np.array(v), self.umin, self.umax))
        return SimpleNamespace(u=np.clip(self.sign * np.linalg.pinv(self.B) @ v, self.umin, self.umax))


def sine(amplitude_deg=(3.0, 3.0, 6.0), period=6.0):
    A, w = np.radians(amplitude_deg), 2 * np.pi / period
    base = np.array([PHI_E, THETA_E, 0.0])

    def reference(t):
        s, c = np.sin(w * t)[:, None], np.cos(w * t)[:, None]
        return base + A * s, A * w * c, -A * w * w * s
    return reference


def test_quantize_is_the_nearest_count():
    step = 2 * math.pi / 8192
    x = np.random.default_rng(0).uniform(-1, 1, 1000)
    q = quantize(x, step)
    assert np.abs(q - x).max() <= step / 2 + 1e-15
    np.testing.assert_allclose(np.round(q / step), q / step, atol=1e-9)
    np.testing.assert_array_equal(quantize(q, step), q)


def test_derivative_filter_matches_its_transfer_function():
    Ts, p = 1e-3, 0.95
    x = np.random.default_rng(1).standard_normal(400).cumsum() * 1e-3
    filt = DerivativeFilter(1, Ts, p)
    filt.reset([0.0])
    ours = np.array([filt([xi])[0] for xi in x])
    # D(z) = 0.05 (z - 1) / ((z - 0.95) Ts z) = (0.05/Ts)(z^-1 - z^-2) / (1 - 0.95 z^-1)
    reference = lfilter([0.0, (1 - p) / Ts, -(1 - p) / Ts], [1.0, -p], x)
    np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-12)


def test_derivative_filter_ramp_closed_form():
    Ts, p, slope = 1e-3, 0.95, 0.7
    filt = DerivativeFilter(2, Ts, p)
    k = np.arange(200)
    ramp = slope * Ts * k
    out = np.array([filt([r, -r])[0] for r in ramp])
    expected = np.where(k >= 1, slope * (1 - p ** np.maximum(k - 1, 0)), 0.0)
    np.testing.assert_allclose(out, expected, rtol=1e-10, atol=1e-12)


def test_encoder_measurement_quantises_and_starts_at_rest():
    meas = EncoderMeasurement()
    x0 = np.array([0.1, -0.2, 0.3, 5.0, 5.0, 5.0])
    meas.reset(x0)
    x_hat = meas(x0)
    np.testing.assert_allclose(x_hat[:3], quantize(x0[:3], meas.step))
    np.testing.assert_array_equal(x_hat[3:], 0.0)   # true rates are not measured


def test_super_twisting_step_is_the_control_law():
    gains = SuperTwistingGains((2.0, 3.0, 4.0), (0.5, 0.6, 0.7), (0.1, 0.2, 0.3))
    sta = SuperTwistingController(gains, 1e-3, CONTROL)
    sta.w = np.array([0.01, -0.02, 0.03])
    x = np.array([PHI_E + 0.02, THETA_E - 0.01, 0.05, 0.1, -0.2, 0.05])
    r, dr, ddr = np.array([PHI_E, THETA_E, 0.1]), np.array([0.05, 0.0, -0.1]), np.array([0.0, 0.3, 0.0])
    v = sta(x, r, dr, ddr)
    c, lam, al = (np.array(getattr(gains, n)) for n in ("c", "lam", "alpha"))
    s = (dr - x[3:]) + c * (r - x[:3])                                          # (8.32a)
    a2 = CONTROL.drift(x)                                                      # (8.26)
    expected = ddr + c * dr - c * x[3:] - a2 + lam * np.sqrt(np.abs(s)) * np.sign(s) - np.array([0.01, -0.02, 0.03])
    np.testing.assert_allclose(v, expected, rtol=1e-12)                         # (8.34)-(8.36)
    np.testing.assert_allclose(sta.w, [0.01, -0.02, 0.03] - 1e-3 * al * np.sign(s))  # (8.33b)


def test_gains_are_validated():
    with pytest.raises(ValueError, match="lam"):
        SuperTwistingGains(lam=(1.0, -1.0, 1.0))
    assert len(DEFAULT_GAINS.c) == 3


def test_allocation_bounds():
    lo, hi = allocation_bounds("offset", 1.5)                                   # (8.37)
    np.testing.assert_allclose(lo, -2.25)
    np.testing.assert_allclose(hi, 16 - 2.25)
    lo, hi = allocation_bounds("symmetric_nullspace", 1.5)                      # (8.47)-(8.48)
    np.testing.assert_allclose(-lo, hi)
    with pytest.raises(BoundsError, match="u0"):
        allocation_bounds("offset", 5.0)
    with pytest.raises(UnknownNameError):
        allocation_bounds("magic", 1.5)


def test_nullspace_correction_keeps_the_moment_and_sets_the_thrust():
    B = CONTROL.input_matrix(np.array([0.1, 0.2, 0.3, 0, 0, 0]))
    n = CONTROL.nullspace
    u_hat = np.array([3.0, 6.0, 2.0, 5.0])
    u, x = nullspace_correction(u_hat, n, thrust=4 * 1.5**2)
    np.testing.assert_allclose(B @ u, B @ u_hat, atol=1e-14)                    # (8.43)
    assert math.isclose(u.sum(), 9.0) and x != 0                                 # (8.44)
    u, x = nullspace_correction(np.array([0.0, 16.0, 0.0, 16.0]), n, thrust=4 * 1.5**2)
    assert x == 0.0 and u.sum() == 32.0                                          # (8.46): would leave the box


def test_traditional_allocation_is_the_square_system():
    ctl = HoverCAController(None, mapping="traditional", u0=1.5, measurement=False)
    B2 = Hover(variant="small_angle").input_matrix(np.zeros(6))
    v = np.array([0.1, -0.05, 0.02])
    u, *_ = ctl._allocate(v, CONTROL.input_matrix(CONTROL.x_equilibrium))
    np.testing.assert_allclose(np.vstack([B2, np.ones(4)]) @ u, [*v, 9.0], atol=1e-12)   # (8.50)


def test_symmetric_mapping_gives_the_allocator_a_symmetric_box():
    lo, hi = allocation_bounds("symmetric_nullspace", 2.0)
    alloc = PseudoInverse(lo, hi)
    ctl = HoverCAController(alloc, mapping="symmetric_nullspace", u0=2.0, measurement=False)
    B = CONTROL.input_matrix(CONTROL.x_equilibrium)
    v = np.array([0.2, 0.1, 0.05])
    u, *_ = ctl._allocate(v, B)
    v_sent, umin, umax = alloc.calls[-1]
    np.testing.assert_allclose(umin, -umax)
    np.testing.assert_allclose(v_sent, v, atol=1e-12)    # the shift (8.48) lies in the nullspace (D.2)
    np.testing.assert_allclose(B @ u, v, atol=1e-12)
    assert math.isclose(u.sum(), 16.0)                   # thrust corrected (8.44): 4 u0^2
    # a large demand: the correction would leave the box, so x = 0 (8.46) and u = u' - Delta u = u' + 8
    v = np.array([2.0, -1.0, 0.3])
    u, *_ = ctl._allocate(v, B)
    u_prime = np.clip(np.linalg.pinv(B) @ v, -8.0, 8.0)
    assert (u_prime < -4).any()
    np.testing.assert_allclose(u, u_prime + 8.0, atol=1e-12)


@pytest.fixture(scope="module")
def plant():
    return Hover()


@pytest.mark.parametrize("measured, tolerance_deg", [(False, 0.2), (True, 0.3)])
def test_closed_loop_with_an_exact_allocator_tracks(plant, measured, tolerance_deg):
    lo, hi = allocation_bounds("offset", 2.0)
    ctl = HoverCAController(PseudoInverse(lo, hi), mapping="offset", u0=2.0, measurement=None if measured else False)
    log = closed_loop(ctl, sine(), 2.5, plant=plant)
    err = np.degrees(np.abs(log.x[:, :3] - log.reference)).mean(axis=0)
    assert not log.diverged and log.fallbacks == 0
    assert err.max() < tolerance_deg, err
    assert np.isfinite(log.U).all() and log.U.min() >= 0 and log.U.max() <= 4


def test_garbage_allocator_never_sends_nan_or_out_of_range_voltages(plant):
    rng = np.random.default_rng(3)

    def garbage(v, B=None, umin=None, umax=None):
        u = rng.normal(0, 100, 4)
        if rng.random() < 0.3:
            u[rng.integers(4)] = np.nan
        return SimpleNamespace(u=u)

    ctl = HoverCAController(garbage, mapping="offset", u0=1.5)
    log = closed_loop(ctl, sine(), 0.5, plant=plant)
    assert log.fallbacks > 0
    assert np.isfinite(log.U).all() and log.U.min() >= 0.0 and log.U.max() <= 4.0


def test_a_wrong_sign_allocator_diverges_and_says_so(plant):
    lo, hi = allocation_bounds("offset", 1.5)
    ctl = HoverCAController(PseudoInverse(lo, hi, sign=-1.0), mapping="offset", u0=1.5)
    log = closed_loop(ctl, sine(), 20.0, plant=plant)
    assert log.diverged and log.diverged_at < 20.0
    assert np.isfinite(log.U).all()


def test_informed_allocation_compensates_a_weak_rotor(plant):
    """With the column scaled, the faulty plant receives exactly v (B diag(eta) U^2 = v) when unsaturated."""
    eta = np.array([1.0, 0.5, 1.0, 1.0])
    lo, hi = allocation_bounds("offset", 2.0)
    ctl = HoverCAController(PseudoInverse(lo, hi), mapping="offset", u0=2.0, measurement=False)
    ctl.set_actuator_health(eta, informed="scale")
    x = CONTROL.x_equilibrium + np.array([0.02, -0.01, 0.05, 0, 0, 0])
    v = np.array([0.1, -0.05, 0.03])
    u, *_ = ctl._allocate(v, CONTROL.input_matrix(x))
    np.testing.assert_allclose((CONTROL.input_matrix(x) * eta) @ u, v, atol=1e-12)
    step = ctl(x, x[:3], np.zeros(3), np.zeros(3))     # the step reports the moment on B diag(eta)
    np.testing.assert_allclose(step.achieved, (CONTROL.input_matrix(x) * eta) @ step.U**2, atol=1e-12)
    ctl.set_actuator_health(np.array([1.0, 0.0, 1.0, 1.0]), informed="bounds")
    ctl._allocate(v, CONTROL.input_matrix(x))
    umin, umax = ctl.allocator.calls[-1][1:]
    assert umin[1] == umax[1] == -4.0 and umax[0] == 12.0   # the failed rotor is held at 0 V


def test_bad_arguments():
    with pytest.raises(TypeError, match="allocator"):
        HoverCAController(None, mapping="offset")
    with pytest.raises(UnknownNameError):
        HoverCAController(None, mapping="magic")
    ctl = HoverCAController(None, mapping="traditional")
    with pytest.raises(ValueError, match="traditional"):
        ctl.set_actuator_health([1, 1, 0.5, 1])
