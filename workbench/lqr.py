"""Linear-quadratic regulator with a static prefilter for reference tracking (2.44)-(2.51).

    from workbench.lqr import lqr
    design = lqr(A, B, Q, R, C=C)            # continuous time: algebraic Riccati equation (2.45)
    design = lqr(Ad, Bd, Q, R, C=C, Ts=0.01) # discrete time: x+ = Ad x + Bd u, discrete Riccati equation
    design.K, design.V, design.P, design.poles
    u = design.control(x, r)                 # u = -K x + V r (2.49)

The prefilter V (2.51) makes the steady-state output equal a constant reference (2.50):
V = L' (L L')^-1 with L = -C (A - B K)^-1 B (continuous) or L = C (I - A + B K)^-1 B (discrete),
which needs p <= m outputs and rank(L) = p.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from workbench.errors import (
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    NotConvexError,
    RankError,
    WorkbenchError,
)

__all__ = ["LQRDesign", "lqr", "prefilter", "RiccatiError"]

_SYM_TOL = 1e-9


class RiccatiError(WorkbenchError, ValueError):
    """The Riccati equation has no stabilising solution (e.g. (A, B) not stabilisable)."""


@dataclass(frozen=True)
class LQRDesign:
    """State feedback K (2.44), Riccati solution P (2.45), prefilter V (2.51), closed-loop poles."""

    K: np.ndarray
    P: np.ndarray
    V: np.ndarray | None
    L: np.ndarray | None
    poles: np.ndarray
    Ts: float | None

    def control(self, x, r=None) -> np.ndarray:
        """u = -K x + V r (2.49); without a prefilter (no C given) r must be None."""
        u = -self.K @ np.asarray(x, dtype=float)
        if r is not None:
            if self.V is None:
                raise InvalidValueError("r: this design has no prefilter (give C to lqr())")
            u = u + self.V @ np.asarray(r, dtype=float)
        return u


def _matrix(name: str, value, shape: tuple[int, int] | None = None) -> np.ndarray:
    arr = np.atleast_2d(np.asarray(value, dtype=float))
    if arr.ndim != 2:
        raise DimensionError(f"{name}: expected a matrix, got {arr.ndim} dimensions")
    if shape is not None and arr.shape != shape:
        raise DimensionError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name}: entries must be finite")
    return arr


def _weight(name: str, value, n: int, definite: bool) -> np.ndarray:
    W = _matrix(name, np.diag(value) if np.ndim(value) == 1 else value, (n, n))
    if not np.allclose(W, W.T, atol=_SYM_TOL * max(1.0, np.abs(W).max())):
        raise NotConvexError(f"{name}: must be symmetric")
    eig_min = np.linalg.eigvalsh(W).min()
    scale = max(1.0, np.abs(W).max())
    if (definite and eig_min <= 1e-12 * scale) or eig_min < -1e-12 * scale:
        kind = "positive definite" if definite else "positive semidefinite"
        raise NotConvexError(f"{name}: must be {kind}, smallest eigenvalue {eig_min:.3g}")
    return W


def prefilter(A, B, C, K, Ts: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Prefilter V (2.51) and the static gain L of the closed loop; returns (V, L)."""
    A, B, C, K = (np.asarray(M, dtype=float) for M in (A, B, C, K))
    n, m = B.shape
    p = C.shape[0]
    if C.shape[1] != n:
        raise DimensionError(f"C: expected {n} columns, got shape {C.shape}")
    if p > m:
        raise RankError(f"C: the prefilter needs no more outputs ({p}) than inputs ({m}) (2.51)")
    Acl = A - B @ K
    try:
        if Ts is None:
            L = -C @ np.linalg.solve(Acl, B)
        else:
            L = C @ np.linalg.solve(np.eye(n) - Acl, B)
    except np.linalg.LinAlgError as exc:
        raise RankError("the closed loop has a pole at the origin (s = 0 / z = 1): no static prefilter") from exc
    if np.linalg.matrix_rank(L) < p:
        raise RankError(f"L = -C (A - B K)^-1 B has rank {np.linalg.matrix_rank(L)} < p = {p}: no prefilter (2.51)")
    return L.T @ np.linalg.inv(L @ L.T), L


def lqr(A, B, Q, R, *, C=None, Ts: float | None = None) -> LQRDesign:
    """Infinite-horizon LQR (2.44)-(2.46) and, with ``C``, the prefilter (2.49)-(2.51).

    Parameters
    ----------
    A, B : array_like
        Plant x' = A x + B u (continuous, ``Ts=None``) or x+ = A x + B u (discrete, sample time Ts).
    Q, R : array_like
        State weight (symmetric positive semidefinite, (2.47)) and input weight (symmetric positive
        definite); 1-D arrays are diagonals.
    C : array_like, optional
        Output matrix y = C x of the tracked outputs; gives ``V`` and ``L``.
    """
    A = _matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise DimensionError(f"A: expected a square matrix, got shape {A.shape}")
    B = _matrix("B", np.reshape(B, (n, -1)) if np.ndim(B) == 1 else B)
    if B.shape[0] != n:
        raise DimensionError(f"B: expected {n} rows, got shape {B.shape}")
    m = B.shape[1]
    Q = _weight("Q", Q, n, definite=False)
    R = _weight("R", R, m, definite=True)
    if Ts is not None and (not np.isfinite(Ts) or Ts <= 0):
        raise InvalidValueError(f"Ts: expected a positive sample time or None (continuous), got {Ts}")
    try:
        if Ts is None:
            P = scipy.linalg.solve_continuous_are(A, B, Q, R)
            K = np.linalg.solve(R, B.T @ P)                      # (2.44)
        else:
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
            K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"no stabilising Riccati solution ((A, B) stabilisable, (A, Q) detectable?): {exc}") from exc
    poles = np.linalg.eigvals(A - B @ K)
    stable = np.all(poles.real < 0) if Ts is None else np.all(np.abs(poles) < 1)
    if not stable:
        raise RiccatiError(f"the Riccati solution does not stabilise the plant (poles {poles})")
    V = L = None
    if C is not None:
        C = _matrix("C", C)
        V, L = prefilter(A, B, C, K, Ts)
    return LQRDesign(K=K, P=P, V=V, L=L, poles=poles, Ts=Ts)
