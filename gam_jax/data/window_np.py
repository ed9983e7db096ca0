"""The numpy twin of :mod:`gam_jax.data.window` (the Grain backend's windowing).

Same sample geometry, same masks, same placeholder for an unusable episode, from a
standard trajectory of numpy arrays (``gam_jax/data/episode_record.py``); the
anchors come from :meth:`WindowConfig.anchor_range`, which both backends share.
``tests/data/test_grain.py`` checks it against the TensorFlow version sample by sample.
"""

from __future__ import annotations

import numpy as np

from gam_jax.data.window import WindowConfig

PASS_THROUGH = ("view_mask", "action_dim_mask", "language", "episode", "problem")


def anchors(T: int, cfg: WindowConfig) -> np.ndarray:
    """(N,) int current anchors of an episode of ``T`` steps (empty when too short)."""
    lo, hi = cfg.anchor_range(T)
    return np.arange(lo, max(hi + 1, lo), cfg.stride)


def problem(traj: dict, cfg: WindowConfig) -> bytes:
    """Why the trajectory gives no sample (b"" if it gives some): as ``window.samples``."""
    p = traj["problem"]
    if p:
        return p
    T = int(traj["action"].shape[0])
    if anchors(T, cfg).size == 0:
        return (
            f"episode has {T} steps, fewer than the {cfg.min_frames()} one window needs "
            f"(H={cfg.H}, C={cfg.C}, pad_start={cfg.pad_start}, pad_end={cfg.pad_end})"
        ).encode()
    return b""


def num_samples(T: int, bad: bool, cfg: WindowConfig) -> int:
    """Samples an episode gives: one placeholder if unusable or too short."""
    return 1 if bad else max(1, anchors(T, cfg).size)


def _frames(rows: list, idx: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(n, 2) object array of encoded frames at clamped ``idx``, b"" where not ``ok``."""
    out = np.empty((len(idx), 2), dtype=object)
    last = len(rows) - 1
    for i, (j, good) in enumerate(zip(idx, ok, strict=True)):
        row = rows[min(max(int(j), 0), last)] if good and last >= 0 else (b"", b"")
        out[i, 0], out[i, 1] = row[0], row[1]
    return out


def _gather(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    if x.shape[0] == 0:  # a zero-length trajectory: one zero row, as window._one_row
        x = np.zeros((1, *x.shape[1:]), x.dtype)
    return x[np.clip(idx, 0, x.shape[0] - 1)]


def window(traj: dict, t_cur: int, cfg: WindowConfig) -> dict:
    """The sample of ``traj`` (normalised standard trajectory) at current anchor ``t_cur``.

    Returns the keys of ``window.window``: image (H+1, 2) and depth (H, 2) encoded
    frames (object arrays of bytes), intrinsics (H, 2, 3, 3), extrinsics (H, 2, 4, 4),
    proprio (H, 7), prev_actions / actions (H, C, 7), action_pad_mask (H, C),
    step_mask / next_frame_mask (H,), frame (), plus the pass-through keys.
    """
    H, C = cfg.H, cfg.C
    T = int(traj["action"].shape[0])
    f = t_cur - (H - 1 - np.arange(H + 1)) * C
    frame_ok = f >= 0
    step_ok = frame_ok[:H]
    nxt = f[1:]
    okf = frame_ok[1:].astype(np.float32)[:, None, None, None]
    step_f = step_ok.astype(np.float32)
    a_idx = f[:H, None] + np.arange(C)[None, :]
    p_idx = a_idx - C
    act = traj["action"]
    out = {
        "image": _frames(traj["image"], f, frame_ok),
        "depth": _frames(traj["depth"], nxt, frame_ok[1:]),
        "intrinsics": _gather(traj["intrinsics"], nxt) * okf,
        "extrinsics": _gather(traj["extrinsics"], nxt) * okf,
        "proprio": _gather(traj["proprio"], f[:H]) * step_f[:, None],
        "prev_actions": _gather(act, p_idx) * (p_idx >= 0).astype(np.float32)[..., None],
        "actions": _gather(act, a_idx)
        * (step_f[:, None, None] * (a_idx >= 0).astype(np.float32)[..., None]),
        "action_pad_mask": step_ok[:, None] & (a_idx <= T - 1),
        "step_mask": step_ok,
        "next_frame_mask": (nxt >= 0) & (nxt <= T - 1),
        "frame": np.int32(t_cur),
    }
    out.update({k: traj[k] for k in PASS_THROUGH})
    return out


def sample(traj: dict, k: int, cfg: WindowConfig) -> dict:
    """The ``k``-th sample of ``traj`` in anchor order, or its single placeholder.

    A placeholder (unusable or too short episode) is the window at anchor 0 with every
    frame blanked and ``problem`` set, so the loader reports or counts it.
    """
    why = problem(traj, cfg)
    if why:
        s = window(traj, 0, cfg)
        s["image"][:] = b""
        s["depth"][:] = b""
        s["problem"] = why
        return s
    return window(traj, int(anchors(int(traj["action"].shape[0]), cfg)[k]), cfg)
