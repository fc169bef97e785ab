"""The QP container's validation and the registry, independent of any backend."""

import numpy as np
import pytest

from workbench.errors import BoundsError, DimensionError, NonFiniteError, NotConvexError, UnknownNameError
from workbench.qp import (
    QP,
    Capabilities,
    ResolveSession,
    Solution,
    Status,
    available_solvers,
    get_backend,
    register_solver,
    solve_qp,
    solver_info,
)


def test_valid_qp_fills_missing_parts():
    qp = QP(np.eye(3), np.zeros(3))
    assert qp.A_eq.shape == (0, 3) and qp.A_in.shape == (0, 3)
    assert np.all(np.isneginf(qp.lb)) and np.all(np.isposinf(qp.ub))


@pytest.mark.parametrize(
    "kwargs, error, field",
    [
        (dict(H=np.ones((2, 3)), g=np.zeros(2)), DimensionError, "H"),
        (dict(H=np.eye(2), g=np.zeros(3)), DimensionError, "g"),
        (dict(H=-np.eye(2), g=np.zeros(2)), NotConvexError, "H"),
        (dict(H=np.array([[1.0, 1.0], [0.0, 1.0]]), g=np.zeros(2)), NotConvexError, "symmetric"),
        (dict(H=np.eye(2), g=np.array([np.nan, 0.0])), NonFiniteError, "g"),
        (dict(H=np.eye(2), g=np.zeros(2), lb=[1.0, 1.0], ub=[0.0, 0.0]), BoundsError, "lb"),
        (dict(H=np.eye(2), g=np.zeros(2), A_eq=np.ones((1, 2))), DimensionError, "b_eq"),
        (dict(H=np.eye(2), g=np.zeros(2), A_in=np.ones((1, 3)), b_in=[1.0]), DimensionError, "A_in"),
        (dict(H=np.eye(2), g=np.zeros(2), A_in=np.ones((1, 2)), b_in=[-np.inf]), NonFiniteError, "b_in"),
    ],
)
def test_invalid_qp_names_the_field(kwargs, error, field):
    with pytest.raises(error, match=field):
        QP(**kwargs)


def test_replace_checks_only_changed_fields_and_keeps_shape():
    qp = QP(np.eye(2), np.zeros(2), lb=-np.ones(2), ub=np.ones(2))
    assert np.array_equal(qp.replace(g=[1.0, 2.0]).g, [1.0, 2.0])
    with pytest.raises(DimensionError):
        qp.replace(g=np.zeros(3))
    with pytest.raises(BoundsError):
        qp.replace(lb=[2.0, 2.0])
    with pytest.raises(NotConvexError):
        qp.replace(H=-np.eye(2))


def test_solution_residual_and_objective_are_computed_by_the_interface():
    qp = QP(np.eye(2), -np.ones(2), A_eq=np.ones((1, 2)), b_eq=[1.0], lb=np.zeros(2), ub=np.ones(2))
    sol = Solution(np.array([0.5, 0.7]), "solved", qp=qp)
    assert sol.status is Status.SOLVED
    assert sol.primal_residual == pytest.approx(0.2)
    assert sol.objective == pytest.approx(0.5 * (0.25 + 0.49) - 1.2)


def test_unknown_solver_is_a_clear_error():
    with pytest.raises(UnknownNameError, match="unknown solver 'nosuch'"):
        get_backend("nosuch")


# --- property-based validation: every defect, in the constructor and in replace() / update() ------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from workbench.qp import QPSolver  # noqa: E402

DEFECTS = {
    # defect -> (error class, text the message must contain)
    "g_shape": (DimensionError, "g"),
    "b_eq_shape": (DimensionError, "b_eq"),
    "b_in_shape": (DimensionError, "b_in"),
    "lb_shape": (DimensionError, "lb"),
    "ub_shape": (DimensionError, "ub"),
    "A_eq_cols": (DimensionError, "A_eq"),
    "A_in_cols": (DimensionError, "A_in"),
    "H_nan": (NonFiniteError, "H"),
    "g_nan": (NonFiniteError, "g"),
    "g_inf": (NonFiniteError, "g"),
    "A_eq_inf": (NonFiniteError, "A_eq"),
    "b_eq_nan": (NonFiniteError, "b_eq"),
    "A_in_nan": (NonFiniteError, "A_in"),
    "b_in_neginf": (NonFiniteError, "b_in"),
    "b_in_nan": (NonFiniteError, "b_in"),
    "lb_nan": (NonFiniteError, "lb"),
    "ub_nan": (NonFiniteError, "ub"),
    "lb_posinf": (NonFiniteError, "lb"),
    "ub_neginf": (NonFiniteError, "ub"),
    "lb_above_ub": (BoundsError, "lb"),
    "H_asymmetric": (NotConvexError, "symmetric"),
    "H_indefinite": (NotConvexError, "semidefinite"),
}
SHAPE_DEFECTS = {d for d, (e, _) in DEFECTS.items() if e is DimensionError}


