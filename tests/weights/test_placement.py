"""Loading params straight into target shardings (params files and DA3 imports)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from gam_jax.models.da3 import DA3Config, init
from gam_jax.weights import da3 as da3_weights
from gam_jax.weights import params_io

ROOT = Path(__file__).resolve().parents[2]
PARAMS = {
    "enc": {"kernel": np.arange(24, dtype=np.float32).reshape(8, 3), "bias": np.ones(3)},
    "head": {"scale": np.full((4,), 2.0, np.float32)},
}
# A DA3 with a preset's structure and tiny widths (conversion only, nothing runs).
TINY = DA3Config(
    name="tiny", width=32, depth=10, heads=2, ffn_hidden=64, out_layers=(3, 5, 7, 9),
    alt_start=2, head_features=16, head_out_channels=(8, 8, 8, 8),
)  # fmt: skip


def _mesh1():
    return Mesh(np.array(jax.devices()[:1]), ("fsdp",))


@pytest.fixture(params=["p.safetensors", "orbax"])
def saved(request, tmp_path):
    return params_io.save_params(PARAMS, tmp_path / request.param, config={"a": 1})


def test_each_form_of_shardings_is_honoured(saved):
    mesh = _mesh1()
    rows, rep = NamedSharding(mesh, P("fsdp")), NamedSharding(mesh, P())
    tree = {"enc": {"kernel": rows, "bias": rep}, "head": {"scale": rows}}
    seen = []

    def by_key(key):
        seen.append(key)
        return rows if key.endswith("kernel") else rep

    cases = (
        (tree, lambda key: rep if key == "enc/bias" else rows),
        (by_key, lambda key: rows if key == "enc/kernel" else rep),
        (rep, lambda key: rep),
    )
    for shardings, expect in cases:
        params, cfg = params_io.load_params(saved, shardings=shardings)
        assert cfg == {"a": 1}
        for path, leaf in jax.tree_util.tree_leaves_with_path(params):
            key = "/".join(p.key for p in path)
            assert leaf.sharding == expect(key), (key, leaf.sharding)
            np.testing.assert_array_equal(np.asarray(leaf), PARAMS[path[0].key][path[1].key])
    assert sorted(seen) == ["enc/bias", "enc/kernel", "head/scale"]


def test_mismatched_shardings_name_the_keys(saved):
    rep = NamedSharding(_mesh1(), P())
    with pytest.raises(ValueError, match=r"no sharding for 1 param\(s\) \['head/scale'\]"):
        params_io.load_params(saved, shardings={"enc": {"kernel": rep, "bias": rep}})
    extra = {"enc": {"kernel": rep, "bias": rep, "gamma": rep}, "head": {"scale": rep}}
    with pytest.raises(ValueError, match=r"1 sharding\(s\) for no param \['enc/gamma'\]"):
        params_io.load_params(saved, shardings=extra)
    with pytest.raises(ValueError, match=r"shardings for \['enc/bias'\] are not"):
        params_io.load_params(saved, shardings=lambda k: None if k == "enc/bias" else rep)


def test_da3_import_places_each_tensor():
    params = init(TINY, jax.random.key(0))
    sd = da3_weights.to_state_dict(params, TINY)
    mesh = _mesh1()
    rows, rep = NamedSharding(mesh, P("fsdp")), NamedSharding(mesh, P())
    pick = lambda key: rows if key.endswith("kernel") else rep  # noqa: E731
    got = da3_weights.params_from_state_dict(sd, TINY, shardings=pick)
    for path, leaf in jax.tree_util.tree_leaves_with_path(got):
        key = "/".join(p.key for p in path)
        assert leaf.sharding == pick(key), key
    jax.tree_util.tree_map(np.testing.assert_array_equal, got, params)
    with pytest.raises(ValueError, match="no sharding for .*backbone/blocks_9/"):
        tree = jax.tree_util.tree_map(lambda _: rep, params)
        del tree["backbone"]["blocks_9"]
        da3_weights.params_from_state_dict(sd, TINY, shardings=tree)


_FOUR_DEVICES = textwrap.dedent(
    """
    import sys
    import jax, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from gam_jax.weights import params_io

    assert jax.device_count() == 4, jax.devices()
    mesh = Mesh(np.array(jax.devices()), ("fsdp",))
    rows, rep = NamedSharding(mesh, P("fsdp", None)), NamedSharding(mesh, P())
    tree = {"enc": {"kernel": rows, "bias": rep}, "head": {"scale": NamedSharding(mesh, P("fsdp"))}}
    for path in sys.argv[1:]:
        params, _ = params_io.load_params(path, shardings=tree)
        k = params["enc"]["kernel"]
        assert k.sharding.is_equivalent_to(rows, 2), k.sharding
        shards = sorted((s.index[0].start, s.data.shape) for s in k.addressable_shards)
        assert shards == [(0, (2, 3)), (2, (2, 3)), (4, (2, 3)), (6, (2, 3))], shards
        np.testing.assert_array_equal(np.asarray(k), np.arange(24).reshape(8, 3))
        b = params["enc"]["bias"]
        assert b.sharding.is_equivalent_to(rep, 1) and len(b.addressable_shards) == 4
        assert [s.data.shape for s in params["head"]["scale"].addressable_shards] == [(1,)] * 4
        try:  # 3 rows do not split over 4 devices: the error names the tensor
            bad = {**tree, "enc": {"kernel": rep, "bias": NamedSharding(mesh, P("fsdp"))}}
            params_io.load_params(path, shardings=bad)
        except ValueError as e:
            assert "'enc/bias'" in str(e), e
        else:
            raise AssertionError("no error for an indivisible sharding")
    print("ok", len(sys.argv) - 1)
    """
)


def test_four_devices_get_their_shards(tmp_path):
    files = [
        params_io.save_params(PARAMS, tmp_path / "p.safetensors"),
        params_io.save_params(PARAMS, tmp_path / "orbax"),
    ]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        [sys.executable, "-c", _FOUR_DEVICES, *map(str, files)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "ok 2"
