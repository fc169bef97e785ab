"""The C EPA's optimality certificate (step 5) against the numba core's: the same status and the same
certified point on random small QPs (box + general inequalities, some with u0 far outside the box,
badly scaled W, fixed variables), and the optimum of Clarabel where a coarse progress stop ends the
exterior path away from it."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from solvers.embedded.cbind import CEPA
from solvers.epa.engine import EPAEngine
from solvers.epa.options import EPAOptions
from workbench.qp import QP, solve_qp

pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")

KINDS = ("plain", "far", "scaled", "fixed")


def _problem(rng, m: int, k: int, p: int, kind: str):
    """(W, c_u, B, v, lb, ub, A_in, b_in) with a feasible point uf strictly inside the inequalities.
    far: c_u 100 times larger (u0 far outside the box); scaled: W = D W0 D, D from 1e-2 to 1e2;
    fixed: lb = ub for two variables."""
    R = rng.standard_normal((m, m))
    W = R @ R.T / m + 0.1 * np.eye(m)
    if kind == "scaled":
        d = 10.0 ** rng.uniform(-2, 2, m)
        W = d[:, None] * W * d[None, :]
    lb, ub = -rng.uniform(0.5, 2, m), rng.uniform(0.5, 2, m)
    uf = rng.uniform(0.5 * lb, 0.5 * ub)
    if kind == "fixed":
        lb[:2] = ub[:2] = uf[:2]
    B = rng.standard_normal((k, m))
    A_in = rng.standard_normal((p, m))
    b_in = A_in @ uf + rng.uniform(0, 0.5, p)
    c_u = (100.0 if kind == "far" else 3.0) * rng.standard_normal(m) * np.sqrt(np.diag(W))
    return W, c_u, B, B @ uf, lb, ub, A_in, b_in


def _c_and_core(m: int, k: int, p: int, count: int, seed: int, **options):
    """Per problem: (kind, C status, core status, C u, core u, C exterior iterations)."""
    rng = np.random.default_rng(seed)
    c = CEPA(m, k, p=p, hot_start=False, **options)
    core = EPAEngine(m, k, p, EPAOptions.build(**options))
    out = []
    for t in range(count):
        kind = KINDS[t % len(KINDS)]
        W, c_u, B, v, lb, ub, A_in, b_in = _problem(rng, m, k, p, kind)
        c.set_problem(W, B, lb, ub, c_u=c_u)
        c.set_inequalities(A_in, b_in)
        u_c, status_c = c.solve(v)
        py = core.solve(W, 1.0, c_u, B, v, lb, ub, A_in, b_in, B.copy(), v.copy())
        out.append((kind, str(status_c), str(py.status), u_c, py.u, c.info["exterior_iterations"]))
    return out


@pytest.mark.parametrize("m, k, p", [(6, 0, 4), (10, 3, 4), (8, 2, 5)])
@pytest.mark.parametrize("progress_tol", [1e-9, 1e-3])
def test_c_certificate_gives_the_core_status_and_point(m, k, p, progress_tol):
    """Every problem iterates (u0 is infeasible); where either side reaches the certificate (says solved
    or numerical_error) the statuses are equal, and a certified x is the core's within 1e-9 relative.
    With progress_tol = 1e-3 the exterior path stops far from x*_Q (the C code without the certificate
    ended up to 5e-7 away) and the certificate moves it there. (At that coarse stop a few paths end
    violated; there the gradient projection's iteration limit may differ: "max_iter" / "infeasible".)"""
    results = _c_and_core(m, k, p, 40, seed=m + k + p, progress_tol=progress_tol)
    assert all(iterations > 0 for *_, iterations in results)
    certified = {"solved", "numerical_error"}
    for _, status_c, status_py, *_ in results:
        if status_c in certified or status_py in certified:
            assert status_c == status_py
    solved = [(u_c, u_py) for _, s, _, u_c, u_py, _ in results if s == "solved"]
    assert len(solved) >= 30
    for u_c, u_py in solved:
        assert np.abs(u_c - u_py).max() <= 1e-9 * max(1.0, np.abs(u_py).max())
    assert {r[0] for r in results if r[1] == "solved"} == set(KINDS)


def test_c_certificate_moves_a_coarse_end_of_the_path_to_clarabels_optimum():
    """A coarse progress stop (1e-3) ends the path early; C's certified u is Clarabel's optimum."""
    rng = np.random.default_rng(5)
    m, p = 8, 4
    c = CEPA(m, 0, p=p, hot_start=False, progress_tol=1e-3)
    checked = 0
    for _ in range(10):
        W, c_u, _, _, lb, ub, A_in, b_in = _problem(rng, m, 0, p, "plain")
        c.set_problem(W, np.zeros((0, m)), lb, ub, c_u=c_u)
        c.set_inequalities(A_in, b_in)
        u, status = c.solve(np.zeros(0))
        ref = solve_qp(QP(2 * W, c_u, A_in=A_in, b_in=b_in, lb=lb, ub=ub), "clarabel")
        if status == "solved":
            np.testing.assert_allclose(u, ref.x, atol=1e-6)
            checked += 1
    assert checked >= 8


def test_c_certificate_says_numerical_error_where_the_core_does():
    """Degenerate vertices (every inequality active at the optimum, more active rows than the nullspace
    has dimensions): A_S A_S' is singular, the least-norm multipliers need not have the KKT signs and
    the core's certificate fails on about a quarter of them; C says "numerical_error" on the same
    problems but for rounding (measured: 2 of 100 differ, C refusing a point the core certifies). A
    solved u is the core's and Clarabel's."""
    rng = np.random.default_rng(1)
    m, p = 10, 12
    c = CEPA(m, 0, p=p, hot_start=False)
    core = EPAEngine(m, 0, p, EPAOptions())
    statuses, differ = [], 0
    for _ in range(30):
        R = rng.standard_normal((m, m))
        W = R @ R.T / m + 0.1 * np.eye(m)
        lb, ub = -np.ones(m), np.ones(m)
        uf = rng.uniform(-1, 1, m)
        uf[: m // 2] = np.sign(uf[: m // 2])
        A_in = rng.standard_normal((p, m))
        b_in = A_in @ uf
        c_u = -2 * W @ (uf + 10 * rng.standard_normal(m))
        c.set_problem(W, np.zeros((0, m)), lb, ub, c_u=c_u)
        c.set_inequalities(A_in, b_in)
        u, status = c.solve(np.zeros(0))
        py = core.solve(W, 1.0, c_u, np.zeros((0, m)), np.zeros(0), lb, ub, A_in, b_in, np.zeros((0, m)),
                        np.zeros(0))
        differ += str(status) != str(py.status)
        if status == py.status == "solved":
            assert np.abs(u - py.u).max() <= 1e-9
        if status == "solved":
            ref = solve_qp(QP(2 * W, c_u, A_in=A_in, b_in=b_in, lb=lb, ub=ub), "clarabel")
            np.testing.assert_allclose(u, ref.x, atol=1e-6)
        statuses.append(str(status))
    assert differ <= 2
    assert statuses.count("numerical_error") >= 3 and statuses.count("solved") >= 10
