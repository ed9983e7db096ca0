"""Batches of the Grain backend, with exact resume from Grain's iterator state.

:class:`GrainLoader` is :class:`gam_jax.data.loader.Loader` (same batches, same
``on_bad`` handling, same ``step`` / ``skipped`` / ``last_meta``) over a
:class:`~gam_jax.data.grain_pipeline.GrainPipeline`. Its :meth:`save` /
:meth:`restore` have the tf.data loader's interface, so the trainer's orbax
checkpoint item ``data`` (``gam_jax.train.checkpoints.LoaderHandler``) holds it the
same way, one directory per process. What it writes is Grain's iterator state (a
few integers: the pipeline is a function of the position in the stream), so an exact
resume costs nothing on any mesh and needs no deterministic mode; ``resume="reseed"``
works as for the tf.data loader.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
from pathlib import Path

from gam_jax.data import grain_pipeline
from gam_jax.data.grain_pipeline import GrainPipeline
from gam_jax.data.loader import Loader, reseed

STATE_FILE = "grain_state.json"


def _iterator(pipeline: GrainPipeline):
    import grain

    cfg = pipeline.cfg
    threads = grain.ReadOptions().num_threads if cfg.parallel == -1 else cfg.parallel
    # Grain wants at least one buffered element per reader thread.
    opts = grain.ReadOptions(
        num_threads=threads, prefetch_buffer_size=max(cfg.prefetch * cfg.batch_size, threads)
    )
    ds = pipeline.dataset.to_iter_dataset(opts)
    if cfg.grain_workers > 0:
        from absl import flags

        # Grain's worker processes read its absl flags; a trainer that does not run
        # absl.app has not parsed them: take their defaults.
        if not flags.FLAGS.is_parsed():
            flags.FLAGS.mark_as_parsed()
        ds = ds.mp_prefetch(grain.MultiprocessingOptions(num_workers=cfg.grain_workers))
    return iter(ds)


class GrainLoader(Loader):
    """Iterator of batches (numpy dicts, ``gam_jax/batch.py`` layout) from Grain."""

    def __init__(self, pipeline: GrainPipeline, *, batch_size: int | None = None):
        self.pipeline = pipeline
        self.cfg = pipeline.cfg
        self.batch_size = batch_size or self.cfg.batch_size
        self._it = _iterator(pipeline)
        self.step = 0
        self.skipped: collections.Counter[str] = collections.Counter()
        self.last_meta = None

    def _next_sample(self) -> dict:
        return next(self._it)

    def close(self) -> None:
        """Stops Grain's reader threads and worker processes (also done at exit)."""
        close = getattr(self._it, "close", None)
        if close is not None:
            close()

    def save(self, path: str | Path) -> None:
        """Writes Grain's iterator state and the loader's counters to ``path``."""
        path = Path(path)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        (tmp / STATE_FILE).write_text(json.dumps(self._it.get_state()) + "\n")
        state = {
            "step": self.step,
            "skipped": dict(self.skipped),
            "seed": self.pipeline.seed,
            "backend": "grain",
        }
        (tmp / "loader.json").write_text(json.dumps(state) + "\n")
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)

    def restore(self, path: str | Path) -> None:
        """Continues from a :meth:`save` of a loader built with the same config."""
        path = Path(path)
        state_file, it_file = path / "loader.json", path / STATE_FILE
        if not state_file.is_file() or not it_file.is_file():
            raise FileNotFoundError(
                f"no grain loader checkpoint in {path} (needs loader.json and {STATE_FILE}; a "
                "checkpoint of the tf.data backend cannot resume the grain backend)"
            )
        state = json.loads(state_file.read_text())
        if state["seed"] != self.pipeline.seed:
            raise ValueError(
                f"{path}: saved with seed {state['seed']}, this loader has {self.pipeline.seed}"
            )
        self._it.set_state(json.loads(it_file.read_text()))
        self.step = int(state["step"])
        self.skipped = collections.Counter(state["skipped"])


def loader_for_step(
    cfg, step: int = 0, *, process_index: int = 0, process_count: int = 1, **kw
) -> GrainLoader:
    """As :func:`gam_jax.data.loader.loader_for_step`, for the grain backend."""
    seed = cfg.seed if step == 0 else reseed(cfg.seed, step, process_index)
    loader = GrainLoader(
        grain_pipeline.build(
            cfg, process_index=process_index, process_count=process_count, seed=seed, **kw
        )
    )
    loader.step = step
    return loader
