"""Issue 20's headline run: 2,000 simulated episodes with GAM-Giant in the loop, timed.

    python bench/eval_scale.py --out /tmp/out                 # device: bench/device_eval_scale.sh
    python bench/eval_scale.py --model gam-tiny --image-size 28 --episodes 1 --num-envs 4 \\
        --tasks lift_can,open_drawer --max-steps 16 --video-envs 2 --out /tmp/es   # CPU rehearsal

All ``--tasks`` (default the 10 of the suite) x ``--episodes`` (50) x the suites nominal and
``--perturb`` (``camera:3 lighting:3 noise:3``: 2,000 episodes) run through
:func:`gam_jax.sim.report.evaluate` in batches of ``--num-envs`` worlds (500), with a
:class:`gam_jax.sim.policies.GAMPolicy` over a :class:`gam_jax.policy.Policy` of ``--model``
(gam-giant: 1.4 B params in bf16, random values in the real shapes from :mod:`bench.fill`;
two 224 px views; history 1, the released protocol; language as the inference benchmark's 77
random embeddings, :func:`bench.inference.language_encoder`). Random weights succeed at ~0 %:
this is a throughput run, not a result about the model.

The three axes perturb only what the policy sees: the camera pose and the lights are per-world
inputs of the same render call as the nominal scene, the noise is added to its output. The
physics, the step limits and so the work per episode are those of the nominal suite, so the
four suites' batches cost the same and the split compares like with like (``texture`` would
too; ``robot_init`` and ``layout`` change the initial state, ``language`` only the
instruction).

Stages, each a progress line with the seconds since the start and the JSON
(``--out/eval_scale.json``, :class:`bench.stages.Stages`) rewritten after it: ``policy``
(config, model, param shapes), ``params`` (random values on the device), ``env`` (the MJX-Warp
model, N-world renderer and the video renderer), ``compile`` (one reset, camera, policy step of
each phase and control chunk: XLA programs and Warp kernels, each timed, then a second call of
each: the per-call costs the deadline plans with), ``evaluate`` (one line and one JSON rewrite
per batch). ``--seconds`` (or ``$BENCH_DEADLINE``) is a deadline: no batch starts that would
not end before it, and the record then says ``complete: false``, ``stopped`` why and how many
episodes ran: a partial run is never reported as the whole one. report.json, rollouts.mp4 (the
first batch's first ``--video-envs`` worlds) and rollouts.png land in ``--out`` too.

``--construct-only``: the policy stages, then the policy step lowered and compiled at batch
``--num-envs`` without the simulator (``--construct-call`` also runs it once on random
frames): the giant construction path where no GPU is (bench/NOTES.md).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import envinfo  # noqa: E402
from bench.eval_scale_record import PHASES, TARGET_S, finish, next_batch_need, progress  # noqa: E402
from bench.stages import T0, Stages  # noqa: E402
from bench.timing import Deadline  # noqa: E402

DEFAULT_PERTURB = ("camera:3", "lighting:3", "noise:3")
RECORD = "eval_scale.json"


# ---------------------------------------------------------------------------- building
def build_policy(args, run: Stages, rec: dict, num_envs: int):
    """(gam_jax.policy.Policy, its GAMConfig): stages ``policy`` and ``params``."""
    import jax

    from bench import inference
    from gam_jax.models.gam import GAM
    from gam_jax.policy import Policy, PolicyConfig

    with run.stage("policy", rec):
        attn = inference.resolve_attn(args.attn, args.dtype)
        cfg = inference.gam_config(
            args.model, args.dtype, attn, attn, args.history, args.image_size
        )
        model = GAM(cfg)
        shapes = model.param_shapes()
        n_params = sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(shapes))
        rec["config"].update(
            attn=attn,
            params=n_params,
            image_size=cfg.image_size,
            views=cfg.views,
            chunk=cfg.chunk,
            tokens_per_step=cfg.tokens_per_step,
        )
        run.say(f"{args.model}: {n_params:,} params ({args.dtype}), attention {attn}")
    with run.stage("params", rec):
        params = inference.random_params(model, args.dtype)
        jax.block_until_ready(params)
        policy = Policy(
            cfg,
            params,
            inference.norm_stats(cfg.action_dim),
            inference.norm_stats(cfg.proprio_dim),
            language_encoder=inference.language_encoder(cfg),
            policy_config=PolicyConfig(num_envs=num_envs, history=args.history),
        )
        run.say(f"params on {jax.devices()[0]}")
    return policy, cfg


def eval_config(args, chunk: int, video_envs: int = 0):
    from gam_jax.sim import evaluator

    return evaluator.EvalConfig.from_protocol(
        "default",
        suite=args.tasks,
        episodes=args.episodes,
        perturb=tuple(args.perturb),
        chunk=chunk,
        seed=args.seed,
        max_steps=args.max_steps,
        window=args.window,
        video_envs=video_envs,
    )


def batch_limits(cfg, num_envs: int) -> list[int]:
    """Control-step limit of each batch (its longest task's, capped by ``max_steps``)."""
    import numpy as np

    from gam_jax.sim import evaluator, tasks

    plan = evaluator.Plan.of(cfg)
    limits = tasks.max_steps_table()
    if cfg.max_steps is not None:
        limits = np.minimum(limits, cfg.max_steps)
    return [int(limits[plan.task[s : s + num_envs]].max()) for s in range(0, len(plan), num_envs)]


def timed(fn, *args, **kwargs) -> tuple[object, float]:
    import jax

    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kwargs))
    return out, time.perf_counter() - t


