"""Streaming RLDS writer for the sim layout (:mod:`gam_jax.data.schema`).

Converters (MimicGen, RoboCasa365), the simulator's demo writer and the teacher depth
labelling job all write through this class. One call per episode, numpy in::

    from gam_jax.data.writer import RLDSWriter

    with RLDSWriter("/data/rlds", "mjx_pick_place", image_size=224) as w:
        for k in range(n):
            eid = f"episode_{k:06d}"
            if w.has_episode(eid):            # written before a crash: skip it
                continue
            w.add_episode(
                eid,
                {
                    "image_external": rgb_ext,    # uint8 (T, S, S, 3)
                    "image_wrist": rgb_wrist,     # uint8 (T, S, S, 3)
                    "depth_external": d_ext,      # float (T, S, S) metres, or uint16 mm
                    "depth_wrist": d_wrist,       #   (both optional: has_depth=False)
                    "intrinsics_external": K,     # (3, 3) or (T, 3, 3); optional
                    "extrinsics_external": c2w,   # (4, 4) or (T, 4, 4); optional
                    "intrinsics_wrist": K_w, "extrinsics_wrist": c2w_w,
                    "proprio": proprio,           # float (T, 7)
                    "action": action,             # float (T, 7)
                    # optional: "reward" (T,), "discount" (T,), "is_terminal" (T,)
                },
                language="put the red cube in the bowl",
                task="pick_place",
                source="mjx seed=3",
            )
    # -> /data/rlds/mjx_pick_place/1.0.0/{dataset_info.json, features.json,
    #     mjx_pick_place-train.tfrecord-00000-of-00004, ...}
    # read back with tfds.builder_from_directory(...).as_dataset(split="train")

Conventions the writer applies (schema.py has the full layout):

* Depth given as float is metres and becomes uint16 millimetres (rounded; non-finite,
  <= 0 or >= 65.535 m -> 0 = invalid). Depth given as uint16 is taken as millimetres.
  Shape (T, S, S) or (T, S, S, 1). Without depth the fields are zeros and
  ``episode_metadata/has_depth`` is False (the labelling job fills them in later).
* Missing intrinsics/extrinsics are stored as all-zero matrices, meaning "unknown".
* Images may also be given as a length-T sequence of already-encoded JPEG bytes (the
  labelling job copies images without re-encoding them).
* ``is_first``/``is_last`` are derived; ``reward`` defaults to 0, ``discount`` to 1,
  ``is_terminal`` to False.

Crash safety and resume: a shard is written to a hidden temporary file and renamed
into place when full, together with a small JSON sidecar listing its episodes.
Re-opening the same directory resumes: committed shards are kept, the partial one is
discarded, and :meth:`RLDSWriter.has_episode` tells the caller what to skip. Nothing
committed is ever rewritten. :meth:`RLDSWriter.close` (or leaving the ``with`` block
without an error) renames shards to TFDS' ``-XXXXX-of-NNNNN`` names and writes
``dataset_info.json``/``features.json``; an error inside the block commits the episodes
already added and leaves the dataset resumable. Several processes may write one
dataset when each uses :meth:`RLDSWriter.shard` with its own shard indices; one of them
finalises with ``finalize=True`` after all are done.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import hashlib
import io
import json
import logging
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.data import schema
from gam_jax.utils.files import write_text_atomic

log = logging.getLogger(__name__)

SPLIT_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_MAX_MM = 65535
JPEG_QUALITY = 95


def depth_to_mm(depth: np.ndarray, *, where: str = "depth") -> np.ndarray:
    """Metres (float, any shape) -> uint16 millimetres, 0 where invalid or out of range."""
    d = np.asarray(depth)
    if d.dtype == np.uint16:
        return d
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"{where}: depth must be float metres or uint16 mm, got {d.dtype}")
    # In float64 (the product of a float32 and 1000 is exact there), in place: the demo
    # writer converts every chunk of N worlds (1.7-2x the speed of the where-of-where form,
    # bench/demo_host.py).
    # NaN and +-inf fail both comparisons, so ``ok`` is also the finiteness check.
    m = d.astype(np.float64)
    m *= schema.DEPTH_SCALE
    ok = (m > 0) & (m < _MAX_MM - 0.5)
    np.rint(m, out=m)
    np.copyto(m, 0.0, where=~ok)
    return m.astype(np.uint16)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres -> float32 metres (0 stays 0 = invalid)."""
    return np.asarray(mm, np.float32) / np.float32(schema.DEPTH_SCALE)


