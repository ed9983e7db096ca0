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
import signal
import threading
import time
from pathlib import Path

from gam_jax.data import grain_pipeline
from gam_jax.data.grain_pipeline import GrainPipeline
from gam_jax.data.loader import Loader, at_step

STATE_FILE = "grain_state.json"
# Arrays smaller than this travel pickled in the queue message rather than in a shared-memory
# block of their own (Grain's default, 0, makes a block of every array: creating, mapping
# and unlinking ~15 per sample was most of the loading process's cost per sample).
MIN_SHM_BYTES = 64 << 10
_PARENT_POLL_S = 1.0


def group_size(cfg) -> int:
    """Samples per element of the Grain stream: ``cfg.grain_group`` with worker processes
    (one transfer each), 1 in-process (nothing to transfer)."""
    return cfg.grain_group if cfg.grain_workers > 0 else 1


def _exit_with_parent(ppid: int) -> None:
    while os.getppid() == ppid:
        time.sleep(_PARENT_POLL_S)
    os._exit(0)


def _worker_init(index: int, count: int) -> None:
    """Runs first in each Grain worker process.

    A SIGTERM (or Ctrl-C's SIGINT) to the process group reaches the workers too; the
    trainer's handler answers it by saving a checkpoint, which needs the loader to go on
    delivering batches until the current step is done. So the workers ignore both, and
    go when the loading process stops them (``close``, or Grain's exit hook) -- or, as
    they no longer die with the group, when it is gone (a SIGKILL): a thread watches
    the parent.
    """
    del index, count
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()


def _iterator(pipeline: GrainPipeline):
    """Grain's iterator of groups (:func:`grain_pipeline.stack_samples`) of
    :func:`group_size` consecutive samples: the stream of samples is the same for any
    group size and worker count (a worker takes every ``grain_workers``-th group, and
    ``mp_prefetch`` interleaves them back in order)."""
    import grain

    cfg = pipeline.cfg
    g = group_size(cfg)
    threads = grain.ReadOptions().num_threads if cfg.parallel == -1 else cfg.parallel
    # Grain wants at least one buffered element per reader thread.
    opts = grain.ReadOptions(
        num_threads=threads,
        prefetch_buffer_size=max(-(-cfg.prefetch * cfg.batch_size // g), threads),
    )
    ds = grain_pipeline.grouped(pipeline.dataset, g).to_iter_dataset(opts)
    if cfg.grain_workers > 0:
        from absl import flags

        # Grain's worker processes read its absl flags; a trainer that does not run
        # absl.app has not parsed them: take their defaults.
        if not flags.FLAGS.is_parsed():
            flags.FLAGS.mark_as_parsed()
        ds = grain.experimental.WithOptionsIterDataset(
            ds, grain.experimental.DatasetOptions(min_shm_size=MIN_SHM_BYTES)
        )
        ds = ds.mp_prefetch(
            grain.MultiprocessingOptions(num_workers=cfg.grain_workers),
            worker_init_fn=_worker_init,
        )
    return iter(ds)


class GrainLoader(Loader):
    """Iterator of batches (numpy dicts, ``gam_jax/batch.py`` layout) from Grain.

    Grain's stream is of groups of samples (:func:`_iterator`); the loader hands them
    out one at a time and keeps, for :meth:`save`, Grain's state before the current
    group and how many of its samples were taken.
    """

    def __init__(self, pipeline: GrainPipeline, *, batch_size: int | None = None):
        self.pipeline = pipeline
        self.cfg = pipeline.cfg
        self.batch_size = batch_size or self.cfg.batch_size
        self.group = group_size(self.cfg)
        self._it = _iterator(pipeline)
        self._pending: collections.deque = collections.deque()
        self._group_state = None  # Grain's state before the current group
        self._taken = 0  # samples of the current group handed out
        self.step = 0
        self.skipped: collections.Counter[str] = collections.Counter()
        self.last_meta = None

    def _next_group(self) -> None:
        state = self._it.get_state()
        self._pending = collections.deque(grain_pipeline.unstack_samples(next(self._it)))
        self._group_state, self._taken = state, 0

    def _next_sample(self) -> dict:
        if not self._pending:
            self._next_group()
        self._taken += 1
        return self._pending.popleft()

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
        # Mid-group: the state before the group, and how many of its samples to drop.
        mid = bool(self._pending)
        it_state = self._group_state if mid else self._it.get_state()
        (tmp / STATE_FILE).write_text(json.dumps(it_state) + "\n")
        state = {
            "step": self.step,
            "group_size": self.group,
            "group_offset": self._taken if mid else 0,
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
        # Grain's state counts groups: it means other samples under another group size.
        saved_group = int(state.get("group_size", 1))
        if saved_group != self.group:
            raise ValueError(
                f"{path}: saved with {saved_group} samples per Grain element, this loader "
                f"has {self.group} (DataConfig.grain_group / grain_workers: set them as "
                "when it was saved, or resume='reseed')"
            )
        self._it.set_state(json.loads(it_file.read_text()))
        self._pending.clear()
        self._group_state, self._taken = None, 0
        offset = int(state.get("group_offset", 0))
        if offset:
            self._next_group()
            for _ in range(offset):
                self._next_sample()
        self.step = int(state["step"])
        self.skipped = collections.Counter(state["skipped"])


def loader_for_step(
    cfg, step: int = 0, *, process_index: int = 0, process_count: int = 1, **kw
) -> GrainLoader:
    """As :func:`gam_jax.data.loader.loader_for_step`, for the grain backend."""
    return at_step(
        GrainLoader,
        grain_pipeline.build,
        cfg,
        step,
        process_index=process_index,
        process_count=process_count,
        **kw,
    )
