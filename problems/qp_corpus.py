"""A seeded corpus of degenerate, badly scaled and infeasible QPs and allocation problems, each with
its ground truth computed independently of the solvers under test (the ``qp-robustness`` study).

Every item is drawn from ``numpy.random.default_rng((seed, kind, index))``, so item ``index`` is
the same whatever the chunking; its class is ``classes[index % len(classes)]``.

QPs (min 1/2 x'Hx + g'x s.t. A_eq x = b_eq, A_in x <= b_in, lb <= x <= ub, n in [2, max_n]):

* ``identity``, ``diagonal`` (entries 10^U(-2, 2)), ``ill_conditioned`` (Q diag(s) Q', condition
  10^U(6, 9)): H of that kind with equalities, inequalities (some active at a known feasible point)
  and a box around that point;
* ``box_without_zero`` (the box is shifted away from 0), ``zero_width_box`` (a third of the
  variables fixed, lb = ub), ``duplicate_rows`` (equality and inequality rows repeated),
  ``redundant_rows`` (rows that are combinations of others, consistent; implied inequalities);
* ``badly_scaled``: a well-scaled problem in y, written in x = D y with D = diag(10^U(-3, 3)), the
  rows scaled by 10^U(-3, 3) and the objective by 10^U(-6, 6). Its reference is that of the
  well-scaled problem, transformed exactly (x* = D y*, f* = sigma f_y*), not a solve of the scaled one;
  ``badly_scaled_box_only`` the same of a box-only problem with diagonal H (as the box-only QPs with
  H entries from 1e-6 to 1e9 on which solvers have claimed wrong optima);
* ``infeasible_equality_box`` (sum x = beyond what the box reaches), ``infeasible_inequalities``
  (a'x <= beta and a'x >= beta + delta), ``infeasible_equalities`` (a'x = beta and a'x = beta +
  delta), ``infeasible_inequality_box`` (a >= 0, a'x below its minimum over the box); the margins
  delta are relative, 10^U(-3, 0), so some are nearly feasible;
* ``box_only`` (diagonal H: the optimum is the clipped unconstrained minimiser, a closed form),
  ``unconstrained`` (no constraint at all: x* = -H^-1 g);
* ``mpc_like``: 16 variables, 32 inequalities [M; -M] x <= b of a lower-triangular prediction
  matrix M, b > 0, H with eigenvalues from 1e-3 to 1e2 (smallest exactly 1e-3).

Allocation problems ((6.1)/(6.2) data: B (k x m), box, Wu; k in [1, max_k], m in (k, max_m]):
``identity_wu``, ``diagonal_wu`` (10^U(-1, 1)), ``ill_conditioned_wu`` (condition 10^U(6, 8)),
``box_without_zero``, ``nearly_rank_deficient`` (B's smallest singular value 10^U(-9, -6) of its
largest; v attainable or not, alternately), ``unattainable`` (v = s h(c) c, h the support function
of the attainable set in a random unit direction c, s ~ U(1.05, 3): outside it, guaranteed),
``near_boundary`` (v = s rho(c) c, rho the radial distance of the attainable set's boundary in a
random direction c, by an LP; s ~ U(0.95, 0.999) attainable and U(1.001, 1.05) not, alternately),
``huge_v`` (|v| = 1e300; attainable by no bounded u). The others place v = B u0 with u0 inside the
box: attainable by construction.

Ground truth (never from the workbench's solvers):

* QP feasibility: an LP (HiGHS through ``scipy.optimize.linprog``), cross-checked with Clarabel's
  status and with the design of the item; the three must agree, else the item is "uncertain";
* QP optimum: Clarabel through cvxpy at tolerances 1e-10, cross-checked by PIQP through cvxpy;
  the objectives are recomputed from x here; if the two differ by more than 1e-7 of the objective
  scale (below), the item is uncertain. Closed forms replace both where they exist (box-only with
  diagonal H, unconstrained);
* allocation: attainable when the bounded least-squares point (BVLS) u in the box has
  |B u - v|_inf <= 1e-9 scale (a certificate); not attainable when the LP min t s.t.
  |B u - v| <= t, u in the box (HiGHS), and the BVLS residual are both >= 1e-6 scale; uncertain in
  between. The optimal residual r* = min over the box of ||B u - v||_2 by BVLS, cross-checked by
  Clarabel (on the problem divided by its scale) where v is not attainable; for huge v a
  closed-form test (a row of v beyond sum_j |B_ij| max|u_j|) and r* = ||v|| (relative error
  below 1e-290).

Scales (used by the study's tolerances): ``constraint_scale`` = the largest magnitude among b_eq,
b_in, the finite bounds and the row products |A||x*| (so "1e-6 scaled" is relative to the data);
``objective_scale`` = |1/2 x*'Hx*| + |g'x*|; for allocation ``scale`` = max(|v|_inf, |B|_inf
max_j max(|umin_j|, |umax_j|)).

Malformed inputs (:func:`malformed_cases`): each a description of a call that must raise a named
error (``workbench.errors``) rather than an unrelated exception or silent acceptance.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

__all__ = [
    "QP_CLASSES",
    "ALLOCATION_CLASSES",
    "QP_INFEASIBLE_CLASSES",
    "QPItem",
    "AllocationItem",
    "MalformedCase",
    "qp_item",
    "qp_items",
    "qp_sequence",
    "SEQUENCE_CLASSES",
    "allocation_item",
    "allocation_items",
    "qp_truth",
    "allocation_truth",
    "malformed_cases",
    "safe_norm",
]

QP_INFEASIBLE_CLASSES = ("infeasible_equality_box", "infeasible_inequalities", "infeasible_equalities",
                         "infeasible_inequality_box")
QP_CLASSES = ("identity", "diagonal", "ill_conditioned", "box_without_zero", "zero_width_box", "duplicate_rows",
              "redundant_rows", "badly_scaled", "badly_scaled_box_only", *QP_INFEASIBLE_CLASSES, "box_only",
              "unconstrained", "mpc_like")
ALLOCATION_CLASSES = ("identity_wu", "diagonal_wu", "ill_conditioned_wu", "box_without_zero", "nearly_rank_deficient",
                      "near_boundary", "unattainable", "huge_v")
#: The classes whose items start the session sequences (:func:`qp_sequence`).
SEQUENCE_CLASSES = ("mpc_like", "diagonal", "box_only", "zero_width_box", "ill_conditioned")
_QP_KIND, _ALLOCATION_KIND, _SEQUENCE_KIND = 1, 2, 3

#: Tolerances of the references (see the module docstring).
REFERENCE_TOL = 1e-10
REFERENCE_AGREEMENT = 1e-7
ATTAINABLE_TOL, UNATTAINABLE_TOL = 1e-9, 1e-6
HUGE_V = 1e300


def safe_norm(r: np.ndarray) -> float:
    """||r||_2 without overflow or underflow (scaled by the largest magnitude)."""
    r = np.asarray(r, dtype=float)
    top = float(np.abs(r).max(initial=0.0))
    if top == 0.0 or not math.isfinite(top):
        return top
    return top * float(np.linalg.norm(r / top))


# ---------------------------------------------------------------------------------------------
# Items
# ---------------------------------------------------------------------------------------------


@dataclass
class QPItem:
    """One QP of the corpus and its ground truth (``truth``: feasible, certain, objective, x, scales)."""

    id: str
    cls: str
    H: np.ndarray
    g: np.ndarray
    A_eq: np.ndarray
    b_eq: np.ndarray
    A_in: np.ndarray
    b_in: np.ndarray
    lb: np.ndarray | None
    ub: np.ndarray | None
    designed_feasible: bool
    truth: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.g)

    def fields(self) -> dict[str, np.ndarray | None]:
        """Keyword arguments of ``workbench.qp.QP`` (None for an absent part)."""
        rows = lambda A, b: (A, b) if len(b) else (None, None)
        A_eq, b_eq = rows(self.A_eq, self.b_eq)
        A_in, b_in = rows(self.A_in, self.b_in)
        return {"H": self.H, "g": self.g, "A_eq": A_eq, "b_eq": b_eq, "A_in": A_in, "b_in": b_in,
                "lb": self.lb, "ub": self.ub}

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.H @ x + self.g @ x)

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of any constraint at x (absolute; 0 if feasible)."""
        worst = 0.0
        if len(self.b_eq):
            worst = max(worst, float(np.abs(self.A_eq @ x - self.b_eq).max()))
        if len(self.b_in):
            worst = max(worst, float((self.A_in @ x - self.b_in).max()))
        if self.lb is not None:
            worst = max(worst, float((self.lb - x).max()))
        if self.ub is not None:
            worst = max(worst, float((x - self.ub).max()))
        return worst


