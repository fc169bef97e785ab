"""Fixed-point allocation (solvers.fxp) converges to the WLS solution of (6.1)."""

import numpy as np
import pytest

from problems.ca_sets import random_cases, thesis_example_664
from solvers import allocate
from solvers.fxp import fxp
from solvers.wls import wls
from workbench.errors import DimensionError, NonFiniteError, UnknownOptionError


def cost(prob, u, v) -> float:
    """(6.1a) with Wu = I, up = 0 (example (6.64))."""
    return float(u @ u + prob.gamma * prob.virtual_error(u, v))


def in_box(prob, u) -> bool:
    return bool(np.all(u >= prob.umin) and np.all(u <= prob.umax))


@pytest.mark.parametrize("which", [0, 1])
def test_fxp_converges_to_wls_on_example_664(which):
    prob, v_fea, v_inf = thesis_example_664()
    v = (v_fea, v_inf)[which]
    res = fxp(prob, v, gamma=100.0, max_iter=200_000, tol=1e-13)
    # gamma = 100 misses the attainable v_fea by far more than the "solved" tolerance: "inexact"
    assert res.status == ("inexact", "infeasible")[which]
    np.testing.assert_allclose(res.u, wls(prob, v, gamma=100.0).u, atol=1e-8)


@pytest.mark.parametrize("feasible", [True, False])
def test_fxp_converges_to_wls_on_random_sets_with_preferred_position(feasible):
    # up != 0: QCAT's fxp_alloc would use v instead of v - B up here and converge elsewhere
    for case in random_cases(3, 6, 3, 4, feasible=feasible, wu="diagonal", wv="diagonal", up="random"):
        prob, v = case.problem, case.v
        res = fxp(prob, v, gamma=10.0, max_iter=200_000, tol=1e-13)
        assert res.status != "max_iter"
        np.testing.assert_allclose(res.u, wls(prob, v, gamma=10.0).u, atol=1e-7)


def test_fxp_default_is_an_approximation_inside_the_box():
    prob, v_fea, v_inf = thesis_example_664()
    for v, limit in ((v_fea, 200), (v_inf, 400)):  # the limits of Tables 6.1 and 6.4
        res = allocate(prob, v, method="fxp", max_iter=limit, tol=0.0)
        assert res.info.get("method_status", res.status) == "max_iter" and res.iterations == limit
        assert res.status == ("max_iter" if v is v_fea else "infeasible")  # v_inf: certified unattainable
        assert in_box(prob, res.u)
        # a fixed-point step never increases the (6.1) cost: better than the start (box centre)
        start = 0.5 * (prob.umin + prob.umax)
        assert cost(prob, res.u, v) < cost(prob, start, v)


def test_more_iterations_reduce_the_error():
    prob, v_fea, _ = thesis_example_664()
    exact = wls(prob, v_fea).u
    errors = [np.abs(fxp(prob, v_fea, max_iter=n).u - exact).max() for n in (50, 200, 2000)]
    assert errors[0] > errors[1] > errors[2]


def test_tol_zero_runs_every_iteration():
    prob, v_fea, _ = thesis_example_664()
    qcat = fxp(prob, v_fea, gamma=1.0, max_iter=3000, tol=0.0)
    assert qcat.iterations == 3000 and qcat.status == "max_iter"
    early = fxp(prob, v_fea, gamma=1.0, max_iter=3000)
    # fxp converged, but gamma = 1 leaves B u 1.06 away from the attainable v: "inexact", not "solved"
    assert early.iterations < 3000
    assert early.status == "inexact" and np.abs(early.unallocated).max() > 1.0
    np.testing.assert_allclose(early.u, qcat.u, atol=1e-10)


def test_bad_input():
    prob, v_fea, _ = thesis_example_664()
    with pytest.raises(DimensionError, match="v"):
        fxp(prob, np.ones(2))
    with pytest.raises(NonFiniteError, match="v"):
        fxp(prob, np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(UnknownOptionError, match="imax"):
        fxp(prob, v_fea, imax=10)
    with pytest.raises(ValueError, match="tol"):
        fxp(prob, v_fea, tol=-1.0)
    with pytest.raises(ValueError, match="gamma"):
        fxp(prob, v_fea, gamma=0.0)
    with pytest.raises(DimensionError, match="u0"):
        fxp(prob, v_fea, u0=np.ones(4))


def test_reported_step_is_the_last_change():
    prob, v_fea, _ = thesis_example_664()
    a = fxp(prob, v_fea, max_iter=10, tol=0.0)
    b = fxp(prob, v_fea, max_iter=11, tol=0.0)
    assert a.info["step"] > 0
    np.testing.assert_allclose(b.info["step"], np.abs(b.u - a.u).max(), rtol=1e-12)