def warm_up(env, gam, cfg, num_envs: int) -> dict:
    """Compiles what the first batch runs (reset, cameras, both policy phases, the control
    chunk with and without video frames) on the first batch's episodes, then calls each a
    second time: {what_first_s: compile + run, what_s: run}."""
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.sim import evaluator, perturb, tasks
    from gam_jax.sim.env import episode_keys

    plan = evaluator.Plan.of(cfg)
    idx = np.minimum(np.arange(num_envs), len(plan) - 1)
    task, axis, level = plan.task[idx], plan.axis[idx], plan.level[idx]
    args = (jnp.asarray(task), jnp.asarray(axis), jnp.asarray(level))
    out: dict[str, float] = {}
    s, out["reset_first_s"] = timed(env.reset, episode_keys(cfg.seed, idx), *args)
    _, out["reset_s"] = timed(env.reset, episode_keys(cfg.seed, idx), *args)
    names = [tasks.TASK_NAMES[t] for t in task]
    gam.reset(
        [
            perturb.instruction(n, int(a), int(lv))
            for n, a, lv in zip(names, axis, level, strict=True)
        ]
    )
    obs, out["observe_first_s"] = timed(env.observe, s)
    obs, out["observe_s"] = timed(env.observe, s)
    a, out["policy_grow_first_s"] = timed(gam.act, obs)  # t = 0 < H: the growing window
    a, out["policy_slide_first_s"] = timed(gam.act, obs)  # H = 1: sliding from t = 1 on
    a, out["policy_s"] = timed(gam.act, obs)
    a = np.asarray(a, np.float32)[:, : cfg.chunk]
    _, out["chunk_first_s"] = timed(env.run_chunk, s, a, record_video=False)
    _, out["chunk_s"] = timed(env.run_chunk, s, a, record_video=False)
    if env.video_envs:
        _, out["chunk_video_first_s"] = timed(env.run_chunk, s, a, record_video=True)
        _, out["chunk_video_s"] = timed(env.run_chunk, s, a, record_video=True)
    return out


