"""RLDSWriter: round trip through tfds, depth precision, resume after a crash, bad input."""

import json

import numpy as np
import pytest

from gam_jax.data.writer import RLDSWriter, depth_to_mm, mm_to_depth

S = 16


def _steps(T, seed=0, depth=True):
    rng = np.random.default_rng(seed)
    out = {
        "image_external": rng.integers(0, 255, (T, S, S, 3), dtype=np.uint8),
        "image_wrist": np.full((T, S, S, 3), 77, np.uint8),
        "proprio": rng.normal(size=(T, 7)).astype(np.float32),
        "action": rng.normal(size=(T, 7)).astype(np.float32),
        "intrinsics_external": np.array([[20, 0, 8], [0, 20, 8], [0, 0, 1]], np.float32),
        "extrinsics_external": np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)),
    }
    if depth:
        out["depth_external"] = rng.uniform(0.05, 60.0, (T, S, S)).astype(np.float32)
        out["depth_wrist"] = np.full((T, S, S), 0.25, np.float32)
    return out


def test_depth_mm_round_trip_within_half_millimetre():
    d = np.random.default_rng(1).uniform(0.001, 65.0, (1000,))
    back = mm_to_depth(depth_to_mm(d))
    assert np.abs(back - d).max() <= 0.0005 + 1e-6
    bad = depth_to_mm(np.array([np.nan, -1.0, 0.0, 70.0, np.inf, 1.0]))
    np.testing.assert_array_equal(bad, [0, 0, 0, 0, 0, 1000])


def test_depth_mm_is_the_plain_formula_on_every_kind_of_value():
    """The in-place conversion gives what the definition gives, value for value: round to
    the nearest mm (half to even) inside (0, 65534.5) mm, 0 for the rest, NaN and inf."""
    rng = np.random.default_rng(2)
    d = rng.uniform(-1.0, 70.0, (4, 2, 16, 16)).astype(np.float32)
    d.flat[::97], d.flat[1::97], d.flat[2::97] = np.nan, np.inf, -np.inf
    d.flat[3::97] = np.float32(0.0025)  # 2.5 mm: half to even -> 2
    m = d.astype(np.float64) * 1000.0
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(m) & (m > 0) & (m < 65534.5)
    want = np.where(ok, np.rint(np.where(ok, m, 0.0)), 0).astype(np.uint16)
    np.testing.assert_array_equal(depth_to_mm(d), want)
    assert depth_to_mm(np.float32([0.0025]))[0] == 2


def test_round_trip_through_tfds(tmp_path, rlds_reader):
    with RLDSWriter(tmp_path, "toy", image_size=S, max_episodes_per_shard=2, progress=False) as w:
        for k, T in enumerate((3, 5, 4)):
            w.add_episode(
                f"ep{k}",
                _steps(T, seed=k, depth=k != 1),
                language=f"do {k}",
                task="t",
                source="unit",
            )
    summary = w.summary()
    assert summary["splits"]["train"] == {
        "episodes": 3,
        "steps": 12,
        "shards": 2,
        "bytes": summary["splits"]["train"]["bytes"],
    }
    files = sorted(p.name for p in (tmp_path / "toy/1.0.0").iterdir())
    assert files == [
        "dataset_info.json",
        "features.json",
        "toy-train.tfrecord-00000-of-00002",
        "toy-train.tfrecord-00001-of-00002",
    ]
    import tensorflow_datasets as tfds

    b = tfds.builder_from_directory(str(tmp_path / "toy/1.0.0"))
    assert b.info.splits["train"].num_examples == 3
    eps = rlds_reader(tmp_path / "toy/1.0.0")
    assert [e["meta"]["episode_id"].decode() for e in eps] == ["ep0", "ep1", "ep2"]
    assert [bool(e["meta"]["has_depth"]) for e in eps] == [True, False, True]
    e0 = eps[0]["steps"]
    ref = _steps(3, seed=0)
    np.testing.assert_allclose(e0["action"], ref["action"], rtol=0, atol=0)
    assert e0["is_first"].tolist() == [True, False, False]
    assert e0["is_last"].tolist() == [False, False, True]
    assert eps[0]["language"] == "do 0"
    assert np.abs(e0["image_wrist"].astype(int) - 77).max() <= 2  # JPEG q95 of a flat image
    np.testing.assert_array_equal(e0["intrinsics_external"][1], ref["intrinsics_external"])
    np.testing.assert_array_equal(e0["intrinsics_wrist"], 0)  # not given -> unknown
    err = np.abs(mm_to_depth(e0["depth_external"]) - ref["depth_external"])
    assert err.max() <= 0.0005 + 1e-6
    np.testing.assert_array_equal(e0["depth_wrist"], 250)
    np.testing.assert_array_equal(eps[1]["steps"]["depth_external"], 0)