@st.composite
def qp_data(draw):
    """Valid QP data: n 1..6, up to 3 equality and 3 inequality rows, some infinite bounds."""
    n = draw(st.integers(1, 6))
    n_eq, n_in = draw(st.integers(0, 3)), draw(st.integers(0, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    lb = np.where(rng.random(n) < 0.3, -np.inf, -rng.uniform(0.0, 2.0, n))
    ub = np.where(rng.random(n) < 0.3, np.inf, rng.uniform(0.0, 2.0, n))
    return dict(H=M @ M.T + 0.1 * np.eye(n), g=rng.standard_normal(n), A_eq=rng.standard_normal((n_eq, n)),
                b_eq=rng.standard_normal(n_eq), A_in=rng.standard_normal((n_in, n)),
                b_in=np.where(rng.random(n_in) < 0.3, np.inf, rng.standard_normal(n_in)), lb=lb, ub=ub)


def _inject(data: dict, defect: str, index: int) -> dict:
    """A copy of ``data`` with one defect; ``index`` picks the entry (modulo the size)."""
    d = {k: np.array(v, dtype=float) for k, v in data.items()}
    n = d["H"].shape[0]
    i = index % n
    field, _, kind = defect.partition("_")
    if defect.startswith(("A_eq", "A_in", "b_eq", "b_in")):
        field, kind = defect[:4], defect[5:]
    if kind == "shape":
        d[field] = np.zeros(d[field].size + 1)
    elif kind == "cols":
        d[field] = np.zeros((1, n + 1))
        d["b" + field[1:]] = np.zeros(1)
    elif kind in ("nan", "inf", "neginf", "posinf"):
        if d[field].size == 0:  # give the empty constraint block one row to spoil
            d["A" + field[1:] if field.startswith("b") else field] = np.ones((1, n))
            d["b" + field[1:] if field.startswith("A") else field] = np.zeros(1)
        value = {"nan": np.nan, "inf": np.inf, "neginf": -np.inf, "posinf": np.inf}[kind]
        d[field].flat[index % d[field].size] = value
    elif defect == "lb_above_ub":
        d["lb"][i], d["ub"][i] = 1.0, 0.0
    elif defect == "H_asymmetric":
        if n == 1:
            d = dict(H=np.array([[1.0, 1.0], [0.0, 1.0]]), g=np.zeros(2), A_eq=np.zeros((0, 2)), b_eq=np.zeros(0),
                     A_in=np.zeros((0, 2)), b_in=np.zeros(0), lb=-np.ones(2), ub=np.ones(2))
        else:
            d["H"][0, 1] += 1.0
    elif defect == "H_indefinite":
        d["H"] = d["H"] - (np.linalg.eigvalsh(d["H"])[-1] + 1.0) * np.eye(n)
    return d


@settings(max_examples=150, deadline=None)
@given(data=qp_data(), defect=st.sampled_from(sorted(DEFECTS)), index=st.integers(0, 50))
def test_each_validation_error_is_raised_and_names_the_field(data, defect, index):
    error, text = DEFECTS[defect]
    QP(**data)  # the data itself is valid
    with pytest.raises(error, match=text):
        QP(**_inject(data, defect, index))


@settings(max_examples=150, deadline=None)
@given(data=qp_data(), defect=st.sampled_from(sorted(set(DEFECTS) - {"A_eq_cols", "A_in_cols"})),
       index=st.integers(0, 50))
def test_replace_checks_the_changed_field_like_the_constructor(data, defect, index):
    """The fast path of replace() (one reduction per field) must catch every defect the
    constructor catches, with the same error class and field name."""
    qp = QP(**data)
    bad = _inject(data, defect, index)
    changed = {k: v for k, v in bad.items() if v.shape != np.shape(data[k]) or not np.array_equal(v, data[k],
                                                                                                     equal_nan=True)}
    if any(np.shape(data[k]) != v.shape for k, v in changed.items()) and defect not in SHAPE_DEFECTS:
        return  # the defect needed a new constraint row: a structure change, tested by the shape defects
    error, text = DEFECTS[defect]
    if defect in SHAPE_DEFECTS or defect == "H_asymmetric" and data["H"].shape == (1, 1):
        error, text = DimensionError, None
    with pytest.raises(error, match=text):
        qp.replace(**changed)


@settings(max_examples=60, deadline=None)
@given(data=qp_data())
def test_valid_data_is_accepted_and_stored_as_float_arrays(data):
    qp = QP(**{k: v.tolist() if v.size else v for k, v in data.items()})  # lists lose the shape of (0, n)
    assert qp.n == data["H"].shape[0]
    for name, value in data.items():
        assert np.array_equal(getattr(qp, name), value)
    assert qp.replace(g=data["g"] + 1.0).g.dtype == np.float64


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_huge_finite_entries_are_not_mistaken_for_inf():
    """The cheap finiteness test (a sum) overflows beyond 1.8e308; the exact test decides."""
    qp = QP(np.eye(2), [1e200, -1e200])
    assert qp.replace(g=[1.5e308, 1.5e308]).g[0] == 1.5e308
    with pytest.raises(NonFiniteError, match="g"):
        qp.replace(g=[1e300, np.inf])


def test_a_rejected_update_leaves_the_session_unchanged():
    qp = QP(np.eye(2), -np.ones(2), lb=-np.ones(2), ub=np.ones(2))
    session = QPSolver("daqp", qp)
    with pytest.raises(NonFiniteError, match="g"):
        session.update(g=[np.nan, 0.0])
    with pytest.raises(BoundsError, match="lb"):
        session.update(lb=[2.0, 2.0])
    assert session.qp is qp
    assert np.allclose(session.solve().x, [1.0, 1.0])


def test_solve_qp_argument_errors():
    qp = QP(np.eye(2), np.zeros(2))
    with pytest.raises(TypeError, match="qp"):
        solve_qp(np.eye(2), solver="daqp")
    with pytest.raises(DimensionError, match="warm_start"):
        solve_qp(qp, solver="daqp", warm_start=np.zeros(3))
    with pytest.raises(NonFiniteError, match="warm_start"):
        solve_qp(qp, solver="daqp", warm_start=[np.nan, 0.0])


class _FixedPointBackend:
    """A minimal third-party backend: returns the box projection of -g (exact for H = I)."""

    name = "test-fixed"
    capabilities = Capabilities()

    def __init__(self, tag: str = "a") -> None:
        self.tag = tag

    def version(self) -> str:
        return self.tag

    def available(self):
        return True, ""

    def solve(self, qp, warm_start=None, **options):
        return Solution(np.clip(-qp.g, qp.lb, qp.ub), "solved", iterations=1, solver=self.name, qp=qp)

    def session(self, qp, **options):
        return ResolveSession(self, qp, **options)


@pytest.fixture
def registered_fake():
    from workbench import qp as qp_module

    register_solver("test-fixed", _FixedPointBackend())
    yield
    qp_module._REGISTRY.pop("test-fixed", None)
    qp_module._RESOLVED.clear()


def test_a_backend_registered_at_run_time_is_used_everywhere(registered_fake):
    qp = QP(np.eye(2), np.array([-3.0, 0.5]), lb=-np.ones(2), ub=np.ones(2))
    assert "test-fixed" in available_solvers()
    assert np.array_equal(solve_qp(qp, solver="test-fixed").x, [1.0, -0.5])
    session = QPSolver("test-fixed", qp)
    session.update(g=[0.5, 0.5])
    assert np.array_equal(session.solve().x, [-0.5, -0.5])
    row = next(r for r in solver_info() if r["name"] == "test-fixed")
    assert row["available"] == "yes" and row["version"] == "a" and row["capabilities"] == ""
    with pytest.raises(ValueError, match="already registered"):
        register_solver("test-fixed", _FixedPointBackend())
    register_solver("test-fixed", _FixedPointBackend("b"), replace=True)
    assert get_backend("test-fixed").version() == "b"  # the remembered backend was forgotten


def test_solver_info_lists_every_registered_solver_with_its_capabilities():
    rows = {r["name"]: r for r in solver_info()}
    assert {"osqp", "piqp", "qpoases", "daqp", "proxqp", "quadprog", "clarabel", "cvxpy", "epa"} <= set(rows)
    assert rows["daqp"]["capabilities"] == "warm_start, hot_start, data_update, infeasibility_detection"
    assert "cvxpy:CLARABEL" in rows["cvxpy"]["variants"]
    for row in rows.values():
        assert row["available"] in ("yes", "no")
        assert row["available"] == "yes" or row["reason"]


def test_cli_solvers_prints_every_solver(capsys):
    from workbench.cli import main

    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    for name in ("osqp", "piqp", "qpoases", "daqp", "proxqp", "quadprog", "clarabel", "cvxpy"):
        assert any(line.startswith(name) and " yes " in line for line in out.splitlines()), name
