"""Condensed MPC in the rate form of section 8.5 for any :class:`workbench.model.Model`.

::

    from workbench.mpc import CondensedMPC, InputTracking, MPCController

    mpc = CondensedMPC(model, Ts=0.08, np=35, nc=35, ni=20, Q=[1300, 1500, 1000], Ru=[1, 1, 1, 1],
                       Rdelta=[0.01] * 4, umin=[0] * 4, umax=[16] * 4, outputs=["phi", "theta", "psi"],
                       output_bounds={"phi": (-0.67, 0.67), "theta": (-0.67, 0.67)},
                       tracking=InputTracking(O=[[1, 1, 1, 1]], gamma=1.0, target=[9.0]))
    qp = mpc.qp(x, u_prev, r_preview)      # workbench.qp.QP: H = 2 W_delta, g = 2 c_delta, A_in, b_in
    mpc.function                           # casadi.Function (x, u_prev, r, p) -> (W, c, A_iq, b_iq)
    ctrl = MPCController(mpc, solver="epa", policy="send")
    u = ctrl.step(x, u_prev, r_preview); ctrl.last  # StepInfo: status, iterations, build/solve time

The prediction model of each step is the linearisation of the model at the current (x_k, u_{k-1})
with its affine term z (8.64)-(8.74) (``linearization="successive"``, the thesis' choice), or one
fixed linearisation (``linearization="fixed"`` at ``x_lin``, ``u_lin``: an LTI plant; its affine
term is then z0 + (A - I)(x_k - x_lin) + B (u_{k-1} - u_lin), the same model written in deviations
from the current point). Everything that follows is (8.75)-(8.103): the optimisation variables are
the input moves u_delta,k (8.75), (8.78b); the QP is (8.104).

Choices where the thesis leaves room (documented and tested):

* ``Q`` weights the tracked outputs: a vector (diagonal, the same every step), an (ny, ny) matrix
  (the same every step) or the whole (np ny, np ny) matrix of (8.101); likewise ``Ru`` (m / (m, m) /
  (np m, np m)) and ``Rdelta`` (m / (m, m) / (nc m, nc m)). Q and Ru must be positive
  semidefinite, Rdelta positive definite (so W_delta is positive definite).
* Outputs y = h(x) may be nonlinear: they are linearised at x_k like the dynamics (8.65);
  r_preview holds absolute references r_{k+1..k+np} (8.85a), shifted by y_k inside (8.67).
* Output constraints hold for the first ``ni`` predicted steps (the output-constraint horizon of
  8.5.3). A_iq = [-L~2; L~2; -H~; H~] (8.95a) has 2 nc m input rows and 2 ni n_b output rows
  (n_b bounded outputs) with ``output_rows="both"`` (the default). The thesis' counts under
  Tables 8.7-8.9 (320 / 430 / 200) equal 2 nc m + ni n_b: one output row per step and bounded
  output. ``output_rows="facing"`` builds exactly that: for each step and output the row of the
  bound that the free response (u held at u_{k-1}, the G~z of (8.91)) lies on the side of, measured
  from the middle of [ymin, ymax]; the opposite bound is dropped. This is a relaxation (a plan
  that swings across the middle and past the far bound within ni steps is not prevented), chosen
  to reproduce the thesis' QP sizes; :attr:`CondensedMPC.n_inequalities_thesis` gives that count
  for either choice, :attr:`n_inequalities` the rows of A_iq.
* Scaling (8.5.4.1: unstable linearisations make A^j huge): with ``scale_output_rows=True`` (the
  default) every output-constraint row of A_iq and its right-hand side are divided by the row's
  2-norm, which changes no feasible set; the prediction sums S_j = I + A + ... + A^(j-1) are built
  by the recursion S_{j+1} = A S_j + I, never from explicit powers. Data that are still not
  finite raise :class:`NonFiniteError` in :meth:`CondensedMPC.qp`, and are an infeasible step of
  :class:`MPCController` handled by its policy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from workbench.errors import (
    ArgumentTypeError,
    BoundsError,
    DimensionError,
    InvalidValueError,
    NonFiniteError,
    NotConvexError,
    UnknownNameError,
)
from workbench.model import FastFunction, Model, check_positive, check_vector
from workbench.qp import QP, QPSolver

__all__ = ["CondensedMPC", "InputTracking", "MPCController", "StepInfo", "POLICIES", "LINEARIZATIONS",
           "mpc_from_description"]

POLICIES = ("send", "hold", "shift")
LINEARIZATIONS = ("successive", "fixed")
_MATRIX_OUTPUTS = (True, False, True, False)


@dataclass(frozen=True)
class InputTracking:
    """Quadratic tracking of a linear map of the inputs (8.96)-(8.99).

    J_T = gamma * sum over the control horizon of ||target - O u_{k+i}||^2; the hover's thrust term is
    O = [k_f k_f k_f k_f], target = F_des.
    """

    O: Any
    gamma: float
    target: Any


def _weight(name: str, value, block: int, steps: int, *, definite: bool) -> np.ndarray:
    """The (steps*block)^2 weight matrix from a diagonal vector, a per-step matrix or the whole matrix."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(block, float(arr))
    if arr.ndim == 1 and arr.shape == (block,):
        full = np.kron(np.eye(steps), np.diag(arr))
    elif arr.shape == (block, block):
        full = np.kron(np.eye(steps), arr)
    elif arr.shape == (steps * block, steps * block):
        full = arr.copy()
    else:
        raise DimensionError(f"{name}: expected a vector of {block}, a ({block}, {block}) matrix or a "
                             f"({steps * block}, {steps * block}) matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(full)):
        raise NonFiniteError(f"{name}: entries must be finite")
    if not np.allclose(full, full.T, atol=1e-12 * max(1.0, np.abs(full).max())):
        raise NotConvexError(f"{name}: expected a symmetric matrix")
    smallest = np.linalg.eigvalsh(full)[0] if full.size else 0.0
    scale = max(1.0, np.abs(full).max(initial=0.0))
    if (definite and smallest <= 1e-12 * scale) or smallest < -1e-12 * scale:
        kind = "positive definite" if definite else "positive semidefinite"
        raise NotConvexError(f"{name}: expected a {kind} matrix, smallest eigenvalue {smallest:.3g}")
    return full


def _square_root(W: np.ndarray) -> ca.DM:
    """R with R'R = W (W PSD): the diagonal square root if W is diagonal, else from eigenvectors."""
    if np.count_nonzero(W - np.diag(np.diag(W))) == 0:
        d = np.sqrt(np.diag(W))
        keep = np.nonzero(d)[0]
        R = np.zeros((keep.size, W.shape[0]))
        R[np.arange(keep.size), keep] = d[keep]
        return ca.sparsify(ca.DM(R))
    w, V = np.linalg.eigh(W)
    keep = w > 1e-14 * max(1.0, w.max())
    return ca.DM(np.sqrt(w[keep])[:, None] * V[:, keep].T)


def _bounds(name_lo: str, lo, name_hi: str, hi, size: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (size,)).copy() if np.ndim(lo) == 0 else np.asarray(lo, float)
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (size,)).copy() if np.ndim(hi) == 0 else np.asarray(hi, float)
    for name, arr in ((name_lo, lo), (name_hi, hi)):
        if arr.shape != (size,):
            raise DimensionError(f"{name}: expected {size} entries, got shape {arr.shape}")
        if np.any(np.isnan(arr)):
            raise NonFiniteError(f"{name}: entries must not be NaN")
    if np.any(lo > hi):
        raise BoundsError(f"{name_lo} > {name_hi} at index {int(np.argmax(lo > hi))}")
    return lo, hi


