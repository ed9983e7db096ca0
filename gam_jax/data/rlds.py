"""Reading RLDS datasets into standard trajectories (images still JPEG-encoded).

One standard trajectory (per episode, ``T`` steps, same structure for every dataset so
datasets can be mixed):

* ``image``: (T, 2) string, views [external, wrist], encoded frames; ``b""`` = none,
* ``depth``: (T, 2) string, uint16 PNG in millimetres; ``b""`` = none,
* ``intrinsics``: (T, 2, 3, 3) and ``extrinsics``: (T, 2, 4, 4) float32; zeros = unknown,
* ``proprio``: (T, 7) and ``action``: (T, 7) float32, raw units,
* ``language``: () string; ``view_mask``: (2,) bool; ``action_dim_mask``: (7,) bool,
* ``dataset_id``: () int32; ``episode``: () string naming the episode (TFDS record id);
  ``problem``: () string, empty unless the episode is unusable (see ``pipeline``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
from pathlib import Path
from typing import Any

from gam_jax.data.errors import DataError
from gam_jax.data.registry import DatasetEntry
from gam_jax.data.tf_setup import graph_fn, tf, tfds

log = logging.getLogger(__name__)

# Teacher labels beside an OXE camera <k> (launch/label_depth.py): depth_<k>, and
# camera parameters intrinsics_<k> / extrinsics_<k> when a labeller stores them.
DEPTH_PREFIX, K_PREFIX, E_PREFIX = "depth_", "intrinsics_", "extrinsics_"


def lookup(tree: Any, path: str):
    """``tree["a"]["b/c"]`` for path ``"a/b/c"`` when ``"b/c"`` is itself a key (RT-1)."""
    if path in tree:
        return tree[path]
    head, _, rest = path.partition("/")
    if not rest or head not in tree:
        raise KeyError(path)
    return lookup(tree[head], rest)


def has_path(tree: Any, path: str) -> bool:
    try:
        lookup(tree, path)
    except (KeyError, TypeError):
        return False
    return True


def _set_path(tree: dict, features: Any, path: str, value) -> None:
    """Sets ``value`` at ``path`` in ``tree`` using the key split ``features`` has."""
    if path in features:
        tree[path] = value
        return
    head, _, rest = path.partition("/")
    _set_path(tree.setdefault(head, {}), features[head], rest, value)


def dataset_dir(data_dir: str | Path, name: str, version: str | None = None) -> Path:
    """``<data_dir>/<name>/<version>``; without a version, the highest one present."""
    root = Path(data_dir) / name
    if not root.is_dir():
        raise DataError(f"no directory {root} (data_dir={data_dir})", dataset=name)
    if version is not None:
        path = root / version
        if not (path / "dataset_info.json").is_file():
            found = sorted(p.name for p in root.iterdir() if p.is_dir())
            raise DataError(f"no version {version!r} in {root} (found {found})", dataset=name)
        return path
    versions = [p for p in root.iterdir() if (p / "dataset_info.json").is_file()]
    if not versions:
        raise DataError(f"{root} holds no <version>/dataset_info.json", dataset=name)

    def key(p: Path):
        return tuple(int(x) if x.isdigit() else -1 for x in p.name.split("."))

    return max(versions, key=key)


@dataclasses.dataclass
class Opened:
    """A dataset opened for reading: its entry, TFDS builder and resolved keys."""

    entry: DatasetEntry
    path: Path
    builder: Any
    image_keys: tuple[str | None, str | None]
    depth_keys: tuple[str | None, str | None]
    camera_keys: tuple[tuple[str, str] | None, tuple[str, str] | None]
    has_depth_flag: bool

    @property
    def name(self) -> str:
        return self.entry.name

    @property
    def step_features(self):
        return self.builder.info.features["steps"].feature

    def num_episodes(self, split: str) -> int:
        """Episodes in ``split`` (slices like ``"train[:90%]"`` allowed)."""
        return int(self.builder.info.splits[split].num_examples)

    def fingerprint(self) -> str:
        """What the dataset's content hash depends on: its info and shard files."""
        info = json.loads((self.path / "dataset_info.json").read_text())
        info.pop("downloadSize", None)
        shards = sorted((p.name, p.stat().st_size) for p in self.path.glob("*.tfrecord*"))
        feats = (self.path / "features.json").read_text()
        return json.dumps([info, feats, shards], sort_keys=True)


