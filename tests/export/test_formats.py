"""launch/export.py formats: layouts, strict loading elsewhere, round trips, manifests, errors."""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("depth_anything_3")

from gam_jax.export import export, load_export, manifest  # noqa: E402
from gam_jax.export.source import read_checkpoint  # noqa: E402
from gam_jax.weights import safetensors_io  # noqa: E402
from tests.export.common import rel_err  # noqa: E402
from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS  # noqa: E402


def _assert_same(a, b):
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves_with_path(b)
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (p, x), (_, y) in zip(la, lb, strict=True):
        assert np.asarray(x).dtype == np.asarray(y).dtype, p
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=str(p))


def _count(tree) -> int:
    return sum(int(np.prod(np.shape(x))) for x in jax.tree_util.tree_leaves(tree))


def test_run_directory_resolves_to_its_newest_policy(tiny, tmp_path):
    run = tmp_path / "run"
    (run / "policy_300").mkdir(parents=True)  # incomplete: no policy.json
    shutil.copytree(tiny[2], run / "policy_20")
    shutil.copytree(tiny[2], run / "policy_100")
    ck = read_checkpoint(run)
    assert ck.source == str(run / "policy_100") and ck.step == 100 and ck.kind == "policy"
    with pytest.raises(FileNotFoundError, match="policy_STEP"):
        read_checkpoint(tmp_path / "run" / "policy_300")


def test_torch_export_round_trip_and_manifest(tiny, torch_export, tmp_path):
    cfg, params, policy_dir, _, _ = tiny
    m = manifest.read_manifest(torch_export)  # verifies every sha256
    assert m["export_format"] == "torch" and m["dtype"] == "float32" and m["step"] == 7
    assert m["source"] == str(policy_dir.resolve()) and m["source_kind"] == "policy"
    assert m["param_count"] == _count(params) and m["config"]["name"] == cfg.name
    assert {"model.safetensors", "config.json", "normalization.json", "gam_torch/policy.py"} <= set(
        m["files"]
    )
    back = load_export(torch_export)
    assert back.config == cfg and back.step == 7
    _assert_same(back.params, params)  # bit-exact
    assert back.action_stats.to_dict() == ACTION_STATS.to_dict()
    assert back.proprio_stats.to_dict() == PROPRIO_STATS.to_dict()
    # export -> import -> export: the same bytes.
    again = export(back, "torch", tmp_path / "again")
    assert again["files"]["model.safetensors"] == m["files"]["model.safetensors"]
    with pytest.raises(FileExistsError, match="--overwrite"):
        export(back, "torch", torch_export)
    export(back, "torch", tmp_path / "again", overwrite=True)


def _from_pretrained(directory):
    """``DepthAnything3.from_pretrained(directory, strict=True)`` step by step.

    ``depth_anything_3.api`` does not import here (it needs moviepy for its video export),
    so this runs what it runs: ``DepthAnything3(**config.json)`` builds the network from
    the package's preset registry as ``.model``, then huggingface_hub's mixin loads
    ``model.safetensors`` with ``safetensors.torch.load_model(..., strict=True)``.
    """
    import safetensors.torch

    from tests.reference.da3_torch import _quiet_import

    create_object, load_config, registry = _quiet_import()
    kwargs = json.loads((directory / "config.json").read_text())

    class DepthAnything3(torch.nn.Module):
        def __init__(self, model_name: str):
            super().__init__()
            self.model = create_object(load_config(registry[model_name]))

    api = DepthAnything3(**kwargs)
    missing, unexpected = safetensors.torch.load_model(api, directory / "model.safetensors")
    assert not missing and not unexpected  # strict=True (the default) raised otherwise
    return api


