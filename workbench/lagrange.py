"""Euler-Lagrange equations (8.20) from kinetic energy, potential energy and generalised forces.

Given generalised coordinates q, their rates dq, the kinetic energy T(q, dq), the potential V(q)
and the generalised forces tau_q(q, dq, u), the Lagrangian L = T - V gives (8.20)

    d/dt (dL/d dq) - dL/dq = tau_q,

i.e. with the generalised mass matrix M = d^2 L / d dq^2 and the chain rule for d/dt,

    M(q, dq) ddq = tau_q + dL/dq - (d^2 L / d dq dq) dq,

which is solved symbolically for ddq (CasADi's SX linear solve; no numerical inversion at run time).

    from workbench.lagrange import euler_lagrange, lagrangian_model
    eqs = euler_lagrange(q, dq, T, V, tau)        # eqs.ddq, eqs.mass_matrix, eqs.rhs, eqs.energy
    model = lagrangian_model("pendulum", q, dq, T, V, tau, u=u, p=p, parameters=[...])
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from workbench.errors import ArgumentTypeError, DimensionError
from workbench.model import Model, Signal

__all__ = ["EulerLagrange", "euler_lagrange", "lagrangian_model"]


@dataclass(frozen=True)
class EulerLagrange:
    """The equations of motion M(q, dq) ddq = rhs(q, dq, u) and their solution ddq."""

    q: ca.SX
    dq: ca.SX
    mass_matrix: ca.SX
    rhs: ca.SX
    ddq: ca.SX
    energy: ca.SX  # T + V


def _scalar(name: str, expr) -> ca.SX:
    expr = ca.SX(expr)
    if expr.numel() != 1:
        raise DimensionError(f"{name}: expected a scalar expression, got shape {expr.shape}")
    return expr


def euler_lagrange(q: ca.SX, dq: ca.SX, T, V, tau) -> EulerLagrange:
    """Equations of motion (8.20) of the Lagrangian L = T - V with generalised forces ``tau``.

    Parameters
    ----------
    q, dq : casadi.SX
        Column vectors of symbols: generalised coordinates and their time derivatives (same size).
    T, V : casadi.SX
        Scalar kinetic energy T(q, dq) (quadratic or not in dq) and potential energy V(q).
    tau : casadi.SX
        Generalised forces tau_q (size of q), any function of q, dq and further symbols (inputs,
        parameters).
    """
    if not (isinstance(q, ca.SX) and isinstance(dq, ca.SX)) or not (q.is_valid_input() and dq.is_valid_input()):
        raise ArgumentTypeError("q, dq: expected columns of casadi.SX symbols")
    if q.numel() != dq.numel() or q.size2() != 1 or dq.size2() != 1:
        raise DimensionError(f"q, dq: expected two columns of equal length, got {q.shape} and {dq.shape}")
    T, V = _scalar("T", T), _scalar("V", V)
    tau = ca.SX(tau)
    if tau.numel() != q.numel():
        raise DimensionError(f"tau: expected {q.numel()} generalised forces, got {tau.numel()}")
    tau = ca.reshape(tau, q.numel(), 1)
    L = T - V
    dL_ddq = ca.gradient(L, dq)
    mass = ca.jacobian(dL_ddq, dq)
    rhs = tau + ca.gradient(L, q) - ca.mtimes(ca.jacobian(dL_ddq, q), dq)
    ddq = ca.solve(mass, rhs)
    return EulerLagrange(q=q, dq=dq, mass_matrix=mass, rhs=rhs, ddq=ddq, energy=T + V)


def lagrangian_model(name: str, q: ca.SX, dq: ca.SX, T, V, tau, *, u=None, p=None, parameters=None,
                     coordinates=None, rates=None, inputs=None, h=None, outputs=None, expressions=None,
                     description: str = "") -> Model:
    """A :class:`Model` with states x = [q; dq] and dx/dt = [dq; ddq] from :func:`euler_lagrange`.

    ``coordinates`` / ``rates`` name q and dq (default q0.. / dq0..); the total energy T + V is
    added to the expressions as ``"energy"``. Other arguments as for :class:`Model`.
    """
    eqs = euler_lagrange(q, dq, T, V, tau)
    n = q.numel()
    coordinates = list(coordinates) if coordinates is not None else [Signal(f"q{i}") for i in range(n)]
    rates = list(rates) if rates is not None else [Signal(f"dq{i}") for i in range(n)]
    extra = {"energy": eqs.energy, **dict(expressions or {})}
    return Model(name, ca.vertcat(q, dq), u, ca.vertcat(dq, eqs.ddq), p=p, h=h, states=coordinates + rates,
                 inputs=inputs, outputs=outputs, parameters=parameters, expressions=extra,
                 description=description)
