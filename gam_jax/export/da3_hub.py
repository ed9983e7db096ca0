"""The ``da3`` export: the GAM's DA3 network in the Depth Anything 3 hub layout.

Directory::

    model.safetensors   "model." + the network's state dict, the ray LayerNorm once
    config.json         {"model_name": "da3-giant"}: what DepthAnything3.from_pretrained reads
    normalization.json, manifest.json

It loads with ``depth_anything_3.api.DepthAnything3.from_pretrained(DIR, strict=True)``
when the unmodelled groups (camera encoder / decoder, and for giant the Gaussian head) are
in the file: they come from a reference ``.pt`` source or from ``--da3-extras`` (the DA3
checkpoint training started from; GAM never changes them). Without them the manifest
lists them under ``missing_groups`` and only a non-strict load works.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gam_jax.export.manifest import cast, write_json

WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
DA3_PRESETS = ("da3-small", "da3-base", "da3-large", "da3-giant")
# Groups of the DA3 package's network per preset that gam_jax does not model.
NETWORK_GROUPS = {"da3-giant": ("cam_enc", "cam_dec", "gs_head", "gs_adapter")}
DEFAULT_GROUPS = ("cam_enc", "cam_dec")


def missing_groups(name: str, extras) -> list[str]:
    """The network's unmodelled groups without any tensor in ``extras``."""
    have = {k.split(".", 1)[0] for k in extras}
    return [g for g in NETWORK_GROUPS.get(name, DEFAULT_GROUPS) if g not in have]


def write(ckpt, directory: Path, dtype: str) -> dict:
    from gam_jax.weights import da3 as da3_weights
    from gam_jax.weights import safetensors_io

    name = ckpt.config.backbone.name
    if name not in DA3_PRESETS:
        raise ValueError(
            f"backbone {name!r} is not a DA3 preset {DA3_PRESETS}; the depth_anything_3 "
            "package cannot build it"
        )
    sd = da3_weights.to_state_dict(ckpt.params["da3"], ckpt.config.backbone, hub_layout=True)
    for k, v in ckpt.da3_extras.items():
        sd["model." + k] = np.asarray(v)
    sd = {k: cast(v, dtype) for k, v in sd.items()}
    safetensors_io.save(sd, directory / WEIGHTS_FILE, metadata={"format": "pt"})
    write_json(directory / CONFIG_FILE, {"model_name": name})
    return {
        "tensor_count": len(sd),
        "param_count": int(sum(v.size for v in sd.values())),
        "missing_groups": missing_groups(name, ckpt.da3_extras),
    }


def read(directory: Path, config) -> dict:
    """``{"da3": params}`` of a ``da3`` export (strict on the modelled groups)."""
    from gam_jax.weights import da3 as da3_weights

    params, _ = da3_weights.load_da3(directory, config=config.backbone)
    return {"da3": params}
