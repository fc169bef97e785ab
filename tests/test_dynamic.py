"""Dynamic allocation (2.30)-(2.33) and chapter 7's nullspace allocator (solvers.dynamic)."""

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import null_space

from solvers import allocate, make_allocator
from solvers.dynamic import DynamicAllocator, NullspaceAllocator, dynamic_allocate
from workbench.allocation import AllocationProblem
from workbench.errors import DimensionError, NotConvexError, UnknownOptionError


@pytest.fixture
def plant(rng):
    B = rng.standard_normal((2, 5))
    return AllocationProblem(B, -10.0, 10.0)


def closed_form(B, W1, W2, S, v, u_prev):
    """min ||W1(u - S v)||^2 + ||W2(u - u_prev)||^2 s.t. B u = v, from its KKT system
    (Haerkegaard's u = E v + F u_prev + G us)."""
    k, m = B.shape
    Q1, Q2 = W1.T @ W1, W2.T @ W2
    kkt = np.block([[Q1 + Q2, B.T], [B, np.zeros((k, k))]])
    rhs = np.concatenate([Q1 @ (S @ v) + Q2 @ u_prev, v])
    return np.linalg.solve(kkt, rhs)[:m]


def test_unconstrained_step_is_the_closed_form(plant, rng):
    m, k = plant.m, plant.k
    W1 = np.diag(rng.uniform(0.5, 2.0, m))
    W2 = rng.standard_normal((m, m))
    S = np.linalg.pinv(plant.B)
    u_prev = rng.uniform(-1, 1, m)
    v = rng.uniform(-1, 1, k)
    expected = closed_form(plant.B, W1, W2, S, v, u_prev)
    exact = DynamicAllocator(plant, W1=W1, W2=W2, S=S, u0=u_prev, priority="exact")(v)
    np.testing.assert_allclose(exact.u, expected, atol=1e-10)
    weighted = dynamic_allocate(plant, v, u_prev=u_prev, W1=W1, W2=W2, S=S)
    np.testing.assert_allclose(weighted.u, expected, atol=1e-5)  # B u = v only to the gamma tolerance
    assert weighted.status == "solved" and exact.status == "solved"


def test_is_backward_euler_of_2_30(plant, rng):
    """With W2 from (K, T): u = yc + N w with w = w(t-T) - T K N'W u and yc = B^+ v."""
    m = plant.m
    W1 = np.diag(rng.uniform(0.5, 2.0, m))
    W = W1.T @ W1
    K, T = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 4.0]]), 0.01
    alloc = DynamicAllocator(plant, W1=W1, K=K, T=T, u0=np.zeros(m), priority="exact")
    N = null_space(plant.B)
    Bp = np.linalg.pinv(plant.B)
    w = np.zeros(N.shape[1])
    for t in range(100):
        v = np.array([np.sin(0.1 * t), 1.0 + 0.5 * np.cos(0.05 * t)])
        yc = Bp @ v
        w = np.linalg.solve(np.eye(w.size) + T * K @ N.T @ W @ N, w - T * K @ N.T @ W @ yc)
        np.testing.assert_allclose(alloc(v).u, yc + N @ w, atol=1e-10)


def test_steady_state_is_2_32(plant, rng):
    m = plant.m
    W1 = np.diag(rng.uniform(0.5, 2.0, m))
    W = W1.T @ W1
    u0 = rng.uniform(-1, 1, m)
    v = np.array([0.7, -0.4])
    yc = np.linalg.pinv(plant.B) @ v
    N = null_space(plant.B)
    u_star = (np.eye(m) - N @ np.linalg.solve(N.T @ W @ N, N.T @ W)) @ yc  # (2.32)
    for priority, tol in (("exact", 1e-10), ("weighted", 1e-5)):  # weighted: the gamma tolerance
        alloc = make_allocator("dynamic", plant, W1=W1, W2=3.0 * np.eye(m), u0=u0, priority=priority)
        assert isinstance(alloc, DynamicAllocator)
        steps = [alloc(v).u for _ in range(400)]
        assert np.linalg.norm(steps[0] - u_star) > 0.1  # it starts away from the optimum ...
        np.testing.assert_allclose(steps[-1], u_star, atol=tol)  # ... and converges to (2.32)


