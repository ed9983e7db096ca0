"""orbax checkpoints of the training state, with the data iterator and the run metadata.

One step directory ``WORKDIR/checkpoints/<step>/`` holds three items, committed together
(orbax writes into a temporary directory and renames it when every item is finished):

* ``state``: the :class:`~gam_jax.train.state.TrainState` (params, frozen params,
  optimizer state, step, RNG), restored straight into the target shardings, so a run
  continues on another mesh (8 devices -> 2) unchanged;
* ``meta``: JSON with the full config, the normalisation statistics of every dataset,
  the step and the data-resume information;
* ``data``: the exact tf.data iterator of every process (``DataConfig.resume='exact'``);
  in ``reseed`` mode nothing (the pipeline is rebuilt from (seed, step, process)).

:meth:`Checkpoints.restore_latest` walks the complete checkpoints newest first and skips
one that fails to restore (truncated or corrupt files), with one warning naming its
directory and the array that failed. The skipped checkpoint is moved to
``WORKDIR/checkpoints/unrestorable/STEP.TIME`` for inspection; only the newest
:data:`KEEP_UNRESTORABLE` of those are kept.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import os
import re
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

from gam_jax.train.config import CheckpointConfig
from gam_jax.utils.cli import UserError

log = logging.getLogger(__name__)
UNRESTORABLE = "unrestorable"  # where checkpoints that fail to restore are set aside
KEEP_UNRESTORABLE = 2  # how many of them are kept (the newest)


# Room kept free beyond a write's own bytes (metadata, the temporary directory's rename).
SPACE_MARGIN = 256 << 20


class DiskSpaceError(UserError):
    """Too little free space for a checkpoint or policy directory: the user frees space or
    keeps fewer checkpoints (seen on a GPU machine's 64 GB disk: orbax failed mid-write
    with a 200-line RESOURCE_EXHAUSTED traceback at the fourth gam-giant checkpoint)."""


def tree_bytes(tree, itemsize: int | None = None) -> int:
    """Bytes of ``tree``'s array leaves from their shapes and dtypes (arrays or
    ShapeDtypeStructs; global sizes: a checkpoint on a shared file system holds them all);
    ``itemsize`` overrides the dtype's (4: as float32, a policy directory's params)."""
    import numpy as np

    return sum(
        int(np.prod(x.shape)) * (itemsize or np.dtype(x.dtype).itemsize)
        for x in jax.tree_util.tree_leaves(tree)
        if hasattr(x, "shape") and hasattr(x, "dtype")
    )


def _gb(n: float) -> str:
    return f"{n / 1e9:.1f} GB"


def _free_bytes(directory: Path) -> int:
    """Free bytes of the file system ``directory`` is (or will be) on: its nearest existing
    parent's."""
    d = directory
    while not d.exists() and d != d.parent:
        d = d.parent
    return shutil.disk_usage(d).free


def space_warning(directory: str | Path, cfg: CheckpointConfig, target) -> str | None:
    """A warning when ``directory``'s free space cannot hold what the run keeps at its
    peak: ``keep`` checkpoints and one being written, and as many fp32 policy directories
    when ``cfg.policy`` (``target``: the TrainState, abstract or real). None when it fits."""
    state = tree_bytes(target)
    policy = tree_bytes((target.params, target.frozen), itemsize=4) if cfg.policy else 0
    need = (cfg.keep + 1) * (state + policy)
    free = _free_bytes(Path(directory))
    if need <= free:
        return None
    each = f"{_gb(state)} a checkpoint" + (f" + {_gb(policy)} a policy directory" if policy else "")
    return (
        f"{directory} has {_gb(free)} free, but keeping {cfg.keep} checkpoints (+1 being written) "
        f"needs about {_gb(need)} ({each}): the run will stop at the checkpoint that does not "
        "fit; lower --checkpoint.keep or free space"
    )


def check_space(directory: str | Path, need: int, what: str, hint: str = "") -> None:
    """Raises :class:`DiskSpaceError` unless ``directory``'s file system has ``need`` bytes
    (+ :data:`SPACE_MARGIN`) free: before a write starts, not when it fails half-way."""
    free = _free_bytes(Path(directory))
    if free < need + SPACE_MARGIN:
        raise DiskSpaceError(
            f"{what} needs about {_gb(need)} in {directory}, {_gb(free)} free there: free "
            f"space{hint}"
        )


class LoaderHandler(ocp.CheckpointHandler):
    """Saves / restores a :class:`gam_jax.data.loader.Loader` (one directory per process)."""

    def save(self, directory, args: LoaderSave):
        args.loader.save(Path(directory) / f"process_{jax.process_index()}")

    def restore(self, directory, args: LoaderRestore | None = None):
        if args is not None:
            args.loader.restore(Path(directory) / f"process_{jax.process_index()}")
        return None

    def metadata(self, directory):
        return None

    def finalize(self, directory):
        pass

    def close(self):
        pass


