"""A tiny training run with the periodic MJX evaluation, in its own process.

MJX-Warp can hang the interpreter at exit, so pytest never runs the simulator itself: the
test runs this script, which trains, records how often the environment was built, and
leaves with os._exit. Results: ``<workdir>/summary.json`` (the trainer's),
``<workdir>/tb`` (TensorBoard events) and ``<workdir>/worker.json``.

    python -m tests.train._eval_worker WORKDIR

4 steps of the tiny model, an evaluation every 2 steps: 1 nominal lift_can episode (the
shortest task, 160 control steps) on one world.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

STEPS, EVERY, TASK = 4, 2, "lift_can"


def main(workdir: str) -> None:
    from gam_jax.sim import env as env_lib
    from gam_jax.train import config as C
    from gam_jax.train import train
    from tests.train import tiny

    builds = []
    init = env_lib.BatchedEnv.__init__

    def counting_init(self, *a, **kw):  # the evaluator must keep one environment
        builds.append(time.time())
        init(self, *a, **kw)

    env_lib.BatchedEnv.__init__ = counting_init
    cfg = tiny.train_config(
        workdir,
        steps=STEPS,
        eval=C.EvalConfig(every=EVERY, suite=TASK, episodes=1, num_envs=2),
        log=C.LogConfig(every=1, progress=False, tensorboard=True),
        checkpoint=C.CheckpointConfig(every=STEPS, keep=1, async_save=False, policy=False),
    )
    t0 = time.time()
    summary = train(cfg)
    info = {"env_builds": len(builds), "seconds": time.time() - t0, "step": summary["step"]}
    Path(workdir, "worker.json").write_text(json.dumps(info) + "\n")


if __name__ == "__main__":
    from gam_jax.utils import cli

    cli.run_main(lambda: main(sys.argv[1]), hard_exit=True)  # os._exit: see the docstring
