"""Train GAM: pretraining on the RLDS mixture, or the offline demo.

    python launch/pretrain.py                                  # the demo preset (CPU, minutes)
    python launch/pretrain.py --preset gam-giant-pretrain \\
        --data.data-dir /data/rlds --init.da3 /ckpt/track4world_da3.pth --workdir runs/giant
    python launch/pretrain.py --preset demo --steps 50 --model.predictor.depth 1

Every field of ``gam_jax.train.TrainConfig`` overrides from the command line
(``--help`` lists them). The run resumes by itself from the newest checkpoint in
``--workdir``; SIGTERM / SIGINT save a checkpoint and exit. With no dataset in
``--data.data-dir``, the demo preset first writes scripted-expert demonstrations there
(``launch/make_demos.py``). Multi-host: run one process per host (SLURM and TPU pods are
detected; elsewhere set GAM_COORDINATOR, GAM_NUM_PROCESSES, GAM_PROCESS_ID).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Demonstrations written for the demo preset when its dataset is missing.
DEMO_EPISODES, DEMO_ENVS, DEMO_RENDER = 6, 30, 64


def split_preset(argv: list[str], default: str) -> tuple[str, list[str]]:
    """``--preset NAME`` (or ``--preset=NAME``) taken out of ``argv``."""
    out, preset, i = [], default, 0
    while i < len(argv):
        a = argv[i]
        if a == "--preset" and i + 1 < len(argv):
            preset, i = argv[i + 1], i + 2
            continue
        if a.startswith("--preset="):
            preset = a.split("=", 1)[1]
        else:
            out.append(a)
        i += 1
    return preset, out


def explicit_values(argv: list[str], fields: list[str]) -> dict[str, str]:
    """The raw values given for ``fields`` (dotted paths) on the command line."""
    found = {}
    for i, a in enumerate(argv):
        for f in fields:
            for flag in (f"--{f}", f"--{f.replace('_', '-')}"):
                if a == flag and i + 1 < len(argv):
                    found[f] = argv[i + 1]
                elif a.startswith(flag + "="):
                    found[f] = a.split("=", 1)[1]
    return found


def parse(argv: list[str], default_preset: str = "demo"):
    """(TrainConfig, preset name) from the command line."""
    import tyro

    from gam_jax.train import config as C

    preset, rest = split_preset(argv, default_preset)
    base = C.get_config(preset)
    cfg = tyro.cli(C.TrainConfig, default=base, args=rest, description=__doc__)
    geo = [df for _, df, _ in C.geometry_pairs(cfg)]
    given = {k: int(v) for k, v in explicit_values(rest, geo).items()}
    C.check_geometry_overrides(cfg, given)
    return cfg, preset


def ensure_demo_data(cfg) -> None:
    """Writes the simulator's expert demonstrations if the demo dataset is missing."""
    mix = cfg.data.mixture
    names = [s.name for s in mix.specs()]
    root = Path(cfg.data.data_dir).expanduser()
    if names != ["gam_sim"] or (root / "gam_sim").exists():
        return
    render = max(DEMO_RENDER, cfg.model.image_size)
    cmd = [
        sys.executable,
        str(ROOT / "launch" / "make_demos.py"),
        "--out",
        str(root),
        "--episodes",
        str(DEMO_EPISODES),
        "--num-envs",
        str(DEMO_ENVS),
        "--image-size",
        str(render),
    ]
    print(
        f"no dataset gam_sim in {root}: writing expert demonstrations\n  {' '.join(cmd)}",
        flush=True,
    )
    t0 = time.time()
    # A separate process: MJX-Warp can hang the interpreter at exit, and training should
    # not share its memory.
    subprocess.run(cmd, check=True)
    print(f"demonstrations written in {time.time() - t0:.0f} s", flush=True)


def report(summary: dict) -> None:
    print()
    if summary.get("stopped"):
        print(
            f"stopped at step {summary['step']} ({summary['stopped']}); run the same command "
            "again to resume"
        )
    else:
        print(f"trained {summary['step']} steps")
    if summary["losses"]:
        first, last = summary["losses"][0], summary["losses"][-1]
        print(
            f"loss {first:.4f} (step {summary['loss_steps'][0]}) -> {last:.4f} "
            f"(step {summary['loss_steps'][-1]})"
        )
    print(f"checkpoints   {summary['checkpoints']}")
    if summary.get("policy"):
        print(f"policy        {summary['policy']}")
        print(f"  evaluate:   python launch/evaluate.py {summary['policy']} --episodes 10")
    if summary.get("tensorboard"):
        print(f"tensorboard   tensorboard --logdir {summary['tensorboard']}")
    print(f"summary       {summary['workdir']}/summary.json")


def main(argv: list[str] | None = None, default_preset: str = "demo") -> int:
    from gam_jax.utils import cli

    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        parse(argv, default_preset)  # tyro prints the help and exits
    from gam_jax.train import distributed

    distributed.initialize()
    with cli.user_errors():
        cfg, _ = parse(argv, default_preset)
        if cfg.source == "rlds":
            ensure_demo_data(cfg)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from gam_jax.train import train

    summary = train(cfg)
    import jax

    if jax.process_index() == 0:
        report(summary)
    return 0


if __name__ == "__main__":
    from gam_jax.utils import cli

    # hard exit: after MJX-Warp ran (periodic evaluation, demo data) the interpreter can
    # hang at exit; everything is saved and flushed before main returns.
    cli.run_main(main, hard_exit=True)
