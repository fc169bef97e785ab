"""The fast path of ``QPSolver.update(b_eq=...)`` / ``update(g=...)`` and of the sessions' solves.

The closed-loop update of one vector skips the general validation loop, the set algebra and (in the
external sessions) the general write; these tests show it validates and solves exactly like the
general path and a fresh one-shot solve, and that earlier Solutions keep the data they were solved
with.
"""

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from problems.ca_sets import random_cases
from workbench import qp_fastpath
from workbench.errors import DimensionError, NonFiniteError
from workbench.qp import CHANGED_ONE, QP, QPSolver, Status, get_backend, solve_qp

SESSION_SOLVERS = ["daqp", "quadprog", "piqp", "proxqp", "osqp", "qpoases", "clarabel", "epa"]
TOL = 1e-6


def _allocation_qp(form: str, seed: int = 0, m: int = 10, k: int = 5):
    case = next(random_cases(seed, m, k, 1))
    return case, case.problem.to_qp(case.v, form=form)


def _moves(case, form: str, steps: int = 4):
    """(field, value) of small moves of v: b_eq in (6.2), g in (6.1)."""
    rng = np.random.default_rng(1)
    field = "b_eq" if form == "equality" else "g"
    v, out = case.v, []
    for _ in range(steps):
        v = v + 0.05 * np.linalg.norm(v) / np.sqrt(v.size) * rng.standard_normal(v.size)
        out.append((field, getattr(case.problem.to_qp(v, form=form), field)))
    return out


@pytest.mark.parametrize("solver", SESSION_SOLVERS)
@pytest.mark.parametrize("form", ["equality", "wls"])
def test_fast_updates_give_the_one_shot_solution(solver, form):
    if solver == "epa" and "epa" not in _usable():
        pytest.skip("epa not registered here")
    case, qp = _allocation_qp(form)
    session = QPSolver(solver, qp)
    session.solve()
    for field, value in _moves(case, form):
        session.update(**{field: value})
        assert session.qp.__getattribute__(field) is value  # taken as it is, not copied
        sol = session.solve()
        ref = solve_qp(qp.replace(**{field: value}), solver="daqp")
        assert sol.status is Status.SOLVED and ref.status is Status.SOLVED
        tol = 1e-4 if solver in ("osqp",) and form == "wls" else TOL  # OSQP at gamma = 1e6: see test_external
        scale = max(1.0, float(np.abs(ref.x).max()))
        if form == "equality" or solver in ("daqp", "quadprog", "qpoases", "proxqp"):
            assert np.abs(sol.x - ref.x).max() <= tol * scale, (solver, form)


def _usable():
    from workbench.qp import available_solvers

    return available_solvers()


@pytest.mark.parametrize("solver", SESSION_SOLVERS)
def test_earlier_solutions_keep_their_data(solver):
    """Later updates and solves change neither an earlier Solution's x nor the QP its lazy
    objective and primal residual are computed from."""
    if solver == "epa" and "epa" not in _usable():
        pytest.skip("epa not registered here")
    case, qp = _allocation_qp("equality")
    session = QPSolver(solver, qp)
    first = session.solve()
    x_first = first.x.copy()
    moves = _moves(case, "equality", 3)
    for field, value in moves:
        session.update(**{field: value})
        session.solve()
    session.update(g=qp.g + 1.0)
    last = session.solve()
    assert np.array_equal(first.x, x_first)  # the solver did not reuse the memory it returned
    assert first.primal_residual == pytest.approx(qp.primal_residual(x_first), abs=1e-12)
    assert first.primal_residual <= 1e-6  # residual against the b_eq it was solved with ...
    assert qp.replace(b_eq=moves[-1][1]).primal_residual(x_first) > 1e-3  # ... not the last one
    assert first.objective == pytest.approx(qp.objective(x_first))
    assert last.objective == pytest.approx(session.qp.objective(last.x))


