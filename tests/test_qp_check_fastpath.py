"""The closed loop's post-solve check on the data a DAQP session holds (workbench.qp_fastpath's
TwoSidedData / two_sided_check, called by DAQPSession.checked_solve) against the plain check
(relative_violation on the packed constraints, and workbench.qp.checked)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from problems.qp_corpus import QP_CLASSES, qp_item, qp_sequence
from solvers.qp.daqp import session_arrays
from workbench.qp import QP, QPSolver, Status, checked
from workbench.qp_fastpath import check_pack, relative_violation, two_sided_check, two_sided_violation

CHECK = two_sided_check()


def _corpus_qps(count_per_class: int = 3, max_n: int = 12):
    items = [qp_item(5, i, max_n=max_n, truth=False) for i in range(count_per_class * len(QP_CLASSES))]
    return [QP(**item.fields()) for item in items]


def _edge_qps(rng):
    """Infinite bounds and rows, no constraint at all, equalities only, inequalities only."""
    n = 6
    H, g = np.eye(n), rng.standard_normal(n)
    A = rng.standard_normal((3, n))
    lb, ub = -rng.uniform(0.5, 2, n), rng.uniform(0.5, 2, n)
    lb[[0, 2]], ub[[1, 2]] = -np.inf, np.inf
    b_in = np.array([1.0, np.inf, 0.5])
    return [
        QP(H, g),
        QP(H, g, lb=lb, ub=ub),
        QP(H, g, A_eq=A[:2], b_eq=rng.standard_normal(2)),
        QP(H, g, A_in=A, b_in=b_in),
        QP(H, g, A_eq=A[:1], b_eq=[0.3], A_in=A[1:], b_in=b_in[1:], lb=lb, ub=ub),
        QP(1e12 * H, g, A_eq=1e-6 * A[:1], b_eq=[1e-7], lb=1e6 * lb, ub=1e6 * ub),
    ]


def _points(rng, qp):
    """Points near and far from feasibility, and non-finite ones."""
    n = qp.n
    base = np.clip(rng.standard_normal(n), np.where(np.isfinite(qp.lb), qp.lb, -1.0),
                   np.where(np.isfinite(qp.ub), qp.ub, 1.0))
    points = [base, base + 1e-7 * rng.standard_normal(n), base + 10 * rng.standard_normal(n), np.zeros(n),
              np.full(n, 1e300)]
    for bad in (np.nan, np.inf, -np.inf):
        x = base.copy()
        x[rng.integers(n)] = bad
        points.append(x)
    return points


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def test_the_check_on_the_session_data_is_the_packed_check_to_the_last_bit():
    rng = np.random.default_rng(0)
    qps = _corpus_qps() + _edge_qps(rng)
    compared = 0
    for qp in qps:
        data = session_arrays(qp, 1)[4]
        pack = check_pack(qp)
        for x in _points(rng, qp):
            plain = relative_violation(pack, qp.b_eq, x)
            assert _same(two_sided_violation(data.buffer, x), plain), (qp, x)
            assert _same(CHECK(data.address, x), plain)
            compared += 1
        strided = np.repeat(_points(rng, qp)[0], 2)[::2]  # x of any strides
        assert _same(CHECK(data.address, strided), relative_violation(pack, qp.b_eq, strided))
    assert compared > 400


def test_a_wrong_length_x_is_infinitely_wrong():
    qp = _edge_qps(np.random.default_rng(1))[4]
    data = session_arrays(qp, 1)[4]
    assert CHECK(data.address, np.zeros(qp.n + 1)) == np.inf
    assert CHECK(data.address, np.zeros(qp.n - 1)) == np.inf


def _plain(qp):
    """What the plain path says of DAQP's answer: a fresh session's own solve, then ``checked``."""
    return checked(QPSolver("daqp", qp)._session.solve(), qp)


def _agree(fast, plain):
    assert fast.status is plain.status
    assert (fast.x is None) == (plain.x is None)
    if fast.x is not None:
        np.testing.assert_array_equal(fast.x, plain.x)
    assert fast.info.get("backend_status") == plain.info.get("backend_status")


def test_daqp_sessions_give_the_status_of_checked_on_the_corpus():
    rng = np.random.default_rng(2)
    statuses = set()
    for qp in _corpus_qps() + _edge_qps(rng):
        session = QPSolver("daqp", qp)
        assert session.solve == session._session.checked_solve
        fast = session.solve()
        _agree(fast, _plain(qp))
        statuses.add(fast.status)
    assert {Status.SOLVED, Status.INFEASIBLE} <= statuses


@pytest.mark.parametrize("index", range(6))
def test_daqp_sessions_give_the_status_of_checked_along_update_sequences(index):
    sequence = [QP(**item.fields()) for item in qp_sequence(3, index, 6, max_n=12)]
    fast, plain = QPSolver("daqp", sequence[0]), QPSolver("daqp", sequence[0])
    for qp in sequence:
        changed = {name: getattr(qp, name) for name in ("g", "b_in", "lb", "ub") if getattr(qp, name).size}
        fast.update(**changed)
        plain.update(**changed)
        _agree(fast.solve(), checked(plain._session.solve(), plain.qp))


class _FakeModel:
    """DAQP's Model returning a given x with exitflag 1 (solved)."""

    def __init__(self, x):
        self.x = x

    def solve(self):
        return self.x.copy(), 0.0, 1, {"iterations": 1}


