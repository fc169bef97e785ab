"""The Quanser 3-DOF hover of chapter 8 and appendix D, derived symbolically with CasADi.

States (8.22): x = [phi, theta, psi, dphi, dtheta, dpsi] (roll, pitch, yaw and their rates; rad,
rad/s). Inputs of the models (8.21): the squared motor voltages u_i = U_i^2 (V^2); the voltage form
(8.53) with the voltages U_i themselves is :attr:`Hover.voltage_model`. Outputs y = [I3 0] x.

Model variants (``Hover(variant=...)``):

* ``"full"`` - the nonlinear model (8.23)/(8.24) from the Lagrange formalism (8.20): kinetic
  energy (8.11) through the body Jacobian (8.7)-(8.8), potential (8.16), rotor torques (8.17),
  bearing friction (8.18), generalised forces (8.19). Default parameters: Table 8.5, full column.
* ``"small_angle"`` - (8.25)-(8.26) with the a_i of Table 8.1 and the constant B_u,2.
  Default parameters: Table 8.5, small-angle column.
* ``"small_angle_drift"`` - (8.27): the small-angle drift a2(x) (8.26) with the full B_u(x) (D.1).
  Default parameters: Table 8.5, small-angle column (the model the CA controllers of 8.3 build on).

Choices where the thesis leaves room (documented and tested):

* The direction-dependent yaw friction d_psi,2 of Table 8.5 is d_psi,2+ for dpsi >= 0 and
  d_psi,2- for dpsi < 0 (the term d_psi,2 * dpsi is continuous; only its slope jumps at rest, and
  the Jacobian at dpsi = 0 - e.g. the linearisation (8.56) at the equilibrium - uses d_psi,2+).
* The small-angle model (8.25)-(8.26) coincides with the full model (same parameters) at
  phi = theta = 0 in value and in its derivatives with respect to the rates and the inputs; it is
  not first-order accurate in the angles themselves, because (8.25) drops the sin(phi) terms of
  B_u(x) and (8.26) evaluates the gravity term of the pitch row at phi = phi_e (factor sec(phi_e)).
* Table 8.1's a11 "d d_psi,1 / J_z" is read as d_psi,1 / J_z.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import numpy as np

from workbench.errors import ArgumentTypeError, InvalidValueError, NonFiniteError, UnknownNameError
from workbench.lagrange import lagrangian_model
from workbench.model import Model, Parameter, Signal, check_vector

__all__ = [
    "Hover",
    "hover_model",
    "small_angle_model",
    "TABLE_8_5",
    "TABLE_8_2",
    "VARIANTS",
    "VOLTAGE_BOUNDS",
    "SQUARED_VOLTAGE_BOUNDS",
    "NULLSPACE",
    "STATES",
    "body_jacobian",
    "kinetic_energy",
    "potential_energy",
    "actuator_torques",
    "friction_torques",
    "generalized_forces",
    "small_angle_coefficients",
]

VARIANTS = ("full", "small_angle", "small_angle_drift")

#: Table 8.5: identified parameters of the full nonlinear and the small-angle models.
TABLE_8_5 = {
    "full": {"mgz": 0.4399, "Jx": 0.3302, "Jy": 0.1633, "Jz": 0.4480,
             "d_phi0": 0.8095, "d_phi1": 0.0997, "d_theta0": 0.001, "d_theta1": 0.0501,
             "d_psi0": 280.8499, "d_psi1": 87.4773, "d_psi2_pos": 0.2254, "d_psi2_neg": 0.1446,
             "k_phi": 0.0503, "k_theta": 0.0196, "k_psi": 0.0117},
    "small_angle": {"mgz": 0.3345, "Jx": 0.2496, "Jy": 0.1297, "Jz": 0.2259,
                    "d_phi0": 0.0869, "d_phi1": 0.0572, "d_theta0": 0.0006, "d_theta1": 0.0431,
                    "d_psi0": 139.1543, "d_psi1": 23.5491, "d_psi2_pos": 0.1186, "d_psi2_neg": 0.0712,
                    "k_phi": 0.0399, "k_theta": 0.0116, "k_psi": 0.0063},
}

#: Table 8.2: equilibrium angles of the laboratory setup (rad).
TABLE_8_2 = {"phi_e": -0.05997, "theta_e": 0.15064}

_UNITS = {"mgz": "N m", "Jx": "kg m^2", "Jy": "kg m^2", "Jz": "kg m^2", "d_phi0": "s/rad",
          "d_phi1": "N m s/rad", "d_theta0": "s/rad", "d_theta1": "N m s/rad", "d_psi0": "s/rad",
          "d_psi1": "N m s/rad", "d_psi2_pos": "N m s/rad", "d_psi2_neg": "N m s/rad",
          "k_phi": "N m/V^2", "k_theta": "N m/V^2", "k_psi": "N m/V^2", "phi_e": "rad", "theta_e": "rad"}
_DESCRIPTIONS = {"mgz": "m_g,z of (8.13)", "d_psi2_pos": "d_psi,2 for dpsi >= 0",
                 "d_psi2_neg": "d_psi,2 for dpsi < 0", "phi_e": "equilibrium roll (Table 8.2)",
                 "theta_e": "equilibrium pitch (Table 8.2)"}
PARAMETER_NAMES = list(TABLE_8_5["full"]) + list(TABLE_8_2)

STATES = [Signal("phi", "rad", "roll"), Signal("theta", "rad", "pitch"), Signal("psi", "rad", "yaw"),
          Signal("dphi", "rad/s"), Signal("dtheta", "rad/s"), Signal("dpsi", "rad/s")]
SQUARED_INPUTS = [Signal(f"u{i}", "V^2", f"squared voltage of rotor {i} (8.21)") for i in range(1, 5)]
VOLTAGE_INPUTS = [Signal(f"U{i}", "V", f"voltage of rotor {i} (8.53)") for i in range(1, 5)]
OUTPUTS = [Signal("phi", "rad"), Signal("theta", "rad"), Signal("psi", "rad")]

#: Limits of the motor voltages U_i (V) of (8.30) (the amplifier's gain of 3 gives 12 V at the motors);
#: the squared-voltage inputs (8.21) are then limited to [0, 16] V^2.
VOLTAGE_BOUNDS = (0.0, 4.0)
SQUARED_VOLTAGE_BOUNDS = (0.0, 16.0)

#: The state-independent right nullspace of B_u(x) (D.2), normalised.
NULLSPACE = np.full(4, 0.5)


# ---------------------------------------------------------------------------------------------
# building blocks of (8.7)-(8.19)
# ---------------------------------------------------------------------------------------------


def body_jacobian(q):
    """J_b (8.8): omega_b = J_b(q) dq (8.7)."""
    phi, theta = q[0], q[1]
    return ca.vertcat(
        ca.horzcat(1, 0, -ca.sin(theta)),
        ca.horzcat(0, ca.cos(phi), ca.cos(theta) * ca.sin(phi)),
        ca.horzcat(0, -ca.sin(phi), ca.cos(theta) * ca.cos(phi)),
    )


def kinetic_energy(q, dq, Jx, Jy, Jz):
    """T = 1/2 omega_b' diag(Jx, Jy, Jz) omega_b with omega_b = J_b dq (8.10)-(8.11)."""
    omega_b = ca.mtimes(body_jacobian(q), dq)
    return 0.5 * (Jx * omega_b[0] ** 2 + Jy * omega_b[1] ** 2 + Jz * omega_b[2] ** 2)


