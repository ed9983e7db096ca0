"""The device backend: a dataset that fits in accelerator memory, decoded once at start-up
and sampled inside ``jit``.

The grain backend decodes, crops and resizes every frame of every sample on the host's
cores, ~9 CPU ms a sample at the first hour's geometry. On the GPU machine that held
training at ~420 samples/s (bench/NOTES.md, 2026-12-24). A dataset whose decoded frames
fit next to the model (the first hour's ~60k steps x 2 views at 96 px: ~5.5 GB with
depth) can skip that per-step work:

* At start-up, every frame of the episode records (the grain backend's files, read
  without TensorFlow) is decoded once, RGB to uint8 and depth to uint16 millimetres, and
  put on the accelerator. Each sample's small fields (proprio, actions, masks, cameras,
  instruction) go into host tables, built by :mod:`window_np`, the grain backend's
  windowing.
* At each step, the host draws ``B`` sample indices and each sample's augmentation draws
  (:func:`decode_np._draws`: the grain backend's distributions) and works out crop boxes
  and intrinsics with :mod:`augment_np`. That is O(B) numpy, nothing per pixel. Then one
  jitted call gathers the frames and crops and resizes them on the device, with
  TensorFlow's bicubic / bilinear taps (:func:`augment_np.bicubic_taps`).
* Rotation and colour jitter run in the train step, as with ``AugmentConfig.on_device``,
  which this backend requires.

For the same (episode, anchor, draws), the samples match the grain backend's
(``tests/data/test_device_loader.py``). Only the sampling differs. Each sample is drawn
independently: a dataset by its mixture probability, then one of its samples uniformly,
from a generator seeded by (seed, step). The stream is therefore a function of the step,
so an exact resume needs nothing saved but the step.

Limits, each an error at start-up that says what to change: one process; training only
(``DataConfig.train``); per view, one frame size across the mixture; and depth frames the
size of their RGB frames.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import functools
import json
import logging
import os
import shutil
import threading
import time
from pathlib import Path

import numpy as np

from gam_jax.data import augment_np as anp
from gam_jax.data import decode_np, window_np
from gam_jax.data import stats as st
from gam_jax.data.augment import EXTERNAL
from gam_jax.data.config import DataConfig
from gam_jax.data.errors import DataError
from gam_jax.data.grain_pipeline import GrainSource, LoadWindow, SourcesMixin, open_sources
from gam_jax.data.loader import BatchMeta, at_step

log = logging.getLogger(__name__)
V = anp.V
# Per-sample fields gathered on the host from the tables (the batch.py layout).
SMALL = (
    "view_mask",
    "step_mask",
    "next_frame_mask",
    "proprio",
    "prev_actions",
    "actions",
    "action_pad_mask",
    "action_dim_mask",
)
STATE_FILE = "loader.json"
_ABSENT, _OK, _BAD = 0, 1, 2  # a stored frame: no frame, decoded, present but unreadable


class _Store:
    """One view's frames of every step of the mixture: (M, h, w, 3) uint8 RGB and
    (M, h, w) uint16 depth, allocated when the first frame of its kind arrives (its size
    is the view's size from then on), filled by the decoding threads."""

    def __init__(self, steps: int, view: int, with_depth: bool):
        self.steps, self.view, self.with_depth = steps, view, with_depth
        self.rgb = self.depth = None
        self.rgb_state = np.zeros(steps, np.int8)
        self.depth_state = np.zeros(steps, np.int8)
        self._lock = threading.Lock()
        self._first = {}  # kind -> where its size came from

    def _slot(self, kind: str, shape: tuple, dtype, where: str) -> np.ndarray:
        arr = getattr(self, kind)
        if arr is None:
            with self._lock:
                arr = getattr(self, kind)
                if arr is None:
                    arr = np.zeros((self.steps, *shape), dtype)
                    setattr(self, kind, arr)
                    self._first[kind] = where
        if arr.shape[1:] != shape:
            raise DataError(
                f"{where}: view {self.view} {kind} frame of shape {shape}, but {self._first[kind]} "
                f"gave {arr.shape[1:]}: the device backend stores one frame size per view "
                "(use --data.backend grain for frames of mixed sizes)"
            )
        return arr

    def put_rgb(self, gid: int, img: np.ndarray, where: str) -> None:
        self._slot("rgb", img.shape, np.uint8, where)[gid] = img

    def put_depth(self, gid: int, mm: np.ndarray, where: str) -> None:
        self._slot("depth", mm.shape, np.uint16, where)[gid] = mm

    def geometry(self) -> tuple[int, int] | None:
        """(h, w) of the view's frames, None if it has none."""
        if self.rgb is None:
            return None
        h, w = self.rgb.shape[1:3]
        if self.depth is not None and self.depth.shape[1:3] != (h, w):
            raise DataError(
                f"view {self.view}: depth frames of {self.depth.shape[1:3]} beside RGB frames of "
                f"{(h, w)} ({self._first['depth']}): the device backend needs depth at the RGB "
                "frames' size (use --data.backend grain)"
            )
        return int(h), int(w)


def _decode_frames(traj: dict, t0: int, stores: list[_Store], cfg: DataConfig, where: str):
    """Decodes one episode's frames into ``stores`` at global steps ``t0 + t``: RGB as
    :func:`augment_np.prepare_rgb` decodes it (the JPEG round trip included), depth as
    uint16 millimetres."""
    a = cfg.augment
    for t, row in enumerate(traj["image"]):
        for v in range(V):
            present, ok = anp.frame_status(row[v])
            if not present:
                continue
            at = f"{where} step {t}"
            if not ok:
                stores[v].rgb_state[t0 + t] = _BAD
                continue
            img = anp.decode_rgb(row[v])
            if 0 < a.jpeg_quality < 100 and (anp.is_png(row[v]) or a.jpeg_reencode_jpeg):
                img = anp.jpeg_round_trip(img, a.jpeg_quality)
            stores[v].put_rgb(t0 + t, img, at)
            stores[v].rgb_state[t0 + t] = _OK
    if not stores[0].with_depth:
        return
    for t, row in enumerate(traj["depth"]):
        for v in range(V):
            enc = row[v]
            if not enc:
                continue
            if not anp.is_png(enc):
                stores[v].depth_state[t0 + t] = _BAD
                continue
            stores[v].put_depth(t0 + t, anp.decode_depth_mm(enc), f"{where} step {t} depth")
            stores[v].depth_state[t0 + t] = _OK


def _ids(frames: np.ndarray) -> np.ndarray:
    """window_np's (n, 2) object array of frame rows -> (n, 2) int global step, -1 where
    the window has no frame."""
    return np.array([[x if isinstance(x, int) else -1 for x in r] for r in frames], np.int64)


def _samples(traj: dict, t0: int, cfg: DataConfig) -> list[dict]:
    """The windows of one episode, with global frame ids in place of encoded frames."""
    T = len(traj["image"])
    ids = [(t0 + t, t0 + t) for t in range(T)]
    wins = window_np.anchors(int(traj["action"].shape[0]), cfg.window)
    out = []
    for k in range(len(wins)):
        s = window_np.sample({**traj, "image": ids, "depth": ids}, k, cfg.window)
        s["image"], s["depth"] = _ids(s["image"]), _ids(s["depth"])
        out.append(s)
    return out


@dataclasses.dataclass
class DevicePipeline(SourcesMixin):
    """The decoded dataset: host tables of every sample, frames on the device."""

    cfg: DataConfig
    sources: list[GrainSource]
    with_depth: bool
    seed: int
    table: dict  # per-sample host arrays (N, ...)
    counts: np.ndarray  # samples per source
    instructions: list  # language id -> bytes
    episodes: list  # episode id -> name
    geometry: list  # per view (h, w) or None
    frames: list  # per view: (rgb, depth) device arrays, or None
    skipped: collections.Counter

    def device_bytes(self) -> int:
        return sum(x.nbytes for f in self.frames if f is not None for x in f if x is not None)


def _check(cfg: DataConfig, process_count: int) -> None:
    if not cfg.train:
        raise ValueError(
            "the device backend is for training (DataConfig.train=True); evaluate through "
            "backend='grain' on the same episode records"
        )
    if process_count != 1:
        raise ValueError(
            f"the device backend reads every episode into one process's accelerator memory; this "
            f"run has {process_count} processes (use --data.backend grain: each reads its share)"
        )
    if not cfg.augment.on_device:
        raise ValueError(
            "the device backend leaves rotation and colour jitter to the train step: set "
            "--data.augment.on-device"
        )


def _episode(
    by_name: dict, readers: dict, cfg: DataConfig, with_depth: bool, name: str, e: int, start: int
) -> dict:
    """One episode decoded: its frames in stores of its own length (local steps), its
    windows (with global frame ids from ``start``), what the main loop needs of it, or
    ``{"error": why}`` (a DataError's message: it crosses a process boundary as text)."""
    src = by_name[name]
    if name not in readers:
        readers[name] = LoadWindow(src, cfg, cache=1)
    traj = readers[name].trajectory(e)
    where = f"dataset {name!r} episode {traj['episode'].decode(errors='replace')}"
    T = len(traj["image"])
    if T != int(src.split.num_steps[e]):
        return {
            "error": f"{where}: {T} frames, the split's index says {src.split.num_steps[e]} "
            f"steps (re-write the dataset's {src.path})"
        }
    local = [_Store(T, v, with_depth) for v in range(V)]
    try:
        _decode_frames(traj, 0, local, cfg, where)
    except DataError as err:
        return {"error": str(err)}
    return {
        "stores": [
            (st_.rgb, st_.rgb_state, st_.depth, st_.depth_state, st_._first) for st_ in local
        ],
        "samples": _samples(traj, start, cfg),
        "episode": traj["episode"],
        "language": traj["language"],
        "problem": window_np.problem(traj, cfg.window),
    }


def _put_episode(stores: list[_Store], ep: dict, start: int) -> None:
    """Copies an episode's frames (:func:`_episode`) into the mixture's stores at its
    global steps; a frame size unlike the view's earlier ones is the same error as when
    decoding into them directly."""
    for store, (rgb, rgb_state, depth, depth_state, first) in zip(
        stores, ep["stores"], strict=True
    ):
        end = start + len(rgb_state)
        if rgb is not None:
            store._slot("rgb", rgb.shape[1:], np.uint8, first["rgb"])[start:end] = rgb
        if depth is not None:
            store._slot("depth", depth.shape[1:], np.uint16, first["depth"])[start:end] = depth
        store.rgb_state[start:end] = rgb_state
        store.depth_state[start:end] = depth_state


_WORKER: dict = {}  # a decoding process's sources and readers (_worker_init)


def _worker_init(cfg: DataConfig, stats_override, with_depth: bool) -> None:
    _WORKER.update(
        by_name={s.name: s for s in open_sources(cfg, stats_override)},
        readers={},
        cfg=cfg,
        with_depth=with_depth,
    )


def _worker_episode(spec: tuple) -> dict:
    w = _WORKER
    return _episode(w["by_name"], w["readers"], w["cfg"], w["with_depth"], *spec)


def build(
    cfg: DataConfig,
    *,
    process_index: int | None = None,
    process_count: int | None = None,
    stats_override: dict[str, st.DatasetStats] | None = None,
    seed: int | None = None,
    progress: bool = True,
    threads: int | None = None,
) -> DevicePipeline:
    """Decodes every episode of the mixture and puts its frames on the default device."""
    import jax

    process_count = 1 if process_count is None else process_count
    _check(cfg, process_count)
    seed = cfg.seed if seed is None else seed
    sources = open_sources(cfg, stats_override)
    has_depth = any(s.info.has_depth for s in sources)
    with_depth = cfg.depth == "always" or (cfg.depth == "auto" and has_depth)
    # Global steps: source after source, episode after episode.
    jobs, t0 = [], 0
    for src in sources:
        for e in range(src.split.num_episodes):
            jobs.append((src, e, t0))
            t0 += int(src.split.num_steps[e])
    stores = [_Store(t0, v, with_depth) for v in range(V)]
    by_name = {s.name: s for s in sources}
    t_start = time.time()
    # Worker processes when asked (grain_workers): the per-frame Python of the decoding
    # holds the GIL. 16 threads took 89-130 s for the first hour's 799 episodes on a 16-core
    # GPU host, where one thread of this project's CPU needs ~19 s (0.38 ms a step).
    procs = min(cfg.grain_workers, os.cpu_count() or 1, len(jobs))
    threads = threads or min(32, os.cpu_count() or 1)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="device backend: decoding episodes", unit="ep")
    rows: list[dict] = []
    instructions: dict[bytes, int] = {}
    episodes: list[str] = []
    skipped: collections.Counter = collections.Counter()
    counts = np.zeros(len(sources), np.int64)
    specs = [(src.name, e, start) for src, e, start in jobs]
    if procs > 1:
        from gam_jax.utils.processes import spawn_pool

        pool = spawn_pool(
            procs, initializer=_worker_init, initargs=(cfg, stats_override, with_depth)
        )
        results = pool.map(_worker_episode, specs, chunksize=4)
    else:
        local = threading.local()

        def one(spec):
            readers = local.__dict__.setdefault("readers", {})
            return _episode(by_name, readers, cfg, with_depth, *spec)

        pool = concurrent.futures.ThreadPoolExecutor(threads)
        results = pool.map(one, specs)
    try:
        for (src, e, start), ep in zip(jobs, results, strict=True):
            if bar is not None:
                bar.update()
            if "error" in ep:
                raise DataError(ep["error"])
            _put_episode(stores, ep, start)
            name = ep["episode"].decode(errors="replace")
            why = ep["problem"]
            if why:
                if cfg.on_bad == "error":
                    raise DataError(why.decode(), dataset=src.name, episode=name)
                skipped[src.name] += 1
                log.warning("skipped episode %s of %s: %s", name, src.name, why.decode())
                continue
            lang = instructions.setdefault(bytes(ep["language"]), len(instructions))
            ep_id = len(episodes)
            episodes.append(name)
            for s in ep["samples"]:
                s.update(dataset_id=src.dataset_id, language_id=lang, episode_id=ep_id, record=e)
                rows.append(s)
            counts[src.dataset_id] += len(ep["samples"])
    finally:  # an error stops the decoding of the episodes still queued
        pool.shutdown(wait=True, cancel_futures=True)
    if bar is not None:
        bar.close()
    if not rows:
        raise DataError(f"no usable sample in the datasets {[s.name for s in sources]}")
    keys = SMALL + ("intrinsics", "extrinsics", "frame", "dataset_id", "language_id")
    keys += ("episode_id", "record")
    table = {k: np.stack([np.asarray(r[k]) for r in rows]) for k in keys}
    table["image"] = np.stack([r["image"] for r in rows])  # (N, F, V) global step or -1
    table["depth"] = np.stack([r["depth"] for r in rows])  # (N, H, V)
    del rows
    table = _apply_states(table, stores, cfg, [s.name for s in sources], skipped)
    geometry = [s.geometry() for s in stores]
    frames = [
        None if s.rgb is None else (jax.device_put(s.rgb), _put(s.depth) if with_depth else None)
        for s in stores
    ]
    pipe = DevicePipeline(
        cfg,
        sources,
        with_depth,
        seed,
        table,
        counts=np.bincount(table["dataset_id"], minlength=len(sources)),
        instructions=list(instructions),
        episodes=episodes,
        geometry=geometry,
        frames=frames,
        skipped=skipped,
    )
    if progress:
        log.info(
            "device backend: %d samples of %d episodes, %d frames per view, %.2f GB on %s, "
            "decoded in %.0f s (%s)",
            len(table["frame"]),
            len(episodes),
            t0,
            pipe.device_bytes() / 1e9,
            jax.devices()[0].device_kind,
            time.time() - t_start,
            f"{procs} processes" if procs > 1 else f"{threads} threads",
        )
    return pipe


