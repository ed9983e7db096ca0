"""Damaged checkpoint files fail with the file, the tensor (or header) and what to do."""

import argparse
import re
import struct

import numpy as np
import pytest
import torch

from gam_jax.weights import params_io, safetensors_io
from gam_jax.weights.io import read_state_dict

TENSORS = {
    "a.weight": np.arange(64 * 64, dtype=np.float32).reshape(64, 64),
    "b.bias": np.ones(10, np.float32),
}
REFETCH = "fetch or copy the file again"


def _good(tmp_path, name="w.safetensors") -> tuple:
    path = tmp_path / name
    safetensors_io.save(TENSORS, path, metadata={"note": "x"})
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    return path, raw, n


def _fails(path, *patterns):
    with pytest.raises(ValueError) as info:
        read_state_dict(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for p in patterns:
        assert re.search(p, msg), (p, msg)
    return msg


def test_safetensors_cut_short_names_file_and_tensor(tmp_path):
    path, raw, _ = _good(tmp_path)
    path.write_bytes(raw[:-100])  # b.bias (40 bytes) gone, a.weight's tail too
    _fails(path, r"truncated: tensor 'a\.weight' needs data bytes \[0, 16384\)", "60 missing",
           REFETCH)  # fmt: skip
    # The same through the params-file reader (a gam_jax params file cut short).
    params_io.save_params({"x": {"w": TENSORS["a.weight"]}}, tmp_path / "p.safetensors")
    p = tmp_path / "p.safetensors"
    p.write_bytes(p.read_bytes()[:-8])
    with pytest.raises(ValueError, match=r"p\.safetensors: truncated: tensor 'x/w'"):
        params_io.load_params(p)


def test_safetensors_header_damage(tmp_path):
    path, raw, n = _good(tmp_path)
    # A non-UTF-8 byte inside the header (a flipped bit in a tensor name).
    i = raw.index(b"a.weight")
    path.write_bytes(raw[:i] + b"\xff" + raw[i + 1 :])
    _fails(path, "corrupt safetensors header", rf"byte {i - 8} of the header", "not UTF-8",
           REFETCH)  # fmt: skip
    # Cut off inside the header.
    path.write_bytes(raw[: 8 + n // 2])
    _fails(path, f"truncated inside the header: it claims {n} bytes", REFETCH)
    # An entry whose offsets disagree with its shape (same header length).
    header = raw[8 : 8 + n].replace(b'"shape":[64,64]', b'"shape":[64,32]')
    assert len(header) == n
    path.write_bytes(raw[:8] + header + raw[8 + n :])
    _fails(path, r"corrupt safetensors header: tensor 'a\.weight' \(F32 \[64, 32\], 8192 bytes\)")
    # Not JSON at all.
    path.write_bytes(raw[:8] + b"{" * n + raw[8 + n :])
    _fails(path, "corrupt safetensors header")


@pytest.mark.parametrize("zip_format", [True, False])
def test_truncated_pth_says_so_with_or_without_allow_pickle(tmp_path, zip_format):
    path = tmp_path / "model.pth"
    sd = {k: torch.from_numpy(v) for k, v in TENSORS.items()}
    torch.save(sd, path, _use_new_zipfile_serialization=zip_format)
    raw = path.read_bytes()
    assert read_state_dict(path)[0].keys() == TENSORS.keys()
    for cut in (len(raw) // 2, len(raw) - 30):
        path.write_bytes(raw[:cut])
        for allow in (False, True):
            with pytest.raises(ValueError) as info:
                read_state_dict(path, allow_pickle=allow)
            msg = str(info.value)
            assert f"{path} ({cut} bytes) is truncated or corrupt" in msg, msg
            assert "allow_pickle does not help" in msg and REFETCH in msg, msg
            assert "pass allow_pickle=True" not in msg, msg


def test_pickled_objects_still_get_the_allow_pickle_advice(tmp_path):
    path = tmp_path / "train.pt"
    torch.save({"w": torch.zeros(3), "args": argparse.Namespace(lr=1.0)}, path)
    _fails(path, "refused objects that are not tensors", "pass allow_pickle=True")
    sd, _ = read_state_dict(path, allow_pickle=True)
    assert list(sd) == ["w"]
