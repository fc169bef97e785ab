"""The generated C EPA against the Python EPA (numba core and NumPy reference) and a Clarabel reference."""

from __future__ import annotations

import numpy as np
import pytest

from problems.ca_sets import random_cases
from solvers import allocate, make_allocator
from solvers.embedded.cbind import CEPA
from solvers.embedded.generate import CCompilerError, build_library, write_sources
from workbench.errors import NotConvexError, RankError
from workbench.qp import QP, Status, solve_qp

pytest.importorskip("numba")


def _c_solve(c: CEPA, case):
    p = case.problem
    c.set_problem(p.W, p.B, p.umin, p.umax, c_u=-2.0 * p.W @ p.up, Wv=p.Wv)
    return c.solve(case.v)


@pytest.mark.parametrize("m, k", [(4, 3), (10, 5)])
@pytest.mark.parametrize("feasible, placement", [(True, "interior"), (True, "boundary"), (False, "interior")])
def test_c_epa_matches_python_allocations(m, k, feasible, placement):
    c = CEPA(m, k, hot_start=False)
    errors = []
    for case in random_cases(3, m, k, 30, feasible=feasible, placement=placement, wu="dense", up="random"):
        py = allocate(case.problem, case.v, method="epa")
        u, status = _c_solve(c, case)
        assert status == py.status
        errors.append(np.abs(u - py.u).max())
        assert (u >= case.problem.umin).all() and (u <= case.problem.umax).all()
    # feasible ends on the boundary stop at EPA's own accuracy (the core and the NumPy reference differ
    # there by up to ~1e-8 too); everywhere else the iterates agree to rounding
    assert np.median(errors) < (1e-10 if placement == "boundary" else 1e-12)
    assert max(errors) < (1e-7 if placement == "boundary" else 1e-9)


def test_c_epa_hot_start_follows_python_allocator():
    case0 = next(random_cases(5, 10, 5, 1, feasible=False, wu="identity"))
    prob = case0.problem
    py = make_allocator("epa", prob, hot_start=True)
    c = CEPA(10, 5, hot_start=True)
    c.set_problem(prob.W, prob.B, prob.umin, prob.umax, c_u=-2.0 * prob.W @ prob.up, Wv=prob.Wv)
    rng = np.random.default_rng(0)
    for step in range(40):  # a slowly moving demand, in and out of the attainable set
        v = case0.v * (0.3 + 0.7 * np.sin(0.2 * step) ** 2) + 0.05 * rng.standard_normal(5)
        r = py(v)
        u, status = c.solve(v)
        assert status == r.status
        assert c.info["exterior_iterations"] == r.info["exterior_iterations"]
        np.testing.assert_allclose(u, r.u, atol=1e-8)


def _inequality_qp(rng, m=10, k=5, p=6, attainable=True):
    R = rng.standard_normal((m, m))
    H = R @ R.T + m * np.eye(m)
    A = rng.standard_normal((k, m))
    lb, ub = -rng.uniform(0.5, 2, m), rng.uniform(0.5, 2, m)
    b = A @ rng.uniform(0.5 * lb, 0.5 * ub) if attainable else A @ rng.uniform(3 * lb, 3 * ub)
    return QP(H, rng.standard_normal(m), A_eq=A, b_eq=b, A_in=rng.standard_normal((p, m)),
              b_in=rng.uniform(-0.5, 1.0, p), lb=lb, ub=ub)


def test_c_epa_general_inequalities_match_python_and_clarabel():
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(1)
    c = CEPA(10, 5, p=6, hot_start=False)
    active = 0
    for _ in range(40):
        qp = _inequality_qp(rng)
        sol = solve_qp(qp, solver="epa")
        c.set_problem(qp.H / 2, qp.A_eq, qp.lb, qp.ub, c_u=qp.g)
        c.set_inequalities(qp.A_in, qp.b_in)
        u, status = c.solve(qp.b_eq)
        if sol.status != Status.SOLVED:  # inconsistent constraints: the gradient projection's u is not
            assert status != Status.SOLVED  # unique (see the next test); the exterior path is
            assert c.info["exterior_iterations"] == sol.info["exterior_iterations"]
            continue
        assert status == Status.SOLVED
        np.testing.assert_allclose(u, sol.x, atol=1e-8)
        x = cp.Variable(10)
        cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, qp.H) + qp.g @ x),
                   [qp.A_eq @ x == qp.b_eq, qp.A_in @ x <= qp.b_in, x >= qp.lb, x <= qp.ub]).solve(solver="CLARABEL")
        np.testing.assert_allclose(u, x.value, atol=1e-6)
        active += bool(np.any(qp.A_in @ u > qp.b_in - 1e-7))
    assert active >= 5  # the inequalities mattered


