"""Post-train GAM on one benchmark dataset (H 1): the ``gam-giant-posttrain`` preset.

    python launch/posttrain.py --init.gam /ckpt/gam_pretrained.pt --init.allow-pickle \\
        --data.data-dir /data/rlds --data.mixture.datasets mimicgen_libero10 \\
        --workdir runs/posttrain-libero10
    python launch/posttrain.py --init.gam runs/giant/policy_200000 --workdir runs/post
    python launch/posttrain.py --preset demo --model.history 1 --steps 50   # any preset

This is ``launch/pretrain.py`` with another default preset: the same flags (every field of
``gam_jax.train.TrainConfig``, ``--help`` lists them), the same resume-by-itself from
``--workdir``, SIGTERM / SIGINT saving a checkpoint, the same multi-host start-up. The
preset is the reference's post-training recipe: history 1, chunk 8, LR 5e-5 (action head
x10, predictor x0.2, backbone x1), 500 warm-up steps then cosine to 1%, weight decay 0,
clip 1.0, global batch 24 (``--batch-size``), 150k steps, checkpoints every 2000.

Where the weights come from (``--init.gam``, checked against ``--model`` before training;
the preset names ``/ckpt/gam_pretrained.pt`` with ``allow_pickle`` on, so pass your path):

* an official GAM training checkpoint (``.pt``, read by
  ``gam_jax.weights.gam_reference.load_checkpoint``): ``--init.gam PATH.pt
  --init.allow-pickle`` (the file is a torch pickle: only for files you trust);
* a gam_jax policy directory, e.g. the ``policy_<step>`` a pretraining run writes beside
  every checkpoint: ``--init.gam RUN_DIR/policy_<step>`` (its ``params.safetensors``).

The history does not change the parameter shapes, so an H 4 pretrained model starts an
H 1 post-training. Only the weights are taken: the step, the optimizer state and the
data position start fresh (continuing a pretraining run itself is ``launch/pretrain.py``
with its ``--workdir``). Once the post-training run has a checkpoint of its own, a restart
resumes from it and ``--init.gam`` is no longer read.

The dataset: one name of the data registry (``--data.mixture.datasets``, optionally
``NAME@PATH`` for a dataset outside ``--data.data-dir``), e.g. a LIBERO / robomimic HDF5
set converted with ``launch/convert_mimicgen.py``. The preset's default is ``gam_sim``
(the simulator's scripted-expert demonstrations, ``launch/make_demos.py``). Its
normalisation statistics go into the policy directories the run writes.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import pretrain  # noqa: E402  (launch/pretrain.py: one trainer entry point)

PRESET = "gam-giant-posttrain"


def main(argv: list[str] | None = None) -> int:
    return pretrain.main(argv, default_preset=PRESET)


if __name__ == "__main__":
    from gam_jax.utils import cli

    cli.run_main(main)  # user errors: one "error:" line, exit 2
