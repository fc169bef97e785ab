"""Chapter 7's start-up controllers against closed forms of the thesis and closed-loop runs of the plant."""

from __future__ import annotations

import numpy as np
import pytest

from problems.hev import HEVDriveline, mode_changes
from problems.hev_control import (
    DynamicAllocatorParams,
    DynamicStartupController,
    SpeedReference,
    SpeedStartupController,
    SpeedStateController,
    StartupWeights,
    TorqueReference,
    lock_force,
    startup_nullspace,
    synchronising_force,
    virtual_input_matrix,
)
from solvers.direct import da_nullspace, nullspace_modification
from solvers.dynamic import NullspaceAllocator
from solvers.pinv import wpinv
from workbench.allocation import AllocationProblem

DL = HEVDriveline()
P = DL.params


def wpinv_allocate(B, v, W, lo, hi):
    return wpinv(AllocationProblem(B, lo, hi), v, W=W).u


def da_allocate(B, v, W, lo, hi):
    return da_nullspace(AllocationProblem(B, lo, hi), v, W=W, line_search=0.9).u


def test_state_controller_places_the_thesis_eigenvalues_and_tracks_steps():
    law = SpeedStateController.design(P)
    np.testing.assert_allclose(law.closed_loop_poles, [-13.0, -10.0], atol=1e-12)
    np.testing.assert_allclose(law.K, np.diag([10 * P.J1 - P.k1, 13 * P.J2 - P.k2]), atol=1e-12)  # (7.5)
    # (7.6): the dc gain from r to w of the closed loop is the identity
    dc = -np.linalg.solve(law.A - law.Bv @ law.K, law.Bv @ law.V)
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-12)
    other = SpeedStateController.design(P, poles=(-5.0, -7.0))
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(other.A - other.Bv @ other.K).real), [-7.0, -5.0])
    with pytest.raises(ValueError, match="poles"):
        SpeedStateController.design(P, poles=(-1.0, 2.0))


def test_locked_closed_loop_is_the_reduced_one_of_appendix_b():
    """(B.3): with r1 = r2 = r and w1 = w2 = w, (7.4) gives w' = -(k1 + k2 + k11 + k22)/(J1 + J2) (w - r)."""
    law = SpeedStateController.design(P)
    k11, k22 = np.diag(law.K)
    for w, r in ((80.0, 100.0), (120.0, 100.0), (0.0, 50.0)):
        v = law([w, w], [r, r])
        rate = (v.sum() - (P.k1 + P.k2) * w) / (P.J1 + P.J2)  # (7.12a) with T1 + T2 = v1 + v2 (7.13)
        assert rate == pytest.approx(-(P.k1 + P.k2 + k11 + k22) / (P.J1 + P.J2) * (w - r), rel=1e-12)


def test_weighting_7_7_and_table_7_2():
    W = StartupWeights()
    np.testing.assert_allclose(W.matrix(0.0, 100.0, 0.5, 1.0), np.diag([np.exp(10.0), 5.0, 1000.0]))
    np.testing.assert_allclose(W.matrix(100.0, 100.0, 1.0, 1.0), np.diag([1.0, 5.0, 1000.0 - 999.9]))
    with pytest.raises(ValueError, match="c32"):
        StartupWeights(c31=1.0, c32=2.0)


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_nullspace_modification_is_invisible_to_the_dc_gain_7_17(sign):
    """B_dc (7.17) times the modification u - u_DA is zero, for DA on B of (7.2) and W of (7.7)."""
    rng = np.random.default_rng(3)
    P_slip = DL.dc_gain("slip", sign=sign)
    B = virtual_input_matrix(DL, 0.0 if sign < 0 else 2.0, 1.0)
    prob = AllocationProblem(B, DL.umin, DL.umax)
    moved = 0
    for _ in range(40):
        v = rng.uniform([-50, -200], [200, 200])
        W = StartupWeights().matrix(rng.uniform(0, 100), 100.0, rng.uniform(0, 2), 1.0)
        res = da_nullspace(prob, v, W=W, line_search=0.9)
        step = res.u - res.info["u_da"]
        moved += np.linalg.norm(step) > 1e-6
        np.testing.assert_allclose(P_slip @ step, 0.0, atol=1e-9)
        np.testing.assert_allclose(B @ step, 0.0, atol=1e-9)
        assert prob.box_violation(res.u) == 0.0
    assert moved > 5  # the modification did act (DA's u is often a vertex, where it cannot)


