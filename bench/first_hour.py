"""Benchmark records of a first-hour run (``launch/pretrain.py`` with a final evaluation).

    python -m bench.first_hour RUN_DIR --out first_hour.json [--variant no-future-losses]

Reads ``RUN_DIR/report.json`` (stage wall times, written by ``launch/pretrain.py``),
``RUN_DIR/eval/report.json`` (the simulator's report; written by the final evaluation or by
``launch/evaluate.py --out RUN_DIR/eval`` after a time-limited run) and
``RUN_DIR/config.json``, and writes one record per suite: ``suite`` (``nominal``,
``camera``, ...), ``level``, ``success_rate`` (a fraction, over every episode of every task
of that suite), ``per_task``, ``episodes``, ``device``, ``config``, ``variant``,
``train_minutes``, ``total_minutes``, ``steps``, the loss weights and the machine
(:func:`bench.envinfo.environment`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def records(run: Path, variant: str, env: dict) -> list[dict]:
    """One record per suite of the run's evaluation report."""
    run = Path(run)
    ev = json.loads((run / "eval" / "report.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    stages = {}
    if (run / "report.json").exists():
        stages = json.loads((run / "report.json").read_text()).get("stages_s", {})
    summary = json.loads((run / "summary.json").read_text())
    loss = cfg["model"]["loss"]
    common = {
        "config": cfg["name"],
        "variant": variant,
        "device": env.get("device") or ev.get("device"),
        "steps": summary["step"],
        "batch_size": cfg["batch_size"],
        "image_size": cfg["model"]["image_size"],
        "lambda_feat": loss["lambda_feat"],
        "lambda_depth": loss["lambda_depth"],
        "train_minutes": round(stages["training"] / 60, 2) if "training" in stages else None,
        "stage_minutes": {k: round(v / 60, 2) for k, v in stages.items()},
        "total_minutes": round(sum(stages.values()) / 60, 2) if stages else None,
        "checkpoint": ev.get("checkpoint"),
        "eval_seed": (ev.get("eval_config") or ev.get("args") or {}).get("seed"),
        **env,
    }
    out = []
    for name, s in ev["suites"].items():
        suite = "nominal" if name == "nominal" else s["axis"]
        out.append(
            {
                "suite": suite,
                "level": s["level"],
                "success_rate": s["success_rate"],
                "episodes": s["episodes"],
                "per_task": s["per_task"],
                **common,
            }
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the run's work directory")
    ap.add_argument("--out", required=True, help="JSON file to write (a list of records)")
    ap.add_argument("--variant", default="full", help="label, e.g. no-future-losses")
    args = ap.parse_args(argv)
    from bench import envinfo

    recs = records(args.run, args.variant, envinfo.environment(("jax",)))
    envinfo.write_record(args.out, recs)
    for r in recs:
        print(
            f"{r['variant']:18s} {r['suite']}:{r['level']}  success {r['success_rate']:.3f} "
            f"over {r['episodes']} episodes  (train {r['train_minutes']} min, {r['device']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
