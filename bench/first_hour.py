"""Benchmark records of a first-hour run (``launch/pretrain.py`` with a final evaluation).

    python -m bench.first_hour RUN_DIR --out first_hour.json [--variant no-future-losses]
    python -m bench.first_hour RUN_DIR --eval-args   # newest policy, launch/evaluate.py flags

Reads ``RUN_DIR/report.json`` (stage wall times, written by ``launch/pretrain.py``),
``RUN_DIR/eval/report.json`` (the simulator's report; written by the final evaluation or by
``launch/evaluate.py --out RUN_DIR/eval`` after a time-limited run), if present
``RUN_DIR/eval_demo_layouts/report.json`` (``launch/evaluate.py --demo-layouts``: the same
policy on its demonstrations' scenes; records with ``scenes`` ``training``, the others
``fresh``), ``RUN_DIR/config.json``
and ``RUN_DIR/summary.json``, and writes one record per suite: ``suite`` (``nominal``,
``camera``, ...), ``level``, ``success_rate`` (a fraction, over every episode of every task
of that suite), ``per_task``, ``episodes``, ``device``, ``config``, ``variant``,
``train_minutes``, ``total_minutes``, ``steps``, ``stopped`` (why training ended early, e.g.
``SIGTERM`` from the time budget; null when it ran its steps), ``evaluated_by``, the loss
weights and the machine (:func:`bench.envinfo.environment`).

A run the budget cut before any evaluation still gets its records: one per suite the config
asked for, ``success_rate`` null, ``episodes`` 0 and ``missing`` naming the files that were not
written, so a device call always brings back what happened.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gam_jax.policy.checkpoint import step_of_dir


def _read(path: Path, missing: list[str]) -> dict | None:
    """The JSON object at ``path``, or None (its name appended to ``missing``)."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        missing.append(str(path))
        return None


def planned_suites(cfg: dict) -> list[tuple[str, int]]:
    """(suite, level) of each suite the run's final evaluation was to have: nominal, then
    every level of ``eval.final_perturb`` (``axis:L[,L...]``)."""
    out = [("nominal", 0)]
    for spec in (cfg.get("eval") or {}).get("final_perturb", []):
        axis, _, levels = spec.partition(":")
        out += [(axis, int(v)) for v in levels.split(",") if v.strip()]
    return out


def records(run: Path, variant: str, env: dict) -> list[dict]:
    """One record per suite of the run's evaluation report (or of its plan, when the
    report is missing)."""
    run = Path(run)
    missing: list[str] = []
    cfg = _read(run / "config.json", missing) or {}
    summary = _read(run / "summary.json", missing) or {}
    run_report = _read(run / "report.json", missing) or {}
    ev = _read(run / "eval" / "report.json", missing)
    stages = run_report.get("stages_s", {})
    loss = (cfg.get("model") or {}).get("loss", {})
    if ev is None:
        evaluated_by = None
    elif run_report.get("suites"):
        evaluated_by = "launch/pretrain.py (final evaluation)"
    else:
        evaluated_by = "launch/evaluate.py (after the budget stopped pretrain.py)"
    # The step of the evaluated policy directory (``.../policy_N``). A run that crashed
    # writes no summary.json, so the one there can be an earlier call's (seen on the GPU:
    # a resumed run trained 1 -> 1000 and died, the summary still said step 1): then the
    # policy's step wins and ``stopped`` says that the end is not known.
    checkpoint = (ev or {}).get("checkpoint")
    policy_step = step_of_dir(checkpoint) if checkpoint else None
    steps, stopped = summary.get("step"), summary.get("stopped")
    stale = policy_step is not None and (steps is None or steps < policy_step)
    if stale:
        steps, stopped = policy_step, "unknown: no summary.json of this run (crashed?)"
    common = {
        "config": cfg.get("name"),
        "variant": variant,
        "device": env.get("device") or (ev or {}).get("device"),
        "steps": steps,
        "planned_steps": cfg.get("steps"),
        "stopped": stopped,
        # TrainConfig.time_limit_s ended training before planned_steps (a planned end).
        "time_limit_s": cfg.get("time_limit_s"),
        "time_limited": bool(summary.get("time_limited")),
        "policy_step": policy_step,
        **({"stale_summary_step": summary.get("step")} if stale else {}),
        "evaluated_by": evaluated_by,
        "batch_size": cfg.get("batch_size"),
        "image_size": (cfg.get("model") or {}).get("image_size"),
        "data_backend": (cfg.get("data") or {}).get("backend"),
        "lambda_feat": loss.get("lambda_feat"),
        "lambda_depth": loss.get("lambda_depth"),
        "train_minutes": round(stages["training"] / 60, 2) if "training" in stages else None,
        "stage_minutes": {k: round(v / 60, 2) for k, v in stages.items()},
        "total_minutes": round(sum(stages.values()) / 60, 2) if stages else None,
        "checkpoint": (ev or {}).get("checkpoint"),
        "eval_seed": _seed(ev or {}),
        # DataConfig.holdout: the held-out and the fixed training batches' losses by step.
        **({"holdout": summary["holdout"]} if summary.get("holdout") else {}),
        **({"missing": missing} if missing else {}),
        **env,
    }
    if ev is None:
        return [
            {
                "suite": suite,
                "level": level,
                "success_rate": None,
                "episodes": 0,
                "per_task": {},
                **common,
            }
            for suite, level in planned_suites(cfg)
        ]
    out = _suite_records(ev, common, "fresh")
    # launch/evaluate.py --demo-layouts (bench/device_first_hour.sh): the training scenes.
    train = _read(run / "eval_demo_layouts" / "report.json", [])
    if train is not None:
        out += _suite_records(train, {**common, "eval_seed": _seed(train)}, "training")
    return out


