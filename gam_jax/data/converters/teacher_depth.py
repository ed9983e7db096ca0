"""Teacher depth: label a dataset's frames with the frozen DA3 depth head.

Reads an RLDS dataset shard by shard, runs ``DA3.forward`` over the chosen cameras'
frames in fixed-size batches sharded over the local accelerators, and writes a copy of
the dataset with depth fields filled (uint16 PNG, value = 1000 x DA3 depth, the sim
layout's millimetre encoding; 0 = invalid):

* sim layout (our converters' and simulator's output): ``depth_external`` and
  ``depth_wrist`` of episodes with ``has_depth == False`` are filled and ``has_depth``
  set; episodes that already have simulator depth are copied unchanged.
* any other RLDS layout (OXE): every labelled ``observation/<image>`` gets a new
  ``observation/depth_<image>`` feature of the image's size; all other features and the
  encoded images are copied byte for byte.

Output shard ``i`` holds exactly the episodes of input shard ``i``; a shard is committed
atomically when done, so a crashed or pre-empted job resumes at the first missing
shard. With several JAX processes each takes the shards ``i % process_count ==
process_index``; process 0 finalises once every shard is there.

Scale: DA3's any-view presets predict depth up to an unknown per-call scale (metric only
for metric checkpoints); frames labelled in one call share it. ``frames_per_call``
consecutive frames of all labelled cameras go through one call, so choose it >= the
pipeline's window (H + 1 anchors) when the loss needs one scale per sample. The run's
settings are saved as ``teacher_depth.json`` next to the data.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

SIM_PAIRS = (("image_external", "depth_external"), ("image_wrist", "depth_wrist"))
INFO_FILE = "teacher_depth.json"


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    """Teacher-labelling settings.

    Attributes:
      model: DA3 preset (``da3-small`` .. ``da3-giant``).
      checkpoint: weights (file, directory or hub id) for ``gam_jax.weights.da3.load_da3``.
      random_init: use random weights instead of a checkpoint (tests and smoke runs only;
        the labels are then meaningless, and the info file says so).
      images: observation image keys to label; empty = the sim layout's two views, or
        every 3-channel image of the observation for other layouts.
      process_res: DA3 input side; images are resized so the longer side is this (a
        multiple of 14, the patch size) and depth is resized back to the image size.
      batch_size: calls per forward (rounded up to a multiple of the device count).
      frames_per_call: consecutive frames labelled jointly (one shared scale).
      min_confidence: depth with DA3 confidence below this is written as 0 (invalid).
      relabel: also label sim-layout episodes that already have depth.
      dtype: DA3 compute dtype (``float32`` or ``bfloat16``).
      splits: splits to label (empty: all).
    """

    model: str = "da3-giant"
    checkpoint: str | None = None
    random_init: bool = False
    images: tuple[str, ...] = ()
    process_res: int = 504
    batch_size: int = 8
    frames_per_call: int = 1
    min_confidence: float | None = None
    relabel: bool = False
    dtype: str = "bfloat16"
    splits: tuple[str, ...] = ()

    def __post_init__(self):
        if (self.checkpoint is None) == (not self.random_init):
            raise ValueError("give exactly one of checkpoint=... and random_init=True")
        if self.process_res <= 0 or self.process_res % 14:
            raise ValueError(
                f"process_res must be a positive multiple of 14, got {self.process_res}"
            )
        if self.batch_size <= 0:
            raise ValueError(f"batch_size must be > 0, got {self.batch_size}")
        if self.frames_per_call <= 0:
            raise ValueError(f"frames_per_call must be > 0, got {self.frames_per_call}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"dtype must be 'float32' or 'bfloat16', got {self.dtype!r}")


def _hide_accelerators_from_tf():
    # TensorFlow only reads files here; it must not take GPU memory from JAX.
    import tensorflow as tf

    try:
        tf.config.set_visible_devices([], "GPU")
    except (RuntimeError, ValueError):
        pass  # already initialised by the caller
    return tf


# --------------------------------------------------------------------------- features


def is_sim_layout(features) -> bool:
    try:
        obs = features["steps"].feature["observation"]
        meta = features["episode_metadata"]
    except (KeyError, AttributeError, TypeError):
        return False
    return all(k in obs for pair in SIM_PAIRS for k in pair) and "has_depth" in meta


def label_targets(features, images: Sequence[str]) -> list[tuple[str, str]]:
    """``[(image key, depth key)]`` inside ``steps/observation``."""
    import tensorflow_datasets as tfds

    obs = features["steps"].feature["observation"]
    if is_sim_layout(features):
        pairs = [p for p in SIM_PAIRS if not images or p[0] in images]
        extra = sorted(set(images) - {p[0] for p in SIM_PAIRS})
        if extra:
            raise ValueError(f"sim layout labels only {[p[0] for p in SIM_PAIRS]}, got {extra}")
        return pairs
    keys = list(images) or [
        k
        for k, f in obs.items()
        if isinstance(f, tfds.features.Image) and f.shape[-1] == 3 and f.np_dtype == np.uint8
    ]
    for k in keys:
        if k not in obs:
            raise ValueError(f"no image 'steps/observation/{k}'; have {sorted(obs.keys())}")
        f = obs[k]
        if not isinstance(f, tfds.features.Image) or f.shape[-1] != 3:
            raise ValueError(f"'steps/observation/{k}' is {f!r}, not an RGB image")
        if f.shape[0] is None or f.shape[1] is None:
            raise ValueError(f"'steps/observation/{k}' has no fixed size ({f.shape})")
    if not keys:
        raise ValueError("no RGB images in steps/observation to label")
    return [(k, f"depth_{k}") for k in keys]


def with_depth_features(features, targets: Sequence[tuple[str, str]]):
    """``features`` with a uint16 PNG depth Image per target (unchanged if present)."""
    import tensorflow_datasets as tfds

    f = tfds.features
    step = dict(features["steps"].feature.items())
    obs = dict(step["observation"].items())
    for img, dk in targets:
        if dk not in obs:
            h, w = obs[img].shape[:2]
            obs[dk] = f.Image(
                shape=(h, w, 1),
                dtype=np.uint16,
                encoding_format="png",
                doc=f"DA3 teacher depth of {img}: 1000 x depth, 0 = invalid",
            )
    step["observation"] = f.FeaturesDict(obs)
    top = {k: v for k, v in features.items() if k != "steps"}
    return f.FeaturesDict({**top, "steps": f.Dataset(f.FeaturesDict(step))})


def _skip_images(feature) -> Any:
    """Decoders that keep every Image feature encoded (bytes pass through)."""
    import tensorflow_datasets as tfds

    if isinstance(feature, tfds.features.Image):
        return tfds.decode.SkipDecoding()
    if isinstance(feature, tfds.features.Dataset | tfds.features.Sequence):
        return _skip_images(feature.feature)
    if isinstance(feature, tfds.features.FeaturesDict):
        out = {k: _skip_images(v) for k, v in feature.items()}
        return {k: v for k, v in out.items() if v is not None} or None
    return None


# --------------------------------------------------------------------------- the model


class DepthTeacher:
    """DA3 depth on batches of clips, jitted once, sharded over the local devices.

    ``__call__(clips)`` takes uint8 (N, L, H, W, 3) (N clips of L views) and returns
    float32 depth (N, L, H, W) and confidence (N, L, H, W) at the input size.
    """

    def __init__(self, cfg: LabelConfig, params=None):
        import jax

        from gam_jax.models.da3 import DA3, get_config

        self.cfg = cfg
        self.da3 = DA3(get_config(cfg.model, dtype=cfg.dtype))
        if params is None:
            if cfg.random_init:
                log.warning("teacher depth with RANDOM DA3 weights: labels are meaningless")
                params = self.da3.init(jax.random.key(0))
            else:
                from gam_jax.weights.da3 import load_da3

                params, _ = load_da3(cfg.checkpoint, config=cfg.model, dtype=cfg.dtype)
        devices = jax.local_devices()
        self.mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
        rep = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec())
        self.params = jax.device_put(params, rep)
        n = len(devices)
        self.batch = -(-cfg.batch_size // n) * n
        self._fns: dict[tuple, Any] = {}
        self.calls = 0

    def _fn(self, shape):
        import jax
        import jax.numpy as jnp

        if shape not in self._fns:
            _, L, H, W, _ = shape
            s = self.cfg.process_res / max(H, W)
            h, w = (max(14, int(round(x * s / 14)) * 14) for x in (H, W))
            da3, B = self.da3, self.batch

            def run(params, x):
                x = x.astype(jnp.float32) / 255.0
                if (h, w) != (H, W):
                    x = jax.image.resize(x, (B, L, h, w, 3), "linear")
                out = da3.forward(params, x)
                d, c = out.depth, out.depth_conf
                if (h, w) != (H, W):
                    d = jax.image.resize(d, (B, L, H, W), "linear")
                    c = jax.image.resize(c, (B, L, H, W), "linear")
                return d.astype(jnp.float32), c.astype(jnp.float32)

            shard = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("batch"))
            self._fns[shape] = (
                jax.jit(run, in_shardings=(None, shard), out_shardings=shard),
                shard,
            )
        return self._fns[shape]

    def __call__(self, clips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import jax

        clips = np.asarray(clips)
        N = len(clips)
        B = self.batch
        fn, shard = self._fn((B, *clips.shape[1:]))
        depth = np.empty(clips.shape[:4], np.float32)
        conf = np.empty(clips.shape[:4], np.float32)
        for i in range(0, N, B):
            x = clips[i : i + B]
            n = len(x)
            if n < B:  # fixed batch: one compilation; padding rows are discarded
                x = np.concatenate([x, np.repeat(x[-1:], B - n, 0)])
            d, c = fn(self.params, jax.device_put(x, shard))
            depth[i : i + n], conf[i : i + n] = np.asarray(d)[:n], np.asarray(c)[:n]
            self.calls += 1
        return depth, conf


# --------------------------------------------------------------------------- labelling


def _decode_rgb(data: bytes, where: str) -> np.ndarray:
    # TensorFlow's decoder, as the training pipeline's: the teacher sees the same pixels.
    tf = _hide_accelerators_from_tf()
    try:
        return tf.io.decode_image(data, channels=3, expand_animations=False).numpy()
    except tf.errors.InvalidArgumentError as e:
        raise ValueError(f"{where}: cannot decode image ({e.message})") from None


def label_episode(
    steps: list[dict], targets, teacher: DepthTeacher, cfg: LabelConfig, where: str
) -> None:
    """Adds PNG depth bytes for every target to each step's observation, in place."""
    from gam_jax.data.writer import depth_to_mm, encode_png16

    T, V = len(steps), len(targets)
    if T == 0:
        return
    frames = np.stack(
        [
            np.stack(
                [
                    _decode_rgb(s["observation"][img], f"{where} step {t} key {img!r}")
                    for img, _ in targets
                ]
            )
            for t, s in enumerate(steps)
        ]
    )  # (T, V, H, W, 3)
    L = cfg.frames_per_call
    n_clips = -(-T // L)
    pad = n_clips * L - T
    if pad:
        frames = np.concatenate([frames, np.repeat(frames[-1:], pad, 0)])
    clips = frames.reshape(n_clips, L * V, *frames.shape[2:])
    depth, conf = teacher(clips)
    depth = depth.reshape(n_clips * L, V, *depth.shape[2:])[:T]
    conf = conf.reshape(n_clips * L, V, *conf.shape[2:])[:T]
    if cfg.min_confidence is not None:
        depth = np.where(conf >= cfg.min_confidence, depth, 0.0)
    mm = depth_to_mm(depth)
    for t, s in enumerate(steps):
        for v, (_, dk) in enumerate(targets):
            s["observation"][dk] = encode_png16(mm[t, v])


def _episode_id(ex: Mapping, split: str, shard: int, k: int) -> str:
    eid = ex.get("episode_metadata", {}).get("episode_id")
    if isinstance(eid, bytes):
        return eid.decode()
    if isinstance(eid, str):
        return eid
    return f"{split}/{shard:05d}/{k:06d}"  # OXE ids are not unique across files


def _shard_files(builder, split: str) -> list[Path]:
    files = [Path(str(p)) for p in builder.info.splits[split].filepaths]
    missing = [str(p) for p in files if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{builder.data_dir}: shard files missing: {missing}")
    return files


def iter_shard(features, path: Path, decoders) -> Iterator[dict]:
    """Examples of one TFRecord shard, images still encoded, as plain Python data."""
    tf = _hide_accelerators_from_tf()
    try:
        for raw in tf.data.TFRecordDataset(str(path)).as_numpy_iterator():
            ex = features.deserialize_example_np(raw, decoders=decoders)
            ex["steps"] = [ex["steps"][i] for i in range(len(ex["steps"]))]
            yield ex
    except tf.errors.DataLossError as e:
        raise ValueError(f"{path}: corrupt TFRecord shard ({e.message})") from None


def label_dataset(
    src: str | Path,
    out_root: str | Path,
    cfg: LabelConfig,
    *,
    name: str | None = None,
    teacher: DepthTeacher | None = None,
    overwrite: bool = False,
    progress: bool = True,
    process_index: int | None = None,
    process_count: int | None = None,
    wait_timeout_s: float = 3600.0,
) -> dict[str, Any]:
    """Writes ``<out_root>/<name or src name>/<src version>/`` with teacher depth.

    Returns a summary: shards labelled / already done per split, episodes labelled and
    copied, frames labelled, DA3 batches run, seconds.
    """
    import jax
    from tqdm.auto import tqdm

    _hide_accelerators_from_tf()
    import tensorflow_datasets as tfds

    from gam_jax.data.writer import RLDSWriter
    from gam_jax.utils.files import write_text_atomic

    src = Path(src)
    try:
        builder = tfds.builder_from_directory(str(src))
    except Exception as e:  # tfds raises several types for a bad directory
        raise ValueError(f"{src}: not a TFDS dataset directory ({e})") from None
    features = builder.info.features
    sim = is_sim_layout(features)
    targets = label_targets(features, cfg.images)
    out_features = features if sim else with_depth_features(features, targets)
    splits = list(cfg.splits) or list(builder.info.splits.keys())
    for sp in splits:
        if sp not in builder.info.splits:
            raise ValueError(f"{src}: no split {sp!r}; have {list(builder.info.splits.keys())}")
    pi = jax.process_index() if process_index is None else process_index
    pc = jax.process_count() if process_count is None else process_count
    writer = RLDSWriter(
        out_root,
        name or builder.info.name,
        version=str(builder.info.version),
        features=out_features,
        overwrite=overwrite and pi == 0,
        description=f"{builder.info.description}\n\nDA3 teacher depth ({cfg.model}) by gam_jax from {src}",
        progress=False,
    )
    if pi == 0:
        info = {
            **dataclasses.asdict(cfg),
            "source": str(src),
            "targets": targets,
            "sim_layout": sim,
        }
        write_text_atomic(writer.dir / INFO_FILE, json.dumps(info, indent=2))
    teacher = teacher or DepthTeacher(cfg)
    decoders = _skip_images(features)
    summary: dict[str, Any] = {"dir": str(writer.dir), "splits": {}, "frames": 0}
    t0 = time.time()
    calls0 = teacher.calls
    for split in splits:
        files = _shard_files(builder, split)
        stat = {
            "shards_labelled": 0,
            "shards_done_before": 0,
            "episodes_labelled": 0,
            "episodes_copied": 0,
        }
        mine = [i for i in range(len(files)) if i % pc == pi]
        for i in tqdm(mine, desc=f"label {split}", unit="shard", disable=not progress):
            if writer.shard_done(split, i):
                stat["shards_done_before"] += 1
                continue
            with writer.shard(split, i) as out:
                for k, ex in enumerate(iter_shard(features, files[i], decoders)):
                    eid = _episode_id(ex, split, i, k)
                    where = f"{files[i].name} episode {eid!r}"
                    if sim and bool(ex["episode_metadata"]["has_depth"]) and not cfg.relabel:
                        stat["episodes_copied"] += 1
                    else:
                        label_episode(ex["steps"], targets, teacher, cfg, where)
                        if sim:
                            ex["episode_metadata"]["has_depth"] = True
                        stat["episodes_labelled"] += 1
                        summary["frames"] += len(ex["steps"]) * len(targets)
                    out.add_example(eid, ex, num_steps=len(ex["steps"]))
            stat["shards_labelled"] += 1
        summary["splits"][split] = stat
    writer.close(finalize=False)
    if pi == 0:
        _wait_for_shards(writer, builder, splits, wait_timeout_s)
        writer.close(finalize=True)
    summary.update(batches=teacher.calls - calls0, seconds=time.time() - t0)
    return summary


def _wait_for_shards(writer, builder, splits, timeout_s: float) -> None:
    deadline = time.time() + timeout_s
    while True:
        writer.refresh()
        missing = [
            (sp, i)
            for sp in splits
            for i in range(builder.info.splits[sp].num_shards)
            if not writer.shard_done(sp, i)
        ]
        if not missing:
            return
        if time.time() > deadline:
            raise TimeoutError(
                f"{writer.dir}: shards still missing after {timeout_s}s: {missing[:10]}"
            )
        time.sleep(5.0)
