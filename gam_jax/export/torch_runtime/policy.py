"""The rollout policy in PyTorch: ``reset(language)``, then ``act(images, proprio)``.

Mirrors ``gam_jax.policy.Policy``: the predictor sees the last ``min(t + 1, H)`` steps
placed at steps ``0 .. n-1``; while the window fills, each step runs the predictor on the
new step block only, against the cached language K/V and the cached K/V of the earlier
steps; once it slides, the predictor re-runs over the window (language still cached,
shallow tokens of past frames cached). The DA3 deep blocks run over the window's slots;
the action executed is the refine-path chunk of the newest step, denormalised.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from .model import GAM, load_model
from .normalization import Normalizer
from .predictor import Language, concat_kv


class ObservationError(ValueError):
    """An observation field has the wrong shape, dtype or values."""


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class TorchPolicy:
    """A GAM policy over N environments (no JAX, no gam_jax needed).

    Args:
      model: the network (:func:`load_model`).
      action_stats, proprio_stats: the training normalisation; proprio None = the
        caller passes normalised proprio.
      num_envs: N, environments stepped together.
      history: context window H; None = the model's.
      max_abs_proprio: observations with a larger |proprio| entry are rejected.
      deep_causal_mask: step-causal global attention in the deep blocks; None = the
        model config's (gam_jax ``PolicyConfig.deep_causal_mask``).
    """

    def __init__(
        self,
        model: GAM,
        action_stats: Normalizer,
        proprio_stats: Normalizer | None = None,
        *,
        num_envs: int = 1,
        history: int | None = None,
        max_abs_proprio: float = 1e3,
        deep_causal_mask: bool | None = None,
    ):
        self.model = model.eval()
        self.spec = s = model.spec
        if action_stats.dim != s.action_dim:
            raise ValueError(f"action stats have {action_stats.dim} dims, model {s.action_dim}")
        if proprio_stats is not None and proprio_stats.dim != s.proprio_dim:
            raise ValueError(f"proprio stats have {proprio_stats.dim} dims, model {s.proprio_dim}")
        if not isinstance(num_envs, int) or num_envs <= 0:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        self.action_stats, self.proprio_stats = action_stats, proprio_stats
        self.num_envs = num_envs
        self.history = int(history or s.history)
        self.max_abs_proprio = float(max_abs_proprio)
        self.deep_causal_mask = s.deep_causal_mask if deep_causal_mask is None else deep_causal_mask
        self.device = next(model.parameters()).device
        self._state: dict | None = None
        self._features = None
        self.last_actions_normalized: np.ndarray | None = None

    # ------------------------------------------------------------------ episode
    @property
    def t(self) -> int:
        """Steps taken since the last reset."""
        if self._state is None:
            raise RuntimeError("TorchPolicy.reset(...) must be called before act()")
        return self._state["t"]

    @torch.inference_mode()
    def reset(self, language_emb=None, language_mask=None) -> None:
        """Starts an episode in every environment.

        Args:
          language_emb: T5 encoder states of the instructions, (N, L, E) or (L, E) for
            all environments (``T5EncoderModel(...).last_hidden_state`` of the tokens
            padded to L); None for a model without language.
          language_mask: (N, L) or (L,) bool, the tokenizer's attention mask.
        """
        c = self.spec.predictor
        n = self.num_envs
        language = Language(prefix=None, cross=None)
        if c.use_language:
            if language_emb is None or language_mask is None:
                raise ValueError(
                    "reset() needs language_emb (N, L, E) and language_mask (N, L): the "
                    "model uses language"
                )
            emb = torch.as_tensor(_np(language_emb), dtype=torch.float32)
            mask = torch.as_tensor(_np(language_mask)).bool()
            if emb.dim() == 2:
                emb, mask = emb.expand(n, -1, -1), mask.expand(n, -1)
            want = (n, c.language_len, c.language_dim)
            if tuple(emb.shape) != want or tuple(mask.shape) != want[:2]:
                raise ValueError(
                    f"language_emb {tuple(emb.shape)} / language_mask {tuple(mask.shape)}, "
                    f"expected {want} / {want[:2]}"
                )
            language = self.model.predictor.language_state(
                emb.to(self.device), mask.to(self.device)
            )
        s, h, dev = self.spec, self.history, self.device
        tok = (n, h, s.views, s.tokens_per_view, s.backbone.width)
        self._state = {
            "t": 0,
            "tokens": torch.zeros(tok, device=dev),
            "proprio": torch.zeros(n, h, s.proprio_dim, device=dev),
            "prev": torch.zeros(n, h, s.chunk, s.action_dim, device=dev),
            "view": torch.zeros(n, h, s.views, dtype=torch.bool, device=dev),
            "pred_tokens": torch.zeros(tok, device=dev),
            "pred_action": torch.zeros(n, h, s.views, s.backbone.width, device=dev),
            "last_action": torch.zeros(n, s.chunk, s.action_dim, device=dev),
            "language": language,
            "cache": None,  # KV of the filled steps while the window fills
        }
        self._features = None
        self.last_actions_normalized = None

    # --------------------------------------------------------------- validation
    def validate(self, images, proprio, view_mask=None):
        """Checks an observation; returns (images uint8, proprio float32, view_mask bool)."""
        s, n = self.spec, self.num_envs
        images = _np(images)
        want = (n, s.views, s.image_size, s.image_size, 3)
        if images.shape != want:
            raise ObservationError(f"images have shape {images.shape}, expected {want}")
        if images.dtype != np.uint8:
            raise ObservationError(f"images have dtype {images.dtype}, expected uint8 (0..255)")
        proprio = _np(proprio)
        if proprio.shape != (n, s.proprio_dim) or not np.issubdtype(proprio.dtype, np.floating):
            raise ObservationError(
                f"proprio has shape {proprio.shape} dtype {proprio.dtype}, expected float "
                f"{(n, s.proprio_dim)}"
            )
        bad = ~np.isfinite(proprio) | (np.abs(proprio) > self.max_abs_proprio)
        if bad.any():
            envs = np.flatnonzero(bad.any(axis=1)).tolist()
            raise ObservationError(
                f"proprio is non-finite or exceeds |x| <= {self.max_abs_proprio} in env(s) "
                f"{envs}; env {envs[0]}: {proprio[envs[0]].tolist()}"
            )
        if view_mask is None:
            view_mask = np.ones((n, s.views), bool)
        view_mask = _np(view_mask)
        if view_mask.shape != (n, s.views) or view_mask.dtype != np.bool_:
            raise ObservationError(
                f"view_mask has shape {view_mask.shape} dtype {view_mask.dtype}, expected "
                f"bool {(n, s.views)}"
            )
        if not view_mask.any(axis=1).all():
            envs = np.flatnonzero(~view_mask.any(axis=1)).tolist()
            raise ObservationError(f"view_mask has no valid view in env(s) {envs}")
        return images, proprio.astype(np.float32), view_mask

    # --------------------------------------------------------------------- step
    def _predict(self, first_step, cache, tokens, proprio, prev, view):
        n, s = tokens.shape[:2]
        ones = torch.ones(n, s, dtype=torch.bool, device=self.device)
        return self.model.predictor.forward_steps(
            tokens, proprio, prev, ones, view, self._state["language"], first_step, cache
        )

    def _grow(self, z, proprio, view):
        st = self._state
        t = st["t"]
        prev = st["last_action"]
        out, kv = self._predict(
            t, st["cache"], z[:, None], proprio[:, None], prev[:, None], view[:, None]
        )
        st["cache"] = concat_kv([st["cache"], kv])
        for key, value in (
            ("tokens", z), ("proprio", proprio), ("prev", prev), ("view", view),
            ("pred_tokens", out["next_tokens"][:, 0]),
            ("pred_action", out["action_tokens"][:, 0]),
        ):  # fmt: skip
            st[key][:, t] = value

    def _slide(self, z, proprio, view):
        st = self._state
        push = lambda x, v: torch.cat([x[:, 1:], v[:, None].to(x.dtype)], dim=1)
        st["tokens"] = push(st["tokens"], z)
        st["proprio"] = push(st["proprio"], proprio)
        st["prev"] = push(st["prev"], st["last_action"])
        st["view"] = push(st["view"], view)
        out, _ = self._predict(0, None, st["tokens"], st["proprio"], st["prev"], st["view"])
        st["pred_tokens"], st["pred_action"] = out["next_tokens"], out["action_tokens"]

    @torch.inference_mode()
    def act(self, images, proprio=None, view_mask=None) -> np.ndarray:
        """One control step.

        Args:
          images: (N, V, S, S, 3) uint8 (view 0 external, view 1 wrist), or an
            observation dict ``{"images", "proprio"[, "view_mask"]}`` as
            ``gam_jax.policy.Policy.act`` takes.
          proprio: (N, P) raw proprio (normalised here with the exported stats).
          view_mask: optional (N, V) bool, False for a missing camera.

        Returns:
          (N, C, A) float32 denormalised action chunk.
        """
        if self._state is None:
            raise RuntimeError("TorchPolicy.reset(...) must be called before act()")
        if isinstance(images, Mapping):
            obs = images
            unknown = sorted(set(obs) - {"images", "proprio", "view_mask"})
            if unknown or "images" not in obs or "proprio" not in obs:
                raise ObservationError(
                    f"observation keys {sorted(obs)}; expected images, proprio[, view_mask]"
                )
            images, proprio, view_mask = obs["images"], obs["proprio"], obs.get("view_mask")
        images, proprio, view_mask = self.validate(images, proprio, view_mask)
        if self.proprio_stats is not None:
            proprio = self.proprio_stats.normalize(proprio)
        st, m, dev = self._state, self.model, self.device
        spec, h = self.spec, self.history
        z = m.da3.shallow(torch.from_numpy(images).to(dev)).float()  # (N, V, 1 + P, D)
        proprio_t = torch.from_numpy(proprio).to(dev)
        view = torch.from_numpy(view_mask).to(dev)
        t = st["t"]
        if t < h:
            self._grow(z, proprio_t, view)
        else:
            self._slide(z, proprio_t, view)
        slot = min(t, h - 1)
        s = slot + 1  # filled slots: later ones are empty and would be masked out
        n, v = self.num_envs, spec.views
        views = st["view"][:, :s]
        slot_valid = views.reshape(n, s * v)
        ref_slot = slot_valid.to(torch.int8).argmax(dim=1)
        step_ids = torch.arange(s, device=dev).repeat_interleave(v)
        normed, feats = m.da3.deep(
            st["pred_tokens"][:, :s].reshape(n, s * v, *st["pred_tokens"].shape[3:]),
            st["pred_action"][:, :s].reshape(n, s * v, 1, -1),
            (spec.image_size, spec.image_size),
            step_ids=step_ids if self.deep_causal_mask else None,
            slot_valid=slot_valid,
            ref_slot=ref_slot,
        )
        refined = normed[:, :, 1].float() * slot_valid[..., None]
        newest = refined.reshape(n, s, v, -1)[:, slot]
        actions = m.action_head(newest[:, None], views[:, slot][:, None])[:, 0]
        self._features = [f.reshape(n, s, v, *f.shape[2:])[:, slot] for f in feats]
        st["last_action"] = actions
        st["t"] = t + 1
        norm = actions.cpu().numpy()
        self.last_actions_normalized = norm
        return self.action_stats.denormalize(norm)

    @torch.inference_mode()
    def depth(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth and confidence (N, V, S, S) float32 of the newest predicted frame.

        The frozen DPT head on the deep features of the last :meth:`act`'s newest step
        (the depth GAM predicts for the next frame, in the training's scene scale).
        """
        if self._features is None:
            raise RuntimeError("depth() needs a previous act()")
        hw = (self.spec.image_size,) * 2
        depth, conf = self.model.da3.depth_head(self._features, hw)
        return depth.cpu().numpy(), conf.cpu().numpy()


def load(
    directory: str | Path,
    num_envs: int = 1,
    *,
    history: int | None = None,
    device: str | torch.device = "cpu",
    dtype=torch.float32,
    max_abs_proprio: float = 1e3,
    deep_causal_mask: bool | None = None,
    verify: bool = True,
) -> TorchPolicy:
    """A ready :class:`TorchPolicy` from a ``launch/export.py --format torch`` directory;
    its files are checked against the sha256 in ``manifest.json`` unless ``verify=False``."""
    model, _, stats = load_model(directory, device=device, dtype=dtype, verify=verify)
    where = str(Path(directory) / "normalization.json")
    if "action" not in stats:
        raise ValueError(f"{where}: missing 'action' stats (keys {sorted(stats)})")
    action = Normalizer.from_dict(stats["action"], f"{where}: action")
    proprio = stats.get("proprio")
    proprio = None if proprio is None else Normalizer.from_dict(proprio, f"{where}: proprio")
    return TorchPolicy(
        model, action, proprio, num_envs=num_envs, history=history,
        max_abs_proprio=max_abs_proprio, deep_causal_mask=deep_causal_mask,
    )  # fmt: skip
