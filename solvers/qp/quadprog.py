"""quadprog (Goldfarb-Idnani dual active set) behind the workbench QP interface."""

from __future__ import annotations

from time import perf_counter
from typing import Any

import numpy as np

from solvers.qp._base import (
    INFEASIBLE,
    NUMERICAL_ERROR,
    ONLY_B_EQ,
    ONLY_G,
    BackendBase,
    NativeSession,
    jacobi_scaling,
    scaled_hessian,
    solved,
)
from workbench.qp import Capabilities, Solution

#: quadprog reports failures only by raising ValueError; its message containing this phrase means
#: the constraints are inconsistent (infeasible), any other failure is a numerical error.
INFEASIBLE_PHRASE = "inconsistent"


#: quadprog also solves in Jacobi-scaled variables when H's diagonal is positive and lies outside
#: [1 / MAGNITUDE, MAGNITUDE], even if narrowly spread: on a box-only corpus QP with H ~ 1e6-3e9 and
#: box widths ~1e-3 Goldfarb-Idnani called the bounds "inconsistent"; scaled, it solved it.
MAGNITUDE = 1e4


def magnitude_scaling(H: np.ndarray) -> np.ndarray | None:
    """d = diag(H)^-1/2 if H's diagonal is positive and its largest entry is outside
    [1 / MAGNITUDE, MAGNITUDE], else None."""
    diag = H.diagonal()
    if not diag.size or not diag.min() > 0:
        return None
    top = diag.max()
    return 1.0 / np.sqrt(diag) if not 1.0 / MAGNITUDE <= top <= MAGNITUDE else None


class QuadprogSession(NativeSession):
    """quadprog: ``min 1/2 x'Gx - a'x s.t. C'x >= b`` with ``C = [A_eq; I_fixed; -A_in; -I; I]'`` and
    ``b = [b_eq; lb_fixed; -b_in; -ub; lb]``, the first ``meq`` rows equalities (a variable with
    lb = ub is one equality row: Goldfarb-Idnani needs linearly independent active constraints and
    reported two bound rows of it as "inconsistent"); rows with an infinite right-hand side are
    left out. quadprog keeps no state between calls (each solve starts from
    scratch), so a session only keeps C, b and -g built: an update of b_eq or g writes that block
    alone, any other rebuilds them (~10 us at n = 10). A badly scaled H (see :func:`solvers.qp._base.jacobi_scaling`) is
    solved in the Jacobi-scaled variables y = x / d: H -> dHd, g -> dg, C -> diag(d) C, x = d y."""

    def __init__(self, backend, qp, options, warm_start):
        super().__init__(backend, qp, options, warm_start)
        import quadprog

        self._solve_qp = quadprog.solve_qp
        self._factorized = options.get("factorized", False)
        self._assemble(qp)

    def _assemble(self, qp):
        fixed = qp.lb == qp.ub  # one equality row each: the two bound rows would be linearly dependent
        fin_in = np.isfinite(qp.b_in)
        fin_ub, fin_lb = np.isfinite(qp.ub) & ~fixed, np.isfinite(qp.lb) & ~fixed
        eye = np.eye(qp.n)
        self._C = np.vstack([qp.A_eq, eye[fixed], -qp.A_in[fin_in], -eye[fin_ub], eye[fin_lb]]).T
        self._b = np.concatenate([qp.b_eq, qp.lb[fixed], -qp.b_in[fin_in], -qp.ub[fin_ub], qp.lb[fin_lb]])
        self._meq = qp.n_eq + int(fixed.sum())
        if not self._b.size:  # quadprog indexes C's first column even without constraints: one 0'x >= -1
            self._C, self._b = np.zeros((qp.n, 1)), np.array([-1.0])
        self._b_eq = self._b[:qp.n_eq]  # the view that b_eq updates overwrite
        self._H = qp.H  # kept: qp.H is a property reading the QP's shared part
        self._d = None if self._factorized else jacobi_scaling(qp.H)
        if self._d is None and not self._factorized:
            self._d = magnitude_scaling(qp.H)
        if self._d is not None:
            self._H, self._C = scaled_hessian(qp.H, self._d), self._C * self._d[:, None]
        self._neg_g = self._scaled_neg_g(qp.g)

    def _scaled_neg_g(self, g):
        return -g if self._d is None else -(g * self._d)

    def update(self, qp, changed):
        self.qp = qp
        if changed is ONLY_B_EQ:
            self._b_eq[...] = qp.b_eq
        elif changed is ONLY_G:
            self._neg_g = self._scaled_neg_g(qp.g)
        else:
            self._assemble(qp)

    def solve(self):
        qp = self.qp
        start = perf_counter()
        try:
            x, _, _, iterations, _, _ = self._solve_qp(self._H, self._neg_g, self._C, self._b, self._meq,
                                                       self._factorized)
        except ValueError as exc:  # quadprog reports failures only by raising
            solve_time = perf_counter() - start
            status = INFEASIBLE if INFEASIBLE_PHRASE in str(exc) else NUMERICAL_ERROR
            return Solution(None, status, -1, solve_time, 0.0, self.name, str(exc), qp=qp)
        solve_time = perf_counter() - start
        if self._d is not None:
            x = x * self._d
        return solved(x, iterations.item(0), solve_time, self.name, None, qp)  # item: a Python int


class QuadprogBackend(BackendBase):
    """quadprog (Goldfarb-Idnani). Needs H positive definite (else status numerical_error).

    Defaults: none (an exact active-set method; a badly scaled H is Jacobi-scaled, see
    :class:`QuadprogSession`). Options: ``factorized`` (H holds R^-1 of H = R'R; never scaled).
    "constraints are inconsistent" -> infeasible.
    """

    name, module, distribution = "quadprog", "quadprog", "quadprog"
    capabilities = Capabilities(dense=True, sparse=False, warm_start=False, hot_start=False, data_update=False,
                                infeasibility_detection=True)
    defaults: dict[str, Any] = {}
    session_class = QuadprogSession
    presolve_default = True

    def _known_options(self):
        return frozenset({"factorized"})
