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
``rollouts.mp4`` (a grid of the first ``video_envs`` episodes, green frame = success) and
``rollouts.png`` (its last frame) into ``--out``; success rates come with 95 % Wilson
intervals, and the report and console give episodes/hour and env-steps/s with the policy in
the loop (split into physics, rendering and policy time). ``--protocol libero`` applies the
reference's LIBERO protocol where it carries over (:mod:`gam_jax.sim.protocol`). Deterministic given ``--seed``. At most
``--num-envs`` worlds run together, never more than there are episodes. Prints the success
table (one row per task, one column per suite: ``nominal``, ``camera:3``, ...; see
:mod:`gam_jax.sim.report`, which ``launch/pretrain.py``'s final evaluation shares).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated

import tyro

DEFAULT_IMAGE_SIZE, DEFAULT_CHUNK = 224, 8  # for expert / random (a GAM policy has its own)


@dataclasses.dataclass(frozen=True)
class Args:
    """Evaluates a policy on the MJX task suite."""

    checkpoint: tyro.conf.Positional[Annotated[str, tyro.conf.arg(metavar="CHECKPOINT")]]
    """``expert``, ``random``, a policy directory or a reference ``.pt``."""
    suite: str = "all"
    """Suite name (``all``) or comma-separated task names."""
    protocol: str = "default"
    """Evaluation preset (``default``, ``libero``: 50 trials, seed 7, 10 wait steps, centre
    crop 0.9; see docs/sim.md); the options below override its values when given."""
    episodes: int | None = None
    """Episodes per task and perturbation level (default: the protocol's; 10)."""
    wait_steps: int | None = None
    """No-op control steps before the policy acts, outside the step limit (protocol's)."""
    crop_area: float | None = None
    """Centre crop of the views as an area fraction, re-sized back. Default: with the
    ``default`` protocol, a policy directory's ``train_crop`` (the trainer records the
    training crop, so the policy sees the field of view it learned), else the protocol's
    (``default``: 1 = none)."""
    crop_wrist: bool | None = None
    """Crop the wrist view too (else the external view alone, as training crops by default).
    Default: as ``--crop-area``'s source (a policy directory's, else the protocol's: yes)."""
    flip: str | None = None
    """``none``, ``vertical``, ``horizontal`` or ``rotate180`` of the policy's images."""
    max_steps: int | None = None
    """Cap on every task's step limit (shortens only; for quick checks)."""
    window: int = 0
    """GAM policies: chunks per compiled call (observe, policy, steps in one lax.scan); 0 = off."""
    perturb: tuple[str, ...] = ()
    """Perturbations, e.g. ``camera:1,3,5 lighting noise:5`` (levels 1-5 if none given)."""
    num_envs: int = 64
    """Most worlds simulated together (fewer when the episodes need fewer)."""
    chunk: int | None = None
    """Control steps executed open loop per policy call (default: the policy's C; 8)."""
    expert_noise: float = 0.0
    """``expert`` only: execute the experts' actions with Gaussian noise of this standard
    deviation (action units, motion dimensions): how much execution error the tasks
    tolerate (``make_demos.py --action-noise`` writes demonstrations so)."""
    expert_noise_hold: int = 1
    """``expert`` only: control steps each noise draw is held for."""
    seed: int | None = None
    """Base seed: episode i draws its randomness from (seed, i) (protocol's; 0)."""
    demo_layouts: bool = False
    """Evaluate on the scenes of the training demonstrations (``make_demos.py --suite
    DEMO_SUITE`` with this ``--seed``; the first-hour presets write theirs for ``all`` with
    seed 0): trial j of a task gets the scene of its demonstration j. Success here but not on
    fresh scenes (the default) says the policy memorised its scenes."""
    demo_suite: str = "all"
    """With ``--demo-layouts``: the suite the demonstrations were written for."""
    image_size: int | None = None
    """Camera resolution given to the policy (default: the policy's; 224)."""
    render_size: int | None = None
    """Camera side the simulator renders at; the frames are then resized to the policy's
    image size with the data pipeline's bicubic kernel, as the pipeline resized the
    training demonstrations (96 -> 84 for ``first-hour-gpu``). Default: the policy
    directory's ``render_size`` (written by the trainer), else the policy's image size."""
    robot: str = "robosuite"
    """``robosuite`` or ``menagerie``."""
    out: str = "runs/eval"
    """Output directory (report.json, rollouts.mp4, rollouts.png)."""
    video_envs: int = 8
    """Episodes of the first batch filmed into the video grid (0: no video)."""
    video_size: int = 128
    """Video tile resolution in pixels."""
    t5: str | None = None
    """T5 checkpoint directory or hub id, overriding the one the checkpoint names."""
    tokenizer: str | None = None
    """``hf`` or ``bytes``; default: the checkpoint's."""
    allow_pickle: bool = False
    """Let a reference ``.pt`` run pickle code (trusted files only)."""
    use_ema: bool = False
    """Reference ``.pt``: evaluate the EMA weights."""
    verbose: bool = False
    """Show Warp's messages (one line per kernel module loaded)."""


def make_policy(args: Args, control, num_envs: int, seed: int = 0):
    """(policy adapter, image size, chunk): ``--image-size`` / ``--chunk`` when given (checked
    against a GAM policy's), else the policy's own (224 px and 8 for expert / random)."""
    from gam_jax.sim import policies

    size = DEFAULT_IMAGE_SIZE if args.image_size is None else args.image_size
    chunk = DEFAULT_CHUNK if args.chunk is None else args.chunk
    if args.checkpoint == "expert":
        return policies.ExpertPolicy(args.expert_noise, args.expert_noise_hold), size, chunk
    if args.expert_noise or args.expert_noise_hold != 1:
        raise ValueError(
            "--expert-noise / --expert-noise-hold apply to the 'expert' checkpoint only"
        )
    if args.checkpoint == "random":
        return policies.RandomPolicy(chunk=chunk, seed=seed), size, chunk
    path = Path(args.checkpoint)
    if not path.exists():
        raise FileNotFoundError(
            f"checkpoint {path} does not exist (use 'expert', 'random' or a GAM checkpoint)"
        )
    from gam_jax.policy import load_policy

    policy = load_policy(
        path,
        num_envs=num_envs,
        t5=args.t5,
        tokenizer=args.tokenizer,
        use_ema=args.use_ema,
        allow_pickle=args.allow_pickle,
    )
    size, c = policy.config.image_size, policy.config.chunk
    if args.image_size not in (None, size):
        raise ValueError(
            f"{path}: the policy sees {size} px images; run with --image-size {size} "
            "(or leave it out)"
        )
    if args.chunk is not None and args.chunk > c:
        raise ValueError(
            f"{path}: the policy predicts {c} actions per call; "
            f"--chunk {args.chunk} would run past them (use --chunk <= {c})"
        )
    return policies.GAMPolicy(policy, control), size, c if args.chunk is None else args.chunk


def with_train_crop(cfg, args: Args, train_crop: tuple[float, bool] | None):
    """``cfg`` (an EvalConfig) with a policy directory's training crop (area, wrist) as its
    crop, unless the command line set ``--crop-area`` or a protocol other than ``default``
    (whose crop is part of the protocol); ``--crop-wrist`` still overrides the wrist."""
    if train_crop is None or args.crop_area is not None or args.protocol != "default":
        return cfg
    wrist = train_crop[1] if args.crop_wrist is None else args.crop_wrist
    return dataclasses.replace(cfg, crop_area=train_crop[0], crop_wrist=wrist)


def main(args: Args) -> int:
    from gam_jax.sim import assets, evaluator, report
    from gam_jax.sim.controller import ControlConfig
    from gam_jax.sim.scene import SceneConfig
    from gam_jax.utils.cli import user_errors

    with user_errors():  # bad values and paths of the command line: one line, exit 2
        cfg = evaluator.EvalConfig.from_protocol(
            args.protocol,
            suite=args.suite,
            episodes=args.episodes,
            perturb=tuple(args.perturb),
            chunk=DEFAULT_CHUNK if args.chunk is None else args.chunk,
            seed=args.seed,
            wait_steps=args.wait_steps,
            crop_area=args.crop_area,
            crop_wrist=args.crop_wrist,
            flip=args.flip,
            max_steps=args.max_steps,
            window=args.window,
            demo_layouts=args.demo_layouts,
            demo_suite=args.demo_suite,
        )
        if args.window and args.checkpoint == "random":
            raise ValueError(
                "--window needs a GAM policy (random actions come from the host); drop --window"
            )
        num_envs = evaluator.batch_size(cfg, args.num_envs)
        scene = SceneConfig(robot=args.robot)
        # A missing robot model is the user's to install: say so before building anything.
        if args.robot == "robosuite":
            assets.robosuite_assets()
        else:
            assets.menagerie_panda()
        control = ControlConfig()
        policy, image_size, chunk = make_policy(args, control, num_envs, seed=cfg.seed)
        video_envs = min(max(args.video_envs, 0), num_envs)
        inner = getattr(policy, "policy", None)  # GAMPolicy -> gam_jax.policy.Policy
        render = args.render_size
        if render is None:
            render = getattr(inner, "render_size", None) or image_size
        cfg = with_train_crop(cfg, args, getattr(inner, "train_crop", None))
        resize = evaluator.policy_image_size(render, image_size)
        cfg = dataclasses.replace(cfg, chunk=chunk, video_envs=video_envs, image_size=resize)
        from gam_jax.sim.env import BatchedEnv, EnvConfig  # MJX-Warp: a slow import, last

        env_cfg = EnvConfig(scene=scene, control=control, image_size=render, depth=False)
    expert = args.checkpoint == "expert"
    t0 = time.time()
    env = BatchedEnv(
        env_cfg,
        num_envs=num_envs,
        render=not expert,
        video_envs=cfg.video_envs,
        video_size=args.video_size,
    )
    extra = {
        "checkpoint": args.checkpoint,
        "args": dataclasses.asdict(args),
        "build_seconds": time.time() - t0,  # MJX-Warp model, renderer (and its kernels)
    }
    rep = report.evaluate(env, policy, cfg, args.out, extra=extra)
    print("\n".join(report.summary_lines(rep)))
    print(f"report: {rep['files']['report']}")  # rates: rep["rates"] (printed above)
    return 0


if __name__ == "__main__":
    from gam_jax.sim import cli

    cli.run(main, Args, description=__doc__)
