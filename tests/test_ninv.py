"""NINV (chapter 4) and TINV (4.2): volume ratios against an independent brute force, the
examples of section 4.5, the k = 1 closed form, factorisation properties and bad input."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from problems.ca_sets import ninv_example_1, ninv_example_2
from solvers.ninv import normalized_inverse, normalized_volume, tailored_inverse, zonotope_volume
from workbench.errors import BoundsError, DimensionError, NonFiniteError, RankError

# --- independent reference: polytopes by brute-force vertex enumeration and Quickhull volumes ---------


def ams_volume(B, umax):
    """V(Phi): convex hull of B times all 2^m vertices of the box."""
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=B.shape[1])))
    images = (signs * umax) @ B.T
    if B.shape[0] == 1:
        return images.max() - images.min()
    return ConvexHull(images).volume


def pi_volume(B, P, umax):
    """V(Pi(P)) = V(B (R(P) cap Omega)) (3.31)-(3.32), with Pi's vertices found by solving every
    system of k active bounds |(P v)_i| = umax_i and keeping the feasible solutions."""
    k = B.shape[0]
    P = P @ np.linalg.inv(B @ P)                      # the same range, now B P = I: Pi = {v : P v in Omega}
    rows = np.vstack([P, -P])
    rhs = np.concatenate([umax, umax])
    vertices = []
    for active in itertools.combinations(range(len(rows)), k):
        A = rows[list(active)]
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        v = np.linalg.solve(A, rhs[list(active)])
        if (rows @ v <= rhs * (1 + 1e-9) + 1e-12).all():
            vertices.append(v)
    vertices = np.array(vertices)
    if k == 1:
        return vertices.max() - vertices.min()
    return ConvexHull(vertices).volume


def ratio(B, P, umax):
    return pi_volume(B, P, umax) / ams_volume(B, umax)


def brute_force_ninv(B, umax):
    """Best volume ratio over all k-tuples of vertices of Omega as generalized-inverse columns."""
    k, m = B.shape
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=m - 1)))
    vertices = np.hstack([np.ones((len(signs), 1)), signs]) * umax
    best = 0.0
    for cols in itertools.combinations(range(len(vertices)), k):
        P = vertices[list(cols)].T
        if abs(np.linalg.det(B @ P)) > 1e-9 * np.abs(B).max() ** k * umax.max() ** k:
            best = max(best, ratio(B, P, umax))
    return best


def wpinv_p(B, umax):
    """Weighted pseudoinverse (2.8b) with W = diag(1/umax): W^-1 B' (B W^-1 B')^-1."""
    Winv = np.diag(umax)
    return Winv @ B.T @ np.linalg.inv(B @ Winv @ B.T)


def random_case(seed, k, m):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((k, m)), rng.uniform(0.5, 2.0, m)


# --- the examples of section 4.5 ----------------------------------------------------------------------


def test_example_1_reproduces_the_thesis():
    Bu, umax = ninv_example_1()
    inv = normalized_inverse(Bu, umax)
    np.testing.assert_array_equal(inv.P.ravel(), [5.0, -8.0, 8.0])
    np.testing.assert_allclose(inv.Bv.ravel(), [113.0, -339.0], rtol=1e-14)
    np.testing.assert_allclose(inv.B.ravel(), np.array([5.0, -7.0, 4.0]) / 113.0, rtol=1e-13)
    assert inv.volume_ratio == 1.0 and inv.method == "closed_form"
    B0 = Bu[:1]                                        # rank 1: the first row is a factor of Bu
    assert ratio(B0, inv.P, umax) == pytest.approx(1.0, rel=1e-12)


def test_example_2_is_computed_and_verified():
    Bu, umax = ninv_example_2()
    inv = normalized_inverse(Bu, umax)
    # the thesis' values are held out; check what we compute against the independent references
    assert inv.volume_ratio == pytest.approx(brute_force_ninv(Bu, umax), rel=1e-10)
    assert inv.volume_ratio == pytest.approx(ratio(Bu, inv.P, umax), rel=1e-10)
    assert inv.volume_ratio > ratio(Bu, wpinv_p(Bu, umax), umax) + 0.2     # "significantly higher"
    np.testing.assert_allclose(inv.Bv @ inv.B, Bu, atol=1e-12)
    np.testing.assert_array_equal(np.abs(inv.P), np.column_stack([umax, umax]))
    assert inv.shape == "square" and inv.saturation_number == 3


# --- volume ratio against the brute force -----------------------------------------------------------


@pytest.mark.parametrize("k, m", [(2, 3), (2, 4), (2, 5), (3, 4), (3, 5)])
@pytest.mark.parametrize("seed", range(3))
def test_ratio_equals_brute_force_over_vertex_tuples(seed, k, m):
    B, umax = random_case(seed, k, m)
    expected = brute_force_ninv(B, umax)
    for search in ("fast", "candidates"):
        inv = normalized_inverse(B, umax, search=search, baseline=False)
        assert inv.volume_ratio == pytest.approx(expected, rel=1e-9), search
        assert ratio(B, inv.P, umax) == pytest.approx(expected, rel=1e-9), search


def vertex_tuple_ratios(B, umax):
    """Volume ratio of every k-tuple of vertices of Omega (up to reflection) as the columns of P:
    V(Pi) = V_norm |det(B P)| with V_norm from the distinct row sign classes of P (Corollaries
    4.4.1-4.4.2: k = 2 two classes -> 2; k = 3 four -> 4/3, three -> 2), V(Phi) by Quickhull."""
    k, m = B.shape
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=m - 1)))
    vertices = np.hstack([np.ones((len(signs), 1)), signs])
    tuples = np.array(list(itertools.combinations(range(len(vertices)), k)))
    S = vertices[tuples].transpose(0, 2, 1)                        # (N, m, k) sign matrices
    relative = (S[..., 1:] * S[..., :1] < 0) @ (1 << np.arange(k - 1))   # row class per row
    classes = np.array([len(set(row)) for row in relative])
    vnorm = {2: {2: 2.0}, 3: {4: 4.0 / 3.0, 3: 2.0}}[k]
    volumes = np.array([vnorm.get(c, 0.0) for c in classes])
    dets = np.abs(np.linalg.det(B @ (S * umax[:, None])))
    return volumes * dets / ams_volume(B, umax), S


def test_vertex_tuple_formula_against_quickhull():
    """The brute force's volume formula against the independent vertex enumeration of Pi."""
    for k, m in [(2, 4), (3, 5)]:
        B, umax = random_case(k + m, k, m)
        ratios, S = vertex_tuple_ratios(B, umax)
        for j in np.random.default_rng(0).choice(len(S), 25, replace=False):
            expected = ratio(B, S[j] * umax[:, None], umax) if ratios[j] > 0 else 0.0
            assert ratios[j] == pytest.approx(expected, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("k, m", [(2, 6), (2, 7), (3, 6), (3, 7)])
def test_ratio_equals_vectorised_brute_force_up_to_m_7(k, m):
    """The exact fast selection equals the best of all vertex k-tuples (41664 triples at m = 7)."""
    for seed in range(4):
        B, umax = random_case(500 + seed, k, m)
        ratios, _ = vertex_tuple_ratios(B, umax)
        inv = normalized_inverse(B, umax, search="fast", baseline=False)
        assert inv.volume_ratio == pytest.approx(ratios.max(), rel=1e-9)
        assert ratio(B, inv.P, umax) == pytest.approx(ratios.max(), rel=1e-9)


@pytest.mark.parametrize("k, m", [(2, 6), (2, 8), (3, 6), (3, 7)])
def test_fast_selection_equals_the_candidate_search(k, m):
    for seed in range(8):
        B, umax = random_case(100 + seed, k, m)
        fast = normalized_inverse(B, umax, search="fast", baseline=False)
        table = normalized_inverse(B, umax, search="candidates", baseline=False)
        assert fast.volume_ratio == pytest.approx(table.volume_ratio, rel=1e-10)


def test_rank_deficient_rows_use_a_factorisation():
    """Bu with more rows than its rank (as example 1): the ratio is that of a full-rank factor."""
    B, umax = random_case(7, 2, 5)
    Bu = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, -3.0]]) @ B
    assert normalized_inverse(Bu, umax).volume_ratio == pytest.approx(normalized_inverse(B, umax).volume_ratio)


