"""Evaluates a policy on the MJX task suite, with perturbations, in batched rollouts.

    python launch/evaluate.py expert --episodes 10
    python launch/evaluate.py random --suite open_drawer,lift_can --episodes 4
    python launch/evaluate.py runs/gam/policy --perturb camera:1,3,5 lighting noise:5
    python launch/evaluate.py gam_libero.pt --t5 /ckpt/t5-base --allow-pickle

CHECKPOINT is ``expert`` (the scripted experts, closed loop on privileged state),
``random`` (uniform actions), a policy directory (:func:`gam_jax.policy.save_policy`)
or a reference GAM training checkpoint (``.pt``), both read by
:func:`gam_jax.policy.load_policy`. Writes ``report.json``
(success per task, per perturbation axis and level, per both, mean episode length),
``rollouts.mp4`` (a grid of the first ``video_envs`` worlds, green frame = success) and
``rollouts.png`` (its last frame) into ``--out``. Deterministic given ``--seed``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    """Evaluation.

    checkpoint: ``expert``, ``random``, a policy directory or a reference ``.pt``.
    suite: suite name (``all``) or comma-separated task names.
    episodes: episodes per task and perturbation level.
    perturb: e.g. ``camera:1,3,5 lighting noise:5`` (levels 1-5 if none given).
    num_envs: worlds per batch.
    chunk: control steps executed open loop per policy call.
    image_size: camera resolution given to the policy.
    robot: ``robosuite`` or ``menagerie``.
    out: output directory.
    video_envs: worlds of the first batch recorded into the video grid (0: none).
    video_size: video tile resolution.
    t5: T5 checkpoint directory or hub id, overriding the one the checkpoint names.
    tokenizer: ``hf`` or ``bytes``; default: the checkpoint's.
    allow_pickle: let a reference ``.pt`` run pickle code (trusted files only).
    use_ema: reference ``.pt``: evaluate the EMA weights.
    """

    checkpoint: tyro.conf.Positional[str]
    suite: str = "all"
    episodes: int = 10
    perturb: tuple[str, ...] = ()
    num_envs: int = 64
    chunk: int = 8
    seed: int = 0
    image_size: int = 224
    robot: str = "robosuite"
    out: str = "runs/eval"
    video_envs: int = 8
    video_size: int = 128
    t5: str | None = None
    tokenizer: str | None = None
    allow_pickle: bool = False
    use_ema: bool = False


def make_policy(args: Args, control):
    from gam_jax.sim import policies

    if args.checkpoint == "expert":
        return policies.ExpertPolicy()
    if args.checkpoint == "random":
        return policies.RandomPolicy(chunk=args.chunk, seed=args.seed)
    path = Path(args.checkpoint)
    if not path.exists():
        raise FileNotFoundError(
            f"checkpoint {path} does not exist (use 'expert', 'random' or a GAM checkpoint)"
        )
    from gam_jax.policy import load_policy

    policy = load_policy(
        path,
        num_envs=args.num_envs,
        t5=args.t5,
        tokenizer=args.tokenizer,
        use_ema=args.use_ema,
        allow_pickle=args.allow_pickle,
    )
    if policy.config.image_size != args.image_size:
        raise ValueError(
            f"{path}: the policy sees {policy.config.image_size} px images; "
            f"run with --image-size {policy.config.image_size}"
        )
    if args.chunk > policy.config.chunk:
        raise ValueError(
            f"{path}: the policy predicts {policy.config.chunk} actions per call; "
            f"--chunk {args.chunk} would run past them (use --chunk <= {policy.config.chunk})"
        )
    return policies.GAMPolicy(policy, control)


def main(args: Args) -> int:
    import numpy as np

    from gam_jax.sim import evaluator, video
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig

    cfg = evaluator.EvalConfig(
        suite=args.suite,
        episodes=args.episodes,
        perturb=tuple(args.perturb),
        chunk=args.chunk,
        seed=args.seed,
        video_envs=min(args.video_envs, args.num_envs),
    )
    env_cfg = EnvConfig(
        scene=SceneConfig(robot=args.robot), image_size=args.image_size, depth=False
    )
    policy = make_policy(args, env_cfg.control)
    expert = args.checkpoint == "expert"
    t0 = time.time()
    env = BatchedEnv(
        env_cfg,
        num_envs=args.num_envs,
        render=not expert,
        video_envs=cfg.video_envs,
        video_size=args.video_size,
    )
    results = evaluator.run(env, policy, cfg)
    summary = evaluator.summarize(results)
    out = Path(args.out)
    report = {
        "checkpoint": args.checkpoint,
        "args": dataclasses.asdict(args),
        **summary,
        "seconds": time.time() - t0,
        **evaluator.environment_info(),
    }
    evaluator.write_json(out / "report.json", report)
    frames = results.get("frames")
    if frames is not None and len(frames):
        ok = results["video_success"]
        border = np.where(ok[:, None], np.array(video.GREEN), np.array(video.RED)).astype(np.uint8)
        tiles = np.stack([video.grid(f, border=border) for f in frames])
        video.write_mp4(out / "rollouts.mp4", tiles, fps=env_cfg.control.control_hz)
        video.write_png(out / "rollouts.png", tiles[-1])
    print(
        f"success {summary['success']:.3f} over {summary['episodes']} episodes "
        f"(mean length {summary['mean_length']:.1f} steps)"
    )
    for name, r in summary["per_task"].items():
        print(f"  {name:24s} {r['success']:.3f}  ({r['episodes']} episodes)")
    for axis, levels in summary["per_perturbation"].items():
        print(f"  {axis:12s} " + "  ".join(f"L{k}: {v:.3f}" for k, v in levels.items()))
    print(f"report: {out / 'report.json'}")
    return 0


if __name__ == "__main__":
    from gam_jax.sim import cli

    cli.run(main, Args)
