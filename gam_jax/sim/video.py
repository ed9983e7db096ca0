"""Rollout videos: a grid of environments as one MP4 (H.264 through PyAV, else MPEG-4 Part 2
through OpenCV), and PNG stills."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

GREEN, RED, GREY = (40, 200, 60), (220, 40, 40), (128, 128, 128)


def grid(
    frames: np.ndarray, cols: int | None = None, border: np.ndarray | None = None, pad: int = 2
) -> np.ndarray:
    """Tiles K images into one.

    Args:
      frames: (K, H, W, 3) uint8.
      cols: tiles per row (default ceil(sqrt(K))).
      border: optional (K, 3) uint8 colour of each tile's frame.
      pad: border width in pixels.

    Returns:
      (rows * (H + 2 pad), cols * (W + 2 pad), 3) uint8.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"grid expects (K, H, W, 3) frames, got shape {frames.shape}")
    K, H, W, _ = frames.shape
    cols = cols or grid_cols(K)
    rows = int(np.ceil(K / cols))
    th, tw = H + 2 * pad, W + 2 * pad
    # Tiles past K (only when K has no near-square factoring) are grey, not black.
    out = np.full((rows * th, cols * tw, 3), GREY, np.uint8)
    for k in range(K):
        r, c = divmod(k, cols)
        tile = out[r * th : (r + 1) * th, c * tw : (c + 1) * tw]
        tile[:] = GREY if border is None else border[k]
        tile[pad : pad + H, pad : pad + W] = frames[k]
    return out


def grid_cols(k: int, max_aspect: float = 3.0) -> int:
    """Tiles per row for ``k`` tiles: the smallest divisor of ``k`` at or above sqrt(k)
    whose rows x cols has no empty tile and is at most ``max_aspect`` wide (8 -> 4 x 2,
    9 -> 3 x 3, 12 -> 4 x 3); ceil(sqrt(k)) when there is none (7 -> 3, two left over)."""
    root = int(np.ceil(np.sqrt(k)))
    for c in range(root, k + 1):
        if k % c == 0 and c / (k // c) <= max_aspect:
            return c
    return root


def upscaled(image: np.ndarray, min_width: int = 800) -> np.ndarray:
    """``image`` (H, W, 3) enlarged by the smallest whole factor that makes it at least
    ``min_width`` wide (nearest neighbour: the rendered pixels stay sharp)."""
    f = max(1, -(-min_width // image.shape[1]))
    return np.repeat(np.repeat(image, f, axis=0), f, axis=1) if f > 1 else image


def write_mp4(path: str | os.PathLike, frames: np.ndarray, fps: float = 20.0) -> Path:
    """Writes (T, H, W, 3) uint8 frames as H.264 MP4 (atomically: temp file, rename).
    Odd sizes are padded by one pixel (H.264 needs even dimensions).

    Without PyAV the frames go through OpenCV's bundled FFmpeg as MPEG-4 Part 2 (``mp4v``:
    its wheels carry no H.264 encoder; players such as VLC and ffmpeg read it, browsers
    mostly not): the GPU image has OpenCV and not PyAV. ImportError when neither is there.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"write_mp4 expects (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    T, H, W, _ = frames.shape
    if H % 2 or W % 2:
        frames = np.pad(frames, ((0, 0), (0, H % 2), (0, W % 2), (0, 0)))
        H, W = frames.shape[1:3]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    try:
        import av
    except ImportError as e:
        try:
            import cv2
        except ImportError:
            raise ImportError(f"{e}; nor OpenCV (cv2) to fall back on") from e
        _write_mp4_opencv(cv2, tmp, frames, fps)
        tmp.replace(path)
        return path
    with av.open(str(tmp), mode="w") as box:
        stream = box.add_stream("libx264", rate=int(round(fps)))
        stream.width, stream.height = W, H
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "23"}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                box.mux(packet)
        for packet in stream.encode():
            box.mux(packet)
    tmp.replace(path)
    return path


def _write_mp4_opencv(cv2, tmp: Path, frames: np.ndarray, fps: float) -> None:
    _, H, W, _ = frames.shape
    out = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (W, H))
    if not out.isOpened():
        raise RuntimeError(f"OpenCV {cv2.__version__} could not open an mp4v writer for {tmp}")
    try:
        for f in frames:
            out.write(np.ascontiguousarray(f[..., ::-1]))  # OpenCV takes BGR
    finally:
        out.release()
    if not tmp.exists() or tmp.stat().st_size == 0:
        raise RuntimeError(f"OpenCV {cv2.__version__} wrote no frames to {tmp}")


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Writes an (H, W, 3) uint8 image as PNG (atomically)."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    Image.fromarray(np.asarray(image, np.uint8)).save(tmp, optimize=True)
    tmp.replace(path)
    return path
