"""rollouts.png: the filmed episodes without an empty (black) tile, at a size one can look
at (the demo films 8 episodes at 96 px: a 3 x 3 grid of 300 px had one black tile)."""

from __future__ import annotations

import numpy as np
from PIL import Image

from gam_jax.sim import report, video


def test_grid_layout_has_no_empty_tile():
    assert [video.grid_cols(k) for k in (1, 2, 4, 6, 8, 9, 12, 16)] == [1, 2, 2, 3, 4, 3, 4, 4]
    frames = np.full((8, 6, 5, 3), 200, np.uint8)
    g = video.grid(frames, pad=1)
    assert g.shape == (2 * 8, 4 * 7, 3)
    assert not (g == 0).all(-1).any()  # no black pixel: every tile is a frame
    g7 = video.grid(frames[:7], pad=1)  # 7 has no factoring: 3 x 3, two tiles grey
    assert not (g7 == 0).all(-1).any()


def test_rollouts_still_is_enlarged_and_full(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(1, 255, (3, 8, 96, 96, 3), dtype=np.uint8)  # (T, envs, H, W, 3)
    results = {"frames": frames, "video_success": np.arange(8) % 2 == 0}
    files = report.write_rollouts(results, tmp_path, fps=10)
    still = np.asarray(Image.open(files["still"]).convert("RGB"))
    assert still.shape[1] >= report.STILL_MIN_WIDTH
    assert still.shape[1] > 2 * still.shape[0] * 0.9  # 4 x 2 tiles, not 3 x 3
    assert not (still == 0).all(-1).any()
