"""Condensed MPC (section 8.5) against independent references: the simultaneous (sparse) form of the
same finite-horizon problem solved by cvxpy/Clarabel, and a plain NumPy assembly of (8.80)-(8.103)."""

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from workbench.errors import BoundsError, DimensionError, NonFiniteError, NotConvexError, UnknownNameError
from workbench.model import Model
from workbench.mpc import CondensedMPC, InputTracking, MPCController
from workbench.qp import solve_qp

# a small LTI plant with an affine term: a damped oscillator in x1, x2 driven by two inputs, y = [x1, x2]
A_C = np.array([[0.0, 1.0, 0.0], [-2.0, -0.3, 0.5], [0.0, 0.0, -1.0]])
B_C = np.array([[0.0, 0.0], [1.0, 0.4], [0.0, 1.0]])
D_C = np.array([0.0, 0.3, 0.1])


def lti_model() -> Model:
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    f = ca.mtimes(ca.DM(A_C), x) + ca.mtimes(ca.DM(B_C), u) + ca.DM(D_C)
    return Model("lti", x, u, f, h=x[:2], outputs=["y1", "y2"])


def lti_mpc(**overrides) -> CondensedMPC:
    options = dict(Ts=0.2, np=8, nc=5, ni=6, Q=[10.0, 2.0], Ru=[0.1, 0.2], Rdelta=[0.5, 0.3],
                   umin=[-1.0, -0.5], umax=[1.0, 0.8], outputs=["y1", "y2"],
                   output_bounds={"y1": (-0.2, 0.45)},
                   tracking=InputTracking(O=[[1.0, 1.0]], gamma=0.7, target=[0.4]))
    options.update(overrides)
    return CondensedMPC(lti_model(), **options)


def simultaneous_plan(mpc: CondensedMPC, x0, u_prev, R) -> np.ndarray:
    """The same finite-horizon problem in simultaneous form (states and inputs as variables)."""
    model = mpc.model
    A, B, z = model.discretize(mpc.Ts, np.zeros(3), np.zeros(2))      # exact: x+ = A x + B u + z
    n_p, nc, ni, m = mpc.np, mpc.nc, mpc.ni, mpc.nu
    X = cp.Variable((n_p + 1, 3))
    U = cp.Variable((n_p, m))
    cons = [X[0] == x0]
    cost = 0
    Qy, Ru, Rd = mpc.Q[:2, :2], mpc.Ru[:m, :m], mpc.Rdelta[:m, :m]
    O, gamma, target = mpc.tracking.O, mpc.tracking.gamma, mpc.tracking.target
    for j in range(n_p):
        cons.append(X[j + 1] == A @ X[j] + B @ U[j] + z)
        if j >= nc:
            cons.append(U[j] == U[nc - 1])
        prev = u_prev if j == 0 else U[j - 1]
        err = X[j + 1, :2] - R[j]
        cost += cp.quad_form(err, Qy) + cp.quad_form(U[j], Ru)
        if j < nc:
            cost += cp.quad_form(U[j] - prev, Rd) + gamma * cp.sum_squares(target - O @ U[j])
            cons += [U[j] >= mpc.umin, U[j] <= mpc.umax]
        if j < ni:
            cons += [X[j + 1, 0] >= -0.2, X[j + 1, 0] <= 0.45]
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert problem.status == "optimal"
    return U.value[:nc]


@pytest.mark.parametrize("linearization", ["fixed", "successive"])
def test_condensed_solution_equals_simultaneous_form(linearization):
    mpc = lti_mpc(linearization=linearization)
    rng = np.random.default_rng(3)
    active_seen = 0
    for _ in range(4):
        x0 = rng.uniform(-0.1, 0.2, 3)
        u_prev = rng.uniform(-0.4, 0.4, 2)
        R = np.column_stack([0.6 * np.ones(mpc.np), rng.uniform(-0.5, 0.5, mpc.np)])   # y1 ref beyond its bound
        qp = mpc.qp(x0, u_prev, R)
        sol = solve_qp(qp, "clarabel")
        assert sol.status == "solved"
        plan = mpc.inputs(u_prev, sol.x)
        reference = simultaneous_plan(mpc, x0, u_prev, R)
        np.testing.assert_allclose(plan, reference, atol=1e-6)
        active_seen += int(np.sum(qp.A_in @ sol.x >= qp.b_in - 1e-7))
    assert active_seen > 0  # the constraints matter in this test


