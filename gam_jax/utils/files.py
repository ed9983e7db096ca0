"""Small file helpers every writer and reader shares: JSON reads whose errors name the file,
and directories written atomically (staged beside the target, renamed when complete).

    with atomic_directory(out, overwrite=False) as tmp:
        (tmp / "weights.bin").write_bytes(...)     # a crash here leaves nothing at ``out``
    data = read_json(out / "config.json", fmt="gam_jax.policy/1")

Files written whole: ``write_text_atomic`` (a reader, or a rerun after a kill, sees
the old file or the new one, never half of one).

    write_text_atomic(workdir / "summary.json", json.dumps(summary))
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def read_json(path: str | Path, fmt: str | None = None) -> dict[str, Any]:
    """A JSON object from ``path``; with ``fmt`` its ``"format"`` entry must equal it.

    Every error names the file: FileNotFoundError when it is missing, ValueError when it
    is not JSON, not an object, or of another format.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e}); the file is corrupt") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    if fmt is not None and data.get("format") != fmt:
        raise ValueError(f"{path}: format {data.get('format')!r}, expected {fmt!r}")
    return data


def _mkdir_mode(parent: Path) -> int:
    """The mode ``mkdir`` gives under this process's umask (``0o777 & ~umask``).

    Found by making a directory, not with ``os.umask``, which can only be read by
    setting it: for that moment the umask of every thread would change (an async
    checkpoint writing files then would get the wrong permissions).
    """
    probe = parent / ".mkdir_mode_probe"  # parent: the fresh private staging directory
    probe.mkdir()
    try:
        return stat.S_IMODE(probe.stat().st_mode)
    finally:
        probe.rmdir()


@contextlib.contextmanager
def atomic_directory(out: str | Path, *, overwrite: bool) -> Iterator[Path]:
    """A temporary sibling directory that replaces ``out`` when the block finishes.

    A crash or an exception inside the block leaves ``out`` as it was (the staging
    directory is removed). Raises FileExistsError when ``out`` exists and not
    ``overwrite``. The result has the permissions ``mkdir`` would give (``0o777`` less
    the umask), not ``mkdtemp``'s private ``0o700``: exports and policy directories are
    read by other users of shared storage.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite (overwrite=True) to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        tmp.chmod(_mkdir_mode(tmp))
        if out.is_dir() and not out.is_symlink():
            shutil.rmtree(out)
        elif out.exists() or out.is_symlink():
            out.unlink()
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Writes ``text`` to ``path`` through a temporary file in the same directory, flushed to
    disk before it is renamed over ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.part")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    return path
