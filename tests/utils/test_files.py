"""gam_jax.utils.files: JSON reads that name the file, atomic directories with mkdir's mode."""

import contextlib
import os
import stat

import pytest

from gam_jax.utils import files


@contextlib.contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, want", [(0o022, 0o755), (0o002, 0o775), (0o077, 0o700)])
def test_atomic_directory_honours_the_umask(tmp_path, mask, want):
    """mkdtemp stages at 0o700; the finished directory gets what mkdir would give."""
    with umask(mask):
        with files.atomic_directory(tmp_path / "out", overwrite=False) as tmp:
            (tmp / "a.txt").write_text("x")
            assert _mode(tmp) == 0o700
        assert _mode(tmp_path / "out") == want
        os.mkdir(tmp_path / "plain")
        assert _mode(tmp_path / "plain") == want


def test_atomic_directory_all_or_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), files.atomic_directory(out, overwrite=False) as tmp:
        (tmp / "half").write_text("x")
        raise RuntimeError("crash while writing")
    assert list(tmp_path.iterdir()) == []  # neither out nor a staging directory
    with files.atomic_directory(out, overwrite=False) as tmp:
        (tmp / "v1").write_text("1")
    with pytest.raises(FileExistsError, match=r"out exists; pass --overwrite"):
        with files.atomic_directory(out, overwrite=False):
            pass
    with files.atomic_directory(out, overwrite=True) as tmp:
        (tmp / "v2").write_text("2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in out.iterdir()) == ["v2"]


def test_read_json_names_the_file(tmp_path):
    p = tmp_path / "policy.json"
    with pytest.raises(FileNotFoundError, match=r"policy\.json not found"):
        files.read_json(p)
    p.write_text('{"format": "x", config')
    with pytest.raises(ValueError, match=rf"{p}: not valid JSON"):
        files.read_json(p)
    p.write_text("[1, 2]")
    with pytest.raises(ValueError, match=rf"{p}: expected a JSON object, got list"):
        files.read_json(p)
    p.write_text('{"format": "a/1"}')
    with pytest.raises(ValueError, match=rf"{p}: format 'a/1', expected 'b/1'"):
        files.read_json(p, "b/1")
    assert files.read_json(p, "a/1") == {"format": "a/1"}