BAD_VECTORS = [
    ("shape", lambda v: np.zeros(v.size + 1), DimensionError),
    ("2-D", lambda v: v.reshape(1, -1), DimensionError),
    ("nan", lambda v: np.where(np.arange(v.size) == v.size - 1, np.nan, v), NonFiniteError),
    ("inf", lambda v: np.where(np.arange(v.size) == 0, np.inf, v), NonFiniteError),
    ("-inf", lambda v: np.where(np.arange(v.size) == 1, -np.inf, v), NonFiniteError),
    ("None", lambda v: None, (DimensionError, NonFiniteError)),
    ("text", lambda v: ["a"] * v.size, DimensionError),
]


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "piqp", "proxqp", "osqp", "qpoases", "clarabel"])
@pytest.mark.parametrize("field", ["g", "b_eq"])
@pytest.mark.parametrize("name, spoil, error", BAD_VECTORS, ids=[b[0] for b in BAD_VECTORS])
def test_fast_update_validates_and_a_rejected_update_changes_nothing(solver, field, name, spoil, error):
    case, qp = _allocation_qp("equality", m=8, k=4)
    session = QPSolver(solver, qp)
    before = session.solve().x
    with pytest.raises(error, match=field):
        session.update(**{field: spoil(getattr(qp, field))})
    assert session.qp is qp
    assert np.abs(session.solve().x - before).max() <= TOL


def test_fast_update_accepts_lists_ints_and_huge_finite_entries():
    qp = QP(np.eye(3), np.zeros(3), A_eq=np.ones((1, 3)), b_eq=[1.0], lb=-np.ones(3) * 1e301, ub=np.ones(3) * 1e301)
    session = QPSolver("daqp", qp)
    session.update(g=[1, 2, 3])
    assert session.qp.g.dtype == np.float64 and np.array_equal(session.qp.g, [1.0, 2.0, 3.0])
    session.update(b_eq=np.array([2]))
    assert session.qp.b_eq.dtype == np.float64
    with np.errstate(over="ignore"):
        session.update(g=[1.5e308, 1.5e308, 0.0])  # the cheap sum overflows; the exact test accepts
    assert session.qp.g[0] == 1.5e308


@functools.cache
def _session_of_size(n: int):
    """A QP of n variables and n equalities and a DAQP session on it (built once per n: the updates
    of one example do not affect the next, which checks its own value)."""
    qp = QP(np.eye(n), np.zeros(n), A_eq=np.eye(n), b_eq=np.zeros(n))
    return qp, QPSolver("daqp", qp)


@settings(max_examples=200, deadline=None)
@given(n=st.sampled_from([1, 2, 5, 16, 17, 50, 255, 256, 257, 300]),
       bad=st.sampled_from([None, np.nan, np.inf, -np.inf]), where=st.integers(0, 10**6),
       scale=st.sampled_from([1.0, 1e150, 1e300, 1e305]))
def test_fast_vector_check_agrees_with_the_exact_test(n, bad, where, scale):
    """Either side of the 256-entry switch between the byte test and the BLAS dot, with entries
    whose squares overflow (1e300) and finite entries whose top byte looks like NaN/inf's (1e305):
    QPSolver.update's inline check and QP.replace reject exactly when an entry is NaN or infinite,
    and a rejected update leaves the session's QP as it was."""
    rng = np.random.default_rng(n)
    qp, session = _session_of_size(n)
    value = scale * rng.standard_normal(n)
    if bad is not None:
        value[where % n] = bad
    for name in ("g", "b_eq"):
        with np.errstate(over="ignore", invalid="ignore"):
            if bad is None:
                session.update(**{name: value})
                assert getattr(session.qp, name) is value
                assert np.array_equal(getattr(qp.replace(**{name: value}), name), value)
            else:
                before = session.qp
                with pytest.raises(NonFiniteError, match=name):
                    session.update(**{name: value})
                assert session.qp is before
                with pytest.raises(NonFiniteError, match=name):
                    qp.replace(**{name: value})


