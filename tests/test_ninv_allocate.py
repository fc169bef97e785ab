"""ninv_allocate / tinv_allocate: the shift (8.47)-(8.49), u always in the box, the status."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solvers import allocate, make_allocator
from solvers.ninv import normalized_inverse
from workbench.allocation import AllocationProblem
from workbench.errors import BoundsError, DimensionError, RankError, UnknownOptionError


def random_problem(seed, k=3, m=6):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umin = -rng.uniform(0.5, 2.0, m)
    umax = rng.uniform(0.5, 2.0, m)
    return AllocationProblem(B, umin, umax), rng


@pytest.mark.parametrize("method", ["ninv", "tinv"])
def test_box_centre_is_allocated_exactly(method):
    """v = B (umax + umin)/2 is v' = 0 after the shift (8.49), so u is the centre of the box."""
    prob, _ = random_problem(1)
    centre = 0.5 * (prob.umin + prob.umax)
    res = allocate(prob, prob.B @ centre, method=method)
    np.testing.assert_allclose(res.u, centre, atol=1e-12)
    assert res.status == "solved" and res.allocation_error < 1e-12


def test_feasible_v_in_pi_is_met_and_matches_the_generalized_inverse():
    prob, rng = random_problem(2)
    half, shift = 0.5 * (prob.umax - prob.umin), -0.5 * (prob.umax + prob.umin)
    inv = normalized_inverse(prob.B, half)
    G = inv.allocation_matrix
    for _ in range(20):
        direction = rng.standard_normal(3)
        scale = 0.99 / np.max(np.abs(G @ direction) / half)     # G v' just inside the shifted box
        v = scale * direction - prob.B @ shift
        res = allocate(prob, v, method="ninv")
        assert res.status == "solved"
        np.testing.assert_allclose(prob.B @ res.u, v, atol=1e-10)
        np.testing.assert_allclose(res.u, G @ (v + prob.B @ shift) - shift, atol=1e-12)


def test_unattainable_v_is_saturated_and_flagged():
    prob, _ = random_problem(3)
    res = allocate(prob, 100.0 * np.ones(3), method="ninv")
    assert res.status == "infeasible"
    assert (res.u >= prob.umin).all() and (res.u <= prob.umax).all()
    assert (res.saturation != 0).any()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), scale=st.floats(0.0, 20.0))
def test_u_never_leaves_the_box(seed, scale):
    prob, rng = random_problem(seed, k=2, m=4)
    v = scale * rng.standard_normal(2)
    res = allocate(prob, v, method="ninv")
    assert (res.u >= prob.umin).all() and (res.u <= prob.umax).all()
    attained = np.linalg.norm(prob.B @ res.u - v) <= 1e-9 * (1 + np.linalg.norm(v))
    assert (res.status == "solved") == attained


def test_precomputed_inverse_and_stateless_allocator():
    prob, rng = random_problem(4)
    half = 0.5 * (prob.umax - prob.umin)
    inv = normalized_inverse(prob.B, half)
    v = 0.1 * rng.standard_normal(3)
    direct = allocate(prob, v, method="ninv")
    reused = allocate(prob, v, method="ninv", inverse=inv)
    np.testing.assert_allclose(direct.u, reused.u, atol=1e-14)
    alloc = make_allocator("ninv", prob)
    np.testing.assert_allclose(alloc(v).u, direct.u, atol=1e-14)
    assert direct.info["volume_ratio"] == pytest.approx(inv.volume_ratio)


def test_inverse_options_pass_through():
    """TINV's start/split/optimizer and NINV's refine reach the generalized inverse."""
    prob, rng = random_problem(6, k=2, m=4)
    half = 0.5 * (prob.umax - prob.umin)
    v = 0.05 * rng.standard_normal(2)
    res = allocate(prob, v, method="tinv", start="wpinv", split="pivoted", keep_best=True, max_evaluations=50)
    inverse = res.info["inverse"]
    assert inverse.info["start"] == "wpinv" and inverse.info["split"] == "pivoted" and inverse.candidates <= 50
    refined = allocate(prob, v, method="ninv", refine=True).info["inverse"]
    assert "refine_time" in refined.info
    assert refined.volume_ratio >= normalized_inverse(prob.B, half).volume_ratio


def test_allocation_bad_input():
    prob, _ = random_problem(5)
    with pytest.raises(UnknownOptionError, match="bogus"):
        allocate(prob, np.zeros(3), method="ninv", bogus=1)
    with pytest.raises(UnknownOptionError, match="search"):
        allocate(prob, np.zeros(3), method="tinv", search="fast")
    deficient = AllocationProblem(np.vstack([prob.B[:2], prob.B[0] + prob.B[1]]), prob.umin, prob.umax)
    with pytest.raises(RankError, match="ninv.*rank 2"):
        allocate(deficient, np.zeros(3), method="ninv")
    other = normalized_inverse(np.random.default_rng(0).standard_normal((2, 6)), np.ones(6))
    with pytest.raises(DimensionError, match="inverse"):
        allocate(prob, np.zeros(3), method="ninv", inverse=other)
    fixed = AllocationProblem(prob.B, prob.umin, np.where(np.arange(6) == 2, prob.umin, prob.umax))
    with pytest.raises(BoundsError, match="umin < umax"):
        allocate(fixed, np.zeros(3), method="ninv")
