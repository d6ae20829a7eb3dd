"""benchmarks/slow_holds.py runs and measures what it says (a small sample; the figures are in docs/safety.md)."""

import json

import safety.fallback as fallback

from _helpers import load_benchmark


def _bench():
    return load_benchmark("slow_holds")


def test_slow_holds_benchmark_flies_both_variants_and_restores_the_setting(tmp_path):
    bench = _bench()
    before = fallback.MAX_HOLD_REBRAKES
    assert bench.main(["--states", "1", "--sets", "2,3,6,10", "--seconds", "40", "--out", str(tmp_path)]) == 0
    assert fallback.MAX_HOLD_REBRAKES == before  # the "without" variant does not leak
    out = json.loads((tmp_path / "slow_holds.json").read_text())
    assert (tmp_path / "slow_holds.md").read_text().startswith("Setup: ")
    (row,) = out["rows"]
    assert row["failed"] == [2, 3, 6, 10]
    assert row["without"]["rebrakes"] == 0  # with the rebrake off, none is made
    assert len(out["samples"]) == 2 and {s["variant"] for s in out["samples"]} == {"rebrake", "without"}
    for s in out["samples"]:
        assert 0.0 < s["end_mps"] <= s["last30_mps"] <= s["peak_mps"] and s["travel_m"] > 0.0