def _put(x):
    import jax

    return None if x is None else jax.device_put(x)


def _apply_states(table: dict, stores, cfg: DataConfig, names, skipped) -> dict:
    """Frame ids of frames that are not there -> -1; samples that use an unreadable frame
    are an error (``on_bad="error"``, naming it) or dropped and counted."""
    img, dep = table["image"], table["depth"]
    N, F, _ = img.shape
    bad = np.zeros(N, bool)
    for v, s in enumerate(stores):
        state = s.rgb_state[np.maximum(img[:, :, v], 0)]
        used = img[:, :, v] >= 0
        bad |= np.any(used & (state == _BAD), axis=1)
        rgb_ok = used & (state == _OK)
        img[:, :, v] = np.where(rgb_ok, img[:, :, v], -1)
        if cfg.depth != "never":
            dstate = s.depth_state[np.maximum(dep[:, :, v], 0)]
            dused = dep[:, :, v] >= 0
            bad |= np.any(dused & (dstate == _BAD), axis=1)
            dep[:, :, v] = np.where(dused & (dstate == _OK) & rgb_ok[:, 1:], dep[:, :, v], -1)
    if bad.any():
        i = int(np.argmax(bad))
        ds = names[int(table["dataset_id"][i])]
        msg = f"unreadable encoded frame (not a complete JPEG/PNG) in the window at step {table['frame'][i]}"
        if cfg.on_bad == "error":
            raise DataError(msg, dataset=ds, episode=str(int(table["episode_id"][i])))
        for j in np.flatnonzero(bad):
            skipped[names[int(table["dataset_id"][j])]] += 1
        log.warning("skipped %d samples with unreadable frames (first: %s, %s)", bad.sum(), ds, msg)
        table = {k: v[~bad] for k, v in table.items()}
    return table