def potential_energy(q, mgz, phi_e, theta_e):
    """V (8.16), whose critical point (8.15) is the equilibrium attitude (phi_e, theta_e)."""
    phi, theta = q[0], q[1]
    return -mgz * (ca.tan(theta_e) / ca.cos(phi_e) * ca.sin(theta)
                   + ca.cos(theta) * (ca.cos(phi) + ca.sin(phi) * ca.tan(phi_e)))


def actuator_torques(u, k_phi, k_theta, k_psi):
    """tau_b,r (8.17) about the body axes from the squared rotor inputs u (8.21)."""
    return ca.vertcat(k_phi * (u[1] - u[3]), k_theta * (u[0] - u[2]), k_psi * (u[0] + u[2] - u[1] - u[3]))


def yaw_viscous(dpsi, d_pos, d_neg):
    """Direction-dependent d_psi,2 of Table 8.5 (d_psi,2+ for dpsi >= 0)."""
    return ca.if_else(dpsi >= 0, d_pos, d_neg)


def friction_torques(dq, d_phi0, d_phi1, d_theta0, d_theta1, d_psi0, d_psi1, d_psi2_pos, d_psi2_neg):
    """Stribeck-inspired bearing friction tau_q,f (8.18)."""
    dphi, dtheta, dpsi = dq[0], dq[1], dq[2]
    return -ca.vertcat(
        d_phi1 * ca.exp(-d_phi0 * ca.fabs(dphi)) * dphi,
        d_theta1 * ca.exp(-d_theta0 * ca.fabs(dtheta)) * dtheta,
        (yaw_viscous(dpsi, d_psi2_pos, d_psi2_neg) + d_psi1 * ca.exp(-d_psi0 * ca.fabs(dpsi))) * dpsi,
    )