def test_tends_to_static_solution_as_W2_vanishes(plant, rng):
    m = plant.m
    W1 = np.diag(rng.uniform(0.5, 2.0, m))
    Winv = np.linalg.inv(W1.T @ W1)
    v = np.array([1.0, 2.0])
    static = Winv @ plant.B.T @ np.linalg.solve(plant.B @ Winv @ plant.B.T, v)  # min ||W1 u|| s.t. Bu = v
    u_prev = rng.uniform(-3, 3, m)
    gaps = [np.abs(dynamic_allocate(plant, v, u_prev=u_prev, W1=W1, W2=s * np.eye(m), priority="exact").u
                   - static).max() for s in (1.0, 1e-1, 1e-2, 1e-4)]
    assert all(a > b for a, b in zip(gaps, gaps[1:]))
    assert gaps[-1] < 1e-6
    # no history: the first call is the static allocation
    np.testing.assert_allclose(dynamic_allocate(plant, v, W1=W1, priority="exact").u, static, atol=1e-10)
    np.testing.assert_allclose(allocate(plant, v, method="dynamic", W1=W1).u, static, atol=1e-5)


def test_saturation_matches_constrained_reference(rng):
    B = rng.standard_normal((2, 4))
    prob = AllocationProblem(B, -np.ones(4), np.ones(4))
    u_prev = rng.uniform(-1, 1, 4)
    W2 = 0.5 * np.eye(4)
    v = 20.0 * np.array([1.0, -1.0])  # far outside the AMS
    res = dynamic_allocate(prob, v, u_prev=u_prev, W2=W2)
    u = cp.Variable(4)
    cost = cp.sum_squares(u) + cp.sum_squares(W2 @ (u - u_prev)) + prob.gamma * cp.sum_squares(B @ u - v)
    cp.Problem(cp.Minimize(cost), [u >= -1, u <= 1]).solve(solver="CLARABEL", tol_gap_abs=1e-11,
                                                           tol_gap_rel=1e-11, tol_feas=1e-11)
    np.testing.assert_allclose(res.u, u.value, atol=1e-6)
    assert res.status == "infeasible"
    exact = dynamic_allocate(prob, v, u_prev=u_prev, W2=W2, priority="exact")
    assert exact.status == "infeasible" and np.all(np.abs(exact.u) <= 1)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["weighted", "exact"]))
def test_property_sequence_stays_in_box(seed, priority):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((3, 6))
    prob = AllocationProblem(B, -rng.uniform(0.1, 1, 6), rng.uniform(0.1, 1, 6))
    alloc = DynamicAllocator(prob, W2=rng.uniform(0.1, 5) * np.eye(6), priority=priority)
    for _ in range(8):
        res = alloc(rng.standard_normal(3) * rng.uniform(0.1, 5))
        assert res.status != "max_iter"
        assert np.all(res.u >= prob.umin) and np.all(res.u <= prob.umax)


# --- chapter 7: the nullspace form (7.27)-(7.30) ---------------------------------------------------------


def test_nullspace_allocator_exact_zoh_step_and_steady_state(rng):
    P = rng.standard_normal((2, 3))  # a dc-gain matrix with a one-dimensional nullspace
    prob = AllocationProblem(P, -100.0, 100.0)
    W = np.diag([10000.0, 200.0, 10000.0])  # (7.30) before the start-up
    K, T = 1.0, 1e-3  # Table 7.3
    alloc = NullspaceAllocator(prob, T=T, K=K, W=W)
    N = alloc.N
    yc = np.array([1.0, 2.0, 0.0])
    a = K * (N.T @ W @ N).item()
    w_inf = -(N.T @ W @ yc).item() / (N.T @ W @ N).item()
    res = alloc(yc)
    w1 = np.exp(-a * T) * 0.0 + (1 - np.exp(-a * T)) * w_inf  # scalar ZOH of dw/dt = -a (w - w_inf)
    np.testing.assert_allclose(res.info["w"], [w1], rtol=1e-12)
    np.testing.assert_allclose(res.u, yc + N[:, 0] * w1, rtol=1e-12)
    np.testing.assert_allclose(P @ res.u, P @ yc, atol=1e-12)  # invisible to the plant (2.31)
    for _ in range(2000):
        res = alloc(yc)
    u_star = (np.eye(3) - N @ np.linalg.solve(N.T @ W @ N, N.T @ W)) @ yc  # (2.32)
    np.testing.assert_allclose(res.u, u_star, atol=1e-9)
    # the clutch weight drops at the start-up (7.30): the allocator moves to the new optimum
    W_start = np.diag([250.0, 200.0, 1.0])
    for _ in range(2000):
        res = alloc(yc, W=W_start)
    u_star = (np.eye(3) - N @ np.linalg.solve(N.T @ W_start @ N, N.T @ W_start)) @ yc
    np.testing.assert_allclose(res.u, u_star, atol=1e-9)


