"""Typed configs: frozen dataclasses, overridable from the command line with tyro.

Every config in gam_jax is a ``@dataclasses.dataclass(frozen=True)`` that checks its
own values in ``__post_init__`` (raising :class:`ValueError` that names the field), so
a bad value fails at start-up instead of an hour into a run. Configs are saved as JSON
next to every checkpoint; :func:`from_dict` rebuilds them, nested dataclasses and
tuples included, and rejects unknown keys so a renamed field is noticed.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (nested) dataclass config; tuples become lists."""
    if not dataclasses.is_dataclass(cfg):
        raise TypeError(f"to_dict expects a dataclass instance, got {type(cfg).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return from_dict(tp, value, _where=where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        for a in args:
            try:
                return _convert(a, value, where)
            except (TypeError, ValueError):
                continue
        return value
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} items, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    return value


def from_dict(cls: type[T], data: dict[str, Any], *, _where: str | None = None) -> T:
    """Rebuilds dataclass ``cls`` from :func:`to_dict` output; unknown keys are an error."""
    where = _where or cls.__name__
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown config keys {unknown}; valid keys are {sorted(names)}")
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    return cls(**kwargs)


def to_json(cfg: Any) -> str:
    """The JSON text :func:`save_json` writes: sorted keys, two-space indent."""
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n"


def save_json(cfg: Any, path: str | Path) -> None:
    """Writes ``to_json(cfg)`` to ``path`` (atomically: write then rename)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(to_json(cfg))
    tmp.replace(path)


def load_json(cls: type[T], path: str | Path) -> T:
    """Reads a config written by :func:`save_json`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"config file not found: {path}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    return from_dict(cls, data, _where=str(path))