def predicted_batch_s(w: dict, limit: int, chunk: int, video: bool) -> float:
    """A batch from the warm-up's second calls: reset + chunks x (camera + policy + physics)."""
    per_chunk = w["observe_s"] + w["policy_s"] + w["chunk_video_s" if video else "chunk_s"]
    return w["reset_s"] + -(-limit // chunk) * per_chunk


def build_env(args, run: Stages, rec: dict, num_envs: int, image_size: int):
    with run.stage("env", rec):
        from gam_jax.sim import assets
        from gam_jax.sim.controller import ControlConfig
        from gam_jax.sim.env import BatchedEnv, EnvConfig
        from gam_jax.sim.scene import SceneConfig

        assets.robosuite_assets()  # a missing robot model: one line, before building anything
        control = ControlConfig()
        env_cfg = EnvConfig(
            scene=SceneConfig(robot="robosuite"),
            control=control,
            image_size=image_size,
            depth=False,
        )
        env = BatchedEnv(
            env_cfg,
            num_envs=num_envs,
            render=True,
            video_envs=min(args.video_envs, num_envs),
            video_size=args.video_size,
        )
        rec["sim_versions"] = envinfo.sim_versions()
    return env, control


# -------------------------------------------------------------------------------- runs
def evaluate(args, run: Stages, rec: dict, dl: Deadline) -> None:
    from gam_jax.models import gam as gam_models
    from gam_jax.sim import evaluator, report
    from gam_jax.sim.policies import GAMPolicy

    chunk = gam_models.get_config(args.model).chunk  # actions per call, executed whole
    cfg = eval_config(args, chunk)
    num_envs = evaluator.batch_size(cfg, args.num_envs)
    video_envs = min(max(args.video_envs, 0), num_envs)
    cfg = eval_config(args, chunk, video_envs)
    limits = batch_limits(cfg, num_envs)
    rec["config"].update(
        num_envs=num_envs,
        batches=len(limits),
        batch_step_limits=limits,
        suites=["nominal", *args.perturb],
        video_envs=video_envs,
    )
    rec["episodes_planned"] = len(evaluator.Plan.of(cfg))
    run.say(
        f"{rec['episodes_planned']} episodes ({args.tasks} x {args.episodes} x "
        f"{len(args.perturb) + 1} suites) in {len(limits)} batches of {num_envs} worlds, "
        f"step limits {limits}"
    )
    policy, mcfg = build_policy(args, run, rec, num_envs)
    gam = GAMPolicy(policy, name=args.model)
    env, _ = build_env(args, run, rec, num_envs, mcfg.image_size)
    with run.stage("compile", rec):
        w = rec["warm_up"] = warm_up(env, gam, cfg, num_envs)
    first = predicted_batch_s(w, limits[0], chunk, video=video_envs > 0)
    rec["predicted_batch_s"] = [
        predicted_batch_s(w, lim, chunk, video=i == 0 and video_envs > 0)
        for i, lim in enumerate(limits)
    ]
    run.say(
        f"per call: camera {w['observe_s'] * 1e3:.0f} ms, policy {w['policy_s'] * 1e3:.0f} ms, "
        f"chunk of {chunk} control steps {w['chunk_s'] * 1e3:.0f} ms; predicted: first batch "
        f"{first:.0f} s, all {sum(rec['predicted_batch_s']):.0f} s; {dl.left():.0f} s left"
    )
    if not dl.allows(first + args.reserve):
        rec["stopped"] = (
            f"deadline: {dl.left():.0f} s left after compiling, the first batch needs "
            f"~{first:.0f} s + {args.reserve:.0f} s for the files"
        )
        run.say(rec["stopped"])
        return
    state = {"batch": 0, "phases": {}}

    def on_batch(partial) -> bool:
        i = state["batch"]
        state["batch"] += 1
        rec.update(progress(partial, cfg.chunk, cfg.wait_steps))
        rec.setdefault("batch_end_s", []).append(time.time() - T0)
        # This batch's own phases (the first holds the camera program's compile, and with
        # --window the second the window's): the cumulative split alone would hide it.
        phases = partial["timing"]["phase_seconds"]
        rec.setdefault("batch_phase_seconds", []).append(
            {PHASES.get(k, k): v - state["phases"].get(k, 0.0) for k, v in phases.items()}
        )
        state["phases"] = dict(phases)
        r = rec["rates"]
        run.say(
            f"batch {i + 1}/{len(limits)}: {rec['episodes_done']}/{rec['episodes_planned']} "
            f"episodes, {partial['timing']['batch_seconds'][-1]:.1f} s, so far "
            f"{r['episodes_per_hour']:.0f} episodes/h, {r['env_steps_per_s']:.0f} env-steps/s "
            "(" + ", ".join(f"{k} {100 * v:.0f}%" for k, v in rec["split"].items()) + ")"
        )
        run.save()
        if i + 1 >= len(limits):
            return True
        need = next_batch_need(partial["timing"]["batch_seconds"][-1], limits[i], limits[i + 1])
        if dl.allows(need + args.reserve):
            return True
        rec["stopped"] = (
            f"deadline: {dl.left():.0f} s left after batch {i + 1}, batch {i + 2} needs "
            f"~{need:.0f} s + {args.reserve:.0f} s for the files"
        )
        run.say(rec["stopped"])
        return False

    extra = {"bench": "bench/eval_scale.py", "args": vars(args)}
    with run.stage("evaluate", rec):
        rep = report.evaluate(
            env, gam, cfg, args.out, extra=extra, progress=False, on_batch=on_batch
        )
    rec["files"] = rep["files"]
    for line in report.summary_lines(rep):
        run.say(line)


def construct(args, run: Stages, rec: dict) -> None:
    """The policy stages, then its grow-phase step (what the first ``act`` runs) lowered
    and compiled for ``--num-envs`` worlds; ``--construct-call`` runs it once."""
    import numpy as np

    from bench import inference
    from gam_jax.policy.policy import _step_jit  # Policy.act's own jit (state donated)

    n = args.num_envs
    rec["config"].update(num_envs=n, mode="construct")
    policy, cfg = build_policy(args, run, rec, n)
    model = policy.model
    pshapes = inference.abstract(policy.params)
    _, state, images, proprio, view = inference.abstract_inputs(model, pshapes, n, args.history)
    statics = {"decode_horizon": policy.decode_horizon, "phase": "grow"}
    with run.stage("lower", rec):
        lowered = _step_jit.lower(model, pshapes, state, images, proprio, view, **statics)
    with run.stage("compile", rec):
        compiled = lowered.compile()
    mem = compiled.memory_analysis()
    if mem is not None:
        rec["xla_memory_gib"] = {
            k: getattr(mem, f"{k}_size_in_bytes") / 2**30
            for k in ("argument", "output", "alias", "temp", "generated_code")
            if hasattr(mem, f"{k}_size_in_bytes")
        }
        run.say(f"XLA memory (this backend's compile), GiB: {rec['xla_memory_gib']}")
    if not args.construct_call:
        return
    with run.stage("call", rec):
        language, init, _ = inference.step_fns(model)
        emb, mask = policy.language_encoder([inference.INSTRUCTION] * n)
        st = init(language(policy.params, emb, mask), n, args.history)
        obs = inference.observations(cfg, n, sets=1)[0]
        prop = policy.proprio_stats.normalize(obs["proprio"]).astype(np.float32)
        a, _ = compiled(policy.params, st, obs["images"], prop, np.ones((n, cfg.views), bool))
        a = np.asarray(a)
    rec["actions_shape"], rec["actions_finite"] = list(a.shape), bool(np.isfinite(a).all())
    run.say(f"actions {a.shape}, finite: {rec['actions_finite']}")


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--model", default="gam-giant", choices=("gam-giant", "gam-small", "gam-tiny"))
    p.add_argument("--image-size", type=int, default=None, help="default: the model's (224)")
    p.add_argument("--dtype", default="bfloat16", choices=("bfloat16", "float32"))
    p.add_argument("--attn", default="auto", help="xla|cudnn|auto (cuDNN on a GPU in bf16)")
    p.add_argument("--history", type=int, default=1, help="policy context H (released: 1)")
    p.add_argument("--tasks", default="all", help="suite name or comma-separated task names")
    p.add_argument("--episodes", type=int, default=50, help="per task and suite")
    p.add_argument("--perturb", nargs="*", default=list(DEFAULT_PERTURB), help="AXIS:LEVEL ...")
    p.add_argument("--num-envs", type=int, default=500, help="worlds per batch (at most)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on every step limit")
    p.add_argument("--window", type=int, default=0, help="chunks per compiled lax.scan")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video-envs", type=int, default=16, help="first-batch worlds filmed")
    p.add_argument("--video-size", type=int, default=128)
    p.add_argument("--seconds", type=float, default=540.0, help="deadline; $BENCH_DEADLINE wins")
    p.add_argument("--reserve", type=float, default=20.0, help="s kept for the files at the end")
    p.add_argument("--construct-only", action="store_true", help="policy + lower + compile")
    p.add_argument("--construct-call", action="store_true", help="with --construct-only: run it")
    p.add_argument("--out", default="runs/eval_scale")
    args = p.parse_args(argv)
    for name in ("episodes", "num_envs", "history", "video_size"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    dl = Deadline.from_env(args.seconds)
    # A SIGTERM (the device script's timeout) ends the stage in progress as SystemExit:
    # the record says which stage and is saved, with every batch finished before it.
    signal.signal(signal.SIGTERM, lambda sig, _: sys.exit(128 + sig))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = Stages(out / RECORD, log=out / "eval_scale.log")
    rec = run.new_record(
        name="eval_scale",
        **envinfo.environment(("jax",)),
        config={k: v for k, v in vars(args).items() if k != "out"},
        complete=False,
        stopped=None,
        episodes_done=0,
        deadline_s=dl.left(),
    )
    try:
        if args.construct_only:
            construct(args, run, rec)
        else:
            evaluate(args, run, rec, dl)
    except BaseException as e:  # a stage recorded where; the record still gets its totals
        if "error" not in rec:  # raised outside any stage: not printed yet
            rec["error"] = f"{type(e).__name__}: {str(e)[:500]}"
            run.say(f"FAILED: {rec['error']}")
            traceback.print_exc(file=sys.stdout)
        finish(rec, time.time() - T0)
        run.save()
        if isinstance(e, KeyboardInterrupt | SystemExit):
            raise
        return 1
    finish(rec, time.time() - T0)
    run.save()
    if args.construct_only:
        run.say(f"eval_scale --construct-only: {rec['total_s']:.0f} s in all; {run.out}")
        return 0
    target = {True: "met", False: "not met", None: "not the issue's configuration"}
    run.say(
        f"eval_scale: {rec['episodes_done']}/{rec.get('episodes_planned')} episodes, "
        f"complete: {rec['complete']}, {rec['total_s']:.0f} s in all (target {TARGET_S:.0f} s: "
        f"{target[rec['met_target']]}); {run.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
