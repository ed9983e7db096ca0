"""By hand (not CI): a ``gam-reference`` export loaded by the official GAM code gives our actions.

    GAM_REFERENCE_SRC=/path/to/Geometric-Action-Model/src \
        python -m tests.export.official_check

The tiny policy of the export tests (gam-small at 28 px, DA3 from the ``depth_anything_3``
package's network, random predictor / head) with history 1, the released protocol, is
exported with ``launch/export.py``'s code. The official modules are then built and loaded
the way ``src/eval_libero_unified.py:load_stage1_policy`` does (``create_stage1_backbone``
with the checkpoint's ``stage_1`` config, ``student_da3.load_state_dict(strict=False)``,
``ActionHeadV2`` with a strict load, ``build_future_predictor`` from the checkpoint's
``predictor`` config plus the fields the evaluator adds, loaded with its critical-key check),
and its H = 1 step (``_fused_h1_core_with_shallow``: shallow encoder, predictor, deep pass
with the action tokens, action head) runs on the observations gam_jax's ``Policy`` gets.
The depth the deep pass decodes is compared too. Prints the errors.
"""

from __future__ import annotations

import os
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import torch


def _official_modules(src: str):
    sys.path.insert(0, src)
    from depth_anything_3.cfg import create_object, load_config
    from depth_anything_3.registry import MODEL_REGISTRY

    class DepthAnything3(torch.nn.Module):  # the package's API class minus its I/O deps
        def __init__(self, model_name):
            super().__init__()
            self.model = create_object(load_config(MODEL_REGISTRY[model_name]))

    api = types.ModuleType("depth_anything_3.api")
    api.DepthAnything3 = DepthAnything3
    sys.modules["depth_anything_3.api"] = api
    from robot.modeling import da3_giant_encoder as dge

    dge._install_da3_optional_stubs = lambda: None
    import robot.modeling.future_predictor as fpm
    from robot.modeling.action_head_v2 import ActionHeadV2
    from robot.modeling.backbone_factory import create_stage1_backbone

    fpm._HAS_FLEX = False  # the dense-mask path (see tests/models/gam/data/make_reference_fixture)
    return DepthAnything3, create_stage1_backbone, fpm.build_future_predictor, ActionHeadV2


