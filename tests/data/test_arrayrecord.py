"""Episode records in ArrayRecord: the converter keeps every trajectory, and resumes."""

import json

import numpy as np
import pytest

from gam_jax.data import episode_record as er
from gam_jax.data import registry, rlds
from gam_jax.data.to_arrayrecord import convert


def _records(path, split="train"):
    from array_record.python.array_record_module import ArrayRecordReader

    info = er.Info.read(path)
    out = []
    for f in info.splits[split].shards:
        r = ArrayRecordReader(str(path / f))
        out += [er.decode(r.read([i])[0]) for i in range(r.num_records())]
        r.close()
    return info, out


def _same_trajectory(got, want):
    for k in er.ARRAYS:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    for k in er.FRAMES:
        assert [list(r) for r in got[k]] == [[bytes(f) for f in r] for r in want[k]], k
    for k in er.TEXT:
        assert got[k] == want[k], k


@pytest.mark.parametrize("name", ["mimicgen_fix", "bridge_dataset"])
def test_records_hold_the_standard_trajectories(name, sim_root, bridge_dir, tmp_path):
    src = bridge_dir if name == "bridge_dataset" else sim_root[0] / name / "1.0.0"
    info = convert(src, tmp_path, name=name, episodes_per_shard=3, progress=False)
    path = tmp_path / name / src.name
    assert json.loads(info.to_json()) == json.loads(er.Info.read(path).to_json())
    opened = rlds.open_dataset(registry.get(name), src, "train")
    want = list(rlds.standardized_numpy(opened, "train"))
    _, got = _records(path)
    assert len(got) == len(want) == opened.num_episodes("train")
    for g, w in zip(got, want, strict=True):
        _same_trajectory(g, w)
    split = info.splits["train"]
    assert split.num_steps == [len(w["action"]) for w in want]
    assert split.shard_lengths == [3] * (len(want) // 3) + (
        [len(want) % 3] if len(want) % 3 else []
    )
    # Statistics: the tf.data path's numbers (same arrays, same ArrayStats.of).
    from gam_jax.data import stats

    ref = stats.compute(opened, "train", progress=False)
    assert stats.DatasetStats.from_dict(split.stats) == ref
    if name == "mimicgen_fix":
        assert info.has_depth
        # Episode 1 was written without depth: its frames are empty after has_depth.
        assert all(f == b"" for row in got[1]["depth"] for f in row)
        assert all(f.startswith(b"\x89PNG") for row in got[0]["depth"] for f in row)


def test_conversion_resumes(sim_root, tmp_path):
    src = sim_root[0] / "robocasa365_fix" / "1.0.0"
    ref = convert(src, tmp_path / "ref", episodes_per_shard=1, progress=False)
    out = tmp_path / "resumed"
    assert convert(src, out, episodes_per_shard=1, progress=False, stop_after_shards=1) is None
    d = out / "robocasa365_fix" / "1.0.0"
    done = sorted(p.name for p in d.iterdir() if p.name.endswith(".json"))
    assert done == ["robocasa365_fix-train.array_record-00000.json"]
    first = (d / "robocasa365_fix-train.array_record-00000").stat().st_mtime_ns
    # A crash inside shard 1 leaves a partial temporary file: it is redone, not kept.
    (d / ".robocasa365_fix-train.array_record-00001.tmp").write_bytes(b"partial")
    info = convert(src, out, episodes_per_shard=1, progress=False)
    assert not list(d.glob(".*.tmp"))
    assert (d / "robocasa365_fix-train.array_record-00000-of-00003").stat().st_mtime_ns == first
    assert info.splits == ref.splits
    _, a = _records(d)
    _, b = _records(tmp_path / "ref" / "robocasa365_fix" / "1.0.0")
    for x, y in zip(a, b, strict=True):
        _same_trajectory(x, y)
    with pytest.raises(FileExistsError, match="overwrite"):
        convert(src, out, episodes_per_shard=1, progress=False)


def test_bad_record_and_missing_info_are_named(tmp_path):
    with pytest.raises(er.DataError, match="msgpack episode record"):
        er.decode(b"\xc1 not msgpack", where="ds 'x' record 3")
    with pytest.raises(er.DataError, match="convert_arrayrecord"):
        er.Info.read(tmp_path)
