"""benchmarks/coupled_stops.py runs and measures what it says (a small sample; the figures are in docs/safety.md)."""

import json

import numpy as np

from _helpers import load_benchmark


def _bench():
    return load_benchmark("coupled_stops")


def test_coupled_stops_benchmark_compares_the_model_with_the_flown_travel(tmp_path):
    bench = _bench()
    assert bench.main(["--draws", "2", "--sets", "0,2,7,9", "--seconds", "15", "--no-scope", "--out", str(tmp_path)]) == 0
    out = json.loads((tmp_path / "coupled_stops.json").read_text())
    assert (tmp_path / "coupled_stops.md").read_text().startswith("Setup: ")
    (row,) = out["rows"]
    assert row["failed"] == [0, 2, 7, 9] and row["draws"] == 2
    # with 0, 2, 7, 9 off every state is judged with the coupled-turn model (no clean turn)
    assert row["coupled"] == 2 and len(out["samples"]) == 2
    assert 0.15 < row["k_mps_per_radps"] < 0.2  # 8.33 N per N m about x or y, over 10 kg
    for s in out["samples"]:
        assert s["travel_m"] > 0 and s["model_push_m"] > s["model_m"] > 0
    ratios = [s["travel_m"] / s["model_m"] for s in out["samples"]]
    assert np.isclose(out["all"]["model"]["max"], max(ratios))


def test_the_certification_scope_counts_sets_with_a_coupled_turn_direction():
    bench = _bench()
    from qpmpc.builders import reference_vehicle

    (row,) = bench.certification_scope(reference_vehicle(), 0.15, counts=(2,))
    # every two-off set of the reference layout keeps a stop in every direction; most need a
    # coupled turn for some, and all of those are certifiable with the model as it is
    assert row["sets"] == 60 and 0 < row["coupled"] <= row["sets"]
    assert row["certifiable"] == row["coupled"] and row["certifiable_with_push"] <= row["certifiable"]