# --- on the device -----------------------------------------------------------------------


def _resample(x, idx, w, axis: int):
    """Sums ``x`` gathered at ``idx`` (..., n_out, k) along ``axis`` times ``w`` (n_out, k),
    tap after tap (augment_np._taps0's order) -> float32."""
    import jax.numpy as jnp

    def take(k):
        return jnp.take_along_axis(x, _expand(idx[..., k], x.ndim, axis), axis=axis)

    shape = [1] * x.ndim
    shape[axis] = w.shape[0]
    out = take(0).astype(jnp.float32) * w[:, 0].reshape(shape)
    for k in range(1, w.shape[1]):
        out = out + take(k).astype(jnp.float32) * w[:, k].reshape(shape)
    return out


def _expand(i, ndim: int, axis: int):
    """(B, n) per-sample indices -> broadcastable against an array of ``ndim`` dims whose
    batch axis is 0 and whose indexed axis is ``axis``."""
    shape = [1] * ndim
    shape[0], shape[axis] = i.shape[0], i.shape[1]
    return i.reshape(shape)


def _crop_resize(x, top, left, ch: int, cw: int, size: int, taps):
    """(B, n, h, w, c) frames -> (B, n, S, S, c) float32 of each sample's crop window
    (top, left: (B,)) resampled with ``taps(n_in, n_out)`` rows first, then columns;
    a crop of exactly S x S is taken as it is."""
    import jax.numpy as jnp

    if ch == size and cw == size:
        rows = top[:, None] + jnp.arange(size)[None]
        cols = left[:, None] + jnp.arange(size)[None]
        x = jnp.take_along_axis(x, _expand(rows, x.ndim, 2), axis=2)
        return jnp.take_along_axis(x, _expand(cols, x.ndim, 3), axis=3).astype(jnp.float32)
    ri, rw = taps(ch, size)
    ci, cwt = taps(cw, size)
    rows = top[:, None, None] + jnp.asarray(ri, jnp.int32)[None]  # (B, S, k)
    cols = left[:, None, None] + jnp.asarray(ci, jnp.int32)[None]
    y = _resample(x, rows, jnp.asarray(rw), axis=2)
    return _resample(y, cols, jnp.asarray(cwt), axis=3)


