"""How much of a run's action loss needs the images: the training loss of predictors that
never look at them, on the run's own training batches.

The first-hour policy reaches an action loss (L1 of standardised actions, direct + refine)
of ~0.06 yet solves only the tasks a fixed trajectory solves. Its inputs include the
previous C actions (the paper's action history), and a demonstration's actions change
slowly, so a policy can lower the loss by continuing what it did, without locating any
object: behaviour cloning's copycat failure. This measures, on batches from the run's own
loader (``--data.*`` as for ``launch/pretrain.py``; the device or grain backend, no model):

  ``mean``        predict 0 (the standardised mean action)
  ``hold_last``   every future action = the last previous action, prev_actions[h, C-1]
  ``prev_chunk``  future action c = previous action c (the last chunk repeated)
  ``extrapolate`` the last previous action plus c+1 times its last difference

each as the masked L1 the trainer's ``loss_action_direct`` is (compare with half the logged
``loss_action``, which is direct + refine). A copy baseline at or below the policy's loss
says the history alone explains the loss the run reached.

    python -m bench.action_baselines --preset first-hour-gpu --data.data-dir DIR [--batches 20]
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np


def masked_l1(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """Mean |pred - target| over ``mask`` (all (B, H, C, A)), as ``losses.action_l1``."""
    m = mask.astype(np.float64)
    return float((np.abs(pred - target) * m).sum() / max(m.sum(), 1.0))


def baselines(batch: dict) -> dict[str, float]:
    """The four history-only predictors' L1 on one model-stage batch (see gam_jax.batch)."""
    prev = np.asarray(batch["prev_actions"], np.float64)  # (B, H, C, A)
    tgt = np.asarray(batch["actions"], np.float64)
    mask = (
        np.asarray(batch["step_mask"], bool)[:, :, None, None]
        & np.asarray(batch["action_pad_mask"], bool)[..., None]
        & np.asarray(batch["action_dim_mask"], bool)[:, None, None, :]
    )
    C = prev.shape[2]
    last = prev[:, :, -1:, :]
    slope = prev[:, :, -1:, :] - prev[:, :, -2:-1, :]
    ahead = np.arange(1, C + 1, dtype=np.float64)[None, None, :, None]
    return {
        "mean": masked_l1(np.zeros_like(tgt), tgt, mask),
        "hold_last": masked_l1(np.broadcast_to(last, tgt.shape), tgt, mask),
        "prev_chunk": masked_l1(prev, tgt, mask),
        "extrapolate": masked_l1(last + ahead * slope, tgt, mask),
    }


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from gam_jax.train import config as train_config
    from gam_jax.train.data import make_loader
    from gam_jax.utils.cli import split_preset

    argv = list(sys.argv[1:] if argv is None else argv)
    batches = 20
    if "--batches" in argv:
        i = argv.index("--batches")
        batches = int(argv[i + 1])
        del argv[i : i + 2]
    preset, argv = split_preset(argv, "first-hour-gpu")
    cfg = tyro.cli(train_config.TrainConfig, default=train_config.get_config(preset), args=argv)
    loader = make_loader(cfg, 0, process_index=0, process_count=1)
    sums: dict[str, float] = {}
    for _ in range(batches):
        for k, v in baselines(next(loader)).items():
            sums[k] = sums.get(k, 0.0) + v / batches
    close = getattr(loader, "close", None)
    if close is not None:
        close()
    out = {
        "preset": cfg.name,
        "data_dir": cfg.data.data_dir,
        "backend": cfg.data.backend,
        "batches": batches,
        "batch_size": cfg.batch_size,
        "window": dataclasses.asdict(cfg.data.window),
        "l1": sums,
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