@dataclass
class AllocationItem:
    """One allocation problem: B, box, Wu and v, with its ground truth (``truth``: attainable,
    certain, residual r*, gap, scale)."""

    id: str
    cls: str
    B: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    Wu: np.ndarray
    v: np.ndarray
    designed_attainable: bool
    truth: dict[str, Any] = field(default_factory=dict)

    @property
    def k(self) -> int:
        return self.B.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]


# ---------------------------------------------------------------------------------------------
# QP generators
# ---------------------------------------------------------------------------------------------


def _orthogonal(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def _spd(rng: np.random.Generator, eigenvalues: np.ndarray) -> np.ndarray:
    Q = _orthogonal(rng, len(eigenvalues))
    H = (Q * eigenvalues) @ Q.T
    return 0.5 * (H + H.T)


def _hessian(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    if kind == "identity":
        return np.eye(n)
    if kind == "diagonal":
        return np.diag(10.0 ** rng.uniform(-2, 2, n))
    condition = 10.0 ** rng.uniform(6, 9)
    return _spd(rng, np.logspace(0, -math.log10(condition), n))


def _general(rng: np.random.Generator, n: int, hessian: str = "identity", offset: float = 0.0) -> dict:
    """A feasible QP around a point x0: equalities through x0, inequalities with some active at x0,
    a box around x0 (shifted by ``offset``), g drawn so that constraints bind."""
    x0 = rng.uniform(-1, 1, n) + offset
    n_eq = int(rng.integers(0, max(1, n // 4) + 1))
    n_in = int(rng.integers(1, n + 1))
    A_eq = rng.standard_normal((n_eq, n))
    A_in = rng.standard_normal((n_in, n))
    slack = np.where(rng.random(n_in) < 0.3, 0.0, rng.uniform(0, 1, n_in))
    lb = x0 - rng.uniform(0.2, 2, n)
    ub = x0 + rng.uniform(0.2, 2, n)
    H = _hessian(rng, n, hessian)
    g = -H @ (x0 + 3 * rng.standard_normal(n)) + rng.standard_normal(n)
    return {"H": H, "g": g, "A_eq": A_eq, "b_eq": A_eq @ x0, "A_in": A_in, "b_in": A_in @ x0 + slack,
            "lb": lb, "ub": ub, "feasible": True, "x0": x0}


def _shift(rng) -> float:
    """An offset of +-5..50: a box of half-width <= 3 around x0 + offset does not contain 0."""
    return float(rng.choice([-1, 1]) * rng.uniform(5, 50))


def _zero_width(rng, n):
    d = _general(rng, n, "diagonal")
    fixed = rng.permutation(n)[: max(1, n // 3)]
    d["lb"][fixed] = d["ub"][fixed] = d["x0"][fixed]
    return d


def _duplicate_rows(rng, n):
    d = _general(rng, n, "diagonal")
    pick = lambda rows: rng.integers(0, rows, size=max(1, rows // 2))
    if len(d["b_eq"]) == 0:  # at least one equality to repeat
        a = rng.standard_normal((1, n))
        d["A_eq"], d["b_eq"] = a, a @ d["x0"]
    eq = pick(len(d["b_eq"]))
    d["A_eq"], d["b_eq"] = np.vstack([d["A_eq"], d["A_eq"][eq]]), np.concatenate([d["b_eq"], d["b_eq"][eq]])
    inq = pick(len(d["b_in"]))
    d["A_in"], d["b_in"] = np.vstack([d["A_in"], d["A_in"][inq]]), np.concatenate([d["b_in"], d["b_in"][inq]])
    return d


def _redundant_rows(rng, n):
    d = _general(rng, n, "identity")
    x0 = d["x0"]
    a = rng.standard_normal((2, n))
    combo = rng.standard_normal(2) @ a  # a consistent combination of two equality rows
    d["A_eq"] = np.vstack([d["A_eq"], a, combo])
    d["b_eq"] = d["A_eq"] @ x0
    c = rng.uniform(0.5, 2, len(d["b_in"]))
    implied = np.vstack([c[:, None] * d["A_in"], d["A_in"].sum(axis=0)])  # implied by the rows themselves
    loose = np.where(rng.random(len(c)) < 0.5, 0.0, 1.0)  # half exactly parallel, half strictly looser
    implied_b = np.concatenate([c * d["b_in"] + loose, [d["b_in"].sum() + 1.0]])
    d["A_in"], d["b_in"] = np.vstack([d["A_in"], implied]), np.concatenate([d["b_in"], implied_b])
    return d


def _badly_scaled(rng, n, box_only: bool = False):
    base = _box_only(rng, n, diagonal=True) if box_only else _general(rng, n, "diagonal")
    D = 10.0 ** rng.uniform(-3, 3, n)
    sigma = 10.0 ** rng.uniform(-6, 6)
    r_eq = 10.0 ** rng.uniform(-3, 3, len(base["b_eq"]))
    r_in = 10.0 ** rng.uniform(-3, 3, len(base["b_in"]))
    Dinv = 1.0 / D
    d = {"H": sigma * (Dinv[:, None] * base["H"] * Dinv[None, :]), "g": sigma * Dinv * base["g"],
         "A_eq": r_eq[:, None] * base["A_eq"] * Dinv, "b_eq": r_eq * base["b_eq"],
         "A_in": r_in[:, None] * base["A_in"] * Dinv, "b_in": r_in * base["b_in"],
         "lb": D * base["lb"], "ub": D * base["ub"], "feasible": True}
    d["H"] = 0.5 * (d["H"] + d["H"].T)
    d["transform"] = (base, D, sigma)
    return d


def _infeasible_equality_box(rng, n):
    d = _general(rng, n, "diagonal")
    margin = 10.0 ** rng.uniform(-3, 0) * max(1.0, float(np.abs(d["ub"]).sum()))
    d["A_eq"] = np.vstack([d["A_eq"], np.ones(n)])
    d["b_eq"] = np.concatenate([d["b_eq"], [d["ub"].sum() + margin]])
    d["feasible"] = False
    return d


def _infeasible_inequalities(rng, n):
    d = _general(rng, n, "identity")
    a = rng.standard_normal(n)
    beta = float(a @ d["x0"])
    delta = 10.0 ** rng.uniform(-3, 0) * max(1.0, abs(beta))
    d["A_in"] = np.vstack([d["A_in"], a, -a])
    d["b_in"] = np.concatenate([d["b_in"], [beta, -beta - delta]])
    d["feasible"] = False
    return d


def _infeasible_equalities(rng, n):
    d = _general(rng, n, "identity")
    a = rng.standard_normal(n)
    beta = float(a @ d["x0"])
    delta = 10.0 ** rng.uniform(-3, 0) * max(1.0, abs(beta))
    d["A_eq"] = np.vstack([d["A_eq"], a, a])
    d["b_eq"] = np.concatenate([d["b_eq"], [beta, beta + delta]])
    d["feasible"] = False
    return d


def _infeasible_inequality_box(rng, n):
    d = _general(rng, n, "diagonal")
    a = rng.uniform(0.1, 1, n)
    lowest = float(a @ d["lb"])  # the least a'x over the box (a >= 0)
    delta = 10.0 ** rng.uniform(-3, 0) * max(1.0, abs(lowest))
    d["A_in"] = np.vstack([d["A_in"], a])
    d["b_in"] = np.concatenate([d["b_in"], [lowest - delta]])
    d["feasible"] = False
    return d


def _box_only(rng, n, diagonal: bool = False):
    diagonal = rng.random() < 0.5 or diagonal
    H = np.diag(10.0 ** rng.uniform(-2, 2, n)) if diagonal else _spd(rng, 10.0 ** rng.uniform(-2, 2, n))
    lb = rng.uniform(-2, 0.5, n)
    ub = lb + rng.uniform(0.1, 2, n)
    return {"H": H, "g": 3 * rng.standard_normal(n) * np.diag(H), "A_eq": np.zeros((0, n)), "b_eq": np.zeros(0),
            "A_in": np.zeros((0, n)), "b_in": np.zeros(0), "lb": lb, "ub": ub, "feasible": True}


def _unconstrained(rng, n):
    return {"H": _spd(rng, 10.0 ** rng.uniform(-2, 2, n)), "g": rng.standard_normal(n), "A_eq": np.zeros((0, n)),
            "b_eq": np.zeros(0), "A_in": np.zeros((0, n)), "b_in": np.zeros(0), "lb": None, "ub": None,
            "feasible": True}


def _mpc_like(rng, n):
    n = 16  # the size of the public MPC set: 16 variables, 32 inequalities
    M = np.tril(rng.uniform(0.05, 0.3, (n, n)))  # a prediction matrix: outputs are sums of inputs
    H = _spd(rng, np.concatenate([[1e-3], 10.0 ** rng.uniform(-3, 2, n - 1)]))
    b = rng.uniform(0.5, 2, 2 * n)
    return {"H": H, "g": 10 * rng.standard_normal(n), "A_eq": np.zeros((0, n)), "b_eq": np.zeros(0),
            "A_in": np.vstack([M, -M]), "b_in": b, "lb": None, "ub": None, "feasible": True}


_QP_GENERATORS = {
    "identity": partial(_general, hessian="identity"),
    "diagonal": partial(_general, hessian="diagonal"),
    "ill_conditioned": partial(_general, hessian="ill_conditioned"),
    "box_without_zero": lambda rng, n: _general(rng, n, "diagonal", offset=_shift(rng)),
    "zero_width_box": _zero_width,
    "duplicate_rows": _duplicate_rows,
    "redundant_rows": _redundant_rows,
    "badly_scaled": _badly_scaled,
    "badly_scaled_box_only": partial(_badly_scaled, box_only=True),
    "infeasible_equality_box": _infeasible_equality_box,
    "infeasible_inequalities": _infeasible_inequalities,
    "infeasible_equalities": _infeasible_equalities,
    "infeasible_inequality_box": _infeasible_inequality_box,
    "box_only": _box_only,
    "unconstrained": _unconstrained,
    "mpc_like": _mpc_like,
}
assert set(_QP_GENERATORS) == set(QP_CLASSES)  # a module invariant, not user input


def _item_class(classes, index: int, known) -> str:
    classes = tuple(classes)
    if not classes:
        raise ValueError("classes: expected at least one class name")
    unknown = sorted(set(classes) - set(known))
    if unknown:
        raise ValueError(f"classes: unknown {unknown}; known: {', '.join(known)}")
    return classes[index % len(classes)]


def qp_item(seed: int, index: int, classes=QP_CLASSES, max_n: int = 60, truth: bool = True) -> QPItem:
    """Item ``index`` of the QP corpus of ``seed`` (with its ground truth unless ``truth=False``)."""
    cls = _item_class(classes, index, QP_CLASSES)
    if max_n < 2:
        raise ValueError(f"max_n: expected at least 2, got {max_n}")
    rng = np.random.default_rng((seed, _QP_KIND, index))
    n = int(rng.integers(2, max_n + 1))
    data = _QP_GENERATORS[cls](rng, n)
    item = QPItem(f"qp-{seed}-{index}", cls, data["H"], data["g"], data["A_eq"], data["b_eq"], data["A_in"],
                  data["b_in"], data["lb"], data["ub"], bool(data["feasible"]))
    if truth:
        item.truth = qp_truth(item, transform=data.get("transform"))
    return item


def qp_items(seed: int, first: int, count: int, classes=QP_CLASSES, max_n: int = 60) -> list[QPItem]:
    return [qp_item(seed, i, classes, max_n) for i in range(first, first + count)]


def qp_sequence(seed: int, index: int, length: int, classes=SEQUENCE_CLASSES, max_n: int = 60) -> list[QPItem]:
    """Sequence ``index``: ``length`` QPs of one structure, for a persistent session (``QPSolver``
    with ``update``), ids ``seq-SEED-INDEX.STEP``. The first is drawn as item ``index`` of the QP
    corpus over ``classes`` would be; each next one keeps H and the matrices and draws new g (the
    first's plus noise of its size), new b_in and new bounds (shifted by up to half their spread,
    down as well as up): some are infeasible, and the session must say so and recover afterwards.
    Each has its own ground truth (its design is the LP's verdict)."""
    if length < 1:
        raise ValueError(f"length: expected at least 1, got {length}")
    first = qp_item(seed, index, classes, max_n)
    first.id = f"seq-{seed}-{index}.0"
    rng = np.random.default_rng((seed, _SEQUENCE_KIND, index))
    items = [first]
    for step in range(1, length):
        g = first.g + np.abs(first.g).mean() * rng.standard_normal(first.n)
        spread = lambda b: float(np.abs(b).mean()) if len(b) else 0.0
        b_in = first.b_in + spread(first.b_in) * rng.uniform(-0.5, 0.5, len(first.b_in))
        lb, ub = first.lb, first.ub
        if lb is not None:
            shift = 0.5 * (ub - lb) * rng.uniform(-1, 1, first.n)
            lb, ub = lb + shift, ub + shift
        feasible = bool(_lp_feasible_data(first.A_eq, first.b_eq, first.A_in, b_in, lb, ub))
        item = QPItem(f"seq-{seed}-{index}.{step}", first.cls, first.H, g, first.A_eq, first.b_eq, first.A_in, b_in,
                      lb, ub, designed_feasible=feasible)
        item.truth = qp_truth(item)
        items.append(item)
    return items


# ---------------------------------------------------------------------------------------------
# QP ground truth
# ---------------------------------------------------------------------------------------------


def _lp_feasible_data(A_eq, b_eq, A_in, b_in, lb, ub) -> bool | None:
    """Feasibility of the constraints by HiGHS (an LP with zero objective); None if it cannot tell."""
    from scipy.optimize import linprog

    n = A_eq.shape[1]
    lb = lb if lb is not None else np.full(n, -np.inf)
    ub = ub if ub is not None else np.full(n, np.inf)
    has = lambda b: len(b) > 0
    res = linprog(np.zeros(n), A_ub=A_in if has(b_in) else None, b_ub=b_in if has(b_in) else None,
                  A_eq=A_eq if has(b_eq) else None, b_eq=b_eq if has(b_eq) else None,
                  bounds=list(zip(lb, ub)), method="highs")
    return {0: True, 2: False}.get(res.status)


def _lp_feasible(item: QPItem) -> bool | None:
    return _lp_feasible_data(item.A_eq, item.b_eq, item.A_in, item.b_in, item.lb, item.ub)


def _cvxpy_solve(item: QPItem, solver: str) -> tuple[str, np.ndarray | None]:
    """(status, x) of the QP by ``solver`` through cvxpy at tight tolerances."""
    import cvxpy as cp

    x = cp.Variable(item.n)
    constraints = []
    if len(item.b_eq):
        constraints.append(item.A_eq @ x == item.b_eq)
    if len(item.b_in):
        constraints.append(item.A_in @ x <= item.b_in)
    if item.lb is not None:
        constraints.append(x >= item.lb)
    if item.ub is not None:
        constraints.append(x <= item.ub)
    objective = cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(item.H)) + item.g @ x)
    options = ({"tol_gap_abs": REFERENCE_TOL, "tol_gap_rel": REFERENCE_TOL, "tol_feas": REFERENCE_TOL,
                "max_iter": 500} if solver == "CLARABEL" else
               {"eps_abs": REFERENCE_TOL, "eps_rel": REFERENCE_TOL, "max_iter": 2000})
    problem = cp.Problem(objective, constraints)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver=solver, **options)
    except cp.error.SolverError:
        return "error", None
    status = problem.status
    if status in ("infeasible", "infeasible_inaccurate"):
        return "infeasible", None
    if status in ("optimal", "optimal_inaccurate") and x.value is not None:
        return status, np.asarray(x.value, dtype=float)
    return str(status), None


def _closed_form(item: QPItem) -> np.ndarray | None:
    """The exact optimum where one exists: unconstrained (-H^-1 g), box-only with diagonal H (clip)."""
    if item.lb is None and item.ub is None and not len(item.b_eq) and not len(item.b_in):
        return np.linalg.solve(item.H, -item.g)
    box_only = item.lb is not None and item.ub is not None and not len(item.b_eq) and not len(item.b_in)
    if box_only and np.count_nonzero(item.H - np.diag(np.diag(item.H))) == 0:
        return np.clip(-item.g / np.diag(item.H), item.lb, item.ub)
    return None


def _scales(item: QPItem, x: np.ndarray) -> tuple[float, float]:
    """(constraint_scale, objective_scale) at the optimum x (see the module docstring)."""
    parts = [np.abs(item.b_eq), np.abs(item.b_in), np.abs(item.A_eq) @ np.abs(x), np.abs(item.A_in) @ np.abs(x)]
    parts += [np.abs(b[np.isfinite(b)]) for b in (item.lb, item.ub) if b is not None]
    constraint_scale = max((float(p.max()) for p in parts if p.size), default=0.0)
    objective_scale = abs(0.5 * float(x @ item.H @ x)) + abs(float(item.g @ x))
    return constraint_scale, objective_scale


def qp_truth(item: QPItem, transform=None) -> dict[str, Any]:
    """Ground truth of a QP item (see the module docstring); ``transform`` = (base data, D, sigma) of
    a badly scaled item, whose reference is the well-scaled base problem's, mapped exactly."""
    if transform is not None:
        base_data, D, sigma = transform
        base = QPItem(item.id, "base", *(base_data[k] for k in ("H", "g", "A_eq", "b_eq", "A_in", "b_in", "lb", "ub")),
                      True)
        base_truth = qp_truth(base)
        truth = dict(base_truth)
        if base_truth["x"] is not None:
            x = D * np.asarray(base_truth["x"])
            truth.update(x=x.tolist(), objective=sigma * base_truth["objective"], method="transformed " +
                         base_truth["method"])
            truth["constraint_scale"], truth["objective_scale"] = _scales(item, x)
        return truth
    lp = _lp_feasible(item)
    status, x = _cvxpy_solve(item, "CLARABEL")
    clarabel = None if status not in ("optimal", "optimal_inaccurate", "infeasible") else status != "infeasible"
    votes = {"design": item.designed_feasible, "lp": lp, "clarabel": clarabel}
    feasible = item.designed_feasible
    certain = lp is not None and clarabel is not None and lp == clarabel == feasible
    truth: dict[str, Any] = {"feasible": feasible, "certain": certain, "votes": votes, "objective": math.nan,
                             "x": None, "constraint_scale": math.nan, "objective_scale": math.nan,
                             "agreement": math.nan, "method": "none"}
    if not feasible:
        return truth
    exact = _closed_form(item)
    if exact is not None:
        x, method, agreement = exact, "closed form", 0.0
    else:
        method = "clarabel"
        _, x2 = _cvxpy_solve(item, "PIQP")
        candidates = [c for c in (x, x2) if c is not None]
        if not candidates:
            truth["certain"] = False
            return truth
        f = [item.objective(c) for c in candidates]
        x = candidates[int(np.argmin(f))] if x is None or x2 is None else x
        agreement = abs(f[0] - f[1]) if len(f) == 2 else math.inf
    constraint_scale, objective_scale = _scales(item, x)
    relative = agreement / max(objective_scale, 1e-300)
    agreed = relative <= REFERENCE_AGREEMENT and item.violation(x) <= 1e-8 * max(constraint_scale, 1e-300)
    truth.update(x=x.tolist(), objective=item.objective(x), constraint_scale=constraint_scale,
                 objective_scale=objective_scale, agreement=relative, method=method,
                 certain=truth["certain"] and agreed)
    return truth


# ---------------------------------------------------------------------------------------------
# Allocation problems
# ---------------------------------------------------------------------------------------------


def _allocation_weight(rng, m: int, cls: str) -> np.ndarray:
    if cls == "diagonal_wu":
        return np.diag(10.0 ** rng.uniform(-1, 1, m))
    if cls == "ill_conditioned_wu":
        return _spd(rng, np.logspace(0, -rng.uniform(6, 8), m))
    return np.eye(m)


def allocation_item(seed: int, index: int, classes=ALLOCATION_CLASSES, max_k: int = 10, max_m: int = 20,
                    truth: bool = True) -> AllocationItem:
    """Item ``index`` of the allocation corpus of ``seed`` (with its ground truth unless ``truth=False``)."""
    cls = _item_class(classes, index, ALLOCATION_CLASSES)
    if not 1 <= max_k < max_m:
        raise ValueError(f"max_k, max_m: expected 1 <= max_k < max_m, got {max_k}, {max_m}")
    rng = np.random.default_rng((seed, _ALLOCATION_KIND, index))
    # a nearly rank-deficient B needs two singular values at least (with one, B itself is merely tiny)
    k = int(rng.integers(2 if cls == "nearly_rank_deficient" and max_k >= 2 else 1, max_k + 1))
    m = int(rng.integers(k + 1, max_m + 1))
    B = rng.standard_normal((k, m))
    umax = rng.uniform(0.5, 2, m)
    umin = -rng.uniform(0.5, 2, m)
    if cls == "box_without_zero":
        shift = rng.choice([-1, 1]) * rng.uniform(3, 10)  # |shift| > 2 >= |umin|, |umax|: 0 is outside
        umin, umax = umin + shift, umax + shift
    if cls == "nearly_rank_deficient":
        U, s, Vt = np.linalg.svd(B, full_matrices=False)
        s[-1] = s[0] * 10.0 ** rng.uniform(-9, -6)
        B = (U * s) @ Vt
    u0 = umin + (umax - umin) * rng.uniform(0.05, 0.95, m)
    v, attainable = B @ u0, True
    if cls == "unattainable" or (cls == "nearly_rank_deficient" and index % 2 == 1):
        v, attainable = _beyond_reach(rng, B, umin, umax), False
    if cls == "near_boundary":
        c = rng.standard_normal(k)
        c /= np.linalg.norm(c)
        attainable = index % 2 == 0
        v = (rng.uniform(0.95, 0.999) if attainable else rng.uniform(1.001, 1.05)) * _radius(B, umin, umax, c) * c
    if cls == "huge_v":
        v = HUGE_V * np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
        attainable = False
    item = AllocationItem(f"alloc-{seed}-{index}", cls, B, umin, umax, _allocation_weight(rng, m, cls), v, attainable)
    if truth:
        item.truth = allocation_truth(item)
    return item


def _radius(B, umin, umax, c) -> float:
    """The distance from 0 to the boundary of the attainable set along the unit direction c: max t
    s.t. B u = t c, u in the box (an LP, HiGHS; 0 lies inside when the box contains 0 and B has full
    row rank)."""
    from scipy.optimize import linprog

    k, m = B.shape
    objective = np.zeros(m + 1)
    objective[-1] = -1.0
    res = linprog(objective, A_eq=np.hstack([B, -c[:, None]]), b_eq=np.zeros(k),
                  bounds=list(zip(umin, umax)) + [(0.0, None)], method="highs")
    return float(res.x[-1])


def _beyond_reach(rng, B, umin, umax) -> np.ndarray:
    """A v outside the attainable set, guaranteed: v = s h(c) c for a unit direction c, with h(c) =
    max over the box of c'B u (the support function, in closed form) and s ~ U(1.05, 3) (if h(c) <= 0,
    v = (|h(c)| + 1) s c), so that c'v > h(c)."""
    c = rng.standard_normal(B.shape[0])
    c /= np.linalg.norm(c)
    w = c @ B
    support = float(np.maximum(w * umin, w * umax).sum())
    s = rng.uniform(1.05, 3)
    return (s * support if support > 0 else s * (abs(support) + 1.0)) * c


def allocation_items(seed: int, first: int, count: int, classes=ALLOCATION_CLASSES, max_k: int = 10,
                     max_m: int = 20) -> list[AllocationItem]:
    return [allocation_item(seed, i, classes, max_k, max_m) for i in range(first, first + count)]


def _attainability_gap(B, umin, umax, v) -> float | None:
    """min over the box of ||B u - v||_inf by an LP (HiGHS); None if the LP fails."""
    from scipy.optimize import linprog

    k, m = B.shape
    c = np.zeros(m + 1)
    c[-1] = 1.0
    ones = np.ones((k, 1))
    res = linprog(c, A_ub=np.block([[B, -ones], [-B, -ones]]), b_ub=np.concatenate([v, -v]),
                  bounds=list(zip(umin, umax)) + [(0.0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else None


def _least_residual(B, umin, umax, v) -> tuple[np.ndarray, float]:
    """(u by BVLS, r* by Clarabel): min over the box of ||B u - v||_2, two ways."""
    import cvxpy as cp
    from scipy.optimize import lsq_linear

    bvls = np.clip(lsq_linear(B, v, bounds=(umin, umax), method="bvls", tol=1e-13).x, umin, umax)
    u = cp.Variable(B.shape[1])
    scale = allocation_scale(B, umin, umax, v)  # Clarabel's tolerances are absolute: solve at scale 1
    problem = cp.Problem(cp.Minimize(cp.sum_squares((B / scale) @ u - v / scale)), [u >= umin, u <= umax])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver="CLARABEL", tol_gap_abs=REFERENCE_TOL, tol_gap_rel=REFERENCE_TOL,
                          tol_feas=REFERENCE_TOL)
        clarabel = safe_norm(B @ np.clip(u.value, umin, umax) - v) if u.value is not None else math.nan
    except cp.error.SolverError:
        clarabel = math.nan
    return bvls, clarabel


def allocation_scale(B, umin, umax, v) -> float:
    """max(|v|_inf, |B|_inf max_j max(|umin_j|, |umax_j|)): the magnitude B u and v can have."""
    reach = float(np.abs(B).sum(axis=1).max()) * float(np.maximum(np.abs(umin), np.abs(umax)).max())
    return max(float(np.abs(v).max(initial=0.0)), reach)


def allocation_truth(item: AllocationItem) -> dict[str, Any]:
    """Ground truth of an allocation item (see the module docstring)."""
    B, umin, umax, v = item.B, item.umin, item.umax, item.v
    scale = allocation_scale(B, umin, umax, v)
    reach = np.abs(B) @ np.maximum(np.abs(umin), np.abs(umax))
    if bool((np.abs(v) > reach).any()) and float(np.abs(v).max()) > 1e100:
        # beyond every LP's range; unattainable in closed form, r* = ||v|| to 1e-290
        return {"attainable": False, "certain": item.designed_attainable is False, "gap": None,
                "residual": safe_norm(v), "residual_check": safe_norm(v), "scale": scale, "method": "closed form"}
    gap = _attainability_gap(B, umin, umax, v)
    u, check = _least_residual(B, umin, umax, v)
    residual = safe_norm(B @ u - v)
    if float(np.abs(B @ u - v).max()) <= ATTAINABLE_TOL * scale:
        attainable = True  # certified by the point u itself (HiGHS' gap is accurate to ~1e-7 only)
    elif gap is not None and gap >= UNATTAINABLE_TOL * scale and residual >= UNATTAINABLE_TOL * scale:
        attainable = False
    else:
        attainable = None
    agreed = attainable or abs(residual - check) <= REFERENCE_AGREEMENT * scale
    return {"attainable": attainable if attainable is not None else item.designed_attainable,
            "certain": attainable is not None and attainable == item.designed_attainable and bool(agreed),
            "gap": gap, "residual": min(residual, check) if math.isfinite(check) else residual,
            "residual_check": check, "scale": scale, "method": "lp + bvls"}


# ---------------------------------------------------------------------------------------------
# Malformed inputs
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MalformedCase:
    """A call that must raise a named error: ``api`` "qp" (``QP(**fields)`` then ``solve_qp(qp,
    solver, **options)``) or "allocation" (``AllocationProblem(**fields)`` then ``allocate(prob, v,
    method, **options)``); ``fields`` / ``v`` override those of a small valid problem; ``target`` is
    the solver or method (None = each one the study runs); ``solver_argument`` replaces the solver name
    in the call (e.g. 42)."""

    label: str
    api: str
    fields: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    target: str | None = None
    v: Any = None
    solver_argument: Any = None


def malformed_base_qp() -> dict[str, np.ndarray]:
    """The valid QP the malformed QP cases start from (n = 3, one equality, one inequality, a box)."""
    return {"H": np.diag([2.0, 1.0, 3.0]), "g": np.array([1.0, -1.0, 0.5]), "A_eq": np.array([[1.0, 1.0, 1.0]]),
            "b_eq": np.array([0.5]), "A_in": np.array([[1.0, -1.0, 0.0]]), "b_in": np.array([0.3]),
            "lb": -np.ones(3), "ub": np.ones(3)}


def malformed_base_allocation() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The valid allocation problem ((k, m) = (2, 4)) and v the malformed allocation cases start from."""
    B = np.array([[1.0, 0.5, -0.3, 0.2], [0.0, 1.0, 0.4, -0.6]])
    return {"B": B, "umin": -np.ones(4), "umax": np.ones(4)}, np.array([0.3, -0.2])


def malformed_cases() -> list[MalformedCase]:
    """The malformed inputs: wrong types, complex data, empty B, bad option values, and the plain
    input errors every interface must already name (NaN, wrong shapes, lb > ub, non-convex H)."""
    H = malformed_base_qp()["H"]
    B = malformed_base_allocation()[0]["B"]
    return [
        MalformedCase("solve_qp(qp, 42)", "qp", target="", solver_argument=42),
        MalformedCase("complex H", "qp", {"H": H + 1j * np.eye(3)}),
        MalformedCase("complex g", "qp", {"g": np.array([1.0 + 2j, -1.0, 0.5])}),
        MalformedCase("NaN in g", "qp", {"g": np.array([np.nan, -1.0, 0.5])}),
        MalformedCase("lb > ub", "qp", {"lb": np.array([0.5, -1.0, -1.0]), "ub": np.array([-0.5, 1.0, 1.0])}),
        MalformedCase("non-convex H", "qp", {"H": np.diag([2.0, -1.0, 3.0])}),
        MalformedCase("A_in of the wrong width", "qp", {"A_in": np.ones((1, 4))}),
        MalformedCase("warm_start of the wrong length", "qp", options={"warm_start": np.zeros(2)}),
        MalformedCase("unknown option", "qp", options={"no_such_option": 1}),
        MalformedCase("osqp max_iter=-5", "qp", options={"max_iter": -5}, target="osqp"),
        MalformedCase("piqp eps_abs=-1", "qp", options={"eps_abs": -1.0}, target="piqp"),
        MalformedCase("proxqp eps_abs=nan", "qp", options={"eps_abs": math.nan}, target="proxqp"),
        MalformedCase("qpoases nWSR='x'", "qp", options={"nWSR": "x"}, target="qpoases"),
        MalformedCase("B of shape (0, 3)", "allocation", {"B": np.zeros((0, 3)), "umin": -np.ones(3),
                                                          "umax": np.ones(3)}, v=np.zeros(0)),
        MalformedCase("complex B", "allocation", {"B": B + 1j * 0.1}),
        MalformedCase("complex v", "allocation", v=np.array([0.3 + 0.5j, -0.2])),
        MalformedCase("v of the wrong length", "allocation", v=np.array([0.3, -0.2, 0.1])),
        MalformedCase("NaN in v", "allocation", v=np.array([np.nan, -0.2])),
        MalformedCase("umin > umax", "allocation", {"umin": np.array([0.5, -1, -1, -1]),
                                                    "umax": np.array([-0.5, 1, 1, 1])}),
        MalformedCase("unknown method", "allocation", target="no_such_method"),
    ]