def main() -> dict:
    src = os.environ.get("GAM_REFERENCE_SRC")
    if not src:
        raise SystemExit("set GAM_REFERENCE_SRC to the official repository's src directory")
    DepthAnything3, create_stage1_backbone, build_future_predictor, ActionHeadV2 = (
        _official_modules(src)
    )

    import jax

    from gam_jax.export import export
    from gam_jax.export.source import Checkpoint
    from gam_jax.export.torch_runtime import load as load_runtime
    from gam_jax.models import gam
    from gam_jax.weights.da3 import load_da3
    from tests.export.common import (
        TEXTS,
        jax_rollout,
        language,
        observations,
        random_params,
        rel_err,
        runtime_rollout,
        tiny_config,
    )
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS
    from tests.reference.da3_torch import reference_state_dict

    tmp = Path(tempfile.mkdtemp(prefix="gam_official_"))
    cfg = tiny_config(history=1)
    sd = reference_state_dict("da3-small")
    params = {"da3": load_da3(sd)[0], **random_params(gam.GAM(cfg).head_param_shapes())}
    params = jax.tree_util.tree_map(np.asarray, params)
    cam = {k: v for k, v in sd.items() if k.startswith(("cam_enc.", "cam_dec."))}
    ck = Checkpoint(
        cfg, params, ACTION_STATS, PROPRIO_STATS, source="", kind="test", step=1, da3_extras=cam
    )
    export(ck, "gam-reference", tmp / "ref")
    export(ck, "torch", tmp / "torch")
    obs = observations(steps=3)
    for o in obs:
        o["view_mask"][:] = True  # the official H = 1 path takes no view mask
    ours = jax_rollout(cfg, params, obs, language)
    runtime = runtime_rollout(load_runtime(tmp / "torch", num_envs=len(TEXTS)), obs, language)

    # ---- the official loader (load_stage1_policy's steps) ----
    ckpt = torch.load(tmp / "ref" / "checkpoint.pt", map_location="cpu", weights_only=False)
    rc = ckpt["config"]
    torch.save(DepthAnything3(rc["stage_1"]["model_name"]).state_dict(), tmp / "da3_init.pth")
    head_cfg, ft, pred_cfg = rc["action_head"], rc["da3_finetune"], rc["predictor"]
    chunk, n_views = int(head_cfg["chunk_size"]), int(ft["n_views"])
    student = create_stage1_backbone(
        {**rc["stage_1"], "ckpt_path": str(tmp / "da3_init.pth")},
        freeze_backbone=False,
        n_action_steps=int(ft["n_action_steps"]),
        views_per_timestep=n_views,
        action_steps_per_token=chunk,
    )
    s_load = student.load_state_dict(ckpt["student_da3"], strict=False)
    head = ActionHeadV2(
        input_dim=student.embed_dim,
        n_views=n_views,
        hidden_dim=int(head_cfg.get("hidden_dim", student.embed_dim)),
        n_dims=int(head_cfg.get("n_dims", 7)),
        chunk_size=chunk,
        num_blocks=int(head_cfg.get("num_blocks", 2)),
        pool_mode=str(head_cfg.get("pool_mode", "mean")),
        chunk_position_encoding=str(head_cfg.get("chunk_position_encoding", "none")),
    )
    head.load_state_dict(ckpt["action_head"])  # strict, as the evaluator
    image = int(rc["stage_1"]["encoder_input_size"])
    predictor = build_future_predictor(
        {
            **pred_cfg,
            "d_da3": student.embed_dim,
            "proprio_dim": int(rc["proprioception"]["proprio_dim"]),
            "action_dim": int(head_cfg.get("n_dims", 7)),
            "action_chunk_size": chunk,
            "num_patches_per_view": (image // 14) ** 2,
            "num_register_tokens": int(pred_cfg.get("num_register_tokens", 0)),
        }
    )
    p_load = predictor.load_state_dict(ckpt["future_predictor"], strict=False)
    critical = [k for k in p_load.missing_keys if not k.startswith("sigreg")]
    if critical:
        raise RuntimeError(f"FuturePredictor checkpoint is missing critical key(s): {critical}")
    for m in (student, head, predictor):
        m.eval()

    # ---- the official H = 1 step ----
    mean, std = student.encoder_mean.float(), student.encoder_std.float()
    emb, mask = language(TEXTS)
    prev = torch.zeros(len(TEXTS), 1, chunk, 7)
    got = {"norm": [], "depth": []}
    with torch.no_grad():
        for o in obs:
            x = torch.from_numpy(o["images"]).float().div(255.0).permute(0, 1, 4, 2, 3)
            x = (x - mean) / std  # (B, V, 3, H, W)
            shallow = student.encode_shallow_visual_slots(x, T=1, V=n_views)["visual_tokens"]
            proprio = torch.from_numpy(PROPRIO_STATS.normalize(o["proprio"]))[:, None]
            pred = predictor(
                past_visual_tokens=shallow,
                proprio=proprio[:, -1],
                proprio_history=proprio,
                past_action_history=prev,
                lang_feats=torch.from_numpy(emb),
                lang_padding_mask=torch.from_numpy(mask),
            )
            deep = student.propagate_shallow_with_actions(
                pred["predicted_next_visual_tokens"], pred["predicted_action_tokens"],
                decode_visuals=True,
            )  # fmt: skip
            tokens = deep["action_tokens"].reshape(len(TEXTS), 1, n_views, -1)
            actions = head(tokens).float()
            actions = actions[:, 0] if actions.ndim == 4 else actions  # (B, C, A)
            got["norm"].append(actions.numpy())
            got["depth"].append(deep["depth"].reshape(len(TEXTS), n_views, image, image).numpy())
            prev = actions[:, None]  # the chunk it predicted: ours ("predicted" prev_action)
    got = {k: np.stack(v) for k, v in got.items()}
    report = {
        "student_da3 missing": list(s_load.missing_keys),
        "student_da3 unexpected": list(s_load.unexpected_keys),
        "future_predictor missing": list(p_load.missing_keys),
        "future_predictor unexpected": list(p_load.unexpected_keys),
        "actions: official vs gam_jax": rel_err(got["norm"], ours["norm"]),
        "actions: official vs torch runtime": rel_err(got["norm"], runtime["norm"]),
        "depth: official vs gam_jax": rel_err(got["depth"], ours["depth"]),
    }
    for k, v in report.items():
        print(f"{k}: {v}")
    return report


if __name__ == "__main__":
    main()
