"""Study hover-faults at a tiny size: protocol, variants, fault bookkeeping."""

import json

import pytest

from studies import hover_faults as study


@pytest.fixture(scope="module")
def run():
    cfg = study.Config(t_end=0.4, fault_time=0.2, methods=["TA", "WLS"], faults=[[2, 0.0]])
    specs = list(study.tasks(cfg))
    return cfg, specs, [study.run_task(s) for s in specs]


def test_protocol_and_variants(run):
    cfg, specs, records = run
    assert study.NAME == "hover-faults"
    assert [s["id"] for s in specs] == ["TA-rotor2-0-unaware", "WLS-rotor2-0-unaware", "WLS-rotor2-0-scaled",
                                        "WLS-rotor2-0-bounds"]
    json.dumps(specs), json.dumps(records)
    for rec in records:
        assert rec["before"]["samples"] == 200 and rec["after"]["samples"] == 200
        assert rec["non_finite_voltages"] == 0 and isinstance(rec["held"], bool)
    rows = study.summarize(records, cfg)["tables"]["Rotor faults: tracking before and after"]
    assert len(rows) == 4 and rows[0]["fault"] == "rotor 2 at 0 %"


def test_bounds_variant_only_for_a_failed_rotor():
    specs = list(study.tasks(study.Config(methods=["WLS"], faults=[[1, 0.5]])))
    assert [s["variant"] for s in specs] == ["unaware", "scaled"]


def test_bad_config():
    with pytest.raises(ValueError, match="fault_time"):
        list(study.tasks(study.Config(fault_time=5.0, t_end=3.0)))
    with pytest.raises(ValueError, match="faults"):
        list(study.tasks(study.Config(faults=[[5, 0.5]])))