def numpy_assembly(mpc: CondensedMPC, x, u_prev, R):
    """(8.80)-(8.103) with explicit matrix powers, from A, B, z of Model.discretize."""
    model = mpc.model
    A, B, z = model.discretize(mpc.Ts, x, u_prev, method="exact")
    C_all = model.output_matrix(x)
    y_all = model.h(x)
    n_p, nc, ni, m = mpc.np, mpc.nc, mpc.ni, mpc.nu
    tracked = [model.output_names.index(n) for n in mpc.outputs]
    bounded = [model.output_names.index(n) for n in mpc.bounded_outputs]
    S = [np.zeros_like(A)]
    for j in range(1, n_p + 1):
        S.append(sum(np.linalg.matrix_power(A, i) for i in range(j)))          # I + A + ... + A^(j-1)

    def blocks(rows, steps):
        C = C_all[rows]
        H = np.zeros((steps * len(rows), nc * m))
        for j in range(1, steps + 1):
            for lcol in range(1, min(j, nc) + 1):
                H[(j - 1) * len(rows):j * len(rows), (lcol - 1) * m:lcol * m] = C @ S[j - lcol + 1] @ B   # (8.82)
        G = np.vstack([C @ S[j] for j in range(1, steps + 1)])                                          # (8.81)
        return H, G

    H, G = blocks(tracked, n_p)
    e = G @ z - (R - y_all[tracked]).ravel()                                     # (8.83), (8.100)
    L1 = np.vstack([np.eye(m)] * n_p)
    L2 = np.zeros((n_p * m, nc * m))
    for j in range(n_p):
        for lcol in range(min(j + 1, nc)):
            L2[j * m:(j + 1) * m, lcol * m:(lcol + 1) * m] = np.eye(m)          # (8.87)
    Lt1, Lt2 = L1[:nc * m], L2[:nc * m]
    W = H.T @ mpc.Q @ H + L2.T @ mpc.Ru @ L2 + mpc.Rdelta
    c = H.T @ mpc.Q @ e + L2.T @ mpc.Ru @ L1 @ u_prev
    if mpc.tracking is not None:
        O = np.kron(np.eye(nc), mpc.tracking.O)
        T_des = np.tile(mpc.tracking.target, nc)
        g = mpc.tracking.gamma
        W += g * Lt2.T @ O.T @ O @ Lt2                                          # (8.103a)
        c += g * (Lt2.T @ O.T @ O @ Lt1 @ u_prev - Lt2.T @ O.T @ T_des)         # (8.103b)
    A_iq = [-Lt2, Lt2]
    b_iq = [Lt1 @ u_prev - np.tile(mpc.umin, nc), np.tile(mpc.umax, nc) - Lt1 @ u_prev]
    if bounded:
        Ht, Gt = blocks(bounded, ni)
        ymin = np.tile(mpc.ymin - y_all[bounded], ni)                            # (8.92)
        ymax = np.tile(mpc.ymax - y_all[bounded], ni)
        lower, upper = Gt @ z - ymin, ymax - Gt @ z
        if mpc.scale_output_rows:
            s = 1 / np.linalg.norm(Ht, axis=1)
            Ht, lower, upper = Ht * s[:, None], lower * s, upper * s
        A_iq += [-Ht, Ht]
        b_iq += [lower, upper]
    return W, c, np.vstack(A_iq), np.concatenate(b_iq)                            # (8.95)


def hover_like_mpc(Q):
    from problems.hover import Hover

    model = Hover(variant="small_angle").model
    return CondensedMPC(model, Ts=0.08, np=7, nc=5, ni=3, Q=Q, Ru=[1, 2, 1, 1], Rdelta=[0.01] * 4,
                        umin=[0] * 4, umax=[16] * 4, outputs=["phi", "theta", "psi"],
                        output_bounds={"phi": (-0.67, 0.67), "theta": (-0.6, 0.7)},
                        tracking=InputTracking(O=[[1, 1, 1, 1]], gamma=1.0, target=[9.0]))


@pytest.mark.parametrize("weights", ["uniform", "full"])
def test_function_equals_numpy_assembly(weights):
    rng = np.random.default_rng(7)
    if weights == "uniform":
        Q = [1300, 1500, 1000]
    else:  # a full positive definite (np ny)^2 weight: the generic path of the builder
        M = rng.standard_normal((21, 21))
        Q = M @ M.T + np.eye(21)
    mpc = hover_like_mpc(Q)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.uniform(-1, 1, 3)])
        u_prev = rng.uniform(0, 16, 4)
        R = rng.uniform(-0.5, 0.5, (mpc.np, 3))
        got = mpc.data(x, u_prev, R)
        want = numpy_assembly(mpc, x, u_prev, R)
        for name, a, b in zip(("W", "c", "A_iq", "b_iq"), got, want):
            scale = max(1.0, np.abs(b).max())
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * scale, err_msg=name)


def test_W_symmetric_positive_definite_and_qp_mapping():
    mpc = hover_like_mpc([1300, 1500, 1000])
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-0.4, 0.4, 3), rng.uniform(-1, 1, 3)])
    u_prev = rng.uniform(0, 16, 4)
    R = np.zeros((mpc.np, 3))
    W, c, A, b = mpc.data(x, u_prev, R)
    np.testing.assert_array_equal(W, W.T)
    assert np.linalg.eigvalsh(W)[0] > 0
    qp = mpc.qp(x, u_prev, R)
    np.testing.assert_allclose(qp.H, 2 * W)
    np.testing.assert_allclose(qp.g, 2 * c)
    np.testing.assert_allclose(qp.A_in, A)
    np.testing.assert_allclose(qp.b_in, b)