@dataclass
class _Shard:
    """One committed or open shard of a split."""

    index: int
    num_examples: int = 0
    num_bytes: int = 0
    num_steps: int = 0
    episode_ids: list[str] = field(default_factory=list)


class RLDSWriter:
    """Writes sim-layout episodes to ``<root>/<name>/<version>/`` as TFRecord shards.

    Args:
      root: the data directory (``tfds`` ``data_dir``).
      name: dataset name (lowercase letters, digits, ``_``).
      version: ``"X.Y.Z"``.
      image_size: ``S``; every image and depth map must be ``S x S``.
      max_shard_bytes: a shard is committed once its serialized size passes this.
      max_episodes_per_shard: ... or once it holds this many episodes.
      overwrite: delete an existing (complete or partial) dataset first. Without it a
        partial dataset is resumed and a complete one is an error.
      description: stored in ``dataset_info.json``.
      progress: show a tqdm bar of episodes written.
      features: a ``tfds.features.FeaturesDict`` for datasets in another layout (a
        teacher-labelled copy of an OXE dataset); written with :meth:`add_example`.
        None: the sim layout at ``image_size``, written with :meth:`add_episode`.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        name: str,
        *,
        version: str = "1.0.0",
        image_size: int = 224,
        max_shard_bytes: int = 256 << 20,
        max_episodes_per_shard: int = 10_000,
        overwrite: bool = False,
        description: str = "",
        progress: bool = True,
        features: Any = None,
    ):
        if not re.fullmatch(r"[a-z][a-z0-9_]*", name):
            raise ValueError(f"RLDSWriter: name must match [a-z][a-z0-9_]*, got {name!r}")
        if not re.fullmatch(r"\d+\.\d+\.\d+", version):
            raise ValueError(f"RLDSWriter: version must be 'X.Y.Z', got {version!r}")
        if image_size <= 0:
            raise ValueError(f"RLDSWriter: image_size must be > 0, got {image_size}")
        if max_shard_bytes <= 0 or max_episodes_per_shard <= 0:
            raise ValueError("RLDSWriter: max_shard_bytes and max_episodes_per_shard must be > 0")
        self.name, self.version, self.image_size = name, version, image_size
        self.dir = Path(root) / name / version
        self.max_shard_bytes, self.max_episodes = max_shard_bytes, max_episodes_per_shard
        self.description = description
        self._sim = features is None
        self._features = schema.features(image_size) if self._sim else features
        from tensorflow_datasets.core import example_serializer

        self._serializer = example_serializer.ExampleSerializer(
            self._features.get_serialized_info()
        )
        if overwrite and self.dir.exists():
            self._clear()
        if (self.dir / "dataset_info.json").exists():
            raise FileExistsError(
                f"{self.dir}: a complete dataset is already there; pass overwrite=True "
                "(--overwrite) to rewrite it"
            )
        self.dir.mkdir(parents=True, exist_ok=True)
        self._check_layout_marker()
        self._committed: dict[str, dict[int, _Shard]] = {}
        self._done: dict[str, str] = {}  # episode id -> split
        self._load_committed()
        self._open: dict[str, tuple[_Shard, Any, Path]] = {}
        self._explicit: set[str] = set()  # splits written through shard()
        self._closed = False
        self.skipped = 0
        self._bar = None
        if progress:
            from tqdm.auto import tqdm

            self._bar = tqdm(desc=f"write {name}", unit="ep", initial=len(self._done))

    # ----------------------------------------------------------------- state

    def _shard_path(self, split: str, index: int) -> Path:
        return self.dir / f"{self.name}-{split}.tfrecord-{index:05d}"

    def _clear(self) -> None:
        for p in self.dir.iterdir():
            if p.name.startswith((f"{self.name}-", f".{self.name}-")) or p.name in (
                "dataset_info.json",
                "features.json",
                ".gam_writer.json",
            ):
                p.unlink()

    def _check_layout_marker(self) -> None:
        # A resumed run must write the same layout, or shards would mix image sizes.
        marker = self.dir / ".gam_writer.json"
        want: dict[str, Any] = {"name": self.name, "version": self.version}
        if self._sim:
            want["image_size"] = self.image_size
        else:
            blob = json.dumps(self._features.to_json(), sort_keys=True).encode()
            want["features_sha1"] = hashlib.sha1(blob).hexdigest()
        if marker.exists():
            got = json.loads(marker.read_text())
            if got != want:
                raise ValueError(
                    f"{self.dir}: partial dataset was written with {got}, now asked for "
                    f"{want}; pass overwrite=True to start again"
                )
        else:
            write_text_atomic(marker, json.dumps(want))

    def _load_committed(self) -> None:
        pat = re.compile(rf"^{re.escape(self.name)}-([a-z0-9_]+)\.tfrecord-(\d{{5}})\.json$")
        for p in sorted(self.dir.iterdir()):
            m = pat.match(p.name)
            if not m:
                continue
            split, index = m.group(1), int(m.group(2))
            if not self._shard_path(split, index).exists():
                raise FileNotFoundError(f"{p}: sidecar without its shard file")
            meta = json.loads(p.read_text())
            shard = _Shard(index=index, **meta)
            self._committed.setdefault(split, {})[index] = shard
            for eid in shard.episode_ids:
                self._done[eid] = split

    def refresh(self) -> None:
        """Re-reads the committed shards on disk (other processes may have added some)."""
        self._committed, self._done = {}, {}
        self._load_committed()

    def has_episode(self, episode_id: str) -> bool:
        """True if ``episode_id`` is already in a committed shard (skip it on resume)."""
        return episode_id in self._done

    @property
    def num_episodes(self) -> int:
        """Episodes committed or pending in open shards."""
        return len(self._done) + sum(s.num_examples for s, _, _ in self._open.values())

    def shard_done(self, split: str, index: int) -> bool:
        """True if shard ``index`` of ``split`` is committed (for :meth:`shard` users)."""
        return index in self._committed.get(split, {})

    # ----------------------------------------------------------------- writing

    def add_episode(
        self,
        episode_id: str,
        steps: Mapping[str, Any],
        *,
        language: str,
        task: str = "",
        source: str = "",
        split: str = "train",
        has_depth: bool | None = None,
    ) -> None:
        """Validates, encodes and appends one episode (see the module docstring for keys).

        Args:
          episode_id: unique within the dataset; an id already committed is skipped
            (counted in ``self.skipped``).
          steps: per-step arrays with a leading ``T`` axis.
          language: the instruction, repeated on every step.
          task, source: ``episode_metadata`` text.
          split: ``"train"``, ``"val"``, ...
          has_depth: defaults to whether depth arrays are given.
        """
        if not self._sim:
            raise RuntimeError(f"{self.dir}: add_episode writes the sim layout; use add_example")
        self._auto_add(
            split,
            episode_id,
            lambda: self._serialize(episode_id, steps, language, task, source, has_depth),
        )

    def add_example(
        self, episode_id: str, example: Mapping[str, Any], *, num_steps: int, split: str = "train"
    ) -> None:
        """Appends one episode given as the nested dict ``features.encode_example`` takes.

        For datasets written with custom ``features``; images may be encoded bytes.
        """
        self._auto_add(
            split, episode_id, lambda: (self._encode(episode_id, example), int(num_steps))
        )

    def _auto_add(self, split: str, episode_id: str, make) -> None:
        if self._closed:
            raise RuntimeError(f"{self.dir}: writer is closed")
        if split in self._explicit:
            raise RuntimeError(f"{self.dir}: split {split!r} is written through shard()")
        if not SPLIT_RE.match(split):
            raise ValueError(f"split must match [a-z][a-z0-9_]*, got {split!r}")
        if episode_id in self._done:
            self.skipped += 1
            return
        pending = self._open.get(split)
        if pending is not None and episode_id in pending[0].episode_ids:
            raise ValueError(f"{self.dir}: episode id {episode_id!r} given twice")
        record, n_steps = make()
        if pending is None:
            used = set(self._committed.get(split, {}))
            index = max(used) + 1 if used else 0
            pending = self._start_shard(split, index)
        self._append(split, pending, episode_id, record, n_steps)
        shard = pending[0]
        if shard.num_bytes >= self.max_shard_bytes or shard.num_examples >= self.max_episodes:
            self._commit(split)

    @contextlib.contextmanager
    def shard(self, split: str, index: int) -> Iterator[_ShardHandle]:
        """Writes shard ``index`` of ``split`` explicitly; committed when the block exits.

        For jobs that map input shards to output shards (teacher labelling) and for
        several processes writing one dataset: the shard is committed only if the block
        finishes without an error, so a crash redoes exactly that shard.
        """
        if split in self._open:
            raise RuntimeError(f"{self.dir}: split {split!r} has an open shard")
        if self.shard_done(split, index):
            raise FileExistsError(f"{self._shard_path(split, index)} is already committed")
        self._explicit.add(split)
        pending = self._start_shard(split, index)
        handle = _ShardHandle(self, split, pending)
        try:
            yield handle
        except BaseException:
            writer, tmp = pending[1], pending[2]
            writer.close()
            tmp.unlink(missing_ok=True)
            self._open.pop(split, None)
            raise
        self._commit(split)

    def _start_shard(self, split: str, index: int) -> tuple[_Shard, Any, Path]:
        from gam_jax.data.tf_setup import tf as tf_module

        tf = tf_module()  # GPUs hidden, start-up noise captured (quiet unless --verbose)

        tmp = self.dir / f".{self.name}-{split}.tfrecord-{index:05d}.tmp"
        pending = (_Shard(index=index), tf.io.TFRecordWriter(str(tmp)), tmp)
        self._open[split] = pending
        return pending

    def _append(self, split, pending, episode_id, record, n_steps) -> None:
        shard, writer, _ = pending
        writer.write(record)
        shard.num_examples += 1
        shard.num_bytes += len(record)
        shard.num_steps += n_steps
        shard.episode_ids.append(episode_id)
        if self._bar is not None:
            self._bar.update(1)

    def _commit(self, split: str) -> None:
        shard, writer, tmp = self._open.pop(split)
        writer.flush()
        writer.close()
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        final = self._shard_path(split, shard.index)
        tmp.replace(final)
        meta = {
            "num_examples": shard.num_examples,
            "num_bytes": shard.num_bytes,
            "num_steps": shard.num_steps,
            "episode_ids": shard.episode_ids,
        }
        write_text_atomic(final.with_name(final.name + ".json"), json.dumps(meta))
        self._committed.setdefault(split, {})[shard.index] = shard
        for eid in shard.episode_ids:
            self._done[eid] = split

    def _serialize(self, episode_id, steps, language, task, source, has_depth):
        if not self._sim:
            raise RuntimeError(f"{self.dir}: add_episode writes the sim layout; use add_example")
        where = f"{self.name} episode {episode_id!r}"
        example, n = _build_example(
            steps,
            image_size=self.image_size,
            language=language,
            meta={"episode_id": episode_id, "source": source, "task": task},
            has_depth=has_depth,
            where=where,
        )
        return self._encode(episode_id, example), n

    def _encode(self, episode_id: str, example) -> bytes:
        try:
            encoded = self._features.encode_example(example)
        except Exception as e:  # tfds' own message is long; name the episode first
            raise ValueError(
                f"{self.name} episode {episode_id!r}: could not encode ({type(e).__name__}: {e})"
            ) from e
        return self._serializer.serialize_example(encoded)

    # ----------------------------------------------------------------- closing

    def flush(self) -> None:
        """Commits the open auto-sharded shards (episodes so far survive a crash)."""
        for split in list(self._open):
            if split not in self._explicit:
                self._commit(split)

    def close(self, *, finalize: bool = True) -> dict[str, Any]:
        """Commits open shards and (with ``finalize``) writes the TFDS metadata.

        Returns a summary: episodes, steps and shards per split, bytes, skipped ids.
        """
        if not self._closed:
            self.flush()
            self._closed = True
            if self._bar is not None:
                self._bar.close()
        summary = self.summary()
        if finalize:
            self._finalize()
        return summary

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"dir": str(self.dir), "skipped": self.skipped, "splits": {}}
        for split, shards in sorted(self._committed.items()):
            out["splits"][split] = {
                "episodes": sum(s.num_examples for s in shards.values()),
                "steps": sum(s.num_steps for s in shards.values()),
                "shards": len(shards),
                "bytes": sum(s.num_bytes for s in shards.values()),
            }
        return out

    def _finalize(self) -> None:
        from gam_jax.data.tf_setup import tfds as tfds_module

        tfds = tfds_module()

        self.refresh()  # other processes may have committed shards since we started
        if not self._committed:
            raise ValueError(f"{self.dir}: no episodes were written; refusing an empty dataset")
        split_infos = []
        for split, shards in sorted(self._committed.items()):
            order = sorted(shards)
            n = len(order)
            for rank, index in enumerate(order):
                src = self._shard_path(split, index)
                dst = self.dir / f"{self.name}-{split}.tfrecord-{rank:05d}-of-{n:05d}"
                src.replace(dst)
            template = tfds.core.ShardedFileTemplate(
                data_dir=str(self.dir),
                template="{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
                dataset_name=self.name,
                split=split,
                filetype_suffix="tfrecord",
            )
            split_infos.append(
                tfds.core.SplitInfo(
                    name=split,
                    shard_lengths=[shards[i].num_examples for i in order],
                    num_bytes=sum(shards[i].num_bytes for i in order),
                    filename_template=template,
                )
            )
        ident = tfds.core.DatasetIdentity(
            name=self.name,
            version=tfds.core.Version(self.version),
            data_dir=str(self.dir),
            module_name="gam_jax.data.writer",
        )
        info = tfds.core.DatasetInfo(
            builder=ident,
            description=self.description or f"{self.name}: gam_jax sim-layout RLDS",
            features=self._features,
            disable_shuffling=True,
        )
        info.set_splits(tfds.core.SplitDict(split_infos))
        info.write_to_directory(str(self.dir))
        # Sidecars and the marker go last: until here a crash leaves a resumable state.
        for split, shards in self._committed.items():
            for index in shards:
                p = self._shard_path(split, index)
                p.with_name(p.name + ".json").unlink(missing_ok=True)
        for p in self.dir.glob(f".{self.name}-*.tmp"):
            log.warning("%s: removing a partial shard left by a crashed writer: %s", self.dir, p)
            p.unlink()
        (self.dir / ".gam_writer.json").unlink(missing_ok=True)

    def __enter__(self) -> RLDSWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close(finalize=True)
        else:
            # Keep what is complete; the caller re-runs to resume.
            try:
                self.flush()
            finally:
                for split in list(self._open):
                    _, writer, tmp = self._open.pop(split)
                    writer.close()
                    tmp.unlink(missing_ok=True)
                self._closed = True
                if self._bar is not None:
                    self._bar.close()


class _ShardHandle:
    """What :meth:`RLDSWriter.shard` yields: ``add_episode``/``add_example`` into one shard."""

    def __init__(self, writer: RLDSWriter, split: str, pending):
        self._w, self._split, self._pending = writer, split, pending

    def add_episode(
        self,
        episode_id: str,
        steps: Mapping[str, Any],
        *,
        language: str,
        task: str = "",
        source: str = "",
        has_depth: bool | None = None,
    ) -> None:
        """As :meth:`RLDSWriter.add_episode`, into this shard."""
        self._check(episode_id)
        record, n = self._w._serialize(episode_id, steps, language, task, source, has_depth)
        self._w._append(self._split, self._pending, episode_id, record, n)

    def add_example(self, episode_id: str, example: Mapping[str, Any], *, num_steps: int) -> None:
        """As :meth:`RLDSWriter.add_example`, into this shard."""
        self._check(episode_id)
        record = self._w._encode(episode_id, example)
        self._w._append(self._split, self._pending, episode_id, record, int(num_steps))

    def _check(self, episode_id: str) -> None:
        if episode_id in self._pending[0].episode_ids or self._w.has_episode(episode_id):
            raise ValueError(f"{self._w.dir}: episode id {episode_id!r} given twice")


def _per_step(x, T: int, shape: tuple[int, ...], key: str, where: str) -> np.ndarray:
    """(shape) or (T, *shape) -> float32 (T, *shape)."""
    a = np.asarray(x, dtype=np.float32)
    if a.shape == shape:
        a = np.broadcast_to(a, (T, *shape))
    if a.shape != (T, *shape):
        raise ValueError(
            f"{where}: key {key!r} has shape {a.shape}, expected {shape} or {(T, *shape)}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: key {key!r} has non-finite values")
    return a


def encode_jpeg(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """uint8 (S, S, 3) -> JPEG bytes (PIL/libjpeg, 4:2:0, as tf.io.encode_jpeg)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def encode_png16(mm: np.ndarray) -> bytes:
    """uint16 (S, S) or (S, S, 1) millimetres -> 16-bit grayscale PNG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    # Level 1: depth maps are smooth, higher levels cost 3x the time for ~10% size.
    Image.fromarray(np.ascontiguousarray(mm.reshape(mm.shape[:2]))).save(
        buf, format="PNG", compress_level=1
    )
    return buf.getvalue()


@functools.cache
def _encoder_pool() -> concurrent.futures.ThreadPoolExecutor:
    """Threads for the depth PNG encoder (PIL releases the GIL in zlib): an episode's
    depth maps encode in parallel (2.0x on this project's 2 cores for 1000 96 px maps),
    time the simulator otherwise waits in ``make_demos``. Not the JPEG encoder: PIL holds
    the GIL there, and the pool made it 1.6x slower."""
    return concurrent.futures.ThreadPoolExecutor(
        min(16, os.cpu_count() or 1), thread_name_prefix="encode"
    )


def _encode_all(fn, frames) -> list[bytes]:
    """``[fn(f) for f in frames]``, in order, on the encoder threads."""
    return list(_encoder_pool().map(fn, frames))


def _images(x, T: int, S: int, key: str, where: str) -> list[bytes]:
    """uint8 (T, S, S, 3) or T JPEG byte strings -> T JPEG byte strings."""
    if isinstance(x, list | tuple) or (isinstance(x, np.ndarray) and x.dtype == object):
        if len(x) != T:
            raise ValueError(f"{where}: key {key!r} has {len(x)} encoded frames, expected {T}")
        for i, b in enumerate(x):
            if not isinstance(b, bytes | np.bytes_) or not bytes(b[:2]) == b"\xff\xd8":
                raise ValueError(f"{where}: key {key!r} frame {i} is not JPEG bytes")
        return [bytes(b) for b in x]
    a = np.asarray(x)
    if a.dtype != np.uint8:
        raise ValueError(f"{where}: key {key!r} has dtype {a.dtype}, expected uint8")
    if a.shape != (T, S, S, 3):
        raise ValueError(f"{where}: key {key!r} has shape {a.shape}, expected {(T, S, S, 3)}")
    return [encode_jpeg(f) for f in a]


def _depths(x, T: int, S: int, key: str, where: str) -> list[bytes]:
    """float metres or uint16 mm, (T, S, S[, 1]) -> T 16-bit PNG byte strings."""
    a = np.asarray(x)
    if a.ndim == 3:
        a = a[..., None]
    if a.shape != (T, S, S, 1):
        raise ValueError(f"{where}: key {key!r} has shape {a.shape}, expected {(T, S, S)}")
    return _encode_all(encode_png16, depth_to_mm(a, where=f"{where}: key {key!r}"))


_KNOWN = {
    *(f"{k}_{v}" for v in schema.VIEWS for k in ("image", "depth", "intrinsics", "extrinsics")),
    "proprio",
    "action",
    "reward",
    "discount",
    "is_terminal",
}


def _build_example(
    steps: Mapping[str, Any],
    *,
    image_size: int,
    language: str,
    meta: dict[str, str],
    has_depth: bool | None,
    where: str,
) -> tuple[dict[str, Any], int]:
    """Flat per-step arrays -> the nested tfds example of one episode, and T."""
    unknown = sorted(set(steps) - _KNOWN)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid keys are {sorted(_KNOWN)}")
    for key in ("action", "proprio", *(f"image_{v}" for v in schema.VIEWS)):
        if key not in steps:
            raise ValueError(f"{where}: missing key {key!r}")
    action = np.asarray(steps["action"], np.float32)
    if action.ndim != 2 or action.shape[1] != 7:
        raise ValueError(f"{where}: key 'action' has shape {action.shape}, expected (T, 7)")
    T, S = action.shape[0], image_size
    if T == 0:
        raise ValueError(f"{where}: episode has no steps")
    action = _per_step(action, T, (7,), "action", where)
    proprio = _per_step(steps["proprio"], T, (7,), "proprio", where)
    depth_keys = [f"depth_{v}" for v in schema.VIEWS if f"depth_{v}" in steps]
    if depth_keys and len(depth_keys) != len(schema.VIEWS):
        raise ValueError(f"{where}: give depth for every view or none, got only {depth_keys}")
    if has_depth is None:
        has_depth = bool(depth_keys)
    if has_depth and not depth_keys:
        raise ValueError(f"{where}: has_depth=True but no depth arrays were given")
    obs: dict[str, Any] = {"proprio": proprio}
    zero_depth = [encode_png16(np.zeros((S, S), np.uint16))] * T
    for v in schema.VIEWS:
        obs[f"image_{v}"] = _images(steps[f"image_{v}"], T, S, f"image_{v}", where)
        dk = f"depth_{v}"
        obs[dk] = _depths(steps[dk], T, S, dk, where) if dk in steps else zero_depth
        for k, shape in (("intrinsics", (3, 3)), ("extrinsics", (4, 4))):
            key = f"{k}_{v}"
            obs[key] = (
                _per_step(steps[key], T, shape, key, where)
                if key in steps
                else np.zeros((T, *shape), np.float32)
            )
    reward = _per_step(steps.get("reward", 0.0), T, (), "reward", where)
    discount = _per_step(steps.get("discount", 1.0), T, (), "discount", where)
    term = np.asarray(steps.get("is_terminal", np.zeros(T, bool)))
    if term.shape != (T,):
        raise ValueError(f"{where}: key 'is_terminal' has shape {term.shape}, expected {(T,)}")
    if not isinstance(language, str):
        raise ValueError(f"{where}: language must be str, got {type(language).__name__}")
    step_list = []
    for t in range(T):
        step_list.append(
            {
                "observation": {k: a[t] for k, a in obs.items()},
                "action": action[t],
                "reward": reward[t],
                "discount": discount[t],
                "is_first": t == 0,
                "is_last": t == T - 1,
                "is_terminal": bool(term[t]),
                "language_instruction": language,
            }
        )
    example = {"steps": step_list, "episode_metadata": {**meta, "has_depth": bool(has_depth)}}
    return example, T
