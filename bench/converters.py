"""Converter speeds on this machine: MuJoCo depth rendering and the RLDS writer.

    python bench/converters.py --out bench/results/converters_cpu.json

* depth: frames/s of :class:`SceneRenderer` at S x S for robosuite's Panda (its real
  meshes from the installed robosuite, on a floor, one camera), per backend, and the
  fraction of pixels where the GL and ray-cast depths agree within 1 mm;
* writer: sim-layout frames/s of :class:`RLDSWriter` (2 JPEG q95 + 2 uint16 PNG +
  serialisation per frame) and bytes per frame.

The JSON records the machine (CPU count, load average: shared machines run slower),
versions and the date.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import tyro

from gam_jax.data.converters import depth_render, mjcf_assets
from gam_jax.data.writer import RLDSWriter


@dataclasses.dataclass(frozen=True)
class Args:
    out: str = "bench/results/converters_cpu.json"
    size: int = 224
    frames: int = 20
    """Frames per measurement (after one warm-up frame)."""


def panda_scene():
    mujoco = depth_render.mujoco
    root = mjcf_assets.package_dir("robosuite")
    if root is None:
        raise SystemExit("needs robosuite's assets (pip install --no-deps robosuite)")
    spec = mujoco.MjSpec.from_file(str(root / "models/assets/robots/panda/robot.xml"))
    w = spec.worldbody
    w.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], group=1)
    w.add_camera(name="agentview", pos=[1.0, 0, 1.2], xyaxes=[0, 1, 0, -0.6, 0, 0.8], fovy=45)
    w.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    return spec.compile()


def bench_depth(size: int, frames: int) -> dict:
    m = panda_scene()
    rng = np.random.default_rng(0)
    states = np.zeros((frames, 1 + m.nq + m.nv))
    states[:, 1 : 1 + m.nq] = rng.uniform(-0.5, 0.5, (frames, m.nq))
    out, depth = {}, {}
    for backend in ("gl", "raycast"):
        with depth_render.SceneRenderer(
            m, ["agentview"], size, backend=backend, visible_groups=(0, 1, 2)
        ) as r:
            r.render_states(states[:1])
            t = time.perf_counter()
            depth[backend] = r.render_states(states).depth
            out[f"{backend}_frames_per_s"] = frames / (time.perf_counter() - t)
    agree = np.abs(depth["gl"] - depth["raycast"]) < 1e-3
    out["gl_raycast_agree_1mm"] = float(agree.mean())
    out["valid_fraction"] = float((depth["gl"] > 0).mean())
    out.update(meshes=int(m.nmesh), geoms=int(m.ngeom))
    return out


def bench_writer(size: int, frames: int) -> dict:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:size, :size]
    img = (np.sin(xx / 9.0)[..., None] * 60 + np.cos(yy / 7.0)[..., None] * 60 + 128) + rng.normal(
        0, 4, (size, size, 3)
    )
    img = img.clip(0, 255).astype(np.uint8)
    depth = (0.6 + 0.4 * xx / size + 0.1 * np.sin(yy / 11.0)).astype(np.float32)
    steps = {
        "image_external": np.repeat(img[None], frames, 0),
        "image_wrist": np.repeat(img[None, ::-1], frames, 0),
        "depth_external": np.repeat(depth[None], frames, 0),
        "depth_wrist": np.repeat(depth[None].T[None, ..., 0] * 0.5, frames, 0),
        "proprio": rng.normal(size=(frames, 7)),
        "action": rng.normal(size=(frames, 7)),
    }
    with tempfile.TemporaryDirectory() as d:
        with RLDSWriter(d, "bench", image_size=size, progress=False) as w:
            w.add_episode("warm", {k: v[:1] for k, v in steps.items()}, language="x")
            t = time.perf_counter()
            w.add_episode("ep", steps, language="x")
            dt = time.perf_counter() - t
        nbytes = sum(p.stat().st_size for p in Path(d, "bench/1.0.0").glob("*tfrecord*"))
    return {"frames_per_s": frames / dt, "bytes_per_frame": nbytes / (frames + 1)}


def main(args: Args) -> dict:
    import mujoco
    import tensorflow as tf

    result = {
        "name": "converters_cpu",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "card": "CPU only (no accelerator)",
        "machine": {
            "cpu_count": os.cpu_count(),
            "loadavg_before": os.getloadavg(),
            "processor": platform.processor() or platform.machine(),
        },
        "versions": {
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "tensorflow": tf.__version__,
            "numpy": np.__version__,
            "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
        },
        "size": args.size,
        "frames": args.frames,
        "depth_render_panda_1_camera": bench_depth(args.size, args.frames),
        "writer_sim_layout": bench_writer(args.size, args.frames),
    }
    result["machine"]["loadavg_after"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")
    print(text)
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
