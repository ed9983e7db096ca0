"""Evaluator planning without simulating: batch sizes and perturbation specs (the rollouts
themselves are checked through ``_worker.py`` and ``test_slow.py``)."""

import pytest

from gam_jax.sim import evaluator, tasks


@pytest.mark.parametrize(
    "suite, episodes, perturb, max_envs, want",
    [
        ("lift_can", 2, (), 64, 2),  # never more worlds than episodes
        ("all", 2, (), 64, 20),
        ("all", 10, (), 64, 50),  # 100 episodes: 2 batches of 50, not 64 + 36 (28 spare)
        ("all", 10, (), 100, 100),
        ("all", 10, (), 1, 1),
        ("lift_can", 3, ("noise:1,5",), 4, 3),  # 9 episodes: 3 x 3, not 4 + 4 + 1
        ("lift_can", 7, (), 5, 4),  # 7 episodes: 4 + 3 (one spare world), not 5 + 2
    ],
)
def test_batch_size(suite, episodes, perturb, max_envs, want):
    cfg = evaluator.EvalConfig(suite=suite, episodes=episodes, perturb=perturb)
    n = len(evaluator.Plan.of(cfg))
    got = evaluator.batch_size(cfg, max_envs)
    assert got == want
    batches = -(-n // max_envs)
    assert got <= min(n, max_envs) and -(-n // got) == batches  # no extra batch
    assert got * batches - n < batches  # spare worlds: fewer than one per batch


def test_batch_size_rejects_no_worlds():
    with pytest.raises(ValueError, match="num_envs must be >= 1, got 0"):
        evaluator.batch_size(evaluator.EvalConfig(suite="lift_can", episodes=1), 0)


def test_perturbation_levels_must_be_integers():
    with pytest.raises(ValueError, match=r"'camera:x': perturbation levels must be integers"):
        evaluator.parse_perturbations(["camera:x"])
    assert evaluator.parse_perturbations(["camera:2"])[1:] == [(0, 2)]
    assert tasks.resolve_suite("lift_can") == ("lift_can",)