def generalized_forces(q, tau_b, tau_f):
    """tau_q = J_b' tau_b,r + tau_q,f (8.9), (8.19)."""
    return ca.mtimes(body_jacobian(q).T, tau_b) + tau_f


def small_angle_coefficients(P: Mapping, dpsi=0.0) -> list:
    """a_1 ... a_12 of Table 8.1 from the physical parameters (symbolic or numeric).

    a_10 = d_psi,2 / J_z takes the direction of ``dpsi`` like (8.18) (d_psi,2+ for dpsi >= 0).
    """
    Jx, Jy, Jz, mgz = P["Jx"], P["Jy"], P["Jz"], P["mgz"]
    sec_phi_e, sec_theta_e = 1 / ca.cos(P["phi_e"]), 1 / ca.cos(P["theta_e"])
    return [(Jx + Jy - Jz) / Jx, P["d_phi1"] / Jx, P["d_phi0"], mgz * sec_phi_e / Jx,
            (Jz - Jy - Jx) / Jy, P["d_theta1"] / Jy, P["d_theta0"], mgz * sec_phi_e * sec_theta_e / Jy,
            (Jx - Jy + Jz) / Jz, yaw_viscous(dpsi, P["d_psi2_pos"], P["d_psi2_neg"]) / Jz, P["d_psi1"] / Jz,
            P["d_psi0"]]


def small_angle_drift(x, P: Mapping):
    """a2(x) of (8.26)."""
    x1, x2, x4, x5, x6 = x[0], x[1], x[3], x[4], x[5]
    a = small_angle_coefficients(P, x6)
    return ca.vertcat(
        a[0] * x5 * x6 - a[1] * ca.exp(-a[2] * ca.fabs(x4)) * x4 + a[3] * ca.sin(P["phi_e"] - x1),
        a[4] * x4 * x6 - a[5] * ca.exp(-a[6] * ca.fabs(x5)) * x5 + a[7] * ca.sin(P["theta_e"] - x2),
        a[8] * x4 * x5 - (a[9] + a[10] * ca.exp(-a[11] * ca.fabs(x6))) * x6,
    )


def small_angle_input_matrix(P: Mapping):
    """The constant B_u,2 of (8.25b)."""
    kx, ky, kz = P["k_phi"] / P["Jx"], P["k_theta"] / P["Jy"], P["k_psi"] / P["Jz"]
    return ca.vertcat(ca.horzcat(0, kx, 0, -kx), ca.horzcat(ky, 0, -ky, 0), ca.horzcat(kz, -kz, kz, -kz))


def full_input_matrix(x, P: Mapping):
    """B_u(x) of (D.1) = J_b^-1 diag(J)^-1 K: the lower rows of df/du of the full model."""
    K = ca.vertcat(ca.horzcat(0, P["k_phi"], 0, -P["k_phi"]), ca.horzcat(P["k_theta"], 0, -P["k_theta"], 0),
                   ca.horzcat(P["k_psi"], -P["k_psi"], P["k_psi"], -P["k_psi"]))
    J_inv = ca.diag(ca.vertcat(1 / P["Jx"], 1 / P["Jy"], 1 / P["Jz"]))
    return ca.solve(body_jacobian(x[:3]), ca.mtimes(J_inv, K))


# ---------------------------------------------------------------------------------------------
# the models
# ---------------------------------------------------------------------------------------------


def _parameter_values(variant: str, params) -> dict[str, float]:
    if variant not in VARIANTS:
        raise UnknownNameError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    column = "full" if variant == "full" else "small_angle"
    if isinstance(params, str):
        if params not in TABLE_8_5:
            raise UnknownNameError(f"params: expected a Table 8.5 column {sorted(TABLE_8_5)} or a mapping, "
                                   f"got {params!r}")
        column, params = params, None
    values = {**TABLE_8_5[column], **TABLE_8_2}
    if params is not None:
        if not isinstance(params, Mapping):
            raise ArgumentTypeError("params: expected None, a Table 8.5 column name or a mapping, "
                                    f"got {type(params).__name__}")
        unknown = sorted(set(params) - set(values))
        if unknown:
            raise UnknownNameError(f"params: unknown hover parameter(s) {unknown}; known: {PARAMETER_NAMES}")
        for key, val in params.items():
            try:
                val = float(val)
            except (TypeError, ValueError) as exc:
                raise ArgumentTypeError(f"params[{key!r}]: expected a number, got {val!r}") from exc
            if not np.isfinite(val):
                raise NonFiniteError(f"params[{key!r}]: must be finite, got {val}")
            values[key] = val
    return values


