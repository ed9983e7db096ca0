"""A small safetensors reader/writer on numpy, bfloat16 included.

``safetensors.numpy`` rejects bfloat16 (numpy has no such dtype); checkpoints of DA3 and
GAM are often stored in it. The format is an 8-byte little-endian header length, a JSON
header ``{name: {dtype, shape, data_offsets}}`` and the raw little-endian bytes, so the
reader maps the file and views each tensor with ``ml_dtypes.bfloat16`` where needed.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Mapping
from pathlib import Path

import ml_dtypes
import numpy as np

_DTYPES = {
    "F64": np.dtype("<f8"),
    "F32": np.dtype("<f4"),
    "F16": np.dtype("<f2"),
    "BF16": np.dtype(ml_dtypes.bfloat16),
    "I64": np.dtype("<i8"),
    "I32": np.dtype("<i4"),
    "I16": np.dtype("<i2"),
    "I8": np.dtype("i1"),
    "U8": np.dtype("u1"),
    "BOOL": np.dtype("?"),
}
_NAMES = {v: k for k, v in _DTYPES.items()}


_REFETCH = "fetch or copy the file again (an interrupted download, copy or save leaves this)"


def read_header(path: str | Path) -> tuple[dict, int]:
    """The JSON header of a safetensors file and the byte offset of its data.

    Raises ValueError naming the file when the header is cut off, not UTF-8 / JSON, or
    not a mapping of tensor entries.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        raw = f.read(8)
        if len(raw) != 8:
            raise ValueError(
                f"{path}: {size} bytes, too short to be a safetensors file (truncated?); "
                + _REFETCH
            )
        (n,) = struct.unpack("<Q", raw)
        if n > 100_000_000:
            raise ValueError(f"{path}: header length {n} is implausible; not a safetensors file")
        if 8 + n > size:
            raise ValueError(
                f"{path}: truncated inside the header: it claims {n} bytes but the file has "
                f"{size} bytes in all; " + _REFETCH
            )
        blob = f.read(n)
    try:
        header = json.loads(blob.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{path}: corrupt safetensors header: byte {e.start} of the header "
            f"({blob[e.start : e.start + 1]!r}) is not UTF-8 text; " + _REFETCH
        ) from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: corrupt safetensors header ({e}); " + _REFETCH) from None
    if not isinstance(header, dict):
        raise ValueError(
            f"{path}: corrupt safetensors header: a JSON {type(header).__name__}, "
            "not a mapping of tensors; " + _REFETCH
        )
    return header, 8 + n


def _entry(path: Path, name: str, info, data_bytes: int) -> tuple[np.dtype, tuple, int, int]:
    """(dtype, shape, begin, end) of one header entry, checked against the file."""
    try:
        dtype_name, shape, (b, e) = info["dtype"], info["shape"], info["data_offsets"]
        shape = tuple(int(d) for d in shape)
        b, e = int(b), int(e)
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            f"{path}: corrupt safetensors header: entry of tensor {name!r} is {info!r}, "
            "expected {dtype, shape, data_offsets}; " + _REFETCH
        ) from None
    if dtype_name not in _DTYPES:
        raise ValueError(f"{path}: tensor {name!r} has unsupported dtype {dtype_name}")
    dtype = _DTYPES[dtype_name]
    want = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if min(shape, default=0) < 0 or not 0 <= b <= e or e - b != want:
        raise ValueError(
            f"{path}: corrupt safetensors header: tensor {name!r} ({dtype_name} {list(shape)}, "
            f"{want} bytes) has data_offsets [{b}, {e}]; " + _REFETCH
        )
    if e > data_bytes:
        raise ValueError(
            f"{path}: truncated: tensor {name!r} needs data bytes [{b}, {e}) but the file "
            f"ends after {data_bytes} data bytes ({e - data_bytes} missing); " + _REFETCH
        )
    return dtype, shape, b, e


def load(path: str | Path) -> dict[str, np.ndarray]:
    """All tensors of a safetensors file as numpy arrays (memory-mapped, read-only).

    Every header entry is checked against the file first, so a cut-off or damaged file
    fails with the file and tensor named instead of a numpy reshape error.
    """
    path = Path(path)
    header, start = read_header(path)
    data_bytes = path.stat().st_size - start
    entries = {
        name: _entry(path, name, info, data_bytes)
        for name, info in header.items()
        if name != "__metadata__"
    }
    data = np.memmap(path, dtype=np.uint8, mode="r")
    out = {}
    for name, (dtype, shape, b, e) in entries.items():
        out[name] = data[start + b : start + e].view(dtype).reshape(shape)
    return out


def save(tensors: Mapping[str, np.ndarray], path: str | Path, metadata=None) -> None:
    """Writes ``tensors`` to ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    header: dict = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    offset = 0
    arrays = []
    for name in sorted(tensors):
        arr = np.ascontiguousarray(tensors[name])
        if arr.dtype not in _NAMES:
            raise ValueError(f"tensor {name!r}: dtype {arr.dtype} cannot be stored")
        nbytes = arr.nbytes
        header[name] = {
            "dtype": _NAMES[arr.dtype],
            "shape": list(arr.shape),
            "data_offsets": [offset, offset + nbytes],
        }
        arrays.append(arr)
        offset += nbytes
    blob = json.dumps(header, separators=(",", ":")).encode()
    blob += b" " * (-len(blob) % 8)  # the format aligns the data start to 8 bytes
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(blob)))
        f.write(blob)
        for arr in arrays:
            f.write(arr.reshape(-1).view(np.uint8).data)  # no copy of large tensors
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
