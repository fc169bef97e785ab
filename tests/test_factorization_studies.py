"""The two studies of this area follow the study protocol and reproduce the thesis' claims."""

import json

import numpy as np

from studies import erpinv_factorizations, factorization_theory


def _strip_timing(rec):
    return {k: v for k, v in rec.items() if k != "timing"}


def test_factorization_theory_study_confirms_chapter_3():
    mod = factorization_theory
    cfg = mod.Config(cases=4, demands=6)
    specs = list(mod.tasks(cfg))
    assert len({s["id"] for s in specs}) == len(specs)
    records = [mod.run_task(s) for s in specs]
    json.dumps(records)
    assert _strip_timing(mod.run_task(specs[1])) == _strip_timing(records[1])  # deterministic
    out = mod.summarize(records, cfg)
    rows = out["tables"]["Invariance under input-matrix factorisation"]
    assert all(r["agrees"] for r in rows if r["thesis"] == "invariant" and r["cases"] > 0)
    assert set(out["figures"]) == {"fig3_1_theta", "fig3_2_phi_pi_factorization1", "fig3_3_phi_pi_factorization2"}
    example = records[0]
    assert np.isclose(example["ratio_1"], example["ratio_2"], rtol=1e-9)


def test_erpinv_study_reproduces_section_5_3():
    mod = erpinv_factorizations
    cfg = mod.Config(t_end=0.4)
    records = [mod.run_task(s) for s in mod.tasks(cfg)]
    json.dumps(records)
    by = {r["variant"]: r for r in records}
    x1, x2, x3 = (np.array(by[v]["x"]) for v in ("rpinv-f1", "rpinv-f2", "rpinv-f3"))
    assert np.abs(x1 - x2).max() < 1e-9  # (5.22): identical
    assert np.abs(x1 - x3).max() > 1e-2  # j < k: the factorisation matters
    er = by["erpinv"]
    err = np.array(er["desired"]) - np.array(er["achieved"])
    two_free = np.array(er["free"]) == 2
    assert two_free.any() and np.abs(err[two_free][:, :2]).max() < 1e-9
    assert er["mse"][0] < by["rpinv-f3"]["mse"][0] and er["mse"][1] < by["rpinv-f3"]["mse"][1]
    out = mod.summarize(records, cfg)
    assert len(out["figures"]) == 4 and out["tables"]
