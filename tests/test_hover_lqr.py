"""Study hover-lqr (section 8.4): protocol, zero steady-state error on the linear plant, LQR of the hover."""

import json

import numpy as np
import pytest

from problems.hover import Hover
from studies import hover_lqr
from workbench.lqr import lqr


def test_hover_lqr_design_stabilises_and_tracks():
    hv = Hover()
    A, B, C = hv.linearize_at_equilibrium(1.5)
    d = lqr(A, B, np.diag([100, 100, 50, 0, 0, 0]), np.eye(4), C=C)   # (8.60)
    assert np.all(d.poles.real < 0)
    np.testing.assert_allclose(d.L @ d.V, np.eye(3), atol=1e-10)
    # pure common-mode (thrust) input does not move the linearised angles: 1 is in the nullspace (D.2)
    np.testing.assert_allclose(B @ np.ones(4), 0, atol=1e-14)


@pytest.fixture(scope="module")
def records():
    cfg = hover_lqr.Config(t_end=12.0, runs=[["linear", "steps"], ["nonlinear", "steps"]])
    specs = list(hover_lqr.tasks(cfg))
    return cfg, specs, [hover_lqr.run_task(s) for s in specs]


def test_protocol_and_serialisable(records):
    cfg, specs, recs = records
    assert hover_lqr.NAME == "hover-lqr"
    assert [s["id"] for s in specs] == ["linear-steps", "nonlinear-steps"]
    json.dumps(specs), json.dumps(recs)
    again = hover_lqr.run_task(specs[0])
    assert {k: v for k, v in again.items() if k != "timing"} == {k: v for k, v in recs[0].items() if k != "timing"}
    out = hover_lqr.summarize(recs, cfg)
    (rows,) = out["tables"].values()
    assert len(rows) == 2 and len(out["figures"]) == 2


def test_linear_plant_has_no_steady_state_error_nonlinear_has(records):
    _, _, (lin, nonlin) = records
    assert np.abs(lin["final_error_deg"][:2]).max() < 1e-3          # Fig 8.20
    assert np.abs(nonlin["final_error_deg"][:2]).max() > 1e-2       # Fig 8.22
    assert lin["saturated_fraction"] == 0.0


def test_bad_run_name():
    with pytest.raises(ValueError, match="unknown plant/scenario"):
        list(hover_lqr.tasks(hover_lqr.Config(runs=[["linear", "zigzag"]])))
