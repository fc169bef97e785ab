"""Electromagnetic clutch actuator (thesis appendix C, (C.1)-(C.19)) with synthetic characteristic maps.

Model (C.13): state ``x = [s1, ds1/dt, i]`` (armature position, speed, coil current (C.12)), input the
coil voltage ``u`` with ``|u| <= u_max = 10 V``:

* current dynamics (C.1)-(C.3), (C.13c), (C.17): ``u = R i + dPsi/dt`` with ``Psi = L(s1, i) i``, so
  ``di/dt = (u - R i - dL/ds1 ds1/dt i) / L~`` with ``L~ = L + dL/di i``;
* mechanics reduced per (C.6)-(C.11) to one equation (C.13b) with the piecewise mass (C.14), spring
  force (C.15) and damping (C.16), switching at ``s2_max``, the position where the main spring's
  preload is exceeded;
* axial force on the friction discs (C.18)-(C.19);
* mechanical stops ``0 <= s1 <= s1_max`` as integrator bounds (:meth:`ClutchActuator.apply_stops`,
  the simulation's post-step hook): the position is clipped and the speed into the stop zeroed.

The thesis' FEM / test-bed maps are not published, so the magnetic circuit here is synthetic, chosen
to be physically consistent and within the figures the thesis gives (air gap 2.66 mm at s1 = 0, kiss
point near 1.75 mm, elasticity region below a quarter millimetre, main spring preloaded by several kN,
R = 0.51 Ohm at 25 C, |u| <= 10 V):

* effective gap ``g(s1) = air_gap - s1 + iron_gap`` (the iron path as an equivalent gap);
* unsaturated inductance ``L0(s1) = N^2 mu0 A / g(s1)``; saturating flux linkage
  ``Psi(s1, i) = Psi_sat tanh(L0 i / Psi_sat) + L_leak i`` with ``Psi_sat = N B_sat A`` and a small
  leakage inductance (so ``L~ >= L_leak > 0``: the current dynamics stay well defined);
* magnetic force from the co-energy ``W' = int_0^i Psi di``: ``Fm = dW'/ds1 = (B_sat^2 A / mu0)
  phi(z)`` with ``z = L0 i / Psi_sat`` and ``phi(z) = z tanh z - ln cosh z``; it grows as the gap
  closes, is even in i, ``~ i^2`` for small currents and saturates at ``ln 2 B_sat^2 A / mu0``;
* ``L = Psi / i`` decreases with |i| at fixed position (C.50), ``dL/di < 0`` for i > 0 (C.51).

As in the thesis (C.3), L and Fm enter the model as look-up tables: the closed forms above are
sampled on a uniform grid (0.1 mm x 1.5 A) and interpolated by cubic B-splines, so the model stays
differentiable (the partial derivatives of L are the exact derivatives of its table) and
code-generatable. By default they are ``casadi.interpolant(..., "bspline")`` Functions; with
``lut="spline"`` the same B-splines are written out in SX (:class:`SplineTable`).

Springs: return spring ``Fsp2 = F2_pl + k2 s1`` (preload), stiff linear elasticity
``Fel = k_el (s1 - s_kp)`` beyond the kiss point, main spring ``Fsp1 = F1_pl + k1 (s1 - s2_max)``
(preload of several kN); ``s2_max`` solves ``Fsp2(s2_max) + Fel(s2_max) = F1_pl`` (C.11 at rest), so
the spring force (C.15) is continuous.

Choice: (C.19) prints ``Fsp2(x1)``; the pressure plate rests at ``s2_max`` in case 3, and (C.11) gives
``Fax = Fel(s2_max) = Fsp1(x1 - s2_max) + d1 x2 - Fsp2(s2_max)``, which we use (continuous at s2_max;
the two differ by ``k2 (x1 - s2_max)``, below 3 N here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property

import casadi as ca
import numpy as np
import scipy.optimize

from workbench.errors import ArgumentTypeError, DimensionError, InvalidValueError, NonFiniteError
from workbench.model import Model, ModelBuilder, check_vector, parameter_set
from workbench.simulate import SimulationResult, saturate_commands, simulate

__all__ = ["ClutchParams", "ClutchActuator", "SplineTable", "clutch_model", "MU0", "LUT_KINDS", "WEAR_KISS_POINTS"]

MU0 = 4e-7 * math.pi  # vacuum permeability, V s / (A m)
LUT_KINDS = ("spline", "interpolant")

#: Kiss point s_kp (m) per degree of friction-disc wear (Fig C.1, C.3): thick discs (low wear) touch
#: earlier, worn discs (high wear) let the armature travel closer to the magnet. Our choice: 0.2 mm
#: either side of the default 1.75 mm (the thesis gives the cases only as plots).
WEAR_KISS_POINTS = {"low": 1.55e-3, "moderate": 1.75e-3, "high": 1.95e-3}


@dataclass(frozen=True)
class ClutchParams:
    """Parameters of the synthetic clutch actuator (SI units; see the module docstring).

    Electrical: ``R25`` (Ohm at 25 C), ``alpha_R`` (1/K, copper), ``T_coil`` (C), ``u_max`` (V).
    Geometry: ``air_gap`` at s1 = 0, kiss point ``s_kp``, mechanical stop 2 ``s1_max`` (m).
    Magnetic circuit (the tables' source): ``n_turns``, pole ``area`` (m^2), ``iron_gap`` (m),
    ``B_sat`` (T), ``L_leak`` (H); table grids ``grid_positions`` x ``grid_currents`` over
    ``[-0.1 mm, s1_max + 0.1 mm] x [-i_table, i_table]``.
    Mechanics: masses ``m1`` (armature), ``m2`` (pressure plate) in kg; dampings ``d1``, ``d2``
    (N s/m); return spring ``F2_pl`` (N), ``k2`` (N/m); elasticity ``k_el`` (N/m); main spring
    ``F1_pl`` (N), ``k1`` (N/m).
    Model error: ``Fm_scale`` multiplies the magnetic force of the model (C.13b) relative to its
    table (a plant whose force map is off by -25 % .. +25 %, C.3); the tables themselves and
    :meth:`ClutchActuator.magnetic_force` stay the nominal map.
    """

    R25: float = 0.51
    alpha_R: float = 3.93e-3
    T_coil: float = 25.0
    u_max: float = 10.0
    air_gap: float = 2.66e-3
    s_kp: float = 1.75e-3
    s1_max: float = 2.30e-3
    n_turns: float = 100.0
    area: float = 4.0e-3
    iron_gap: float = 0.1e-3
    B_sat: float = 1.6
    L_leak: float = 1.0e-3
    i_table: float = 30.0
    grid_positions: int = 26
    grid_currents: int = 41
    m1: float = 0.35
    m2: float = 1.2
    d1: float = 300.0
    d2: float = 300.0
    F2_pl: float = 20.0
    k2: float = 8.0e3
    k_el: float = 2.0e7
    F1_pl: float = 3000.0
    k1: float = 4.0e5
    Fm_scale: float = 1.0

    _POSITIVE = ("R25", "u_max", "air_gap", "s_kp", "s1_max", "n_turns", "area", "iron_gap", "B_sat", "L_leak",
                 "i_table", "m1", "m2", "k_el", "F1_pl", "Fm_scale")
    _NONNEGATIVE = ("alpha_R", "d1", "d2", "F2_pl", "k2", "k1")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ArgumentTypeError(f"ClutchParams.{f.name}: expected a real number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise NonFiniteError(f"ClutchParams.{f.name}: expected a finite value, got {value}")
        for name in self._POSITIVE:
            if getattr(self, name) <= 0:
                raise InvalidValueError(f"ClutchParams.{name}: expected > 0, got {getattr(self, name)}")
        for name in self._NONNEGATIVE:
            if getattr(self, name) < 0:
                raise InvalidValueError(f"ClutchParams.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.s_kp < self.s1_max < self.air_gap:
            raise InvalidValueError(f"ClutchParams: expected s_kp < s1_max < air_gap, got {self.s_kp}, {self.s1_max}, "
                             f"{self.air_gap}")
        if self.resistance <= 0:
            raise InvalidValueError(f"ClutchParams: resistance at T_coil={self.T_coil} C is not positive")
        if self.s2_max >= self.s1_max:
            raise InvalidValueError(f"ClutchParams: the main spring preload is reached at s2_max={self.s2_max:.6g} m, "
                             f"beyond stop 2 s1_max={self.s1_max}; raise k_el or lower F1_pl")
        if self.s2_max <= self.s_kp:
            raise InvalidValueError("ClutchParams: F1_pl must exceed the return spring force at the kiss point")
        for name in ("grid_positions", "grid_currents"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 4:
                raise InvalidValueError(f"ClutchParams.{name}: expected an integer >= 4, got {getattr(self, name)}")

    @property
    def resistance(self) -> float:
        """Coil resistance, linear in temperature: ``R25 (1 + alpha_R (T_coil - 25))`` (C.5.1)."""
        return self.R25 * (1.0 + self.alpha_R * (self.T_coil - 25.0))

    @property
    def s2_max(self) -> float:
        """Position where the main spring's preload is exceeded: ``Fsp2 + Fel = F1_pl`` (C.11 at rest)."""
        return (self.k_el * self.s_kp + self.F1_pl - self.F2_pl) / (self.k_el + self.k2)


def _params(params) -> ClutchParams:
    return parameter_set(ClutchParams, params, "clutch")


# --- the synthetic magnetic circuit (closed forms sampled into the tables) ----------------------------


def _circuit(p: ClutchParams, s1: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form flux linkage, inductance and magnetic force of the synthetic circuit."""
    gap = p.air_gap - s1 + p.iron_gap
    L0 = p.n_turns**2 * MU0 * p.area / gap
    psi_sat = p.n_turns * p.B_sat * p.area
    z = L0 * i / psi_sat
    psi = psi_sat * np.tanh(z) + p.L_leak * i
    small = np.abs(z) < 1e-6
    ratio = np.where(small, 1.0 - z**2 / 3.0, np.tanh(z) / np.where(small, 1.0, z))  # tanh(z)/z
    L = L0 * ratio + p.L_leak
    phi = z * np.tanh(z) - np.logaddexp(z, -z) + math.log(2.0)  # z tanh z - ln cosh z, overflow-safe
    Fm = p.B_sat**2 * p.area / MU0 * phi
    return psi, L, Fm


def _cubic_bspline(t):
    """Uniform cubic B-spline kernel N(t), support [-2, 2] (C2; pure SX/NumPy arithmetic)."""
    a = ca.fmin(ca.fabs(t), 2.0)
    return ((2.0 - a) ** 3 - 4.0 * ca.fmax(1.0 - a, 0.0) ** 3) / 6.0


def _collocation(n: int) -> np.ndarray:
    """Interpolation matrix of n + 2 uniform cubic B-splines (centres -1..n) at the n grid points,
    closed by natural end conditions (zero second difference of the coefficients at both ends)."""
    M = np.zeros((n + 2, n + 2))
    for k in range(n):
        M[k, k:k + 3] = (1.0 / 6.0, 2.0 / 3.0, 1.0 / 6.0)
    M[n, 0:3] = (1.0, -2.0, 1.0)
    M[n + 1, n - 1:n + 2] = (1.0, -2.0, 1.0)
    return M


class SplineTable:
    """2-D look-up tables on a uniform grid, interpolated by tensor-product cubic B-splines in pure SX.

    The interpolant passes through every table value, is twice continuously differentiable, has
    natural end conditions, and evaluates to plain SX arithmetic (no call nodes), so CasADi's
    derivatives and generated C code treat it like any other expression. Several tables on the
    same grid share one evaluation of the B-spline basis.

    Parameters
    ----------
    name : str
        Table name (documentation only).
    x, y : 1-D arrays
        Uniform, increasing grids (at least 4 points each).
    values : array (nx, ny) or (k, nx, ny)
        Table values, ``values[j, k]`` at ``(x[j], y[k])``; a stack of k tables gives k outputs.
    rank_tol : float
        Singular values of a coefficient matrix below ``rank_tol`` times the largest are dropped.
    """

    def __init__(self, name: str, x, y, values, rank_tol: float = 1e-9) -> None:
        self.name = name
        self.x, self.hx = _uniform_grid("x", x)
        self.y, self.hy = _uniform_grid("y", y)
        values = np.asarray(values, dtype=float)
        self.stacked = values.ndim == 3
        layers = values if self.stacked else values[None]
        if layers.ndim != 3 or layers.shape[1:] != (self.x.size, self.y.size):
            raise DimensionError(f"values: expected shape {(self.x.size, self.y.size)} (or a stack of them), "
                                 f"got {values.shape}")
        if not np.all(np.isfinite(layers)):
            raise NonFiniteError(f"values of table {name!r}: expected finite entries")
        self.coefficients = [self._fit(v) for v in layers]  # each (nx + 2, ny + 2)
        # smooth tables have rapidly decaying singular values: evaluate C = U V' in low rank
        # (fewer operations in the expression graph and the generated C, same table to ~rank_tol)
        self.factors = [_low_rank(C, rank_tol) for C in self.coefficients]

    def _fit(self, values: np.ndarray) -> np.ndarray:
        C = np.linalg.solve(_collocation(self.x.size), np.vstack([values, np.zeros((2, self.y.size))]))
        return np.linalg.solve(_collocation(self.y.size), np.vstack([C.T, np.zeros((2, C.shape[0]))])).T

    @staticmethod
    def _centres(grid: np.ndarray, h: float) -> np.ndarray:
        return np.concatenate([[grid[0] - h], grid, [grid[-1] + h]])

    def __call__(self, x, y):
        """Value(s) at symbolic or numeric scalars ``(x, y)`` (SX in, SX out; a column for a stack).

        Outside the grid the tables hold their boundary values (the arguments are clamped), so a
        model built on them is finite for every state, as generated code must be.
        """
        x = ca.fmin(ca.fmax(x, self.x[0]), self.x[-1])
        y = ca.fmin(ca.fmax(y, self.y[0]), self.y[-1])
        bx = _cubic_bspline((x - ca.DM(self._centres(self.x, self.hx))) / self.hx)
        by = _cubic_bspline((y - ca.DM(self._centres(self.y, self.hy))) / self.hy)
        out = [ca.dot(ca.mtimes(ca.DM(left.T), bx), ca.mtimes(ca.DM(right.T), by)) for left, right in self.factors]
        return ca.vertcat(*out) if self.stacked else out[0]


def _low_rank(C: np.ndarray, rank_tol: float) -> tuple[np.ndarray, np.ndarray]:
    U, sv, Vt = np.linalg.svd(C, full_matrices=False)
    rank = max(1, int(np.sum(sv > rank_tol * sv[0])))
    return U[:, :rank] * sv[:rank], Vt[:rank].T


def _interpolant_tables(name: str, x, y, values):
    """The stacked tables as ``casadi.interpolant(name, "bspline", ...)`` with one output per table.

    Arguments are clamped to the grid as in :class:`SplineTable`: CasADi's B-spline returns NaN a
    little outside its grid, which an RK4 stage near a stop reaches."""
    values = np.asarray(values, dtype=float)
    flat = np.stack([v.ravel(order="F") for v in values], axis=1).ravel()  # outputs fastest
    table = ca.interpolant(name, "bspline", [x, y], flat)

    def lookup(a, b):
        a = ca.fmin(ca.fmax(a, float(x[0])), float(x[-1]))
        b = ca.fmin(ca.fmax(b, float(y[0])), float(y[-1]))
        return table(ca.vertcat(a, b))

    return lookup


def _uniform_grid(name: str, grid) -> tuple[np.ndarray, float]:
    grid = np.asarray(grid, dtype=float)
    if grid.ndim != 1 or grid.size < 4:
        raise DimensionError(f"{name}: expected a 1-D grid of at least 4 points, got shape {grid.shape}")
    steps = np.diff(grid)
    if not (np.all(np.isfinite(grid)) and steps[0] > 0 and np.allclose(steps, steps[0], rtol=1e-9)):
        raise InvalidValueError(f"{name}: expected a uniform increasing grid")
    return grid, float(steps[0])


class ClutchActuator:
    """The electromagnetic clutch actuator of appendix C with synthetic maps.

    Parameters
    ----------
    params : None, dict or ClutchParams
        None for the defaults documented in :class:`ClutchParams`; a dict overrides single values.
    lut : {"spline", "interpolant"}
        How the tables enter the model: "interpolant" (default) as ``casadi.interpolant(...,
        "bspline")`` Functions (small expression graph: f about 3x faster and the generated C about
        100x smaller than the alternative); "spline" as pure-SX tensor-product cubic B-splines
        (:class:`SplineTable`), kept as an independent check of the interpolant. Both are
        differentiable, input-affine (``Model.input_matrix`` takes df/du in reverse mode) and
        code-generatable.
    """

    def __init__(self, params=None, *, lut: str = "interpolant") -> None:
        self.params = _params(params)
        if lut not in LUT_KINDS:
            raise InvalidValueError(f"lut: expected one of {LUT_KINDS}, got {lut!r}")
        self.lut = lut

    # --- look-up tables ---------------------------------------------------------------------------

    @cached_property
    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Table grid (positions in m, currents in A)."""
        p = self.params
        s = np.linspace(-1e-4, p.s1_max + 1e-4, int(p.grid_positions))
        i = np.linspace(-p.i_table, p.i_table, int(p.grid_currents))
        return s, i

    @cached_property
    def tables(self):
        """The look-up tables of ``[L, Fm]`` sampled from the synthetic circuit on :attr:`grid`.

        Callable on CasADi symbols ``(s1, i)``, returning the column ``[L, Fm]``: a
        :class:`SplineTable` for ``lut="spline"``, a ``casadi.interpolant(..., "bspline")`` with two
        outputs for ``lut="interpolant"``.
        """
        s, i = self.grid
        S, I = np.meshgrid(s, i, indexing="ij")
        _, L, Fm = _circuit(self.params, S, I)
        make = _interpolant_tables if self.lut == "interpolant" else SplineTable
        return make("clutch_maps", s, i, np.stack([L, Fm]))

    @cached_property
    def maps(self) -> ca.Function:
        """``(s1, i) -> (Fm, L, dL/ds1, dL/di, Psi, L~)`` from the tables ((C.2), (C.3), (C.17))."""
        s1, i = ca.SX.sym("s1"), ca.SX.sym("i")
        values = self.tables(s1, i)
        L, Fm = values[0], values[1]
        dL = ca.jacobian(L, ca.vertcat(s1, i))
        return ca.Function("clutch_maps", [s1, i], [Fm, L, dL[0], dL[1], L * i, L + dL[1] * i],
                           ["s1", "i"], ["Fm", "L", "dL_ds1", "dL_di", "Psi", "L_tilde"])

    def _map(self, index: int, s1, i) -> np.ndarray:
        s1, i = np.broadcast_arrays(np.asarray(s1, dtype=float), np.asarray(i, dtype=float))
        if not (np.all(np.isfinite(s1)) and np.all(np.isfinite(i))):
            raise NonFiniteError("s1, i: expected finite values")
        out = self.maps.map(s1.size)(s1.ravel(), i.ravel())[index]
        return np.asarray(out, dtype=float).reshape(s1.shape)

    def magnetic_force(self, s1, i) -> np.ndarray:
        """Fm(s1, i) in N from its table (elementwise; the nominal map, without ``Fm_scale``)."""
        return self._map(0, s1, i)

    def inductance(self, s1, i) -> np.ndarray:
        """L(s1, i) in H from its table (C.2)."""
        return self._map(1, s1, i)

    def inductance_derivatives(self, s1, i) -> tuple[np.ndarray, np.ndarray]:
        """``(dL/ds1, dL/di)``: exact derivatives of the inductance table, as used in (C.3)."""
        return self._map(2, s1, i), self._map(3, s1, i)

    def flux(self, s1, i) -> np.ndarray:
        """Flux linkage ``Psi = L(s1, i) i`` (C.2) in V s."""
        return self._map(4, s1, i)

    def circuit(self, s1, i) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The closed forms ``(Psi, L, Fm)`` the tables are sampled from (for checks of the tables)."""
        return _circuit(self.params, np.asarray(s1, dtype=float), np.asarray(i, dtype=float))

    # --- springs and axial force ------------------------------------------------------------------

    @property
    def s2_max(self) -> float:
        """Position where the main spring starts to compress (see :attr:`ClutchParams.s2_max`)."""
        return self.params.s2_max

    @property
    def resistance(self) -> float:
        """Coil resistance at ``T_coil``."""
        return self.params.resistance

    def spring_force(self, s1) -> np.ndarray:
        """Spring force Fsp(s1) of (C.15) (elementwise), the model's default parameters."""
        s1 = np.asarray(s1, dtype=float)
        if not np.all(np.isfinite(s1)):
            raise NonFiniteError("s1: expected finite values")
        out = self._spring_function.map(max(s1.size, 1))(s1.reshape(1, -1))
        return np.asarray(out, dtype=float).reshape(s1.shape)

    @cached_property
    def _spring_function(self) -> ca.Function:
        p = self.params
        q = {n: getattr(p, n) for n in _MODEL_PARAMS} | {"s2_max": p.s2_max}
        s = ca.SX.sym("s1")
        return ca.Function("clutch_spring", [s], [_spring_force(q, s)])

    @cached_property
    def mechanics(self) -> ca.Function:
        """``s1 -> (Fsp, dFsp/ds1, m, d)``: spring force (C.15), its slope, mass (C.14) and damping
        (C.16) at the default parameters (what a model-based controller of the position needs)."""
        p = self.params
        s = ca.SX.sym("s1")
        spring = self._spring_function(s)
        before = s < p.s2_max
        mass = ca.if_else(before, p.m1 + p.m2, p.m1)
        damping = ca.if_else(before, p.d2, p.d1)
        return ca.Function("clutch_mechanics", [s], [spring, ca.jacobian(spring, s), mass, damping],
                           ["s1"], ["Fsp", "dFsp_ds1", "m", "d"])

    def axial_force(self, x) -> float:
        """Axial force on the friction discs Fax(x) (C.18)-(C.19) at the state x."""
        return float(self.model.h(x)[1])

    # --- the model ---------------------------------------------------------------------------------

    @cached_property
    def model(self) -> Model:
        """Model (C.13) with outputs ``[s1, Fax]``; parameters as in :data:`_MODEL_PARAMS`."""
        return _build_model(self)

    def apply_stops(self, x) -> tuple[str, np.ndarray]:
        """Mechanical stops as integrator bounds: clip s1 to ``[0, s1_max]``, zero the speed into a stop.

        Returns ``(contact, x)`` with contact "stop1", "stop2" or "free" (inelastic stops).
        """
        x = check_vector("x", x, 3).copy()
        if x[0] <= 0.0:
            x[0], x[1] = 0.0, max(x[1], 0.0)
            return "stop1", x
        if x[0] >= self.params.s1_max:
            x[0], x[1] = self.params.s1_max, min(x[1], 0.0)
            return "stop2", x
        return "free", x

    def simulate(self, x0, t_end: float, dt: float, *, controller=None, controller_dt=None, u0=None, p=None,
                 method: str = "rk4", substeps: int = 1, compiled: bool = False) -> SimulationResult:
        """Fixed-step simulation of (C.13) with the mechanical stops, through :func:`workbench.simulate.simulate`.

        The stops are the ``switch`` hook (:meth:`apply_stops` before every step; ``result.mode`` is
        the contact "free"/"stop1"/"stop2"). Voltages (controller output or ``u0``) are saturated
        to ``|u| <= u_max``. The elasticity region is stiff (``k_el``): RK4 needs ``dt <= 1e-4`` s.
        ``compiled=True`` steps with generated, compiled C (see :func:`workbench.simulate.simulate`;
        with the default tables the one-off compilation takes a while, the steps are then fast).
        """
        saturate = lambda u: np.clip(check_vector("u", u, 1), -self.params.u_max, self.params.u_max)
        controller, u0 = saturate_commands(saturate, controller, u0)
        contact, x0 = self.apply_stops(x0)
        plant = {name: self.model for name in ("free", "stop1", "stop2")}
        return simulate(plant, x0, t_end, dt, controller=controller, controller_dt=controller_dt, u0=u0, p=p,
                        method=method, substeps=substeps, mode=contact,
                        switch=lambda t, x, u, mode: self.apply_stops(x), compiled=compiled)

    def equilibrium(self, s1: float) -> tuple[float, float]:
        """Static equilibrium at position s1: the current with ``Fm(s1, i) = Fsp(s1)`` and ``u = R i``.

        Returns ``(i, u)``. Raises ValueError if no current within the table range holds s1.
        """
        s1 = float(check_vector("s1", [s1], 1)[0])
        if not 0.0 <= s1 <= self.params.s1_max:
            raise InvalidValueError(f"s1: expected a position in [0, {self.params.s1_max}], got {s1}")
        target = float(self.spring_force(s1))
        residual = lambda i: self.params.Fm_scale * float(self.magnetic_force(s1, i)) - target
        if residual(self.params.i_table) < 0:
            raise InvalidValueError(f"s1={s1}: the magnet cannot hold this position within {self.params.i_table} A")
        i = scipy.optimize.brentq(residual, 0.0, self.params.i_table, xtol=1e-12, rtol=1e-12)
        return i, self.resistance * i


#: Model parameters of (C.13) (defaults from ClutchParams); the magnetic tables are fixed data.
_MODEL_PARAMS = ("R25", "alpha_R", "T_coil", "m1", "m2", "d1", "d2", "F2_pl", "k2", "k_el", "F1_pl", "k1", "s_kp",
                 "Fm_scale")

_UNITS = {"R25": "Ohm", "alpha_R": "1/K", "T_coil": "C", "m1": "kg", "m2": "kg", "d1": "N s/m", "d2": "N s/m",
          "F2_pl": "N", "k2": "N/m", "k_el": "N/m", "F1_pl": "N", "k1": "N/m", "s_kp": "m", "Fm_scale": "1"}


def _s2_max(q: dict):
    """s2_max of the parameter symbols (see ClutchParams.s2_max)."""
    return (q["k_el"] * q["s_kp"] + q["F1_pl"] - q["F2_pl"]) / (q["k_el"] + q["k2"])


def _spring_force(q: dict, s1):
    """Fsp(x1) (C.15): return spring and elasticity before s2_max, main spring after."""
    return_spring = q["F2_pl"] + q["k2"] * s1
    elasticity = ca.if_else(s1 >= q["s_kp"], q["k_el"] * (s1 - q["s_kp"]), 0.0)
    main_spring = q["F1_pl"] + q["k1"] * (s1 - q["s2_max"])
    return ca.if_else(s1 < q["s2_max"], return_spring + elasticity, main_spring)


def _axial_force(q: dict, s1, v1):
    """Fax(x) (C.18)-(C.19), with Fsp2 at the pressure plate position s2_max in case 3 (C.11)."""
    elasticity = q["k_el"] * (s1 - q["s_kp"])
    case3 = q["F1_pl"] + q["k1"] * (s1 - q["s2_max"]) + q["d1"] * v1 - (q["F2_pl"] + q["k2"] * q["s2_max"])
    return ca.if_else(s1 < q["s_kp"], 0.0, ca.if_else(s1 < q["s2_max"], elasticity, case3))


def _build_model(actuator: ClutchActuator) -> Model:
    p = actuator.params
    b = ModelBuilder("clutch", "electromagnetic clutch actuator (C.13), synthetic maps")
    s1 = b.state("s1", "m", "armature position")
    v1 = b.state("v1", "m/s", "armature speed")
    i = b.state("i", "A", "coil current")
    u = b.input("u", "V", "coil voltage")
    q = {n: b.parameter(n, getattr(p, n), _UNITS[n]) for n in _MODEL_PARAMS}
    q["s2_max"] = _s2_max(q)
    Fm, L, dL_ds1, _, _, L_tilde = actuator.maps(s1, i)
    Fm = q["Fm_scale"] * Fm
    before = s1 < q["s2_max"]
    mass = ca.if_else(before, q["m1"] + q["m2"], q["m1"])  # (C.14)
    damping = ca.if_else(before, q["d2"], q["d1"])  # (C.16)
    R = q["R25"] * (1.0 + q["alpha_R"] * (q["T_coil"] - 25.0))
    f = {
        "s1": v1,  # (C.13a)
        "v1": (-_spring_force(q, s1) - damping * v1 + Fm) / mass,  # (C.13b)
        "i": (-dL_ds1 * v1 * i - R * i + u) / L_tilde,  # (C.13c)
    }
    return b.build(f, outputs={"s1": s1, "Fax": _axial_force(q, s1, v1)}, output_units={"s1": "m", "Fax": "N"},
                   expressions={"Fm": Fm, "Fsp": _spring_force(q, s1), "L": L, "Psi": L * i,
                                "power_in": u * i, "power_resistive": R * i**2})


def clutch_model() -> Model:
    """The clutch actuator model (C.13) with the default synthetic maps: the ``workbench.models`` entry."""
    return ClutchActuator().model
