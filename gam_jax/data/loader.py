"""Batches of canonical samples as numpy dicts, with bad-input handling and resume.

``Loader`` pulls single samples from a :class:`~gam_jax.data.pipeline.Pipeline`,
stacks ``batch_size`` of them, and handles samples the pipeline flagged:
``on_bad="error"`` raises :class:`DataError` naming dataset, episode and key;
``on_bad="skip"`` drops the sample, counts it (``loader.skipped``) and logs it.
An unreadable TFRecord shard raises :class:`DataError` naming dataset, file and byte
offset; ``skip_corrupt=True`` leaves out the rest of it with one warning per file.

Resume, two modes (``DataConfig.resume``):

* ``"exact"`` (use with ``deterministic=True``): :meth:`Loader.save` writes a
  ``tf.train.Checkpoint`` of the iterator -- prefetch and shuffle buffers included, so
  its size is about ``shuffle_buffer`` encoded samples (tens of GB at OXE scale with a
  large buffer) -- and :meth:`Loader.restore` continues bit-identically.
* ``"reseed"``: nothing but the step is saved; :func:`loader_for_step` rebuilds the
  pipeline with a seed derived from (seed, step, process). Cheap and suited to large
  runs; the sample order after the restart differs from an uninterrupted run, and
  samples already seen in the interrupted epoch can come again.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np

from gam_jax.data import rlds
from gam_jax.data.errors import DataError
from gam_jax.data.pipeline import META_KEYS, Pipeline, build, derive_seed
from gam_jax.data.tf_setup import tf

log = logging.getLogger(__name__)
_MAX_SKIPPED_ERRORS = 1000


@dataclasses.dataclass
class BatchMeta:
    """Where each sample of a batch came from."""

    dataset: list[str]
    episode: list[str]
    frame: np.ndarray  # (B,) current anchor step


class Loader:
    """Iterator of batches (dicts of numpy arrays in the ``gam_jax/batch.py`` layout)."""

    def __init__(self, pipeline: Pipeline, *, batch_size: int | None = None):
        self.pipeline = pipeline
        self.cfg = pipeline.cfg
        self.batch_size = batch_size or self.cfg.batch_size
        self._it = iter(pipeline.dataset)
        self._shards = rlds.ShardErrors(
            [s.opened for s in pipeline.sources], self.cfg.mixture.split, skip=self.cfg.skip_corrupt
        )
        self.step = 0
        self.skipped: collections.Counter[str] = collections.Counter()
        self.last_meta: BatchMeta | None = None

    @property
    def names(self) -> list[str]:
        return self.pipeline.names

    def __iter__(self):
        return self

    def _next_sample(self) -> dict:
        t = tf()
        for _ in range(_MAX_SKIPPED_ERRORS):
            try:
                s = next(self._it)
                break
            except self._shards.errors() as e:
                self._shards.handle(e)  # a DataError naming the shard, or (skip) read on
            except t.errors.InvalidArgumentError as e:
                # Checks run before every decode, so this is input the checks did not catch.
                raise DataError(
                    f"TensorFlow failed on the input ({e.message.splitlines()[0]}); datasets "
                    f"of this mixture: {self.names}"
                ) from None
        else:  # an endless stream of nothing but unreadable shards
            raise DataError(
                f"{_MAX_SKIPPED_ERRORS} corrupt-shard errors in a row and no sample; datasets "
                f"of this mixture: {self.names}, corrupt shards: "
                f"{sorted(str(f) for _, f in self._shards.found.values())}"
            )
        return {k: v.numpy() for k, v in s.items()}

    def _bad(self, s: dict) -> bool:
        problem = s["_problem"].decode()
        if not problem:
            return False
        name = self.names[int(s["dataset_id"])]
        err = DataError(
            problem,
            dataset=name,
            episode=s["_episode"].decode(),
            key=s["_problem_key"].decode() or None,
        )
        if self.cfg.on_bad == "error":
            raise err
        self.skipped[name] += 1
        log.warning("skipped sample (%d so far from %s): %s", self.skipped[name], name, err)
        return True

    def __next__(self) -> dict[str, np.ndarray]:
        rows: list[dict] = []
        while len(rows) < self.batch_size:
            try:
                s = self._next_sample()
            except StopIteration:
                if not rows:  # a finite (evaluation) stream ends with a partial batch
                    raise
                break
            if not self._bad(s):
                rows.append(s)
        self.step += 1
        self.last_meta = BatchMeta(
            dataset=[self.names[int(r["dataset_id"])] for r in rows],
            episode=[r["_episode"].decode() for r in rows],
            frame=np.array([r["_frame"] for r in rows]),
        )
        out = {k: np.stack([r[k] for r in rows]) for k in rows[0] if k not in META_KEYS}
        out["language"] = np.array([r["language"] for r in rows], dtype=object)  # UTF-8 bytes
        return out

    # --- resume -------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Writes the exact iterator state to directory ``path`` (atomically)."""
        if self.cfg.resume != "exact":
            raise ValueError(
                "Loader.save needs DataConfig.resume='exact'; reseed mode saves the step only"
            )
        if not self.cfg.deterministic:
            log.warning(
                "saving the iterator of a non-deterministic pipeline: it restores its buffers, "
                "but the batches after restore differ from an uninterrupted run "
                "(DataConfig.deterministic=True makes them identical)"
            )
        path = Path(path)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        tf().train.Checkpoint(iterator=self._it).write(str(tmp / "iterator"))
        state = {"step": self.step, "skipped": dict(self.skipped), "seed": self.pipeline.seed}
        (tmp / "loader.json").write_text(json.dumps(state) + "\n")
        if path.exists():
            shutil.rmtree(path)
        tmp.rename(path)

    def restore(self, path: str | Path) -> None:
        """Continues from a :meth:`save` of a loader built with the same config."""
        path = Path(path)
        state_file = path / "loader.json"
        if not state_file.is_file():
            raise FileNotFoundError(f"no loader checkpoint in {path} (missing loader.json)")
        state = json.loads(state_file.read_text())
        if state["seed"] != self.pipeline.seed:
            raise ValueError(
                f"{path}: saved with seed {state['seed']}, this loader has {self.pipeline.seed}"
            )
        tf().train.Checkpoint(iterator=self._it).read(str(path / "iterator")).assert_consumed()
        self.step = int(state["step"])
        self.skipped = collections.Counter(state["skipped"])


def reseed(seed: int, step: int, process_index: int) -> int:
    """The seed a re-seeded restart at ``step`` uses."""
    return derive_seed(seed, "reseed", step, process_index)


def at_step(loader_cls, build_fn, cfg, step: int, *, process_index: int, process_count: int, **kw):
    """``loader_cls(build_fn(cfg, ...))`` for a (re)start at ``step``, any backend: the
    plain seed at 0, a derived one after (:func:`reseed`)."""
    seed = cfg.seed if step == 0 else reseed(cfg.seed, step, process_index)
    loader = loader_cls(
        build_fn(cfg, process_index=process_index, process_count=process_count, seed=seed, **kw)
    )
    loader.step = step
    return loader


def loader_for_step(
    cfg, step: int = 0, *, process_index: int = 0, process_count: int = 1, **kw
) -> Loader:
    """A loader for a (re)start at ``step``: the plain seed at 0, a derived one after."""
    return at_step(
        Loader, build, cfg, step, process_index=process_index, process_count=process_count, **kw
    )
