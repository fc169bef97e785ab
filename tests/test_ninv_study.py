"""The ninv-vs-tinv study on a tiny configuration: protocol, records and summary."""

import json

import numpy as np

from studies import ninv_vs_tinv as study


def test_study_runs_and_summarises():
    config = study.Config(tests=2, k_values=(2, 3), m_max=4, repeats=1, tinv_maxiter=30)
    specs = list(study.tasks(config))
    assert len({s["id"] for s in specs}) == len(specs) == 2 + 2 * 2 + 1 * 2
    records = [study.run_task(s) for s in specs]
    json.dumps(records)                                    # JSON-serialisable
    again = study.run_task(specs[3])
    assert {k: v for k, v in again.items() if k != "timing"} == {k: v for k, v in records[3].items() if k != "timing"}
    summary = study.summarize(records, config)
    table = summary["tables"]["Table 4.1: NINV vs TINV, k = 2"]
    assert [row["m"] for row in table] == [3, 4]
    for row in table:
        assert np.isclose(row["equal [%]"] + row["NINV better [%]"] + row["TINV better [%]"], 100.0)
    examples = summary["tables"]["Examples of section 4.5"]
    assert examples[0]["Pn'"] == "[[5.0, -8.0, 8.0]]" and examples[0]["p NINV"] == 1.0
    assert set(summary["figures"]) == {"fig_4_10_example_1", "fig_4_11_example_2"}
    figure, rows = summary["figures"]["fig_4_11_example_2"]
    assert {row["set"] for row in rows} == {"Phi", "Pi1 (NINV)", "Pi2 (WPINV)"}
    pi1 = np.array([[row["v1"], row["v2"]] for row in rows if row["set"] == "Pi1 (NINV)"])
    np.testing.assert_allclose(np.abs(pi1).sum(1), 1.0, atol=1e-9)   # the normalised square (Fig. 4.3)
