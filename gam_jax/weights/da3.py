"""DA3 checkpoints <-> gam_jax params: import (strict, with named groups to skip) and export.

Layouts understood (after unwrapping ``state_dict`` / ``model`` / ``module`` containers
and removing ``_orig_mod.`` / DDP ``module.`` prefixes):

* the hub file ``model.safetensors``: ``model.`` + the network's state dict, with the ray
  branch's shared LayerNorm stored once (any one of ``output_conv2_aux.{0..3}.2``);
* a plain network state dict (``backbone.pretrained.*``, ``head.*``, ...), e.g. from
  ``net.state_dict()``, where the shared LayerNorm appears four times (checked equal);
* a wrapper with a ``backbone.`` prefix around either of the above, as Track4World's
  ``track4world_da3.pth``: like the GAM reference loader, only the ``backbone.`` keys are
  used, the rest (Track4World's own heads) is reported as dropped.

Strict by default: missing, unexpected and mis-shaped keys are all listed in one error.
Groups the Flax model does not implement (camera encoder/decoder, Gaussian head) are
skipped by name through ``ignore``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Iterable, Mapping
from typing import Any

import jax
import numpy as np

from gam_jax.models.da3 import DA3, DA3Config, get_config
from gam_jax.weights import placement
from gam_jax.weights.io import StateDict, read_state_dict, strip_prefixes

_log = logging.getLogger(__name__)

# Named groups of the DA3 network that gam_jax does not model; their keys can be skipped.
GROUPS: dict[str, str] = {
    "cam_enc": "cam_enc.",
    "cam_dec": "cam_dec.",
    "gs_head": "gs_head.",
    "gs_adapter": "gs_adapter.",
}
DEFAULT_IGNORE: tuple[str, ...] = ("cam_enc", "cam_dec", "gs_head", "gs_adapter")
_BB = "backbone.pretrained."
_SHARED_LN = "head.scratch.output_conv2_aux.{}.2."
_N_AUX = 4

# How a torch tensor becomes a Flax leaf.
_LINEAR, _CONV, _CONVT, _VEC, _TOKENS = "linear", "conv", "convT", "vec", "tokens"


@dataclasses.dataclass(frozen=True)
class Entry:
    """One tensor: torch key, Flax path, conversion kind."""

    key: str
    path: tuple[str, ...]
    kind: str


def _to_flax(kind: str, a: np.ndarray) -> np.ndarray:
    if kind == _LINEAR:
        return a.T
    if kind == _CONV:  # (O, I, kh, kw) -> (kh, kw, I, O)
        return a.transpose(2, 3, 1, 0)
    if kind == _CONVT:  # ConvTranspose2d (I, O, kh, kw) -> (kh, kw, I, O)
        return a.transpose(2, 3, 0, 1)
    if kind == _TOKENS:  # (1, n, D) parameters -> (n, D) / (D,)
        return a[0, 0] if a.shape[1] == 1 else a[0]
    return a


def _to_torch(kind: str, a: np.ndarray) -> np.ndarray:
    if kind == _LINEAR:
        return a.T
    if kind == _CONV:
        return a.transpose(3, 2, 0, 1)
    if kind == _CONVT:
        return a.transpose(2, 3, 0, 1)
    if kind == _TOKENS:
        return a[None, None] if a.ndim == 1 else a[None]
    return a


def _torch_shape(kind: str, shape: tuple[int, ...]) -> tuple[int, ...]:
    return _to_torch(kind, np.empty(shape, np.int8)).shape


def key_map(config: DA3Config) -> list[Entry]:
    """Every tensor of the gam_jax DA3 params with its PyTorch name (net-level keys).

    The shared ray LayerNorm is listed once, under level 0's name.
    """
    c = config
    out: list[Entry] = []

    def add(key, path, kind):
        out.append(Entry(key, tuple(path.split("/")), kind))

    def linear(key, path):
        add(key + ".weight", path + "/kernel", _LINEAR)
        add(key + ".bias", path + "/bias", _VEC)

    def norm(key, path):
        add(key + ".weight", path + "/scale", _VEC)
        add(key + ".bias", path + "/bias", _VEC)

    def conv(key, path, bias=True, kind=_CONV):
        add(key + ".weight", path + "/kernel", kind)
        if bias:
            add(key + ".bias", path + "/bias", _VEC)

    for name in ("cls_token", "camera_token"):
        add(_BB + name, "backbone/" + name, _TOKENS)
    add(_BB + "pos_embed", "backbone/pos_embed", _TOKENS)
    conv(_BB + "patch_embed.proj", "backbone/patch_embed")
    for i in range(c.depth):
        k, p = f"{_BB}blocks.{i}.", f"backbone/blocks_{i}/"
        norm(k + "norm1", p + "norm1")
        linear(k + "attn.qkv", p + "attn/qkv")
        if i >= c.alt_start:
            norm(k + "attn.q_norm", p + "attn/q_norm")
            norm(k + "attn.k_norm", p + "attn/k_norm")
        linear(k + "attn.proj", p + "attn/proj")
        add(k + "ls1.gamma", p + "ls1", _VEC)
        norm(k + "norm2", p + "norm2")
        for t in ("fc1", "fc2") if c.ffn == "mlp" else ("w12", "w3"):
            linear(k + "mlp." + t, p + "mlp/" + t)
        add(k + "ls2.gamma", p + "ls2", _VEC)
    norm(_BB + "norm", "backbone/norm")

    h, s = "head.", "head.scratch."
    norm(h + "norm", "head/norm")
    for k in range(4):
        conv(f"{h}projects.{k}", f"head/projects_{k}")
    conv(h + "resize_layers.0", "head/resize_layers_0", kind=_CONVT)
    conv(h + "resize_layers.1", "head/resize_layers_1", kind=_CONVT)
    conv(h + "resize_layers.3", "head/resize_layers_3")
    for k in range(1, 5):
        conv(f"{s}layer{k}_rn", f"head/layer{k}_rn", bias=False)
    for suffix in ("", "_aux"):
        for k in range(1, 5):
            key, path = f"{s}refinenet{k}{suffix}", f"head/refinenet{k}{suffix}"
            for unit in (1, 2) if k < 4 else (2,):
                for j in (1, 2):
                    conv(f"{key}.resConfUnit{unit}.conv{j}", f"{path}/res_unit{unit}/conv{j}")
            conv(key + ".out_conv", path + "/out_conv")
    conv(s + "output_conv1", "head/output_conv1")
    conv(s + "output_conv2.0", "head/output_conv2/conv1")
    conv(s + "output_conv2.2", "head/output_conv2/conv2")
    for lvl in range(_N_AUX):
        for j in range(5):
            conv(f"{s}output_conv1_aux.{lvl}.{j}", f"head/output_conv1_aux_{lvl}/conv_{j}")
        conv(f"{s}output_conv2_aux.{lvl}.0", f"head/output_conv2_aux_{lvl}/conv1")
        conv(f"{s}output_conv2_aux.{lvl}.5", f"head/output_conv2_aux_{lvl}/conv2")
    norm(_SHARED_LN.format(0)[:-1], f"head/output_conv2_aux_{_N_AUX - 1}/norm")
    return out


# ---- key normalisation -----------------------------------------------------------------


def normalize_keys(sd: StateDict) -> tuple[StateDict, dict[str, int]]:
    """Net-level keys from any supported layout; also the count of keys dropped per reason."""
    sd = strip_prefixes(sd)
    dropped: Counter[str] = Counter()
    bb = [k for k in sd if k.startswith("backbone.")]
    if bb and not any(k.startswith(_BB) for k in bb):
        # A wrapper (Track4World) holding the DA3 model under "backbone.".
        dropped["outside the backbone. wrapper"] = len(sd) - len(bb)
        sd = {k[len("backbone.") :]: v for k, v in sd.items() if k.startswith("backbone.")}
    if any(k.startswith("model.") for k in sd):
        dropped["outside model. (hub layout)"] = sum(not k.startswith("model.") for k in sd)
        sd = {k[len("model.") :]: v for k, v in sd.items() if k.startswith("model.")}
    if sd and not any(k.startswith(("backbone.", "head.")) for k in sd):
        if any(k.startswith("pretrained.") for k in sd):  # a bare DinoV2 module
            sd = {"backbone." + k: v for k, v in sd.items()}
    return sd, {k: v for k, v in dropped.items() if v}


def detect_config(sd: StateDict) -> str:
    """The preset whose width and depth match a net-level state dict."""
    pos = sd.get(_BB + "pos_embed")
    blocks = {int(k.split(".")[3]) for k in sd if k.startswith(_BB + "blocks.")}
    if pos is None or not blocks:
        raise ValueError(
            f"cannot detect the DA3 config: no {_BB}pos_embed / blocks.* keys "
            f"(first keys: {sorted(sd)[:5]})"
        )
    width, depth = int(pos.shape[-1]), max(blocks) + 1
    for name in ("da3-small", "da3-base", "da3-large", "da3-giant"):
        cfg = get_config(name)
        if (cfg.width, cfg.depth) == (width, depth):
            return name
    raise ValueError(f"no DA3 preset has width {width} and {depth} blocks")


# ---- import ----------------------------------------------------------------------------


def _group(key: str) -> str:
    for name, prefix in GROUPS.items():
        if key.startswith(prefix):
            return name
    return key.split(".", 1)[0]


def _fmt(keys: Iterable[str], limit: int = 25) -> str:
    keys = list(keys)
    shown = "\n    ".join(keys[:limit])
    more = f"\n    ... and {len(keys) - limit} more" if len(keys) > limit else ""
    return f"\n    {shown}{more}"


def params_from_state_dict(
    sd: StateDict,
    config: DA3Config,
    *,
    ignore: Iterable[str] = DEFAULT_IGNORE,
    strict: bool = True,
    where: str = "state dict",
    progress: bool = False,
    shardings: placement.Shardings = None,
) -> dict:
    """Converts a net-level state dict (see :func:`normalize_keys`) into DA3 params.

    Args:
      ignore: names from :data:`GROUPS` whose keys are skipped.
      strict: raise on any missing, unexpected or mis-shaped key; with False, missing
        tensors keep random init values (logged) and unexpected ones are dropped.
      progress: show a tqdm bar over the tensors (giant has ~600).
      shardings: target sharding of each param (:mod:`gam_jax.weights.placement`; keys
        like ``"backbone/blocks_0/attn/qkv/kernel"``): each tensor is converted on the
        host and placed shard by shard. None: the default device.

    Returns:
      ``{"backbone": ..., "head": ...}`` in ``config.param_dtype`` / ``head_dtype``.
    """
    ignore = tuple(ignore)
    unknown = [g for g in ignore if g not in GROUPS]
    if unknown:
        raise ValueError(f"unknown ignore group(s) {unknown}; choose from {list(GROUPS)}")
    entries = key_map(config)
    shapes = DA3(config).param_shapes()
    expected = {e.key for e in entries}
    shared = [_SHARED_LN.format(i) for i in range(_N_AUX)]
    sd = dict(sd)
    # Resolve the shared LayerNorm: any copy may be present; all copies must agree.
    for suffix in ("weight", "bias"):
        copies = [p + suffix for p in shared if p + suffix in sd]
        if copies:
            first = sd[copies[0]]
            for k in copies[1:]:
                if np.shape(sd[k]) != np.shape(first) or not np.array_equal(sd[k], first):
                    raise ValueError(
                        f"{where}: {k} differs from {copies[0]}; the ray branch LayerNorm "
                        "is shared across levels in DA3"
                    )
                del sd[k]
            sd[shared[0] + suffix] = sd.pop(copies[0])

    skipped = Counter(_group(k) for k in sd if _group(k) in ignore)
    unexpected = sorted(k for k in sd if k not in expected and _group(k) not in ignore)
    missing = sorted(k for k in expected if k not in sd)
    misshaped = []
    for e in entries:
        if e.key in sd:
            want = _torch_shape(e.kind, _leaf(shapes, e.path).shape)
            if tuple(np.shape(sd[e.key])) != want:
                misshaped.append(f"{e.key}: checkpoint {tuple(np.shape(sd[e.key]))}, want {want}")
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} key(s):{_fmt(missing)}")
    if unexpected:
        groups = sorted({_group(k) for k in unexpected})
        problems.append(
            f"unexpected {len(unexpected)} key(s) (groups {groups}; pass ignore=... for "
            f"the groups {list(GROUPS)}):{_fmt(unexpected)}"
        )
    if misshaped:
        problems.append(f"mis-shaped {len(misshaped)} key(s):{_fmt(misshaped)}")
    if problems and (strict or misshaped):
        raise ValueError(
            f"{where} does not match DA3 config {config.name!r}:\n  " + "\n  ".join(problems)
        )
    if problems:
        _log.warning("non-strict DA3 import from %s:\n  %s", where, "\n  ".join(problems))
    if skipped:
        _log.info("DA3 import from %s skipped groups %s", where, dict(skipped))

    target = placement.lookup(shardings, ("/".join(e.path) for e in entries), where)
    fallback = DA3(config).init(jax.random.key(0)) if missing else None
    params: dict = {}
    if progress:
        from tqdm import tqdm

        entries = tqdm(entries, desc="converting DA3 tensors", unit="tensor")
    for e in entries:
        leaf, key = _leaf(shapes, e.path), "/".join(e.path)
        if e.key in sd:
            host = _to_flax(e.kind, np.asarray(sd[e.key])).astype(leaf.dtype, copy=False)
        else:
            host = np.asarray(_leaf(fallback, e.path))
        sharding = None if target is None else target[key]
        _set(params, e.path, placement.put(host, sharding, key, where))
    return params


def _leaf(tree: Mapping, path: tuple[str, ...]) -> Any:
    for p in path:
        tree = tree[p]
    return tree


def _set(tree: dict, path: tuple[str, ...], value) -> None:
    for p in path[:-1]:
        tree = tree.setdefault(p, {})
    tree[path[-1]] = value


def load_da3(
    source: Any,
    *,
    config: str | DA3Config | None = None,
    ignore: Iterable[str] = DEFAULT_IGNORE,
    strict: bool = True,
    allow_pickle: bool = False,
    progress: bool = False,
    shardings: placement.Shardings = None,
    **overrides,
) -> tuple[dict, str]:
    """Loads DA3 weights from a file, directory, in-memory state dict or hub id.

    Args:
      source: ``model.safetensors`` / ``.pt`` / ``.pth`` path, a directory with one,
        a mapping of tensors (e.g. ``net.state_dict()``), or a hub id such as
        ``"depth-anything/DA3-GIANT"`` (needs internet or the hub cache).
      config: preset name or config; None = detected from the tensor shapes.
      ignore: named groups to skip (:data:`GROUPS`); default skips every group gam_jax
        does not implement. Pass ``ignore=()`` to require a backbone+head-only file.
      strict: see :func:`params_from_state_dict`.
      allow_pickle: allow ``torch.load`` to run pickle code (trusted files only).
      progress: tqdm bar over the tensors.
      shardings: each param's target sharding (see :func:`params_from_state_dict`).
      overrides: DA3Config fields, e.g. ``param_dtype="bfloat16"``.

    Returns:
      (params, config name).
    """
    raw, where = read_state_dict(source, allow_pickle=allow_pickle)
    sd, dropped = normalize_keys(raw)
    for why, n in dropped.items():
        _log.info("%s: dropped %d key(s) %s", where, n, why)
    name = detect_config(sd)
    if config is None:
        cfg = get_config(name, **overrides)
    elif isinstance(config, str):
        cfg = get_config(config, **overrides)
    else:
        cfg = config.replace(**overrides) if overrides else config
    if cfg.name in ("da3-small", "da3-base", "da3-large", "da3-giant") and cfg.name != name:
        raise ValueError(f"{where} holds a {name} network, but config {cfg.name!r} was asked")
    params = params_from_state_dict(
        sd, cfg, ignore=ignore, strict=strict, where=where, progress=progress, shardings=shardings
    )
    return params, name


# ---- export ----------------------------------------------------------------------------


def to_state_dict(params: Mapping, config: DA3Config, *, hub_layout: bool = False) -> StateDict:
    """DA3 params as a PyTorch-named numpy state dict.

    Args:
      hub_layout: keys get the ``model.`` prefix and the shared LayerNorm appears once
        (the hub ``model.safetensors`` layout); otherwise net-level keys with the four
        LayerNorm copies ``net.state_dict()`` has, loadable with ``load_state_dict``.
    """
    out: StateDict = {}
    for e in key_map(config):
        a = np.asarray(_leaf(params, e.path))
        out[e.key] = np.ascontiguousarray(_to_torch(e.kind, a))
    if not hub_layout:
        for lvl in range(1, _N_AUX):
            for suffix in ("weight", "bias"):
                out[_SHARED_LN.format(lvl) + suffix] = out[_SHARED_LN.format(0) + suffix]
        return out
    return {"model." + k: v for k, v in out.items()}


def to_torch_state_dict(params: Mapping, config: DA3Config, *, hub_layout: bool = False):
    """:func:`to_state_dict` as torch tensors (bfloat16 params stay bfloat16)."""
    import torch

    out = {}
    for k, a in to_state_dict(params, config, hub_layout=hub_layout).items():
        if a.dtype.name == "bfloat16":
            out[k] = torch.from_numpy(a.astype(np.float32)).to(torch.bfloat16)
        else:
            out[k] = torch.from_numpy(np.array(a))
    return out


def state_dict_numel(config: DA3Config) -> dict[str, int]:
    """Element count per top-level group (backbone, head) of the net's ``state_dict()``.

    The shared ray LayerNorm counts four times there (once per level it appears in);
    the unique parameter count of ``net.parameters()`` counts it once.
    """
    shapes = DA3(config).param_shapes()
    counts: Counter[str] = Counter()
    for e in key_map(config):
        copies = _N_AUX if e.key.startswith(_SHARED_LN.format(0)) else 1
        counts[e.key.split(".", 1)[0]] += int(np.prod(_leaf(shapes, e.path).shape)) * copies
    return dict(counts)
