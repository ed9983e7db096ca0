"""The train step compiled in a thread while the data gets ready.

On a GPU the first step's compile and the loader's start-up are both minutes of host work
and need nothing of each other: the first hour's device backend decodes 4.7 GB of frames in
~70 s, the step compiles in ~100 s (bench/NOTES.md, 2026-12-24). The compile needs only the
batch's shapes, which follow from the config, so it starts before the loader and the first
step runs the executable it made. If the loader's first batch is not the predicted one (a
dataset without depth, an augmentation keyed differently), the trainer says so and falls
back to the jit's own compile: the prediction costs CPU time, never a wrong program.
"""

from __future__ import annotations

import logging
import threading
import time

import jax
import numpy as np

from gam_jax.models.gam.synthetic import random_batch
from gam_jax.train.config import TrainConfig
from gam_jax.train.step import model_batch

log = logging.getLogger(__name__)


def predicted_batch(cfg: TrainConfig, language, sharding) -> dict:
    """The train step's batch as ShapeDtypeStructs on ``sharding``: the model-stage keys
    of :func:`gam_jax.models.gam.synthetic.random_batch` at the global batch size (depth
    included where the depth loss is on), the on-device augmentation's draws when the data
    carries them, and the instruction embeddings ``language`` makes (or none)."""
    rlds = cfg.source == "rlds"
    history = cfg.data.window.H if rlds else cfg.model.history
    host = model_batch(random_batch(cfg.model, 1, history=history), cfg.model)
    host.pop("language_emb", None)
    host.pop("language_mask", None)
    if rlds and cfg.data.augment.on_device:  # gam_jax.data.jit_augment's draws
        host["aug_angle"] = np.zeros((1,), np.float32)
        host["aug_jitter"] = np.zeros((1, history + 1, cfg.model.views, 4), np.float32)
    if language is not None:
        host["language_emb"], host["language_mask"] = language([b"x"])

    def spec(x):
        x = np.asarray(x)
        return jax.ShapeDtypeStruct((cfg.batch_size, *x.shape[1:]), x.dtype, sharding=sharding)

    return {k: spec(v) for k, v in host.items()}


def signature(batch) -> dict:
    """``{key: (shape, dtype)}`` of a batch or of :func:`predicted_batch`."""
    return {k: (tuple(v.shape), np.dtype(v.dtype).name) for k, v in batch.items()}


class Precompiled:
    """``step_fn`` (a jitted ``(state, batch)`` function: the train step, the held-out
    loss) lowered and compiled for ``(state_spec, batch_spec)`` in a daemon thread from
    construction on; ``name`` says which in the log.

    ``executable(batch)`` waits for it and returns the compiled function if ``batch`` has
    the predicted keys, shapes and dtypes, else None (with the reason logged).
    """

    def __init__(self, step_fn, state_spec, batch_spec: dict, name: str = "the train step"):
        self.batch_spec, self.name = batch_spec, name
        self.seconds: float | None = None
        self._compiled = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(
            target=self._run, args=(step_fn, state_spec), name="precompile", daemon=True
        )
        self._thread.start()

    def _run(self, step_fn, state_spec) -> None:
        t0 = time.perf_counter()
        try:
            self._compiled = step_fn.lower(state_spec, self.batch_spec).compile()
        except Exception as e:  # reported by executable(); the jit compiles instead
            self._error = e
        self.seconds = time.perf_counter() - t0

    def executable(self, batch: dict):
        """The compiled step for ``batch``, or None when it does not fit (see the log)."""
        self._thread.join()
        if self._compiled is None:
            log.warning(
                "%s: the early compile failed (%r); compiling it now", self.name, self._error
            )
            return None
        want, got = signature(self.batch_spec), signature(batch)
        if want != got:
            diff = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
            log.info(
                "the first batch is not the predicted one (%s); compiling %s for it",
                ", ".join(f"{k}: {got.get(k)} vs predicted {want.get(k)}" for k in diff),
                self.name,
            )
            return None
        return self._compiled
