"""Computes (or checks) the normalisation statistics of a mixture's datasets, once.

    python launch/data_stats.py --cfg.data-dir ~/tensorflow_datasets \\
        --cfg.mixture.datasets bridge_dataset fractal20220817_data mimicgen_stack_d1 \\
        --cfg.stats-dir /shared/gam_stats --out runs/norm_stats.json

Run it before a multi-host job with ``stats_dir`` on shared storage: every process then
finds the cached files instead of each reading every dataset's actions itself. Prints each
dataset's transitions, episodes and sampling probability; ``--out`` writes all
statistics into one JSON (what a checkpoint stores, ``gam_jax.data.stats.load_all``).
"""

from __future__ import annotations

import dataclasses

from gam_jax.data import pipeline, stats
from gam_jax.data.config import DataConfig
from gam_jax.utils import cli


@dataclasses.dataclass(frozen=True)
class Args:
    cfg: DataConfig = dataclasses.field(default_factory=DataConfig)
    """The data config (the mixture, its data directory and the statistics cache)."""
    out: str | None = None
    """Also write every dataset's statistics into this one JSON file."""


def main(args: Args) -> int:
    with cli.user_errors():  # missing / unreadable / corrupt datasets (DataError)
        sources = pipeline.open_sources(args.cfg)
    for s in sources:
        st = s.stats
        print(
            f"{s.name:<56} group {s.opened.entry.group:<12} p={s.probability:.4f} "
            f"transitions {st.num_transitions:>9} episodes {st.num_episodes:>7} hash {st.hash}"
        )
    if args.out:
        stats.save_all({s.name: s.stats for s in sources}, args.out)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    cli.run(main, Args, description=__doc__)