@ocp.args.register_with_handler(LoaderHandler, for_save=True)
@dataclasses.dataclass
class LoaderSave(ocp.args.CheckpointArgs):
    loader: Any


@ocp.args.register_with_handler(LoaderHandler, for_restore=True)
@dataclasses.dataclass
class LoaderRestore(ocp.args.CheckpointArgs):
    loader: Any


class Checkpoints:
    """The checkpoints of one run directory."""

    def __init__(self, workdir: str | Path, cfg: CheckpointConfig, *, with_data: bool):
        self.directory = Path(workdir).expanduser().resolve() / "checkpoints"
        self.cfg = cfg
        self.with_data = with_data
        options = ocp.CheckpointManagerOptions(
            max_to_keep=cfg.keep,
            keep_period=cfg.keep_period or None,
            enable_async_checkpointing=cfg.async_save,
            create=True,
            cleanup_tmp_directories=True,
        )
        items = ("state", "meta", "data") if with_data else ("state", "meta")
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=items)

    # ------------------------------------------------------------------------- save
    def save(self, step: int, state, meta: dict, loader=None) -> None:
        """Starts saving ``state`` (async if configured); errors of an earlier async save
        are raised here."""
        self.manager.check_for_errors()
        check_space(
            self.directory,
            tree_bytes(state),
            f"checkpoint {step}",
            f" or keep fewer checkpoints (--checkpoint.keep, now {self.cfg.keep})",
        )
        items = {"state": ocp.args.StandardSave(state), "meta": ocp.args.JsonSave(meta)}
        if self.with_data:
            if loader is None:
                raise ValueError("Checkpoints(with_data=True).save needs the loader")
            items["data"] = LoaderSave(loader)
        self.manager.save(step, args=ocp.args.Composite(**items), force=True)

    def wait(self) -> None:
        """Blocks until pending saves are committed; raises their errors."""
        self.manager.wait_until_finished()
        self.manager.check_for_errors()

    def step_dir(self, step: int) -> Path:
        return self.directory / str(step)

    # ---------------------------------------------------------------------- restore
    def steps(self) -> list[int]:
        """Complete checkpoints, oldest first."""
        self.manager.reload()
        return sorted(self.manager.all_steps())

    def read_meta(self, step: int) -> dict:
        out = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return out["meta"]

    def restore(self, step: int, abstract_state, loader=None):
        """(state, meta) of checkpoint ``step``; arrays land in ``abstract_state``'s
        shardings (ShapeDtypeStruct leaves with ``sharding``)."""
        items = {
            "state": ocp.args.StandardRestore(abstract_state),
            "meta": ocp.args.JsonRestore(),
        }
        if self.with_data and loader is not None:
            items["data"] = LoaderRestore(loader)
        out = self.manager.restore(step, args=ocp.args.Composite(**items))
        return out["state"], out["meta"]

    def restore_latest(self, abstract_state, loader_factory=None):
        """The newest checkpoint that restores, or None when there is none.

        Args:
          abstract_state: the target tree (ShapeDtypeStruct leaves with shardings).
          loader_factory: ``meta -> loader`` building the data loader to restore into
            (exact data resume), or None.

        Returns:
          (step, state, meta, loader) or None.
        """
        for step in reversed(self.steps()):
            # Before the attempt: a failed read's abandoned siblings may report as soon as
            # orbax gives up, before this loop learns of the failure.
            _quiet_abandoned_reads(self.step_dir(step))
            out, error = self._try_restore(step, abstract_state, loader_factory)
            if error is None:
                return out
            gc.collect()  # most of the abandoned reads go now, the rest whenever collected
            aside = self._set_aside(step)
            log.warning(
                "checkpoint %s does not restore (%s); its files are truncated or corrupt. "
                "Moved to %s (the newest %d set-aside checkpoints are kept, older ones "
                "deleted); resuming from the checkpoint before it",
                self.step_dir(step),
                error,
                aside,
                KEEP_UNRESTORABLE,
            )
        return None

    def _try_restore(self, step, abstract_state, loader_factory):
        """((step, state, meta, loader), None), or (None, the error as one line)."""
        try:
            loader = None
            if loader_factory is not None:
                loader = loader_factory(self.read_meta(step))
            state, meta = self.restore(step, abstract_state, loader)
            return (step, state, meta, loader), None
        except Exception as e:  # truncated / corrupt files, a missing item
            return None, restore_error(e)

    def _set_aside(self, step: int) -> Path:
        """Moves an unrestorable step out of the manager's view, so the run can write that
        step again; the newest :data:`KEEP_UNRESTORABLE` such copies stay for inspection."""
        aside = self.directory / UNRESTORABLE / f"{step}.{time.time_ns()}"
        if jax.process_index() == 0:
            aside.parent.mkdir(parents=True, exist_ok=True)
            self.step_dir(step).rename(aside)
            prune_unrestorable(aside.parent, KEEP_UNRESTORABLE)
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            multihost_utils.sync_global_devices(f"gam_jax_set_aside_{step}")
        self.manager.reload()
        return aside

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()


