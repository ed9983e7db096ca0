"""The tf.data graph: standardise -> window -> flatten -> mix -> shuffle -> decode/augment.

The Octo/OpenVLA shape. Per dataset, each process reads its own episodes, standardises
and normalises them, and windows them into samples whose frames stay JPEG-encoded
(``interleave`` flattens several episodes at once). The datasets are mixed with
``sample_from_datasets``, shuffled while still encoded, then decoded, resized and
augmented with stateless ops seeded by (seed, process, position in the stream).
Batching happens in :mod:`gam_jax.data.loader`, which also turns flagged samples
(``_problem``) into errors or counted skips.

Output samples follow ``gam_jax/batch.py`` (stage "host"), plus ``_episode``,
``_frame``, ``_problem`` and ``_problem_key`` strings the loader strips.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
from pathlib import Path

from gam_jax.data import augment as aug
from gam_jax.data import registry, rlds, stats, window
from gam_jax.data.config import DataConfig
from gam_jax.data.errors import DataError
from gam_jax.data.mixture import check_groups, sampling_weights
from gam_jax.data.tf_setup import graph_fn, tf

log = logging.getLogger(__name__)
V = 2
META_KEYS = ("_episode", "_frame", "_problem", "_problem_key")


def derive_seed(*parts) -> int:
    """A 31-bit seed from any parts (stable across runs and machines)."""
    h = hashlib.sha256("/".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


@dataclasses.dataclass
class Source:
    """One dataset of the mixture, opened, with its statistics and probability."""

    opened: rlds.Opened
    stats: stats.DatasetStats
    dataset_id: int
    probability: float

    @property
    def name(self) -> str:
        return self.opened.name


def open_datasets(cfg: DataConfig) -> list[rlds.Opened]:
    """Opens every dataset of the mixture and checks its groups' weights: the cheap checks
    (metadata files only) that run before statistics are read or a directory is made."""
    mix = cfg.mixture
    data_dir = Path(cfg.data_dir).expanduser()
    opened = []
    for spec in mix.specs():
        entry = registry.get(spec.name)
        if spec.weight is not None:
            entry = dataclasses.replace(entry, weight=spec.weight)
        path = Path(spec.path) if spec.path else rlds.dataset_dir(data_dir, entry.name)
        opened.append(rlds.open_dataset(entry, path, mix.split))
    check_groups([o.name for o in opened], [o.entry.group for o in opened], mix.group_weights())
    return opened


def open_sources(
    cfg: DataConfig, stats_override: dict[str, stats.DatasetStats] | None = None, *, progress=True
) -> list[Source]:
    """Opens every dataset of the mixture and gets its statistics (cache or override)."""
    mix = cfg.mixture
    opened, st = open_datasets(cfg), []
    for o in opened:
        entry = o.entry
        if stats_override is not None and entry.name in stats_override:
            st.append(stats_override[entry.name])
        else:
            st.append(
                stats.cached(
                    o,
                    mix.split,
                    cache_dir=cfg.stats_dir,
                    progress=progress,
                    skip_corrupt=cfg.skip_corrupt,
                )
            )
    probs = sampling_weights(
        [o.name for o in opened],
        [o.entry.group for o in opened],
        [o.entry.weight for o in opened],
        [s.num_transitions for s in st],
        mix.group_weights(),
        size_balance=mix.size_balance,
    )
    return [Source(o, s, i, p) for i, (o, s, p) in enumerate(zip(opened, st, probs, strict=True))]


def _normalizer(src: Source):
    t = tf()
    a_scale, a_off = (t.constant(x) for x in src.stats.affine("action"))
    p_scale, p_off = (t.constant(x) for x in src.stats.affine("proprio"))

    def fn(traj):
        traj = dict(traj)
        traj["action"] = traj["action"] * a_scale + a_off
        traj["proprio"] = traj["proprio"] * p_scale + p_off
        return traj

    return fn


def _par(cfg: DataConfig):
    return tf().data.AUTOTUNE if cfg.parallel == -1 else cfg.parallel


def dataset_samples(
    src: Source, cfg: DataConfig, process_index: int, process_count: int, seed: int
):
    """Encoded samples of one dataset (this process's episodes), endless when training."""
    train = cfg.train
    det = cfg.deterministic
    s = derive_seed(seed, process_index, src.name)
    ds = rlds.read_episodes(
        src.opened,
        cfg.mixture.split,
        process_index=process_index,
        process_count=process_count,
        shuffle_files=train,
        seed=s,
        deterministic=det,
        skip_corrupt=cfg.skip_corrupt,
    )
    if train:
        ds = ds.repeat()
        if cfg.episode_buffer > 1:
            ds = ds.shuffle(cfg.episode_buffer, seed=s)
    norm = _normalizer(src)
    opened, dataset_id = src.opened, src.dataset_id
    ds = ds.map(
        graph_fn(lambda ep: norm(rlds.standardize_episode(opened, ep, dataset_id))),
        num_parallel_calls=_par(cfg),
        deterministic=det,
    )
    return ds.interleave(
        graph_fn(lambda traj: window.samples(traj, cfg.window)),
        cycle_length=cfg.interleave,
        block_length=1,
        num_parallel_calls=_par(cfg),
        deterministic=det,
    )


def encoded_samples(
    sources: list[Source], cfg: DataConfig, process_index=0, process_count=1, seed=None
):
    """The mixed (and, when training, shuffled) stream of encoded samples."""
    t = tf()
    seed = cfg.seed if seed is None else seed
    streams = [dataset_samples(s, cfg, process_index, process_count, seed) for s in sources]
    if len(streams) == 1:
        ds = streams[0]
    else:
        ds = t.data.Dataset.sample_from_datasets(
            streams,
            weights=[s.probability for s in sources],
            seed=derive_seed(seed, process_index, "mix"),
            stop_on_empty_dataset=False,
        )
    if cfg.train:
        ds = ds.shuffle(cfg.shuffle_buffer, seed=derive_seed(seed, process_index, "shuffle"))
    return ds


def _frame_params(cfg: aug.AugmentConfig, train: bool, crop_u, angle, n_frames: int):
    """Per-frame crop draws and angles, view-major ((V * n_frames,) each), so every
    frame of a view shares its view's window and angle (the reference's behaviour)."""
    t = tf()
    sides, angles = [], []
    for v in range(V):
        if train:
            crop = v == aug.EXTERNAL or cfg.crop_wrist
            side = math.sqrt(cfg.crop_area) if crop else 1.0
        else:
            crop = v == aug.EXTERNAL or cfg.eval_crop_wrist
            side = math.sqrt(cfg.eval_crop_area) if crop else 1.0
        sides.append(side)
        angles.append(angle if (train and v == aug.EXTERNAL) else t.constant(0.0))

    def per_frame(values):
        return t.repeat(t.stack([t.cast(x, t.float32) for x in values]), n_frames)

    return aug.ViewParams(
        side=per_frame(sides),
        top_u=per_frame([crop_u[v, 0] for v in range(V)]),
        left_u=per_frame([crop_u[v, 1] for v in range(V)]),
        angle_deg=per_frame(angles),
        centre=not train,
    )


def _first_problem(s, bad_img, bad_depth, image_keys, depth_keys, H, C):
    """(problem, key) strings naming the first unreadable frame (image before depth)."""
    t = tf()
    flat = t.concat([t.reshape(bad_img, [-1]), t.reshape(bad_depth, [-1])], 0)
    first = t.argmax(t.cast(flat, t.int32), output_type=t.int32)
    n_img = (H + 1) * V
    is_img = first < n_img
    j = t.where(is_img, first // V, (first - n_img) // V + 1)
    v = first % V
    table = t.where(
        is_img, t.gather(image_keys, s["dataset_id"]), t.gather(depth_keys, s["dataset_id"])
    )
    step = s["frame"] - (H - 1 - j) * C
    msg = t.strings.join(
        ["unreadable encoded frame (not a complete JPEG/PNG) at step ", t.strings.as_string(step)]
    )
    any_bad = t.reduce_any(flat)
    has_problem = t.strings.length(s["problem"]) > 0
    problem = t.where(has_problem, s["problem"], t.where(any_bad, msg, ""))
    key = t.where(~has_problem & any_bad, t.gather(table, v), "")
    return problem, key


def decode_fn(cfg: DataConfig, sources: list[Source], with_depth: bool, base_seed: int):
    """The per-sample map: (stream position, encoded sample) -> canonical sample."""
    t = tf()
    a, train = cfg.augment, cfg.train
    H, C = cfg.window.H, cfg.window.C
    image_keys = t.constant(
        [[f"steps/observation/{k}" if k else "" for k in s.opened.image_keys] for s in sources]
    )
    depth_keys = t.constant(
        [[f"steps/observation/{k}" if k else "" for k in s.opened.depth_keys] for s in sources]
    )
    # With on_device, the host stops before rotation and jitter (jit_augment does them).
    host_aug = train and not a.on_device
    rotate_views = [host_aug and v == aug.EXTERNAL and a.rotation_deg > 0 for v in range(V)]

    def fn(i, s):
        seed = t.stack([t.constant(base_seed, t.int64), t.cast(i, t.int64)])
        k = t.random.experimental.stateless_split(seed, 3)
        crop_u = t.random.stateless_uniform([V, 2], seed=k[0])
        angle = t.random.stateless_uniform(
            [], seed=k[1], minval=-a.rotation_deg, maxval=a.rotation_deg
        )
        jit = t.random.stateless_uniform([H + 1 if a.jitter_per_frame else 1, V, 4], seed=k[2])
        jit = t.transpose(t.broadcast_to(jit, [H + 1, V, 4]), [1, 0, 2])  # (V, F, 4)
        F = H + 1
        p_all = _frame_params(a, train, crop_u, angle, F)
        strings = t.reshape(t.transpose(s["image"]), [-1])  # view-major (V * F,)
        frames, hw, present, ok = aug.prepare_rgb_frames(strings, p_all, a, train)
        valid = t.reshape(ok, [V, F])
        frames = t.reshape(frames, [V, F, *frames.shape[1:]])
        out = {
            "images": aug.finish_rgb(frames, valid, angle, jit, a, host_aug, rotate_views),
            **{key: s[key] for key in ("view_mask", "step_mask", "next_frame_mask", "proprio")},
            "prev_actions": s["prev_actions"],
            **{key: s[key] for key in ("actions", "action_pad_mask", "action_dim_mask")},
            **{key: s[key] for key in ("dataset_id", "language")},
        }
        bad_img = t.transpose(t.reshape(present & ~ok, [V, F]))  # (F, V)
        bad_depth = t.zeros([H, V], t.bool)
        if with_depth:
            # Next frames 1..H of each view: the same crop draws, their RGB sizes.
            idx = t.reshape(t.reshape(t.range(V * F), [V, F])[:, 1:], [-1])
            p_nxt = aug.ViewParams(
                *(t.gather(x, idx) for x in (p_all.side, p_all.top_u, p_all.left_u)),
                angle_deg=t.gather(p_all.angle_deg, idx),
                centre=p_all.centre,
            )
            d_strings = t.reshape(t.transpose(s["depth"]), [-1])
            stack, d_present, d_ok = aug.prepare_depth_frames(
                d_strings, t.gather(ok, idx), t.gather(hw, idx), p_nxt, a
            )
            stack = t.reshape(stack, [V, H, *stack.shape[1:]])
            depth, mask = aug.finish_depth(stack, angle, a, host_aug, rotate_views)
            k_in = t.reshape(t.transpose(s["intrinsics"], [1, 0, 2, 3]), [-1, 3, 3])
            k_out = aug.transform_intrinsics(k_in, t.gather(hw, idx), p_nxt, a)
            out["depth"], out["depth_mask"] = depth, mask
            out["intrinsics"] = t.transpose(t.reshape(k_out, [V, H, 3, 3]), [1, 0, 2, 3])
            out["extrinsics"] = s["extrinsics"]
            bad_depth = t.transpose(t.reshape(d_present & ~d_ok, [V, H]))
        out["_problem"], out["_problem_key"] = _first_problem(
            s, bad_img, bad_depth, image_keys, depth_keys, H, C
        )
        if train and a.on_device:
            out["aug_angle"] = angle
            out["aug_jitter"] = t.transpose(jit, [1, 0, 2])  # (F, V, 4)
        out["_episode"] = s["episode"]
        out["_frame"] = s["frame"]
        return out

    return fn


@dataclasses.dataclass
class Pipeline:
    """A built pipeline: the tf.data stream of single samples and what it came from."""

    cfg: DataConfig
    sources: list[Source]
    dataset: object  # tf.data.Dataset of canonical samples (+ META_KEYS)
    with_depth: bool
    process_index: int
    process_count: int
    seed: int

    @property
    def names(self) -> list[str]:
        """Dataset names by ``dataset_id``."""
        return [s.name for s in self.sources]

    def stats(self) -> dict[str, stats.DatasetStats]:
        return {s.name: s.stats for s in self.sources}


def build(
    cfg: DataConfig,
    *,
    process_index: int = 0,
    process_count: int = 1,
    stats_override: dict[str, stats.DatasetStats] | None = None,
    seed: int | None = None,
    sources: list[Source] | None = None,
    progress: bool = True,
) -> Pipeline:
    """Builds this process's stream of decoded canonical samples.

    Args:
      cfg: the data config.
      process_index, process_count: this process's place among the data-loading
        processes (each reads its own episodes of every dataset).
      stats_override: normalisation statistics to use instead of the cache (e.g. from
        a checkpoint), by dataset name.
      seed: overrides ``cfg.seed`` (the re-seed resume mode passes a derived one).
      sources: already opened sources (reuse them to skip opening and statistics).
    """
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} not in [0, {process_count})")
    t = tf()
    seed = cfg.seed if seed is None else seed
    if sources is None:
        sources = open_sources(cfg, stats_override, progress=progress)
    has_depth = any(k is not None for s in sources for k in s.opened.depth_keys)
    with_depth = cfg.depth == "always" or (cfg.depth == "auto" and has_depth)
    ds = encoded_samples(sources, cfg, process_index, process_count, seed)
    ds = ds.enumerate().map(
        graph_fn(decode_fn(cfg, sources, with_depth, derive_seed(seed, process_index, "augment"))),
        num_parallel_calls=_par(cfg),
        deterministic=cfg.deterministic,
    )
    ds = ds.prefetch(cfg.prefetch * cfg.batch_size)
    options = t.data.Options()
    options.deterministic = cfg.deterministic
    options.experimental_optimization.map_parallelization = True
    # Samples run in parallel across tf.data's threads; splitting each op across
    # threads as well only adds synchronisation (tf.data's own recommendation).
    options.threading.max_intra_op_parallelism = 1
    ds = ds.with_options(options)
    return Pipeline(cfg, sources, ds, with_depth, process_index, process_count, seed)


__all__ = ["META_KEYS", "DataError", "Pipeline", "Source", "build", "derive_seed", "open_sources"]
