"""Does the same seed give the same success table? The scripted expert, evaluated twice.

    python bench/sim_determinism.py --episodes 10 --num-envs 100 --out /tmp/det   # all tasks

Issue 20 asks whether an evaluation on the GPU is reproducible: MJX-Warp's contact kernels
accumulate with atomics, whose order may differ between runs, and contact-rich grasps could
amplify a last-bit difference into another outcome. This runs :func:`gam_jax.sim.evaluator.run`
``--repeats`` times on one environment (built once: the same compiled programs, the same
episode seeds) and compares every episode's success and length (the control step it ended
at) with the first run's. The expert acts inside the jitted rollout, so nothing here is host
randomness: any difference is the simulator's. A different length without a different
outcome still counts: it is the more sensitive sign.

Stages (progress line with the seconds since the start, ``determinism.json`` rewritten after
each): ``env``, ``run_1`` .. ``run_R``, then the comparison (``differ_success``,
``differ_length``, ``max_length_diff``, ``differing``: the first 20 episodes whose length
differs, per later run; each run's success rate and table).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

if __package__ in (None, ""):  # python bench/sim_determinism.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import envinfo  # noqa: E402
from bench.stages import Stages  # noqa: E402


def compare(runs: list[dict]) -> dict:
    """Per-episode differences of ``runs`` (evaluator.run results) against the first."""
    import numpy as np

    from gam_jax.sim import tasks

    base = runs[0]
    out = {"differ_success": [], "differ_length": [], "max_length_diff": [], "differing": []}
    for r in runs[1:]:
        n = min(len(base["success"]), len(r["success"]))
        ds = np.flatnonzero(base["success"][:n] != r["success"][:n])
        dl = np.flatnonzero(base["length"][:n] != r["length"][:n])
        out["differ_success"].append(int(ds.size))
        out["differ_length"].append(int(dl.size))
        diff = np.abs(base["length"][:n].astype(int) - r["length"][:n])
        out["max_length_diff"].append(int(diff.max()) if n else 0)
        out["differing"].append(
            [
                {
                    "episode": int(i),
                    "task": tasks.TASK_NAMES[int(base["task"][i])],
                    "success": [bool(base["success"][i]), bool(r["success"][i])],
                    "length": [int(base["length"][i]), int(r["length"][i])],
                }
                for i in dl[:20]
            ]
        )
    out["identical"] = not any(out["differ_success"]) and not any(out["differ_length"])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="all")
    p.add_argument("--episodes", type=int, default=10, help="per task and perturbation level")
    p.add_argument("--perturb", nargs="*", default=[], help="e.g. camera:3 (the expert is blind)")
    p.add_argument("--num-envs", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--max-steps", type=int, default=None, help="cap on the step limits")
    p.add_argument("--out", default="runs/determinism")
    args = p.parse_args(argv)
    if args.repeats < 2:
        p.error(f"--repeats must be >= 2, got {args.repeats}")
    signal.signal(signal.SIGTERM, lambda sig, _: sys.exit(128 + sig))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = Stages(out / "determinism.json", log=out / "determinism.log")
    rec = run.new_record(
        name="sim_determinism",
        **envinfo.environment(("jax",)),
        config={k: v for k, v in vars(args).items() if k != "out"},
    )
    from gam_jax.sim import evaluator, policies

    cfg = evaluator.EvalConfig(
        suite=args.suite,
        episodes=args.episodes,
        perturb=tuple(args.perturb),
        seed=args.seed,
        max_steps=args.max_steps,
    )
    num_envs = evaluator.batch_size(cfg, args.num_envs)
    with run.stage("env", rec):
        from gam_jax.sim import assets
        from gam_jax.sim.env import BatchedEnv, EnvConfig

        assets.robosuite_assets()
        env = BatchedEnv(EnvConfig(depth=False), num_envs=num_envs, render=False)
        rec["sim_versions"] = envinfo.sim_versions()
        rec["num_envs"] = num_envs
    runs = []
    for i in range(args.repeats):
        with run.stage(f"run_{i + 1}", rec):
            r = evaluator.run(env, policies.ExpertPolicy(), cfg, progress=False)
        runs.append(r)
        rec.setdefault("success_rate", []).append(float(r["success"].mean()))
        rec.setdefault("per_task", []).append(evaluator.summarize(r)["per_task"])
        rec.setdefault("rates", []).append(evaluator.rates(r))
        rec["episodes"] = len(r["success"])
        if len(runs) > 1:
            rec.update(compare(runs))
        run.save()
        run.say(
            f"run {i + 1}: success {rec['success_rate'][-1]:.3f} over {rec['episodes']} episodes"
            + (
                f"; vs run 1: {rec['differ_success'][-1]} outcomes, "
                f"{rec['differ_length'][-1]} lengths differ"
                if len(runs) > 1
                else ""
            )
        )
    run.say(f"identical: {rec['identical']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
