"""The GAM network in PyTorch and strict loading of an exported directory.

State dict: ``da3.*`` (the DA3 package's names: ``backbone.pretrained.*``, ``head.*``),
``predictor.*`` and ``action_head.*`` (the reference GAM's names).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from . import files
from .action_head import ActionHead
from .config import ModelSpec
from .da3 import DA3
from .predictor import Predictor


class GAM(nn.Module):
    """DA3 (shallow encoder, deep decoder, depth head) + predictor + action head."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.da3 = DA3(spec.backbone)
        self.predictor = Predictor(spec)
        self.action_head = ActionHead(spec)


def _fmt(items: list[str], limit: int = 20) -> str:
    more = f"\n    ... and {len(items) - limit} more" if len(items) > limit else ""
    return "\n    " + "\n    ".join(items[:limit]) + more


def load_weights(model: nn.Module, tensors: Mapping[str, torch.Tensor], where: str) -> None:
    """Copies ``tensors`` into ``model``; every missing, unexpected or mis-shaped key is an
    error listing them by name."""
    want = model.state_dict()
    missing = sorted(k for k in want if k not in tensors)
    unexpected = sorted(k for k in tensors if k not in want)
    bad = [
        f"{k}: file {tuple(tensors[k].shape)}, model {tuple(want[k].shape)}"
        for k in sorted(want)
        if k in tensors and tuple(tensors[k].shape) != tuple(want[k].shape)
    ]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} key(s):{_fmt(missing)}")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} key(s):{_fmt(unexpected)}")
    if bad:
        problems.append(f"mis-shaped {len(bad)} key(s):{_fmt(bad)}")
    if problems:
        raise ValueError(f"{where} does not match the config:\n  " + "\n  ".join(problems))
    with torch.no_grad():
        for k, p in want.items():
            p.copy_(tensors[k].to(p.dtype))


def load_model(
    directory: str | Path,
    *,
    device: str | torch.device = "cpu",
    dtype=torch.float32,
    verify: bool = True,
) -> tuple[GAM, dict, dict]:
    """The network of an exported ``torch`` directory.

    Args:
      directory: written by ``launch/export.py --format torch``.
      device: where the parameters go.
      dtype: parameter and compute dtype (float32 reproduces gam_jax; a bfloat16 file
        is upcast unless bfloat16 is asked for).
      verify: check the sha256 of every file read against ``manifest.json`` first
        (False skips it: hashing a giant's weights takes seconds).

    Returns:
      (model in eval mode, config.json dict, normalization.json dict).
    """
    directory = Path(directory)
    config, stats, tensors = files.read_export(directory, verify_files=verify)
    spec = ModelSpec.from_dict(config["model"])
    with torch.device("meta"):
        model = GAM(spec)
    model = model.to_empty(device="cpu").to(dtype)
    load_weights(model, tensors, str(directory / files.WEIGHTS_FILE))
    return model.to(device).eval(), config, stats
