"""gam_jax.utils.files.write_text_atomic: a write cut short leaves the old file whole."""

from __future__ import annotations

import os

import pytest

from gam_jax.utils import files


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "summary.json"
    assert files.write_text_atomic(path, "old\n") == path and path.read_text() == "old\n"

    def killed(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", killed)
    with pytest.raises(OSError, match="disk full"):
        files.write_text_atomic(path, "new, but cut short")
    assert path.read_text() == "old\n"
    monkeypatch.undo()
    files.write_text_atomic(path, "new\n")
    assert path.read_text() == "new\n"
