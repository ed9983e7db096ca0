"""The ``torch`` export: weights and config for :mod:`gam_jax.export.torch_runtime`.

Directory::

    model.safetensors   da3.* (DA3 package names, the ray LayerNorm once), predictor.* and
                        action_head.* (reference GAM names), torch layout (Linear (out, in),
                        Conv (O, I, kh, kw)); metadata {"format": "gam_torch/1"}
    config.json         {"format", "model": GAMConfig dict, "t5", "tokenizer", "dtype"}; "t5"
                        names the T5 encoder (hub id or path; "t5" = the copy below)
    normalization.json  {"action": NormStats dict, "proprio": NormStats dict | null}
    gam_torch/          a copy of the runtime package (torch + numpy only)
    t5/                 the policy directory's bundled T5 (save_policy(bundle_t5=True)), if any;
                        for "tokenizer": "bytes" with a ByT5Tokenizer config (AutoTokenizer)
    manifest.json

Import (:func:`read`) is strict: a missing, unexpected or mis-shaped tensor is an error
naming its key; an fp32 export imports bit-exactly.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from gam_jax.export.manifest import cast, write_json
from gam_jax.models.gam import GAMConfig

RUNTIME_DIR = "gam_torch"
T5_DIR = "t5"
PARTS = ("da3", "predictor", "action_head")
# The runtime's file names (gam_jax.export.torch_runtime.files, which imports torch).
FORMAT = "gam_torch/1"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
RUNTIME_PACKAGE = Path(__file__).parent / "torch_runtime"


def state_dict(params: Mapping, config: GAMConfig) -> dict[str, np.ndarray]:
    """GAM params -> the runtime's flat numpy state dict (``da3.*``, ``predictor.*``,
    ``action_head.*``), in the params' dtypes (predictor and head: float32)."""
    from gam_jax.weights import da3 as da3_weights
    from gam_jax.weights import gam_reference

    hub = da3_weights.to_state_dict(params["da3"], config.backbone, hub_layout=True)
    out = {"da3." + k[len("model.") :]: v for k, v in hub.items()}
    out.update(
        {
            "predictor." + k: v
            for k, v in gam_reference.predictor_state_dict(params["predictor"], config).items()
        }
    )
    out.update(
        {
            "action_head." + k: v
            for k, v in gam_reference.action_head_state_dict(params["action_head"], config).items()
        }
    )
    return out


def params_from_state_dict(sd: Mapping[str, np.ndarray], config: GAMConfig, where: str) -> dict:
    """The runtime's state dict -> GAM params (strict; errors name the keys)."""
    from gam_jax.weights import da3 as da3_weights
    from gam_jax.weights import gam_reference

    parts: dict[str, dict] = {p: {} for p in PARTS}
    stray = []
    for k, v in sd.items():
        head, _, rest = k.partition(".")
        if head in parts and rest:
            parts[head][rest] = v
        else:
            stray.append(k)
    if stray:
        raise ValueError(
            f"{where}: unexpected keys outside da3./predictor./action_head.: {sorted(stray)[:10]}"
        )
    da3 = da3_weights.params_from_state_dict(
        parts["da3"], config.backbone, ignore=(), where=f"{where} (da3.*)"
    )
    pred = gam_reference.predictor_params(parts["predictor"], config, f"{where} (predictor.*)")
    head = gam_reference.action_head_params(
        parts["action_head"], config, f"{where} (action_head.*)"
    )
    return {"da3": da3, "predictor": pred, "action_head": head}


def byte_tokenizer_files(t5_dir: Path, max_length: int) -> None:
    """Lets ``transformers.AutoTokenizer.from_pretrained(t5_dir)`` build the tokenizer a
    ``"bytes"`` policy was trained with.

    Without tokenizer files, AutoTokenizer builds a 104-token ``T5Tokenizer`` from the T5
    config and gives ids the model never saw. gam_jax's byte tokenizer is ByT5's scheme
    (``gam_jax.models.t5.tokenizer``), so a ``ByT5Tokenizer`` config (no vocabulary file)
    gives the same ids: no extra ids (the vocabulary is 256 bytes + pad / eos / unk), and
    ``split_special_tokens`` so that an instruction holding the text "</s>" is bytes too.
    """
    write_json(
        t5_dir / "tokenizer_config.json",
        {
            "tokenizer_class": "ByT5Tokenizer",
            "extra_ids": 0,
            "model_max_length": int(max_length),
            "split_special_tokens": True,
        },
    )


def write(ckpt, directory: Path, dtype: str) -> dict:
    """Writes the files of a ``torch`` export of ``ckpt`` into ``directory``."""
    from gam_jax.utils.config import to_dict
    from gam_jax.weights import safetensors_io

    sd = {k: cast(v, dtype) for k, v in state_dict(ckpt.params, ckpt.config).items()}
    safetensors_io.save(sd, directory / WEIGHTS_FILE, metadata={"format": FORMAT, "dtype": dtype})
    t5 = ckpt.t5 if ckpt.config.predictor.use_language else None
    if t5 is not None and ckpt.kind == "policy" and not Path(t5).is_absolute():
        bundled = Path(ckpt.source) / t5
        if bundled.is_dir():  # a T5 saved inside the policy directory travels with it
            shutil.copytree(bundled, directory / T5_DIR)
            t5 = T5_DIR
            if ckpt.tokenizer == "bytes":
                byte_tokenizer_files(directory / T5_DIR, ckpt.config.predictor.language_len)
    write_json(
        directory / CONFIG_FILE,
        {
            "format": FORMAT,
            "model": to_dict(ckpt.config),
            "t5": t5,
            "tokenizer": ckpt.tokenizer,
            "dtype": dtype,
        },
    )
    shutil.copytree(
        RUNTIME_PACKAGE,
        directory / RUNTIME_DIR,
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    return {"tensor_count": len(sd), "param_count": int(sum(v.size for v in sd.values()))}


def read(directory: Path, config: GAMConfig) -> dict:
    """GAM params of a ``torch`` export (float32, whatever the file's dtype)."""
    from gam_jax.weights import safetensors_io

    path = directory / WEIGHTS_FILE
    header, _ = safetensors_io.read_header(path)
    if header.get("__metadata__", {}).get("format") != FORMAT:
        raise ValueError(f"{path}: not a gam_torch weights file")
    return params_from_state_dict(safetensors_io.load(path), config, str(path))