def test_line_search_alpha_is_feasible_and_within_one_factor_of_the_exact_one():
    rng = np.random.default_rng(5)
    N = np.array([[1.0], [-1.0]])
    lo, hi = DL.umin[:2], DL.umax[:2]
    shortened = 0
    for _ in range(200):
        u0 = rng.uniform(lo, hi)
        W = np.diag(rng.uniform(0.1, 10, 2))
        u_exact, a_exact, x = nullspace_modification(u0, N, W, lo, hi)
        u_ls, a_ls, _ = nullspace_modification(u0, N, W, lo, hi, line_search=0.9)
        assert np.all(u_ls >= lo) and np.all(u_ls <= hi)
        if a_exact >= 1e-3:
            assert 0.9 * a_exact - 1e-12 <= a_ls <= a_exact + 1e-12
        else:
            assert a_ls <= a_exact  # the search stops below 1e-3: alpha = 0 or the last feasible factor
        assert np.sum(u_ls - u0) == pytest.approx(0.0, abs=1e-9)  # (7.15) keeps T1 + T2: Nr([1 1])
        shortened += a_exact < 1
    assert shortened > 20
    with pytest.raises(ValueError, match="line_search"):
        nullspace_modification(u0, N, W, lo, hi, line_search=1.5)


def _run(allocate, accel=0.0, t_end=2.3):
    ref = SpeedReference(accel=accel)
    ctrl = SpeedStartupController(DL, allocate, nullspace_modification, ref)
    raw = []

    def recording(t, x):
        u, info = ctrl(t, x)
        raw.append(u)
        return u, info

    x0 = [0.0, float(ref.demand(0.0, P)), 0.0, 0.0, ref.omega2]
    return DL.simulate(x0, t_end, 1e-3, controller=recording), np.array(raw)


@pytest.mark.parametrize("allocate", [wpinv_allocate, da_allocate], ids=["wpinv", "modified-da"])
def test_speed_startup_locks_once_inside_the_limits(allocate):
    res, raw = _run(allocate, accel=20.0, t_end=2.1)
    assert res.status == "ok" and np.isfinite(res.x).all() and np.isfinite(res.y).all()
    assert np.all(raw >= DL.umin) and np.all(raw <= DL.umax)
    modes = list(res.mode)
    assert modes[-1] == "lock" and mode_changes(modes) <= 2  # at most one slip-direction change, one lock
    k = modes.index("lock")
    assert 1.5 < res.t[k] < 2.0  # the thesis: about 1.8 s
    teff = res.y[:, list(res.output_names).index("Teff")]
    assert abs(teff[k] - teff[k - 1]) < 0.5  # N m: the lock-up phase matches the slip torque to (1.9)
    # before Tstart the EM alone drives: no clutch force, (almost) no ICE torque
    before = res.t < 1.0
    assert np.all(raw[before][:, 0] < 0.01) and np.all(raw[before][:, 2] == 0.0)


@pytest.mark.parametrize("slip, torques", [(0.5, (80.0, 20.0)), (-0.5, (20.0, 80.0)), (2.0, (60.0, 40.0))],
                         ids=["ice-ahead-pushes", "ice-behind-pulled", "wide-slip"])
