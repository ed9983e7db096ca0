"""The training curve from a trainer's console log, for runs that died before their plot.

    python -m bench.progress_log pretrain_full.log --plot loss.png --out curve.json

``launch/pretrain.py`` prints its progress bar (tqdm, carriage returns) with the logged
metrics every ``log.every`` steps: ``123/3000 [01:02<...] loss=1.62, loss_action=0.17,
..., samples_per_s=279, step_ms=229``. A run that is killed or crashes writes no
summary.json and no plot, but its log came back from the device: this reads the last
line of each logged step into rows ``{"step", "elapsed_s", metric: value...}``, and draws
the loss with :func:`gam_jax.train.plots.loss_curve`.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

_BAR = re.compile(r"(\d+)/(\d+) \[(?:(\d+):)?(\d+):(\d+)<")
_KV = re.compile(r"(\w+)=(-?[0-9.]+(?:e[+-]?\d+)?)")


def rows(text: str) -> list[dict]:
    """One row per logged step (the last bar update of that step), in step order."""
    out: dict[int, dict] = {}
    for line in re.split(r"[\r\n]", text):
        m = _BAR.search(line)
        kv = dict(_KV.findall(line[m.end() :])) if m else {}
        if not m or "loss" not in kv:
            continue
        h, mi, s = (int(g or 0) for g in m.group(3, 4, 5))
        out[int(m.group(1))] = {
            "step": int(m.group(1)),
            "of": int(m.group(2)),
            "elapsed_s": 3600 * h + 60 * mi + s,
            **{k: float(v) for k, v in kv.items()},
        }
    return [out[k] for k in sorted(out)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path)
    p.add_argument("--out", type=Path, default=None, help="JSON of the rows")
    p.add_argument("--plot", type=Path, default=None, help="PNG of the loss")
    p.add_argument("--title", default=None)
    a = p.parse_args(argv)
    r = rows(a.log.read_text(errors="replace"))
    if not r:
        raise SystemExit(f"{a.log}: no progress-bar line with a loss in it")
    if a.out:
        a.out.write_text(json.dumps(r, indent=1) + "\n")
    if a.plot:
        from gam_jax.train.plots import loss_curve

        title = (
            a.title
            or f"training loss ({a.log.name}, every {r[1]['step'] - r[0]['step'] if len(r) > 1 else 1} steps)"
        )
        loss_curve([x["step"] for x in r], [x["loss"] for x in r], a.plot, title=title)
    print(
        f"{len(r)} logged steps, {r[0]['step']} -> {r[-1]['step']}: loss {r[0]['loss']} -> {r[-1]['loss']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