def _seed(ev: dict):
    return (ev.get("eval_config") or ev.get("args") or ev.get("protocol") or {}).get("seed")


def _suite_records(ev: dict, common: dict, scenes: str) -> list[dict]:
    """One record per suite of a simulator report; ``scenes``: ``fresh`` (the evaluation's
    own) or ``training`` (``--demo-layouts``: the demonstrations' scenes)."""
    out = []
    for name, s in ev["suites"].items():
        out.append(
            {
                "suite": "nominal" if name == "nominal" else s["axis"],
                "level": s["level"],
                "scenes": scenes,
                "success_rate": s["success_rate"],
                "episodes": s["episodes"],
                "per_task": s["per_task"],
                **common,
            }
        )
    return out


def newest_policy(run: Path) -> Path | None:
    """The run's ``policy_<step>`` directory of the highest step, or None."""
    dirs = [(step_of_dir(d), d) for d in Path(run).glob("policy_*") if d.is_dir()]
    dirs = [(s, d) for s, d in dirs if s is not None]
    return max(dirs)[1] if dirs else None


def eval_args(run: Path) -> tuple[list[str], list[str]]:
    """``launch/evaluate.py`` flags of the run's final evaluation (its suites, episodes,
    worlds, seed, video, perturbations) and of the same policy on its demonstrations' scenes
    (nominal, ``--demo-layouts`` with their seed 0 and suite, no video)."""
    from gam_jax.train.evaluation import final_sim_config
    from gam_jax.train.trainer import load_run_config

    c = load_run_config(run)
    e = final_sim_config(c)
    base = ["--suite", e.suite, "--episodes", str(e.episodes), "--num-envs", str(c.eval.num_envs)]
    final = base + ["--seed", str(e.seed), "--video-envs", str(e.video_envs)]
    final += ["--perturb", *e.perturb] if e.perturb else []
    scenes = base + ["--seed", "0", "--video-envs", "0", "--demo-layouts"]
    return final, scenes + ["--demo-suite", c.demos.suite]


def line(r: dict) -> str:
    """One printed line per record."""
    rate = "none (no evaluation)" if r["success_rate"] is None else f"{r['success_rate']:.3f}"
    stopped = f", stopped at step {r['steps']}: {r['stopped']}" if r["stopped"] else ""
    return (
        f"{r['variant']:18s} {r['suite']}:{r['level']}"
        f"{' (training scenes)' if r.get('scenes') == 'training' else ''}  success {rate} over {r['episodes']} "
        f"episodes  (train {r['train_minutes']} min{stopped}, {r['device']})"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the run's work directory")
    ap.add_argument("--out", help="JSON file to write (a list of records)")
    ap.add_argument("--variant", default="full", help="label, e.g. no-future-losses")
    ap.add_argument(
        "--eval-args",
        action="store_true",
        help="print three lines instead: the newest policy directory (empty if none), the "
        "launch/evaluate.py flags of the final evaluation, those of the training scenes'",
    )
    args = ap.parse_args(argv)
    if args.eval_args:
        final, scenes = eval_args(args.run)
        print(newest_policy(args.run) or "")
        print(" ".join(final))
        print(" ".join(scenes))
        return 0
    if not args.out:
        ap.error("--out is required (or --eval-args)")
    from bench import envinfo

    recs = records(args.run, args.variant, envinfo.environment(("jax",)))
    envinfo.write_record(args.out, recs)
    for r in recs:
        print(line(r))
    if recs and "missing" in recs[0]:
        print("missing: " + ", ".join(recs[0]["missing"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