def _dtype_name(feature) -> str:
    if isinstance(feature, tfds().features.Text):
        return "string"
    return tf().as_dtype(feature.np_dtype).name


def _check_required(entry: DatasetEntry, steps, path: Path) -> None:
    for key, shape, dtype in entry.required:
        try:
            feat = lookup(steps, key)
        except KeyError:
            obs = sorted(steps["observation"].keys()) if "observation" in steps else []
            raise DataError(
                f"missing in {path}/features.json; step keys {sorted(steps.keys())}, "
                f"observation keys {obs}",
                dataset=entry.name,
                key=f"steps/{key}",
            ) from None
        got = tuple(feat.shape)
        if shape is not None and got != tuple(shape):
            raise DataError(
                f"has shape {got} in {path}/features.json, the registry expects {tuple(shape)}",
                dataset=entry.name,
                key=f"steps/{key}",
            )
        if dtype is not None and _dtype_name(feat) != dtype:
            raise DataError(
                f"has dtype {_dtype_name(feat)} in {path}/features.json, the registry "
                f"expects {dtype}",
                dataset=entry.name,
                key=f"steps/{key}",
            )


def _image_key(entry: DatasetEntry, obs, key: str | None, what: str) -> str | None:
    if key is None:
        return None
    if key not in obs:
        raise DataError(
            f"{what} camera missing; observation keys are {sorted(obs.keys())}",
            dataset=entry.name,
            key=f"steps/observation/{key}",
        )
    if not isinstance(obs[key], tfds().features.Image):
        raise DataError(
            f"{what} camera is a {type(obs[key]).__name__}, expected an Image feature",
            dataset=entry.name,
            key=f"steps/observation/{key}",
        )
    return key


def open_dataset(entry: DatasetEntry, path: str | Path, split: str = "train") -> Opened:
    """Opens ``path`` (a ``<name>/<version>`` directory) and checks it against ``entry``."""
    path = Path(path)
    if not (path / "features.json").is_file():
        raise DataError(f"no features.json in {path}", dataset=entry.name)
    builder = tfds().builder_from_directory(str(path))
    feats = builder.info.features
    if "steps" not in feats:
        raise DataError(
            f"not an RLDS dataset: top-level keys {sorted(feats.keys())}",
            dataset=entry.name,
            key="steps",
        )
    steps = feats["steps"].feature
    _check_required(entry, steps, path)
    base = split.split("[")[0]
    if base not in builder.info.splits:
        raise DataError(
            f"no split {base!r} in {path} (splits: {sorted(builder.info.splits)})",
            dataset=entry.name,
        )
    try:
        n = builder.info.splits[split].num_examples
    except (ValueError, KeyError) as e:
        raise DataError(f"bad split {split!r} ({e})", dataset=entry.name) from None
    if n == 0:
        raise DataError(f"split {split!r} of {path} is empty (0 episodes)", dataset=entry.name)
    obs = steps["observation"] if "observation" in steps else {}
    ext = _image_key(entry, obs, entry.external_key, "external")
    wri = _image_key(entry, obs, entry.wrist_key, "wrist")
    if entry.depth_keys is not None:
        depth = tuple(
            _image_key(entry, obs, k, "depth") if k is not None else None for k in entry.depth_keys
        )
    else:  # teacher labels beside the camera: depth_<image key> when present
        depth = tuple(
            DEPTH_PREFIX + k if k is not None and DEPTH_PREFIX + k in obs else None
            for k in (ext, wri)
        )
        for k in depth:
            _image_key(entry, obs, k, "depth")
    if entry.camera_keys is not None:
        cams = entry.camera_keys
    else:
        cams = tuple(
            (K_PREFIX + k, E_PREFIX + k)
            if k is not None and K_PREFIX + k in obs and E_PREFIX + k in obs
            else None
            for k in (ext, wri)
        )
    for cam in cams:
        for k, shape in zip(cam or (), ((3, 3), (4, 4)), strict=False):
            if k not in obs or tuple(obs[k].shape) != shape:
                raise DataError(
                    f"camera parameters need shape {shape}",
                    dataset=entry.name,
                    key=f"steps/observation/{k}",
                )
    meta = feats["episode_metadata"] if "episode_metadata" in feats else {}
    return Opened(
        entry=entry,
        path=path,
        builder=builder,
        image_keys=(ext, wri),
        depth_keys=depth,
        camera_keys=cams,
        has_depth_flag="has_depth" in meta,
    )


