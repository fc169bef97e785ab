"""Thesis example problems and the random allocation sets of section 6.5.

The thesis does not publish its random generator, so the one here is our choice, documented per
function and seeded through an explicit ``numpy.random.Generator``:

* B has standard-normal entries (full row rank with probability one);
* ``umax_i ~ U(0.5, 2)`` and ``umin_i ~ -U(0.5, 2)`` independently (an asymmetric box around 0);
* a *feasible* v is placed in one of two ways (``placement``):

  - "interior" (default): B u* with u* uniform in the box shrunk by 10 % (so v lies inside the AMS).
    Such a v is usually reached by the generalised inverse itself: EPA's mean exterior iterations at
    (10, 5) are 0.7-1.2, against the thesis' 5.0-7.5 (Table 6.4).
  - "boundary": ``s * rho(c) * c`` for a random unit direction c, ``rho(c)`` the radial distance of
    the AMS in that direction (an LP, :func:`ams_radius`) and ``s ~ U(0.9, 1)``: attainable, near
    the boundary of the AMS, so that several actuators saturate. This reproduces the thesis'
    difficulty: EPA takes 4.8-5.4 exterior iterations on average at (10, 5) (Table 6.4: 5.0-7.5)
    and 5.0-5.8 at (50, 25) (Table 6.5: 5.7-8.2);
* an *infeasible* v points in a random direction c and has length ``s * h(c)`` with
  ``h(c) = max_{u in box} c'Bu`` the support function of the AMS and ``s ~ U(1.2, 2)``; hence
  ``c'v > h(c)`` and v is outside the AMS, guaranteed;
* weightings: "identity"; "diagonal" with entries ``U(0.5, 2)``; "dense" ``Q diag(s) Q'`` with Q a
  random orthogonal matrix and ``s ~ U(0.5, 2)`` (condition number at most 4 for Wu, 16 for W);
* up: "zero" or "random" (uniform in the box, as for Table 6.6).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from workbench.allocation import AllocationProblem
from workbench.errors import InvalidValueError
from workbench.qp import QP

__all__ = [
    "thesis_example_664",
    "random_weight",
    "random_allocation_problem",
    "ams_radius",
    "PLACEMENTS",
    "RandomCase",
    "random_cases",
    "random_inequality_qp",
    "TABLE_6_7_G_SCALE",
    "WEIGHT_KINDS",
    "ERPINVExample",
    "thesis_example_521",
    "ClosedLoopExample",
    "closed_loop_example_666",
    "ninv_example_1",
    "ninv_example_2",
]

WEIGHT_KINDS = ("identity", "diagonal", "dense")


# --- (6.64): the small example of section 6.5.1 --------------------------------------------------------


#: The scale of the linear term of :func:`random_inequality_qp` whose active sets have the size that
#: Table 6.7's quadprog iteration counts imply (about ten constraints at m = 500, Wu = I).
TABLE_6_7_G_SCALE = 0.8


def thesis_example_664(Wv=None) -> tuple[AllocationProblem, np.ndarray, np.ndarray]:
    """Problem (6.64): B (3 x 5), box, up = 0, W = I; returns (problem, v_fea, v_inf).

    ``Wv`` defaults to I; Table 6.3 uses ``Wv = diag(100, 3, 52)``.
    """
    B = np.array(
        [
            [10.0, 8.0, 2.0, 1.0, 0.0],
            [-8.0, 10.0, -1.0, 2.0, 0.0],
            [-2366.0 / 1171.0, -869.0 / 2060.0, 91128.0 / 7709.0, -149.0 / 2393.0, 5.0],
        ]
    )
    umax = np.array([1.0, 2.0, 2.0, 5.0, 1.0])
    umin = np.array([-1.0, -1.0, -4.0, -4.0, -4.0])
    prob = AllocationProblem(B, umin, umax, Wv=Wv)
    return prob, np.array([20.0, 28.0, 27.0]), np.array([30.0, -25.0, 25.0])


# --- random sets of section 6.5 ----------------------------------------------------------------------


def random_weight(rng: np.random.Generator, size: int, kind: str) -> np.ndarray:
    """A full-rank weighting matrix of the given kind ("identity", "diagonal", "dense")."""
    if kind == "identity":
        return np.eye(size)
    if kind == "diagonal":
        return np.diag(rng.uniform(0.5, 2.0, size))
    if kind == "dense":
        Q, R = np.linalg.qr(rng.standard_normal((size, size)))
        Q = Q * np.sign(np.diag(R))
        return (Q * rng.uniform(0.5, 2.0, size)) @ Q.T
    raise InvalidValueError(f"kind: expected one of {WEIGHT_KINDS}, got {kind!r}")


def _support(B: np.ndarray, umin: np.ndarray, umax: np.ndarray, c: np.ndarray) -> float:
    """h(c) = max over the box of c'Bu."""
    b = B.T @ c
    return float(np.maximum(b * umin, b * umax).sum())


