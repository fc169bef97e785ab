"""Independent references for the QP tests: the QP solved by Clarabel through cvxpy, not through the
project's QP interface."""

import cvxpy as cp
import numpy as np

from workbench.qp import QP


def clarabel_solve(qp: QP, *, gap: float, feas: float) -> tuple[str, np.ndarray | None, float]:
    """(cvxpy status, x or None, cvxpy's objective value) of ``qp`` by Clarabel at the gap and
    feasibility tolerances given; infinite bounds and rows are left out."""
    x = cp.Variable(qp.n)
    cons = []
    if qp.n_eq:
        cons.append(qp.A_eq @ x == qp.b_eq)
    finite = np.isfinite(qp.b_in)
    if finite.any():
        cons.append(qp.A_in[finite] @ x <= qp.b_in[finite])
    for bound, sign in ((qp.lb, 1.0), (qp.ub, -1.0)):
        idx = np.flatnonzero(np.isfinite(bound))
        if idx.size:
            cons.append(sign * x[idx] >= sign * bound[idx])
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(qp.H)) + qp.g @ x), cons)
    problem.solve(solver="CLARABEL", tol_gap_abs=gap, tol_gap_rel=gap, tol_feas=feas)
    value = None if x.value is None else np.asarray(x.value)
    return problem.status, value, problem.value