@pytest.mark.parametrize("k, m", [(2, 4), (2, 7), (3, 5), (3, 8)])
def test_ratio_at_least_wpinv(k, m):
    for seed in range(5):
        B, umax = random_case(200 + seed, k, m)
        inv = normalized_inverse(B, umax)
        assert inv.volume_ratio >= ratio(B, wpinv_p(B, umax), umax) * (1 - 1e-9)
        assert ratio(B, inv.P, umax) == pytest.approx(inv.volume_ratio, rel=1e-9)


def test_wpinv_baseline_is_returned_when_no_candidate_beats_it():
    """Section 4.4.3: a candidate is accepted only when it beats WPINV with W = diag(1/umax)."""
    for seed in range(40):
        B, umax = random_case(300 + seed, 2, 3)
        inv = normalized_inverse(B, umax)
        candidate = normalized_inverse(B, umax, baseline=False).volume_ratio
        wpinv = ratio(B, wpinv_p(B, umax), umax)
        assert (inv.method == "wpinv") == (wpinv > candidate * (1 + 1e-9))
        assert inv.volume_ratio == pytest.approx(max(candidate, wpinv), rel=1e-9)


# --- k = 1 closed form, normalised volumes ---------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_closed_form_k1_against_the_search(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 7))
    b = rng.standard_normal(m)
    Bu = np.outer(rng.standard_normal(3), b)
    umax = rng.uniform(0.5, 2.0, m)
    closed = normalized_inverse(Bu, umax)
    search = normalized_inverse(Bu, umax, search="candidates", baseline=False)
    assert closed.method == "closed_form" and search.method == "candidates"
    assert search.volume_ratio == pytest.approx(1.0, rel=1e-12) == closed.volume_ratio
    assert np.allclose(closed.P, search.P) or np.allclose(closed.P, -search.P)
    assert ratio(Bu[:1], closed.P, umax) == pytest.approx(1.0, rel=1e-12)


