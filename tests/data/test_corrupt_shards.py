"""A TFRecord shard cut short (60 % kept) or with 64 zeroed bytes: the statistics pass and
the training loader's own reading name dataset, file and record offset, or, with
``DataConfig.skip_corrupt``, leave out the rest of the shard with one warning."""

import dataclasses
import logging
import shutil
import struct

import pytest

from gam_jax.data import pipeline
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.errors import DataError
from gam_jax.data.loader import Loader
from gam_jax.data.window import WindowConfig

LENGTHS = (10, 12, 9, 11)


def _record_starts(data: bytes) -> list[int]:
    """Byte offsets of the records of a TFRecord file (length u64, crc u32, data, crc u32)."""
    starts, i = [], 0
    while i < len(data):
        starts.append(i)
        (n,) = struct.unpack("<Q", data[i : i + 8])
        i += 12 + n + 4
    return starts


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    """{kind: (data_dir, shard file, byte offset of the first unreadable record)}."""
    from gam_jax.data.fixtures import sim

    base = tmp_path_factory.mktemp("shards")
    sim.write(base / "good", "gam_sim", LENGTHS, size=32, seed=3)
    (shard,) = (base / "good" / "gam_sim" / "1.0.0").glob("*.tfrecord*")
    data = shard.read_bytes()
    starts = _record_starts(data)
    assert len(starts) == len(LENGTHS)
    out = {"good": (base / "good", shard, None)}
    for kind in ("truncated", "zeroed"):
        shutil.copytree(base / "good", base / kind)
        bad = base / kind / shard.relative_to(base / "good")
        at = int(0.6 * len(data)) if kind == "truncated" else len(data) // 2
        if kind == "truncated":
            bad.write_bytes(data[:at])
        else:
            bad.write_bytes(data[:at] + bytes(64) + data[at + 64 :])
        out[kind] = (base / kind, bad, max(s for s in starts if s <= at))
    return out


def _cfg(root, stats_dir, **kw) -> DataConfig:
    return DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir=str(root),
        stats_dir=str(stats_dir),
        window=WindowConfig(H=2, C=3),
        batch_size=4,
        shuffle_buffer=16,
        episode_buffer=2,
        **kw,
    )


def _check_error(e: DataError, shard, offset: int, kind: str) -> None:
    msg = str(e)
    assert e.dataset == "gam_sim" and msg.startswith("dataset 'gam_sim': ")
    assert f"shard {shard} is unreadable" in msg
    word = "truncated" if kind == "truncated" else "corrupted"
    # TensorFlow names the record's start (its header failed) or its data (start + 12).
    assert any(f"{word} record at byte offset {n} " in msg for n in (offset, offset + 12)), msg
    assert "copy it again" in msg and "--data.skip-corrupt" in msg


@pytest.mark.parametrize("kind", ["truncated", "zeroed"])
def test_statistics_pass(roots, tmp_path, kind, caplog):
    root, shard, offset = roots[kind]
    cfg = _cfg(root, tmp_path / "stats")
    with pytest.raises(DataError) as e:
        pipeline.open_sources(cfg, progress=False)
    _check_error(e.value, shard, offset, kind)

    with caplog.at_level(logging.WARNING):
        (src,) = pipeline.open_sources(dataclasses.replace(cfg, skip_corrupt=True), progress=False)
    # The episodes before the bad record are read; the rest of the shard is left out.
    assert 0 < src.stats.num_episodes < len(LENGTHS)
    warned = [r.getMessage() for r in caplog.records if str(shard) in r.getMessage()]
    assert len(warned) == 1 and "leaving out the rest" in warned[0], warned
    assert not list((tmp_path / "stats").glob("*.json"))  # not cached: repaired files hash alike


@pytest.mark.parametrize("kind", ["truncated", "zeroed"])
def test_training_loader(roots, tmp_path, kind, caplog):
    """The statistics come from elsewhere (a checkpoint, a cache): the loader itself meets
    the bad shard, in the endless training stream."""
    root, shard, offset = roots[kind]
    good = _cfg(roots["good"][0], tmp_path / "stats")
    stats = {s.name: s.stats for s in pipeline.open_sources(good, progress=False)}
    cfg = _cfg(root, tmp_path / "stats", train=True)
    loader = Loader(pipeline.build(cfg, stats_override=stats, progress=False))
    with pytest.raises(DataError) as e:
        for _ in range(50):
            next(loader)
    _check_error(e.value, shard, offset, kind)

    skip = dataclasses.replace(cfg, skip_corrupt=True)
    loader = Loader(pipeline.build(skip, stats_override=stats, progress=False))
    with caplog.at_level(logging.WARNING):
        batches = [next(loader) for _ in range(30)]  # several passes over the readable part
    assert all(len(b["dataset_id"]) == 4 for b in batches)
    warned = [r.getMessage() for r in caplog.records if str(shard) in r.getMessage()]
    assert len(warned) == 1, warned
    assert any(f"record at byte offset {n} " in warned[0] for n in (offset, offset + 12))
