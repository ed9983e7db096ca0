"""The main job on one accelerator: ``launch/pretrain.py`` trains, is preempted, resumes.

Two parts, each rewriting ``--out`` after every stage (``bench.stages``):

1. ``checkpoint_io``: the trainer's own :class:`gam_jax.train.checkpoints.Checkpoints` saves
   a random state in the preset's shapes (gam-giant: 1.35 B params, fp32 masters, AdamW
   moments), waits for it, and restores it into the target shardings: seconds and bytes.
2. ``main_job``: ``launch/pretrain.py --preset PRESET --source synthetic`` for ``--steps``
   steps with a checkpoint every ``--every``; once checkpoint ``--every`` is on disk the
   process gets SIGTERM (a preemption: it saves and exits 0), then the same command runs
   again and must resume from that step and finish, writing ``policy_<steps>``. Per run:
   wall seconds, exit code, the step times it logged (``step_ms=``), the steps it
   resumed from and reached (``summary.json``).

    python bench/pretrain_resume.py --out /tmp/pr.json                     # GPU, giant
    python bench/pretrain_resume.py --preset demo --steps 6 --every 2 \\
        --batch-size 2 --out /tmp/pr.json                                  # CPU rehearsal
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402

from bench import envinfo  # noqa: E402
from bench.stages import Stages  # noqa: E402
from bench.timing import Deadline  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.exists() else 0


def checkpoint_io(args, run: Stages, env: dict) -> None:
    import jax

    from bench.fill import random_train_state
    from gam_jax.models.gam import GAM
    from gam_jax.train import checkpoints as ckpt_lib
    from gam_jax.train import config as C
    from gam_jax.train import optim, trainer
    from gam_jax.train import sharding as sh
    from gam_jax.train import state as state_lib

    rec = run.new_record(name="checkpoint_io", preset=args.preset, **env)
    with run.stage("config", rec):
        cfg = C.get_config(args.preset).replace(
            batch_size=args.batch_size, mesh=C.MeshConfig(data=-1, fsdp=1), source="synthetic"
        )
        mesh = sh.make_mesh(cfg.mesh)
        shapes = GAM(cfg.model).param_shapes()
        opt = optim.make(cfg.optim, state_lib.trainable_labels(shapes, cfg.model), cfg.steps)
        target = trainer.abstract_state(cfg, opt, mesh)
        rec["state_bytes"] = sh.bytes_per_device(
            target, jax.tree_util.tree_map(lambda x: x.sharding, target)
        )
    with run.stage("state", rec):
        state = random_train_state(target)
        jax.block_until_ready(state)
    root = Path(args.workdir) / "checkpoint_io"
    shutil.rmtree(root, ignore_errors=True)
    for mode in ("blocking", "async"):
        ck = ckpt_lib.Checkpoints(
            root / mode,
            C.CheckpointConfig(every=1, keep=2, async_save=mode == "async"),
            with_data=False,
        )
        with run.stage(f"save_{mode}", rec):
            t0 = time.perf_counter()
            ck.save(1, state, {"step": 1, "format": "bench"})
            rec[f"save_{mode}_call_s"] = time.perf_counter() - t0  # the trainer waits this long
            ck.wait()
        rec[f"saved_{mode}_bytes"] = _du(ck.step_dir(1))
        if mode == "async":
            with run.stage("restore", rec):
                got = ck.restore(1, target)
                jax.block_until_ready(got)
        ck.close()
    gb = rec["saved_blocking_bytes"] / 1e9
    run.say(
        f"checkpoint {gb:.2f} GB: save {rec['save_blocking_s']:.1f} s blocking, async call "
        f"{rec['save_async_call_s']:.1f} s (+ {rec['save_async_s'] - rec['save_async_call_s']:.1f}"
        f" s in the background), restore {rec.get('restore_s', float('nan')):.1f} s"
    )
    del state
    shutil.rmtree(root, ignore_errors=True)


STEP_MS = re.compile(r"step_ms=([0-9.]+(?:e[+-]?[0-9]+)?)")


def _pretrain_cmd(args, workdir: Path) -> list[str]:
    cmd = [
        sys.executable, str(ROOT / "launch" / "pretrain.py"),
        "--preset", args.preset, "--source", "synthetic", "--workdir", str(workdir),
        "--batch-size", str(args.batch_size), "--mesh.fsdp", "1", "--steps", str(args.steps),
        "--checkpoint.every", str(args.every), "--log.every", str(args.log_every),
        "--t5", "random", "--log.depth-image-every", "0",
    ]  # fmt: skip
    if args.no_init:
        cmd += ["--init.da3", "None", "--init.gam", "None"]
    return cmd + args.pretrain_args


def _watch(proc, log: Path, until, dl: Deadline, margin: float):
    """Waits for ``proc``; ``until()`` True -> SIGTERM once. Returns (rc, t_signal)."""
    t_sig = None
    while proc.poll() is None:
        if t_sig is None and until is not None and until():
            proc.send_signal(signal.SIGTERM)
            t_sig = time.time()
        if dl.left() < margin:
            proc.kill()
            proc.wait()
            return "killed at the deadline", t_sig
        time.sleep(0.5)
    return proc.returncode, t_sig


def main_job(args, run: Stages, dl: Deadline, env: dict) -> None:
    workdir = Path(args.workdir) / "main_job"
    shutil.rmtree(workdir, ignore_errors=True)
    cmd = _pretrain_cmd(args, workdir)
    rec = run.new_record(name="main_job", preset=args.preset, command=" ".join(cmd), **env)
    ck = workdir / "checkpoints" / str(args.every)
    for i, part in enumerate(("first", "resumed")):
        log = Path(args.log_dir) / f"pretrain_{part}.log"
        with run.stage(f"run_{part}", rec), log.open("w") as f:
            t0 = time.time()
            proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=os.environ.copy())
            until = (
                (lambda: ck.is_dir() and (ck / "_CHECKPOINT_METADATA").exists()) if i == 0 else None
            )
            try:
                rc, t_sig = _watch(proc, log, until, dl, args.margin)
            finally:  # this script stopped (its own SIGTERM): the trainer must not outlive it
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            rec[f"{part}_rc"] = rc
            rec[f"{part}_wall_s"] = time.time() - t0
            if t_sig is not None:
                rec[f"{part}_sigterm_after_s"] = t_sig - t0
                rec[f"{part}_exit_after_sigterm_s"] = time.time() - t_sig
        text = log.read_text(errors="replace")
        rec[f"{part}_step_ms"] = [float(x) for x in STEP_MS.findall(text)]
        rec[f"{part}_log_tail"] = text[-1500:]
        summary = workdir / "summary.json"
        if summary.exists():
            s = json.loads(summary.read_text())
            rec[f"{part}_summary"] = {
                k: s.get(k) for k in ("start_step", "step", "stopped", "policy")
            }
            rec[f"{part}_losses"] = s.get("losses")
        run.save()
        run.say(
            f"{part}: rc {rc}, {rec[f'{part}_wall_s']:.0f} s, step_ms {rec[f'{part}_step_ms']}, "
            f"summary {rec.get(f'{part}_summary')}"
        )
        if rc != 0:
            rec["error"] = f"run_{part}: exit {rc}"
            run.save()
            return
    policy = workdir / f"policy_{args.steps}"
    rec["policy_dir"] = str(policy) if policy.is_dir() else None
    rec["policy_bytes"] = _du(policy)
    rec["checkpoint_steps"] = sorted(
        int(p.name) for p in (workdir / "checkpoints").iterdir() if p.name.isdigit()
    )
    rec["checkpoint_bytes"] = _du(workdir / "checkpoints" / str(args.steps))
    # SIGTERM lands after checkpoint --every; the trainer saves the step it is on and stops.
    stopped_at = (rec.get("first_summary") or {}).get("step")
    resumed_from = (rec.get("resumed_summary") or {}).get("start_step")
    ok = stopped_at and resumed_from == stopped_at and rec["policy_dir"]
    rec["resumed_ok"] = bool(ok)
    run.say(
        f"resumed from {rec.get('resumed_summary', {}).get('start_step')}, policy {rec['policy_dir']}"
    )
    run.save()


def _on_sigterm(signum, frame):
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="gam-giant-pretrain")
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument(
        "--every", type=int, default=10, help="checkpoint period; SIGTERM after the first"
    )
    ap.add_argument("--log-every", type=int, default=5)
    ap.add_argument("--no-init", action=argparse.BooleanOptionalAction, default=True,
                    help="random init (no DA3 / GAM weights on the machine)")  # fmt: skip
    ap.add_argument("--parts", default="checkpoint_io,main_job")
    ap.add_argument("--workdir", default="/tmp/pretrain_resume")
    ap.add_argument("--seconds", type=float, default=1e9, help="budget; $BENCH_DEADLINE wins")
    ap.add_argument("--margin", type=float, default=5.0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--log-dir", default=None, help="pretrain logs (default: beside --out)")
    ap.add_argument("pretrain_args", nargs="*", help="more launch/pretrain.py flags (after --)")
    args = ap.parse_args(argv)
    args.log_dir = args.log_dir or (str(Path(args.out).parent) if args.out else args.workdir)
    Path(args.log_dir).mkdir(parents=True, exist_ok=True)
    signal.signal(signal.SIGTERM, _on_sigterm)
    dl = Deadline.from_env(args.seconds)
    run = Stages(args.out)
    env = envinfo.environment(("jax",))
    parts = args.parts.split(",")
    if "checkpoint_io" in parts:
        try:
            checkpoint_io(args, run, env)
        except Exception:
            pass  # recorded by its stage
    if "main_job" in parts:
        main_job(args, run, dl, env)
    run.save()
    return 0 if all("error" not in r for r in run.records) else 1


if __name__ == "__main__":
    sys.exit(main())
