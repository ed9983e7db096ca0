"""Batched camera rendering through MJX's Warp ray tracer (GPU, or slowly the CPU).

A :class:`Renderer` owns one Warp render context for a fixed number of worlds and one
square resolution; its :meth:`Renderer.render` runs inside ``jit`` on a batch of
``mjx.Data`` and returns uint8 RGB and metric depth for both cameras (view 0 external,
view 1 wrist) together with OpenCV intrinsics and camera-to-world extrinsics.

Per-world appearance (:class:`gam_jax.sim.perturb.Visual`) is written into the model
fields the renderer reads (lights, materials) and into the camera/light poses of the
data, so every world can look different inside one call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from gam_jax.data.converters.depth_render import intrinsics_from_fovy
from gam_jax.sim import scene
from gam_jax.sim.perturb import Visual

# MuJoCo cameras look along -z with y up; OpenCV cameras look along +z with y down.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0]).astype(np.float32)


def intrinsics(fovy_deg: np.ndarray, size: int) -> np.ndarray:
    """(V, 3, 3) pinhole intrinsics of square ``size`` images for vertical fields of view
    ``fovy_deg`` (V,), from the converters' depth renderer
    (:func:`~gam_jax.data.converters.depth_render.intrinsics_from_fovy`) so all simulator
    data share one convention: ``f = (S / 2) / tan(fovy / 2)``, principal point ``S / 2``
    with pixel ``(i, j)`` centred at ``(j + 0.5, i + 0.5)`` (Warp casts its rays through
    pixel centres)."""
    return np.stack([intrinsics_from_fovy(float(f), size) for f in np.asarray(fovy_deg)])


def extrinsics(cam_pos: jnp.ndarray, cam_mat: jnp.ndarray) -> jnp.ndarray:
    """(..., 4, 4) camera-to-world OpenCV extrinsics from MuJoCo camera poses
    (..., 3) and (..., 3, 3)."""
    R = cam_mat @ jnp.asarray(_MJ_TO_CV, cam_mat.dtype)
    top = jnp.concatenate([R, cam_pos[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.asarray([0, 0, 0, 1], R.dtype), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


class Renderer:
    """Warp batch renderer for ``num_worlds`` worlds at ``size`` x ``size``.

    Args:
      sc: the compiled scene.
      num_worlds: batch size it renders (fixed at creation, a Warp constraint).
      size: image side in pixels.
      depth: also render metric depth.
    """

    def __init__(self, sc: scene.Scene, num_worlds: int, size: int, depth: bool = True):
        if size < 8:
            raise ValueError(f"image size must be >= 8 pixels, got {size}")
        self.scene = sc
        self.num_worlds = int(num_worlds)
        self.size = int(size)
        self.depth = bool(depth)
        m = sc.model
        self._ctx = mjx.create_render_context(
            mjm=m,
            nworld=self.num_worlds,
            cam_res=(self.size, self.size),
            use_textures=True,
            use_shadows=False,
            render_rgb=True,
            render_depth=self.depth,
            enabled_geom_groups=[0, 1, 2],
        )
        self._rc = self._ctx.pytree()
        cams = sc.camera_ids
        self.intrinsics = intrinsics(m.cam_fovy[cams], self.size)
        self._cam_body = int(m.cam_bodyid[cams[1]])
        self._wrist_pos = np.array(m.cam_pos[cams[1]], np.float32)
        self._wrist_mat = _quat2mat(m.cam_quat[cams[1]])

    def camera_poses(self, d, vis: Visual) -> tuple[jnp.ndarray, jnp.ndarray]:
        """(V, 3) positions and (V, 3, 3) orientations (MuJoCo axes) of one world."""
        bpos, bmat = d.xpos[self._cam_body], d.xmat[self._cam_body]
        wpos = bpos + bmat @ jnp.asarray(self._wrist_pos, bpos.dtype)
        wmat = bmat @ jnp.asarray(self._wrist_mat, bmat.dtype)
        return jnp.stack([vis.cam_pos, wpos]), jnp.stack([vis.cam_mat, wmat])

    def render(self, mx, d, vis: Visual):
        """Renders a batch of worlds (call inside ``jit``).

        Args:
          mx: the MJX model (closed over by the caller's jit).
          d: batched ``mjx.Data`` of ``num_worlds`` worlds, after kinematics.
          vis: batched :class:`Visual` (leading axis ``num_worlds``).

        Returns:
          dict with ``images`` (N, V, S, S, 3) uint8, ``depth`` (N, V, S, S) float32
          metres (0 = no surface; absent if depth is off), ``intrinsics`` (N, V, 3, 3),
          ``extrinsics`` (N, V, 4, 4) camera-to-world.
        """
        n = d.qpos.shape[0]
        if n != self.num_worlds:
            raise ValueError(f"renderer was built for {self.num_worlds} worlds, got {n}")
        rc = self._rc

        def one(d, vis):
            cpos, cmat = self.camera_poses(d, vis)
            d = d.replace(cam_xpos=cpos, cam_xmat=cmat)
            d = d.tree_replace({"_impl.light_xdir": vis.light_dir})
            m = mx.tree_replace(
                {
                    "light_diffuse": vis.light_diffuse,
                    "light_ambient": vis.light_ambient,
                    "mat_rgba": vis.mat_rgba,
                    "mat_texid": vis.mat_texid,
                }
            )
            d = mjx.refit_bvh(m, d, rc)
            rgb, depth, _ = mjx.render(m, d, rc)
            return rgb, depth, cpos, cmat

        rgb, depth, cpos, cmat = jax.vmap(one)(d, vis)
        S, V = self.size, 2
        rgb = rgb.reshape(n, V, S, S)
        images = jnp.stack([(rgb >> 16) & 0xFF, (rgb >> 8) & 0xFF, rgb & 0xFF], axis=-1).astype(
            jnp.uint8
        )
        out = {
            "images": images,
            "intrinsics": jnp.broadcast_to(jnp.asarray(self.intrinsics), (n, V, 3, 3)),
            "extrinsics": extrinsics(cpos, cmat).astype(jnp.float32),
        }
        if self.depth:
            out["depth"] = depth.reshape(n, V, S, S).astype(jnp.float32)
        return out


def _quat2mat(q) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, np.float64))
    return out.reshape(3, 3).astype(np.float32)