BOX = QP(np.eye(3), np.zeros(3), A_eq=np.ones((1, 3)), b_eq=[1.0], lb=np.zeros(3), ub=np.ones(3))


@pytest.mark.parametrize("x, status, keeps_x", [
    (np.array([0.2, 0.3, 0.5]), Status.SOLVED, True),
    (np.array([0.2, 0.3, 0.5 + 1e-9]), Status.SOLVED, True),  # within 1e-6 of the scale
    (np.array([0.2, 0.3, 0.6]), Status.NUMERICAL_ERROR, True),  # above b_eq
    (np.array([0.2, 0.3, 0.4]), Status.NUMERICAL_ERROR, True),  # below b_eq
    (np.array([-0.1, 0.6, 0.5]), Status.NUMERICAL_ERROR, True),  # outside the box
    (np.array([np.nan, 0.5, 0.5]), Status.NUMERICAL_ERROR, False),
    (np.array([np.inf, 0.0, 0.0]), Status.NUMERICAL_ERROR, False),
])
def test_a_claimed_solution_is_checked_after_updates(x, status, keeps_x):
    session = QPSolver("daqp", BOX)
    session.update(b_eq=np.array([0.9]))
    session.update(b_eq=np.array([1.0]))
    session._session.model = _FakeModel(x)
    sol = session.solve()
    assert sol.status is status and (sol.x is not None) == keeps_x
    if status is Status.NUMERICAL_ERROR:
        assert sol.info["backend_status"] == "solved"
    _agree(sol, checked(session._session.solve(), BOX))


def test_scaled_and_presolved_daqp_sessions_take_the_plain_check():
    H = np.diag([1e8, 1.0, 1e-4])
    qp = QP(H, np.ones(3), lb=-np.ones(3), ub=np.ones(3))
    scaled = QPSolver("daqp", qp)
    assert scaled._session._d is not None
    scaled._session.model = _FakeModel(np.array([0.0, 0.0, 2.0]))  # y = x / d: any x outside the box
    assert scaled.solve().status is Status.NUMERICAL_ERROR
    presolved = QPSolver("daqp", BOX, presolve=True)
    assert "solve" not in vars(presolved)  # QPSolver.solve itself: checked against the original QP
    assert presolved.solve().status is Status.SOLVED


@pytest.mark.parametrize("field, value", [("A_eq", np.array([[1.0, 1.0, 2.0]])), ("ub", np.array([1.0, 1.0, 0.4])),
                                          ("lb", np.array([0.25, 0.0, 0.0])), ("b_eq", np.array([0.9]))])
def test_the_check_follows_every_update_of_the_data(field, value):
    """An x feasible for the data before the update and infeasible after it is refused."""
    x = np.array([0.2, 0.3, 0.5])  # feasible for BOX
    assert BOX.primal_residual(x) == 0.0
    session = QPSolver("daqp", BOX)
    assert session.solve().status is Status.SOLVED
    session.update(**{field: value})
    session._session.model = _FakeModel(x)
    sol = session.solve()
    assert sol.status is Status.NUMERICAL_ERROR and sol.info["backend_status"] == "solved"
    _agree(sol, checked(session._session.solve(), session.qp))
