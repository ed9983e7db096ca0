"""Scripted-expert demonstrations of the MJX task suite, written as RLDS (sim layout).

    python launch/make_demos.py --out ~/tensorflow_datasets --episodes 50 --num-envs 16

writes ``<out>/gam_sim/1.0.0/`` (both cameras, depth as uint16 PNG mm, intrinsics and
camera-to-world extrinsics, proprio, actions in metres / radians with gripper +1 close,
language), readable through the data pipeline as dataset ``gam_sim``. Re-running an
interrupted command resumes it (episodes already committed are skipped; a resume that asks
for other episode content, ``--seed --robot --action-noise --noise-hold``, is refused:
``make_demos.started.json`` records what the set began with); a complete dataset is only
rewritten with ``--overwrite``. A summary with the expert's success per task lands in
``<out>/gam_sim/1.0.0/make_demos.json``. ``--arrayrecord DIR`` also writes the episodes as
the episode records the grain data backend reads (``DIR/gam_sim/1.0.0/``,
``gam_jax.data.sim_records``: the trajectories converting the RLDS copy would give);
``--no-rlds --arrayrecord DIR`` writes only those, without TensorFlow.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import os
import sys
import time

# Finished episodes that may wait for the writer thread (each holds its frames: ~11 MB for
# 120 steps of two 96 px views, depth in uint16 mm).
WRITE_AHEAD = 32


@dataclasses.dataclass(frozen=True)
class Args:
    """Writes scripted-expert demonstrations as RLDS."""

    out: str = "~/tensorflow_datasets"
    """Data directory (TFDS ``data_dir``)."""
    name: str = "gam_sim"
    """Dataset name (``gam_sim`` or ``gam_sim_<suffix>`` to be read as that family)."""
    suite: str = "all"
    """Suite name or comma-separated task names."""
    episodes: int = 50
    """Attempts per task (failed attempts are not written)."""
    num_envs: int = 16
    """Worlds simulated together."""
    image_size: int = 224
    """Camera resolution (224 for training data)."""
    robot: str = "robosuite"
    """``robosuite`` (default) or ``menagerie``."""
    seed: int = 0
    """Base seed (episode i uses (seed, i))."""
    overwrite: bool = False
    """Delete an existing dataset first."""
    chunk: int = 8
    """Control steps the experts run per jitted call."""
    verbose: bool = False
    """Show Warp's messages (one line per kernel module loaded)."""
    arrayrecord: str | None = None
    """Also write the episodes as episode records in ArrayRecord under this root (the
    ``grain`` data backend's format); resumable like the RLDS writing."""
    rlds: bool = True
    """Write the TFRecord RLDS dataset under ``out`` (needs TensorFlow); ``--no-rlds`` with
    ``--arrayrecord`` writes only the episode records."""
    action_noise: float = 0.0
    """Noise injection (DART): the experts execute their actions plus Gaussian noise of
    this standard deviation (action units, motion dimensions, clipped to [-1, 1]); the
    recorded actions are the experts' own, so the demonstrations show corrections from
    states a policy's errors lead to. Failed attempts are still dropped. 0: clean."""
    noise_hold: int = 1
    """Control steps each noise draw is held for (1: white noise; 8: a chunk-long drift)."""
    encode_workers: int = -1
    """With ``--no-rlds``: processes that encode the episode records' frames (PNG / JPEG,
    ~0.2 s an episode at 96 px), the writer thread only writing them. One thread encoding
    held the simulation back on a GPU (800 episodes: ~160 of 176 s). -1: one per CPU core
    beyond two, at most 8 (none on a 2-core machine); 0: the writer thread encodes."""


# What decides an episode's content: a resumed run must ask for the same, or the set would
# mix two kinds of episodes (e.g. clean and noise-injected ones) without saying so.
CONTENT_ARGS = ("robot", "seed", "action_noise", "noise_hold")
STARTED_FILE = "make_demos.started.json"


def check_resume(out_dir, args: Args) -> None:
    """Refuses to resume a part-written set begun with other content settings
    (:data:`CONTENT_ARGS`, recorded in ``STARTED_FILE`` when it began; a set begun before
    the file existed is not checked), then records this run's. With ``--overwrite`` the
    writers have cleared the set: nothing to compare."""
    from pathlib import Path

    from gam_jax.sim.policies import execution_noise
    from gam_jax.utils.cli import UserError
    from gam_jax.utils.files import read_json

    f = Path(out_dir) / STARTED_FILE
    want = {k: getattr(args, k) for k in CONTENT_ARGS}
    want["action_noise"], want["noise_hold"] = execution_noise(args.action_noise, args.noise_hold)
    if f.is_file() and not args.overwrite:
        got = read_json(f)
        diff = {k: (got.get(k), v) for k, v in want.items() if k in got and got[k] != v}
        if diff:
            said = ", ".join(f"--{k.replace('_', '-')} {a} (now {b})" for k, (a, b) in diff.items())
            raise UserError(
                f"{out_dir}: a part-written set begun with {said}; resume it with the same "
                "options, or pass --overwrite to start again"
            )
    from gam_jax.sim.evaluator import write_json

    write_json(f, want)


def encoder_count(args: Args) -> int:
    """The processes that encode the records (``Args.encode_workers``; 0 with RLDS, whose
    writer encodes its own frames)."""
    if args.rlds or not args.arrayrecord:
        return 0
    if args.encode_workers >= 0:
        return args.encode_workers
    return max(0, min(8, (os.cpu_count() or 1) - 2))


