"""The ninv-vs-tinv study on a tiny configuration: protocol, records and summary."""

import json

import numpy as np

from studies import ninv_vs_tinv as study


def test_study_runs_and_summarises():
    config = study.Config(tests=2, k_values=(2, 3), m_max=4, repeats=1, tinv_maxiter=30, strong_max_evaluations=300,
                          grid=6)
    specs = list(study.tasks(config))
    assert len({s["id"] for s in specs}) == len(specs) == 2 + 2 * 2 + 1 * 2
    records = [study.run_task(s) for s in specs]
    json.dumps(records)                                    # JSON-serialisable
    again = study.run_task(specs[3])
    assert {k: v for k, v in again.items() if k != "timing"} == {k: v for k, v in records[3].items() if k != "timing"}
    summary = study.summarize(records, config)
    table = summary["tables"]["Table 4.1: NINV vs TINV (thesis-literal and strong), k = 2"]
    assert [row["m"] for row in table] == [3, 4]
    for row in table:
        for name in ("literal", "strong"):
            total = row[f"{name}: equal [%]"] + row[f"{name}: NINV better [%]"] + row[f"{name}: TINV better [%]"]
            assert np.isclose(total, 100.0)
    for record in records[2:]:
        assert record["ratio_refined"] >= record["ratio_ninv"]
        assert ("ratio_grid" in record) == (record["k"] == 2 and record["m"] == 3)
    overall = summary["tables"]["NINV >= TINV overall"]
    assert [row["baseline"] for row in overall] == ["TINV literal", "TINV strong", "best known (max of all computed)"]
    optimum = summary["tables"]["Is the optimum a vertex matrix?"]
    assert [(row["k"], row["m"]) for row in optimum] == [(2, 3), (2, 4), (3, 4)]
    examples = summary["tables"]["Examples of section 4.5"]
    assert examples[0]["Pn'"] == "[[5.0, -8.0, 8.0]]" and examples[0]["p NINV"] == 1.0
    assert set(summary["figures"]) == {"fig_4_10_example_1", "fig_4_11_example_2"}
    figure, rows = summary["figures"]["fig_4_11_example_2"]
    assert {row["set"] for row in rows} == {"Phi", "Pi1 (NINV)", "Pi2 (WPINV)"}
    pi1 = np.array([[row["v1"], row["v2"]] for row in rows if row["set"] == "Pi1 (NINV)"])
    np.testing.assert_allclose(np.abs(pi1).sum(1), 1.0, atol=1e-9)   # the normalised square (Fig. 4.3)


def test_grid_optimum_bounds_every_generalized_inverse():
    """k = 2, m = 3: the grid over all planes (polished) is >= NINV and both TINVs; in this case the
    optimum is no vertex matrix (NINV 0.7380 < 0.7634)."""
    rng = np.random.default_rng((0, 2, 3, 0))
    B, umax = rng.standard_normal((2, 3)), rng.uniform(0.5, 2.0, 3)
    best = study.grid_optimum_k2_m3(B, umax, 24)
    ninv = study.normalized_inverse(B, umax).volume_ratio
    assert best > ninv + 0.02
    for options in study.BASELINES.values():
        assert best >= study.tailored_inverse(B, umax, **options).volume_ratio - 1e-7
