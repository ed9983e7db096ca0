"""DA3 depth on a generated scene: the quickest end-to-end check of an install.

    python launch/demo.py                                   # da3-small, random weights
    python launch/demo.py --checkpoint da3_giant.safetensors --config da3-giant

Builds the network (random init, or ``--checkpoint``: a gam_jax params file from
``launch/convert_da3.py`` or any DA3 checkpoint ``load_da3`` reads), renders a synthetic
multi-view scene on the CPU, runs the forward pass, prints depth statistics and writes
``<out>/demo.png`` (the input views above their predicted depth), then the next commands.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Literal

import numpy as np

# JAX and the model load inside main: ``--help`` and a mistyped option answer at once.

# What to run after the demo: demonstrations -> training -> evaluation (the demo preset of
# launch/pretrain.py reads runs/demo_data at 56 px, and writes the demonstrations if missing).
NEXT_STEPS = (
    (
        "python launch/make_demos.py --out runs/demo_data --episodes 6 --image-size 64",
        "expert demonstrations (RLDS)",
    ),
    ("python launch/pretrain.py", "train the demo preset on them"),
    ("python launch/evaluate.py POLICY_DIR --episodes 10", "its success in MJX"),
)


@dataclasses.dataclass(frozen=True)
class Args:
    """Runs DA3 on a generated multi-view scene and draws its depth."""

    config: str = "da3-small"
    """DA3 preset (da3-small, da3-base, da3-large, da3-giant)."""
    checkpoint: str | None = None
    """gam_jax params file, or a DA3 checkpoint file / directory / hub id."""
    views: int = 2
    """Views of the generated scene."""
    height: int = 224
    """Image height in pixels (a multiple of the patch size, 14)."""
    width: int = 224
    """Image width in pixels (a multiple of the patch size, 14)."""
    seed: int = 0
    """Seed of the random weights and of the scene."""
    dtype: Literal["float32", "bfloat16"] = "float32"
    """Backbone compute dtype (the depth head stays float32)."""
    attn_impl: Literal["xla", "cudnn"] = "xla"
    """Attention implementation (cudnn: GPU only)."""
    out: str = "runs/demo"
    """Directory of the picture ``demo.png``."""


def synthetic_views(views: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """A textured ground plane under a horizon and a few discs, seen from shifted cameras.

    Returns:
      uint8 (1, views, h, w, 3).
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    discs = [
        (
            rng.uniform(0.2, 0.8),
            rng.uniform(0.55, 0.85),
            rng.uniform(0.05, 0.12),
            rng.uniform(0, 255, 3),
        )
        for _ in range(3)
    ]
    out = np.empty((views, h, w, 3), np.float32)
    for v in range(views):
        shift = 0.08 * v
        horizon = 0.4 * h
        below = np.clip(yy - horizon, 1.0, None)
        depth = h / below  # ground plane: inverse distance from the horizon
        u = (xx / w - 0.5 + shift) * depth
        checker = ((np.floor(u * 4) + np.floor(depth * 2)) % 2) * 120 + 60
        img = np.where(yy[..., None] > horizon, checker[..., None], [150.0, 190.0, 235.0])
        for cx, cy, r, color in discs:
            inside = ((xx / w - cx + shift) ** 2 + (yy / h - cy) ** 2) < r**2
            img[inside] = color
        out[v] = img
    return out.clip(0, 255).astype(np.uint8)[None]


def _load(args: Args):
    """(DA3Config, params) of ``args``: a preset at random init, or a checkpoint."""
    import jax

    from gam_jax.models.da3 import DA3Config, get_config, init
    from gam_jax.utils.config import from_dict
    from gam_jax.weights import params_io
    from gam_jax.weights.da3 import load_da3

    overrides = dict(dtype=args.dtype, attn_impl=args.attn_impl)
    if args.checkpoint is None:
        cfg = get_config(args.config, **overrides)
        return cfg, init(cfg, jax.random.key(args.seed))
    if params_io.is_params_file(args.checkpoint):
        params, saved = params_io.load_params(args.checkpoint)
        cfg = from_dict(DA3Config, saved) if saved else get_config(args.config)
        return cfg.replace(**overrides), params
    params, name = load_da3(args.checkpoint, progress=True)
    return get_config(name, **overrides), params


