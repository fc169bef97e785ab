"""Chapter 3 and 5 properties of the pseudoinverse methods: invariance under factorisation, RPINV's
dependence when j < k, ERPINV on plant (5.21)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import thesis_example_521
from solvers.pinv import erpinv, rpinv, wpinv
from workbench.allocation import AllocationProblem
from workbench.factorization import transform_effectiveness, transform_virtual, transformation

SEEDS = st.integers(0, 2**31 - 1)
FAST = settings(max_examples=30, deadline=None)
EX = thesis_example_521()


def _random_T(rng, k):
    while True:
        T = rng.standard_normal((k, k))
        if np.linalg.cond(T) < 20:
            return T


def _pair(rng, m, k, T=None):
    B1 = rng.standard_normal((k, m))
    umax = rng.uniform(0.5, 2.0, m)
    umin = -rng.uniform(0.5, 2.0, m)
    T = _random_T(rng, k) if T is None else T
    W = np.diag(rng.uniform(0.5, 2.0, m))
    p1 = AllocationProblem(B1, umin, umax, Wu=W)
    p2 = AllocationProblem(transform_effectiveness(T, B1), umin, umax, Wu=W)
    return p1, p2, T


@FAST
@given(seed=SEEDS, scale=st.floats(0.1, 3.0))
def test_wpinv_is_invariant_under_factorization(seed, scale):
    rng = np.random.default_rng(seed)
    p1, p2, T = _pair(rng, 6, 3)
    v1 = scale * p1.B @ rng.uniform(p1.umin, p1.umax)
    u1, u2 = wpinv(p1, v1).u, wpinv(p2, transform_virtual(T, v1)).u
    assert np.allclose(u1, u2, atol=1e-9)


@FAST
@given(seed=SEEDS, scale=st.floats(0.5, 3.0))
def test_rpinv_invariant_while_at_least_k_actuators_stay_free(seed, scale):
    """Theorem 3.6.1 (random B satisfies Assumption 3.6.1 with probability one)."""
    rng = np.random.default_rng(seed)
    p1, p2, T = _pair(rng, 7, 3)
    v1 = scale * p1.B @ rng.uniform(p1.umin, p1.umax)
    r1 = rpinv(p1, v1)
    if len(r1.info["free"]) < p1.k:
        return
    assert np.allclose(r1.u, rpinv(p2, transform_virtual(T, v1)).u, atol=1e-9)


def _controller_demands(i, n=40):
    """Demands v_i = -K_i x along a straight path from x0 towards 0, K_i = Bv_i^-1 (A + 12 I)."""
    Bv, _ = EX.factorizations[i - 1]
    K = np.linalg.solve(Bv, EX.A + 12 * np.eye(3))
    return [-K @ (s * EX.x0) for s in np.linspace(1.0, 0.05, n)]


def test_rpinv_invariant_under_orthogonal_T_5_22_even_when_j_lt_k():
    """Theorem 3.6.2 on (5.21): factorisations 1 and 2 differ by T12 with T12'T12 = 81 I."""
    T12 = transformation(EX.factorizations[0][0], EX.factorizations[1][0])
    assert np.allclose(T12, EX.T12) and np.allclose(T12.T @ T12, 81 * np.eye(3))
    p1, p2 = EX.problem(1), EX.problem(2)
    few_free = 0
    for v1 in _controller_demands(1):
        r1, r2 = rpinv(p1, v1), rpinv(p2, transform_virtual(T12, v1))
        few_free += len(r1.info["free"]) < 3
        assert np.allclose(r1.u, r2.u, atol=1e-9)
    assert few_free > 0  # the property was exercised with j < k


def test_rpinv_depends_on_the_factorization_once_j_lt_k():
    p1, p3 = EX.problem(1), EX.problem(3)
    T13 = transformation(EX.factorizations[0][0], EX.factorizations[2][0])
    differ = []
    for v1 in _controller_demands(1):
        r1, r3 = rpinv(p1, v1), rpinv(p3, transform_virtual(T13, v1))
        if len(r1.info["free"]) >= 3 and len(r3.info["free"]) >= 3:
            assert np.allclose(r1.u, r3.u, atol=1e-9)
        else:
            differ.append(np.abs(r1.u - r3.u).max())
    assert differ and max(differ) > 1e-3


@pytest.mark.parametrize("priority", [[0, 1], [1, 0], [0, 2], [2, 1]])
def test_erpinv_zeroes_the_prioritised_effect_errors_on_5_21(priority):
    """Where j < k free actuators stay inside their bounds, e_v[priority[:j]] = 0 (Theorem 5.2.1)."""
    prob = EX.problem(3)  # Bv3 = I: the effect error is v - B u
    checked = 0
    for v in _controller_demands(3):
        res = erpinv(prob, v, priority=priority)
        assert prob.box_violation(res.u) == 0.0
        j = len(res.info["free"])
        if 0 < j < 3 and res.info["transformed_steps"] > 0:
            rows = priority[:j]
            assert np.allclose(res.unallocated[rows], 0.0, atol=1e-9 * np.linalg.norm(v))
            # closed form behind steps 3-5: the free actuators solve the prioritised rows exactly
            free = res.info["free"]
            fixed = [i for i in range(4) if i not in free]
            rhs = (v - prob.B[:, fixed] @ res.u[fixed])[rows]
            assert np.allclose(res.u[free], np.linalg.solve(prob.B[np.ix_(rows, free)], rhs))
            checked += 1
    assert checked > 0


def test_erpinv_equals_rpinv_while_j_ge_k(rng):
    prob = EX.problem(3)
    for v in _controller_demands(3)[-10:]:
        r, e = rpinv(prob, v), erpinv(prob, v)
        if len(r.info["free"]) >= 3:
            assert np.allclose(r.u, e.u)


def test_erpinv_transformation_has_the_structure_of_5_16():
    prob = EX.problem(3)
    v = _controller_demands(3)[0]
    res = erpinv(prob, v, priority=[0, 1])
    T_inv = res.info["T_inv"]
    free = res.info["free"]
    Bt = T_inv @ prob.B[:, free]
    # (5.12): B~_T^+ T^-1 = [B~_j^-1 0]
    lhs = np.linalg.pinv(Bt) @ T_inv
    assert np.allclose(lhs[:, 2], 0.0, atol=1e-12)
    assert np.allclose(lhs[:, :2], np.linalg.inv(prob.B[np.ix_([0, 1], free)]))


def test_erpinv_rejects_bad_priority():
    prob = EX.problem(3)
    with pytest.raises(ValueError, match="priority"):
        erpinv(prob, np.ones(3), priority=[0, 0])
    with pytest.raises(ValueError, match="priority"):
        erpinv(prob, np.ones(3), priority=[3])
