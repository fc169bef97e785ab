"""EPA allocation with ill-conditioned weights: the core gets W = Wu'Wu as the factor R' of the QR of Wu
(solvers.epa.allocator.weight_factor), never W itself, whose Cholesky factorisation fails once cond(Wu)
reaches about 1e8 (cond(W) = 1e16). References: exact rational arithmetic (fractions) for the closed-form
minimiser of (6.2) when no bound is active, and the formed W for well-conditioned weights."""

from fractions import Fraction

import numpy as np
import pytest

from solvers import allocate, make_allocator
from solvers.epa.allocator import weight_factor
from solvers.epa.engine import EPAEngine
from solvers.epa.options import EPAOptions
from workbench.allocation import AllocationProblem
from workbench.errors import NotConvexError
from workbench.qp import Status


def _spd(rng, eigenvalues):
    Q, _ = np.linalg.qr(rng.standard_normal((len(eigenvalues), len(eigenvalues))))
    return (Q * eigenvalues) @ Q.T


@pytest.mark.parametrize("seed", range(5))
def test_weight_factor_is_a_lower_triangular_root_of_w(seed):
    rng = np.random.default_rng(seed)
    Wu = _spd(rng, np.logspace(0, -8, 6))
    L = weight_factor(Wu)
    assert np.array_equal(L, np.tril(L)) and (np.diag(L) > 0).all()
    np.testing.assert_allclose(L @ L.T, Wu.T @ Wu, rtol=0, atol=1e-14)
    # the condition number of L is that of Wu, not of W
    assert np.linalg.cond(L) == pytest.approx(np.linalg.cond(Wu), rel=1e-3)


def test_weight_factor_of_a_diagonal_or_identity_wu_is_exact():
    Wu = np.diag([0.3, -2.0, 1e-5, 7.0])
    np.testing.assert_array_equal(weight_factor(Wu), np.abs(Wu))
    np.testing.assert_array_equal(weight_factor(np.eye(3)), np.eye(3))


def _solve_exact(A, b):
    """A^-1 b by Gaussian elimination on Fractions (A square, nonsingular)."""
    n = len(A)
    M = [list(A[i]) + list(b[i]) for i in range(n)]
    for c in range(n):
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [x - f * y for x, y in zip(M[r], M[c])]
    return [[x / M[i][i] for x in M[i][n:]] for i in range(n)]


def _exact_minimiser(Wu, B, v, up):
    """u* = up + W^-1 B' (B W^-1 B')^-1 (v - B up), W = Wu'Wu, exactly in the rationals of the float data."""
    F = np.vectorize(Fraction, otypes=[object])
    Wu, B, v, up = F(Wu), F(B), F(v), F(up)
    W = Wu.T.dot(Wu)
    X = np.array(_solve_exact(W.tolist(), B.T.tolist()), dtype=object)  # W^-1 B'
    rhs = (v - B.dot(up)).reshape(-1, 1)
    lam = np.array(_solve_exact(B.dot(X).tolist(), rhs.tolist()), dtype=object)
    return np.array([float(x) for x in (up.reshape(-1, 1) + X.dot(lam)).ravel()])


@pytest.mark.parametrize("seed", range(6))
def test_condition_1e8_is_solved_to_the_exact_minimiser_where_w_itself_is_rejected(seed):
    rng = np.random.default_rng(100 + seed)
    k, m = 2, 5
    Wu = _spd(rng, np.logspace(0, -8, m))
    B = rng.standard_normal((k, m))
    up = rng.uniform(-0.1, 0.1, m)
    v = B @ rng.uniform(-0.1, 0.1, m)
    exact = _exact_minimiser(Wu, B, v, up)
    box = 10.0 * max(1.0, float(np.abs(exact).max()))  # no bound active: the closed form is the minimiser
    prob = AllocationProblem(B, -box, box, Wu=Wu, up=up)
    res = allocate(prob, v, "epa")
    assert res.status is Status.SOLVED
    # f(u) - f(u*) = ||Wu (u - u*)||^2 on B u = v: the error in the weighted norm, against ||Wu (u* - up)||
    error, size = np.linalg.norm(Wu @ (res.u - exact)), np.linalg.norm(Wu @ (exact - up))
    assert error <= 1e-5 * size  # measured up to 7e-7: a few dozen times eps cond(Wu) = 2e-8
    assert np.abs(B @ res.u - v).max() <= 1e-9 * max(1.0, np.abs(v).max())
    W = prob.W
    # the same problem with W formed and Cholesky-factorised inside the core: rejected
    engine = EPAEngine(m, k, 0, EPAOptions.build())
    with pytest.raises(NotConvexError):
        engine.solve(W, 1.0, -2.0 * W @ up, B, v, prob.umin, prob.umax, np.zeros((0, m)), np.zeros(0), B, v)


def test_the_factor_gives_the_formed_ws_results_for_well_conditioned_weights():
    rng = np.random.default_rng(3)
    for _ in range(40):
        k, m = 3, 6
        Wu = _spd(rng, np.logspace(0, -1, m))
        B = rng.standard_normal((k, m))
        prob = AllocationProblem(B, -0.5, 1.0, Wu=Wu, up=rng.uniform(-0.2, 0.2, m))
        v = B @ rng.uniform(-0.5, 1.0, m) * rng.choice([0.5, 1.0, 2.0])
        res = allocate(prob, v, "epa")
        engine = EPAEngine(m, k, 0, EPAOptions.build())
        W = prob.W
        ref = engine.solve(W, 1.0, -2.0 * W @ prob.up, B, v, prob.umin, prob.umax, np.zeros((0, m)), np.zeros(0),
                           B, v)
        # the same path to the minimum-progress stop (progress_tol 1e-9): rounding apart, the same end
        np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-8)
        assert abs(res.info["exterior_iterations"] - ref.exterior_iterations) <= 1


def test_the_stateful_allocator_keeps_the_factor_for_new_b_and_bounds():
    rng = np.random.default_rng(5)
    m, k = 5, 2
    Wu = _spd(rng, np.logspace(0, -8, m))
    B = rng.standard_normal((k, m))
    prob = AllocationProblem(B, -50.0, 50.0, Wu=Wu)
    alloc = make_allocator("epa", prob)
    for step in range(6):
        B = B + 0.01 * rng.standard_normal((k, m))
        v = B @ rng.uniform(-0.1, 0.1, m)
        box = (None, None) if step % 2 else (-60.0, 60.0)
        res = alloc(v, B=B, umin=box[0], umax=box[1])
        assert res.status is Status.SOLVED
        ref = allocate(alloc.prob.with_data(B=B), v, "epa")
        np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-9)


def test_the_numpy_reference_takes_the_factor_as_the_core_does():
    rng = np.random.default_rng(8)
    m, k = 6, 2
    Wu = _spd(rng, np.logspace(0, -3, m))
    B = rng.standard_normal((k, m))
    prob = AllocationProblem(B, -0.3, 0.4, Wu=Wu)
    L, c_u, none = weight_factor(Wu), -2.0 * prob.W @ prob.up, (np.zeros((0, m)), np.zeros(0))
    for scale in (0.5, 3.0):  # attainable, and not
        v = B @ rng.uniform(-0.3, 0.4, m) * scale
        outcomes = [EPAEngine(m, k, 0, EPAOptions.build(), use_core=use_core, factor_given=True).solve(
            L, 1.0, c_u, B, v, prob.umin, prob.umax, *none, B, v) for use_core in (True, False)]
        assert outcomes[0].status == outcomes[1].status
        np.testing.assert_allclose(outcomes[0].u, outcomes[1].u, rtol=0, atol=1e-7)
