"""The README's figures for the first command, regenerated from a run's own files.

    python launch/pretrain.py --workdir W --data.data-dir D     # the README's first command
    python bench/first_command.py W                             # the sentence to paste

Reads ``W/report.json`` (wall and CPU seconds per stage, load average at the end, success
per suite; written by ``launch/pretrain.py``) and ``W/summary.json`` (the loss of every
step), and prints the measured figures with their date and load, so the README states what
a run measured rather than what an older one did.
"""

from __future__ import annotations

import datetime
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gam_jax.utils.files import read_json  # noqa: E402

LOSS_STEPS = (1, 11, 61, 100)  # the steps the README quotes


def figures(workdir: str | Path) -> dict:
    """Stage seconds, losses at :data:`LOSS_STEPS`, success counts and load of one run."""
    w = Path(workdir)
    rep, summ = read_json(w / "report.json"), read_json(w / "summary.json")
    losses = dict(zip(summ["loss_steps"], summ["losses"], strict=True))
    stamp = datetime.datetime.fromtimestamp((w / "report.json").stat().st_mtime, datetime.UTC)
    suites = {}
    for name, s in (rep.get("suites") or {}).items():
        suites[name] = (int(s["successes"]), int(s["episodes"]))
    return {
        "date": stamp.date().isoformat(),
        "stages_s": rep["stages_s"],
        "cpu_s": rep.get("stages_cpu_s", {}),
        "loadavg_end": rep.get("loadavg_end"),
        "losses": {s: losses[s] for s in LOSS_STEPS if s in losses},
        "suites": suites,
    }


def sentence(f: dict) -> str:
    stages = ", ".join(f"{k} {v:.0f} s" for k, v in f["stages_s"].items())
    total = sum(f["stages_s"].values())
    loss = ", ".join(f"{v:.4f} at step {k}" for k, v in f["losses"].items())
    load = "/".join(f"{x:.1f}" for x in f["loadavg_end"] or [])
    succ = ", ".join(f"{k}: {a} of {n}" for k, (a, n) in f["suites"].items())
    return (
        f"Measured on {f['date']} (load average {load} at the end): {stages}; "
        f"{total / 60:.1f} minutes in all. Loss {loss}. Success: {succ or 'not evaluated'}."
    )


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python bench/first_command.py WORKDIR", file=sys.stderr)
        return 2
    try:
        print(sentence(figures(args[0])))
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