def test_da3_export_loads_strictly_into_depth_anything_3(tiny, tmp_path):
    """Hub layout: every tensor is the package network's own; the package's network loads
    it with strict key checking and gives gam_jax's depth."""
    from gam_jax.models.da3 import DA3
    from tests.reference.da3_torch import reference_outputs

    cfg, params, policy_dir, sd, cam = tiny
    torch.save({k: torch.from_numpy(v) for k, v in sd.items()}, tmp_path / "da3_start.pth")
    out = tmp_path / "da3"
    m = export(policy_dir, "da3", out, da3_extras=str(tmp_path / "da3_start.pth"))
    assert m["missing_groups"] == [] and json.loads((out / "config.json").read_text()) == {
        "model_name": "da3-small"
    }
    # Reference layout -> import -> export: every tensor of the package's state dict back.
    hub = safetensors_io.load(out / "model.safetensors")
    shared = "head.scratch.output_conv2_aux.{}.2."
    want = {
        k: v for k, v in sd.items() if not k.startswith(tuple(shared.format(i) for i in (1, 2, 3)))
    }
    assert sorted(hub) == sorted("model." + k for k in want)
    for k, v in want.items():
        np.testing.assert_array_equal(hub["model." + k], v, err_msg=k)

    net = _from_pretrained(out).model.eval().float()
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, (1, 2, 28, 28, 3), dtype=np.uint8)
    ref = reference_outputs(net, images, ref_view_strategy="first")
    ours = jax.jit(DA3(cfg.backbone).forward)(params["da3"], images)
    err = rel_err(ours.depth, ref["depth"])
    print("da3 export: DepthAnything3 depth vs gam_jax, max rel. error:", err)
    assert err <= 1e-5 and np.ptp(ref["depth"]) > 0
    assert rel_err(ours.depth_conf, ref["depth_conf"]) <= 1e-5

    back = load_export(out)
    assert back.config == cfg and set(back.params) == {"da3"}
    _assert_same(back.params["da3"], params["da3"])
    bare = export(policy_dir, "da3", tmp_path / "bare")  # no extras: listed, not silent
    assert bare["missing_groups"] == ["cam_enc", "cam_dec"]
    with pytest.raises(RuntimeError, match=r"Missing key\(s\).*cam_enc"):
        _from_pretrained(tmp_path / "bare")


def _reference_file(tiny, path):
    """A reference-layout .pt with non-trivial unmodelled tensors (Stage-1 extras, text
    projection, camera groups) and two datasets' stats."""
    from gam_jax.weights import gam_reference as gr

    cfg, params, _, _, cam = tiny
    rng = np.random.default_rng(5)
    ckpt = gr.to_checkpoint(
        params, cfg, {"libero_goal": ACTION_STATS, "libero_10": ACTION_STATS},
        {"libero_goal": PROPRIO_STATS, "libero_10": PROPRIO_STATS},
        extra_student_da3={"da3_model.model." + k: v for k, v in cam.items()},
        train_steps=1234,
    )  # fmt: skip
    for k in ("action_token", "action_input_proj.weight"):
        t = ckpt["student_da3"][k]
        ckpt["student_da3"][k] = torch.from_numpy(rng.standard_normal(t.shape).astype(np.float32))
    ckpt["text_conditioner_proj"]["weight"] = torch.randn(16, 16)
    ckpt["config"]["training"]["note"] = "kept as is"
    torch.save(ckpt, path)
    return ckpt


def test_gam_reference_round_trip_every_tensor(tiny, tmp_path):
    cfg, params, policy_dir, _, _ = tiny
    src = _reference_file(tiny, tmp_path / "0001234.pt")
    out = tmp_path / "ref"
    m = export(tmp_path / "0001234.pt", "gam-reference", out, stats_key="libero_goal")
    assert m["step"] == 1234 and m["source_kind"] == "reference" and m["missing_groups"] == []
    got = torch.load(out / "checkpoint.pt", weights_only=True)
    for part in ("student_da3", "future_predictor", "action_head", "text_conditioner_proj"):
        assert sorted(got[part]) == sorted(src[part]), part
        for k, v in src[part].items():
            assert torch.equal(got[part][k], v), f"{part}: {k}"
    assert got["config"] == src["config"] and got["train_steps"] == 1234
    by_key = got["action_normalizer"]["stats_by_key"]["libero_goal"]
    np.testing.assert_array_equal(by_key["q01"].numpy(), ACTION_STATS.q01)
    back = load_export(out)
    _assert_same(back.params, params)
    assert back.config == cfg.replace(name="gam-reference") and back.stats_key == "libero_goal"
    # From a policy directory: loads back bit-exactly too.
    m = export(policy_dir, "gam-reference", tmp_path / "ref2")
    assert m["missing_groups"] == ["cam_enc", "cam_dec"]
    back = load_export(tmp_path / "ref2")
    _assert_same(back.params, params)
    assert back.config == cfg and back.proprio_stats.to_dict() == PROPRIO_STATS.to_dict()


def test_bfloat16_is_explicit(tiny, tmp_path):
    _, params, policy_dir, _, _ = tiny
    m = export(policy_dir, "gam-reference", tmp_path / "bf16", dtype="bfloat16")
    assert m["dtype"] == "bfloat16"
    got = torch.load(tmp_path / "bf16" / "checkpoint.pt", weights_only=True)
    assert {t.dtype for t in got["future_predictor"].values()} == {torch.bfloat16}
    back = load_export(tmp_path / "bf16")
    q = back.params["predictor"]["blocks_0"]["attn"]["qkv"]["kernel"]
    ref = params["predictor"]["blocks_0"]["attn"]["qkv"]["kernel"]
    assert q.dtype == np.float32 and 0 < rel_err(q, ref) <= 2**-8
    with pytest.raises(ValueError, match="dtype must be one of"):
        export(policy_dir, "torch", tmp_path / "f16", dtype="float16")