def test_named_and_other_fields_together_take_the_general_path():
    case, qp = _allocation_qp("equality")
    session = QPSolver("daqp", qp)
    session.solve()
    g, b_eq, ub = qp.g + 0.1, qp.b_eq * 0.9, qp.ub * 0.95
    session.update(g=g, b_eq=b_eq, ub=ub)
    assert session.qp.g is g and session.qp.b_eq is b_eq and session.qp.ub is ub
    ref = solve_qp(qp.replace(g=g, b_eq=b_eq, ub=ub), solver="quadprog")
    assert np.abs(session.solve().x - ref.x).max() <= TOL
    session.update(g=qp.g, b_eq=qp.b_eq)  # two named fields: the general path too
    assert np.abs(session.solve().x - solve_qp(qp, solver="quadprog").x).max() <= TOL
    session.update()  # nothing: no change
    with pytest.raises(TypeError, match="bogus"):
        session.update(g=qp.g, bogus=1.0)
    with pytest.raises(TypeError):
        session.update(qp.g)  # keywords only


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "piqp", "proxqp", "osqp", "qpoases", "clarabel"])
def test_a_session_given_an_equal_set_takes_the_general_write(solver):
    """Sessions dispatch to their b_eq / g writes on the identity of CHANGED_ONE's sets; any other
    set (a backend's own caller) takes the general write, with the same result."""
    case, qp = _allocation_qp("equality")
    backend = get_backend(solver)
    fast, general = backend.session(qp), backend.session(qp)
    fast.solve(), general.solve()
    new = qp
    for field, value in _moves(case, "equality", 2) + [("g", qp.g + 0.2)]:
        new = new.replace(**{field: value})
        fast.update(new, CHANGED_ONE[field])
        general.update(new, frozenset([field]))
        assert frozenset([field]) is not CHANGED_ONE[field]
        x_fast, x_general = fast.solve().x, general.solve().x
        assert np.abs(x_fast - x_general).max() <= TOL, (solver, field)
        assert np.abs(x_fast - solve_qp(new, solver="daqp").x).max() <= TOL


@pytest.mark.parametrize("solver", ["daqp", "quadprog", "piqp", "proxqp", "osqp", "qpoases", "clarabel"])
def test_setup_time_is_the_one_shot_setup_and_zero_in_a_session(solver):
    _, qp = _allocation_qp("equality")
    assert solve_qp(qp, solver=solver).setup_time > 0.0
    session = QPSolver(solver, qp)
    assert session.setup_time > 0.0
    session.update(b_eq=qp.b_eq * 0.9)
    sol = session.solve()
    assert sol.solve_time > 0.0 and math.isfinite(sol.solve_time)
    assert sol.setup_time == 0.0


def test_osqp_sessions_agree_with_and_without_the_c_extension_shortcut(monkeypatch):
    """OSQP sessions call the wrapper's C extension object directly when it is there; the fallback
    through the public wrapper (another OSQP version) must give the same solves, with infinite
    bounds clipped to OSQP_INFTY either way."""
    from solvers.qp import osqp as osqp_backend

    case, qp = _allocation_qp("equality")
    qp = qp.replace(ub=np.where(np.arange(qp.n) % 3 == 0, np.inf, qp.ub))  # some infinite bounds
    direct = QPSolver("osqp", qp)
    assert direct._session._ext is not None
    monkeypatch.setattr(osqp_backend, "osqp_extension", lambda solver: None)
    wrapped = QPSolver("osqp", qp)
    assert wrapped._session._ext is None
    for field, value in _moves(case, "equality", 2) + [("g", qp.g + 0.3), ("lb", qp.lb * 1.1)]:
        direct.update(**{field: value})
        wrapped.update(**{field: value})
        a, b = direct.solve(), wrapped.solve()
        ref = solve_qp(direct.qp, solver="daqp")
        assert a.status is b.status is Status.SOLVED
        assert np.abs(a.x - b.x).max() <= TOL and np.abs(a.x - ref.x).max() <= TOL, field
        assert a.iterations == b.iterations


def test_clarabel_sessions_use_its_data_update_unless_presolve_forbids_it():
    """Clarabel refuses data updates after its presolve removed rows (a bound beyond 1e20): such a
    session builds a new solver at every update instead, with the same results."""
    case, qp = _allocation_qp("equality")
    updating = QPSolver("clarabel", qp)
    rebuilding = QPSolver("clarabel", qp.replace(ub=np.where(np.arange(qp.n) == 0, 1e25, qp.ub)))
    assert updating._session._updatable and not rebuilding._session._updatable
    for field, value in _moves(case, "equality", 2) + [("g", qp.g - 0.2)]:
        updating.update(**{field: value})
        rebuilding.update(**{field: value})
        assert not rebuilding._session._updatable
        for session in (updating, rebuilding):
            assert np.abs(session.solve().x - solve_qp(session.qp, solver="daqp").x).max() <= TOL


