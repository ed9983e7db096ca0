"""The numpy twin of ``pipeline.decode_fn``: an encoded window -> a canonical sample.

Input: a sample of :func:`gam_jax.data.window_np.sample` (normalised, frames still
encoded) with ``dataset_id`` set. Output: the ``gam_jax/batch.py`` layout (stage
"host") plus ``_episode``, ``_frame``, ``_problem``, ``_problem_key`` (the loader's
meta keys), exactly the keys the tf.data path emits.
"""

from __future__ import annotations

import numpy as np

from gam_jax.data import augment as A
from gam_jax.data import augment_np as anp
from gam_jax.data.augment import EXTERNAL
from gam_jax.data.config import DataConfig

V = anp.V


def _draws(cfg: DataConfig, rng: np.random.Generator | None):
    """crop (V, 2), angle, jitter (F, V, 4) uniforms; fixed ones without ``rng``."""
    a, H = cfg.augment, cfg.window.H
    F = H + 1
    if rng is None:  # evaluation: nothing is random (centre crop, no rotation or jitter)
        return np.zeros((V, 2), np.float32), np.float32(0), np.zeros((F, V, 4), np.float32)
    crop_u = rng.random((V, 2), dtype=np.float32)
    angle = np.float32(rng.uniform(-a.rotation_deg, a.rotation_deg))
    jit = rng.random((F if a.jitter_per_frame else 1, V, 4), dtype=np.float32)
    return crop_u, angle, np.broadcast_to(jit, (F, V, 4))


def decode_sample(
    s: dict,
    cfg: DataConfig,
    *,
    with_depth: bool,
    image_keys: tuple,
    depth_keys: tuple,
    rng: np.random.Generator | None,
) -> dict:
    """One encoded sample -> canonical sample (see module docstring).

    Args:
      s: window_np sample: image (H+1, 2) / depth (H, 2) bytes, intrinsics (H, 2, 3, 3),
        extrinsics (H, 2, 4, 4), proprio (H, 7), actions (H, C, 7), ...
      cfg: the data config (its ``augment``, ``window``, ``train``).
      with_depth: emit depth, depth_mask, intrinsics, extrinsics.
      image_keys, depth_keys: the dataset's [external, wrist] keys (error messages).
      rng: the sample's generator when training, None in evaluation.
    """
    a, train = cfg.augment, cfg.train
    H, C, size = cfg.window.H, cfg.window.C, a.image_size
    F = H + 1
    crop_u, angle, jit = _draws(cfg, rng if train else None)
    host_aug = train and not a.on_device
    rotate_views = [host_aug and v == EXTERNAL and a.rotation_deg > 0 for v in range(V)]
    sides = anp.view_params(a, train)
    angles = [angle if (train and v == EXTERNAL) else np.float32(0) for v in range(V)]
    centre = not train

    frames = np.zeros((V, F, size, size, 3), np.uint8)
    hw = np.zeros((V, F, 2), np.int64)
    present = np.zeros((V, F), bool)
    ok = np.zeros((V, F), bool)
    for v in range(V):
        p = (sides[v], crop_u[v, 0], crop_u[v, 1], centre)
        for f in range(F):
            enc = s["image"][f, v]
            present[v, f], ok[v, f] = anp.frame_status(enc)
            frames[v, f], hw[v, f] = anp.prepare_rgb(enc, ok[v, f], p, a, train)

    if host_aug and (a.jitters or any(rotate_views)):
        images = np.stack(
            [
                anp.finish_view(frames[v], ok[v], angle, jit[:, v], a, rotate_views[v])
                for v in range(V)
            ],
            axis=1,
        )
    else:
        images = frames.transpose(1, 0, 2, 3, 4)
    out = {
        "images": np.ascontiguousarray(images),
        **{k: s[k] for k in ("view_mask", "step_mask", "next_frame_mask", "proprio")},
        "prev_actions": s["prev_actions"],
        **{k: s[k] for k in ("actions", "action_pad_mask", "action_dim_mask")},
        "dataset_id": np.int32(s["dataset_id"]),
        "language": s["language"],
    }
    bad_img = (present & ~ok).T  # (F, V)
    bad_depth = np.zeros((H, V), bool)
    if with_depth:
        stack = np.zeros((V, H, size, size, 2), np.float32)
        d_present = np.zeros((V, H), bool)
        d_ok = np.zeros((V, H), bool)
        for v in range(V):
            p = (sides[v], crop_u[v, 0], crop_u[v, 1], centre)
            for h in range(H):
                enc = s["depth"][h, v]
                d_present[v, h] = len(enc) > 0
                d_ok[v, h] = d_present[v, h] and anp.is_png(enc)
                good = d_ok[v, h] and ok[v, h + 1]
                stack[v, h] = anp.prepare_depth(enc, good, hw[v, h + 1], p, a)
        depth, mask = [], []
        for v in range(V):
            x = stack[v]
            if host_aug and rotate_views[v]:
                x = anp.rotate(x, angle)
            d, m = A.depth_from_stack(x, anp.NP)
            depth.append(d.astype(np.float32))
            mask.append(m)
        out["depth"], out["depth_mask"] = np.stack(depth, 1), np.stack(mask, 1)
        k_in = s["intrinsics"].transpose(1, 0, 2, 3).reshape(-1, 3, 3)  # view-major
        rep = np.repeat
        k_out = anp.transform_intrinsics(
            k_in,
            hw[:, 1:].reshape(-1, 2),
            rep(np.float32(sides), H),
            rep(crop_u[:, 0], H),
            rep(crop_u[:, 1], H),
            centre,
            rep(np.float32(angles), H),
            a,
        )
        out["intrinsics"] = k_out.reshape(V, H, 3, 3).transpose(1, 0, 2, 3)
        out["extrinsics"] = s["extrinsics"].astype(np.float32)
        bad_depth = (d_present & ~d_ok).T
    out["_problem"], out["_problem_key"] = _first_problem(
        s, bad_img, bad_depth, image_keys, depth_keys, H, C
    )
    if train and a.on_device:
        out["aug_angle"] = angle
        out["aug_jitter"] = np.ascontiguousarray(jit)
    out["_episode"] = s["episode"]
    out["_frame"] = np.int32(s["frame"])
    return out


def _first_problem(s, bad_img, bad_depth, image_keys, depth_keys, H, C):
    """(problem, key) bytes naming the first unreadable frame (as the tf.data path)."""
    if s["problem"]:
        return s["problem"], b""
    flat = np.concatenate([bad_img.reshape(-1), bad_depth.reshape(-1)])
    if not flat.any():
        return b"", b""
    first = int(np.argmax(flat))
    n_img = (H + 1) * V
    is_img = first < n_img
    j = first // V if is_img else (first - n_img) // V + 1
    v = first % V
    key = (image_keys if is_img else depth_keys)[v]
    step = int(s["frame"]) - (H - 1 - j) * C
    msg = f"unreadable encoded frame (not a complete JPEG/PNG) at step {step}"
    return msg.encode(), (f"steps/observation/{key}" if key else "").encode()
