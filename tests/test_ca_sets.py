"""The random allocation sets of section 6.5 (problems.ca_sets): where the v lie."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from problems.ca_sets import ams_radius, random_allocation_problem, random_cases


def _attainable(B, umin, umax, v) -> bool:
    """An independent check: is there a u in the box with B u = v (an LP feasibility problem)?"""
    res = linprog(np.zeros(B.shape[1]), A_eq=B, b_eq=v, bounds=list(zip(umin, umax)), method="highs")
    return res.status == 0


@pytest.mark.parametrize("m, k", [(10, 5), (50, 25)])
def test_boundary_v_is_attainable_and_near_the_boundary(m, k):
    """v = s rho(c) c with s in [0.9, 1]: attainable, and 12 % further out it is not (1 / 0.9 < 1.12)."""
    for case in random_cases(3, m, k, 10, placement="boundary"):
        prob, v = case.problem, case.v
        assert case.placement == "boundary"
        assert _attainable(prob.B, prob.umin, prob.umax, v)
        assert not _attainable(prob.B, prob.umin, prob.umax, 1.12 * v)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 4))
def test_ams_radius_is_the_reach_of_the_box_in_that_direction(seed, k):
    """rho(c) c is attainable and (1 + 1e-6) rho(c) c is not, for any direction."""
    rng = np.random.default_rng(seed)
    m = k + 3
    B = rng.standard_normal((k, m))
    umin, umax = -rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m)
    c = rng.standard_normal(k)
    c /= np.linalg.norm(c)
    rho = ams_radius(B, umin, umax, c)
    assert rho > 0
    assert _attainable(B, umin, umax, (1 - 1e-9) * rho * c)
    assert not _attainable(B, umin, umax, (1 + 1e-6) * rho * c)


def test_interior_cells_keep_their_seeds_and_infeasible_ignore_the_placement():
    interior = next(random_cases(0, 10, 5, 1))
    rng = np.random.default_rng((0, 10, 5, 1, 0, 0, 0, 0))  # the cell tuple the interior placement always had
    _, v = random_allocation_problem(rng, 10, 5)
    np.testing.assert_array_equal(interior.v, v)
    a = next(random_cases(0, 10, 5, 1, feasible=False))
    b = next(random_cases(0, 10, 5, 1, feasible=False, placement="boundary"))
    np.testing.assert_array_equal(a.v, b.v)


def test_unknown_placement_is_a_clear_error():
    with pytest.raises(ValueError, match="placement"):
        next(random_cases(0, 10, 5, 1, placement="edge"))
    with pytest.raises(ValueError, match="placement"):
        random_allocation_problem(np.random.default_rng(0), 10, 5, placement="edge")
