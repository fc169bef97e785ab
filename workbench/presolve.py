"""Presolve of a dense convex QP: the reductions that make a degenerate or badly scaled problem an
ordinary one for every backend, and the map of the reduced solution back to the original variables.

Beyond the thesis (its solvers meet well-posed allocation QPs (6.1)/(6.2); the workbench's users
also pass MPC and hand-made QPs). The reductions, in this order:

* **fixed variables** (``lb_j = ub_j``): x_j is substituted, g <- g + H[:, F] x_F, b_eq <- b_eq -
  A_eq[:, F] x_F, b_in <- b_in - A_in[:, F] x_F; if every variable is fixed, no backend is called;
* **zero rows** (after the substitution): an inequality ``0 <= b`` is dropped, ``0 <= b < 0`` is a
  certificate of infeasibility;
* **parallel inequality rows** (the same direction up to a positive factor, duplicates included):
  only the tightest, ``min_i b_i / |a_i|``, is kept; an active-set method needs linearly
  independent active rows (Goldfarb-Idnani reported such QPs "inconsistent");
* **dependent equality rows** (a pivoted QR of A_eq', rank to ``DEPENDENCE_TOL``): a row that is
  a combination c of the kept ones is dropped when its right-hand side agrees, ``|b_i - c'b_K| <=
  CONSISTENCY_TOL (1 + |c|_1) scale``; otherwise ``e_i - c`` is a Farkas certificate of
  infeasibility (``A'(e_i - c) = 0``, ``b'(e_i - c) != 0``) and no backend is called;
* **scaling** of a badly scaled problem (H's diagonal, or the rows' largest entries, spread over
  more than ``SCALING_SPREAD``): x = d y with d = diag(H)^-1/2 (Jacobi; 1 where H_jj = 0), each
  constraint row divided by its largest entry, the objective multiplied by ``sigma = 1 /
  max|d H d|``. The solution is the same; the backends' tolerances then apply to comparable
  numbers. H's magnitude alone is not a reason: (6.1) at gamma = 1e6 (H ~ 1e6, a narrow diagonal
  spread) scaled to a unit diagonal cost proxqp two orders of accuracy in x (1e-4 against 1e-6).

The structural part (which variables are fixed, which rows are kept, the scaling) depends on H, the
matrices, b_in and the bounds: a :class:`Reduction` is made once per shared part of a QP (a closed
loop's snapshots, which change g or b_eq alone, share it) and applied per solve to g and b_eq
(:meth:`Reduction.reduce`), which also re-checks the consistency of the dropped equality rows.
The solution of the reduced QP is mapped back by :meth:`Reduction.restore`: x = the fixed values
and d y; the workbench's Solution carries no multipliers, so there are none to map. The status is
the backend's; the interface's post-solve check then judges x against the original QP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg.lapack

__all__ = ["Reduction", "reduction", "PARALLEL_TOL", "DEPENDENCE_TOL", "CONSISTENCY_TOL", "SCALING_SPREAD"]

#: Rows whose normalised directions differ by at most this (max-norm) are parallel.
PARALLEL_TOL = 1e-12
#: A diagonal entry of the pivoted QR of A_eq' below this times the largest ends the rank.
DEPENDENCE_TOL = 1e-10
#: A dropped (dependent) equality row must agree with the kept ones to this, relative (see above).
CONSISTENCY_TOL = 1e-9
#: Spread (largest / smallest) of H's diagonal or of the rows' scales beyond which a QP is scaled.
SCALING_SPREAD = 1e4


@dataclass
class Reduction:
    """The structural reductions of one QP (see the module docstring), made by :func:`reduction`.

    ``trivial`` is True when nothing is reduced (the QP is solved as it is). Otherwise ``template``
    is the reduced QP with the original g and b_eq mapped through :meth:`reduce` and ``infeasible``
    a reason when the structure alone proves the QP infeasible."""

    n: int
    trivial: bool
    free: np.ndarray | None = None  # indices of the variables kept
    fixed: np.ndarray | None = None  # indices of the fixed variables
    fixed_values: np.ndarray | None = None
    H_free_fixed: np.ndarray | None = None  # H[free][:, fixed]: the fixed variables' share of the gradient
    A_eq_fixed: np.ndarray | None = None  # A_eq[:, fixed]
    in_kept: np.ndarray | None = None  # rows of A_in kept (None: all)
    eq_kept: np.ndarray | None = None  # rows of A_eq kept (independent)
    eq_dropped: np.ndarray | None = None  # dependent rows dropped ...
    eq_combination: np.ndarray | None = None  # ... each a combination (rows) of the kept ones
    d: np.ndarray | None = None  # x_free = d y
    r_eq: np.ndarray | None = None  # kept equality rows divided by these
    sigma: float = 1.0  # objective multiplied by this
    template: object = None  # the reduced QP (workbench.qp.QP) with placeholder g, b_eq
    infeasible: str = ""
    summary: str = ""

    def reduce(self, qp):
        """(reduced QP, reason) for ``qp`` (which shares this reduction's structure): the reduced QP
        with g and b_eq of ``qp`` mapped, or (None, reason) when the equalities are inconsistent or
        the structure alone is infeasible."""
        if self.infeasible or self.template is None:  # infeasible, or every variable fixed
            return None, self.infeasible
        g, b_eq = qp.g, qp.b_eq
        if self.fixed is not None and self.fixed.size:
            g = g[self.free] + self.H_free_fixed @ self.fixed_values
            b_eq = b_eq - self.A_eq_fixed @ self.fixed_values
        if self.eq_dropped is not None and self.eq_dropped.size:
            kept, dropped = b_eq[self.eq_kept], b_eq[self.eq_dropped]
            gap = np.abs(dropped - self.eq_combination @ kept)
            scale = max(1.0, float(np.abs(b_eq).max(initial=0.0)))
            allowed = CONSISTENCY_TOL * (1.0 + np.abs(self.eq_combination).sum(axis=1)) * scale
            if (gap > allowed).any():
                return None, "inconsistent equality rows (a dependent row's right-hand side disagrees)"
            b_eq = kept
        if self.d is not None:
            g = g * self.d
        if self.r_eq is not None:
            b_eq = b_eq * self.r_eq
        if self.sigma != 1.0:
            g = g * self.sigma
        return self.template.replace(g=np.ascontiguousarray(g, dtype=float),
                                     b_eq=np.ascontiguousarray(b_eq, dtype=float)), ""

    def reduce_point(self, x):
        """The point of the reduced QP for ``x`` of the original one (a warm start)."""
        y = np.asarray(x, dtype=float)
        if self.free is not None:
            y = y[self.free]
        return y / self.d if self.d is not None else y

    def same_structure(self, other: Reduction) -> bool:
        """Whether ``other`` keeps the same variables and rows with the same scaling (a session then
        updates its backend's workspace instead of rebuilding it)."""
        fields = ("free", "fixed", "eq_kept", "eq_dropped", "in_kept", "d", "r_eq")
        if (self.trivial, self.infeasible, self.template is None) != (other.trivial, other.infeasible,
                                                                      other.template is None):
            return False
        return self.sigma == other.sigma and all(_same(getattr(self, f), getattr(other, f)) for f in fields)

    def restore(self, y):
        """x of the original QP from y of the reduced one (None stays None)."""
        if y is None:
            return None
        y = np.asarray(y, dtype=float)
        if self.d is not None:
            y = y * self.d
        if self.free is None:
            return y
        x = np.empty(self.n)
        x[self.free] = y
        x[self.fixed] = self.fixed_values
        return x


def reduction(qp) -> Reduction:
    """The :class:`Reduction` of ``qp`` (see the module docstring)."""
    n = qp.n
    fixed_mask = qp.lb == qp.ub
    H, A_eq, A_in, b_in, lb, ub = qp.H, qp.A_eq, qp.A_in, qp.b_in, qp.lb, qp.ub
    notes = []
    free = fixed = values = None
    if fixed_mask.any():
        free, fixed = np.flatnonzero(~fixed_mask), np.flatnonzero(fixed_mask)
        values = lb[fixed]
        b_in = b_in - A_in[:, fixed] @ values
        notes.append(f"{fixed.size} fixed variable(s)")
    keep_in, infeasible = _inequality_rows(A_in if free is None else A_in[:, free], b_in)
    if keep_in is not None:
        notes.append(f"{A_in.shape[0] - keep_in.size} redundant inequality row(s)")
    A_eq_free = A_eq if free is None else A_eq[:, free]
    eq_kept, eq_dropped, combination = _dependent_equalities(A_eq_free)
    if eq_dropped is not None:
        notes.append(f"{eq_dropped.size} dependent equality row(s)")
    if infeasible:
        return Reduction(n, False, infeasible=infeasible, summary=infeasible)
    if free is not None and free.size == 0:
        return Reduction(n, False, free=free, fixed=fixed, fixed_values=values, infeasible="",
                         summary="every variable fixed", template=None)
    # the reduced structure, before scaling
    H_r = H if free is None else H[np.ix_(free, free)]
    A_eq_r = A_eq_free if eq_kept is None else A_eq_free[eq_kept]
    A_in_r = A_in if free is None else A_in[:, free]
    b_in_r = b_in
    if keep_in is not None:
        A_in_r, b_in_r = A_in_r[keep_in], b_in_r[keep_in]
    lb_r, ub_r = (lb, ub) if free is None else (lb[free], ub[free])
    d, r_eq, r_in, sigma = _scaling(H_r, A_eq_r, A_in_r)
    if d is not None:
        notes.append("scaled")
    if not notes:
        return Reduction(n, True)
    if d is not None:
        H_r = H_r * d[:, None] * d * sigma
        A_eq_r = A_eq_r * d * r_eq[:, None]
        A_in_r = A_in_r * d * r_in[:, None]
        b_in_r = b_in_r * r_in
        lb_r, ub_r = lb_r / d, ub_r / d
    from workbench.qp import QP  # the QP class; workbench.qp imports this module first

    size = H_r.shape[0]
    template = QP(0.5 * (H_r + H_r.T), np.zeros(size), A_eq_r, np.zeros(A_eq_r.shape[0]), A_in_r, b_in_r,
                  lb_r, ub_r, check_convexity=False)
    return Reduction(
        n, False, free=free, fixed=fixed, fixed_values=values,
        H_free_fixed=None if free is None else H[np.ix_(free, fixed)],
        A_eq_fixed=None if free is None else A_eq[:, fixed],
        in_kept=keep_in, eq_kept=eq_kept, eq_dropped=eq_dropped, eq_combination=combination, d=d,
        r_eq=None if d is None else r_eq, sigma=sigma, template=template, summary=", ".join(notes))


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and bool(np.array_equal(a, b))


def _normalised_rows(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A with each row divided by its largest magnitude, those magnitudes)."""
    top = np.abs(A).max(axis=1, initial=0.0)
    return A / np.where(top > 0, top, 1.0)[:, None], top


def _projection(n: int) -> np.ndarray:
    """A fixed random direction in R^n: parallel rows (normalised) have equal projections on it,
    others almost surely not, so one product and a sort find the candidates."""
    w = _PROJECTIONS.get(n)
    if w is None:
        w = _PROJECTIONS[n] = np.random.default_rng(n).standard_normal(n)
    return w


_PROJECTIONS: dict[int, np.ndarray] = {}


def _inequality_rows(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray | None, str]:
    """(indices of the rows to keep, or None for all; a reason if a zero row is infeasible): zero
    rows and rows with b = +inf are dropped, of parallel rows the tightest is kept."""
    rows = A.shape[0]
    if rows == 0:
        return None, ""
    unit, top = _normalised_rows(A)
    zero = top == 0
    finite = b < np.inf
    if zero.any() and (b[zero] < 0).any():
        return None, "infeasible inequality row (0 <= b < 0)"
    keep = finite & ~zero
    candidates = np.flatnonzero(keep)
    if candidates.size > 1:
        h = unit[candidates] @ _projection(A.shape[1])
        order = candidates[np.argsort(h)]
        hs = np.sort(h)
        near = np.flatnonzero(np.diff(hs) <= 1e-9 * (1.0 + np.abs(hs[1:])))
        if near.size:
            _keep_tightest(unit, b / np.where(zero, 1.0, top), order, near, keep)
    return (None if keep.all() else np.flatnonzero(keep)), ""


def _keep_tightest(unit, tight, order, near, keep) -> None:
    """Of each chain of parallel rows among the sorted candidates (``near``: positions i where
    rows i and i + 1 of ``order`` project alike), keep only the one with the least ``tight``."""
    group = [order[near[0]]]
    for i in near:
        a, b = order[i], order[i + 1]
        if group[-1] != a:
            _keep_least(group, tight, keep)
            group = [a]
        if np.abs(unit[b] - unit[group[0]]).max() <= 10 * PARALLEL_TOL:
            group.append(b)
    _keep_least(group, tight, keep)


def _keep_least(group, tight, keep) -> None:
    if len(group) > 1:
        best = group[int(np.argmin(tight[group]))]
        keep[group] = False
        keep[best] = True


def _dependent_equalities(A: np.ndarray):
    """(kept rows, dropped rows, combination (dropped x kept)) of A by a pivoted QR of A' (LAPACK's
    dgeqp3, called directly: ~20 us less than scipy.linalg.qr), or (None, None, None) if its rows
    are independent."""
    rows = A.shape[0]
    if rows == 0:
        return None, None, None
    unit, top = _normalised_rows(A)
    if rows == 1:
        if top[0] > 0:
            return None, None, None
        return np.zeros(0, dtype=int), np.array([0]), np.zeros((1, 0))
    qr, jpvt, _, _, info = scipy.linalg.lapack.dgeqp3(unit.T)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqp3 failed with info = {info}")
    perm = jpvt - 1
    diag = np.abs(np.diagonal(qr))
    rank = int((diag > DEPENDENCE_TOL * diag[0]).sum()) if diag.size and diag[0] > 0 else 0
    if rank == rows:
        return None, None, None
    kept, dropped = np.sort(perm[:rank]), np.sort(perm[rank:])
    if rank == 0:
        return kept, dropped, np.zeros((dropped.size, 0))
    # A[dropped] = C A[kept]: least squares in the transposed form
    C = np.linalg.lstsq(A[kept].T, A[dropped].T, rcond=None)[0].T
    return kept, dropped, C


def _scaling(H: np.ndarray, A_eq: np.ndarray, A_in: np.ndarray):
    """(d, r_eq, r_in, sigma) if the QP is badly scaled (see the module docstring), else (None, None, None, 1)."""
    diag = H.diagonal()
    positive = diag[diag > 0]
    top_eq = np.abs(A_eq).max(axis=1, initial=0.0)
    top_in = np.abs(A_in).max(axis=1, initial=0.0)
    tops = np.concatenate((top_eq, top_in))
    tops = tops[tops > 0]
    bad = ((positive.size and positive.max() > SCALING_SPREAD * positive.min())
           or (tops.size and tops.max() > SCALING_SPREAD * tops.min()))
    if not bad:
        return None, None, None, 1.0
    d = np.ones(H.shape[0])
    d[diag > 0] = 1.0 / np.sqrt(diag[diag > 0])
    scaled_top = float(np.abs(H * d[:, None] * d).max(initial=0.0))
    sigma = 1.0 / scaled_top if scaled_top > 0 else 1.0
    row_scale = lambda A: 1.0 / np.where((t := np.abs(A * d).max(axis=1, initial=0.0)) > 0, t, 1.0)
    return d, row_scale(A_eq), row_scale(A_in), sigma