def test_synchronising_force_locks_without_a_step_of_teff(slip, torques):
    """Where the clutch must close the slip (Tc_bar (1.9) of the slip's sign), it does so within about
    sync_time sqrt|slip|, and the slip torque (1.7) meets the locked torque at the lock: Teff (1.6) steps
    by J1 J2 / (J1 + J2) times the relative acceleration there, which vanishes with the slip."""
    x0 = np.array([*torques, 0.0, 100.0 + slip, 100.0])
    demand = DL.locked_torque_demand(*torques, x0[3], x0[4])
    assert np.sign(demand) == np.sign(slip)
    x0[2] = abs(demand) / (P.mu_slip * P.friction_radius)  # slipping at the locked torque: no closing yet

    def controller(t, x):
        if x[3] == x[4]:  # locked: (7.25)
            return np.array([*torques, lock_force(DL, x, 1.5, 100.0)])
        return np.array([*torques, synchronising_force(DL, x, 0.05, torques)])

    res = DL.simulate(x0, 0.3, 1e-3, controller=controller, mode="slip+" if slip > 0 else "slip-")
    modes = list(res.mode)
    assert modes[-1] == "lock" and mode_changes(modes) == 1
    k = modes.index("lock")
    assert res.t[k] < 2 * 0.05 * np.sqrt(abs(slip))
    teff = res.y[:, list(res.output_names).index("Teff")]
    # a clutch closing the slip at a constant rate in the same time steps by m |slip| / t at the lock
    constant_rate_step = P.J1 * P.J2 / (P.J1 + P.J2) * abs(slip) / res.t[k]
    assert abs(teff[k] - teff[k - 1]) < 0.25 * constant_rate_step
    assert np.all(np.sign(res.x[:k, 3] - res.x[:k, 4]) == np.sign(slip))  # closes from its side


def test_synchronising_force_opens_when_the_locked_torque_alone_closes_the_slip():
    """The ICE behind and pushing (Tc_bar > 0): any clutch force would speed the closing up, so Fax = 0."""
    x = np.array([80.0, 20.0, 50.0, 99.5, 100.0])
    assert DL.locked_torque_demand(80.0, 20.0, 99.5, 100.0) > 0
    assert synchronising_force(DL, x, 0.05, (80.0, 20.0)) == 0.0
    with pytest.raises(ValueError, match="sync_time"):
        synchronising_force(DL, x, 0.0, (80.0, 20.0))


def test_lockup_phase_splits_the_torque_by_the_top_left_weights():
    """Locked: (7.14) with W~ = diag(1, 5) at equal speeds puts 5/6 of T1 + T2 on the ICE; Fax from (7.25)."""
    res, raw = _run(da_allocate, t_end=2.3)
    assert res.mode[-1] == "lock"
    T1, T2, Fax = raw[-1]
    assert T1 == pytest.approx(5.0 * T2, rel=1e-9)
    x = res.x[-1]
    demand = DL.locked_torque_demand(x[0], x[1], x[3], x[4])
    assert Fax == pytest.approx(max(100.0, 1.5 * abs(demand) / (P.mu_stick * P.friction_radius)), rel=1e-9)
    assert abs(res.x[-1, 3] - 100.0) < 1.0  # both shafts at the reference


# --- combined torque and speed control (7.2) ---------------------------------------------------------------


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_startup_nullspaces_7_28_span_the_dc_gain_nullspaces(sign):
    N_slip = startup_nullspace(DL, "slip", sign)
    N_lock = startup_nullspace(DL, "lock", sign)
    np.testing.assert_allclose(DL.dc_gain("slip", sign=sign) @ N_slip, 0.0, atol=1e-12)  # (7.17)
    np.testing.assert_allclose(DL.dc_gain("lock") @ N_lock[:2], 0.0, atol=1e-12)  # (7.19)
    assert N_lock[2, 0] == 0.0 and N_slip[2, 0] > 0
    assert np.sign(N_lock[0, 0]) == np.sign(N_slip[0, 0])  # a positive state lowers T1 in both (ICE slower)
    np.testing.assert_allclose(np.linalg.norm(N_slip), 1.0)
    assert np.array_equal(startup_nullspace(DL, "transition", sign), N_lock)