def _resize_crop_box(ch: int, cw: int, size: int) -> bool:
    """Whether augment_np resizes a crop of (ch, cw) (RGB: any side not S)."""
    return ch != size or cw != size


def make_frames_fn(geometry, crops, size: int, with_depth: bool):
    """The jitted ``(frames, image_ids, depth_ids, top, left) -> (images, depth, mask)``,
    one per geometry: every loader of the same frames (the training one, its held-out
    twin, one rebuilt on a resume) shares it and its compilation.

    Args:
      geometry: per view (h, w) of the stored frames, or None for a view without any.
      crops: per view (ch, cw), the crop window's fixed size.
      size: the output side S.
      with_depth: whether depth comes out.
    Shapes: ``image_ids`` (B, F, V) and ``depth_ids`` (B, H, V) int32 global steps (-1: no
    frame), ``top`` / ``left`` (B, V) int32; out ``images`` (B, F, V, S, S, 3) uint8,
    ``depth`` (B, H, V, S, S) float32 and ``mask`` bool (None without depth).
    """

    def key(xs):
        return tuple(None if x is None else tuple(int(i) for i in x) for x in xs)

    return _frames_fn(key(geometry), key(crops), int(size), bool(with_depth))


@functools.cache
def _frames_fn(geometry: tuple, crops: tuple, size: int, with_depth: bool):
    import jax
    import jax.numpy as jnp

    from gam_jax.data import augment as A
    from gam_jax.data.jit_augment import JNP

    def fn(frames, image_ids, depth_ids, top, left):
        B, F = image_ids.shape[:2]
        H = depth_ids.shape[1]
        views, dviews, mviews = [], [], []
        for v in range(V):
            if geometry[v] is None:
                views.append(jnp.zeros((B, F, size, size, 3), jnp.uint8))
                dviews.append(jnp.zeros((B, H, size, size), jnp.float32))
                mviews.append(jnp.zeros((B, H, size, size), bool))
                continue
            ch, cw = crops[v]
            rgb, depth = frames[v]
            ids = image_ids[:, :, v]
            x = rgb[jnp.maximum(ids, 0)]  # (B, F, h, w, 3)
            if _resize_crop_box(ch, cw, size):
                y = _crop_resize(x, top[:, v], left[:, v], ch, cw, size, anp.bicubic_taps)
                img = (jnp.clip(y, 0.0, 255.0) + 0.5).astype(jnp.uint8)
            else:
                img = _crop_resize(x, top[:, v], left[:, v], ch, cw, size, None).astype(jnp.uint8)
            views.append(jnp.where((ids >= 0)[..., None, None, None], img, 0).astype(jnp.uint8))
            if not with_depth:
                continue
            dids = depth_ids[:, :, v]
            d = anp.mm_to_metres(depth[jnp.maximum(dids, 0)])  # (B, H, h, w)
            valid = jnp.isfinite(d) & (d > 0)
            stack = jnp.stack([jnp.where(valid, d, 0.0), valid.astype(jnp.float32)], -1)
            if ch == size and cw == size:
                stack = _crop_resize(stack, top[:, v], left[:, v], ch, cw, size, None)
            else:
                stack = _crop_resize(stack, top[:, v], left[:, v], ch, cw, size, anp.bilinear_taps)
            stack = jnp.where((dids >= 0)[..., None, None, None], stack, 0.0)
            dep, mask = A.depth_from_stack(stack, JNP)
            dviews.append(dep.astype(jnp.float32))
            mviews.append(mask)
        images = jnp.stack(views, axis=2)
        if not with_depth:
            return images, None, None
        return images, jnp.stack(dviews, axis=2), jnp.stack(mviews, axis=2)

    return jax.jit(fn)