def _unit_direction(rng: np.random.Generator, k: int) -> np.ndarray:
    c = rng.standard_normal(k)
    return c / np.linalg.norm(c)


def ams_radius(B: np.ndarray, umin: np.ndarray, umax: np.ndarray, c: np.ndarray) -> float:
    """rho(c) = max {t >= 0 : t c = B u, umin <= u <= umax}: how far the attainable moment set (AMS)
    reaches in the direction c (an LP over (u, t), solved by HiGHS through scipy). The box must
    contain 0 (as the generator's does), so that t = 0 is feasible."""
    from scipy.optimize import linprog

    k, m = B.shape
    objective = np.zeros(m + 1)
    objective[-1] = -1.0
    result = linprog(objective, A_eq=np.hstack([B, -c.reshape(k, 1)]), b_eq=np.zeros(k),
                     bounds=[*zip(umin, umax), (0.0, None)], method="highs")
    if result.status != 0:
        raise InvalidValueError(f"ams_radius: the LP did not solve ({result.message})")
    return float(result.x[-1])


PLACEMENTS = ("interior", "boundary")


def _check_placement(placement: str) -> None:
    if placement not in PLACEMENTS:
        raise InvalidValueError(f"placement: expected one of {PLACEMENTS}, got {placement!r}")


def random_allocation_problem(
    rng: np.random.Generator,
    m: int,
    k: int,
    *,
    feasible: bool = True,
    wu: str = "identity",
    wv: str = "identity",
    up: str = "zero",
    gamma: float | None = None,
    placement: str = "interior",
) -> tuple[AllocationProblem, np.ndarray]:
    """One random allocation problem (6.1)/(6.2) and its v, by the rules in the module docstring
    (``placement``: where a feasible v lies, "interior" or "boundary"; ignored for an infeasible v)."""
    if not 0 < k < m:
        raise InvalidValueError(f"m, k: expected 0 < k < m, got m = {m}, k = {k}")
    _check_placement(placement)
    B = rng.standard_normal((k, m))
    umax = rng.uniform(0.5, 2.0, m)
    umin = -rng.uniform(0.5, 2.0, m)
    Wu = random_weight(rng, m, wu)
    Wv = random_weight(rng, k, wv)
    if up == "zero":
        u_pref = np.zeros(m)
    elif up == "random":
        u_pref = rng.uniform(umin, umax)
    else:
        raise InvalidValueError(f"up: expected 'zero' or 'random', got {up!r}")
    if feasible and placement == "interior":
        mid, half = 0.5 * (umax + umin), 0.5 * (umax - umin)
        v = B @ (mid + 0.9 * half * rng.uniform(-1.0, 1.0, m))
    elif feasible:
        c = _unit_direction(rng, k)
        v = c * rng.uniform(0.9, 1.0) * ams_radius(B, umin, umax, c)
    else:
        c = _unit_direction(rng, k)
        v = c * rng.uniform(1.2, 2.0) * _support(B, umin, umax, c)
    return AllocationProblem(B, umin, umax, Wu=Wu, Wv=Wv, up=u_pref, gamma=gamma), v


@dataclass(frozen=True)
class RandomCase:
    """A member of a random set: where it came from and the problem itself."""

    index: int
    m: int
    k: int
    feasible: bool
    wu: str
    wv: str
    up: str
    problem: AllocationProblem
    v: np.ndarray
    placement: str = "interior"