# ColorBrewer "Spectral" (11 classes), red (near) to blue (far).
SPECTRAL = (
    (158, 1, 66), (213, 62, 79), (244, 109, 67), (253, 174, 97), (254, 224, 139),
    (255, 255, 191), (230, 245, 152), (171, 221, 164), (102, 194, 165), (50, 136, 189),
    (94, 79, 162),
)  # fmt: skip


def depth_colors(depth: np.ndarray) -> np.ndarray:
    """Colours depth maps for display: near red, far blue (Spectral), one scale for all.

    Args:
      depth: (..., H, W) float, > 0 where valid.

    Returns:
      (..., H, W, 3) uint8; inverse depth between its 2nd and 98th percentiles over all
      maps is spread over the colour map.
    """
    inv = 1.0 / np.maximum(depth, 1e-6)
    lo, hi = np.percentile(inv, [2, 98])
    t = np.clip((inv - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    try:
        from matplotlib import colormaps

        return (colormaps["Spectral"](1.0 - t)[..., :3] * 255).round().astype(np.uint8)
    except ImportError:  # matplotlib is optional: ColorBrewer's Spectral, interpolated
        ramp = np.array(SPECTRAL, np.float32)
        x = (1.0 - t) * (len(ramp) - 1)
        i = np.minimum(x.astype(np.int32), len(ramp) - 2)
        f = (x - i)[..., None]
        return ((1 - f) * ramp[i] + f * ramp[i + 1]).round().astype(np.uint8)


def picture(images: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The input views (top row) above their coloured depth (bottom row).

    Args:
      images: (V, H, W, 3) uint8.
      depth: (V, H, W) float.

    Returns:
      (2 (H + 4), V (W + 4), 3) uint8 (each tile framed by 2 grey pixels).
    """
    from gam_jax.sim import video

    tiles = np.concatenate([images, depth_colors(depth)], 0)
    return video.grid(tiles, cols=len(images))


def main(args: Args) -> int:
    import jax
    import jax.numpy as jnp

    from gam_jax.models.da3 import DA3
    from gam_jax.sim import video
    from gam_jax.utils.cli import user_errors

    t0 = time.time()
    with user_errors():  # unknown preset, missing or unreadable checkpoint, bad sizes
        cfg, params = _load(args)
        p = cfg.patch_size
        if args.height % p or args.width % p or min(args.height, args.width) < p:
            raise ValueError(
                f"--height {args.height} --width {args.width}: both must be positive "
                f"multiples of the patch size {p} (e.g. {max(p, args.height // p * p)})"
            )
        if args.views < 1:
            raise ValueError(f"--views must be >= 1, got {args.views}")
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
    images = synthetic_views(args.views, args.height, args.width, args.seed)
    t1 = time.time()
    forward = jax.jit(DA3(cfg).forward)
    out = jax.block_until_ready(forward(params, jnp.asarray(images)))
    t2 = time.time()
    out = jax.block_until_ready(forward(params, jnp.asarray(images)))
    t3 = time.time()
    depth, conf = np.asarray(out.depth), np.asarray(out.depth_conf)
    weights = "random init" if args.checkpoint is None else args.checkpoint
    print(
        f"DA3 {cfg.name} ({weights}): {n_params:,} params, {jax.default_backend()}, "
        f"dtype {cfg.dtype}, attention {cfg.attn_impl}"
    )
    print(
        f"images {images.shape} uint8; load {t1 - t0:.1f} s, first call (compile) "
        f"{t2 - t1:.1f} s, second call {1000 * (t3 - t2):.0f} ms"
    )
    for v in range(args.views):
        d = depth[0, v]
        print(
            f"view {v}: depth min {d.min():.4g} mean {d.mean():.4g} max {d.max():.4g} "
            f"std {d.std():.4g}; confidence mean {conf[0, v].mean():.4g}; "
            f"reference view {int(out.ref_view[0]) == v}"
        )
    if not np.isfinite(depth).all():
        raise RuntimeError("non-finite depth")
    path = video.write_png(Path(args.out) / "demo.png", picture(images[0], depth[0]))
    print(f"picture: {path} (input views above their predicted depth, near = red)")
    if args.checkpoint is None:
        print("(random weights: the numbers check the pipeline, not the depth quality)")
    print("next: demonstrations, training, evaluation (POLICY_DIR: printed by pretrain.py)")
    width = max(len(cmd) for cmd, _ in NEXT_STEPS)
    for cmd, what in NEXT_STEPS:
        print(f"  {cmd:{width}s}  # {what}")
    return 0


if __name__ == "__main__":
    from gam_jax.utils import cli

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cli.run(main, Args, description=__doc__)