def restore_error(e: BaseException, limit: int = 400) -> str:
    """One readable line for a failed restore: the innermost cause's first line (for a
    truncated file, TensorStore's "Error reading <array> ... byte range ... not valid"),
    without the repr of the TensorStore spec that its outer exceptions embed."""
    inner = e
    seen = set()
    while (inner.__cause__ or inner.__context__) is not None and id(inner) not in seen:
        seen.add(id(inner))
        inner = inner.__cause__ or inner.__context__
    for err in (inner, e):
        text = str(err).strip().splitlines()[0] if str(err).strip() else ""
        text = re.split(r"\.?\s*See full TensorStore details", text)[0]
        text = re.sub(r"<bound method [^>]*>", "", text).strip()
        if text:
            return f"{type(err).__name__}: {text[:limit]}"
    return type(e).__name__


def prune_unrestorable(directory: Path, keep: int) -> list[Path]:
    """Deletes all but the newest ``keep`` set-aside checkpoints in ``directory``
    (named ``STEP.TIME_NS``); returns those deleted."""

    def written(p: Path) -> int:
        try:
            return int(p.name.rsplit(".", 1)[1])
        except (IndexError, ValueError):
            return 0

    entries = sorted(directory.iterdir(), key=written)
    old = entries[: max(0, len(entries) - keep)]
    for p in old:
        shutil.rmtree(p, ignore_errors=True)
    return old


class _AbandonedReads(logging.Filter):
    """Drops asyncio's reports of a failed restore's abandoned reads.

    When one array of a checkpoint fails to read, orbax gives up on the others; their
    tasks end with exceptions nobody retrieves, and asyncio logs each one ("Task exception
    was never retrieved", "Event loop is closed") whenever it is garbage collected, hundreds
    for a large model, long after the one warning of :meth:`Checkpoints.restore_latest` said
    all there is to say. Installed on asyncio's logger before a restore is tried; it drops
    only records whose exception passed through orbax's code or names a checkpoint
    directory whose restore was tried (TensorStore's read errors, set on bare futures,
    carry no Python frames: "Future exception was never retrieved ... Error reading ... at
    local file DIR/state/")."""

    def __init__(self):
        super().__init__()
        self.directories: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        return not _abandoned(record.exc_info[1] if record.exc_info else None)


_ABANDONED_READS = _AbandonedReads()


def _abandoned(exc: BaseException | None) -> bool:
    """Whether ``exc`` is an abandoned read of a restore that was tried."""
    if exc is None:
        return False
    text = str(exc)
    return _from_orbax(exc) or any(d in text for d in _ABANDONED_READS.directories)


def _from_orbax(exc: BaseException | None) -> bool:
    while exc is not None:
        frames = traceback.extract_tb(exc.__traceback__)
        if any(f"{os.sep}orbax{os.sep}" in f.filename for f in frames):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


class _AbandonedReadsHook:
    """``sys.unraisablehook`` after a failed restore: drops the errors of its abandoned
    reads, which TensorStore's threads report as "unraisable" when they finish after orbax
    has closed the restore's event loop (each read's own error, then "Event loop is closed"
    from asyncio's ``call_soon_threadsafe``: two tracebacks per array, ~50k lines for a
    small model); anything else goes to the hook that was there before."""

    def __init__(self, previous):
        self.previous = previous

    def __call__(self, unraisable) -> None:
        exc = unraisable.exc_value
        closed_loop = isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"
        if not (closed_loop or _abandoned(exc)):
            self.previous(unraisable)


def _quiet_abandoned_reads(directory: str | os.PathLike) -> None:
    """Installs the two filters above (once) and adds ``directory`` (a checkpoint about to
    be restored) to the ones whose abandoned reads they drop."""
    _ABANDONED_READS.directories.add(os.path.join(str(directory), ""))  # DIR/: not DIR0
    logger = logging.getLogger("asyncio")
    if _ABANDONED_READS not in logger.filters:
        logger.addFilter(_ABANDONED_READS)
    if not isinstance(sys.unraisablehook, _AbandonedReadsHook):
        sys.unraisablehook = _AbandonedReadsHook(sys.unraisablehook)


def abstract(tree, shardings=None):
    """ShapeDtypeStructs of ``tree`` carrying ``shardings`` (a restore target), or the
    leaves' own shardings when None (arrays: a compile's input spec)."""
    if shardings is None:
        shardings = jax.tree_util.tree_map(lambda x: x.sharding, tree)
    return jax.tree_util.tree_map(
        lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), tree, shardings
    )
