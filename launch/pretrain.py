"""Train GAM: pretraining on the RLDS mixture, or the offline demo.

    python launch/pretrain.py                                  # the demo preset (CPU, minutes)
    python launch/pretrain.py --preset first-hour-gpu          # from scratch to success (GPU)
    python launch/pretrain.py --preset gam-giant-pretrain \\
        --data.data-dir /data/rlds --init.da3 /ckpt/track4world_da3.pth --workdir runs/giant
    python launch/pretrain.py --preset demo --steps 50 --model.predictor.depth 1

Every field of ``gam_jax.train.TrainConfig`` overrides from the command line
(``--help`` lists them). The run resumes by itself from the newest checkpoint in
``--workdir``; SIGTERM / SIGINT save a checkpoint and exit. With no dataset in
``--data.data-dir``, the demo presets first write scripted-expert demonstrations there
(``launch/make_demos.py``, sized by ``--demos.*``). With ``--eval.final`` (on in the demo
presets) the newest policy directory is then evaluated in the MJX simulator, nominal and
under ``--eval.final-perturb`` (default ``camera:3``): a success table per task and suite is
printed and ``WORKDIR/eval/`` gets ``report.json``, ``rollouts.mp4`` and ``rollouts.png``.
``WORKDIR/plots/loss.png`` is the loss curve and ``WORKDIR/report.json`` the wall time of
each stage, the success per suite and the files. Multi-host: run one process per host (SLURM
and TPU pods are detected; elsewhere set GAM_COORDINATOR, GAM_NUM_PROCESSES, GAM_PROCESS_ID).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from gam_jax.utils.cli import split_preset  # noqa: F401  (re-exported: launch scripts, tests)

ROOT = Path(__file__).resolve().parents[1]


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


T0 = time.time()  # elapsed seconds in the progress lines count from the process start


def progress(msg: str) -> None:
    """One progress line with the seconds since this process started (the first-hour
    recipe's stages are read off these in a device log)."""
    print(f"[{time.time() - T0:6.0f} s] {msg}", flush=True)


def demo_data_missing(cfg, root: Path) -> bool:
    """Whether the demonstrations must be (re)written into ``root``: RLDS (tfds backend)
    counts as present once ``root/gam_sim`` exists, as before; episode records (grain)
    only once their ``gam_episodes.json`` is written (make_demos resumes a part-written
    dataset, so a run cut during the demonstrations picks up where it stopped)."""
    base = root / "gam_sim"
    if not cfg.data.reads_episode_records:
        return not base.exists()
    from gam_jax.data import episode_record as er
    from gam_jax.utils.cli import UserError

    if any((p / er.INFO_FILE).is_file() for p in base.glob("*")):
        return False
    if any(base.glob("*/dataset_info.json")):
        raise UserError(
            f"{base} holds an RLDS dataset, but --data.backend {cfg.data.backend} reads "
            f"episode records: point --data.data-dir at another directory (the demonstrations are then written "
            f"there as records), convert it with launch/convert_arrayrecord.py, or use "
            f"--data.backend tfds"
        )
    return True


def demo_command(cfg, root: Path) -> list[str]:
    """The ``launch/make_demos.py`` command that writes ``cfg.demos`` into ``root`` in the
    format ``cfg.data.backend`` reads: RLDS for tfds, episode records without TensorFlow
    (``--no-rlds --arrayrecord``) for grain."""
    from gam_jax.train.config import demo_image_size

    demos = cfg.demos
    cmd = [
        sys.executable,
        str(ROOT / "launch" / "make_demos.py"),
        "--out",
        str(root),
        "--episodes",
        str(demos.episodes),
        "--num-envs",
        str(demos.num_envs),
        "--image-size",
        str(demo_image_size(cfg)),
        "--suite",
        demos.suite,
    ]
    if demos.action_noise:
        cmd += ["--action-noise", str(demos.action_noise), "--noise-hold", str(demos.noise_hold)]
    if cfg.data.reads_episode_records:
        cmd += ["--no-rlds", "--arrayrecord", str(root)]
    return cmd


def check_demo_convention(root: Path, demos=None) -> None:
    """Refuses demonstrations whose ``make_demos.json`` records another proprio rotation
    convention than the simulator's (``gam_jax.sim.state.PROPRIO_ROTATION``; none recorded =
    the [0, pi] axis-angle of before 2026-12-23): trained on them, a policy would see other
    proprio in its evaluation. With ``demos`` (the run's ``DemoConfig``), also those
    written with other execution noise than it asks for (none recorded = clean): reusing
    clean demonstrations for a noise-injection run would quietly train on the wrong data."""
    from gam_jax.sim.policies import execution_noise
    from gam_jax.sim.state import PROPRIO_ROTATION
    from gam_jax.utils.cli import UserError
    from gam_jax.utils.files import read_json

    for f in sorted(root.glob("gam_sim/*/make_demos.json")):
        info = read_json(f)
        got = info.get("proprio_rotation", "axis_angle (before 2026-12-23)")
        if got != PROPRIO_ROTATION:
            raise UserError(
                f"{f}: these demonstrations carry proprio rotations as {got!r}, the simulator now "
                f"gives {PROPRIO_ROTATION!r} (docs/sim.md, proprio): delete {f.parent.parent} "
                "and run again to rewrite them"
            )
        if demos is None:
            continue
        args = info.get("args", {})
        noise = execution_noise(args.get("action_noise", 0.0), args.get("noise_hold", 1))
        want = execution_noise(demos.action_noise, demos.noise_hold)
        if noise != want:
            raise UserError(
                f"{f}: these demonstrations were written with --action-noise {noise[0]} "
                f"--noise-hold {noise[1]}, this run asks for --demos.action-noise {want[0]} "
                f"--demos.noise-hold {want[1]}: point --data.data-dir at another directory "
                f"(they are written there) or delete {f.parent.parent}"
            )


def demo_only(cfg) -> bool:
    """Whether the mixture is the simulator's demonstrations alone (``gam_sim``)."""
    return [s.name for s in cfg.data.mixture.specs()] == ["gam_sim"]


def demos_to_write(cfg) -> bool:
    """Whether :func:`ensure_demo_data` will write demonstrations (a gam_sim-only mixture
    whose dataset is missing)."""
    return demo_only(cfg) and demo_data_missing(cfg, Path(cfg.data.data_dir).expanduser())


def compile_beside_demos(cfg):
    """The train step's :func:`gam_jax.train.trainer.plan_step`, started before the
    demonstrations are written so that it compiles while they are (the trainer's process
    only waits for make_demos then: ~130 s of compile on a fresh H100 beside ~176 s of
    demonstrations); None when no demonstrations are to be written, or where JAX would
    take most of the GPU's memory before the simulator's process starts (it preallocates
    75 % unless XLA_PYTHON_CLIENT_PREALLOCATE=false, as bench/device_first_hour.sh sets)."""
    if cfg.source != "rlds" or not demos_to_write(cfg):
        return None
    if os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "").lower() != "false":
        return None
    from gam_jax.train.trainer import plan_step

    plan = plan_step(cfg)
    progress("the train step compiles while the demonstrations are written")
    return plan