def test_c_epa_unattainable_with_inequalities_same_exterior_path():
    """Unattainable b: the exterior stage (iterations, alpha) is the Python one; the gradient projection
    (6.33) on the rank-k G has a set of minimisers, so u is compared by the cost it reaches."""
    rng = np.random.default_rng(2)
    c = CEPA(10, 5, p=6, hot_start=False)
    for _ in range(10):
        qp = _inequality_qp(rng, attainable=False)
        sol = solve_qp(qp, solver="epa")
        c.set_problem(qp.H / 2, qp.A_eq, qp.lb, qp.ub, c_u=qp.g)
        c.set_inequalities(qp.A_in, qp.b_in)
        u, _ = c.solve(qp.b_eq)
        assert c.info["exterior_iterations"] == sol.info["exterior_iterations"]
        assert c.info["alpha"] == pytest.approx(sol.info["alpha"], rel=1e-9)
        cost_c, cost_py = (np.linalg.norm(qp.A_eq @ x - qp.b_eq) for x in (u, sol.x))
        assert cost_c <= cost_py * (1 + 1e-6) + 1e-9


def test_c_epa_float_build_relative_agreement():
    """Single precision: u within 1e-4 relative on most problems; feasible ends on the AMS boundary are
    sensitive (a thin feasible sliver: 1e-6 relative errors of B u = v in float move u by up to 1e-3)."""
    c = CEPA(10, 5, precision="float", hot_start=False)
    errors = []
    for feasible in (True, False):
        for case in random_cases(4, 10, 5, 25, feasible=feasible, placement="boundary" if feasible else "interior"):
            py = allocate(case.problem, case.v, method="epa", preset="thesis")  # the float build's progress stop
            u, status = _c_solve(c, case)
            assert status == py.status
            errors.append(np.abs(u - py.u).max() / max(1.0, np.abs(py.u).max()))
    assert np.mean(np.array(errors) <= 1e-4) >= 0.9
    assert max(errors) < 2e-3


def test_c_epa_float_polish_reaches_the_double_solution_on_the_boundary():
    """Float build, v on the AMS boundary at 50 x 25: the exterior path alone ends about 1e-4 from the
    solution (its last Newton systems have condition numbers up to kappa_max in single precision, and
    some active bounds are still inside; before step 5's certificate 6 of these 12 ends missed 1e-4);
    the active-set polish ends at the double solution within 1e-4 relative, and so does the certificate
    without the polish (its least-norm point on the active rows is that solution)."""
    cases = list(random_cases(0, 50, 25, 12, placement="boundary", wu="diagonal", up="random"))
    errors = {}
    for polish in (True, False):
        c = CEPA(50, 25, precision="float", hot_start=False, polish=polish)
        errors[polish] = []
        for case in cases:
            prob = case.problem
            py = allocate(prob, case.v, method="epa")
            c.set_problem(prob.W, prob.B, prob.umin, prob.umax, c_u=-2.0 * prob.W @ prob.up, Wv=prob.Wv)
            u, _ = c.solve(case.v)
            assert np.all((u >= prob.umin - 1e-6) & (u <= prob.umax + 1e-6))
            errors[polish].append(np.abs(u - py.u).max() / max(1.0, np.abs(py.u).max()))
    assert max(errors[True]) <= 1e-4
    assert max(errors[False]) <= 1e-4


def test_c_epa_input_errors():
    c = CEPA(4, 3)
    B = np.random.default_rng(0).standard_normal((3, 4))
    c.set_problem(-np.eye(4), B, -np.ones(4), np.ones(4))
    with pytest.raises(NotConvexError):
        c.solve(np.zeros(3))
    c.set_problem(np.eye(4), np.vstack([B[:2], B[:1]]), -np.ones(4), np.ones(4))
    with pytest.raises(RankError):
        c.solve(np.zeros(3))
    with pytest.raises(ValueError, match="v: expected shape"):
        c.solve(np.zeros(2))


def test_missing_compiler_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(CCompilerError, match="no C compiler found"):
        build_library("epa", 5, 2, directory=tmp_path)


@pytest.mark.parametrize("method, p", [("epa", 2), ("rpinv", 0), ("wls", 0)])
def test_sources_have_no_allocation_and_build_with_strict_flags(tmp_path, method, p):
    import subprocess

    from solvers.embedded.generate import METHODS, compiler

    paths = write_sources(method, 6, 3, tmp_path, p=p)
    text = "".join(path.read_text() for path in paths if path.suffix in (".c", ".h"))
    for word in ("malloc", "calloc", "realloc", "free("):
        assert word not in text
    source = tmp_path / METHODS[method][0][0]
    for flags in ([], ["-DWB_FLOAT"]):
        proc = subprocess.run([compiler(), "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-c", *flags,
                               "-o", str(tmp_path / "x.o"), str(source)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