def random_cases(
    seed: int, m: int, k: int, count: int, *, feasible: bool = True, wu: str = "identity",
    wv: str = "identity", up: str = "zero", placement: str = "interior",
) -> Iterator[RandomCase]:
    """``count`` random problems of one cell; case i depends only on (seed, m, k, cell, i), so any
    subset can be regenerated independently (e.g. by a resumed or distributed study). ``placement``
    of a feasible v: see the module docstring (the "interior" cells keep the seeds they had before
    "boundary" existed)."""
    _check_placement(placement)  # before the first case: a bad name fails even with count = 0
    placement = placement if feasible else "interior"
    cell = (m, k, int(feasible), WEIGHT_KINDS.index(wu), WEIGHT_KINDS.index(wv), ("zero", "random").index(up))
    if placement != "interior":
        cell = (*cell, PLACEMENTS.index(placement))
    for i in range(count):
        rng = np.random.default_rng((seed, *cell, i))
        prob, v = random_allocation_problem(rng, m, k, feasible=feasible, wu=wu, wv=wv, up=up, placement=placement)
        yield RandomCase(i, m, k, feasible, wu, wv, up, prob, v, placement)


def random_inequality_qp(rng: np.random.Generator, n: int = 500, n_in: int = 500, w: str = "identity",
                         g_scale: float | None = None) -> QP:
    """A strictly convex QP of the Table 6.7 kind: box bounds, no equalities (k = 0), ``n_in``
    general inequalities A_in x <= b_in (6.65) and a non-zero linear term (c_u != 0).

    Our choice: H = 2 W with W = Wu'Wu from :func:`random_weight`; g ~ N(0, 1) * g_scale (so that
    the unconstrained minimiser lies outside the feasible set and constraints become active);
    box [-1, 1]; A_in standard normal with b_in ~ U(1, 2) * sqrt(n) (x = 0 is strictly feasible).

    ``g_scale=None`` is n**0.5: about 450 of the 1000 constraints are active at the optimum (m = 500),
    and quadprog takes 460-505 iterations, where Table 6.7 reports 9.3 / 10.1 / 15.2 for QUA (one
    active-set change per iteration: about ten active constraints). ``g_scale=TABLE_6_7_G_SCALE``
    gives active sets of that size (7-9 for Wu = I, 20-40 for diagonal and dense Wu).
    """
    Wu = random_weight(rng, n, w)
    H = 2.0 * Wu.T @ Wu
    H = 0.5 * (H + H.T)
    g = rng.standard_normal(n) * (np.sqrt(n) if g_scale is None else float(g_scale))
    A = rng.standard_normal((n_in, n))
    b = rng.uniform(1.0, 2.0, n_in) * np.sqrt(n)
    return QP(H, g, A_in=A, b_in=b, lb=-np.ones(n), ub=np.ones(n))


# --- (5.21): the ERPINV example of chapter 5 (pinv helper) ---------------------------------------------


@dataclass(frozen=True)
class ERPINVExample:
    """Plant (5.21) of section 5.3: x' = A x + Bu u, -umax <= u <= umax, three factorisations
    Bu = Bv_i B_i, the orthogonal-column transformation T12 (5.22) between 1 and 2, the initial state
    x0 and the weighting W = diag(1/umax)."""

    A: np.ndarray
    Bu: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    factorizations: tuple[tuple[np.ndarray, np.ndarray], ...]
    T12: np.ndarray
    x0: np.ndarray
    W: np.ndarray

    def problem(self, i: int) -> AllocationProblem:
        """The allocation problem of factorisation i (1, 2 or 3) with W = diag(1/umax) (Wu = W^1/2)."""
        _, B = self.factorizations[i - 1]
        return AllocationProblem(B, self.umin, self.umax, Wu=np.sqrt(np.diag(self.W)))


def thesis_example_521() -> ERPINVExample:
    """The ERPINV example (5.21)-(5.22) with the three factorisations of section 5.3 (exact fractions)."""
    F = lambda rows: np.array([[float(Fraction(x)) for x in row] for row in rows])
    A = F([[1, 0, -1], [1, 2, 0], [-1, 1, 2]])
    Bu = F([[-6, 1, 1, 10], [-4, 0, 9, -5], [-1, 8, 3, 4]])
    Bv1 = F([[1, 0, 0], ["2/3", "-4/47", 1], ["1/6", 1, 0]])
    B1 = F([[-6, 1, 1, 10], [0, "47/6", "17/6", "7/3"], [0, 0, "403/47", "-539/47"]])
    Bv2 = F([[-7, 4, 4], ["-142/141", "1516/141", "139/141"], ["17/6", "-1/3", "26/3"]])
    B2 = F([["14/27", "73/243", "5447/11421", "-15022/11421"],
            ["-8/27", "-23/486", "19673/22842", "-7625/11421"],
            ["-8/27", "200/243", "2551/11421", "9889/11421"]])
    umax = F([[1, 13, 13, 12]])[0]
    return ERPINVExample(A=A, Bu=Bu, umin=-umax, umax=umax,
                         factorizations=((Bv1, B1), (Bv2, B2), (np.eye(3), Bu.copy())),
                         T12=F([[-7, 4, 4], [4, -1, 8], [4, 8, -1]]), x0=F([[-7, -2, 14]])[0],
                         W=np.diag(1.0 / umax))