def _symbols():
    q = ca.SX.sym("q", 3)
    dq = ca.SX.sym("dq", 3)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    P = {name: p[i] for i, name in enumerate(PARAMETER_NAMES)}
    return q, dq, u, p, P


def _build(variant: str, values: dict[str, float]) -> Model:
    q, dq, u, p, P = _symbols()
    x = ca.vertcat(q, dq)
    parameters = [Parameter(n, values[n], _UNITS[n], _DESCRIPTIONS.get(n, "")) for n in PARAMETER_NAMES]
    common = dict(p=p, h=x[:3], inputs=SQUARED_INPUTS, outputs=OUTPUTS, parameters=parameters)
    thrust_per_kf = ca.sum1(u)  # (8.31) divided by k_f
    if variant == "full":
        T = kinetic_energy(q, dq, P["Jx"], P["Jy"], P["Jz"])
        V = potential_energy(q, P["mgz"], P["phi_e"], P["theta_e"])
        tau_b = actuator_torques(u, P["k_phi"], P["k_theta"], P["k_psi"])
        tau_f = friction_torques(dq, *(P[n] for n in ("d_phi0", "d_phi1", "d_theta0", "d_theta1", "d_psi0",
                                                      "d_psi1", "d_psi2_pos", "d_psi2_neg")))
        return lagrangian_model("hover", q, dq, T, V, generalized_forces(q, tau_b, tau_f), u=u,
                                coordinates=STATES[:3], rates=STATES[3:],
                                expressions={"thrust_per_kf": thrust_per_kf},
                                description="Quanser 3-DOF hover, full nonlinear model (8.23)", **common)
    Bu = small_angle_input_matrix(P) if variant == "small_angle" else full_input_matrix(x, P)
    rhs = ca.vertcat(dq, small_angle_drift(x, P) + ca.mtimes(Bu, u))
    label = "(8.25)-(8.26)" if variant == "small_angle" else "(8.27)"
    return Model(f"hover_{variant}", x, u, rhs, states=STATES, description=f"Quanser 3-DOF hover {label}",
                 expressions={"thrust_per_kf": thrust_per_kf}, **common)


def _voltage_form(model: Model) -> Model:
    """The same model with the voltages U as inputs, u = U^2 elementwise (8.21), (8.53)."""
    U = ca.SX.sym("U", 4)
    squared = U**2
    return Model(f"{model.name}_voltage", model.x, U, ca.substitute(model.rhs, model.u, squared), p=model.p,
                 h=model.out, states=model.states, inputs=VOLTAGE_INPUTS, outputs=model.outputs,
                 parameters=model.parameters, description=model.description + ", voltage inputs (8.53)",
                 expressions={k: ca.substitute(v, model.u, squared) for k, v in model.expressions.items()})