def test_normalised_volumes_of_theorem_4_4_1_and_corollary_4_4_2():
    assert normalized_volume(2, frozenset({0, 1})) == pytest.approx(2.0)                  # Fig. 4.3
    assert normalized_volume(3, frozenset({0, 1, 2, 3})) == pytest.approx(4.0 / 3.0)      # (4.17)
    for missing in range(4):                                                              # (4.29)
        assert normalized_volume(3, frozenset({0, 1, 2, 3} - {missing})) == pytest.approx(2.0)
    assert normalized_volume(3, frozenset({0, 1})) == 0.0                                 # rank < k
    assert normalized_volume(4, frozenset(range(8))) == pytest.approx(2.0**4 / 24)        # (4.17), k = 4


def test_zonotope_volume_against_convex_hull():
    for k, m in [(1, 3), (2, 5), (3, 6)]:
        B, umax = random_case(k * m, k, m)
        if k == 1:
            assert zonotope_volume(B * umax) == pytest.approx(2 * np.abs(B * umax).sum())
        else:
            assert zonotope_volume(B * umax) == pytest.approx(ams_volume(B, umax), rel=1e-10)


def test_k4_candidate_search_is_consistent():
    B, umax = random_case(11, 4, 6)
    inv = normalized_inverse(B, umax)
    assert inv.method == "candidates"
    assert inv.volume_ratio == pytest.approx(ratio(B, inv.P, umax), rel=1e-9)
    assert inv.volume_ratio >= ratio(B, wpinv_p(B, umax), umax) * (1 - 1e-9)


@pytest.mark.slow
def test_k4_candidate_search_against_brute_force():
    B, umax = random_case(11, 4, 5)
    inv = normalized_inverse(B, umax, baseline=False)
    assert inv.method == "candidates"
    assert inv.volume_ratio == pytest.approx(brute_force_ninv(B, umax), rel=1e-9)


