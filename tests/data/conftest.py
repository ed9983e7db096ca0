"""Datasets shared by the pipeline tests, written once per session (TF start-up is slow).

* ``oxe_root``: the seven OXE-schema fixtures plus a link to the real bridge sample.
* ``sim_root``: sim-layout fixtures named as the three sim families.
* ``stats_dir``: one statistics cache for the session.

Fixtures are lazy: tests under ``tests/data/converters`` do not pay for them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

BRIDGE = Path("/work/shared/data/oxe_samples/bridge_dataset/1.0.0")
OXE_LENGTHS = (9, 20, 33, 14)
SIM_LENGTHS = {
    "mimicgen_fix": (12, 25, 18, 30),
    "robocasa365_fix": (16, 21, 11),
    "gam_sim_fix": (14, 19),
}
SIM_SIZE = 32


@pytest.fixture(scope="session")
def bridge_dir():
    if not (BRIDGE / "dataset_info.json").is_file():
        pytest.skip(f"real bridge sample not found at {BRIDGE}")
    return BRIDGE


@pytest.fixture(scope="session")
def oxe_lengths():
    return OXE_LENGTHS


@pytest.fixture(scope="session")
def oxe_root(tmp_path_factory):
    """(root, {name: [GroundTruth per episode]}) of every OXE fixture schema."""
    from gam_jax.data.fixtures import oxe

    root = tmp_path_factory.mktemp("oxe")
    truths = {}
    for i, (name, schema) in enumerate(oxe.SCHEMAS.items()):
        _, gts = oxe.write(schema, root, OXE_LENGTHS, seed=i + 1)
        truths[name] = gts
    (root / "bridge_dataset").mkdir()
    (root / "bridge_dataset" / "1.0.0").symlink_to(BRIDGE)
    return root, truths


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory):
    """(root, {name: [GroundTruth per episode]}); episode 1 of mimicgen_fix has no depth."""
    from gam_jax.data.fixtures import sim

    root = tmp_path_factory.mktemp("sim")
    truths = {}
    for i, (name, lengths) in enumerate(SIM_LENGTHS.items()):
        no_depth = (1,) if name == "mimicgen_fix" else ()
        _, gts = sim.write(root, name, lengths, size=SIM_SIZE, seed=50 + i, no_depth=no_depth)
        truths[name] = gts
    return root, truths


@pytest.fixture(scope="session")
def stats_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("stats")


@pytest.fixture(scope="session")
def data_root(oxe_root, sim_root, tmp_path_factory):
    """One directory with links to every fixture dataset (OXE and sim)."""
    root = tmp_path_factory.mktemp("all")
    for base in (oxe_root[0], sim_root[0]):
        for d in base.iterdir():
            if d.is_dir() and not d.name.startswith("downloads"):
                (root / d.name).symlink_to(d)
    return root


@pytest.fixture(scope="session")
def ar_root(sim_root, bridge_dir, tmp_path_factory):
    """The sim fixtures and the bridge sample as episode records (the grain backend)."""
    from gam_jax.data.to_arrayrecord import convert

    root = tmp_path_factory.mktemp("arrayrecord")
    for name in SIM_LENGTHS:
        convert(sim_root[0] / name / "1.0.0", root, episodes_per_shard=2, progress=False)
    convert(bridge_dir, root, name="bridge_dataset", episodes_per_shard=10, progress=False)
    return root