def test_snapshots_share_the_unchanged_part_and_never_write_into_it():
    import copy
    import pickle

    _, qp = _allocation_qp("equality")
    moved = qp.replace(b_eq=qp.b_eq + 1.0)
    assert moved._rest is qp._rest and moved.H is qp.H  # a closed-loop snapshot shares the rest
    lb = qp.lb.copy()
    relaxed = moved.replace(lb=qp.lb - 1.0, g=qp.g + 1.0)
    assert relaxed._rest is not qp._rest and np.array_equal(qp.lb, lb) and np.array_equal(moved.lb, lb)
    assert relaxed.H is qp.H and np.array_equal(relaxed.lb, qp.lb - 1.0) and relaxed.b_eq is moved.b_eq
    with pytest.raises(AttributeError):
        qp.H = np.eye(qp.n)  # read-only: a QP is changed only through replace / QPSolver.update
    for clone in (pickle.loads(pickle.dumps(relaxed)), copy.deepcopy(relaxed)):
        for name in ("H", "g", "A_eq", "b_eq", "A_in", "b_in", "lb", "ub"):
            assert np.array_equal(getattr(clone, name), getattr(relaxed, name))
        assert clone.n == relaxed.n


def test_solution_fast_constructor_matches_the_full_one():
    from workbench.qp import Solution

    _, qp = _allocation_qp("equality")
    x = solve_qp(qp, solver="daqp").x
    fast, full = qp_fastpath.solved(x, 3, 1e-6, "s", "raw", qp), Solution(x, "solved", 3, 1e-6, 0.0, "s", "raw", qp=qp)
    for name in ("x", "status", "iterations", "solve_time", "setup_time", "solver", "raw", "info", "objective",
                 "primal_residual"):
        assert getattr(fast, name) == getattr(full, name) if name != "x" else getattr(fast, name) is x, name
    fast.info["note"] = 1  # made on first access, then kept
    assert fast.info == {"note": 1} and full.info == {}


@pytest.mark.parametrize("solver", SESSION_SOLVERS)
@pytest.mark.parametrize("n_eq", [0, 2])
def test_fast_updates_with_inequalities_infinite_rows_and_no_equalities(solver, n_eq):
    """The b_eq / g fast paths write the right block also when there are general inequalities
    (some with b_in = +inf, left out by several adapters), infinite bounds, or no equality at all."""
    if solver == "epa" and "epa" not in _usable():
        pytest.skip("epa not registered here")
    rng = np.random.default_rng(3)
    n, n_in = 8, 4
    M = rng.standard_normal((n, n))
    H = M @ M.T / n + np.eye(n)
    x0 = rng.uniform(-0.3, 0.3, n)
    A_eq, A_in = rng.standard_normal((n_eq, n)), rng.standard_normal((n_in, n))
    b_in = A_in @ x0 + np.array([0.0, 0.2, np.inf, 0.1])
    ub = np.where(np.arange(n) == 2, np.inf, 1.0)
    qp = QP(H, 3.0 * rng.standard_normal(n), A_eq, A_eq @ x0, A_in, b_in, -np.ones(n), ub)
    session = QPSolver(solver, qp)
    session.solve()
    for field, value in [("g", qp.g + rng.standard_normal(n)), ("b_eq", qp.b_eq + 0.05 * rng.standard_normal(n_eq)),
                         ("g", qp.g - 1.0), ("b_eq", qp.b_eq)]:
        session.update(**{field: value})
        sol = session.solve()
        ref = solve_qp(session.qp, solver="quadprog")
        assert sol.status is Status.SOLVED, (solver, field)
        assert np.abs(sol.x - ref.x).max() <= 1e-5, (solver, field)


@pytest.mark.parametrize("solver", SESSION_SOLVERS)
def test_strided_and_fortran_ordered_inputs_are_made_contiguous(solver):
    """A strided view passed to update (or a Fortran-ordered matrix to the constructor) is copied to
    a C-contiguous array: some solvers' C code ignores strides (OSQP's update read such a g as the
    first entries of its buffer and solved the wrong problem)."""
    if solver == "epa" and "epa" not in _usable():
        pytest.skip("epa not registered here")
    _, qp = _allocation_qp("equality")
    session = QPSolver(solver, QP(np.asfortranarray(qp.H), qp.g, np.asfortranarray(qp.A_eq), qp.b_eq, lb=qp.lb,
                                  ub=qp.ub))
    assert session.qp.H.flags.c_contiguous and session.qp.A_eq.flags.c_contiguous
    session.solve()
    g_buffer, b_buffer = np.zeros(2 * qp.n), np.zeros(2 * qp.n_eq)
    g_buffer[::2], b_buffer[::2] = qp.g + 0.5, 0.9 * qp.b_eq
    session.update(g=g_buffer[::2])
    session.update(b_eq=b_buffer[::2])
    assert session.qp.g.flags.c_contiguous and session.qp.b_eq.flags.c_contiguous
    ref = solve_qp(qp.replace(g=qp.g + 0.5, b_eq=0.9 * qp.b_eq), solver="quadprog").x
    assert np.abs(session.solve().x - ref).max() <= TOL
    session.update(g=qp.g + 0.5, ub=np.ones(2 * qp.n)[::2])  # the general path too
    assert session.qp.ub.flags.c_contiguous


