"""workbench.factorization: factorisations (3.7), QR, (6.32), (4.3), T (3.9) with (3.21), (3.29),
the AMS and Pi polytopes and the volume ratio (4.1) against brute force."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull, HalfspaceIntersection

from workbench.allocation import attainability_gap, attainable
from workbench.errors import BoundsError, DimensionError, NonFiniteError, RankError
from workbench.factorization import (
    attainable_set,
    equal_singular_value_factorization,
    ninv_factorization,
    pi_polytope,
    qr_factorization,
    svd_factorization,
    transform_effectiveness,
    transform_inverse,
    transform_virtual,
    transformation,
    volume_ratio,
)

SEEDS = st.integers(0, 2**31 - 1)
FAST = settings(max_examples=20, deadline=None)


def _plant(rng, n=4, k=2, m=5):
    """Bu (n x m) of rank k."""
    return rng.standard_normal((n, k)) @ rng.standard_normal((k, m))


def _box(rng, m):
    return -rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m)


# --- factorisations ---------------------------------------------------------------------------------


@pytest.mark.parametrize("factorize", [svd_factorization, qr_factorization, equal_singular_value_factorization])
def test_factorizations_reproduce_bu_with_full_rank_factors(rng, factorize):
    Bu = _plant(rng, n=5, k=3, m=6)
    Bv, B = factorize(Bu)
    assert Bv.shape == (5, 3) and B.shape == (3, 6)
    assert np.allclose(Bv @ B, Bu)
    assert np.linalg.matrix_rank(Bv) == 3 and np.linalg.matrix_rank(B) == 3


def test_equal_singular_value_factorization_has_unit_singular_values(rng):
    _, B = equal_singular_value_factorization(_plant(rng, n=4, k=3, m=7))
    assert np.allclose(np.linalg.svd(B, compute_uv=False), 1.0)


def test_ninv_factorization_has_pn_as_right_inverse(rng):
    Bu = _plant(rng, n=4, k=2, m=5)
    Pn = np.diag(rng.uniform(0.5, 2, 5)) @ np.sign(rng.standard_normal((5, 2)))
    Bv, Bn = ninv_factorization(Bu, Pn)
    assert np.allclose(Bv @ Bn, Bu)
    assert np.allclose(Bn @ Pn, np.eye(2))  # (4.5)
    with pytest.raises(RankError, match="rank"):
        ninv_factorization(Bu, np.column_stack([Pn[:, 0], Pn[:, 0]]))


def test_transformation_relations_3_10_3_11_3_21_3_29(rng):
    Bu = _plant(rng, n=4, k=2, m=5)
    Bv1, B1 = svd_factorization(Bu)
    Bv2, B2 = qr_factorization(Bu)
    T = transformation(Bv1, Bv2)
    assert np.allclose(Bv1 @ T, Bv2)
    assert np.allclose(transform_effectiveness(T, B1), B2)
    v1 = rng.standard_normal(2)
    v2 = transform_virtual(T, v1)
    assert np.allclose(Bv1 @ v1, Bv2 @ v2)  # same effect on the plant (3.20)
    P1 = np.linalg.pinv(B1)
    P2 = transform_inverse(T, P1)
    assert np.allclose(B2 @ P2, np.eye(2))  # still a right inverse
    assert np.allclose(P1 @ v1, P2 @ v2)  # Corollary 3.5.1


# --- polytopes against brute force --------------------------------------------------------------------


def _brute_phi(B, umin, umax):
    corners = np.array(list(itertools.product(*zip(umin, umax)))) @ B.T
    return ConvexHull(corners)


def _reference_pi_volume(B, P, umin, umax):
    """Pi from its half-space description by Qhull's half-space intersection (a different algorithm
    from the vertex enumeration under test; reliable for k <= 3), with the interior point 0."""
    G = P @ np.linalg.inv(B @ P)
    halfspaces = np.column_stack([np.vstack([G, -G]), -np.concatenate([umax, -umin])])
    return ConvexHull(HalfspaceIntersection(halfspaces, np.zeros(B.shape[0])).intersections).volume


def _zonotope_volume(B, umin, umax):
    """V(Phi) = sum over k-subsets S of |det B_S| prod_{i in S} (umax_i - umin_i) (zonotope formula)."""
    k, m = B.shape
    return sum(abs(np.linalg.det(B[:, list(S)])) * np.prod((umax - umin)[list(S)])
               for S in itertools.combinations(range(m), k))


@FAST
@given(seed=SEEDS, shape=st.sampled_from([(2, 3), (2, 5), (3, 4), (3, 6)]))
def test_volume_ratio_matches_brute_force(seed, shape):
    k, m = shape
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umin, umax = _box(rng, m)
    P = np.linalg.pinv(B) if seed % 2 else np.diag(1 / umax) @ B.T @ np.linalg.inv(B @ np.diag(1 / umax) @ B.T)
    phi = attainable_set(B, umin, umax)
    hull = _brute_phi(B, umin, umax)
    assert np.isclose(phi.volume, hull.volume, rtol=1e-9)
    assert len(phi.vertices) == len(hull.vertices)
    ratio = volume_ratio(B, P, umin, umax)
    assert np.isclose(ratio, _reference_pi_volume(B, P, umin, umax) / hull.volume, rtol=1e-8)
    assert 0 < ratio <= 1 + 1e-12


@FAST
@given(seed=SEEDS)
def test_volume_ratio_is_invariant_under_factorization_3_38(seed):
    rng = np.random.default_rng(seed)
    B1 = rng.standard_normal((3, 6))
    umin, umax = _box(rng, 6)
    T = rng.standard_normal((3, 3)) + 2 * np.eye(3)
    P1 = np.linalg.pinv(B1)
    B2, P2 = transform_effectiveness(T, B1), transform_inverse(T, P1)
    r1, r2 = volume_ratio(B1, P1, umin, umax), volume_ratio(B2, P2, umin, umax)
    assert np.isclose(r1, r2, rtol=1e-9)
    # while each volume scales by |det T^-1| (3.36)-(3.37)
    v1, v2 = attainable_set(B1, umin, umax).volume, attainable_set(B2, umin, umax).volume
    assert np.isclose(v2, v1 / abs(np.linalg.det(T)), rtol=1e-9)


@settings(max_examples=10, deadline=None)
@given(seed=SEEDS, shape=st.sampled_from([(4, 8), (5, 10), (3, 9)]))
def test_ams_volume_matches_the_zonotope_formula_at_allocation_sizes(seed, shape):
    k, m = shape
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umin, umax = _box(rng, m)
    assert np.isclose(attainable_set(B, umin, umax).volume, _zonotope_volume(B, umin, umax), rtol=1e-8)


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS, shape=st.sampled_from([(2, 4), (3, 5), (3, 7)]))
def test_pi_of_vertex_spanned_inverses_matches_the_reference(seed, shape):
    """NINV-like P (columns are box vertices): Theta(P) has degenerate vertices on box corners."""
    k, m = shape
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((k, m))
    umax = rng.uniform(0.5, 2.0, m)
    P = umax[:, None] * np.sign(rng.standard_normal((m, k)))
    if abs(np.linalg.det(B @ P)) < 1e-6:
        return
    assert np.isclose(pi_polytope(B, P, -umax, umax).volume, _reference_pi_volume(B, P, -umax, umax), rtol=1e-8)


def test_k_equals_one_intervals():
    B = np.array([[1.0, -2.0, 0.5]])
    umin, umax = -np.ones(3), np.array([1.0, 2.0, 1.0])
    phi = attainable_set(B, umin, umax)
    assert np.isclose(phi.volume, (1 + 4 + 0.5) - (-1 - 2 - 0.5))
    P = np.array([[1.0], [0.0], [0.0]])  # only actuator 0: Pi = [-1, 1]
    assert np.isclose(pi_polytope(B, P, umin, umax).volume, 2.0)
    assert np.isclose(volume_ratio(B, P, umin, umax), 2.0 / 9.0)


def test_pi_of_a_degenerate_inverse_has_zero_volume(rng):
    B = rng.standard_normal((2, 4))
    P = np.column_stack([np.ones(4), np.ones(4)])
    assert pi_polytope(B, P, -np.ones(4), np.ones(4)).volume == 0.0


def test_polytope_membership_agrees_with_the_lp_attainability_test(rng):
    B = rng.standard_normal((3, 6))
    umin, umax = _box(rng, 6)
    phi = attainable_set(B, umin, umax)
    for _ in range(30):
        v = 3 * rng.standard_normal(3)
        assert phi.contains(v) == attainable(B, v, umin, umax)
        assert (attainability_gap(B, v, umin, umax) > 0) == (not attainable(B, v, umin, umax))


# --- bad input --------------------------------------------------------------------------------------


def test_bad_input_errors(rng):
    B = rng.standard_normal((2, 4))
    with pytest.raises(BoundsError):
        attainable_set(B, np.ones(4), -np.ones(4))
    with pytest.raises(DimensionError):
        attainable_set(B, -np.ones(3), np.ones(3))
    with pytest.raises(NonFiniteError):
        attainable_set(np.array([[np.nan, 1, 1, 1], [1, 2, 3, 4]]), -1, 1)
    with pytest.raises(RankError, match="rank 1"):
        attainable_set(np.vstack([B[0], 2 * B[0]]), -1, 1)
    with pytest.raises(DimensionError, match="P"):
        volume_ratio(B, np.ones((3, 2)), -1, 1)
    with pytest.raises(RankError):
        transformation(np.ones((3, 2)), np.ones((3, 2)))
    with pytest.raises(TypeError, match="umin"):
        attainable(B, np.zeros(2))
