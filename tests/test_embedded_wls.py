"""The generated C active-set WLS against solvers.wls (cold start and the hot-started allocator)."""

from __future__ import annotations

import numpy as np
import pytest

from problems.ca_sets import random_cases
from solvers import allocate, make_allocator
from solvers.embedded.cbind import CWLS, python_status_in_c_terms


@pytest.mark.parametrize("m, k", [(4, 3), (10, 5)])
def test_c_wls_matches_python(m, k):
    c = CWLS(m, k)
    for feasible in (True, False):
        for case in random_cases(13, m, k, 40, feasible=feasible, wu="diagonal", up="random"):
            p = case.problem
            py = allocate(p, case.v, method="wls")
            c.set_problem(p.Wu, p.Wv, p.gamma, p.B, p.umin, p.umax, up=p.up)
            u, status = c.solve(case.v)
            assert status == python_status_in_c_terms(py, "wls")
            np.testing.assert_allclose(u, py.u, atol=1e-10)
            assert (u >= p.umin).all() and (u <= p.umax).all()


def test_c_wls_hot_start_follows_the_python_allocator():
    case = next(random_cases(14, 10, 5, 1, feasible=False))
    p = case.problem
    py = make_allocator("wls", p, hot_start=True)
    c = CWLS(10, 5, hot_start=True)
    c.set_problem(p.Wu, p.Wv, p.gamma, p.B, p.umin, p.umax, up=p.up)
    for step in range(30):
        v = case.v * np.cos(0.15 * step)
        r = py(v)
        u, status = c.solve(v)
        assert status == python_status_in_c_terms(r, "wls")
        assert c.iterations == r.iterations
        np.testing.assert_allclose(u, r.u, atol=1e-10)


def test_c_wls_max_iter_keeps_u_in_the_box():
    case = next(random_cases(15, 10, 5, 1, feasible=False))
    p = case.problem
    c = CWLS(10, 5, max_iter=1)
    c.set_problem(p.Wu, p.Wv, p.gamma, p.B, p.umin, p.umax)
    u, status = c.solve(case.v)
    assert status == "max_iter"
    assert (u >= p.umin).all() and (u <= p.umax).all()
