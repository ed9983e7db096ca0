"""The stacked block layout of ``DA3Config.scan`` and converters to per-block names.

The backbone splits into segments of identical blocks, run by one ``lax.scan`` each:
blocks before ``alt_start`` (all local, no QK-norm or RoPE) repeat with period 1; from
``alt_start`` on, local and global blocks alternate and a segment repeats a
(local, global) pair. Segments also end at GAM's split layer (frozen and trained blocks
never share a stack) and after every out layer (whose output the head reads). A global
block at a segment start, or a local one at its end, is a segment of its own.

DA3-giant (alt_start 13, split 12, out layers 19 27 33 39)::

    scan_0_12   local x 13            (the frozen shallow encoder)
    scan_13_13  global x 1
    scan_14_19  (local, global) x 3   -> out layer 19
    scan_20_27  (local, global) x 4   -> 27
    scan_28_33  (local, global) x 3   -> 33
    scan_34_39  (local, global) x 3   -> 39

Params of a segment: ``backbone/scan_{first}_{last}/{local|global}/...``, every leaf
with a leading axis of the segment's repeats (phase j of repeat r is block
``first + r * period + j``). Checkpoints, importers and exporters keep the per-block
layout ``backbone/blocks_{i}``: convert with :func:`stack_blocks` after loading and
:func:`unstack_blocks` before saving. The converters work on any pytree laid out like
the params (optimizer moments, shardings of numpy / jax arrays).
"""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models.da3.config import DA3Config

SEGMENT_NAME = re.compile(r"scan_(\d+)_(\d+)$")


@dataclasses.dataclass(frozen=True)
class Segment:
    """Blocks ``start .. stop - 1`` repeating ``kinds`` (``("local",)``, ``("global",)``
    or ``("local", "global")``)."""

    start: int
    stop: int
    kinds: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"scan_{self.start}_{self.stop - 1}"

    @property
    def period(self) -> int:
        return len(self.kinds)

    @property
    def repeats(self) -> int:
        return (self.stop - self.start) // self.period

    def blocks(self, kind: str) -> range:
        """The block indices of one phase, in stack order."""
        return range(self.start + self.kinds.index(kind), self.stop, self.period)


def _kind(config: DA3Config, block: int) -> str:
    return "global" if config.is_global(block) else "local"


def scan_segments(config: DA3Config) -> tuple[Segment, ...]:
    """The segments of ``config``'s stacked layout, in block order (see the module doc)."""
    c = config
    cuts = {0, c.alt_start, c.depth, c.default_split + 1} | {i + 1 for i in c.out_layers}
    cuts = sorted(x for x in cuts if 0 <= x <= c.depth)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b <= c.alt_start:
            out.append(Segment(a, b, ("local",)))
            continue
        if c.is_global(a):  # a pair segment starts with its local block
            out.append(Segment(a, a + 1, ("global",)))
            a += 1
        tail = None
        if a < b and not c.is_global(b - 1):  # ... and ends with its global block
            tail = Segment(b - 1, b, ("local",))
            b -= 1
        if a < b:
            out.append(Segment(a, b, ("local", "global")))
        if tail is not None:
            out.append(tail)
    for seg in out:  # every phase is one kind of block
        for kind in seg.kinds:
            assert all(_kind(c, i) == kind for i in seg.blocks(kind)), seg
    return tuple(out)


def _stack(leaves):
    if all(isinstance(x, np.ndarray) for x in leaves):
        return np.stack(leaves)  # host arrays stay on the host
    return jnp.stack(leaves)


def stack_blocks(params: dict, config: DA3Config) -> dict:
    """Per-block DA3 params (``backbone/blocks_{i}``) -> the stacked layout of ``config``.

    Args:
      params: ``{"backbone": {..., "blocks_0": ..}, "head": ...}`` (any leaves that
        ``np.stack`` / ``jnp.stack`` take; use ``jax.eval_shape`` for shapes).

    Returns:
      The same tree with every ``blocks_{i}`` moved into its ``scan_{first}_{last}``.
    """
    bp = dict(params["backbone"])
    for seg in scan_segments(config):
        group = {}
        for kind in seg.kinds:
            names = [f"blocks_{i}" for i in seg.blocks(kind)]
            missing = [n for n in names if n not in bp]
            if missing:
                raise ValueError(
                    f"stack_blocks: backbone has no {missing[0]!r} for {seg.name}; the params "
                    f"must be in the per-block layout of {config.name} (depth {config.depth})"
                )
            group[kind] = jax.tree.map(lambda *xs: _stack(xs), *[bp.pop(n) for n in names])
        bp[seg.name] = group
    return {**params, "backbone": bp}


def unstack_blocks(params: dict, config: DA3Config) -> dict:
    """The inverse of :func:`stack_blocks`: back to ``backbone/blocks_{i}``."""
    bp = dict(params["backbone"])
    for seg in scan_segments(config):
        if seg.name not in bp:
            raise ValueError(
                f"unstack_blocks: backbone has no {seg.name!r}; the params must be in the "
                f"stacked layout of {config.name} (split {config.default_split}, out layers "
                f"{config.out_layers})"
            )
        group = bp.pop(seg.name)
        for kind in seg.kinds:
            for r, i in enumerate(seg.blocks(kind)):
                bp[f"blocks_{i}"] = jax.tree.map(lambda x, r=r: x[r], group[kind])
    return {**params, "backbone": bp}


def blocks_of(name: str) -> range | None:
    """The blocks a backbone key holds: ``blocks_7`` -> 7..7, ``scan_14_19`` -> 14..19."""
    if m := re.match(r"blocks_(\d+)$", name):
        return range(int(m.group(1)), int(m.group(1)) + 1)
    if m := SEGMENT_NAME.match(name):
        return range(int(m.group(1)), int(m.group(2)) + 1)
    return None


def is_stacked(backbone: dict) -> bool:
    """True if a backbone params dict holds stacked segments."""
    return any(SEGMENT_NAME.match(k) for k in backbone)
