"""Reading an exported directory with torch alone: safetensors tensors and JSON files.

The safetensors format is an 8-byte little-endian header length, a JSON header
``{name: {dtype, shape, data_offsets}}`` and the raw little-endian bytes; reading it
needs no package beyond torch (``torch.frombuffer`` over a copy-on-write memory map,
so nothing is copied until a tensor is moved to its parameter).
"""

from __future__ import annotations

import hashlib
import json
import mmap
import struct
from pathlib import Path

import torch

FORMAT = "gam_torch/1"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
STATS_FILE = "normalization.json"
MANIFEST_FILE = "manifest.json"

_DTYPES = {
    "F64": torch.float64,
    "F32": torch.float32,
    "F16": torch.float16,
    "BF16": torch.bfloat16,
    "I64": torch.int64,
    "I32": torch.int32,
    "I16": torch.int16,
    "I8": torch.int8,
    "U8": torch.uint8,
    "BOOL": torch.bool,
}


def read_header(path: str | Path) -> tuple[dict, int]:
    """The JSON header of a safetensors file and the byte offset of its data."""
    path = Path(path)
    with open(path, "rb") as f:
        raw = f.read(8)
        if len(raw) != 8:
            raise ValueError(f"{path}: too short to be a safetensors file")
        (n,) = struct.unpack("<Q", raw)
        if n > 100_000_000:
            raise ValueError(f"{path}: header length {n} is implausible; not a safetensors file")
        try:
            header = json.loads(f.read(n))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: corrupt safetensors header ({e})") from None
    return header, 8 + n


def load_safetensors(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(tensors, header metadata) of a safetensors file; tensors are CPU views of the file."""
    path = Path(path)
    header, start = read_header(path)
    size = path.stat().st_size
    out: dict[str, torch.Tensor] = {}
    with open(path, "rb") as f:
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY) if size else b""
    for name, info in header.items():
        if name == "__metadata__":
            continue
        if info.get("dtype") not in _DTYPES:
            raise ValueError(f"{path}: tensor {name!r} has unsupported dtype {info.get('dtype')}")
        dtype = _DTYPES[info["dtype"]]
        b, e = info["data_offsets"]
        shape = tuple(int(s) for s in info["shape"])
        numel = 1
        for s in shape:
            numel *= s
        itemsize = torch.empty((), dtype=dtype).element_size()
        if e - b != numel * itemsize or start + e > size:
            raise ValueError(
                f"{path}: tensor {name!r} {shape} {info['dtype']} has {e - b} bytes at "
                f"{start + b}..{start + e} of a {size}-byte file; the file is truncated or corrupt"
            )
        if numel == 0:
            out[name] = torch.empty(shape, dtype=dtype)
            continue
        t = torch.frombuffer(buf, dtype=dtype, count=numel, offset=start + b)
        out[name] = t.reshape(shape)
    return out, dict(header.get("__metadata__", {}))


def read_json(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found; is this a directory written by export?")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def verify(directory: str | Path, names: list[str]) -> None:
    """Checks the files ``names`` of an export against the sha256 in its ``manifest.json``
    (what ``launch/export.py`` wrote): a flipped bit in the weights would otherwise load
    and act (NaN actions, or plausible wrong ones) without an error."""
    directory = Path(directory)
    path = directory / MANIFEST_FILE
    manifest = read_json(path)
    listed = manifest.get("files")
    if not isinstance(listed, dict):
        raise ValueError(f"{path}: no 'files' table; not written by launch/export.py")
    for name in names:
        f = directory / name
        if name not in listed:
            raise ValueError(f"{path} lists no {name}; export the checkpoint again")
        if sha256(f) != listed[name].get("sha256"):
            raise ValueError(
                f"{f}: sha256 differs from {path}; the file was modified or is corrupt (copy "
                "or export it again; verify=False skips this check)"
            )


def read_export(
    directory: str | Path, *, verify_files: bool = True
) -> tuple[dict, dict, dict[str, torch.Tensor]]:
    """(config.json, normalization.json, tensors) of an exported ``torch`` directory; with
    ``verify_files`` each file read is first checked against ``manifest.json``."""
    directory = Path(directory)
    if verify_files:
        verify(directory, [CONFIG_FILE, STATS_FILE, WEIGHTS_FILE])
    config = read_json(directory / CONFIG_FILE)
    if config.get("format") != FORMAT:
        raise ValueError(
            f"{directory / CONFIG_FILE}: format {config.get('format')!r}, expected {FORMAT!r} "
            "(write one with launch/export.py --format torch)"
        )
    stats = read_json(directory / STATS_FILE)
    tensors, meta = load_safetensors(directory / WEIGHTS_FILE)
    if meta.get("format") != FORMAT:
        raise ValueError(
            f"{directory / WEIGHTS_FILE}: metadata format {meta.get('format')!r}, expected "
            f"{FORMAT!r}"
        )
    return config, stats, tensors
