"""Hostile inputs to every allocation method: a v near the float range, empty and complex data.

"infeasible" is checked against a closed form (|v_i| beyond max |B_i u| over the box), "solved" against the
LP attainability test of workbench.allocation (HiGHS), and the returned u against the box.
"""

import re

import numpy as np
import pytest

from solvers import ALLOCATORS, allocate
from workbench.allocation import AllocationProblem, AllocationResult, attainable
from workbench.errors import ArgumentTypeError, DimensionError, NonFiniteError
from workbench.qp import Status

# the methods' own arithmetic overflows on demands near the float range; what is tested is the status
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

#: Methods that need more than (prob, v): ganging needs its gang matrix G.
NEEDS_OPTIONS = {"ganging"}
#: fxp's default 100 iterations stop short of its 1e-12 tolerance (an honest "max_iter"): give it room.
OPTIONS = {"fxp": {"max_iter": 5000}}
#: Methods that form sqrt(gamma) Wv v (gamma = 1e6) as data of a least-squares problem.
WEIGHTED_LSQ = {"wls", "dynamic"}
METHODS = [name for name in ALLOCATORS if name not in NEEDS_OPTIONS]

HUGE = [np.array([1e300, -1e300]), np.array([-1e307, 1e307]), np.array([1e300, 0.0])]


@pytest.fixture(scope="module")
def prob():
    rng = np.random.default_rng(7)
    return AllocationProblem(rng.standard_normal((2, 5)), -1.0, 1.0)


def _in_box(prob, u) -> bool:
    return bool(np.isfinite(u).all() and prob.box_violation(u) == 0.0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("v", HUGE, ids=["opposite", "near-max", "one-axis"])
def test_huge_v_is_infeasible_with_a_finite_u_in_the_box(prob, method, v):
    assert (np.abs(v) > np.abs(prob.B).sum(axis=1)).any()  # beyond max |B_i u| over the box [-1, 1]: unattainable
    res = allocate(prob, v, method=method, **OPTIONS.get(method, {}))
    if method in WEIGHTED_LSQ and np.abs(v).max() > 1e304:
        # sqrt(gamma) v overflows in their least-squares data: an honest failure, still a u in the box
        assert res.status in (Status.INFEASIBLE, Status.NUMERICAL_ERROR), (res.status, res.info)
    else:
        assert res.status is Status.INFEASIBLE, (res.status, res.info)
    assert _in_box(prob, res.u)


@pytest.mark.parametrize("method", METHODS)
def test_attainable_v_is_still_solved(prob, method):
    v = prob.B @ np.array([0.3, -0.2, 0.1, 0.0, -0.25])
    assert attainable(prob, v)
    res = allocate(prob, v, method=method, **OPTIONS.get(method, {}))
    assert res.status is Status.SOLVED, (res.status, res.info)
    assert _in_box(prob, res.u)
    assert np.abs(prob.B @ res.u - v).max() <= 1e-5


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("v, error", [(np.array([0.1 + 1e-3j, 0.2]), ArgumentTypeError),
                                      (np.array([np.nan, 0.2]), NonFiniteError),
                                      (np.array([np.inf, 0.2]), NonFiniteError)], ids=["complex", "nan", "inf"])
def test_every_method_rejects_complex_and_non_finite_v(prob, method, v, error):
    with pytest.raises(error, match="v"):
        allocate(prob, v, method=method, **OPTIONS.get(method, {}))


@pytest.mark.parametrize("shape", [(0, 3), (2, 0), (0, 0)])
def test_empty_B_is_rejected_with_its_shape(shape):
    with pytest.raises(DimensionError, match=r"^B: .*" + re.escape(str(shape))):
        AllocationProblem(np.zeros(shape), -1.0, 1.0)


@pytest.mark.parametrize("name", ["B", "umin", "umax", "Wu", "Wv", "up"])
def test_complex_problem_data_is_rejected_by_name(name):
    data = {"B": np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 1.0]]), "umin": -np.ones(3), "umax": np.ones(3),
            "Wu": np.eye(3), "Wv": np.eye(2), "up": np.zeros(3)}
    data[name] = data[name] + 1e-9j
    with pytest.raises(ArgumentTypeError, match=rf"^{name}: .*complex"):
        AllocationProblem(**data)


def test_complex_B_in_with_data_is_rejected(prob):
    with pytest.raises(ArgumentTypeError, match="^B: .*complex"):
        prob.with_data(B=prob.B + 1e-9j)


def test_build_checks_the_claim_and_keeps_the_methods_own_status(prob):
    u = np.array([0.3, -0.2, 0.1, 0.0, -0.25])
    off = prob.B @ u + np.array([1e-2, 0.0])  # attainable, but u misses it by far more than the tolerance
    assert attainable(prob, off)
    res = AllocationResult.build(prob, off, u, method="test", status="solved")
    assert res.status is Status.NUMERICAL_ERROR and res.info["method_status"] == "solved"
    stopped = AllocationResult.build(prob, HUGE[0], u, method="test", status="max_iter")
    assert stopped.status is Status.INFEASIBLE and stopped.info["method_status"] == "max_iter"
    nan = AllocationResult.build(prob, prob.B @ u, np.full(5, np.nan), method="test", status="solved")
    assert nan.status is Status.NUMERICAL_ERROR
    exact = AllocationResult.build(prob, prob.B @ u, u, method="test", status="solved")
    assert exact.status is Status.SOLVED and "method_status" not in exact.info