def main(args: Args) -> int:
    from tqdm.auto import tqdm

    from gam_jax.data.sim_records import SimRecordWriter, encode_episode
    from gam_jax.sim import demos, tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig
    from gam_jax.sim.evaluator import environment_info, write_json
    from gam_jax.utils.cli import UserError, user_errors

    if not (args.name == "gam_sim" or args.name.startswith("gam_sim_")):
        print(
            f"note: dataset {args.name!r} is not named gam_sim[_*]: the data registry "
            "will not recognise it as the gam_sim family",
            file=sys.stderr,
        )
    with user_errors():  # bad names, an existing dataset: one line, exit 2
        if not (args.rlds or args.arrayrecord):
            raise UserError("--no-rlds writes nothing: give --arrayrecord DIR as well")
        if args.encode_workers < -1:
            raise UserError(f"--encode-workers must be >= -1, got {args.encode_workers}")
        if not 0 <= args.action_noise <= 1:
            raise UserError(f"--action-noise must be in [0, 1], got {args.action_noise}")
        if args.noise_hold < 1:
            raise UserError(f"--noise-hold must be >= 1, got {args.noise_hold}")
        names = tasks.resolve_suite(args.suite)
        cfg = EnvConfig(scene=SceneConfig(robot=args.robot), image_size=args.image_size, depth=True)
        writers = []
        if args.rlds:
            from gam_jax.data.writer import RLDSWriter

            writers.append(
                RLDSWriter(
                    os.path.expanduser(args.out),
                    args.name,
                    image_size=args.image_size,
                    overwrite=args.overwrite,
                    description="gam_jax MJX scripted-expert demonstrations",
                )
            )
        if args.arrayrecord:
            writers.append(
                SimRecordWriter(
                    os.path.expanduser(args.arrayrecord),
                    args.name,
                    image_size=args.image_size,
                    overwrite=args.overwrite,
                )
            )
        for w in writers:
            check_resume(w.dir, args)
    attempts = {n: 0 for n in names}
    wins = {n: 0 for n in names}
    t0 = time.time()
    plan = list(names) * args.episodes
    env = BatchedEnv(cfg, num_envs=args.num_envs, render=True)  # after the writer: fail fast
    with contextlib.ExitStack() as stack:
        for w in writers:
            stack.enter_context(w)
        # Episodes are encoded and written by one thread beside the simulation loop (its
        # PNG / JPEG encoding, ~0.2 s an episode at 96 px, would otherwise stall the GPU
        # between chunks); at most WRITE_AHEAD wait, and a writer's error surfaces here.
        # Exiting the stack waits for the queue before the writers close.
        # With --no-rlds the frames are encoded in processes (encode_workers) and the thread
        # adds the records in order; the processes are entered first, so closed last.
        workers = encoder_count(args)
        encoders = None
        if workers:
            from gam_jax.utils.processes import spawn_pool

            encoders = stack.enter_context(spawn_pool(workers))
        pool = stack.enter_context(concurrent.futures.ThreadPoolExecutor(1, "demo-writer"))
        queued: collections.deque = collections.deque()

        def encode(ep):
            """The episode's record encoding under way in a process, or None."""
            if encoders is None:
                return None
            w, kw = writers[0], dict(language=ep.language, task=ep.task, source=ep.source)
            return encoders.submit(
                encode_episode, w.name, w.image_size, ep.episode_id, ep.steps, **kw
            )

        def write(ep, encoded=None) -> None:
            if encoded is not None:  # the one writer (--no-rlds), its record encoded
                writers[0].add_trajectory(ep.episode_id, encoded.result())
                return
            for w in writers:  # each skips the ids it already has
                w.add_episode(
                    ep.episode_id, ep.steps, language=ep.language, task=ep.task, source=ep.source
                )

        def done(eid):
            return all(w.has_episode(eid) for w in writers)

        # Progress in simulated control steps: the worlds of a batch run together and
        # often end together, so counting episodes would jump from 0 to the batch size.
        total = demos.control_steps(names, args.episodes, args.num_envs, args.chunk)
        bar = tqdm(total=total, desc="expert demos (compiling)", unit="step")

        def on_steps(n: int) -> None:
            if bar.desc.endswith("(compiling)"):
                bar.set_description("expert demos", refresh=False)
            bar.update(n)

        runs = demos.rollouts(
            env,
            names,
            args.episodes,
            seed=args.seed,
            chunk=args.chunk,
            skip=done,
            on_steps=on_steps,
            action_noise=args.action_noise,
            noise_hold=args.noise_hold,
        )
        for i, (ep, eid, ok) in enumerate(runs):
            task = plan[int(eid.split("_")[1])] if ep is None else ep.task
            attempts[task] += 1
            wins[task] += bool(ok)
            if ep is not None:
                queued.append(pool.submit(write, ep, encode(ep)))
            while queued and (len(queued) > WRITE_AHEAD or queued[0].done()):
                queued.popleft().result()
            rate = sum(wins.values()) / max(1, i + 1)
            bar.set_postfix(episodes=f"{i + 1}/{len(plan)}", success=f"{rate:.3f}")
        while queued:
            queued.popleft().result()
        bar.close()
        out_dir = writers[0].dir
    from gam_jax.sim.state import PROPRIO_ROTATION

    summary = {
        "args": dataclasses.asdict(args),
        "proprio_rotation": PROPRIO_ROTATION,
        "expert_success": {n: wins[n] / max(1, attempts[n]) for n in names},
        "attempts": attempts,
        "written": wins,
        "seconds": time.time() - t0,
        **environment_info(),
    }
    write_json(out_dir / "make_demos.json", summary)
    for n in names:
        print(f"{n:24s} expert success {wins[n]}/{attempts[n]}")
    print(f"wrote {sum(wins.values())} episodes to " + ", ".join(str(w.dir) for w in writers))
    return 0


if __name__ == "__main__":
    from gam_jax.sim import cli

    cli.run(main, Args, description=__doc__)