# --- section 4.5: NINV examples 1 and 2 (ninv helper) --------------------------------------------------


def ninv_example_1() -> tuple[np.ndarray, np.ndarray]:
    """Example 1 of section 4.5: Bu (2 x 3) of rank 1 and umax = [5, 8, 8] (symmetric bounds).

    By (4.9) the NINV is Pn' = [5, -8, 8] with Bv,n' = [113, -339] and Bn = [5, -7, 4] / 113.
    """
    return np.array([[5.0, -7.0, 4.0], [-15.0, 21.0, -12.0]]), np.array([5.0, 8.0, 8.0])


def ninv_example_2() -> tuple[np.ndarray, np.ndarray]:
    """Example 2 of section 4.5: Bu (2 x 6) of rank 2 and umax = [8, 8, 5, 8, 8, 7] (Fig. 4.11)."""
    Bu = np.array([[-1.0, -1.0, 3.0, -2.0, 5.0, 2.0], [3.0, 4.0, -1.0, 3.0, -1.0, 0.0]])
    return Bu, np.array([8.0, 8.0, 5.0, 8.0, 8.0, 7.0])


# --- (6.66)-(6.67): the closed-loop example of section 6.5.3 (EPA helper) ------------------------------


@dataclass(frozen=True)
class ClosedLoopExample:
    """The closed-loop example (6.66)-(6.67) of section 6.5.3.

    Plant x' = A_st x + B_u u + e_2 d(t), d(t) = 70 sin(10 t), box -umax <= u <= umax, x(0) = x0.
    ``Bv`` (3 x 3) and ``B`` (3 x 5) are the factorisation (6.32) of B_u (B_v B = B_u, all singular
    values of B equal to one); ``K`` is the state feedback v = -K x placing every closed-loop
    eigenvalue of A_st - Bv K at -12 (Bv is square and invertible, so K = Bv^-1 (A_st + 12 I));
    ``W = diag(1/umax)`` and up = 0 are the allocation weights.
    """

    A_st: np.ndarray
    B_u: np.ndarray
    umax: np.ndarray
    x0: np.ndarray
    Bv: np.ndarray
    B: np.ndarray
    K: np.ndarray
    W: np.ndarray
    disturbance_amplitude: float = 70.0
    disturbance_frequency: float = 10.0

    def disturbance(self, t: float) -> float:
        """d(t) of (6.67), acting on the second state."""
        return self.disturbance_amplitude * np.sin(self.disturbance_frequency * t)

    def allocation_problem(self) -> AllocationProblem:
        """The allocation problem of the loop: B of (6.32), box, Wu = W^(1/2) so that Wu'Wu = W."""
        return AllocationProblem(self.B, -self.umax, self.umax, Wu=np.sqrt(self.W))


def closed_loop_example_666(poles: float = -12.0) -> ClosedLoopExample:
    """Data of (6.66)-(6.67) with the factorisation (6.32) and the pole-placing feedback."""
    A_st = np.array([[0.0, 2.0, 2.0], [0.0, 2.0, 1.0], [1.0, -1.0, -2.0]])
    B_u = np.array([[-7.0, -3.0, 6.0, 4.0, 1.0], [0.0, 2.0, -4.0, 8.0, -7.0], [10.0, -5.0, 1.0, 10.0, -7.0]])
    umax = np.array([2.0, 7.0, 14.0, 5.0, 9.0])
    U, s, Vt = np.linalg.svd(B_u, full_matrices=False)
    Bv, B = U * s, Vt  # (6.32a), (6.32b)
    K = np.linalg.solve(Bv, A_st - poles * np.eye(3))
    return ClosedLoopExample(A_st=A_st, B_u=B_u, umax=umax, x0=np.array([7.0, -2.0, -4.0]), Bv=Bv, B=B, K=K,
                             W=np.diag(1.0 / umax))