def test_bad_params_and_files_fail_by_key(tiny, torch_export, tmp_path):
    cfg, params, _, _, _ = tiny
    ck = read_checkpoint(tiny[2])
    bad = jax.tree_util.tree_map(lambda x: x, params)
    bad["predictor"]["blocks_1"]["ffn"]["w_up"]["kernel"] = np.zeros((3, 3), np.float32)
    del bad["action_head"]["norm_out"]["bias"]
    for fmt in ("torch", "da3", "gam-reference"):
        with pytest.raises(
            ValueError, match=r"missing 1.*action_head/norm_out/bias.*mis-shaped 1.*w_up/kernel"
        ):
            export(dataclasses.replace(ck, params=bad), fmt, tmp_path / fmt)
        assert not (tmp_path / fmt).exists()

    copy = tmp_path / "copy"
    shutil.copytree(torch_export, copy)
    with open(copy / "normalization.json", "a") as f:
        f.write(" ")
    with pytest.raises(ValueError, match=r"normalization\.json: sha256 differs"):
        load_export(copy)
    path = copy / "model.safetensors"
    sd = dict(safetensors_io.load(path))
    del sd["predictor.blocks.0.attn.qkv_proj.weight"]
    sd["action_head.output.weight"] = np.zeros((9, 5), np.float32)
    safetensors_io.save(sd, path, metadata={"format": "gam_torch/1"})
    with pytest.raises(ValueError, match=r"predictor\.\*\).*missing.*blocks\.0\.attn\.qkv_proj"):
        load_export(copy, verify=False)
    sd["predictor.blocks.0.attn.qkv_proj.weight"] = np.zeros((128, 384), np.float32)  # (in, out)
    safetensors_io.save(sd, path, metadata={"format": "gam_torch/1"})
    with pytest.raises(ValueError, match=r"mis-shaped.*qkv_proj\.weight"):
        load_export(copy, verify=False)


def test_command_line(tiny, tmp_path, capsys):
    import tyro

    from launch import export as cli

    out = tmp_path / "cli"
    args = tyro.cli(cli.Args, args=[str(tiny[2].parent), "--format", "da3", "--out", str(out)])
    assert args.dtype == "float32" and not args.overwrite
    cli.main(args)
    assert "da3 export" in capsys.readouterr().out
    from gam_jax.utils.cli import UserError

    with pytest.raises(UserError, match="exists; pass --overwrite"):
        cli.main(args)
    with pytest.raises(ValueError, match="would replace the checkpoint"):
        export(tiny[2], "torch", tiny[2], overwrite=True)


def test_bundled_t5_travels_with_the_torch_export(tiny, tmp_path):
    from gam_jax.policy import save_policy

    cfg, params, _, _, _ = tiny
    (tmp_path / "t5src").mkdir()
    (tmp_path / "t5src" / "config.json").write_text('{"d_model": 16}')
    policy = save_policy(
        tmp_path / "p", cfg, params, ACTION_STATS, t5=tmp_path / "t5src", bundle_t5=True
    )
    export(policy, "torch", tmp_path / "out")
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    assert config["t5"] == "t5" and (tmp_path / "out" / "t5" / "config.json").is_file()
    assert config["model"] == json.loads((policy / "policy.json").read_text())["config"]
    assert load_export(tmp_path / "out").proprio_stats is None  # none saved


def test_stacked_scan_params_export_per_block(tiny, tmp_path):
    """DA3Config.scan params (backbone/scan_*) export in the per-block layout."""
    from gam_jax.models.da3 import scan

    cfg, params, policy_dir, _, _ = tiny
    ck = read_checkpoint(policy_dir)
    scfg = cfg.replace(backbone=cfg.backbone.replace(scan=True))
    stacked = {**ck.params, "da3": scan.stack_blocks(ck.params["da3"], scfg.backbone)}
    assert scan.is_stacked(stacked["da3"]["backbone"])
    export(dataclasses.replace(ck, config=scfg, params=stacked), "torch", tmp_path / "s")
    back = load_export(tmp_path / "s")
    assert back.config == scfg
    _assert_same(back.params, params)


def test_export_and_policy_directories_honour_the_umask(tiny, tmp_path):
    """Shared storage: under umask 022 the group and others can read (and enter) both."""
    import os
    import stat

    from gam_jax.policy import save_policy

    cfg, params, _, _, _ = tiny
    old = os.umask(0o022)
    try:
        policy = save_policy(tmp_path / "policy_1", cfg, params, ACTION_STATS)
        export(policy, "torch", tmp_path / "out")
    finally:
        os.umask(old)
    for d in (policy, tmp_path / "out"):
        assert stat.S_IMODE(d.stat().st_mode) == 0o755, (d, oct(d.stat().st_mode))
