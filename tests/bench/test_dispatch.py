"""bench/dispatch.py: one point per argument count, rewritten after each, the sum checked."""

import json

from bench import dispatch


def test_points_by_argument_count(tmp_path):
    out = tmp_path / "d.json"
    assert dispatch.main(["--leaves", "1,50", "--calls", "5", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert [p["arrays"] for p in rec["points"]] == [1, 50]
    for p in rec["points"]:
        assert p["calls"] == 5
        assert 0 < p["blocking_median_ms"] <= p["blocking_p90_ms"]
        assert p["pipelined_mean_ms"] > 0
    assert rec["platform"] == "cpu"


def test_measure_checks_the_result():
    p = dispatch.measure(7, 3)  # 0 + 1 + ... + 6 = 21, checked inside
    assert p["arrays"] == 7 and p["compile_s"] >= 0