def _horizon(name: str, value, upper: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InvalidValueError(f"{name}: expected a positive integer, got {value!r}")
    if upper is not None and value > upper:
        raise InvalidValueError(f"{name}: expected at most np = {upper}, got {value}")
    return int(value)


def _toeplitz_columns(blocks: list, steps: int, nc: int, rows: int, cols: int) -> ca.MX:
    """The block lower-triangular Toeplitz matrix of (8.82): block (j, l) = blocks[j - l] for j >= l
    (0-based; steps block rows, nc block columns), structural zeros above."""
    stack = ca.vertcat(*blocks[:steps])
    columns = []
    for col in range(nc):
        if col >= steps:
            columns.append(ca.MX(rows * steps, cols))  # moves after the last constrained step
            continue
        below = stack[: rows * (steps - col), :]
        columns.append(ca.vertcat(ca.MX(rows * col, cols), below) if col else below)
    return ca.horzcat(*columns)


def _toeplitz_gram(T: list, Q_step: ca.DM, n_p: int, nc: int, m: int) -> ca.MX:
    """H' Q H of the Toeplitz H (8.82) for Q = diag(Q_step, ..., Q_step), from partial sums.

    Block (l, l + a) of H'QH is D_a(np - l - a) (0-based l) with D_a(n) = sum_{i=1..n} T_{i+a}' Q_step T_i
    (T_j = 0 beyond np), and block (l + a, l) its transpose. All D_a(n) come from one running sum
    over i of the stacked products [T_i' ; ... ; T_{i+nc-1}'] Q_step T_i: about np nc m^2 ny
    multiplications instead of the (np ny) (nc m)^2 / 2 of the product itself. The diagonal blocks
    read their upper triangle only, so the result is exactly symmetric.
    """
    ny = Q_step.size1()
    padded = ca.horzcat(*T, ca.MX(ny, nc * m))
    partial, running = [], None
    for i in range(n_p):
        window = padded[:, i * m:(i + nc) * m]                       # [T_{i+1} ... T_{i+nc}]
        term = ca.mtimes(window.T, ca.mtimes(Q_step, T[i]))          # rows a m .. : T_{i+1+a}' Q T_{i+1}
        running = term if running is None else running + term
        partial.append(running)
    sums = ca.densify(ca.horzcat(*partial))                          # (nc m, np m): column block n-1 = D(n)
    rows = nc * m
    index = np.empty((rows, rows), dtype=np.int64)
    for R in range(rows):
        l, r = divmod(R, m)
        for S in range(rows):
            l2, s = divmod(S, m)
            if l <= l2:
                a, n, i, j = l2 - l, n_p - l2, min(r, s) if l == l2 else r, max(r, s) if l == l2 else s
            else:
                a, n, i, j = l - l2, n_p - l, s, r
            index[R, S] = ((n - 1) * m + j) * rows + a * m + i       # column-major position in sums
    return ca.reshape(sums[index.ravel(order="F").tolist()], rows, rows)


class CondensedMPC:
    """The condensed MPC QP (8.104) of a Model, built once as one CasADi Function.

    Parameters
    ----------
    model : Model
        The prediction model dx/dt = f(x, u, p), y = h(x, p).
    Ts : float
        Sample time (s).
    np, nc, ni : int
        Prediction, control and output-constraint horizons (nc, ni <= np; nc defaults to np,
        ni to np).
    Q, Ru, Rdelta : array_like
        Weights of (8.101) (see the module docstring for the accepted shapes).
    umin, umax : array_like or float
        Input bounds (8.88)-(8.89); +-inf allowed.
    outputs : sequence of str, optional
        Names of the model outputs to track (default: all), in the column order of r_preview.
    output_bounds : mapping name -> (low, high), optional
        Bounds of model outputs over the first ni steps (8.90)-(8.93).
    tracking : InputTracking, optional
        The extra quadratic term of a linear map of the inputs (8.96)-(8.99).
    linearization : {"successive", "fixed"}
        See the module docstring; "fixed" linearises once at ``x_lin``, ``u_lin`` (default zero).
    discretization : {"exact", "taylor"}
        The matrix exponential (default), or the truncated series (8.69), (8.74) with ``order`` =
        n_d terms (the thesis: n_d = 4). The series is unstable where |lambda Ts| > 2.8 for a real
        eigenvalue lambda of the Jacobian (the hover's yaw friction at rest: lambda = -104 1/s, so
        Ts = 80 ms gives |lambda Ts| = 8.3 and A^j explodes), hence the default.
    p : parameters of the model used by ``linearization="fixed"`` (None = defaults).
    scale_output_rows : bool
        Divide each output-constraint row by its 2-norm (see the module docstring).
    output_rows : {"both", "facing"}
        Both bounds of every output constraint (exact), or one row per step and output, the bound
        the free response faces (the thesis' QP sizes; see the module docstring).
    """

    def __init__(self, model: Model, *, Ts: float, np: int, nc: int | None = None, ni: int | None = None,
                 Q, Ru, Rdelta, umin, umax, outputs: Sequence[str] | None = None,
                 output_bounds: Mapping[str, tuple[float, float]] | None = None,
                 tracking: InputTracking | None = None, linearization: str = "successive",
                 x_lin=None, u_lin=None, p=None, discretization: str = "exact", order: int = 4,
                 scale_output_rows: bool = True, output_rows: str = "both"):
        if not isinstance(model, Model):
            raise ArgumentTypeError(f"model: expected a workbench.model.Model, got {type(model).__name__}")
        if linearization not in LINEARIZATIONS:
            raise InvalidValueError(f"linearization: expected one of {LINEARIZATIONS}, got {linearization!r}")
        if discretization not in ("taylor", "exact"):
            raise InvalidValueError(f"discretization: expected 'taylor' or 'exact', got {discretization!r}")
        self.model = model
        self.Ts = check_positive("Ts", Ts)
        self.np = _horizon("np", np)
        self.nc = _horizon("nc", self.np if nc is None else nc, self.np)
        self.ni = _horizon("ni", self.np if ni is None else ni, self.np)
        self.nu = m = model.nu
        self.linearization, self.discretization, self.order = linearization, discretization, int(order)
        self.scale_output_rows = bool(scale_output_rows)
        if output_rows not in ("both", "facing"):
            raise UnknownNameError(f"output_rows: expected 'both' or 'facing', got {output_rows!r}")
        self.output_rows = output_rows
        names = model.output_names
        self.outputs = list(names if outputs is None else outputs)
        self._tracked = [self._output_index("outputs", n) for n in self.outputs]
        self.ny = len(self._tracked)
        bounds = dict(output_bounds or {})
        self.bounded_outputs = list(bounds)
        self._bounded = [self._output_index("output_bounds", n) for n in self.bounded_outputs]
        lo = [float(bounds[n][0]) for n in self.bounded_outputs]
        hi = [float(bounds[n][1]) for n in self.bounded_outputs]
        self.ymin, self.ymax = _bounds("output_bounds (low)", lo, "output_bounds (high)", hi, len(lo))
        self.umin, self.umax = _bounds("umin", umin, "umax", umax, m)
        self.Q = _weight("Q", Q, self.ny, self.np, definite=False)
        self.Ru = _weight("Ru", Ru, m, self.np, definite=False)
        self.Rdelta = _weight("Rdelta", Rdelta, m, self.nc, definite=True)
        self.tracking = self._check_tracking(tracking)
        self._fixed = self._fixed_model(x_lin, u_lin, p) if linearization == "fixed" else None
        self.function = self._build()
        self._fast: dict[bool, FastFunction] = {}

    # ------------------------------------------------------------------------------------------
    # sizes
    # ------------------------------------------------------------------------------------------
    @property
    def n_variables(self) -> int:
        """nc m: the input moves u_delta,k (8.78b)."""
        return self.nc * self.nu

    @property
    def n_input_rows(self) -> int:
        return 2 * self.nc * self.nu

    @property
    def n_output_rows(self) -> int:
        return (2 if self.output_rows == "both" else 1) * self.ni * len(self._bounded)

    @property
    def n_inequalities(self) -> int:
        """Rows of A_iq (8.95a): 2 nc m + 2 ni n_b."""
        return self.n_input_rows + self.n_output_rows

    @property
    def n_inequalities_thesis(self) -> int:
        """The count stated under Tables 8.7-8.9: 2 nc m + ni n_b (two-sided output rows counted once)."""
        return self.n_input_rows + self.ni * len(self._bounded)

    # ------------------------------------------------------------------------------------------
    # validation helpers
    # ------------------------------------------------------------------------------------------
    def _output_index(self, argument: str, name: str) -> int:
        names = self.model.output_names
        if name not in names:
            raise UnknownNameError(f"{argument}: {name!r} is not an output of model {self.model.name!r}; "
                                   f"outputs: {names}")
        return names.index(name)

    def _check_tracking(self, tracking):
        if tracking is None:
            return None
        if not isinstance(tracking, InputTracking):
            raise ArgumentTypeError(f"tracking: expected an InputTracking, got {type(tracking).__name__}")
        O = np.atleast_2d(np.asarray(tracking.O, dtype=float))
        if O.shape[1] != self.nu:
            raise DimensionError(f"tracking.O: expected {self.nu} columns (one per input), got shape {O.shape}")
        target = check_vector("tracking.target", np.atleast_1d(np.asarray(tracking.target, float)), O.shape[0])
        gamma = float(tracking.gamma)
        if not math.isfinite(gamma) or gamma < 0:
            raise InvalidValueError(f"tracking.gamma: expected a finite number >= 0, got {tracking.gamma!r}")
        if not np.all(np.isfinite(O)):
            raise NonFiniteError("tracking.O: entries must be finite")
        return InputTracking(O, gamma, target)

    def _fixed_model(self, x_lin, u_lin, p):
        model = self.model
        x_lin = np.zeros(model.nx) if x_lin is None else check_vector("x_lin", x_lin, model.nx)
        u_lin = np.zeros(model.nu) if u_lin is None else check_vector("u_lin", u_lin, model.nu)
        A, B, z = model.discretize(self.Ts, x_lin, u_lin, p, method=self.discretization, order=self.order)
        C = model.output_matrix(x_lin, p)
        return {"A": A, "B": B, "z": z, "x": x_lin, "u": u_lin, "C": C}

    # ------------------------------------------------------------------------------------------
    # the Function (8.64)-(8.103)
    # ------------------------------------------------------------------------------------------
    def _prediction_model(self, x, u_prev, p):
        """A, B, z of x^_{j+1} = A x^_j + B u^_j + z in deviations from (x_k, u_{k-1}) (8.71), and C, y_k."""
        model = self.model
        y = model.function("h")(x, p)
        if self._fixed is None:
            options = {"method": self.discretization}
            if self.discretization == "taylor":
                options["order"] = self.order
            A, B, z = model.function("discretize", **options)(x, u_prev, p, self.Ts)
            C = model.function("output_matrix")(x, p)
            return A, B, z, C, y
        fx = self._fixed
        A, B = ca.DM(fx["A"]), ca.DM(fx["B"])
        z = ca.DM(fx["z"]) + ca.mtimes(A - ca.DM.eye(model.nx), x - fx["x"]) + ca.mtimes(B, u_prev - fx["u"])
        return A, B, z, ca.DM(fx["C"]), y

    def _constant_terms(self):
        """The parts of W_delta and c_delta that do not depend on the state (8.87), (8.88), (8.99), (8.103)."""
        m, n_p, nc = self.nu, self.np, self.nc
        I = np.eye(m)
        steps = np.minimum(np.arange(1, n_p + 1)[:, None], nc) >= np.arange(1, nc + 1)[None, :]
        L1, L2 = np.kron(np.ones((n_p, 1)), I), np.kron(steps.astype(float), I)          # (8.87)
        Lt1, Lt2 = L1[: nc * m], L2[: nc * m]                                             # (8.88)
        W0 = L2.T @ self.Ru @ L2 + self.Rdelta
        Cu = L2.T @ self.Ru @ L1                                                           # c term in u_{k-1}
        c0 = np.zeros(nc * m)
        if self.tracking is not None:                                                      # (8.96)-(8.99)
            O = np.kron(np.eye(nc), self.tracking.O)
            target = np.tile(self.tracking.target, nc)
            gamma = self.tracking.gamma
            W0 = W0 + gamma * Lt2.T @ O.T @ O @ Lt2
            Cu = Cu + gamma * Lt2.T @ O.T @ O @ Lt1
            c0 = c0 - gamma * Lt2.T @ O.T @ target
        return Lt1, Lt2, 0.5 * (W0 + W0.T), Cu, c0

    def _build(self) -> ca.Function:
        model, m, n_p, nc, ni = self.model, self.nu, self.np, self.nc, self.ni
        x, u_prev = ca.MX.sym("x", model.nx), ca.MX.sym("u_prev", m)
        r, p = ca.MX.sym("r", n_p, self.ny), ca.MX.sym("p", model.np)
        A, B, z, C, y = self._prediction_model(x, u_prev, p)
        # M_j = S_j [B z] with S_j = I + A + ... + A^(j-1): M_1 = [B z], M_{j+1} = A M_j + [B z] (8.76)
        Bz = ca.horzcat(B, z)
        M, blocks = Bz, []
        for _ in range(n_p):
            blocks.append(ca.mtimes(C, M))                       # C S_j [B z], all outputs
            M = ca.mtimes(A, M) + Bz
        tracked, bounded = self._tracked, self._bounded
        T = [b[tracked, :m] for b in blocks]                    # C S_j B, the blocks of H (8.82)
        g = ca.vertcat(*[b[tracked, m] for b in blocks])        # G z (8.81), (8.83)
        H = _toeplitz_columns(T, n_p, nc, self.ny, m)
        Lt1, Lt2, W0, Cu, c0 = self._constant_terms()
        r_hat = ca.reshape(r.T, n_p * self.ny, 1) - ca.repmat(y[tracked], n_p, 1)     # (8.67), (8.85a)
        e = g - r_hat                                                                  # (8.100)
        Q_step = self._uniform_output_weight()
        if Q_step is None:
            R = _square_root(self.Q)
            RH = ca.mtimes(R, H)
            W_H, Qe = ca.mtimes(RH.T, RH), ca.mtimes(R.T, ca.mtimes(R, e))
        else:
            W_H, Qe = _toeplitz_gram(T, ca.DM(Q_step), n_p, nc, m), ca.mtimes(ca.DM(self.Q), e)
        W = W_H + ca.DM(W0)                                                            # (8.103a)
        c = ca.mtimes(H.T, Qe) + ca.mtimes(ca.DM(Cu), u_prev) + ca.DM(c0)              # (8.103b)
        Lu = ca.mtimes(ca.sparsify(ca.DM(Lt1)), u_prev)
        umin, umax = np.tile(self.umin, nc), np.tile(self.umax, nc)
        rows_A = [ca.sparsify(ca.DM(-Lt2)), ca.sparsify(ca.DM(Lt2))]                   # (8.95); sparse: cheaper copies
        rows_b = [Lu - umin, umax - Lu]
        if bounded:
            Ht = _toeplitz_columns([b[bounded, :m] for b in blocks], ni, nc, len(bounded), m)   # (8.91)
            gt = ca.vertcat(*[b[bounded, m] for b in blocks[:ni]])
            shift = ca.repmat(y[bounded], ni, 1)
            ymin = ca.repmat(ca.DM(self.ymin), ni, 1) - shift                         # (8.92)
            ymax = ca.repmat(ca.DM(self.ymax), ni, 1) - shift
            lower, upper = gt - ymin, ymax - gt
            if self.scale_output_rows:
                norms = ca.sqrt(ca.sum2(Ht * Ht))
                scale = ca.if_else(norms > 0, 1 / norms, 1)
                Ht = Ht * ca.repmat(scale, 1, nc * m)
                lower, upper = lower * scale, upper * scale
            if self.output_rows == "both":
                rows_A += [-Ht, Ht]
                rows_b += [lower, upper]
            else:  # the bound the free response faces, one row per step and output (the thesis' count)
                middle = ca.repmat(ca.DM((self.ymin + self.ymax) / 2), ni, 1) - shift
                sign = ca.if_else(gt >= middle, 1, -1)
                rows_A.append(Ht * ca.repmat(sign, 1, nc * m))
                rows_b.append(ca.if_else(sign > 0, upper, lower))
        A_iq, b_iq = ca.densify(ca.vertcat(*rows_A)), ca.vertcat(*rows_b)
        return ca.Function(f"{model.name}_mpc", [x, u_prev, r, p], [ca.densify(W), ca.densify(c), A_iq,
                                                                   ca.densify(b_iq)],
                           ["x", "u_prev", "r", "p"], ["W", "c", "A_iq", "b_iq"])

    def _uniform_output_weight(self) -> np.ndarray | None:
        """The per-step block of Q if Q is block diagonal with one block repeated, else None."""
        ny = self.ny
        block = self.Q[:ny, :ny]
        return block if np.array_equal(self.Q, np.kron(np.eye(self.np), block)) else None

    # ------------------------------------------------------------------------------------------
    # numeric evaluation
    # ------------------------------------------------------------------------------------------
    def fast(self, compiled: bool = False) -> FastFunction:
        """Low-overhead evaluator of :attr:`function`; ``compiled=True``: generated, gcc-compiled C."""
        key = bool(compiled)
        if key not in self._fast:
            fun = self.function
            if compiled:
                from workbench.codegen import compile_function  # codegen builds on the model module

                fun = compile_function(fun)
            self._fast[key] = FastFunction(fun, _MATRIX_OUTPUTS)
        return self._fast[key]

    def reference_preview(self, r_preview) -> np.ndarray:
        """r_preview as an (np, ny) array; a single row (ny,) is held over the horizon (8.5.4.4)."""
        arr = np.asarray(r_preview, dtype=float)
        if arr.shape == (self.ny,):
            arr = np.tile(arr, (self.np, 1))
        if arr.shape != (self.np, self.ny):
            raise DimensionError(f"r_preview: expected shape ({self.np}, {self.ny}) (np, ny) or ({self.ny},), "
                                 f"got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError("r_preview: entries must be finite")
        return arr

    def _arguments(self, x, u_prev, r_preview, p):
        x = check_vector("x", x, self.model.nx)
        u_prev = check_vector("u_prev", u_prev, self.nu)
        pv = self.model.parameter_vector(p)
        return x, u_prev, self.reference_preview(r_preview).ravel(order="F"), pv   # column-major, as CasADi

    def data(self, x, u_prev, r_preview, p=None, *, compiled: bool = False):
        """(W_delta, c_delta, A_iq, b_iq) of (8.94), (8.103) at the current state as NumPy arrays."""
        return self.fast(compiled)(*self._arguments(x, u_prev, r_preview, p))

    def qp(self, x, u_prev, r_preview, p=None, *, compiled: bool = False) -> QP:
        """The QP (8.104) as a :class:`workbench.qp.QP`: H = 2 W_delta, g = 2 c_delta, A_in = A_iq, b_in = b_iq.

        Raises :class:`NonFiniteError` if the data are not finite (an unstable linearisation
        over a long horizon, 8.5.4.1).
        """
        W, c, A, b = self.data(x, u_prev, r_preview, p, compiled=compiled)
        _require_finite(W, c, A, b)
        return QP(2 * W, 2 * c, A_in=A, b_in=b)

    def inputs(self, u_prev, du) -> np.ndarray:
        """The planned absolute inputs u_k .. u_{k+nc-1} (nc, m) of the moves du (8.86)."""
        return np.asarray(u_prev, float) + np.cumsum(np.asarray(du, float).reshape(self.nc, self.nu), axis=0)

    def __repr__(self) -> str:
        return (f"CondensedMPC({self.model.name!r}, Ts={self.Ts}, np={self.np}, nc={self.nc}, ni={self.ni}, "
                f"{self.n_variables} variables, {self.n_inequalities} inequalities)")


def _require_finite(W, c, A, b) -> None:
    for name, arr in (("W_delta", W), ("c_delta", c), ("A_iq", A)):
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError(f"MPC QP data {name} is not finite (an unstable linearisation over a long "
                                 "horizon?); shorten np or check the state")
    if np.any(np.isnan(b)) or np.any(b == -np.inf):
        raise NonFiniteError("MPC QP data b_iq has NaN or -inf entries")


def _finite(W, c, A, b) -> bool:
    return bool(np.isfinite(W).all() and np.isfinite(c).all() and np.isfinite(A).all()
                and not np.isnan(b).any() and not (b == -np.inf).any())


@dataclass
class StepInfo:
    """What one controller step did."""

    status: str
    iterations: int
    build_time: float
    update_time: float
    solve_time: float
    infeasible: bool
    applied: str          # "plan" (the step's solution), or the policy used: "send", "hold", "shift"


class MPCController:
    """Receding-horizon controller on a :class:`CondensedMPC` with one persistent QP session.

    Parameters
    ----------
    mpc : CondensedMPC
    solver : str
        A ``workbench.qp`` backend; its session keeps the workspace and warm/hot-starts.
    policy : {"send", "hold", "shift"}
        What a step whose QP is not solved applies: "send" the computed first input clipped to the
        input bounds (the thesis' choice, 8.5.4), "hold" the previous input, "shift" the next input
        of the last solved plan. Non-finite QP data (no computed input) fall back to "hold" for
        "send". Every such step is counted in :attr:`infeasible_steps`; so is a step whose W_delta the
        session or the backend finds not positive definite in floating point (status "numerical_error").
    compiled : bool
        Evaluate the QP data through generated, compiled C.
    p : model parameters (None = defaults).
    solver_options : passed to the session.
    """

    def __init__(self, mpc: CondensedMPC, solver: str = "epa", *, policy: str = "send", compiled: bool = False,
                 p=None, **solver_options):
        if not isinstance(mpc, CondensedMPC):
            raise ArgumentTypeError(f"mpc: expected a CondensedMPC, got {type(mpc).__name__}")
        if policy not in POLICIES:
            raise InvalidValueError(f"policy: expected one of {POLICIES}, got {policy!r}")
        self.mpc, self.solver, self.policy = mpc, solver, policy
        self.solver_options = solver_options
        self._fast = mpc.fast(compiled)
        self._p = mpc.model.parameter_vector(p)
        self.session: QPSolver | None = None
        self.infeasible_steps = 0
        self.steps = 0
        self.last: StepInfo | None = None
        self._plan: np.ndarray | None = None
        self._plan_index = 0

    def reset(self) -> None:
        """Forget the session and the last plan (a new run)."""
        self.session, self._plan, self.infeasible_steps, self.steps, self.last = None, None, 0, 0, None

    def step(self, x, u_prev, r_preview) -> np.ndarray:
        """The input u_k for state x_k, previous input u_{k-1} and the reference preview (np, ny) or (ny,)."""
        mpc = self.mpc
        args = mpc._arguments(x, u_prev, r_preview, self._p)
        start = time.perf_counter()
        W, c, A, b = self._fast(*args)
        build = time.perf_counter() - start
        self.steps += 1
        if not _finite(W, c, A, b):
            return self._fallback(args[1], None, StepInfo("numerical_error", 0, build, 0.0, 0.0, True, ""))
        start = time.perf_counter()
        try:
            if self.session is None:
                self.session = QPSolver(self.solver, QP(2 * W, 2 * c, A_in=A, b_in=b), **self.solver_options)
            else:
                self.session.update(H=2 * W, g=2 * c, A_in=A, b_in=b)
            update = time.perf_counter() - start
            sol = self.session.solve()
        except NotConvexError:  # W_delta numerically indefinite (8.5.4.1: A^j of an unstable linearisation)
            info = StepInfo("numerical_error", 0, build, time.perf_counter() - start, 0.0, True, "")
            return self._fallback(args[1], None, info)
        info = StepInfo(str(sol.status), int(sol.iterations), build, update, float(sol.solve_time), False, "plan")
        if sol.status == "solved":
            self._plan, self._plan_index = mpc.inputs(args[1], sol.x), 0
            self.last = info
            return self._plan[0].copy()
        info.infeasible = True
        return self._fallback(args[1], sol.x, info)

    def _fallback(self, u_prev: np.ndarray, x_qp, info: StepInfo) -> np.ndarray:
        self.infeasible_steps += 1
        mpc = self.mpc
        policy = self.policy
        if policy == "send" and (x_qp is None or not np.all(np.isfinite(x_qp))):
            policy = "hold"
        if policy == "shift" and self._plan is None:
            policy = "hold"
        info.applied = policy
        self.last = info
        if policy == "send":
            return np.clip(u_prev + np.asarray(x_qp)[: mpc.nu], mpc.umin, mpc.umax)
        if policy == "hold":
            return u_prev.copy()
        self._plan_index = min(self._plan_index + 1, mpc.nc - 1)
        return self._plan[self._plan_index].copy()


def mpc_from_description(values: Mapping[str, Any], model: Model) -> CondensedMPC:
    """A CondensedMPC from a plain description (a parsed TOML table), as ``workbench codegen mpc`` reads it.

    Keys: Ts, np, nc, ni, Q, Ru, Rdelta, umin, umax, outputs, output_bounds ({name: [low, high]}),
    tracking ({O, gamma, target}), linearization, discretization, order, output_rows ("both" or
    "facing"); ``model`` names the model
    and is read by the caller.
    """
    allowed = {"model", "Ts", "np", "nc", "ni", "Q", "Ru", "Rdelta", "umin", "umax", "outputs", "output_bounds",
               "tracking", "linearization", "discretization", "order", "x_lin", "u_lin", "output_rows"}
    unknown = sorted(set(values) - allowed)
    if unknown:
        raise UnknownNameError(f"MPC description: unknown key(s) {unknown}; allowed {sorted(allowed)}")
    kwargs = {k: v for k, v in values.items() if k not in ("model", "tracking", "output_bounds")}
    if "output_bounds" in values:
        kwargs["output_bounds"] = {k: tuple(v) for k, v in values["output_bounds"].items()}
    if "tracking" in values:
        kwargs["tracking"] = InputTracking(**values["tracking"])
    return CondensedMPC(model, **kwargs)