def test_nullspace_allocator_saturates_into_the_box():
    prob = AllocationProblem(np.array([[1.0, 1.0]]), [-1.0, -1.0], [1.0, 1.0])
    alloc = NullspaceAllocator(prob, T=0.1, K=1.0)
    res = alloc(np.array([5.0, 0.0]))
    assert np.all(np.abs(res.u) <= 1.0) and res.status == "infeasible"


# --- bad input -------------------------------------------------------------------------------------------


def test_bad_input(plant):
    m = plant.m
    with pytest.raises(TypeError, match="W2 or"):
        DynamicAllocator(plant, W2=np.eye(m), K=1.0, T=0.1)
    with pytest.raises(TypeError, match="together"):
        DynamicAllocator(plant, K=1.0)
    with pytest.raises(NotConvexError, match="K"):
        DynamicAllocator(plant, K=-1.0, T=0.1)
    with pytest.raises(ValueError, match="T"):
        DynamicAllocator(plant, K=1.0, T=0.0)
    with pytest.raises(UnknownOptionError, match="W3"):
        DynamicAllocator(plant, W3=np.eye(m))
    with pytest.raises(DimensionError, match="S"):
        DynamicAllocator(plant, S=np.ones((2, m)))
    with pytest.raises(NotConvexError, match="W1"):
        DynamicAllocator(plant, W1=np.zeros((m, m)))
    with pytest.raises(ValueError, match="priority"):
        DynamicAllocator(plant, priority="first")
    with pytest.raises(DimensionError, match="v"):
        DynamicAllocator(plant)(np.ones(3))
    alloc = NullspaceAllocator(plant, T=0.1)
    with pytest.raises(DimensionError, match="yc"):
        alloc(np.ones(2))
    with pytest.raises(DimensionError, match="N"):
        alloc(np.ones(m), N=np.ones((m, 1)))


def test_new_plant_data_rebuilds_the_nullspace_weight(plant, rng):
    m = plant.m
    alloc = DynamicAllocator(plant, K=2.0, T=0.05, priority="exact")
    u1 = alloc(np.array([0.3, 0.1])).u
    B2 = plant.B + 0.1 * rng.standard_normal(plant.B.shape)
    res = alloc(np.array([0.3, 0.1]), B=B2, umin=-5.0)
    fresh = DynamicAllocator(AllocationProblem(B2, -5.0, 10.0), K=2.0, T=0.05, u0=u1, priority="exact")
    np.testing.assert_allclose(res.u, fresh(np.array([0.3, 0.1])).u, atol=1e-12)
    np.testing.assert_allclose(B2 @ res.u, [0.3, 0.1], atol=1e-12)
    assert np.all(res.u >= -5.0) and m == res.u.size


def test_static_target_map_is_the_steady_state(plant, rng):
    """With us = S v and B S = I (S a right inverse), the allocator settles at S v."""
    m = plant.m
    S = np.linalg.pinv(plant.B) + null_space(plant.B) @ rng.standard_normal((m - plant.k, plant.k))
    alloc = DynamicAllocator(plant, W1=np.diag(rng.uniform(0.5, 2, m)), W2=2.0 * np.eye(m), S=S,
                             u0=np.zeros(m), priority="exact")
    v = np.array([0.5, -1.0])
    first = alloc(v).u
    for _ in range(300):
        last = alloc(v).u
    assert np.linalg.norm(first - S @ v) > 1e-2
    np.testing.assert_allclose(last, S @ v, atol=1e-9)
    np.testing.assert_allclose(alloc.target(v), S @ v)