# --- factorisation (4.3) as properties ----------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), k=st.sampled_from([2, 3]), extra=st.integers(1, 4))
def test_factorisation_properties(seed, k, extra):
    B, umax = random_case(seed, k, k + extra)
    inv = normalized_inverse(B, umax)
    np.testing.assert_allclose(inv.Bv @ inv.B, B, atol=1e-10)                 # (4.3a)
    np.testing.assert_allclose(inv.B @ inv.P, np.eye(k), atol=1e-10)          # Pn right-inverse (4.5)
    np.testing.assert_allclose(inv.Bv, B @ inv.P, atol=1e-12)                 # (4.3b)
    assert 0.0 < inv.volume_ratio <= 1.0 + 1e-12
    if inv.method != "wpinv":
        np.testing.assert_array_equal(np.abs(inv.P), np.repeat(umax[:, None], k, axis=1))   # (4.15)
        assert 1 <= inv.saturation_number <= (k + extra) // k                # (4.48)


# --- TINV ---------------------------------------------------------------------------------------------


def pinv_p(B):
    return B.T @ np.linalg.inv(B @ B.T)


@pytest.mark.parametrize("k, m", [(2, 3), (2, 5), (3, 5)])
def test_tinv_is_a_right_inverse_with_a_consistent_ratio(k, m):
    B, umax = random_case(400 + m, k, m)
    literal = tailored_inverse(B, umax)
    strong = tailored_inverse(B, umax, start="wpinv", split="pivoted", keep_best=True)
    for tinv in (literal, strong):
        np.testing.assert_allclose(B @ tinv.P, np.eye(k), atol=1e-10)
        assert tinv.volume_ratio == pytest.approx(ratio(B, tinv.P, umax), rel=1e-8)
    # BFGS descends from its start: the literal TINV from (2.8b) with W = I, the strong from W = diag(1/umax)
    assert literal.info["start_ratio"] == pytest.approx(ratio(B, pinv_p(B), umax), rel=1e-9)
    assert literal.volume_ratio >= literal.info["start_ratio"] * (1 - 1e-12)
    assert strong.volume_ratio >= ratio(B, wpinv_p(B, umax), umax) * (1 - 1e-9)


def test_tinv_literal_defaults():
    """Ba = the first k independent columns, (2.8b) with W = I, fminunc's budget 100 (m-k) k."""
    B, umax = random_case(3, 2, 7)
    B[:, 1] = 2.0 * B[:, 0]                                  # column 1 depends on column 0
    tinv = tailored_inverse(B, umax)
    assert tinv.info["Ba_columns"] == [0, 2] and tinv.info["start"] == "pinv" and not tinv.info["keep_best"]
    assert tinv.candidates <= 100 * 5 * 2
    pivoted = tailored_inverse(B, umax, split="pivoted", maxiter=0)
    assert len(pivoted.info["Ba_columns"]) == 2 and np.linalg.matrix_rank(B[:, pivoted.info["Ba_columns"]]) == 2


def test_tinv_starts_without_iterations_return_the_start():
    B, umax = random_case(8, 3, 6)
    assert tailored_inverse(B, umax, maxiter=0).volume_ratio == pytest.approx(ratio(B, pinv_p(B), umax), rel=1e-9)
    wpinv = tailored_inverse(B, umax, start="wpinv", maxiter=0)
    assert wpinv.volume_ratio == pytest.approx(ratio(B, wpinv_p(B, umax), umax), rel=1e-9)
    P = normalized_inverse(B, umax, baseline=False).P
    vertex = tailored_inverse(B, umax, start=3.0 * P, maxiter=0)         # any scaling: the same range
    assert vertex.volume_ratio == pytest.approx(ratio(B, P, umax), rel=1e-9)
    np.testing.assert_allclose(B @ vertex.P, np.eye(3), atol=1e-10)


