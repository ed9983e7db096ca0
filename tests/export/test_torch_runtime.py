"""The exported PyTorch runtime against gam_jax's Policy and the reference GAM modules."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.export.common import (
    TEXTS,
    N,
    jax_rollout,
    language,
    observations,
    rel_err,
    runtime_rollout,
)

torch = pytest.importorskip("torch")

from gam_jax.export import torch_format  # noqa: E402
from gam_jax.export.torch_runtime import ModelSpec, ObservationError, files, load  # noqa: E402
from gam_jax.export.torch_runtime.action_head import ActionHead  # noqa: E402
from gam_jax.export.torch_runtime.model import load_weights  # noqa: E402
from gam_jax.export.torch_runtime.predictor import Predictor, concat_kv  # noqa: E402

FIXTURE = Path(__file__).parents[1] / "models" / "gam" / "data" / "reference_outputs.npz"


def _run(policy):
    return runtime_rollout(policy, observations(), language)


@pytest.fixture(scope="module")
def runtime_out(torch_export):
    return _run(load(torch_export, num_envs=N))


def test_actions_and_depth_match_the_jax_policy(rollout, runtime_out):
    """5 steps, H = 2 (KV-cache growth, then the sliding window), a missing view per step."""
    errs = {k: rel_err(runtime_out[k], rollout[k]) for k in ("norm", "raw", "depth", "conf")}
    print("torch runtime vs gam_jax Policy, max rel. error:", errs)
    assert errs["norm"] <= 1e-4 and errs["raw"] <= 1e-4, errs
    assert errs["depth"] <= 1e-4 and errs["conf"] <= 1e-4, errs
    per_step = [rel_err(a, b) for a, b in zip(runtime_out["norm"], rollout["norm"], strict=True)]
    assert max(per_step) <= 1e-4, per_step
    # Non-trivial outputs: environments and steps differ.
    assert np.abs(rollout["norm"][:, 0] - rollout["norm"][:, 1]).max() > 1e-2
    assert np.abs(np.diff(rollout["norm"], axis=0)).max() > 1e-2
    assert rollout["depth"].shape == (5, N, 2, 28, 28) and np.ptp(rollout["depth"]) > 0


def test_bfloat16_export_is_explicit_and_close(tiny, rollout, tmp_path):
    from gam_jax.export import export

    m = export(tiny[2], "torch", tmp_path / "bf16", dtype="bfloat16")
    assert m["dtype"] == "bfloat16"
    tensors, _ = files.load_safetensors(tmp_path / "bf16" / files.WEIGHTS_FILE)
    assert {t.dtype for t in tensors.values()} == {torch.bfloat16}
    out = _run(load(tmp_path / "bf16", num_envs=N))  # upcast to float32 compute
    err = rel_err(out["norm"], rollout["norm"])
    print("bf16 export vs fp32 Policy, actions max rel. error:", err)
    assert 1e-6 < err < 0.1


def _spec(mode, enc="learned", hidden=None):
    from gam_jax.models import gam
    from gam_jax.utils.config import to_dict

    base = gam.get_config("gam-small", image_size=28, history=3, chunk=4)
    cfg = base.replace(
        backbone=base.backbone.replace(width=32, heads=1),
        predictor=gam.PredictorConfig(
            width=32, depth=2, heads=2, ffn_hidden=64, language_mode=mode, language_len=6,
            language_dim=8,
        ),
        action_head=gam.ActionHeadConfig(hidden=hidden, chunk_position_encoding=enc),
    )  # fmt: skip
    return ModelSpec.from_dict(to_dict(cfg))


def _tensors(data, prefix):
    return {k[len(prefix) :]: torch.from_numpy(data[k]) for k in data.files if k.startswith(prefix)}


@pytest.mark.parametrize("ref_mode,mode", [("concat", "prefix"), ("cross_attn", "cross_attn")])
def test_predictor_matches_the_reference_modules(ref_mode, mode):
    """The reference GAMFuturePredictor's state dict loads as is; outputs as the reference's
    (tests/models/gam/data: random perturbed weights, padded language, a missing view),
    all steps at once and step by step through the KV cache."""
    data = np.load(FIXTURE)
    pred = Predictor(_spec(mode)).eval()
    load_weights(pred, _tensors(data, f"{ref_mode}/sd/"), ref_mode)
    x = _tensors(data, "in/")
    ref = {k: v.numpy() for k, v in _tensors(data, f"{ref_mode}/out/").items()}
    b, s = x["tokens"].shape[:2]
    ones = torch.ones(b, s, dtype=torch.bool)
    with torch.no_grad():
        lang = pred.language_state(x["language_emb"], x["language_mask"])
        full, _ = pred.forward_steps(
            x["tokens"], x["proprio"], x["prev_actions"], ones, x["view_valid"], lang
        )
        cache, steps = None, []
        for t in range(s):
            part = lambda k: x[k][:, t : t + 1]  # noqa: B023
            out, kv = pred.forward_steps(
                part("tokens"), part("proprio"), part("prev_actions"), ones[:, :1],
                part("view_valid"), lang, t, cache,
            )  # fmt: skip
            cache = concat_kv([cache, kv])
            steps.append(out)
    pairs = [
        ("next_tokens", "predicted_next_visual_tokens"),
        ("action_tokens", "predicted_action_tokens"),
        ("next_proprio", "predicted_next_proprio"),
    ]
    for ours, theirs in pairs:
        assert np.abs(ref[theirs]).max() > 0.05
        err = np.abs(full[ours].numpy() - ref[theirs]).max()
        assert err <= 1e-5, f"{ours}: {err}"
        cached = torch.cat([o[ours] for o in steps], dim=1).numpy()
        assert np.abs(cached - ref[theirs]).max() <= 1e-5, ours


@pytest.mark.parametrize("enc", ["learned", "none"])
def test_action_head_matches_the_reference_module(enc):
    data = np.load(FIXTURE)
    head = ActionHead(_spec("prefix", enc, hidden=24)).eval()
    load_weights(head, _tensors(data, f"head_{enc}/sd/"), enc)
    with torch.no_grad():
        y = head(torch.from_numpy(data[f"head_{enc}/in"]), torch.from_numpy(data["in/view_valid"]))
    assert np.abs(y.numpy() - data[f"head_{enc}/out"]).max() <= 1e-5


def test_copied_runtime_needs_no_jax(torch_export):
    """OUT/gam_torch runs in a fresh interpreter that has neither jax nor gam_jax."""
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import gam_torch, numpy as np\n"
        "p = gam_torch.load(sys.argv[1], num_envs=1)\n"
        "s = p.spec; p.reset(np.zeros((s.predictor.language_len, s.predictor.language_dim),"
        " np.float32), np.ones(s.predictor.language_len, bool))\n"
        "a = p.act(np.zeros((1, s.views, s.image_size, s.image_size, 3), np.uint8),"
        " np.zeros((1, s.proprio_dim), np.float32))\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('jax', 'gam_jax', 'flax')]\n"
        "assert not bad, bad\nprint(a.shape)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, str(torch_export)], capture_output=True, text=True,
        cwd=torch_export, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "(1, 4, 7)"


def test_runtime_file_names_match_the_exporter():
    assert (torch_format.FORMAT, torch_format.WEIGHTS_FILE, torch_format.CONFIG_FILE) == (
        files.FORMAT, files.WEIGHTS_FILE, files.CONFIG_FILE,
    )  # fmt: skip


def test_bad_files_and_observations_fail_by_name(torch_export, tmp_path):
    import shutil

    from gam_jax.weights import safetensors_io

    policy = load(torch_export, num_envs=N)
    with pytest.raises(RuntimeError, match="reset"):
        policy.act(observations()[0])
    policy.reset(*language(TEXTS))
    obs = observations()[0]
    with pytest.raises(ObservationError, match=r"images have shape"):
        policy.act(obs["images"][:1], obs["proprio"])
    bad = obs["proprio"].copy()
    bad[1, 3] = np.nan
    with pytest.raises(ObservationError, match=r"env\(s\) \[1\]"):
        policy.act(obs["images"], bad)
    with pytest.raises(ObservationError, match="no valid view in env"):
        policy.act(obs["images"], obs["proprio"], np.array([[True, True], [False, False]]))
    with pytest.raises(ValueError, match="language_emb"):
        policy.reset()

    copy = tmp_path / "copy"
    shutil.copytree(torch_export, copy)
    path = copy / files.WEIGHTS_FILE
    sd = dict(safetensors_io.load(path))
    key = "predictor.blocks.1.ffn.w_up.weight"
    sd[key] = sd[key][:, :-1].copy()
    del sd["da3.head.scratch.refinenet2.out_conv.bias"]
    safetensors_io.save(sd, path, metadata={"format": files.FORMAT})
    with pytest.raises(
        ValueError, match=r"(?s)missing 1.*refinenet2\.out_conv\.bias.*mis-shaped 1.*w_up"
    ):
        load(copy, verify=False)  # (with the check, the sha256 fails first)


def test_files_are_checked_against_the_manifest(torch_export, tmp_path):
    """One flipped exponent bit in one weight: an error naming the file, not NaN actions."""
    import json
    import shutil
    import struct

    copy = tmp_path / "copy"
    shutil.copytree(torch_export, copy)
    path = copy / files.WEIGHTS_FILE
    header, start = files.read_header(path)
    info = header["action_head.output.weight"]
    assert info["dtype"] == "F32"
    at = start + info["data_offsets"][0] + 3  # little-endian: byte 3 holds sign + exponent
    data = bytearray(path.read_bytes())
    before = struct.unpack("<f", data[at - 3 : at + 1])[0]
    data[at] ^= 0x40  # the exponent's top bit: |w| < 2 becomes about 1e38, or back
    path.write_bytes(bytes(data))
    assert abs(struct.unpack("<f", data[at - 3 : at + 1])[0]) > 1e30 or abs(before) > 1e30
    with pytest.raises(ValueError, match=rf"{path}: sha256 differs from .*manifest\.json"):
        load(copy)
    load(copy, verify=False)  # the opt-out loads it (the check is what catches it)

    (copy / "normalization.json").write_text(json.dumps({"action": None}))
    with pytest.raises(ValueError, match=r"normalization\.json: sha256 differs"):
        load(copy)
    (copy / files.MANIFEST_FILE).unlink()
    with pytest.raises(FileNotFoundError, match=r"manifest\.json not found"):
        load(copy)


def test_inputs_switched_off_export_and_match(tiny, tmp_path):
    """A policy trained with ``proprio_input`` and ``prev_action_input`` off: the torch
    runtime zeroes the same inputs (its config carries the switches) and matches the JAX
    policy; the reference checkpoint format, which cannot express them, refuses by name."""
    from gam_jax.export import export
    from gam_jax.policy import save_policy
    from gam_jax.weights.gam_reference import config_to_reference
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS

    cfg0, params = tiny[:2]
    cfg = cfg0.replace(proprio_input=False, prev_action_input=False)
    policy = save_policy(
        tmp_path / "run" / "policy_3", cfg, params, ACTION_STATS, PROPRIO_STATS,
        t5="t5-test", tokenizer="bytes",
    )  # fmt: skip
    export(policy, "torch", tmp_path / "torch")
    got = _run(load(tmp_path / "torch", num_envs=N))
    want = jax_rollout(cfg, params, observations(), language)
    assert rel_err(got["norm"], want["norm"]) <= 1e-4
    # ... and the switches act: the policy with the inputs on acts differently.
    on = jax_rollout(cfg0, params, observations(), language)
    assert np.abs(on["norm"] - want["norm"]).max() > 1e-3
    with pytest.raises(ValueError, match="proprio_input/prev_action_input=False"):
        config_to_reference(cfg)