def test_compiled_evaluator_matches_symbolic():
    mpc = lti_mpc()
    args = (np.array([0.1, -0.2, 0.05]), np.array([0.2, 0.1]), np.full((mpc.np, 2), 0.3))
    for a, b in zip(mpc.data(*args), mpc.data(*args, compiled=True)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("config,n_var,n_thesis,n_rows", [(1, 140, 320, 360), (2, 188, 430, 484), (3, 80, 200, 240)])
def test_hover_configuration_dimensions(config, n_var, n_thesis, n_rows):
    from problems.hover import hover_mpc

    mpc = hover_mpc(config=config)
    assert (mpc.n_variables, mpc.n_inequalities_thesis, mpc.n_inequalities) == (n_var, n_thesis, n_rows)
    x = np.array([-0.06, 0.15, 0.0, 0.0, 0.0, 0.0])
    qp = mpc.qp(x, np.full(4, 2.25), np.zeros((mpc.np, 3)))
    assert qp.H.shape == (n_var, n_var) and qp.A_in.shape == (n_rows, n_var)


def infeasible_mpc():
    """y1 bounded to [0.9, 1.0] from the first predicted step: unreachable from y1 = 0."""
    return lti_mpc(output_bounds={"y1": (0.9, 1.0)}, linearization="fixed")


@pytest.mark.parametrize("policy", ["send", "hold", "shift"])
def test_infeasible_steps_follow_the_policy_and_are_counted(policy):
    good, bad = lti_mpc(linearization="fixed"), infeasible_mpc()
    ctrl = MPCController(good, solver="daqp", policy=policy)
    x, u_prev = np.zeros(3), np.zeros(2)
    R = np.full((good.np, 2), 0.2)
    u0 = ctrl.step(x, u_prev, R)
    plan = ctrl._plan.copy()
    assert ctrl.last.status == "solved" and ctrl.infeasible_steps == 0
    ctrl.mpc, ctrl._fast = bad, bad.fast()            # same structure, infeasible data
    u1 = ctrl.step(x, u0, R)
    assert ctrl.infeasible_steps == 1 and ctrl.last.infeasible and ctrl.last.applied == policy
    assert ctrl.last.status != "solved"
    if policy == "hold":
        np.testing.assert_array_equal(u1, u0)
    elif policy == "shift":
        np.testing.assert_allclose(u1, plan[1])
    else:
        assert np.all(u1 >= good.umin) and np.all(u1 <= good.umax)


def test_non_finite_data_raise_or_count_as_infeasible():
    x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    model = Model("blowup", x, u, x * x * 1e10 + u)
    mpc = CondensedMPC(model, Ts=0.1, np=3, Q=[1], Ru=[0], Rdelta=[1], umin=[-1], umax=[1])
    with pytest.raises(NonFiniteError, match="not finite"):
        mpc.qp([1e160], [0.0], np.zeros((3, 1)))
    ctrl = MPCController(mpc, solver="daqp", policy="send")
    u_next = ctrl.step([1e160], [0.5], np.zeros((3, 1)))
    assert ctrl.infeasible_steps == 1 and ctrl.last.status == "numerical_error"
    np.testing.assert_array_equal(u_next, [0.5])  # no computed input: the previous one is held


def test_closed_loop_tracks_reference_on_lti_plant():
    mpc = lti_mpc(output_bounds={}, linearization="fixed", tracking=None, Ru=[0.0, 0.0])
    ctrl = MPCController(mpc, solver="daqp")
    A, B, z = mpc.model.discretize(mpc.Ts)
    x, u = np.zeros(3), np.zeros(2)
    target = np.array([0.3, 0.0])
    for _ in range(60):
        u = ctrl.step(x, u, target)           # a single row: held over the horizon
        x = A @ x + B @ u + z
    np.testing.assert_allclose(x[:2], target, atol=1e-4)
    assert ctrl.infeasible_steps == 0


def test_bad_arguments_are_rejected_clearly():
    with pytest.raises(UnknownNameError, match="outputs"):
        lti_mpc(outputs=["y1", "nope"])
    with pytest.raises(NotConvexError, match="Rdelta"):
        lti_mpc(Rdelta=[0.0, 1.0])
    with pytest.raises(BoundsError, match="umin"):
        lti_mpc(umin=[2.0, 0.0])
    with pytest.raises(ValueError, match="nc"):
        lti_mpc(nc=20)
    with pytest.raises(DimensionError, match="Q"):
        lti_mpc(Q=[1.0, 2.0, 3.0])
    mpc = lti_mpc()
    with pytest.raises(DimensionError, match="r_preview"):
        mpc.qp(np.zeros(3), np.zeros(2), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="policy"):
        MPCController(mpc, policy="retry")
