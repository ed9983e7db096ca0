"""Sim-layout episodes written straight to episode records == the RLDS copy converted."""

import numpy as np
import pytest

from gam_jax.data import episode_record as er
from gam_jax.data.fixtures.images import scene
from gam_jax.data.sim_records import SimRecordWriter
from gam_jax.data.to_arrayrecord import convert
from gam_jax.data.writer import RLDSWriter

S = 24


def _steps(T: int, seed: int, depth: bool = True) -> dict:
    rng = np.random.default_rng(seed)
    out = {
        "image_external": np.stack([scene(S, S, seed, t) for t in range(T)]),
        "image_wrist": np.stack([scene(S, S, seed + 50, t) for t in range(T)]),
        "proprio": rng.normal(size=(T, 7)).astype(np.float32),
        "action": np.concatenate(
            [rng.normal(size=(T, 6)), rng.choice([-1.0, 1.0, 0.3], (T, 1))], -1
        ).astype(np.float32),
        "intrinsics_external": np.array([[20.0, 0, 12], [0, 20, 12], [0, 0, 1]], np.float32),
        "extrinsics_wrist": np.tile(np.eye(4, dtype=np.float32), (T, 1, 1)),
    }
    if depth:
        out["depth_external"] = rng.uniform(0.3, 2.0, (T, S, S)).astype(np.float32)
        out["depth_wrist"] = rng.uniform(0.1, 0.9, (T, S, S)).astype(np.float32)
    return out


EPISODES = [(f"episode_{k:03d}", T, k != 1) for k, T in enumerate((7, 11, 5))]


def _read(path):
    from array_record.python.array_record_module import ArrayRecordReader

    out = []
    for f in er.Info.read(path).splits["train"].shards:
        r = ArrayRecordReader(str(path / f))
        out += [er.decode(r.read([i])[0]) for i in range(r.num_records())]
    return out


def test_direct_records_equal_the_converted_rlds(tmp_path):
    kw = dict(task="pick", source="test")
    with RLDSWriter(tmp_path / "rlds", "gam_sim_direct", image_size=S, progress=False) as w:
        for eid, T, depth in EPISODES:
            w.add_episode(eid, _steps(T, T, depth), language=f"do {eid}", **kw)
    convert(tmp_path / "rlds/gam_sim_direct/1.0.0", tmp_path / "conv", progress=False)
    with SimRecordWriter(tmp_path / "direct", "gam_sim_direct", image_size=S) as w:
        for eid, T, depth in EPISODES:
            w.add_episode(eid, _steps(T, T, depth), language=f"do {eid}", **kw)
    a, b = (
        _read(tmp_path / "conv/gam_sim_direct/1.0.0"),
        _read(tmp_path / "direct/gam_sim_direct/1.0.0"),
    )
    assert len(a) == len(b) == 3
    for x, y in zip(a, b, strict=True):
        for k in er.ARRAYS:
            np.testing.assert_array_equal(y[k], x[k], err_msg=k)
        for k in er.FRAMES:
            assert y[k] == x[k], k
        assert y["language"] == x["language"] and y["problem"] == x["problem"] == b""
        # The tf.data path names an episode by its TFDS record id and episode_id.
        assert x["episode"].decode().endswith(f"(episode_id {y['episode'].decode()})")
    assert all(f == b"" for row in b[1]["depth"] for f in row)  # has_depth False
    assert np.isin(b[0]["action"][:, 6], np.float32([0.0, 0.3, 1.0])).all()  # -1 -> 0
    ia = er.Info.read(tmp_path / "conv/gam_sim_direct/1.0.0").splits["train"]
    ib = er.Info.read(tmp_path / "direct/gam_sim_direct/1.0.0").splits["train"]
    assert ia.stats["action"] == ib.stats["action"] and ia.num_steps == ib.num_steps


def test_direct_writer_resumes(tmp_path):
    w = SimRecordWriter(tmp_path, "gam_sim_r", image_size=S, episodes_per_shard=2)
    with pytest.raises(RuntimeError, match="crash"):
        with w:
            for eid, T, depth in EPISODES:
                w.add_episode(eid, _steps(T, T, depth), language="x")
            raise RuntimeError("crash")
    again = SimRecordWriter(tmp_path, "gam_sim_r", image_size=S, episodes_per_shard=2)
    assert all(again.has_episode(e) for e, _, _ in EPISODES)
    with again:
        for eid, T, depth in [*EPISODES, ("episode_009", 6, True)]:
            again.add_episode(eid, _steps(T, T, depth), language="x")
    assert again.skipped == 3
    info = er.Info.read(tmp_path / "gam_sim_r/1.0.0")
    assert info.splits["train"].shard_lengths == [2, 1, 1]
    assert info.splits["train"].num_steps == [7, 11, 5, 6]
    with pytest.raises(ValueError, match="episode_000.*has shape"):
        SimRecordWriter(tmp_path, "gam_sim_bad", image_size=S).add_episode(
            "episode_000", {**_steps(4, 0), "proprio": np.zeros((3, 7))}, language="x"
        )


def test_records_encoded_in_processes_are_the_writers_own(tmp_path):
    """make_demos' encode_workers: the frames encoded in spawned processes
    (``encode_episode``), then added in order, give the same shards as
    the writer encoding them itself; an id given twice is still refused."""
    from gam_jax.data.sim_records import encode_episode
    from gam_jax.utils.processes import spawn_pool

    kw = dict(task="pick", source="test")
    with SimRecordWriter(tmp_path / "own", "gam_sim_p", image_size=S, episodes_per_shard=2) as w:
        for eid, T, depth in EPISODES:
            w.add_episode(eid, _steps(T, T, depth), language=f"do {eid}", **kw)
    w = SimRecordWriter(tmp_path / "procs", "gam_sim_p", image_size=S, episodes_per_shard=2)
    with w, spawn_pool(2) as pool:
        futures = [
            (eid, pool.submit(encode_episode, w.name, w.image_size, eid, _steps(T, T, depth),
                              language=f"do {eid}", **kw))
            for eid, T, depth in EPISODES
        ]  # fmt: skip
        for eid, f in futures:
            w.add_trajectory(eid, f.result())
        with pytest.raises(ValueError, match="given twice"):
            w.add_trajectory("episode_002", futures[2][1].result())
    a, b = _read(tmp_path / "own/gam_sim_p/1.0.0"), _read(tmp_path / "procs/gam_sim_p/1.0.0")
    assert len(a) == len(b) == 3
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], np.ndarray):
                np.testing.assert_array_equal(y[k], x[k], err_msg=k)
            else:
                assert y[k] == x[k], k
