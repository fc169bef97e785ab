"""The compiled hover-size kernels (solvers.allocator_kernels) behind the stateful allocators against the
plain one-shot functions on hover-like problems: the same u (1e-12), status, iterations. The default run
takes the first SHORT problems of each set; ``-m slow`` all N_PROBLEMS."""

import numpy as np
import pytest
from hover_cases import random_hover_box

from problems.hover import Hover
from solvers import allocate, make_allocator
from solvers.allocator_kernels import wls_active_set
from solvers.ninv import NINVAllocator
from solvers.wls import WLSAllocator, active_set_lsq
from workbench.allocation import AllocationProblem

N_PROBLEMS = 3000
SHORT = 300
#: The problem counts of the comparisons: a short default run, and all problems under -m slow.
COUNTS = [SHORT, pytest.param(N_PROBLEMS, marks=pytest.mark.slow)]


@pytest.fixture(scope="module")
def hover_problems():
    """(B, umin, umax, v): B_u(x) (D.1) at random states about the hover's equilibrium, every fourth with
    a perturbation off its row space; the offset box (8.37) of a random u0; v the image of a random point
    of the box, scaled so that about half the demands are unattainable."""
    hover = Hover(variant="small_angle_drift")
    rng = np.random.default_rng(7)
    out = []
    for i in range(N_PROBLEMS):
        B, umin, umax = random_hover_box(hover, rng, perturbed=i % 4 == 0)
        v = B @ rng.uniform(umin, umax) * rng.choice([0.3, 1.0, 1.6, 3.0])
        out.append((B, umin, umax, v))
    return out


def _close(a, b):
    scale = max(1.0, float(np.abs(b).max()))
    return float(np.abs(np.asarray(a) - np.asarray(b)).max()) <= 1e-12 * scale


def _compare(alloc, method, options, problems, prob):
    """Every call of the stateful allocator against the one-shot function; returns the statuses seen."""
    statuses = {}
    for B, umin, umax, v in problems:
        res = alloc(v, B=B, umin=umin, umax=umax)
        ref = allocate(prob.with_data(B=B, umin=umin, umax=umax), v, method, **options)
        assert _close(res.u, ref.u), (method, res.u, ref.u)
        assert _close(res.achieved, ref.achieved)
        assert res.status == ref.status and res.iterations == ref.iterations
        np.testing.assert_array_equal(res.saturation, ref.saturation)
        statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
    return statuses


class _CountingOneShot:
    """Wraps an allocator's one-shot function and counts the steps the kernel handed back."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.fn(*args, **kwargs)


@pytest.mark.parametrize("method, options", [("wpinv", {}), ("rpinv", {}), ("erpinv", {"priority": [0, 1]}),
                                             ("erpinv", {"priority": [1, 2]}), ("erpinv", {"priority": [0, 2]}),
                                             ("erpinv", {"priority": [2, 0, 1]})])
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("count", COUNTS)
def test_pinv_kernels_equal_the_one_shot_methods(hover_problems, method, options, weighted, count):
    hover_problems = hover_problems[:count]
    B, umin, umax, _ = hover_problems[0]
    prob = AllocationProblem(B, umin, umax, Wu=[1.0, 1.3, 0.8, 1.1] if weighted else None,
                             up=np.full(4, 0.5) if weighted else None)
    alloc = make_allocator(method, prob, **options)
    alloc._fn = counter = _CountingOneShot(alloc._fn)
    statuses = _compare(alloc, method, options, hover_problems, prob)
    assert counter.calls <= count // 100  # the kernel did (nearly) every step itself
    assert len(statuses) >= 2  # attainable and unattainable demands were both exercised


def test_erpinv_kernel_takes_the_priority_steps_of_the_one_shot_method(hover_problems):
    B, umin, umax, _ = hover_problems[0]
    prob = AllocationProblem(B, umin, umax)
    alloc = make_allocator("erpinv", prob, priority=[0, 2])
    transformed = 0
    for B, umin, umax, v in hover_problems[:SHORT]:
        res = alloc(v, B=B, umin=umin, umax=umax)
        ref = allocate(prob.with_data(B=B, umin=umin, umax=umax), v, "erpinv", priority=[0, 2])
        assert res.info["free"] == ref.info["free"]
        assert res.info["transformed_steps"] == ref.info["transformed_steps"]
        if ref.info["transformed_steps"]:
            transformed += 1
            np.testing.assert_allclose(res.info["T_inv"], ref.info["T_inv"], rtol=1e-12, atol=1e-12)
    assert transformed > 10


def test_pinv_kernel_hands_a_singular_step_back_to_the_one_shot_method():
    B = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]])  # rank 2
    prob = AllocationProblem(B, -1.0, 1.0)
    alloc = make_allocator("wpinv", prob, variant="full")
    with pytest.raises(Exception) as one_shot:
        allocate(prob, np.ones(3), "wpinv")
    with pytest.raises(type(one_shot.value)):
        alloc(np.ones(3), B=B)


@pytest.mark.parametrize("hot_start", [False, True])
@pytest.mark.parametrize("count", COUNTS)
def test_wls_kernel_equals_the_plain_active_set(hover_problems, hot_start, count):
    hover_problems = hover_problems[:count]
    B, umin, umax, _ = hover_problems[0]
    prob = AllocationProblem(B, umin, umax, Wu=[1.0, 1.3, 0.8, 1.1])
    fast = WLSAllocator(prob, hot_start=hot_start)
    plain = WLSAllocator(prob, hot_start=hot_start)
    plain._kernel = None  # the readable active_set_lsq path
    assert fast._kernel is not None
    statuses = set()
    for B, umin, umax, v in hover_problems:
        res, ref = fast(v, B=B, umin=umin, umax=umax), plain(v, B=B, umin=umin, umax=umax)
        assert _close(res.u, ref.u)
        assert res.status == ref.status and res.iterations == ref.iterations
        np.testing.assert_array_equal(res.info["working_set"], ref.info["working_set"])
        statuses.add(res.status.value)
    assert len(statuses) >= 2


@pytest.mark.parametrize("count", COUNTS)
def test_wls_cold_allocator_equals_the_one_shot_function(hover_problems, count):
    hover_problems = hover_problems[:count]
    B, umin, umax, _ = hover_problems[0]
    prob = AllocationProblem(B, umin, umax)
    _compare(WLSAllocator(prob, hot_start=False), "wls", {}, hover_problems, prob)


def test_wls_kernel_reaches_the_bounded_least_squares_optimum_of_a_reference():
    """Independent of the plain path: the KKT conditions of min ||A u - b|| over the box hold at the
    kernel's u (the free gradient vanishes, the bound multipliers have the right sign)."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        B = rng.normal(size=(3, 4))
        WvT, Wu = 1e3 * np.eye(3), np.eye(4)
        lb, ub = -rng.uniform(0.2, 1.0, 4), rng.uniform(0.2, 1.0, 4)
        v = 3.0 * B @ rng.uniform(lb, ub)
        u, ws, A = 0.5 * (lb + ub), np.zeros(4), np.empty((7, 4))
        code, _, converged = wls_active_set(WvT, B, Wu, np.zeros(4), v, lb, ub, u, ws, 100, 1e-13, A)
        assert code == 0 and converged
        np.testing.assert_array_equal(A[:3], WvT @ B)
        gradient = A.T @ (A @ u - np.r_[WvT @ v, np.zeros(4)])
        scale = 1e-9 * np.abs(A).max() ** 2
        free = ws == 0
        assert np.all(np.abs(gradient[free]) <= scale * 10)
        assert np.all(gradient[ws > 0] <= scale) and np.all(gradient[ws < 0] >= -scale)
        u_ref, ws_ref = 0.5 * (lb + ub), np.zeros(4)
        active_set_lsq(A, np.r_[WvT @ v, np.zeros(4)], lb, ub, u_ref, ws_ref, 100)
        np.testing.assert_allclose(u, u_ref, atol=1e-12)


