"""The hover's MPC configurations of section 8.5 (Tables 8.7-8.9) and its reference signals.

``hover_mpc(config=1|2|3)`` is the condensed MPC (8.104) of :mod:`workbench.mpc` on the
small-angle model (8.25)-(8.26) (Table 8.5, small-angle column), relinearised at every step
(8.64)-(8.74), with the weights, horizons and angle limits of the table and the thrust term
(8.96)-(8.99). Choices where the thesis leaves room (documented and tested):

* Inputs are the squared voltages u_i = U_i^2 of (8.21), the inputs of (8.25) in which B_u,2 is
  constant; the voltage limits 0 <= U_i <= 4 V (8.30) are 0 <= u_i <= 16 V^2.
* k_f and F_des are not given: thrust is measured in units of k_f (O = [1 1 1 1]) and the desired
  thrust is that of four equal voltages u0 = 1.5 V (8.54), the operating point of section 8.4:
  F_des / k_f = 4 u0^2 = 9 V^2.
* The discretisation is the matrix exponential, not the n_d = 4 series (8.74): at rest the yaw
  friction of Table 8.5 puts an eigenvalue of -104 1/s in the Jacobian and the truncated series
  is unstable for it (see :class:`workbench.mpc.CondensedMPC`).
"""

from __future__ import annotations

# numpy is not imported as np here: np is the prediction horizon of hover_mpc (the thesis' name)
import numpy

from problems.hover import SQUARED_VOLTAGE_BOUNDS, Hover
from workbench.errors import InvalidValueError, UnknownNameError
from workbench.mpc import CondensedMPC, InputTracking

__all__ = ["MPC_CONFIGURATIONS", "REFERENCES", "hover_mpc", "reference", "THRUST_VOLTAGE"]

#: Tables 8.7-8.9: sample time (s), horizons, diagonal of the angle weight Q.
MPC_CONFIGURATIONS = {
    1: {"Ts": 0.08, "np": 35, "nc": 35, "ni": 20, "q": [1300.0, 1500.0, 1000.0]},
    2: {"Ts": 0.06, "np": 47, "nc": 47, "ni": 27, "q": [1300.0, 1300.0, 1000.0]},
    3: {"Ts": 0.15, "np": 20, "nc": 20, "ni": 20, "q": [1300.0, 1500.0, 1000.0]},
}
#: Common to the three tables: r_u, r_delta, gamma and the roll/pitch limits (rad, about 38 deg).
RU, RDELTA, GAMMA, ANGLE_LIMIT = [1.0] * 4, [0.01] * 4, 1.0, 0.67
#: The voltage u0 (V) whose four-fold thrust is the desired thrust F_des (8.54).
THRUST_VOLTAGE = 1.5

#: Reference signals (8.3.7 / 8.5.4): name -> description. Amplitudes are our choice (the thesis
#: shows them only as plots); they make the actuators saturate.
REFERENCES = {
    "square": "square waves, period 10 s: phi, theta +-10 deg about the equilibrium (opposite signs), psi +-40 deg",
    "sine": "sines, period 10 s: phi 10 deg sin, theta 10 deg cos about the equilibrium, psi 40 deg sin",
}


def hover_mpc(config: int = 1, *, prediction: str = "small_angle", np: int | None = None,
              nc: int | None = None, ni: int | None = None, output_rows: str = "facing") -> CondensedMPC:
    """The MPC of Table 8.7 (config 1), 8.8 (2) or 8.9 (3) on the hover.

    ``prediction="full"`` predicts with the full nonlinear model (8.23) instead (8.5.4.3);
    ``np``, ``nc``, ``ni`` override the table's horizons (the prediction-time study of 8.5.4.2;
    ni is clipped to np). ``output_rows="facing"`` (the default) gives the QP sizes stated under
    Tables 8.7-8.9 (140 / 320, 188 / 430, 80 / 200): one angle-limit row per step and angle, on the
    side the free response faces (:class:`workbench.mpc.CondensedMPC`); ``"both"`` keeps both
    bounds (360 / 484 / 240 rows). The angle limits (+-0.67 rad) lie far outside the references
    (at most +-15 deg), so the dropped far-side rows are never the binding ones here.
    """
    if config not in MPC_CONFIGURATIONS:
        raise UnknownNameError(f"config: expected one of {sorted(MPC_CONFIGURATIONS)} (Tables 8.7-8.9), got {config!r}")
    if prediction not in ("small_angle", "full"):
        raise InvalidValueError(f"prediction: expected 'small_angle' or 'full', got {prediction!r}")
    table = MPC_CONFIGURATIONS[config]
    n_p = table["np"] if np is None else np
    n_c = table["nc"] if nc is None else nc
    n_i = min(table["ni"] if ni is None else ni, n_p)
    model = Hover(variant=prediction).model
    umin, umax = SQUARED_VOLTAGE_BOUNDS
    return CondensedMPC(model, Ts=table["Ts"], np=n_p, nc=n_c, ni=n_i, Q=table["q"], Ru=RU, Rdelta=RDELTA,
                        umin=[umin] * 4, umax=[umax] * 4, outputs=["phi", "theta", "psi"],
                        output_bounds={"phi": (-ANGLE_LIMIT, ANGLE_LIMIT), "theta": (-ANGLE_LIMIT, ANGLE_LIMIT)},
                        tracking=InputTracking(O=[[1.0, 1.0, 1.0, 1.0]], gamma=GAMMA,
                                               target=[4 * THRUST_VOLTAGE**2]),
                        output_rows=output_rows)


def reference(kind: str, t, equilibrium: tuple[float, float]) -> numpy.ndarray:
    """Angle references (rad), one row [phi, theta, psi] per time in ``t`` (s); see :data:`REFERENCES`."""
    t = numpy.asarray(t, dtype=float)
    deg = numpy.pi / 180
    phi_e, theta_e = equilibrium
    R = numpy.empty((t.size, 3))
    if kind == "square":
        s = numpy.where(numpy.sin(2 * numpy.pi * t / 10.0) >= 0, 1.0, -1.0)
        R[:, 0], R[:, 1], R[:, 2] = phi_e + 10 * deg * s, theta_e - 10 * deg * s, 40 * deg * s
    elif kind == "sine":
        w = 2 * numpy.pi * t / 10.0
        R[:, 0], R[:, 1], R[:, 2] = phi_e + 10 * deg * numpy.sin(w), theta_e + 10 * deg * numpy.cos(w), \
            40 * deg * numpy.sin(w)
    else:
        raise UnknownNameError(f"reference: expected one of {sorted(REFERENCES)}, got {kind!r}")
    return R