class Hover:
    """The 3-DOF hover: models, equilibrium, B_u(x), linearisation (8.52)-(8.58).

    Parameters
    ----------
    params : None, str or mapping
        None: the Table 8.5 column of the variant and Table 8.2; "full" / "small_angle": that
        column; a mapping: overrides by name (see :data:`PARAMETER_NAMES`) of the variant's column.
    variant : {"full", "small_angle", "small_angle_drift"}
        See the module docstring.
    """

    def __init__(self, params=None, variant: str = "full"):
        self.variant = variant
        self.params = _parameter_values(variant, params)
        self.model = _build(variant, self.params)
        self.voltage_model = _voltage_form(self.model)

    def __repr__(self) -> str:
        return f"Hover(variant={self.variant!r})"

    @property
    def equilibrium(self) -> tuple[float, float]:
        """(phi_e, theta_e) of Table 8.2 (or the overrides)."""
        return self.params["phi_e"], self.params["theta_e"]

    @property
    def x_equilibrium(self) -> np.ndarray:
        """x_e = [phi_e, theta_e, 0, 0, 0, 0] (8.52)."""
        return np.array([*self.equilibrium, 0.0, 0.0, 0.0, 0.0])

    @property
    def nullspace(self) -> np.ndarray:
        """Unit basis vector of the state-independent right nullspace of B_u(x) (D.2)."""
        return NULLSPACE.copy()

    def f(self, x, u) -> np.ndarray:
        """dx/dt = f(x, u) with u the squared voltages (8.21)."""
        return self.model.f(x, u)

    def input_matrix(self, x) -> np.ndarray:
        """B_u(x) (3 x 4) of (8.24b) / (D.1) for the squared-voltage inputs (8.21)."""
        return self.model.input_matrix(x)[3:, :]

    def drift(self, x) -> np.ndarray:
        """a(x) (3,) of (8.24b) (a1 for "full", a2 (8.26) for the small-angle variants)."""
        return self.model.drift(x)[3:]

    def linearize(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time A (6 x 6), B (6 x 4) at (x, u) with u the four motor voltages (8.53), (8.56)."""
        return self.voltage_model.linearize(x, u)

    def linearize_at_equilibrium(self, u0: float = 1.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A, B_u, C of (8.56)-(8.58) at x_e and u_e = [u0 u0 u0 u0] volts (8.54)."""
        u0 = float(check_vector("u0", [u0], 1)[0])
        A, B = self.linearize(self.x_equilibrium, np.full(4, u0))
        return A, B, self.model.output_matrix(self.x_equilibrium)

    @staticmethod
    def thrust(u, kf: float) -> float:
        """Total thrust F_act = k_f sum(u_i) (8.31) of the squared voltages u."""
        return float(kf) * float(np.sum(check_vector("u", u, 4)))

    @staticmethod
    def hover_voltage(F: float, kf: float) -> float:
        """u0 = sqrt(F / (4 k_f)) (8.54): the equal voltages that give the thrust F."""
        F, kf = float(F), float(kf)
        if not (np.isfinite(F) and np.isfinite(kf)) or F < 0 or kf <= 0:
            raise InvalidValueError(f"F, kf: expected F >= 0 and kf > 0 (finite), got F={F}, kf={kf}")
        return float(np.sqrt(F / (4 * kf)))


def hover_model() -> Model:
    """The full nonlinear hover (8.23) with squared-voltage inputs: the ``workbench.models`` entry."""
    return Hover().model


def small_angle_model() -> Model:
    """The small-angle hover (8.25)-(8.26), Table 8.5 small-angle column: a ``workbench.models`` entry."""
    return Hover(variant="small_angle").model

def hover_mpc(config: int = 1, **options):
    """The hover MPC of section 8.5, Tables 8.7-8.9 (see :func:`problems.hover_mpc.hover_mpc`); defined
    there, re-exported here so that ``from problems.hover import hover_mpc`` works without an import cycle."""
    from problems.hover_mpc import hover_mpc as build

    return build(config, **options)


def linear_model(params=None) -> Model:
    """The linearised hover of 8.1.5: dx/dt = A (x - x_e) + B u, the exact Jacobians A = df/dx and
    B = df/du of the full model (8.23) at x_e = [phi_e, theta_e, 0, 0, 0, 0] and u = 0, kept symbolic
    in the parameters (for identification). The model is affine in the squared voltages u (8.21), so
    B is B_u(x_e) of (D.1); the friction enters through its slopes at rest, d_phi,1, d_theta,1 and
    d_psi,1 + d_psi,2+ (the exponents d_.,0 and d_psi,2- drop out)."""
    full = Hover(params, variant="full").model
    x_e = ca.vertcat(full.p[PARAMETER_NAMES.index("phi_e")], full.p[PARAMETER_NAMES.index("theta_e")],
                     ca.SX.zeros(4))
    symbols, at_rest = ca.vertcat(full.x, full.u), ca.vertcat(x_e, ca.SX.zeros(4))
    A = ca.substitute(ca.jacobian(full.rhs, full.x), symbols, at_rest)
    B = ca.substitute(ca.jacobian(full.rhs, full.u), symbols, at_rest)
    rhs = ca.mtimes(A, full.x - x_e) + ca.mtimes(B, full.u)
    return Model("hover_linear", full.x, full.u, rhs, p=full.p, h=full.out, states=STATES, inputs=SQUARED_INPUTS,
                 outputs=OUTPUTS, parameters=full.parameters,
                 description="Quanser 3-DOF hover, linearised at the equilibrium (8.1.5)")
