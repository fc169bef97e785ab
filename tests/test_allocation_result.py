"""AllocationResult.build: the derived fields (B u, v - B u, saturation) against their definitions, with
the problem's cached saturation thresholds following every new box."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import random_allocation_problem
from workbench.allocation import AllocationResult, saturation_flags
from workbench.qp import Status


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_build_derives_what_the_definitions_give_on_every_box(seed, at_bounds):
    rng = np.random.default_rng(seed)
    prob, _ = random_allocation_problem(rng, 8, 3)
    for _ in range(3):  # the same problem object, then new boxes (with_data): the cache must follow
        u = rng.uniform(prob.umin, prob.umax)
        pinned = rng.random(prob.m) < at_bounds
        u[pinned] = np.where(rng.random(pinned.sum()) < 0.5, prob.umin[pinned], prob.umax[pinned])
        v = prob.B @ u + 1e-12 * rng.standard_normal(prob.k)  # "solved" claims B u = v: the build checks it
        res = AllocationResult.build(prob, v, u, method="test", status="solved")
        np.testing.assert_array_equal(res.saturation, saturation_flags(u, prob.umin, prob.umax))
        np.testing.assert_allclose(res.achieved, prob.B @ u)
        np.testing.assert_allclose(res.unallocated, v - prob.B @ u)
        assert res.status is Status.SOLVED
        assert set(np.unique(res.saturation)) <= {-1, 0, 1}
        assert (res.saturation[pinned] != 0).all()
        prob = prob.with_data(umin=prob.umin - rng.uniform(0, 1, prob.m), umax=prob.umax * rng.uniform(0.2, 1))
