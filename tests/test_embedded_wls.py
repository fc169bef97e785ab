"""The generated C active-set WLS against solvers.wls (cold start and the hot-started allocator)."""

from __future__ import annotations

import numpy as np
import pytest

from problems.ca_sets import random_cases
from solvers import allocate, make_allocator
from solvers.embedded.cbind import CWLS
from workbench.qp import Status


def c_status(py):
    """The status the C mirror gives for a Python result: its "solved" is the converged (6.1) optimum without
    the gamma certificate, where Python says "inexact" when that optimum misses v beyond the tolerance."""
    return Status.SOLVED if py.status is Status.INEXACT else py.status


@pytest.mark.parametrize("m, k", [(4, 3), (10, 5)])
def test_c_wls_matches_python(m, k):
    c = CWLS(m, k)
    for feasible in (True, False):
        for case in random_cases(13, m, k, 40, feasible=feasible, wu="diagonal", up="random"):
            p = case.problem
            py = allocate(p, case.v, method="wls")
            c.set_problem(p.Wu, p.Wv, p.gamma, p.B, p.umin, p.umax, up=p.up)
            u, status = c.solve(case.v)
            assert status == c_status(py)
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
        assert status == c_status(r)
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