@pytest.mark.parametrize("hot_start", [False, True])
@pytest.mark.parametrize("count", COUNTS)
def test_epa_direct_calls_equal_the_engine_solve_path(hover_problems, hot_start, count):
    """The allocator's direct core call with a refactorisation per new B, bit for bit against the engine's
    solve path (the same allocator state, the solve path forced every call) and, without hot start,
    against fresh cold one-shot solves."""
    B, umin, umax, _ = hover_problems[0]
    prob = AllocationProblem(B, umin, umax)
    options = {"infeasible": "projection", "preset": "thesis"}
    alloc = make_allocator("epa", prob, hot_start=hot_start, **options)
    solve_path = make_allocator("epa", prob, hot_start=hot_start, **options)
    statuses = set()
    for B, umin, umax, v in hover_problems[:count]:
        res = alloc(v, B=B, umin=umin, umax=umax)
        solve_path._changed = None  # as on a first call: EPAEngine.solve, factorising everything
        ref = solve_path(v, B=B, umin=umin, umax=umax)
        np.testing.assert_array_equal(res.u, ref.u)
        assert res.status == ref.status and res.iterations == ref.iterations
        if not hot_start:
            ref = allocate(prob.with_data(B=B, umin=umin, umax=umax), v, "epa", **options)
            np.testing.assert_array_equal(res.u, ref.u)
            assert res.status == ref.status and res.iterations == ref.iterations
        statuses.add(res.status.value)
    assert len(statuses) >= 2


def test_ninv_allocator_keeps_the_selection_for_the_hover_and_equals_the_one_shot_function():
    hover = Hover(variant="small_angle_drift")
    rng = np.random.default_rng(2)
    B0 = hover.input_matrix(hover.x_equilibrium)
    prob = AllocationProblem(B0, -8.0, 8.0)
    alloc = make_allocator("ninv", prob)
    assert isinstance(alloc, NINVAllocator)
    for _ in range(150):
        B = hover.input_matrix(hover.x_equilibrium + np.r_[rng.uniform(-0.5, 0.5, 3), rng.uniform(-2, 2, 3)])
        v = B @ rng.uniform(-8, 8, 4) * rng.choice([0.5, 1.5])
        res, ref = alloc(v, B=B), allocate(prob.with_data(B=B), v, "ninv")
        assert _close(res.u, ref.u) and res.status == ref.status
    assert alloc.selections == 1  # B_u(x) keeps the row space of K (D.1): one selection
    scaled = B * np.array([0.5, 1.0, 1.0, 1.0])  # a fault-scaled column: another row space
    v = scaled @ rng.uniform(-8, 8, 4)
    res, ref = alloc(v, B=scaled), allocate(prob.with_data(B=scaled), v, "ninv")
    assert alloc.selections == 2 and _close(res.u, ref.u) and res.status == ref.status
