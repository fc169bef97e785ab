"""The QP container's validation and the registry, independent of any backend."""

import numpy as np
import pytest

from workbench.errors import BoundsError, DimensionError, NonFiniteError, NotConvexError, UnknownNameError
from workbench.qp import QP, Solution, Status, get_backend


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
