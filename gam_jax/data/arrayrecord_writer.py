"""Writes episode-record datasets (:mod:`gam_jax.data.episode_record`) to ArrayRecord.

One shard at a time, resumably, with the commit protocol of
:class:`gam_jax.data.writer.RLDSWriter` (whose helpers it uses): a shard is written to
a hidden temporary file and renamed into place when its block ends without an error,
with a JSON sidecar (episode ids, steps, problem flags) and an ``.npz`` sidecar of its
actions and proprio (for the statistics). Re-opening the directory keeps committed
shards and deletes a partial one, so a crash redoes exactly that shard::

    w = EpisodeRecordWriter(root, "bridge_dataset", version="1.0.0",
                            image_keys=["image_0", None], depth_keys=[None, None])
    for k in range(n_shards):
        if w.shard_done("train", k):
            continue
        with w.shard("train", k) as sh:
            for traj in trajectories_of_shard(k):   # rlds.py standard trajectories
                sh.add(episode_id, traj)
    w.finalize({"train": n_shards})   # -XXXXX-of-NNNNN names, gam_episodes.json

Writing needs no TensorFlow (``array_record`` and ``msgpack`` only).
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.data import episode_record as er
from gam_jax.data.stats import ArrayStats, DatasetStats
from gam_jax.data.writer import _Shard
from gam_jax.utils.files import write_text_atomic

log = logging.getLogger(__name__)

SPLIT_RE = re.compile(r"^[a-z][a-z0-9_]*$")
# One record per ArrayRecord chunk: random access to an episode reads only that episode.
OPTIONS = "group_size:1"


def _array_record_writer(path: Path):
    from array_record.python.array_record_module import ArrayRecordWriter

    return ArrayRecordWriter(str(path), OPTIONS)


class EpisodeRecordWriter:
    """Writes ``<root>/<name>/<version>/`` episode-record shards (module docstring).

    Args:
      root: the data directory of the episode-record datasets.
      name: dataset name (lowercase letters, digits, ``_``).
      version: ``"X.Y.Z"``.
      image_keys, depth_keys: the source's [external, wrist] observation keys (None:
        none), recorded in ``gam_episodes.json``.
      source: provenance stored in ``gam_episodes.json`` (source path, its statistics
        hash).
      overwrite: delete an existing dataset first; without it a complete dataset is an
        error and a partial one is resumed.
    """

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        version: str = "1.0.0",
        image_keys=(None, None),
        depth_keys=(None, None),
        source: Mapping[str, Any] | None = None,
        overwrite: bool = False,
    ):
        if not re.fullmatch(r"[a-z][a-z0-9_]*", name):
            raise ValueError(f"EpisodeRecordWriter: name must match [a-z][a-z0-9_]*, got {name!r}")
        if not re.fullmatch(r"\d+\.\d+\.\d+", version):
            raise ValueError(f"EpisodeRecordWriter: version must be 'X.Y.Z', got {version!r}")
        self.name, self.version = name, version
        self.image_keys, self.depth_keys = list(image_keys), list(depth_keys)
        self.source = dict(source or {})
        self.dir = Path(root) / name / version
        if overwrite and self.dir.exists():
            for p in self.dir.iterdir():
                if p.name.startswith((f"{name}-", f".{name}-")) or p.name == er.INFO_FILE:
                    p.unlink()
        if (self.dir / er.INFO_FILE).exists():
            raise FileExistsError(
                f"{self.dir}: a complete episode-record dataset is already there; pass "
                "overwrite=True (--overwrite) to rewrite it"
            )
        self.dir.mkdir(parents=True, exist_ok=True)
        for p in self.dir.glob(f".{name}-*.tmp"):
            log.warning("%s: removing a partly written shard (redone): %s", self.dir, p.name)
            p.unlink()

    def _path(self, split: str, index: int) -> Path:
        return self.dir / f"{self.name}-{split}.array_record-{index:05d}"

    def shard_done(self, split: str, index: int) -> bool:
        """True if shard ``index`` of ``split`` is committed (skip it on resume)."""
        p = self._path(split, index)
        return p.is_file() and p.with_name(p.name + ".json").is_file()

    def committed(self, split: str) -> dict[int, list[str]]:
        """{shard index: episode ids} of the committed shards of ``split``."""
        pat = re.compile(
            rf"^{re.escape(self.name)}-{re.escape(split)}\.array_record-(\d{{5}})\.json$"
        )
        out = {}
        for p in self.dir.iterdir():
            m = pat.match(p.name)
            if m and self.shard_done(split, int(m.group(1))):
                out[int(m.group(1))] = json.loads(p.read_text())["episode_ids"]
        return out

    @contextlib.contextmanager
    def shard(self, split: str, index: int) -> Iterator[_ShardHandle]:
        """Writes shard ``index`` of ``split``; committed when the block exits cleanly."""
        if not SPLIT_RE.match(split):
            raise ValueError(f"split must match [a-z][a-z0-9_]*, got {split!r}")
        if self.shard_done(split, index):
            raise FileExistsError(f"{self._path(split, index)} is already committed")
        final = self._path(split, index)
        tmp = self.dir / f".{final.name}.tmp"
        handle = _ShardHandle(_array_record_writer(tmp), f"{self.name} {split} shard {index}")
        try:
            yield handle
        except BaseException:
            handle.writer.close()
            tmp.unlink(missing_ok=True)
            raise
        handle.writer.close()
        tmp.replace(final)
        acts = np.concatenate(handle.actions) if handle.actions else np.zeros((0, 7), np.float32)
        props = np.concatenate(handle.proprio) if handle.proprio else np.zeros((0, 7), np.float32)
        np.savez(final.with_name(final.name + ".npz"), action=acts, proprio=props)
        # The JSON sidecar goes last: it is what marks the shard committed.
        write_text_atomic(final.with_name(final.name + ".json"), json.dumps(handle.meta()))

    def finalize(self, num_shards: Mapping[str, int]) -> er.Info:
        """Checks every shard of every split is committed, renames them to TFDS-style
        ``-XXXXX-of-NNNNN`` names and writes ``gam_episodes.json`` with statistics."""
        splits = {}
        for split, n in num_shards.items():
            missing = [k for k in range(n) if not self.shard_done(split, k)]
            if missing:
                raise ValueError(
                    f"{self.dir}: split {split!r} is missing shards {missing[:10]} of {n}; "
                    "run the conversion again to write them"
                )
            names, lengths, steps, problem, acts, props = [], [], [], [], [], []
            for k in range(n):
                p = self._path(split, k)
                meta = json.loads(p.with_name(p.name + ".json").read_text())
                side = np.load(p.with_name(p.name + ".npz"))
                acts.append(side["action"])
                props.append(side["proprio"])
                names.append(f"{p.name}-of-{n:05d}")
                lengths.append(meta["num_examples"])
                steps += meta["num_steps"]
                problem += meta["problem"]
            a, pr = np.concatenate(acts), np.concatenate(props)
            stats = None
            if len(a):
                stats = DatasetStats(
                    name=self.name,
                    action=ArrayStats.of(a),
                    proprio=ArrayStats.of(pr),
                    num_transitions=int(len(a)),
                    num_episodes=len(steps),
                    hash=str(self.source.get("stats_hash", "")),
                ).to_dict()
            splits[split] = er.SplitInfo(names, lengths, steps, problem, stats)
        info = er.Info(
            name=self.name,
            version=self.version,
            image_keys=self.image_keys,
            depth_keys=self.depth_keys,
            splits=splits,
            source=self.source,
        )
        for split, n in num_shards.items():
            for k in range(n):
                p = self._path(split, k)
                p.replace(p.with_name(f"{p.name}-of-{n:05d}"))
        write_text_atomic(self.dir / er.INFO_FILE, info.to_json())
        for split, n in num_shards.items():
            for k in range(n):
                p = self._path(split, k)
                for ext in (".json", ".npz"):
                    p.with_name(p.name + ext).unlink(missing_ok=True)
        return info


class _ShardHandle:
    """What :meth:`EpisodeRecordWriter.shard` yields: :meth:`add` one trajectory."""

    def __init__(self, writer, where: str):
        self.writer, self.where = writer, where
        self.shard = _Shard(index=0)
        self.problem: list[bool] = []
        self.steps: list[int] = []
        self.actions: list[np.ndarray] = []
        self.proprio: list[np.ndarray] = []

    def add(self, episode_id: str, traj: Mapping[str, Any]) -> None:
        """Appends one standard trajectory (``rlds.py`` layout, numpy)."""
        if episode_id in self.shard.episode_ids:
            raise ValueError(f"{self.where}: episode id {episode_id!r} given twice")
        try:
            record = er.encode(dict(traj))
        except (KeyError, ValueError) as e:
            raise ValueError(f"{self.where}: episode {episode_id!r}: {e}") from None
        self.writer.write(record)
        T = int(np.asarray(traj["action"]).shape[0])
        bad = bool(er.as_bytes(traj["problem"]))
        self.shard.num_examples += 1
        self.shard.num_bytes += len(record)
        self.shard.num_steps += T
        self.shard.episode_ids.append(episode_id)
        self.steps.append(T)
        self.problem.append(bad)
        if not bad:  # as stats.compute: an unusable episode must not poison the statistics
            self.actions.append(np.asarray(traj["action"], np.float32))
            self.proprio.append(np.asarray(traj["proprio"], np.float32))

    def meta(self) -> dict:
        return {
            "num_examples": self.shard.num_examples,
            "num_bytes": self.shard.num_bytes,
            "episode_ids": self.shard.episode_ids,
            "num_steps": self.steps,
            "problem": self.problem,
        }