def read_episodes(
    opened: Opened,
    split: str,
    *,
    process_index: int = 0,
    process_count: int = 1,
    shuffle_files: bool = False,
    seed: int = 0,
    deterministic: bool = True,
    skip_corrupt: bool = False,
):
    """Raw episodes of this process's part of ``split`` (steps undecoded, TFDS ids added).

    Each process reads a disjoint, near-equal slice of the split's episodes
    (``tfds.even_splits``), so every process sees every dataset. ``skip_corrupt``: the
    stream may go on after a corrupt shard's error (:class:`ShardErrors`), so TFDS's
    check of the episode count, which would fail for good after it, is off.
    """
    t = tf()
    n = opened.num_episodes(split)
    if process_count > n:
        raise DataError(
            f"split {split!r} has {n} episodes, fewer than the {process_count} processes "
            "that each need their own",
            dataset=opened.name,
        )
    part = tfds().even_splits(split, n=process_count)[process_index] if process_count > 1 else split
    options = t.data.Options()
    options.deterministic = deterministic
    read_config = tfds().ReadConfig(
        options=options,
        try_autocache=False,
        add_tfds_id=True,
        shuffle_seed=seed if shuffle_files else None,
        skip_prefetch=True,
        # Datasets written in order (disable_shuffling) may still be read shuffled.
        enable_ordering_guard=False,
        assert_cardinality=not skip_corrupt,
    )
    return opened.builder.as_dataset(
        split=part,
        decoders={"steps": tfds().decode.SkipDecoding()},
        shuffle_files=shuffle_files,
        read_config=read_config,
    )


def _decode_required(opened: Opened, raw_steps) -> dict:
    feats = opened.step_features
    out: dict = {}
    for key, _, _ in opened.entry.required:
        feature = lookup(feats, key)
        _set_path(out, feats, key, feature.decode_batch_example(lookup(raw_steps, key)))
    return out


def _zeros_like_frames(n, shape):
    t = tf()
    return t.zeros(t.concat([[n], shape], 0), t.float32)


def standardize_episode(opened: Opened, episode: dict, dataset_id: int) -> dict:
    """One raw episode -> the standard trajectory of the module docstring (TF ops)."""
    t = tf()
    entry = opened.entry
    raw = episode["steps"]
    meta = episode.get("episode_metadata", {})
    steps = _decode_required(opened, raw)
    try:
        out = entry.standardize(steps, meta)
    except KeyError as e:
        raise DataError(
            f"the standardisation function reads {e}, which is not in the entry's required keys",
            dataset=entry.name,
        ) from None
    action = t.ensure_shape(t.cast(out["action"], t.float32), [None, 7])
    proprio = t.ensure_shape(t.cast(out["proprio"], t.float32), [None, 7])
    n = t.shape(action)[0]
    n_raw = t.shape(lookup(raw, entry.required[0][0]))[0]
    obs = raw.get("observation", {})
    empty = t.fill([n_raw], "")

    def frames(keys):
        cols = [obs[k] if k is not None else empty for k in keys]
        return t.stack(cols, axis=1)[:n]

    depth = frames(opened.depth_keys)
    if opened.has_depth_flag:
        depth = t.where(t.cast(meta["has_depth"], t.bool), depth, t.fill(t.shape(depth), ""))
    cams_k, cams_e = [], []
    for cam in opened.camera_keys:
        if cam is None:
            cams_k.append(_zeros_like_frames(n_raw, [3, 3]))
            cams_e.append(_zeros_like_frames(n_raw, [4, 4]))
        else:
            cams_k.append(t.cast(obs[cam[0]], t.float32))
            cams_e.append(t.cast(obs[cam[1]], t.float32))
    language = t.reshape(out["language"], [-1])
    language = t.cond(t.size(language) > 0, lambda: language[0], lambda: t.constant(""))
    finite = t.reduce_all(t.math.is_finite(action)) & t.reduce_all(t.math.is_finite(proprio))
    problem = t.where(n == 0, "episode has no steps", "")
    problem = t.where(
        (n > 0) & ~finite, "non-finite values in the standardised 'action' or 'proprio'", problem
    )
    name = episode["tfds_id"]
    if "episode_id" in meta and meta["episode_id"].dtype == t.string:
        name = t.strings.join([name, " (episode_id ", meta["episode_id"], ")"])
    elif "file_path" in meta:
        name = t.strings.join([name, " (", meta["file_path"], ")"])
    return {
        "image": frames(opened.image_keys),
        "depth": depth,
        "intrinsics": t.stack(cams_k, axis=1)[:n],
        "extrinsics": t.stack(cams_e, axis=1)[:n],
        "proprio": proprio,
        "action": action,
        "language": language,
        "view_mask": t.constant([k is not None for k in opened.image_keys]),
        "action_dim_mask": t.constant(entry.action_dim_mask),
        "dataset_id": t.constant(dataset_id, t.int32),
        "episode": name,
        "problem": problem,
    }


