"""bench/sim_determinism.py's comparison counts what differs (no simulator here)."""

import numpy as np

from bench.sim_determinism import compare


def _run(success, length):
    return {
        "success": np.asarray(success, bool),
        "length": np.asarray(length, np.int32),
        "task": np.zeros(len(success), np.int32),
    }


def test_compare_counts_outcomes_and_lengths():
    a = _run([1, 1, 0, 1], [50, 60, 160, 70])
    same = compare([a, _run([1, 1, 0, 1], [50, 60, 160, 70])])
    assert same["identical"] and same["differ_success"] == [0] and same["differ_length"] == [0]
    got = compare([a, _run([1, 0, 0, 1], [50, 160, 160, 72])])
    assert not got["identical"]
    assert got["differ_success"] == [1] and got["differ_length"] == [2]
    assert got["max_length_diff"] == [100]
    assert [e["episode"] for e in got["differing"][0]] == [1, 3]
    assert got["differing"][0][0]["success"] == [True, False]
