"""EPA on the general inequalities that MPC produces, and the size of the Table 6.7 random set's active sets."""

import numpy as np
import pytest

from problems.ca_sets import TABLE_6_7_G_SCALE, random_inequality_qp
from problems.hover import Hover, hover_mpc
from problems.hover_mpc import reference
from studies.hover_mpc import EPA_OPTIONS
from workbench.qp import solve_qp


@pytest.mark.parametrize("dpsi", [0.0, 0.06, -0.3])
def test_epa_with_the_study_options_solves_hover_mpc_qps_like_daqp(dpsi):
    hv = Hover(variant="small_angle")
    mpc = hover_mpc(3)
    x = hv.x_equilibrium + np.array([0.1, -0.05, 0.2, 0.0, 0.1, dpsi])
    R = reference("square", (np.arange(mpc.np) + 1) * mpc.Ts, hv.equilibrium)
    qp = mpc.qp(x, np.full(4, 2.25), R)
    ref = solve_qp(qp, "daqp")
    sol = solve_qp(qp, "epa", **EPA_OPTIONS)
    assert ref.status == "solved" and sol.status == "solved"
    assert np.max(qp.A_in @ sol.x - qp.b_in) <= 1e-8
    assert sol.objective <= ref.objective + 1e-7 * abs(ref.objective)


def active_constraints(qp) -> int:
    x = solve_qp(qp, "daqp").x
    return int(np.sum(qp.A_in @ x >= qp.b_in - 1e-7) + np.sum(np.abs(np.abs(x) - 1) < 1e-7))


def test_table_67_random_set_active_set_sizes():
    """The thesis' quadprog counts (9.3 iterations for Wu = I, one active-set change each) imply about
    ten active constraints; the default linear term makes hundreds active, the calibrated one a few."""
    rng = np.random.default_rng
    assert active_constraints(random_inequality_qp(rng(0), 500, 500)) > 300
    calibrated = [active_constraints(random_inequality_qp(rng(i), 500, 500, g_scale=TABLE_6_7_G_SCALE))
                  for i in range(2)]
    assert 1 <= min(calibrated) and max(calibrated) <= 30
