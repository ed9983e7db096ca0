"""One declaration of the tiny model (the ``gam-tiny`` model preset and the ``tiny``
training preset), used by the trainer tests and the notebooks; one of the giant model."""

from __future__ import annotations

import json
from pathlib import Path

from gam_jax.models import gam
from gam_jax.train import config as C
from tests.train import tiny

ROOT = Path(__file__).resolve().parents[2]


def test_tiny_preset_is_the_tests_model():
    cfg = C.get_config("tiny")
    assert cfg.model == gam.get_config("gam-tiny") and cfg.source == "synthetic"
    assert cfg.model.backbone.name == "da3-tiny" and cfg.model.backbone.width == 64
    assert tiny.train_config("/tmp/x").model == cfg.model
    assert tiny.model(depth_loss=True).loss.lambda_depth == 3.0


def test_notebooks_use_the_preset_instead_of_a_copy():
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        code = "\n".join(
            "".join(c["source"]) for c in json.loads(path.read_text())["cells"]
            if c["cell_type"] == "code"
        )  # fmt: skip
        assert "def tiny_gam" not in code and "width=64" not in code, path.name


def test_giant_presets_share_one_model_declaration():
    pre, post = C.get_config("gam-giant-pretrain"), C.get_config("gam-giant-posttrain")
    assert pre.model == C.giant_model() and post.model == C.giant_model(history=1)
    # The post-training optimiser is the pretraining one with its own schedule.
    assert (post.optim.eps, post.optim.clip_norm, post.optim.weight_decay) == (1e-6, 1.0, 0.0)
    assert post.optim.lr_mult_action_head == pre.optim.lr_mult_action_head == 10.0


def test_evaluation_and_trainer_do_not_import_each_other():
    """Their shared helpers live in gam_jax.train.policies; the trainer alone imports the
    evaluation (lazily, when eval.every > 0)."""
    import ast

    def imports(name: str) -> set[str]:
        """Modules ``gam_jax/train/<name>.py`` imports (``from a import b``: a and a.b)."""
        tree = ast.parse((ROOT / "gam_jax" / "train" / f"{name}.py").read_text())
        out = set()
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.module:
                out |= {n.module} | {f"{n.module}.{a.name}" for a in n.names}
            elif isinstance(n, ast.Import):
                out |= {a.name for a in n.names}
        return out

    assert "gam_jax.train.trainer" not in imports("evaluation")
    assert "gam_jax.train.policies" in imports("evaluation") & imports("trainer")