# --- the loader --------------------------------------------------------------------------


SPLITS = ("train", "holdout")
HOLDOUT_STREAM = 0x401D  # generator id of the held-out split's draws (> any batch size)


def holdout_rows(table: dict, num_sources: int, fraction: float, seed: int) -> np.ndarray:
    """(N,) bool: the rows of the episodes ``DataConfig.holdout`` keeps out of training.

    Per dataset, ``round(fraction * episodes)`` of its episodes (at least 1, at most all but
    one), drawn from a generator of ``seed``: the same episodes for every run of the seed,
    whatever the batch size or the step."""
    ep, ds = table["episode_id"], table["dataset_id"]
    held = np.zeros(len(ep), bool)
    rng = np.random.default_rng([seed % (1 << 63), HOLDOUT_STREAM, 0, 0, 0])  # no batch's
    for d in range(num_sources):
        eps = np.unique(ep[ds == d])
        if len(eps) < 2:
            continue  # nothing to hold out without emptying the training set
        n = min(max(1, round(fraction * len(eps))), len(eps) - 1)
        held |= np.isin(ep, rng.choice(eps, size=n, replace=False))
    return held


class DeviceLoader:
    """Iterator of batches in the ``gam_jax/batch.py`` layout: ``images``, ``depth`` and
    ``depth_mask`` as device arrays (made on the device), the rest numpy; plus the
    on-device augmentation's draws ``aug_angle`` / ``aug_jitter``. The grain / tf.data
    loaders' interface (``step``, ``skipped``, ``last_meta``, ``names``, ``save`` /
    ``restore``, ``close``)."""

    def __init__(
        self, pipeline: DevicePipeline, *, batch_size: int | None = None, split: str = "train"
    ):
        if split not in SPLITS:
            raise ValueError(f"DeviceLoader split must be one of {SPLITS}, got {split!r}")
        if split == "holdout" and pipeline.cfg.holdout <= 0:
            raise ValueError("DeviceLoader split 'holdout' needs DataConfig.holdout > 0")
        self.pipeline = pipeline
        self.cfg = cfg = pipeline.cfg
        self.split = split
        self.batch_size = batch_size or cfg.batch_size
        if cfg.holdout > 0 and self.batch_size >= HOLDOUT_STREAM:
            raise ValueError(
                f"DataConfig.holdout with a per-process batch of {self.batch_size}: at most "
                f"{HOLDOUT_STREAM - 1} (the held-out stream's generator ids sit above it)"
            )
        self.step = 0
        self.skipped: collections.Counter[str] = collections.Counter(pipeline.skipped)
        self.last_meta: BatchMeta | None = None
        a = cfg.augment
        self.sides = anp.view_params(a, True)
        self.crops = []
        for v, g in enumerate(pipeline.geometry):
            if g is None:
                self.crops.append(None)
                continue
            _, _, ch, cw = anp.crop_box(g[0], g[1], self.sides[v], 0.0, 0.0, False)
            self.crops.append((int(ch), int(cw)))
        self._fn = make_frames_fn(pipeline.geometry, self.crops, a.image_size, pipeline.with_depth)
        # With DataConfig.holdout, each split samples its own rows (None: every row trains,
        # a dataset's rows are the contiguous range offsets[d] + [0, counts[d])).
        self.allowed = None
        counts = pipeline.counts
        if cfg.holdout > 0:
            held = holdout_rows(pipeline.table, len(pipeline.sources), cfg.holdout, pipeline.seed)
            keep = held if split == "holdout" else ~held
            ds = pipeline.table["dataset_id"]
            self.allowed = [np.flatnonzero(keep & (ds == d)) for d in range(len(counts))]
            counts = np.array([len(a) for a in self.allowed], np.int64)
        self.counts = counts
        present = counts > 0
        probs = np.array([s.probability for s in pipeline.sources], np.float64) * present
        if probs.sum() <= 0:
            raise DataError(
                f"no dataset of {pipeline.names} with a {split} sample and a weight above 0"
            )
        self.probs = probs / probs.sum()
        self.offsets = np.concatenate([[0], np.cumsum(pipeline.counts)[:-1]])

    @property
    def names(self) -> list[str]:
        return self.pipeline.names

    def __iter__(self):
        return self

    def holdout(self) -> DeviceLoader:
        """A loader of the held-out episodes' windows (``DataConfig.holdout``) over the same
        decoded frames: its own generators, its ``step`` chooses the batch."""
        return DeviceLoader(self.pipeline, batch_size=self.batch_size, split="holdout")

    def fixed(self) -> DeviceLoader:
        """A second loader of this one's split over the same frames, whose ``step`` chooses
        the batch (batch k is the one this loader gives at step k), leaving this one's
        position alone: the held-out loss's training batches."""
        return DeviceLoader(self.pipeline, batch_size=self.batch_size, split=self.split)

    def _seed(self, *ids: int) -> list[int]:
        # The held-out stream draws from generators no training batch uses: (seed, step,
        # STREAM) and (seed, step, i, STREAM) against the training's (seed, step) and
        # (seed, step, i) with i < batch size < STREAM.
        stream = [] if self.split == "train" else [HOLDOUT_STREAM]
        return [self.pipeline.seed % (1 << 63), *ids, *stream]

    def rows(self, step: int) -> np.ndarray:
        """(B,) table rows of the batch of ``step``: dataset by probability, then uniform."""
        rng = np.random.default_rng(self._seed(step))
        d = rng.choice(len(self.probs), size=self.batch_size, p=self.probs)
        j = rng.integers(0, self.counts[d])
        if self.allowed is None:
            return self.offsets[d] + j
        return np.array([self.allowed[di][ji] for di, ji in zip(d, j, strict=True)], np.int64)

    def draws(self, step: int):
        """Each sample's augmentation draws: crop_u (B, V, 2), angle (B,), jitter (B, F, V, 4),
        from generator (seed, step, i): what decode_np.decode_sample draws with it."""
        out = []
        for i in range(self.batch_size):
            rng = np.random.default_rng(self._seed(step, i))
            out.append(decode_np._draws(self.cfg, rng))
        crop_u = np.stack([o[0] for o in out])
        angle = np.array([o[1] for o in out], np.float32)
        jit = np.ascontiguousarray(np.stack([o[2] for o in out]), dtype=np.float32)
        return crop_u, angle, jit

    def __next__(self) -> dict:
        p, t = self.pipeline, self.pipeline.table
        B, H = self.batch_size, self.cfg.window.H
        rows = self.rows(self.step)
        crop_u, angle, jit = self.draws(self.step)
        img_ids, dep_ids = t["image"][rows], t["depth"][rows]
        top = np.zeros((B, V), np.int32)
        left = np.zeros((B, V), np.int32)
        hw = np.zeros((B, V, H, 2), np.int64)
        for v, g in enumerate(p.geometry):
            if g is None:
                continue
            tp, lf, _, _ = anp.crop_box(
                g[0], g[1], self.sides[v], crop_u[:, v, 0], crop_u[:, v, 1], False
            )
            top[:, v], left[:, v] = tp, lf
            hw[:, v] = np.where((img_ids[:, 1:, v] >= 0)[..., None], np.array(g), 0)
        images, depth, mask = self._fn(
            list(p.frames),
            img_ids.astype(np.int32),
            dep_ids.astype(np.int32),
            top,
            left,
        )
        out = {k: t[k][rows] for k in SMALL}
        out["images"] = images
        if p.with_depth:
            out["depth"], out["depth_mask"] = depth, mask
            out["intrinsics"] = self._intrinsics(t["intrinsics"][rows], hw, crop_u, angle)
            out["extrinsics"] = t["extrinsics"][rows].astype(np.float32)
        out["dataset_id"] = t["dataset_id"][rows].astype(np.int32)
        out["language"] = np.array(
            [p.instructions[i] for i in t["language_id"][rows]], dtype=object
        )
        out["aug_angle"], out["aug_jitter"] = angle, jit
        self.last_meta = BatchMeta(
            dataset=[self.names[int(i)] for i in out["dataset_id"]],
            episode=[p.episodes[int(i)] for i in t["episode_id"][rows]],
            frame=t["frame"][rows].astype(np.int32),
        )
        self.step += 1
        return out

    def _intrinsics(self, k, hw, crop_u, angle):
        """(B, H, V, 3, 3) source intrinsics -> of the output frames (augment_np's, for
        every sample's frames at once; the rotation only on the external view)."""
        B, H = k.shape[:2]
        k_in = k.transpose(0, 2, 1, 3, 4).reshape(-1, 3, 3)  # (B, V, H) order
        per = (B, V, H)
        side = np.broadcast_to(np.float32(self.sides)[None, :, None], per).reshape(-1)
        top_u = np.broadcast_to(crop_u[:, :, 0, None], per).reshape(-1)
        left_u = np.broadcast_to(crop_u[:, :, 1, None], per).reshape(-1)
        views = np.arange(V)[None, :, None]
        ang = np.where(views == EXTERNAL, angle[:, None, None], np.float32(0))
        ang = np.broadcast_to(ang, per).reshape(-1).astype(np.float32)
        out = anp.transform_intrinsics(
            k_in, hw.reshape(-1, 2), side, top_u, left_u, False, ang, self.cfg.augment
        )
        return out.reshape(B, V, H, 3, 3).transpose(0, 2, 1, 3, 4)

    def close(self) -> None:
        """Nothing runs in the background; the device arrays go with the loader."""

    def save(self, path: str | Path) -> None:
        """Writes the step (the stream is a function of (seed, step)) to ``path``."""
        path = Path(path)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        state = {
            "step": self.step,
            "skipped": dict(self.skipped),
            "seed": self.pipeline.seed,
            "backend": "device",
        }
        (tmp / STATE_FILE).write_text(json.dumps(state) + "\n")
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)

    def restore(self, path: str | Path) -> None:
        """Continues from a :meth:`save` of a loader built with the same config."""
        path = Path(path)
        f = path / STATE_FILE
        if not f.is_file():
            raise FileNotFoundError(f"no loader checkpoint in {path} (missing {STATE_FILE})")
        state = json.loads(f.read_text())
        if state.get("backend") != "device":
            raise ValueError(
                f"{path}: a {state.get('backend', 'tfds')!r} loader checkpoint; this run's data "
                "backend is 'device' (resume with the backend it was saved with, or "
                "resume='reseed')"
            )
        if state["seed"] != self.pipeline.seed:
            raise ValueError(
                f"{path}: saved with seed {state['seed']}, this loader has {self.pipeline.seed}"
            )
        self.step = int(state["step"])
        self.skipped = collections.Counter(state["skipped"])


def loader_for_step(
    cfg, step: int = 0, *, process_index: int = 0, process_count: int = 1, **kw
) -> DeviceLoader:
    """As :func:`gam_jax.data.loader.loader_for_step`, for the device backend."""
    return at_step(
        DeviceLoader,
        build,
        cfg,
        step,
        process_index=process_index,
        process_count=process_count,
        **kw,
    )