@pytest.mark.parametrize("solver", ["piqp", "proxqp"])
def test_result_views_fetched_once_follow_every_solve_and_rebuild(solver):
    """PIQP and proxsuite sessions read x and the iteration count through views of the solver's
    result fetched once (per setup): each Solution must still carry that solve's x (a copy, not the
    view) and iteration count, also after a PIQP rebuild (b_in's infinite rows changed)."""
    rng = np.random.default_rng(5)
    n = 8
    M = rng.standard_normal((n, n))
    qp = QP(M @ M.T / n + np.eye(n), rng.standard_normal(n), np.ones((1, n)), [0.5], rng.standard_normal((3, n)),
            np.array([1.0, np.inf, 2.0]), -np.ones(n), np.ones(n))
    session = QPSolver(solver, qp)
    native = session._session.solver
    solutions = [session.solve()]
    for field, value in [("b_eq", [0.9]), ("g", 5.0 * rng.standard_normal(n)), ("b_in", np.array([0.2, 0.1, np.inf])),
                         ("b_eq", [-0.4]), ("g", qp.g)]:
        session.update(**{field: value})
        sol = session.solve()
        fresh = native.result if solver == "piqp" else native.results
        assert np.array_equal(sol.x, fresh.x) and sol.iterations == fresh.info.iter, (solver, field)
        assert sol.x is not session._session._x and not np.shares_memory(sol.x, fresh.x)
        assert np.abs(sol.x - solve_qp(session.qp, solver="quadprog").x).max() <= 1e-6, (solver, field)
        solutions.append(sol)
    assert len({s.iterations for s in solutions}) > 1  # the counts changed, so a stale view would show
    assert len({tuple(np.round(s.x, 6)) for s in solutions}) == len(solutions)  # every x kept apart


class _Subclass(np.ndarray):
    pass


def test_daqp_raw_is_its_own_return_value():
    """DAQP's Solution.raw is (x, fval, exitflag, info) as DAQP returned it, in sessions and one-shot
    solves, solved or not."""
    _, qp = _allocation_qp("equality")
    session = QPSolver("daqp", qp)
    for sol in (session.solve(), solve_qp(qp, solver="daqp")):
        x, fval, exitflag, info = sol.raw
        assert sol.x is x and exitflag > 0 and sol.iterations == info["iterations"]
        assert fval == pytest.approx(sol.objective, rel=1e-9, abs=1e-12)
    infeasible = qp.replace(b_eq=100.0 * qp.b_eq)  # v far outside the attainable set
    session.update(b_eq=infeasible.b_eq)
    for sol in (session.solve(), solve_qp(infeasible, solver="daqp")):
        assert sol.status is Status.INFEASIBLE and sol.raw[2] == -1 and sol.iterations == sol.raw[3]["iterations"]


@pytest.mark.parametrize("make", [
    lambda v: v.astype(">f8"),  # float64, but not the native byte order
    lambda v: v.astype(np.float32),
    lambda v: v.view(_Subclass),
    lambda v: v.copy(),  # a plain array: taken as it is
], ids=["big-endian", "float32", "subclass", "plain"])
@pytest.mark.parametrize("field", ["g", "b_eq"])
def test_fast_update_converts_what_is_not_a_plain_contiguous_float64_array(make, field):
    """Only a plain C-contiguous native float64 ndarray is taken as it is; anything else becomes one
    (a copy) with the same values, and the session solves the same problem either way."""
    _, qp = _allocation_qp("equality")
    value = getattr(qp, field) * 0.9
    given = make(value)
    session = QPSolver("daqp", qp)
    session.update(**{field: given})
    stored = getattr(session.qp, field)
    assert type(stored) is np.ndarray and stored.dtype == np.float64 and stored.dtype.isnative
    assert stored.flags.c_contiguous and np.allclose(stored, value, rtol=1e-7, atol=0.0)
    assert (stored is given) == (type(given) is np.ndarray and given.dtype == np.float64 and given.dtype.isnative)
    ref = solve_qp(qp.replace(**{field: stored}), solver="quadprog").x
    assert np.abs(session.solve().x - ref).max() <= TOL
