"""The rotation and colour jitter of the paper's profile as JAX ops, for inside ``jit``.

With ``AugmentConfig.on_device`` the host pipeline stops after decoding, cropping and
resizing (and already applies the rotation to the intrinsics); each batch then carries
the draws it would have used, ``aug_angle`` (B,) and ``aug_jitter`` (B, H+1, V, 4),
and the trainer calls :func:`apply` inside its jitted step. The math is
:mod:`gam_jax.data.augment`'s own (its rotation taps, colour jitter, uint8 rounding and
depth threshold, run over jax.numpy through :data:`JNP`), so host and device modes are
the same augmentation; the device mode moves the costliest per-pixel work off the
host's cores.
"""

from __future__ import annotations

from gam_jax.data import augment as A


class _JaxNumpy:
    """jax.numpy, plus the contrast mean :func:`gam_jax.data.augment.color_jitter` asks
    of its array namespace."""

    def __getattr__(self, name):
        import jax.numpy as jnp

        return getattr(jnp, name)

    @staticmethod
    def mean_grey(x):
        import jax.numpy as jnp

        return jnp.mean(A._grey(x), axis=(1, 2, 3), keepdims=True)


JNP = _JaxNumpy()


def rotate(x, angle_deg):
    """(N, S, S, C) float rotated ``angle_deg`` (N,) counter-clockwise, zeros outside."""
    import jax
    import jax.numpy as jnp

    size = x.shape[1]

    def one(img, deg):
        out = jnp.zeros_like(img)
        for row, col, w in A.rotation_taps(size, deg, JNP):
            out = out + img[row, col] * w[..., None]
        return out

    return jax.vmap(one)(x, angle_deg)


def color_jitter(x, u, cfg):
    """(N, S, S, 3) in [0, 1], u (N, 4) uniforms -> jittered (torchvision semantics)."""
    return A.color_jitter(x, u, cfg, JNP)


def apply(batch: dict, cfg) -> dict:
    """Finishes the augmentation of a batch made with ``AugmentConfig.on_device``.

    Args:
      batch: ``images`` (B, F, V, S, S, 3) uint8, ``aug_angle`` (B,), ``aug_jitter``
        (B, F, V, 4), and optionally ``depth``/``depth_mask`` (B, H, V, S, S).
      cfg: the ``AugmentConfig`` the host pipeline used.
    Returns:
      the batch with rotated (external view) and jittered ``images`` (uint8 kept),
      rotated depth and mask, and the ``aug_`` keys removed.
    """
    import jax.numpy as jnp

    out = {k: v for k, v in batch.items() if not k.startswith("aug_")}
    imgs = batch["images"]
    B, F, V = imgs.shape[:3]
    x = imgs.astype(jnp.float32) / 255.0  # absent frames are zeros and stay zeros
    views = []
    for v in range(V):
        xv = x[:, :, v].reshape(B * F, *x.shape[3:])
        if v == 0 and cfg.rotation_deg > 0:
            xv = rotate(xv, jnp.repeat(batch["aug_angle"], F))
        u = batch["aug_jitter"][:, :, v].reshape(B * F, 4)
        xv = color_jitter(xv, u, cfg)
        views.append(xv.reshape(B, F, *xv.shape[1:]))
    out["images"] = A.to_uint8(jnp.stack(views, axis=2), JNP)
    if "depth" in batch and cfg.rotation_deg > 0:
        d, m = jnp.asarray(batch["depth"]), jnp.asarray(batch["depth_mask"])
        H = d.shape[1]
        stack = jnp.stack([d[:, :, 0] * m[:, :, 0], m[:, :, 0].astype(jnp.float32)], -1)
        stack = rotate(stack.reshape(B * H, *stack.shape[2:]), jnp.repeat(batch["aug_angle"], H))
        dep, mask = A.depth_from_stack(stack.reshape(B, H, *stack.shape[1:]), JNP)
        out["depth"] = d.at[:, :, 0].set(dep)
        out["depth_mask"] = m.at[:, :, 0].set(mask)
    return out