def test_resume_after_crash_keeps_committed_and_redoes_partial(tmp_path, rlds_reader):
    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom):
        with RLDSWriter(
            tmp_path, "toy", image_size=S, max_episodes_per_shard=2, progress=False
        ) as w:
            for k in range(5):
                w.add_episode(f"ep{k}", _steps(2, seed=k), language="x")
            raise Boom()
    d = tmp_path / "toy/1.0.0"
    assert not (d / "dataset_info.json").exists()
    # Leaving the block on an error committed every episode added so far.
    w2 = RLDSWriter(tmp_path, "toy", image_size=S, max_episodes_per_shard=2, progress=False)
    assert [w2.has_episode(f"ep{k}") for k in range(6)] == [True] * 5 + [False]
    # A hard crash (no __exit__) leaves a temp shard: it is ignored and later removed.
    w2.add_episode("ep5", _steps(2, seed=5), language="x")
    assert list(d.glob(".toy-train*.tmp"))
    del w2
    with RLDSWriter(tmp_path, "toy", image_size=S, max_episodes_per_shard=2, progress=False) as w3:
        for k in range(7):
            w3.add_episode(f"ep{k}", _steps(2, seed=k), language="x")
    assert w3.skipped == 5
    assert not list(d.glob(".*.tmp")) and not list(d.glob("*.json.part"))
    eps = rlds_reader(d)
    assert sorted(e["meta"]["episode_id"].decode() for e in eps) == [f"ep{k}" for k in range(7)]
    with pytest.raises(FileExistsError, match="overwrite"):
        RLDSWriter(tmp_path, "toy", image_size=S, progress=False)
    # Different layout on a partial dataset is refused.
    (d / "dataset_info.json").unlink()
    (d / ".gam_writer.json").write_text(
        json.dumps({"name": "toy", "version": "1.0.0", "image_size": 8})
    )
    with pytest.raises(ValueError, match="image_size"):
        RLDSWriter(tmp_path, "toy", image_size=S, progress=False)


def test_explicit_shards_for_several_writers(tmp_path, rlds_reader):
    a = RLDSWriter(tmp_path, "par", image_size=S, progress=False)
    b = RLDSWriter(tmp_path, "par", image_size=S, progress=False)
    with b.shard("train", 1) as s:
        s.add_episode("b0", _steps(2, seed=1), language="b")
    with pytest.raises(ValueError, match="boom"):
        with a.shard("train", 0) as s:
            s.add_episode("a0", _steps(2, seed=0), language="a")
            raise ValueError("boom")
    assert not a.shard_done("train", 0)
    with a.shard("train", 0) as s:
        s.add_episode("a0", _steps(3, seed=0), language="a")
    b.close(finalize=False)
    a.close(finalize=True)  # sees b's shard on disk
    eps = rlds_reader(tmp_path / "par/1.0.0")
    assert [e["meta"]["episode_id"].decode() for e in eps] == ["a0", "b0"]
    assert [len(e["steps"]["action"]) for e in eps] == [3, 2]


def test_encoded_jpeg_pass_through(tmp_path):
    from gam_jax.data.writer import encode_jpeg

    st = _steps(2, depth=False)
    jpgs = [encode_jpeg(f) for f in st["image_wrist"]]
    st["image_wrist"] = jpgs
    with RLDSWriter(tmp_path, "pt", image_size=S, progress=False) as w:
        w.add_episode("e", st, language="x")
    import tensorflow_datasets as tfds

    ds = tfds.builder_from_directory(str(tmp_path / "pt/1.0.0")).as_dataset(
        split="train",
        decoders={"steps": {"observation": {"image_wrist": tfds.decode.SkipDecoding()}}},
    )
    got = [s["observation"]["image_wrist"].numpy() for s in next(iter(ds))["steps"]]
    assert got == jpgs


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: s.pop("action"), "missing key 'action'"),
        (lambda s: s.__setitem__("proprio", np.zeros((2, 6))), "'proprio' has shape"),
        (lambda s: s.__setitem__("image_external", np.zeros((2, S, S, 3), np.float32)), "dtype"),
        (lambda s: s.__setitem__("image_wrist", np.zeros((2, 8, 8, 3), np.uint8)), "image_wrist"),
        (lambda s: s.pop("depth_wrist"), "every view or none"),
        (lambda s: s.__setitem__("depth_external", np.zeros((2, S, S), np.int32)), "uint16 mm"),
        (lambda s: s.__setitem__("actions", 1), "unknown keys"),
        (lambda s: s.__setitem__("image_wrist", [b"notjpeg", b"x"]), "not JPEG"),
        (lambda s: s.__setitem__("proprio", np.full((2, 7), np.nan)), "non-finite"),
    ],
)
def test_bad_input_names_episode_and_key(tmp_path, edit, match):
    st = _steps(2)
    edit(st)
    w = RLDSWriter(tmp_path, "bad", image_size=S, progress=False)
    with pytest.raises(ValueError, match=match) as e:
        w.add_episode("episode_7", st, language="x")
    assert "bad episode 'episode_7'" in str(e.value)


def test_empty_dataset_is_refused(tmp_path):
    w = RLDSWriter(tmp_path, "empty", image_size=S, progress=False)
    with pytest.raises(ValueError, match="no episodes"):
        w.close()
