"""The grain backend runs where TensorFlow (and TFDS) cannot be imported.

A subprocess hides ``tensorflow*`` from the import system before anything else runs:
the path finder is replaced by one that does not see those packages, so ``import
tensorflow`` fails with ModuleNotFoundError and ``importlib.util.find_spec`` says it
is not installed (exactly what a machine without TensorFlow shows; raising from a
finder instead would break libraries that merely probe for it). The subprocess
builds the grain loader through the trainer's ``make_loader``, takes augmented batches
with depth, resumes from a saved state, and reports; any import of TensorFlow on the
way fails the test.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent(
    """
    import sys
    from importlib.machinery import PathFinder

    BLOCKED = ("tensorflow", "tensorflow_datasets", "tf_keras", "keras")
    attempts = []

    class HideTensorFlow(PathFinder):
        @classmethod
        def find_spec(cls, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                attempts.append(name)
                return None
            return PathFinder.find_spec(name, path, target)

    sys.meta_path[:] = [HideTensorFlow if f is PathFinder else f for f in sys.meta_path]
    try:
        import tensorflow  # noqa: F401
        raise SystemExit("the blocker did not hide tensorflow")
    except ModuleNotFoundError:
        pass
    attempts.clear()

    import dataclasses, json, tempfile
    import numpy as np
    from gam_jax import batch
    from gam_jax.data.augment import AugmentConfig
    from gam_jax.data.config import DataConfig, MixtureConfig
    from gam_jax.data.window import WindowConfig
    from gam_jax.models.gam import get_config
    from gam_jax.train.config import TrainConfig
    from gam_jax.train.data import make_loader

    root = sys.argv[1]
    data = DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix", "robocasa365_fix", "bridge_dataset")),
        data_dir=root, backend="grain", augment=AugmentConfig(image_size=28),
        window=WindowConfig(H=2, C=4), parallel=2, seed=5,
    )
    model = get_config("gam-small", history=2, chunk=4, image_size=28)
    cfg = TrainConfig(model=model, data=data, batch_size=6)
    loader = make_loader(cfg, 0, process_index=0, process_count=1)
    out = {"loader": type(loader).__name__, "shapes": {}}
    b = next(loader)
    batch.validate(b, H=2, V=2, C=4, S=28, batched=True)
    out["shapes"] = {k: list(np.shape(v)) for k, v in b.items()}
    out["jittered"] = float(np.std(b["images"].astype(np.float32)))
    with tempfile.TemporaryDirectory() as d:
        loader.save(d + "/s")
        want = next(loader)
        again = make_loader(cfg, 0, process_index=0, process_count=1)
        again.restore(d + "/s")
        got = next(again)
        out["resumed"] = all(np.array_equal(want[k], got[k]) for k in want)
    out["tf_imported"] = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    out["attempts"] = sorted(set(attempts))
    print("RESULT " + json.dumps(out))
    """
)


def test_grain_path_without_tensorflow(ar_root, tmp_path):
    script = tmp_path / "no_tf.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, str(script), str(ar_root)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT ") :])
    assert out["loader"] == "GrainLoader"
    assert out["tf_imported"] == []
    assert out["shapes"]["images"] == [6, 3, 2, 28, 28, 3]
    assert out["shapes"]["depth"] == [6, 2, 2, 28, 28]
    assert out["jittered"] > 1.0
    assert out["resumed"] is True
    # Nothing even tried to import TensorFlow (a probe would be listed here).
    assert out["attempts"] == []
