"""Sampling weights of a mixture: group probabilities, size-balanced inside groups."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

from gam_jax.data.errors import DataError

log = logging.getLogger(__name__)


def check_groups(
    names: Sequence[str], groups: Sequence[str], group_weights: Mapping[str, float]
) -> None:
    """Every group of the listed datasets has a positive weight.

    A listed dataset in a group of weight 0 (``gam_sim`` under the pretraining presets,
    whose mixture is the paper's) is an error naming the flag to set, not a weight that
    follows the listing: a 0 may be deliberate (a preset that keeps a group off), and the
    groups' shares are the paper's recipe, which a silent default would change.
    """
    for g in sorted(set(groups)):
        if g not in group_weights:
            raise DataError(f"group {g!r} has no weight (known: {sorted(group_weights)})")
        if group_weights[g] <= 0:
            members = [n for n, gg in zip(names, groups, strict=True) if gg == g]
            flag = f"mixture.{g.replace('_', '-')}-weight"
            raise DataError(
                f"group {g!r} has weight 0 but the mixture lists {members}: give the group a "
                f"weight (MixtureConfig.{g}_weight; launch/pretrain.py --data.{flag} 1, "
                f"launch/data_stats.py --cfg.{flag} 1) or leave them out of the datasets"
            )


def sampling_weights(
    names: Sequence[str],
    groups: Sequence[str],
    relative: Sequence[float],
    sizes: Sequence[int],
    group_weights: Mapping[str, float],
    *,
    size_balance: bool = True,
) -> list[float]:
    """Per-dataset probabilities summing to 1.

    Args:
      names, groups, relative, sizes: per dataset: name, mixture group, relative weight
        inside the group, number of transitions.
      group_weights: group -> weight; normalised over the groups present (the paper's
        0.72 / 0.18 / 0.10 do not sum to exactly 1 in floating point).
      size_balance: share inside a group proportional to ``relative * size`` (else to
        ``relative``).
    """
    check_groups(names, groups, group_weights)
    present = sorted(set(groups))
    absent = [g for g, w in group_weights.items() if w > 0 and g not in present]
    if absent:
        log.info("mixture has no datasets in groups %s; their weight goes to the others", absent)
    total = sum(group_weights[g] for g in present)
    out = []
    for name, g, r, n in zip(names, groups, relative, sizes, strict=True):
        if n <= 0:
            raise DataError("has no transitions to sample from", dataset=name)
        members = [i for i, gg in enumerate(groups) if gg == g]
        share = [relative[i] * (sizes[i] if size_balance else 1) for i in members]
        if sum(share) <= 0:
            raise DataError(f"every dataset of group {g!r} has relative weight 0")
        out.append(group_weights[g] / total * (r * (n if size_balance else 1)) / sum(share))
    return out
