"""Writes the preset configs as JSON into ``configs/`` (a readable copy of every default).

    python launch/write_configs.py            # rewrite configs/
    python launch/write_configs.py --check    # exit 1 if a file differs from the code

The files are generated from the dataclass presets, which stay the source of truth; a
test runs ``--check``. The text is ``gam_jax.utils.config.to_json`` (what ``save_json``
writes with every checkpoint); load one with ``load_json(cls, path)``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def presets() -> dict[str, object]:
    """``{relative path: config instance}`` of everything written to ``configs/``."""
    from gam_jax.data.config import DataConfig
    from gam_jax.models import da3, gam
    from gam_jax.sim.env import EnvConfig
    from gam_jax.sim.evaluator import EvalConfig
    from gam_jax.train import config as train_config

    out: dict[str, object] = {}
    for name in gam.CONFIG_NAMES:
        out[f"model/{name}.json"] = gam.get_config(name)
    for name in da3.CONFIG_NAMES:
        out[f"model/{name}.json"] = da3.get_config(name)
    out["data/pretrain.json"] = DataConfig()
    out["sim/env.json"] = EnvConfig()
    out["sim/eval.json"] = EvalConfig()
    for name in train_config.PRESET_NAMES:
        out[f"train/{name}.json"] = train_config.get_config(name)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    ap.add_argument("--out", default=str(ROOT / "configs"))
    args = ap.parse_args(argv)
    from gam_jax.utils.config import to_json

    stale = []
    for rel, cfg in presets().items():
        path = Path(args.out) / rel
        text = to_json(cfg)
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(rel)
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path}")
    if stale:
        print(f"stale in {args.out}: {stale}; run python launch/write_configs.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    from gam_jax.utils import cli

    cli.run_main(main)
