"""The generated C WPINV / RPINV / ERPINV against solvers.pinv."""

from __future__ import annotations

import numpy as np
import pytest

from problems.ca_sets import random_cases
from solvers import allocate
from solvers.embedded.cbind import CPinv, python_status_in_c_terms
from workbench.errors import RankError


@pytest.mark.parametrize("method", ["wpinv", "rpinv", "erpinv"])
@pytest.mark.parametrize("m, k", [(4, 3), (10, 5)])
def test_c_pinv_family_matches_python(method, m, k):
    c = CPinv(method, m, k)
    for feasible in (True, False):
        for case in random_cases(7, m, k, 40, feasible=feasible, wu="dense", up="random"):
            p = case.problem
            py = allocate(p, case.v, method=method)
            c.set_problem(p.W, p.B, p.umin, p.umax, up=p.up)
            u, status = c.solve(case.v)
            assert status == python_status_in_c_terms(py, method)
            np.testing.assert_allclose(u, py.u, atol=1e-11)


def test_c_erpinv_with_a_priority_list():
    c = CPinv("erpinv", 4, 3, priority=[2, 0])
    transformed = 0
    for case in random_cases(9, 4, 3, 60, feasible=False):
        p = case.problem
        py = allocate(p, case.v, method="erpinv", priority=[2, 0])
        c.set_problem(p.W, p.B, p.umin, p.umax)
        u, status = c.solve(case.v)
        assert status == python_status_in_c_terms(py, "erpinv")
        np.testing.assert_allclose(u, py.u, atol=1e-11)
        transformed += py.info["transformed_steps"] > 0
    assert transformed >= 5  # the priority steps were exercised


def test_c_pinv_float_build_and_rank_error():
    c = CPinv("rpinv", 10, 5, precision="float")
    for case in random_cases(8, 10, 5, 30, feasible=False):
        p = case.problem
        c.set_problem(p.W, p.B, p.umin, p.umax)
        u, status = c.solve(case.v)
        py = allocate(p, case.v, method="rpinv")
        assert status == python_status_in_c_terms(py, "rpinv")
        assert np.abs(u - py.u).max() <= 1e-4 * max(1.0, np.abs(py.u).max())
    B = np.ones((5, 10))
    c.set_problem(np.eye(10), B, -np.ones(10), np.ones(10))
    with pytest.raises(RankError):
        c.solve(np.zeros(5))
