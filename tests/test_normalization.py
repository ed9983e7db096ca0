"""NormStats in the bottom layer: numpy only, re-exported by gam_jax.policy."""

import json
import subprocess
import sys

import numpy as np

from gam_jax import normalization
from gam_jax.data import stats as data_stats


def _modules_after(statement: str) -> set[str]:
    """``gam_jax`` / jax modules loaded by ``statement`` in a fresh interpreter."""
    code = (
        f"import json, sys; {statement}; "
        "print(json.dumps(sorted(m for m in sys.modules "
        "if m.split('.')[0] in ('gam_jax', 'jax', 'flax', 'torch'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_bottom_layer_imports_only_numpy():
    loaded = _modules_after("import gam_jax.normalization")
    assert loaded == {"gam_jax", "gam_jax.normalization"}, loaded


def test_weights_do_not_import_the_policy():
    loaded = _modules_after("import gam_jax.weights.gam_reference")
    assert "gam_jax.normalization" in loaded
    assert not any(m.startswith("gam_jax.policy") for m in loaded), sorted(loaded)


def test_old_import_paths_are_the_same_class():
    from gam_jax.policy import NormStats as from_policy
    from gam_jax.policy.normalization import NormStats as from_module

    assert from_policy is from_module is normalization.NormStats


def test_dataset_stats_agree_with_the_data_area():
    # The same arithmetic as gam_jax.data.stats.normalize, whose constants we mirror.
    assert normalization.ACTION_NORM_DIMS == data_stats.ACTION_NORM_DIMS
    assert normalization.PROPRIO_NORM_DIMS == data_stats.PROPRIO_NORM_DIMS
    assert normalization.DATASET_EPS == data_stats.EPS
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 7)) * 3
    arr = data_stats.ArrayStats.of(x)
    ds = data_stats.DatasetStats("d", arr, data_stats.ArrayStats.of(x[::-1] + 1), 50, 1, "h")
    for kind in ("action", "proprio"):
        ns = normalization.NormStats.from_dataset_stats(ds, kind)
        want = data_stats.normalize(x, ds, kind)
        np.testing.assert_allclose(ns.normalize(x), want, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ns.denormalize(ns.normalize(x)), x, rtol=1e-5, atol=1e-5)
    assert not normalization.NormStats.from_dataset_stats(ds, "action").mask[-1]
