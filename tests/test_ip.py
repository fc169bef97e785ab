"""Primal-dual interior-point allocation (solvers.ip) converges to the WLS solution of (6.1)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import random_cases, thesis_example_664
from solvers import allocate
from solvers.fxp import fxp
from solvers.ip import ip
from solvers.wls import wls
from workbench.allocation import AllocationProblem
from workbench.errors import DimensionError, NonFiniteError, UnknownOptionError


def cost(prob, u, v, gamma):
    e = prob.Wu @ (u - prob.up)
    return float(e @ e + gamma * prob.virtual_error(u, v))


def in_box(prob, u) -> bool:
    return bool(np.all(u >= prob.umin) and np.all(u <= prob.umax))


@pytest.mark.parametrize("Wv, which", [(None, 0), (None, 1), (np.diag([100.0, 3.0, 52.0]), 1)])
def test_ip_on_example_664(Wv, which):
    prob, v_fea, v_inf = thesis_example_664(Wv)
    v = (v_fea, v_inf)[which]
    res, ref = ip(prob, v), wls(prob, v)
    assert res.status == ref.status
    assert 5 <= res.iterations <= 20  # QCAT's IPA: 11 and 10 iterations (Tables 6.1, 6.2)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    assert cost(prob, res.u, v, prob.gamma) <= cost(prob, ref.u, v, prob.gamma) * (1 + 1e-9)
    assert in_box(prob, res.u)


@pytest.mark.parametrize("feasible", [True, False])
@pytest.mark.parametrize("wu", ["identity", "diagonal", "dense"])
def test_ip_matches_wls_on_random_sets(feasible, wu):
    for case in random_cases(4, 10, 5, 8, feasible=feasible, wu=wu, wv="dense", up="random"):
        prob, v = case.problem, case.v
        res, ref = ip(prob, v), wls(prob, v)
        assert res.status == ref.status
        assert in_box(prob, res.u)
        # gamma = 1e6 makes the Hessian ill-conditioned (about 1e8): u along the nullspace of B is
        # limited by rounding to about eps * cond
        assert cost(prob, res.u, v, prob.gamma) <= cost(prob, ref.u, v, prob.gamma) * (1 + 1e-9) + 1e-9
        np.testing.assert_allclose(res.u, ref.u, atol=1e-6 if feasible else 1e-9)
        # moderate gamma: the tolerance (1e-9) bounds the error in u
        np.testing.assert_allclose(ip(prob, v, gamma=1e3).u, wls(prob, v, gamma=1e3).u, atol=1e-9)


def test_tighter_tolerance_more_accurate_more_iterations():
    prob, v_fea, _ = thesis_example_664()
    exact = wls(prob, v_fea, gamma=1e4).u
    loose, tight = ip(prob, v_fea, gamma=1e4, tol=1e-4), ip(prob, v_fea, gamma=1e4, tol=1e-12)
    assert loose.iterations < tight.iterations
    assert np.abs(tight.u - exact).max() < np.abs(loose.u - exact).max()
    assert np.abs(tight.u - exact).max() < 1e-9


def test_fixed_actuators_are_eliminated():
    prob, v_fea, _ = thesis_example_664()
    umin, umax = prob.umin.copy(), prob.umax.copy()
    umin[4] = umax[4] = 0.25
    fixed = AllocationProblem(prob.B, umin, umax)
    res = allocate(fixed, v_fea, method="ip")
    assert res.u[4] == 0.25
    np.testing.assert_allclose(res.u, wls(fixed, v_fea).u, atol=1e-6)


def test_iteration_limit():
    prob, v_fea, _ = thesis_example_664()
    res = ip(prob, v_fea, max_iter=2)
    assert res.status == "max_iter" and res.iterations == 2
    assert in_box(prob, res.u)


def test_bad_input():
    prob, v_fea, _ = thesis_example_664()
    with pytest.raises(DimensionError, match="v"):
        ip(prob, np.ones((3, 1)))
    with pytest.raises(NonFiniteError, match="v"):
        ip(prob, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(UnknownOptionError, match="eps"):
        ip(prob, v_fea, eps=1e-3)
    with pytest.raises(ValueError, match="tol"):
        ip(prob, v_fea, tol=0.0)
    with pytest.raises(ValueError, match="max_iter"):
        ip(prob, v_fea, max_iter=2.5)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.2, 3.0))
def test_property_ip_and_fxp_in_box_and_ip_matches_wls(seed, scale):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 4))
    m = k + int(rng.integers(1, 4))
    B = rng.standard_normal((k, m))
    prob = AllocationProblem(B, -rng.uniform(0.1, 2, m), rng.uniform(0.1, 2, m), gamma=1e4)
    v = B @ rng.uniform(prob.umin, prob.umax) * scale
    res = ip(prob, v)
    assert res.status != "max_iter"
    assert in_box(prob, res.u)
    np.testing.assert_allclose(res.u, wls(prob, v).u, atol=1e-6)
    assert in_box(prob, fxp(prob, v, max_iter=50).u)