def ensure_demo_data(cfg) -> bool:
    """Writes the simulator's expert demonstrations if the demo dataset is missing;
    whether it wrote them."""
    root = Path(cfg.data.data_dir).expanduser()
    if not demos_to_write(cfg):
        if demo_only(cfg):
            check_demo_convention(root, cfg.demos)
        return False
    cmd = demo_command(cfg, root)
    kind = "episode records" if cfg.data.reads_episode_records else "RLDS"
    progress(
        f"demonstrations: no dataset gam_sim in {root}: writing expert demonstrations "
        f"({kind})\n  {' '.join(cmd)}"
    )
    t0 = time.time()
    # A separate process: MJX-Warp can hang the interpreter at exit, and training should
    # not share its memory.
    subprocess.run(cmd, check=True)
    progress(f"demonstrations written in {time.time() - t0:.0f} s")
    return True


def report(
    summary: dict,
    evaluation: dict | None = None,
    stages: dict[str, float] | None = None,
    plots: dict[str, str] | None = None,
    cpu: dict[str, float] | None = None,
) -> None:
    """Prints what the run did and where everything went (``stages`` / ``cpu``: wall and
    CPU seconds per stage)."""
    print()
    if summary.get("stopped"):
        print(
            f"stopped at step {summary['step']} ({summary['stopped']}); run the same command "
            "again to resume"
        )
    else:
        print(trained_line(summary))
    if summary["losses"]:
        first, last = summary["losses"][0], summary["losses"][-1]
        print(
            f"loss {first:.4f} (step {summary['loss_steps'][0]}) -> {last:.4f} "
            f"(step {summary['loss_steps'][-1]})"
        )
    if evaluation is not None:
        from gam_jax.sim import report as sim_report

        reused = " (reused: same policy and settings)" if evaluation.get("reused") else ""
        print(f"\nsimulator success of {evaluation['checkpoint']}{reused}")
        print("\n".join(sim_report.summary_lines(evaluation)))
        print()
    print(f"checkpoints   {summary['checkpoints']}")
    if summary.get("policy"):
        print(f"policy        {summary['policy']}")
        print(f"  evaluate:   python launch/evaluate.py {summary['policy']} --episodes 10")
    if summary.get("tensorboard"):
        print(f"tensorboard   tensorboard --logdir {summary['tensorboard']}")
    if evaluation is not None:
        files = evaluation["files"]
        print(f"eval report   {files['report']}")
        if "video" in files:
            print(f"rollouts      {files['video']}")
        if "still" in files:
            print(f"last frame    {files['still']}")
        if "video_error" in files:
            print(f"              {files['video_error']}")
    for name, path in (plots or {}).items():
        print(f"plot          {path}  ({name})")
    print(f"summary       {summary['workdir']}/summary.json")
    if stages:
        times = ", ".join(f"{k} {v / 60:.1f}" for k, v in stages.items())
        print(f"wall time     {sum(stages.values()) / 60:.1f} min ({times})")
    if cpu:
        print(f"CPU time      {sum(cpu.values()) / 60:.1f} min on {os.cpu_count()} cores")