def test_table_7_3_weights_and_phases():
    p = DynamicAllocatorParams()
    assert [p.phase(d) for d in (0.0, 5e-5, -2.0, 3.0, -3.1, 50.0)] == [
        "lock", "lock", "transition", "transition", "slip", "slip"]
    np.testing.assert_allclose(np.diag(p.weight("slip", 0.5, 1.0)), [10000, 200, 10000])
    np.testing.assert_allclose(np.diag(p.weight("slip", 1.2, 1.0)), [10000, 200, 1])
    np.testing.assert_allclose(np.diag(p.weight("slip", 1.4, 1.0)), [250, 200, 1])
    np.testing.assert_allclose(np.diag(p.weight("transition", 1.5, 1.0))[:2], [250, 200])
    np.testing.assert_allclose(np.diag(p.weight("lock", 1.5, 1.0))[:2], [100, 200])
    with pytest.raises(ValueError, match="eps_lock"):
        DynamicAllocatorParams(eps_lock=5.0)


def _dynamic_run(amplitude=0.0, t_end=2.6):
    ref = TorqueReference(amplitude=amplitude)
    alloc = NullspaceAllocator(AllocationProblem(DL.dc_gain("slip", sign=-1.0), DL.umin, DL.umax), T=1e-3, K=1.0)
    ctrl = DynamicStartupController(DL, alloc, ref, t_start=1.0, dt=1e-3, T2_init=50.0)
    raw = []

    def recording(t, x):
        u, info = ctrl(t, x)
        raw.append(u)
        return u, info

    return DL.simulate([0.0, 50.0, 0.0, 0.0, 100.0], t_end, 1e-3, controller=recording), np.array(raw), ref


def test_dynamic_allocator_output_is_invisible_to_the_dc_gain():
    """(2.31): in slip, u - yc = N xa, which P*_slip (7.17) does not see."""
    alloc = NullspaceAllocator(AllocationProblem(DL.dc_gain("slip", sign=-1.0), DL.umin, DL.umax), T=1e-3, K=1.0)
    p = DynamicAllocatorParams()
    N = startup_nullspace(DL, "slip", -1.0)
    yc = np.array([40.0, 60.0, 0.0])
    for t in np.arange(1.0, 1.5, 1e-3):
        res = alloc(yc, W=p.weight("slip", t, 1.0), N=N)
    np.testing.assert_allclose(DL.dc_gain("slip", sign=-1.0) @ (res.info["unsaturated_u"] - yc), 0.0, atol=1e-9)
    # the steady state (2.32) with W of (7.30) after Tstart + Tlag: the clutch force replaces ICE torque
    assert res.u[2] > 0 and res.u[0] < yc[0]


@pytest.mark.parametrize("amplitude", [0.0, 20.0], ids=["constant", "variable"])
def test_dynamic_startup_locks_once_and_holds_the_torque(amplitude):
    res, raw, ref = _dynamic_run(amplitude)
    assert res.status == "ok" and np.isfinite(res.x).all() and np.isfinite(res.y).all()
    assert np.all(raw >= DL.umin) and np.all(raw <= DL.umax)
    modes = list(res.mode)
    assert modes[-1] == "lock" and mode_changes(modes) == 1  # slip -> lock, no chattering
    before = res.t < 1.0
    assert np.all(raw[before][:, 2] < 1e-9)  # EM alone before Tstart: the clutch stays open
    deviation = np.abs(res.y[:, 3] - ref(res.t))
    assert deviation[before].max() < (0.1 if amplitude == 0 else 2.0) and deviation.max() < 15.0
    assert abs(res.x[-1, 3] - res.x[-1, 4]) == 0.0