def standardized_numpy(opened: Opened, split: str = "train"):
    """Iterator of standard trajectories as numpy dicts, raw units (for tools and tests)."""
    ds = read_episodes(opened, split).map(graph_fn(lambda ep: standardize_episode(opened, ep, 0)))
    return ds.as_numpy_iterator()


# --- corrupt shards -------------------------------------------------------------------
# TensorFlow's DataLossError names neither the dataset nor the file ("truncated record at
# 66083"); the file is found by reading the candidate shards again, record framing only.
_RECORD_AT = re.compile(r"(truncated|corrupted) record at (\d+)")


def shard_files(opened: Opened, split: str = "train") -> list[Path]:
    """The TFRecord files of ``split`` (its base split: slices read from the same files)."""
    info = opened.builder.info.splits[split.split("[")[0]]
    return [Path(str(p)) for p in info.filepaths]


def unreadable_record(path: str | Path) -> str | None:
    """``"truncated record at N"`` / ``"corrupted record at N"`` (N: the byte offset of the
    record TensorFlow cannot read) for the first bad record of a TFRecord file, or None."""
    t = tf()
    try:
        t.data.TFRecordDataset(str(path)).reduce(t.constant(0, t.int64), lambda n, _: n + 1)
    except t.errors.DataLossError as e:
        m = _RECORD_AT.search(e.message)
        return m.group(0) if m else e.message.splitlines()[0]
    return None


class ShardErrors:
    """Turns TensorFlow's errors of reading a corrupt shard into a :class:`DataError` naming
    the dataset, the file and the record's byte offset, or, with ``skip``, into one warning
    per file after which reading goes on (the rest of that shard is left out).

    ``handle(err)`` returns when the caller should read on; otherwise it raises.
    """

    def __init__(self, opened: list[Opened], split: str, *, skip: bool):
        self.opened, self.split, self.skip = opened, split, skip
        self.found: dict[str, tuple[str, Path]] = {}  # TF's "… record at N" -> (dataset, file)
        self._warned: set[Path] = set()

    def _scan(self, where: str | None) -> None:
        offset = int(_RECORD_AT.search(where).group(2)) if where else 0
        known = {f for _, f in self.found.values()}
        for o in self.opened:
            for f in shard_files(o, self.split):
                if f in known or f.stat().st_size < offset:  # N lies inside the file
                    continue
                bad = unreadable_record(f)
                if bad is not None:
                    self.found[bad] = (o.name, f)
                    if bad == where:
                        return

    @staticmethod
    def describe(path: Path, where: str) -> str:
        at = where.replace(" at ", " at byte offset ")
        return f"shard {path} is unreadable: {at} (the file is cut short or corrupt)"

    def handle(self, err: Exception) -> None:
        m = _RECORD_AT.search(err.message)
        where = m.group(0) if m else None
        if where not in self.found:
            before = set(self.found)
            self._scan(where)
            new = [w for w in self.found if w not in before]
            if where is None and new:  # a message without the offset: the shard found
                where = new[0]
        if where not in self.found:
            names = [o.name for o in self.opened]
            raise DataError(
                f"TensorFlow could not read a record ({err.message.splitlines()[0].strip()}) "
                f"of one of the datasets {names}, and no shard of theirs fails on its own "
                "now; check the storage, copy the data again"
            ) from None
        name, path = self.found[where]
        what = self.describe(path, where)
        if not self.skip:
            raise DataError(
                f"{what}; copy it again from its source (or rerun the conversion), or set "
                "DataConfig.skip_corrupt (launch/pretrain.py --data.skip-corrupt, "
                "launch/data_stats.py --cfg.skip-corrupt) to leave out the rest of the shard "
                "with a warning",
                dataset=name,
            ) from None
        if path not in self._warned:
            self._warned.add(path)
            log.warning("dataset %r: %s; skip_corrupt: leaving out the rest of it", name, what)

    def errors(self) -> type[Exception]:
        """The exception type :meth:`handle` takes."""
        return tf().errors.DataLossError
