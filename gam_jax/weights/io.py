"""Reading checkpoints into flat ``{key: numpy array}`` state dicts.

Sources: a safetensors file, a PyTorch ``.pt`` / ``.pth`` / ``.bin`` pickle, a directory
holding one of those, an in-memory mapping (torch tensors or arrays), or a Hugging Face
hub id ``owner/name`` fetched with huggingface_hub. This is the only place outside
``launch/`` where model-side code opens files.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.weights import safetensors_io

# Looked for, in this order, inside a directory (DA3's hub layout first).
CHECKPOINT_FILES = ("model.safetensors", "pytorch_model.bin", "model.pt", "model.pth")
# Containers a training script may wrap a state dict in.
NESTED_KEYS = ("state_dict", "model", "module")
_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")

StateDict = dict[str, np.ndarray]


def to_numpy(value: Any, key: str = "?") -> np.ndarray:
    """A torch tensor / jax / numpy array as numpy; bfloat16 stays bfloat16 (ml_dtypes)."""
    if hasattr(value, "detach"):  # torch.Tensor, without importing torch here
        t = value.detach().cpu()
        if str(t.dtype) == "torch.bfloat16":
            import ml_dtypes

            return t.view(dtype=_torch().int16).numpy().view(ml_dtypes.bfloat16)
        return t.numpy()
    try:
        return np.asarray(value)
    except Exception as e:  # pragma: no cover - exotic objects
        raise TypeError(f"state dict entry {key!r} is not an array ({type(value).__name__})") from e


def _torch():
    try:
        import torch
    except ImportError:
        raise ImportError(
            "reading .pt/.pth checkpoints needs torch: pip install 'gam-jax[torch]'"
        ) from None
    return torch


def unwrap(obj: Any, where: str) -> Mapping[str, Any]:
    """The flat tensor mapping inside ``obj`` (descending into state_dict/model/module)."""
    seen = 0
    while isinstance(obj, Mapping) and seen < 4:
        has_arrays = any(hasattr(v, "shape") for v in obj.values())
        nested = next(
            (obj[k] for k in NESTED_KEYS if k in obj and isinstance(obj[k], Mapping)), None
        )
        if has_arrays or nested is None:
            break
        obj, seen = nested, seen + 1
    if not isinstance(obj, Mapping):
        raise TypeError(f"{where}: expected a state dict (mapping of tensors), got {type(obj)}")
    return obj


_REFETCH = "fetch or copy the file again (an interrupted download, copy or save leaves this)"


def _pickle_damage(path: Path, err: BaseException) -> str | None:
    """Why ``path`` cannot be a complete PyTorch checkpoint, or None if it looks whole."""
    import zipfile

    with open(path, "rb") as f:
        magic = f.read(4)
    if magic == b"PK\x03\x04":  # torch.save's default zip container
        try:
            with zipfile.ZipFile(path) as z:
                bad = z.testzip()
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            return f"its zip archive is cut off or damaged ({e})"
        return None if bad is None else f"zip record {bad!r} fails its CRC check"
    text = str(err)
    if isinstance(err, EOFError) or "EOF" in text or "truncated" in text:
        return "the pickle stream ends early"
    return None


def _load_pickle(path: Path, allow_pickle: bool) -> Any:
    """``torch.load`` on CPU; damaged files and refused pickle code get clear errors."""
    import pickle

    torch = _torch()
    size = path.stat().st_size
    try:
        return torch.load(path, map_location="cpu", weights_only=not allow_pickle)
    except Exception as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        cause = f"{type(e).__name__}: {first}"
        damage = _pickle_damage(path, e)
        if damage is not None:
            raise ValueError(
                f"{path} ({size} bytes) is truncated or corrupt: {damage} [{cause}]. "
                f"allow_pickle does not help; {_REFETCH}"
            ) from None
        if isinstance(e, pickle.UnpicklingError) and not allow_pickle:
            raise ValueError(
                f"{path}: torch.load(weights_only=True) refused objects that are not "
                f"tensors ({cause}). If you trust the file, pass allow_pickle=True to run "
                "its pickle code."
            ) from None
        raise ValueError(
            f"{path} ({size} bytes): torch.load failed [{cause}]; the file is not a "
            "PyTorch checkpoint this torch can read, or it is damaged"
        ) from e


def _resolve_file(path: Path) -> Path:
    if path.is_dir():
        for name in CHECKPOINT_FILES:
            if (path / name).is_file():
                return path / name
        raise FileNotFoundError(
            f"{path}: no checkpoint file in this directory (looked for {list(CHECKPOINT_FILES)})"
        )
    return path


def hub_download(repo_id: str, filename: str = "model.safetensors") -> Path:
    """``filename`` of hub repo ``repo_id`` via huggingface_hub (cache first)."""
    try:
        from huggingface_hub import hf_hub_download
    except ImportError:  # pragma: no cover - a core dependency
        raise ImportError("loading from the hub needs huggingface_hub") from None
    try:
        return Path(hf_hub_download(repo_id=repo_id, filename=filename))
    except Exception as e:
        raise FileNotFoundError(
            f"could not get {filename!r} of hub repo {repo_id!r} ({type(e).__name__}: {e}). "
            "Without internet, download it on another machine (huggingface-cli download "
            f"{repo_id} {filename}) and pass the local file or its directory instead of "
            "the hub id."
        ) from None


def read_state_dict(source: Any, *, allow_pickle: bool = False) -> tuple[StateDict, str]:
    """Reads ``source`` into a flat state dict.

    Args:
      source: a path (file or directory), an in-memory mapping of tensors, or a hub id.
      allow_pickle: let ``torch.load`` run arbitrary pickle code (trusted files only).

    Returns:
      ({key: numpy array}, a description of where it came from, for messages).
    """
    if isinstance(source, Mapping):
        where = "in-memory state dict"
        flat = unwrap(source, where)
    else:
        path = Path(source)
        if not path.exists():
            if isinstance(source, str) and _HUB_ID.match(source):
                path = hub_download(source)
            else:
                raise FileNotFoundError(f"checkpoint not found: {path}")
        path = _resolve_file(path)
        where = str(path)
        if path.suffix == ".safetensors":
            flat = safetensors_io.load(path)
        elif path.suffix in (".pt", ".pth", ".bin", ".ckpt"):
            flat = unwrap(_load_pickle(path, allow_pickle), where)
        else:
            raise ValueError(
                f"{path}: unknown checkpoint format {path.suffix!r} "
                "(use .safetensors, .pt, .pth or .bin)"
            )
    out = {}
    for k, v in flat.items():
        if not hasattr(v, "shape"):
            continue  # e.g. step counters stored beside the weights
        out[str(k)] = to_numpy(v, str(k))
    if not out:
        raise ValueError(f"{where}: no tensors found")
    return out, where


def strip_prefixes(sd: StateDict) -> StateDict:
    """Removes torch.compile's ``_orig_mod.`` and DDP's leading ``module.`` from keys."""
    out = {}
    for k, v in sd.items():
        k = k.replace("_orig_mod.", "")
        out[k[len("module.") :] if k.startswith("module.") else k] = v
    return out