def trained_line(summary: dict) -> str:
    """What this call trained; a resumed run says from where (its losses and plot cover
    the whole run, earlier calls included)."""
    start, step = summary.get("start_step", 0), summary["step"]
    n = summary.get("trained_steps", step - start)
    if not start:
        return f"trained {n} steps"
    if not n:
        return f"nothing left to train: resumed at step {step}, the last step of the run"
    return f"trained {n} steps ({start + 1}-{step}; resumed from the checkpoint of step {start})"


def final_evaluation(cfg, summary: dict) -> dict | None:
    """The final MJX evaluation of the run's newest policy (``cfg.eval.final``), or None
    when it is off, the run stopped early or wrote no policy directory."""
    if not cfg.eval.final or summary.get("stopped") or not summary.get("policy"):
        return None
    from gam_jax.train.evaluation import final_evaluation as evaluate

    n = cfg.eval.final_episodes
    print()
    progress(
        f"final evaluation: {n} episode{'s' * (n != 1)} per task of '{cfg.eval.final_suite}', "
        f"nominal + {list(cfg.eval.final_perturb)}; building the simulator (MJX-Warp compiles "
        "its kernels on first use)"
    )
    return evaluate(cfg, summary["policy"], Path(summary["workdir"]) / "eval")


def write_plots(summary: dict) -> dict[str, str]:
    """``WORKDIR/plots/loss.png`` from the summary's per-step losses; a resumed run that
    trained no step keeps the one it has ({} when there is none)."""
    from gam_jax.train.plots import loss_curve

    path = Path(summary["workdir"]) / "plots" / "loss.png"
    if summary["losses"]:
        loss_curve(summary["loss_steps"], summary["losses"], path)
    return {"loss curve": str(path)} if path.exists() else {}


def cpu_seconds() -> float:
    """CPU time (user + system) of this process and its finished children: the stage
    times' load-independent twin (a loaded host stretches wall time, not CPU time)."""
    import resource

    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None, default_preset: str = "demo") -> int:
    from gam_jax.utils import cli, console

    argv = sys.argv[1:] if argv is None else argv
    console.setup(console.flag(argv))  # before JAX / TensorFlow load: --verbose or quiet
    if any(a in ("-h", "--help") for a in argv):
        parse(argv, default_preset)  # tyro prints the help and exits
    from gam_jax.train import distributed

    distributed.initialize()
    stages: dict[str, float] = {}  # wall seconds per stage
    cpu: dict[str, float] = {}  # CPU seconds per stage

    def timed(name: str, t0: float, c0: float) -> None:
        stages[name], cpu[name] = time.time() - t0, cpu_seconds() - c0

    t0, c0 = time.time(), cpu_seconds()
    with cli.user_errors():
        cfg, _ = parse(argv, default_preset)
        from gam_jax.train.trainer import check_workdir

        check_workdir(Path(cfg.workdir))  # now, not after the demonstrations are written
        plan = compile_beside_demos(cfg)
        if cfg.source == "rlds" and ensure_demo_data(cfg):
            timed("demonstrations", t0, c0)
    from gam_jax.data.errors import DataError
    from gam_jax.train import train

    t0, c0 = time.time(), cpu_seconds()
    progress(
        f"training: {cfg.name}, {cfg.steps} steps of batch {cfg.batch_size} from "
        f"{cfg.data.data_dir} ({cfg.data.backend} backend)"
    )
    with cli.user_errors(DataError):  # missing, empty or corrupt data, found at any step
        summary = train(cfg, started=T0, plan=plan)  # time_limit_s counts from T0
    timed("training", t0, c0)
    progress(
        f"training ended at step {summary['step']} in {stages['training']:.0f} s"
        + (f" (stopped: {summary['stopped']})" if summary.get("stopped") else "")
        + (f" (the time limit, {cfg.time_limit_s:.0f} s)" if summary.get("time_limited") else "")
    )
    import jax

    if jax.process_index() != 0:
        return 0
    t0, c0 = time.time(), cpu_seconds()
    evaluation = final_evaluation(cfg, summary)
    if evaluation is not None:
        timed("evaluation", t0, c0)
        progress(f"final evaluation done in {stages['evaluation']:.0f} s")
    plots = write_plots(summary)
    record = {
        "config": cfg.name,
        "step": summary["step"],
        "stages_s": stages,
        "stages_cpu_s": cpu,
        "cpu_count": os.cpu_count(),
        "loadavg_end": list(os.getloadavg()),
        "policy": summary.get("policy"),
        "suites": None if evaluation is None else evaluation["suites"],
        "files": {**({} if evaluation is None else evaluation["files"]), **plots},
    }
    from gam_jax.utils.files import write_text_atomic

    write_text_atomic(Path(summary["workdir"]) / "report.json", json.dumps(record, indent=1) + "\n")
    report(summary, evaluation, stages, plots, cpu)
    return 0


if __name__ == "__main__":
    from gam_jax.utils import cli

    # hard exit: after MJX-Warp ran (periodic evaluation, demo data) the interpreter can
    # hang at exit; everything is saved and flushed before main returns.
    cli.run_main(main, hard_exit=True)
