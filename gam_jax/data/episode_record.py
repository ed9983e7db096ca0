"""Our episode records in ArrayRecord: one record per episode, read without TensorFlow.

The Grain backend (:mod:`gam_jax.data.grain_pipeline`) reads datasets in this format.
One record is one episode's **standard trajectory** (``gam_jax/data/rlds.py``'s module
docstring: the output of the registry entry's standardisation, raw units, frames still
encoded), packed with msgpack::

    {"format": 1,
     "image": [[ext, wrist] * T]   bytes; b"" = no frame,
     "depth": [[ext, wrist] * T]   uint16 PNG in mm; b"" = none,
     "intrinsics": array (T, 2, 3, 3) float32, "extrinsics": array (T, 2, 4, 4) float32,
     "proprio": array (T, 7) float32, "action": array (T, 7) float32,
     "language": bytes, "episode": bytes, "problem": bytes,
     "view_mask": array (2,) bool, "action_dim_mask": array (7,) bool}

where an array is ``{"dtype": str, "shape": [..], "data": bytes}`` (C order). A dataset
directory ``<root>/<name>/<version>/`` holds the shards
``<name>-<split>.array_record-XXXXX-of-NNNNN`` and ``gam_episodes.json`` (:class:`Info`:
per split the shard files, each episode's step count and whether it is unusable, and
the q01/q99 statistics of its actions and proprio).

Why our own records and not TFDS's ``file_format="array_record"``: TFDS does read an
RLDS dataset stored that way without TensorFlow (measured: ``tensorflow_datasets``
4.9.10, ``as_data_source`` on a nested ``steps`` dataset, ``tensorflow`` hidden from
the import system, every step decoded to NumPy). But the records would still be *raw*
episodes, and what turns a raw episode into our standard trajectory -- the registry's
per-dataset standardisation functions (~25 of them), the depth and camera keys, the
``has_depth`` flag -- is written in TensorFlow ops. Running it once, at conversion
time where TensorFlow is installed, keeps a single definition of every dataset's
mapping (the tf.data path's own) and leaves the reader needing only ``array_record``,
``msgpack`` and Pillow: no ``tensorflow_datasets`` (and its dependencies) on an
accelerator image, no decoding of frames a sample does not use (TFDS decodes every
image of a step it reads), and one read per episode instead of one per step.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from gam_jax.data.errors import DataError

FORMAT = 1
INFO_FILE = "gam_episodes.json"
ARRAYS = ("intrinsics", "extrinsics", "proprio", "action", "view_mask", "action_dim_mask")
FRAMES = ("image", "depth")
TEXT = ("language", "episode", "problem")


def _pack_array(x: np.ndarray) -> dict:
    x = np.ascontiguousarray(x)
    return {"dtype": x.dtype.str, "shape": list(x.shape), "data": x.tobytes()}


def _unpack_array(d: dict) -> np.ndarray:
    return np.frombuffer(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"])


def as_bytes(x) -> bytes:
    if isinstance(x, np.ndarray):
        x = x.item()
    return x.encode() if isinstance(x, str) else bytes(x)


def encode(traj: dict[str, Any]) -> bytes:
    """A standard trajectory (numpy dict, ``rlds.py`` layout) -> one record.

    ``image``/``depth`` are (T, 2) arrays or nested sequences of bytes; other keys as in
    the module docstring (``dataset_id`` is not stored: it is the mixture's to give).
    """
    T = int(np.asarray(traj["action"]).shape[0])
    out: dict[str, Any] = {"format": FORMAT}
    for k in FRAMES:
        rows = [[bytes(f) for f in row] for row in traj[k]]
        if len(rows) != T or any(len(r) != 2 for r in rows):
            raise ValueError(f"episode record: key {k!r} must be (T={T}, 2) encoded frames")
        out[k] = rows
    for k in ARRAYS:
        out[k] = _pack_array(np.asarray(traj[k]))
    for k in TEXT:
        out[k] = as_bytes(traj[k])
    return msgpack.packb(out, use_bin_type=True)


def decode(record: bytes, *, where: str = "episode record") -> dict[str, Any]:
    """One record -> the standard trajectory: arrays (read-only views of the record),
    ``image``/``depth`` as lists of T ``[external, wrist]`` byte pairs, text as bytes."""
    try:
        d = msgpack.unpackb(record, raw=False)
    except (ValueError, msgpack.UnpackException) as e:
        raise DataError(f"{where}: not a msgpack episode record ({e})") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        got = d.get("format") if isinstance(d, dict) else type(d).__name__
        raise DataError(f"{where}: episode record format {got!r}, this reader reads {FORMAT}")
    out: dict[str, Any] = {k: d[k] for k in FRAMES + TEXT}
    for k in ARRAYS:
        out[k] = _unpack_array(d[k])
    return out


@dataclasses.dataclass
class SplitInfo:
    """One split: shard file names (in order), per-episode steps and problem flags."""

    shards: list[str]
    shard_lengths: list[int]
    num_steps: list[int]
    problem: list[bool]
    stats: dict[str, Any] | None = None  # DatasetStats.to_dict() of the usable episodes

    @property
    def num_episodes(self) -> int:
        return len(self.num_steps)


@dataclasses.dataclass
class Info:
    """``gam_episodes.json``: what a reader needs without opening a shard."""

    name: str
    version: str
    image_keys: list[str | None]
    depth_keys: list[str | None]
    splits: dict[str, SplitInfo]
    source: dict[str, Any] = dataclasses.field(default_factory=dict)
    format: int = FORMAT

    @property
    def has_depth(self) -> bool:
        return any(k is not None for k in self.depth_keys)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self)) + "\n"

    @classmethod
    def read(cls, path: str | Path) -> Info:
        """Reads ``<path>/gam_episodes.json`` (``path`` a ``<name>/<version>`` dir)."""
        f = Path(path) / INFO_FILE
        if not f.is_file():
            raise DataError(
                f"no {INFO_FILE} in {path}: not an episode-record dataset (convert a TFRecord "
                "RLDS dataset with launch/convert_arrayrecord.py)"
            )
        try:
            d = json.loads(f.read_text())
            if d.get("format") != FORMAT:
                raise DataError(f"{f}: format {d.get('format')!r}, this reader reads {FORMAT}")
            d["splits"] = {k: SplitInfo(**v) for k, v in d["splits"].items()}
            return cls(**d)
        except (json.JSONDecodeError, TypeError, KeyError) as e:
            raise DataError(f"{f}: unreadable ({type(e).__name__}: {e})") from None


def dataset_dir(root: str | Path, name: str, version: str | None = None) -> Path:
    """``<root>/<name>/<version>`` of an episode-record dataset (highest version if None)."""
    base = Path(root).expanduser() / name
    if version is not None:
        return base / version
    found = [p for p in base.iterdir() if (p / INFO_FILE).is_file()] if base.is_dir() else []
    if not found:
        raise DataError(
            f"no <version>/{INFO_FILE} under {base} (root={root}); convert the dataset with "
            "launch/convert_arrayrecord.py",
            dataset=name,
        )

    def key(p: Path):
        return tuple(int(x) if x.isdigit() else -1 for x in p.name.split("."))

    return max(found, key=key)
