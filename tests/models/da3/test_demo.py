"""launch/demo.py, the README's main job, on a small input."""

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]


def test_demo_runs_and_prints_depth(capsys, tmp_path):
    from PIL import Image

    spec = importlib.util.spec_from_file_location("demo", ROOT / "launch" / "demo.py")
    demo = importlib.util.module_from_spec(spec)
    sys.modules["demo"] = demo  # dataclasses look their module up
    spec.loader.exec_module(demo)
    assert demo.main(demo.Args(views=2, height=56, width=84, out=str(tmp_path))) == 0
    out = capsys.readouterr().out
    assert "DA3 da3-small (random init): 25,932,862 params" in out
    assert out.count("depth min") == 2
    means = [float(m) for m in re.findall(r"depth min \S+ mean (\S+)", out)]
    assert len(means) == 2 and all(np.isfinite(m) and m > 0 for m in means)
    # The picture: both views (top row) above their depth (bottom row), 2 px frames.
    png = np.asarray(Image.open(tmp_path / "demo.png"))
    assert png.shape == (2 * (56 + 4), 2 * (84 + 4), 3) and png.dtype == np.uint8
    views = demo.synthetic_views(2, 56, 84)[0]
    np.testing.assert_array_equal(png[2:58, 2:86], views[0])
    np.testing.assert_array_equal(png[2:58, 90:174], views[1])
    depth_tile = png[62:118, 2:86].astype(int)
    assert depth_tile.std() > 5 and not np.array_equal(depth_tile, png[62:118, 90:174])
    # And what to do next: demonstrations, training, evaluation.
    for script in ("make_demos.py", "pretrain.py", "evaluate.py"):
        assert f"python launch/{script}" in out
    img = demo.synthetic_views(2, 56, 84)
    assert img.shape == (1, 2, 56, 84, 3) and img.dtype == np.uint8
    assert not np.array_equal(img[0, 0], img[0, 1])  # the views differ
