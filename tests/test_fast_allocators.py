"""Stateful allocators with a new B every call (the hover loop, 3 x 4): the same results as the
one-shot methods on the rebuilt problem, and the closed forms / a QP reference where they apply."""

import numpy as np
import pytest

from solvers import allocate, make_allocator
from solvers.pinv import ERPINVAllocator, RPINVAllocator, WPINVAllocator
from workbench.allocation import AllocationProblem
from workbench.errors import DimensionError, NonFiniteError, UnknownOptionError

PINV_CASES = [("wpinv", {}), ("wpinv", {"W": [1.0, 2.0, 0.5, 1.5]}), ("wpinv", {"variant": "svd"}),
              ("rpinv", {}), ("rpinv", {"W": [1.0, 2.0, 0.5, 1.5]}),
              ("erpinv", {"priority": [1, 2]}), ("erpinv", {"priority": [0, 2]}), ("erpinv", {"priority": [2, 0, 1]})]


def _hover_like_sequence(rng, steps: int, m: int = 4):
    """(B, umin, umax, v) per step: B near a fixed 3 x m matrix, a new box now and then, v inside and
    outside the attainable set (scaled images of random points of the box)."""
    B0 = rng.normal(size=(3, m))
    lo, hi = -rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m)
    out = []
    for i in range(steps):
        if i % 7 == 3:
            lo, hi = -rng.uniform(0.5, 2.0, m), rng.uniform(0.5, 2.0, m)
        B = B0 + 0.2 * rng.normal(size=B0.shape)
        v = B @ rng.uniform(lo, hi) * rng.choice([0.3, 1.0, 2.5])
        out.append((B, lo.copy(), hi.copy(), v))
    return out


def _same(a, b):
    """The same result up to rounding: the compiled kernels sum in another order than NumPy's BLAS."""
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * max(1.0, np.abs(b.u).max()))
    assert a.status == b.status and a.iterations == b.iterations and a.method == b.method
    np.testing.assert_allclose(a.achieved, b.achieved, rtol=0, atol=1e-12 * max(1.0, np.abs(b.achieved).max()))
    np.testing.assert_array_equal(a.saturation, b.saturation)


@pytest.mark.parametrize("method, options", PINV_CASES)
@pytest.mark.parametrize("weighted", [False, True])
def test_pinv_allocator_equals_the_one_shot_method_on_the_rebuilt_problem(method, options, weighted):
    rng = np.random.default_rng(len(str(options)) + 10 * weighted)
    seq = _hover_like_sequence(rng, 60)
    B, lo, hi, _ = seq[0]
    prob = AllocationProblem(B, lo, hi, Wu=[1.0, 1.2, 0.8, 1.1] if weighted else None,
                             up=0.1 * (hi + lo) if weighted else None)
    alloc = make_allocator(method, prob, **options)
    assert type(alloc).__name__.endswith("PINVAllocator")
    statuses = set()
    for B, lo, hi, v in seq:
        res = alloc(v, B=B, umin=lo, umax=hi)
        _same(res, allocate(prob.with_data(B=B, umin=lo, umax=hi), v, method, **options))
        assert np.all(res.u >= lo) and np.all(res.u <= hi)
        statuses.add(res.status.value)
    assert statuses == {"solved", "infeasible", "inexact"}  # every kind of demand was exercised


def test_unsaturated_wpinv_is_the_closed_form_and_reaches_v():
    rng = np.random.default_rng(3)
    B = rng.normal(size=(3, 4))
    prob = AllocationProblem(B, -100.0, 100.0, Wu=[1.0, 2.0, 0.5, 1.5])
    alloc = WPINVAllocator(prob)
    for _ in range(5):
        B = rng.normal(size=(3, 4))
        v = rng.normal(size=3)
        Winv = np.diag(1.0 / np.array([1.0, 4.0, 0.25, 2.25]))
        expected = Winv @ B.T @ np.linalg.solve(B @ Winv @ B.T, v)            # (2.8b)
        res = alloc(v, B=B)
        np.testing.assert_allclose(res.u, expected, rtol=1e-12, atol=1e-12)
        assert res.status == "solved"


