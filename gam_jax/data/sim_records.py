"""Sim-layout episodes straight to episode records in ArrayRecord, without TensorFlow.

For machines that generate demonstrations but have no TensorFlow (our GPU device):
the same per-step arrays :meth:`gam_jax.data.writer.RLDSWriter.add_episode` takes go
through the same validation and encoding (``writer._build_example``: JPEG frames,
uint16 PNG depth, zero cameras when unknown), then through the numpy form of the sim
registry entry's standardisation (``registry/sim.py``: gripper command clipped to
[0, 1] = close; proprio as stored; the instruction of step 0), giving the standard
trajectory that converting the RLDS copy would give (``tests/data/test_sim_records.py``
checks it against :func:`gam_jax.data.to_arrayrecord.convert`)::

    with SimRecordWriter("/data/gam_arrayrecord", "gam_sim", image_size=224) as w:
        if not w.has_episode(eid):
            w.add_episode(eid, steps, language="put the red cube in the bowl", task="pick")

Episodes are committed a shard at a time (``episodes_per_shard``); re-opening the
directory resumes (committed episodes are skipped, the open shard's are redone).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.data import schema
from gam_jax.data.arrayrecord_writer import EpisodeRecordWriter
from gam_jax.data.writer import _build_example

IMAGE_KEYS = tuple(f"image_{v}" for v in schema.VIEWS)
DEPTH_KEYS = tuple(f"depth_{v}" for v in schema.VIEWS)


def sim_trajectory(
    episode_id: str,
    steps: Mapping[str, Any],
    *,
    image_size: int,
    language: str,
    task: str = "",
    source: str = "",
    has_depth: bool | None = None,
    where: str = "episode",
) -> dict[str, Any]:
    """Sim-layout per-step arrays (``writer.py``'s keys, leading ``T``) -> the standard
    trajectory (``rlds.py``): image/depth (T, 2) encoded frames, intrinsics (T, 2, 3, 3),
    extrinsics (T, 2, 4, 4), proprio / action (T, 7) float32 raw units, text."""
    meta = {"episode_id": episode_id, "source": source, "task": task}
    example, T = _build_example(
        steps,
        image_size=image_size,
        language=language,
        meta=meta,
        has_depth=has_depth,
        where=where,
    )
    obs = [s["observation"] for s in example["steps"]]
    depth_on = example["episode_metadata"]["has_depth"]

    def per_view(key: str) -> np.ndarray:
        return np.stack([[o[f"{key}_{v}"] for v in schema.VIEWS] for o in obs]).astype(np.float32)

    a = np.stack([s["action"] for s in example["steps"]]).astype(np.float32)
    # registry/sim.py's sim_layout: robosuite's gripper command (-1 open, +1 close) clipped.
    action = np.concatenate([a[:, :6], np.clip(a[:, 6:7], 0.0, 1.0)], axis=-1)
    return {
        "image": [[o[k] for k in IMAGE_KEYS] for o in obs],
        "depth": [[o[k] if depth_on else b"" for k in DEPTH_KEYS] for o in obs],
        "intrinsics": per_view("intrinsics"),
        "extrinsics": per_view("extrinsics"),
        "proprio": np.stack([o["proprio"] for o in obs]).astype(np.float32),
        "action": action.astype(np.float32),
        "language": language.encode(),
        "view_mask": np.ones(2, bool),
        "action_dim_mask": np.ones(7, bool),
        "episode": episode_id.encode(),
        "problem": b"",
    }


def encode_episode(
    name: str, image_size: int, episode_id: str, steps: Mapping[str, Any], **kw
) -> dict[str, Any]:
    """:func:`sim_trajectory` of episode ``episode_id`` of dataset ``name``, as
    :meth:`SimRecordWriter.add_episode` encodes it (PNG / JPEG, ~0.2 s an episode at 96
    px): a module-level function, so a process pool can run it
    (:meth:`SimRecordWriter.add_trajectory` then adds its result)."""
    where = f"{name} episode {episode_id!r}"
    return sim_trajectory(episode_id, steps, image_size=image_size, where=where, **kw)


class SimRecordWriter:
    """Writes sim-layout episodes to ``<root>/<name>/<version>/`` episode records.

    Args:
      root, name, version: where (``name`` a sim family: ``gam_sim[_*]``, ...).
      image_size: ``S`` of every frame.
      episodes_per_shard: episodes per committed shard (the unit of resume).
      overwrite: delete an existing dataset first.
    """

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        version: str = "1.0.0",
        image_size: int = 224,
        episodes_per_shard: int = 64,
        overwrite: bool = False,
    ):
        if episodes_per_shard < 1:
            raise ValueError(f"episodes_per_shard must be >= 1, got {episodes_per_shard}")
        self.name, self.image_size, self.per_shard = name, image_size, episodes_per_shard
        self._w = EpisodeRecordWriter(
            root,
            name,
            version=version,
            image_keys=IMAGE_KEYS,
            depth_keys=DEPTH_KEYS,
            source={"writer": "gam_jax.data.sim_records", "image_size": image_size},
            overwrite=overwrite,
        )
        self.dir = self._w.dir
        committed = self._w.committed("train")
        if sorted(committed) != list(range(len(committed))):
            raise ValueError(f"{self.dir}: committed shards {sorted(committed)} are not 0..n-1")
        self._done = {e for ids in committed.values() for e in ids}
        self._next = len(committed)
        self._pending: list[tuple[str, dict]] = []
        self.skipped = 0

    def has_episode(self, episode_id: str) -> bool:
        """True if ``episode_id`` is committed or pending."""
        return episode_id in self._done or any(e == episode_id for e, _ in self._pending)

    def add_episode(self, episode_id: str, steps: Mapping[str, Any], **kw) -> None:
        """As ``RLDSWriter.add_episode`` (``language``, ``task``, ``source``, ``has_depth``)."""
        if not self._skip(episode_id):
            self._add(
                episode_id, encode_episode(self.name, self.image_size, episode_id, steps, **kw)
            )

    def add_trajectory(self, episode_id: str, traj: dict) -> None:
        """Adds an episode :func:`encode_episode` encoded (elsewhere, e.g. in a process)."""
        if not self._skip(episode_id):
            self._add(episode_id, traj)

    def _add(self, episode_id: str, traj: dict) -> None:
        self._pending.append((episode_id, traj))
        if len(self._pending) >= self.per_shard:
            self.flush()

    def _skip(self, episode_id: str) -> bool:
        """True for an episode already committed (a resumed run); an id given twice in this
        run is an error."""
        if episode_id in self._done:
            self.skipped += 1
            return True
        if any(e == episode_id for e, _ in self._pending):
            raise ValueError(f"{self.dir}: episode id {episode_id!r} given twice")
        return False

    def flush(self) -> None:
        """Commits the pending episodes as the next shard."""
        if not self._pending:
            return
        with self._w.shard("train", self._next) as sh:
            for eid, traj in self._pending:
                sh.add(eid, traj)
        self._next += 1
        self._done.update(e for e, _ in self._pending)
        self._pending = []

    def close(self):
        """Commits what is pending and writes ``gam_episodes.json``; returns its Info."""
        self.flush()
        if self._next == 0:
            raise ValueError(f"{self.dir}: no episodes were written; refusing an empty dataset")
        return self._w.finalize({"train": self._next})

    def __enter__(self) -> SimRecordWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # keep what is complete; a re-run resumes
            self.flush()