def test_tinv_budget_and_best_point():
    B, umax = random_case(9, 3, 8)
    capped = tailored_inverse(B, umax, max_evaluations=60)
    assert capped.candidates == 60 and "max_evaluations" in capped.info["optimizer_message"]
    last = tailored_inverse(B, umax, max_evaluations=300)
    best = tailored_inverse(B, umax, max_evaluations=300, keep_best=True)
    assert best.volume_ratio >= last.volume_ratio
    assert best.volume_ratio == pytest.approx(ratio(B, best.P, umax), rel=1e-8)
    simplex = tailored_inverse(B, umax, optimizer="nelder-mead", max_evaluations=300)
    assert simplex.candidates <= 300 and simplex.volume_ratio >= simplex.info["start_ratio"]


def test_refine_climbs_above_the_best_vertex_matrix():
    """k = 2, m = 3 case whose optimum is no vertex matrix (the grid of the study finds 0.7634)."""
    rng = np.random.default_rng((0, 2, 3, 0))
    B, umax = rng.standard_normal((2, 3)), rng.uniform(0.5, 2.0, 3)
    plain = normalized_inverse(B, umax)
    refined = normalized_inverse(B, umax, refine=True)
    assert refined.method == "refined" and refined.info["ninv_ratio"] == plain.volume_ratio
    assert refined.volume_ratio > plain.volume_ratio + 0.02
    assert refined.volume_ratio == pytest.approx(ratio(B, refined.P, umax), rel=1e-8)
    np.testing.assert_allclose(B @ refined.P, np.eye(2), atol=1e-10)
    assert refined.online_time > 0 and refined.info["refine_time"] > 0


@pytest.mark.parametrize("k, m", [(2, 5), (3, 5)])
def test_refine_is_never_worse(k, m):
    for seed in range(4):
        B, umax = random_case(600 + seed, k, m)
        plain = normalized_inverse(B, umax)
        refined = normalized_inverse(B, umax, refine=True)
        assert refined.volume_ratio >= plain.volume_ratio
        assert refined.volume_ratio == pytest.approx(ratio(B, refined.P, umax), rel=1e-8)


# --- bad input --------------------------------------------------------------------------------------


def test_bad_input():
    B, umax = random_case(0, 2, 4)
    with pytest.raises(RankError, match="rank"):
        normalized_inverse(np.zeros((2, 4)), umax)
    with pytest.raises(RankError, match="rank 1"):
        normalized_inverse(np.vstack([B[0], 2 * B[0]]), umax, k=2)
    with pytest.raises(DimensionError, match="k = rank"):
        normalized_inverse(np.eye(3), np.ones(3))
    with pytest.raises(DimensionError, match="k = rank"):
        tailored_inverse(np.eye(3), np.ones(3))
    bad = B.copy()
    bad[0, 1] = np.nan
    with pytest.raises(NonFiniteError, match="Bu"):
        normalized_inverse(bad, umax)
    with pytest.raises(NonFiniteError, match="umax"):
        normalized_inverse(B, [1.0, np.inf, 1.0, 1.0])
    with pytest.raises(BoundsError, match="umax"):
        normalized_inverse(B, [1.0, 0.0, 1.0, 1.0])
    with pytest.raises(BoundsError, match="umax"):
        tailored_inverse(B, -umax)
    with pytest.raises(DimensionError, match="umax"):
        normalized_inverse(B, np.ones(3))
    with pytest.raises(ValueError, match="search"):
        normalized_inverse(B, umax, search="nope")
    with pytest.raises(ValueError, match="fast"):
        normalized_inverse(random_case(1, 4, 5)[0], np.ones(5), search="fast")
    for option, value in (("start", "nope"), ("split", "last"), ("optimizer", "newton")):
        with pytest.raises(ValueError, match=option):
            tailored_inverse(B, umax, **{option: value})
    with pytest.raises(DimensionError, match="start"):
        tailored_inverse(B, umax, start=np.ones((3, 2)))
    with pytest.raises(RankError, match="start"):
        tailored_inverse(B, umax, start=np.linalg.svd(B)[2][2:].T)          # null space of B
