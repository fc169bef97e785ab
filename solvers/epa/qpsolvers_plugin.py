"""EPA as a qpsolvers backend: ``import solvers.epa.qpsolvers_plugin`` registers solver "epa".

    import qpsolvers
    import solvers.epa.qpsolvers_plugin  # noqa: F401
    x = qpsolvers.solve_qp(P, q, G, h, A, b, lb, ub, solver="epa")

qpsolvers' problem min 1/2 x'Px + q'x s.t. G x <= h, A x = b, lb <= x <= ub is exactly the QP of
:mod:`workbench.qp` (H = P, g = q, A_in = G, b_in = h, A_eq = A, b_eq = b), which EPA solves as
(6.2) with the general inequalities (6.65) and W = P / 2. P must be positive definite (EPA solves
strictly convex QPs). Sparse matrices are densified (EPA is a dense method). The solution is
"found" only when EPA's status is "solved"; for unattainable equalities or inconsistent constraints
EPA returns its compromise (6.2.4) with status "infeasible", reported as not found, the status and
the compromise kept in ``Solution.extras``. EPA computes no multipliers: y, z and z_box stay None.
Keyword options are those of the "epa" solver of :func:`workbench.qp.solve_qp` (``infeasible``
and the fields of :class:`solvers.epa.options.EPAOptions`); ``initvals`` is ignored (EPA's hot start
continues from its own nullspace state, not from a primal point).
"""

from __future__ import annotations

import numpy as np

from workbench.qp import QP, Status, solve_qp

__all__ = ["epa_solve_problem", "register"]

NAME = "epa"


def _dense(matrix):
    if matrix is None:
        return None
    return np.asarray(matrix.toarray() if hasattr(matrix, "toarray") else matrix, dtype=float)


def epa_solve_problem(problem, initvals=None, verbose: bool = False, **options):
    """Solve a ``qpsolvers.Problem`` with EPA; returns a ``qpsolvers.Solution``."""
    from qpsolvers import Solution

    del initvals  # see the module docstring
    P, q, G, h, A, b, lb, ub = problem.unpack()
    qp = QP(_dense(P), np.asarray(q, dtype=float), A_eq=_dense(A), b_eq=b, A_in=_dense(G), b_in=h, lb=lb, ub=ub)
    sol = solve_qp(qp, solver="epa", **options)
    found = sol.status == Status.SOLVED
    if verbose:
        print(f"EPA: {sol.status}, {sol.iterations} iterations, {1e6 * sol.solve_time:.1f} us")
    extras = {"status": str(sol.status), "iterations": sol.iterations, "x_compromise": sol.x}
    return Solution(problem=problem, found=found, x=sol.x if found else None,
                    obj=float(sol.objective) if found else None, extras=extras, solve_time=sol.solve_time)


def epa_solve_qp(P, q, G=None, h=None, A=None, b=None, lb=None, ub=None, initvals=None, verbose=False, **options):
    """qpsolvers' per-solver ``*_solve_qp`` form: the primal solution, or None when not found."""
    from qpsolvers import Problem

    solution = epa_solve_problem(Problem(P, q, G, h, A, b, lb, ub), initvals, verbose, **options)
    return solution.x if solution.found else None


def register() -> None:
    """Add "epa" to qpsolvers' solver table, its available and dense solver lists (idempotent)."""
    import qpsolvers
    from qpsolvers import solvers as qpsolvers_solvers

    qpsolvers_solvers.solve_function[NAME] = epa_solve_problem
    for names in (qpsolvers.available_solvers, qpsolvers.dense_solvers):
        if NAME not in names:
            names.append(NAME)


register()