def test_rpinv_allocator_keeps_bounds_between_calls_and_changes_only_its_own_copy():
    rng = np.random.default_rng(4)
    B = rng.normal(size=(3, 4))
    prob = AllocationProblem(B, -0.2, 0.2)
    alloc = RPINVAllocator(prob)
    alloc(np.ones(3), umin=-0.1, umax=0.1)
    B2 = rng.normal(size=(3, 4))
    res = alloc(5 * np.ones(3), B=B2)
    assert np.all(np.abs(res.u) <= 0.1 + 1e-15) and res.status == "infeasible"
    assert prob.B is B or np.array_equal(prob.B, B)  # the caller's problem is untouched
    assert np.array_equal(alloc.prob.B, B2)


def test_pinv_allocator_rejects_bad_B_and_unknown_options():
    prob = AllocationProblem(np.eye(3, 4) + 0.1, -1.0, 1.0)
    alloc = ERPINVAllocator(prob, priority=[0, 1])
    with pytest.raises(DimensionError, match="B"):
        alloc(np.ones(3), B=np.ones((3, 5)))
    bad = np.eye(3, 4)
    bad[1, 2] = np.nan
    with pytest.raises(NonFiniteError, match="B"):
        alloc(np.ones(3), B=bad)
    assert np.isfinite(alloc.prob.B).all()  # a rejected B is not kept
    with pytest.raises(UnknownOptionError, match="rpinv"):
        make_allocator("rpinv", prob, priority=[0, 1])


@pytest.mark.parametrize("hot_start", [False, True])
def test_wls_allocator_with_a_new_B_each_call_solves_the_rebuilt_problem(hot_start):
    rng = np.random.default_rng(5)
    seq = _hover_like_sequence(rng, 40)
    B, lo, hi, _ = seq[0]
    prob = AllocationProblem(B, lo, hi)
    alloc = make_allocator("wls", prob, hot_start=hot_start)
    for i, (B, lo, hi, v) in enumerate(seq):
        box = (lo, hi) if i % 7 == 3 else (None, None)  # bounds passed only when they change
        res = alloc(v, B=B, umin=box[0], umax=box[1])
        ref = allocate(prob.with_data(B=B, umin=lo, umax=hi), v, "wls")
        if hot_start:  # the same strictly convex QP (6.1) from another start: the same minimiser
            np.testing.assert_allclose(res.u, ref.u, rtol=1e-9, atol=1e-9)
            assert res.status == ref.status
        else:
            _same(res, ref)
    assert alloc.prob.B is not prob.B  # the caller's problem keeps its B


def test_epa_allocator_with_a_new_B_each_call_equals_a_fresh_cold_solve_when_attainable():
    rng = np.random.default_rng(6)
    seq = _hover_like_sequence(rng, 40)
    B, lo, hi, _ = seq[0]
    prob = AllocationProblem(B, lo, hi)
    alloc = make_allocator("epa", prob, infeasible="projection", preset="thesis")
    solved = 0
    for i, (B, lo, hi, v) in enumerate(seq):
        box = (lo, hi) if i % 7 == 3 else (None, None)
        res = alloc(v, B=B, umin=box[0], umax=box[1])
        ref = allocate(prob.with_data(B=B, umin=lo, umax=hi), v, "epa", infeasible="projection", preset="thesis")
        assert res.status == ref.status
        np.testing.assert_allclose(res.achieved, B @ res.u, rtol=0, atol=0)  # B u of the new B
        if ref.status == "solved":  # the unique minimiser of (6.2)
            solved += 1
            np.testing.assert_allclose(res.u, ref.u, rtol=1e-8, atol=1e-8)
    assert solved > 5
    with pytest.raises(DimensionError, match="B"):
        alloc(np.ones(3), B=np.ones((3, 5)))


def test_closed_form_condition_number_matches_the_svd():
    from solvers.pinv import _condition

    rng = np.random.default_rng(7)
    for n in (1, 2, 3):
        for _ in range(50):
            M = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3)
            assert _condition(M) == pytest.approx(np.linalg.cond(M), rel=1e-9)
    assert _condition(np.zeros((1, 1))) == np.inf and _condition(np.array([[1.0, 2.0], [2.0, 4.0]])) == np.inf
