"""The training loop: mesh, state, data, step, checkpoints, logs, preemption.

    from gam_jax.train import get_config, train
    summary = train(get_config("demo"))

:func:`train` resumes by itself from the newest complete checkpoint in ``workdir``,
saves every ``checkpoint.every`` steps, at the end and on SIGTERM / SIGINT (then exits
cleanly), writes a params-only policy directory beside every checkpoint
(``workdir/policy_STEP``, evaluable with ``launch/evaluate.py``; one lost to a kill before
its rename is written again on the rerun, see :mod:`gam_jax.train.policies`), keeps the
loss of every step in the checkpoints' metadata (a resumed run's summary covers the whole
run), and stops with
:class:`NonFiniteError` on a non-finite loss or gradient (or skips the update,
``on_nonfinite="skip"``) without ever saving such a state.

Non-finite values are checked when the step's metrics reach the host (at every log step
and before every save), so the device queue stays full; the step itself never applies a
non-finite update, so no state is corrupted in between.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import signal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models.da3.scan import stack_blocks
from gam_jax.models.gam import GAM
from gam_jax.train import checkpoints as ckpt_lib
from gam_jax.train import data as data_lib
from gam_jax.train import flops as flops_lib
from gam_jax.train import language as language_lib
from gam_jax.train import optim, policies
from gam_jax.train import sharding as shard_lib
from gam_jax.train import state as state_lib
from gam_jax.train.config import TrainConfig
from gam_jax.train.logging import Reporter, depth_panel
from gam_jax.train.precompile import Precompiled, predicted_batch
from gam_jax.train.step import jit_step, make_step
from gam_jax.utils import console
from gam_jax.utils.config import from_dict, to_dict
from gam_jax.utils.files import write_text_atomic

log = logging.getLogger(__name__)
META_FORMAT = "gam_jax.train/1"


class NonFiniteError(RuntimeError):
    """A step produced a non-finite loss or gradient (``on_nonfinite='stop'``)."""


class Preempted(Exception):
    """SIGTERM / SIGINT arrived; the trainer saved and stopped."""


@dataclasses.dataclass
class _Signals:
    """Records SIGTERM / SIGINT instead of dying mid-step."""

    received: str | None = None

    def install(self):
        self._old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread (e.g. a notebook worker)
                pass
        return self

    def _handle(self, signum, frame):
        self.received = signal.Signals(signum).name

    def restore(self):
        for sig, old in self._old.items():
            signal.signal(sig, old)


# --------------------------------------------------------------------------- pieces
def abstract_state(cfg: TrainConfig, optimizer, mesh):
    """The state's ShapeDtypeStructs with their shardings (nothing allocated)."""
    shapes = GAM(cfg.model).param_shapes()
    rng = jax.ShapeDtypeStruct((2,), jnp.uint32)
    fdt = cfg.frozen_storage_dtype
    tree = jax.eval_shape(
        lambda p, r: state_lib.create(p, cfg.model, optimizer, r, fdt), shapes, rng
    )
    return ckpt_lib.abstract(tree, shard_lib.tree_shardings(tree, mesh, cfg.mesh))


def initial_params(cfg: TrainConfig, rng) -> dict:
    """Random params, or the DA3 / GAM weights named by ``cfg.init`` (in the stacked
    layout when ``model.backbone.scan``)."""
    init = cfg.init
    if not (init.gam or init.da3):
        return GAM(cfg.model).init(rng)
    per_block = policies.per_block(cfg.model)  # files hold per-block names
    if init.gam:
        params = _gam_params(cfg.replace(model=per_block), init.gam)
    else:
        from gam_jax.weights import gam_reference

        params = gam_reference.init_with_da3(
            per_block, rng, init.da3, allow_pickle=init.allow_pickle
        )
    if cfg.model.backbone.scan:
        params = {**params, "da3": stack_blocks(params["da3"], cfg.model.backbone)}
    return params


def _gam_params(cfg: TrainConfig, source: str) -> dict:
    path = Path(source).expanduser()
    if path.is_dir():
        from gam_jax.weights import params_io

        params, _ = params_io.load_params(path / "params.safetensors")
    else:
        from gam_jax.weights import gam_reference

        params = gam_reference.load_checkpoint(path, allow_pickle=cfg.init.allow_pickle).params
    want = GAM(cfg.model).param_shapes()
    got = jax.tree_util.tree_map(lambda x: tuple(np.shape(x)), params)
    exp = jax.tree_util.tree_map(lambda x: tuple(x.shape), want)
    if jax.tree_util.tree_structure(got) != jax.tree_util.tree_structure(exp) or got != exp:
        raise ValueError(
            f"--init.gam {source}: its parameters do not match TrainConfig.model "
            f"({cfg.model.name}); check the model config (e.g. predictor width, language_dim)"
        )
    return params


def check_workdir(workdir: Path) -> None:
    """NotADirectoryError naming ``workdir`` when a file (not a directory) is in the way."""
    workdir = Path(workdir).expanduser()
    if workdir.exists() and not workdir.is_dir():
        raise NotADirectoryError(
            f"--workdir {workdir} is a file, not a directory; name a directory (it is "
            "created if missing)"
        )


# ----------------------------------------------------------------------------- loop
@dataclasses.dataclass
class StepPlan:
    """What the trainer makes of a config before any data or state: the mesh, the
    optimizer, the abstract state and its shardings, the jitted step, the instruction
    encoder and the step's compile, running in a thread from :func:`plan_step` on."""

    cfg: TrainConfig
    mesh: jax.sharding.Mesh
    optimizer: object
    target: object
    state_shardings: object
    batch_sh: object
    step_fn: object
    language: object
    precompiled: Precompiled


def plan_step(cfg: TrainConfig, devices=None) -> StepPlan:
    """Starts compiling ``cfg``'s train step (the batch predicted from the config) and
    returns at once with what :func:`train` needs of it. ``launch/pretrain.py`` calls it
    before writing demonstrations, so that the compile runs while they are written."""
    mesh = shard_lib.make_mesh(cfg.mesh, devices)
    shard_lib.check_batch_divisible(cfg.batch_size, mesh)
    shapes = GAM(cfg.model).param_shapes()
    labels = state_lib.trainable_labels(shapes, cfg.model)
    optimizer = optim.make(cfg.optim, labels, cfg.steps)
    target = abstract_state(cfg, optimizer, mesh)
    state_shardings = jax.tree_util.tree_map(lambda x: x.sharding, target)
    batch_sh = shard_lib.batch_sharding(mesh)
    # Data made with AugmentConfig.on_device: the step rotates and jitters on the device.
    augment = cfg.data.augment if cfg.source == "rlds" and cfg.data.augment.on_device else None
    step_fn = jit_step(
        make_step(cfg.model, optimizer, mesh, augment=augment),
        state_shardings,
        batch_sh,
        shard_lib.replicated(mesh),
    )
    language = None
    if cfg.model.predictor.use_language:  # a random T5 is written into the work directory
        workdir = Path(cfg.workdir).expanduser().resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        language = language_lib.build(cfg.t5, cfg.model, workdir, seed=cfg.seed)
    # The step compiles in a thread while the state is made or restored and the loader
    # starts (minutes each on a GPU); the first step checks the batch against the guess.
    precompiled = Precompiled(step_fn, target, predicted_batch(cfg, language, batch_sh))
    return StepPlan(
        cfg, mesh, optimizer, target, state_shardings, batch_sh, step_fn, language, precompiled
    )


def train(
    cfg: TrainConfig,
    *,
    stop_after: int | None = None,
    devices=None,
    started: float | None = None,
    plan: StepPlan | None = None,
) -> dict:
    """Runs (or resumes) training; returns a summary dict (also ``workdir/summary.json``).

    Args:
      cfg: the run config.
      stop_after: stop (with a checkpoint) after this many steps of this call, as a
        preemption would (tests use it).
      devices: the devices of the mesh (default: every device of every process).
      started: the ``time.time()`` that ``cfg.time_limit_s`` counts from (default: this
        call's start; ``launch/pretrain.py`` passes its process's start).
      plan: :func:`plan_step` of this very config (its compile may be under way or done);
        made here when None or of another config.
    """
    deadline = None
    if cfg.time_limit_s is not None:
        deadline = (time.time() if started is None else started) + cfg.time_limit_s
    console.log_to_console()  # the resume and per-step lines below reach the console
    workdir = Path(cfg.workdir).expanduser().resolve()
    if cfg.source == "rlds":  # a wrong --data.data-dir fails before any directory is made
        data_lib.check_datasets(cfg)
    check_workdir(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    pidx, pcount = jax.process_index(), jax.process_count()
    is_main = pidx == 0
    if is_main:  # no policy is being written yet: what a killed run left half-written goes
        for d in policies.remove_temporaries(workdir):
            log.info("removed %s (a policy directory a stopped run left unfinished)", d)
    if plan is None or plan.cfg != cfg:
        plan = plan_step(cfg, devices)
    optimizer, target = plan.optimizer, plan.target
    state_shardings, batch_sh, step_fn = plan.state_shardings, plan.batch_sh, plan.step_fn
    language, precompiled = plan.language, plan.precompiled
    exact_data = cfg.source == "rlds" and cfg.data.resume == "exact"
    ckpts = ckpt_lib.Checkpoints(workdir, cfg.checkpoint, with_data=exact_data)

    # ---- state: resume or fresh
    resumed = None
    if cfg.checkpoint.resume:

        def loader_factory(meta):
            st = _stats_from_meta(meta)
            return data_lib.make_loader(
                cfg, int(meta["step"]), process_index=pidx, process_count=pcount, stats_override=st
            )

        resumed = ckpts.restore_latest(target, loader_factory if exact_data else None)
        if resumed is None and ckpts.steps():
            raise RuntimeError(
                f"{ckpts.directory} holds checkpoints {ckpts.steps()} but none restores into "
                "this config (see the warnings above); fix the config, move the directory away "
                "or pass --checkpoint.no-resume to start from scratch"
            )
    if resumed is not None:
        start, state, meta, loader = resumed
        stats = _stats_from_meta(meta)
        if loader is None:
            loader = data_lib.make_loader(
                cfg, start, process_index=pidx, process_count=pcount, stats_override=stats or None
            )
        if is_main:
            log.info("resumed from %s (step %d of %d)", ckpts.step_dir(start), start, cfg.steps)
    else:
        start = 0
        loader = data_lib.make_loader(cfg, 0, process_index=pidx, process_count=pcount)
        stats = data_lib.loader_stats(loader)
        rng = jax.random.key(cfg.seed)
        params = initial_params(cfg, jax.random.fold_in(rng, 0))
        create = jax.jit(
            lambda p, r: state_lib.create(p, cfg.model, optimizer, r, cfg.frozen_storage_dtype),
            out_shardings=state_shardings,
        )
        state = create(params, jax.random.key_data(jax.random.fold_in(rng, 1)))
        del params

    evaluator = None  # periodic MJX evaluation (gam_jax.train.evaluation); env built lazily
    if cfg.eval.every:
        from gam_jax.train.evaluation import PeriodicEval

        evaluator = PeriodicEval(cfg, stats, language)

    holdout = None  # the loss of held-out episodes (DataConfig.holdout, device backend)
    if cfg.source == "rlds" and cfg.data.holdout > 0:
        from gam_jax.train.holdout import HoldoutLoss

        holdout = HoldoutLoss(
            cfg, loader, language, batch_sh, state=state, batch_spec=precompiled.batch_spec
        )

    per_sample = flops_lib.train_flops_per_sample(cfg.model)
    reporter = Reporter(
        cfg.log,
        workdir,
        total_steps=cfg.steps,
        start_step=start,
        enabled=is_main,
        run_name=cfg.name,
        config_dict=to_dict(cfg),
    )
    if is_main and (warning := ckpt_lib.space_warning(ckpts.directory, cfg.checkpoint, target)):
        reporter.message("warning: " + warning)  # an hour in is too late to find out
    signals = _Signals().install()
    if is_main:  # after the signal handlers: from here on SIGTERM means "save and stop"
        write_text_atomic(
            workdir / "config.json", json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n"
        )
    pending: list[tuple[int, dict]] = []  # (step, device metrics) not yet checked
    # The loss of every step of the run, earlier calls included (kept in the checkpoints'
    # meta, so a resume from any checkpoint has exactly the history of its steps).
    losses: dict[int, float] = loss_history(meta) if resumed is not None else {}
    held: dict[int, dict[str, float]] = {}  # this call's held-out losses (summary.json)
    seen = np.zeros(len(getattr(loader, "names", [])) or 1, np.int64)
    step = start
    t_last, step_last = time.time(), start
    # Seconds blocked in next(loader) since the last log: near step_ms when the input
    # pipeline is the bottleneck, near 0 when the accelerator is (dispatch is asynchronous).
    t_wait = 0.0
    stopped = None
    time_limited = False

    def meta_for(s: int) -> dict:
        return {
            "format": META_FORMAT,
            "step": s,
            "config": to_dict(cfg),
            "stats": {k: v.to_dict() for k, v in stats.items()},
            "data_resume": "exact"
            if exact_data
            else ("reseed" if cfg.source == "rlds" else "step"),
            "process_count": pcount,
            "skipped": int(state.skipped),
            "losses": _history_json(losses, s),
        }

    def drain() -> dict:
        """Fetches pending metrics, checks them, returns the newest step's (host floats)."""
        newest = {}
        for s, m in pending:
            host = {k: float(v) for k, v in jax.device_get(m).items()}
            losses[s] = host["loss"]
            if not host["finite"]:
                terms = {k: v for k, v in host.items() if k.startswith("loss")}
                msg = (
                    f"non-finite loss or gradient at step {s}: "
                    + ", ".join(f"{k}={v:.4g}" for k, v in sorted(terms.items()))
                    + f", grad_norm={host['grad_norm']:.4g}"
                )
                if cfg.on_nonfinite == "stop":
                    pending.clear()
                    raise NonFiniteError(
                        msg + " (the update was not applied; no checkpoint of this step is written)"
                    )
                reporter.message("skipped update: " + msg)
            newest = {**host, "step": s}
        pending.clear()
        return newest

    saved = {start}  # steps with a checkpoint (the resumed one, or nothing to save at 0)

    def save(s: int) -> None:
        drain()
        saved.add(s)
        ckpts.save(s, state, meta_for(s), loader if exact_data else None)
        if cfg.checkpoint.policy:
            policies.write_policy(cfg, state, s, stats, language)
            if is_main:
                ckpts.wait()
                policies.prune(workdir, set(ckpts.steps()) | {s})

    def after_signal(what: str, fn, *args):
        """``fn(*args)`` (the loader, or a side job of the step: logging, evaluation), or
        None when it failed after a signal: then its error is the stop, not the run's end.
        A SIGTERM to the whole process group (a scheduler's, ``timeout``'s) also ends the
        loader's worker processes (a data library that does not shield them) and the
        compiler's subprocesses (ptxas: a jit compiling just then fails with "ptxas exited
        with non-zero error code 15"), while the state is intact. One process only: with
        several, the others would wait in the save's collectives."""
        try:
            return fn(*args)
        except Exception:
            if not signals.received or pcount > 1:
                raise
            log.exception("%s failed after %s; saving step %d", what, signals.received, step)
            return None

    compiled = False
    run_step = step_fn  # or the executable compiled beside the data's start-up
    try:
        # Policy directories lost to a kill between a checkpoint's commit and the policy's
        # rename: written again, the resumed step's from the restored state, older kept
        # checkpoints' from their own (every process: a collective gather).
        if resumed is not None and cfg.checkpoint.policy:
            for s in sorted(set(ckpts.steps()) | {start}):
                if s > start or not _agree_missing(workdir, s, pcount):
                    continue
                if is_main:
                    missing = policies.policy_dir(workdir, s)
                    log.info("writing %s (missing beside checkpoint %d)", missing, s)
                old = state if s == start else ckpts.restore(s, target)[0]
                policies.write_policy(cfg, old, s, stats, language)
                del old
        while step < cfg.steps:
            t_next = time.perf_counter()
            host = after_signal("the loader", next, loader)
            t_wait += time.perf_counter() - t_next
            if host is None:  # the loader failed after a signal: save and stop
                if step not in saved:
                    save(step)
                stopped = signals.received
                break
            if "dataset_id" in host:
                np.add.at(seen, np.clip(host["dataset_id"], 0, len(seen) - 1), 1)
            batch = data_lib.step_inputs(host, cfg, language, batch_sh)
            if not compiled:  # the first call compiles (minutes for a large model)
                t_compile = time.time()
                early = precompiled.executable(batch)  # waits for the thread
                if early is not None:
                    run_step = early
                    reporter.message(
                        f"the train step compiled beside the data's start-up in "
                        f"{precompiled.seconds:.0f} s (waited {time.time() - t_compile:.0f} s "
                        "for it)"
                    )
                else:
                    reporter.message("compiling the train step...")
                t_compile = time.time()
                state, metrics = run_step(state, batch)
                jax.block_until_ready(metrics)
                dt = time.time() - t_compile
                reporter.message(f"compiled (and ran step {step + 1}) in {dt:.0f} s")
                compiled = True
            else:
                state, metrics = run_step(state, batch)
            step += 1
            pending.append((step, metrics))
            if step % cfg.log.every == 0 or step == cfg.steps:
                m = drain()
                now = time.time()
                steps_logged = step - step_last
                dt = (now - t_last) / max(1, steps_logged)
                t_last, step_last = now, step
                m.pop("finite", None)
                m.pop("step", None)
                m["step_ms"] = 1e3 * dt
                m["data_wait_ms"] = 1e3 * t_wait / max(1, steps_logged)
                t_wait = 0.0
                m["samples_per_s"] = cfg.batch_size / dt
                peak = flops_lib.peak_flops(jax.devices()[0])
                if peak:
                    m["mfu"] = per_sample * m["samples_per_s"] / (peak * jax.device_count())
                for g, lr in optim.learning_rates(cfg.optim, cfg.steps, step).items():
                    m[f"lr/{g}"] = lr
                names = getattr(loader, "names", ["synthetic"])
                for i, n in enumerate(names[: len(seen)]):
                    m[f"data_share/{n}"] = float(seen[i] / max(1, seen.sum()))
                m["skipped_updates"] = float(state.skipped) if cfg.on_nonfinite == "skip" else 0.0
                reporter.scalars(step, m)
            if cfg.log.depth_image_every and step % cfg.log.depth_image_every == 0:
                after_signal("the depth image", _log_depth, reporter, cfg, state, batch, step)
            if cfg.eval.every and step % cfg.eval.every == 0:
                ev = after_signal("the periodic evaluation", evaluator, state)
                if ev is not None:
                    reporter.scalars(step, ev)
            if holdout is not None and (step % cfg.log.holdout_every == 0 or step == cfg.steps):
                t_hold = time.time()
                h = after_signal("the held-out loss", holdout, state)
                t_last += time.time() - t_hold  # not part of the next steps' step_ms
            else:
                h = None
            if h is not None:
                held[step] = h
                reporter.scalars(step, h, console=False)
                reporter.message(
                    f"held-out episodes at step {step}: loss_action "
                    f"{h['holdout/loss_action']:.4g} (loss {h['holdout/loss']:.4g}); "
                    f"training episodes, as many fixed batches: loss_action "
                    f"{h['holdout/train_loss_action']:.4g} (loss {h['holdout/train_loss']:.4g})"
                )
            done = step == cfg.steps
            sig = _agree(signals.received, step, cfg.log.every, pcount)
            # The time limit ends the run as its last step would (the final evaluation
            # follows); the processes agree on the step as for a signal.
            late = (
                deadline is not None
                and not sig
                and _agree(time.time() >= deadline, step, cfg.log.every, pcount)
            )
            preempt = sig or (stop_after is not None and step - start >= stop_after)
            if step % cfg.checkpoint.every == 0 or done or preempt or late:
                save(step)
            if preempt and not done:
                stopped = (signals.received or "signal (another process)") if sig else "stop_after"
                break
            if late and not done:
                time_limited = True
                reporter.message(
                    f"time limit: {cfg.time_limit_s:.0f} s reached at step {step} of "
                    f"{cfg.steps}; saved, training ends here"
                )
                break
        ckpts.wait()
    finally:
        signals.restore()
        reporter.close()
        ckpts.close()
        # Grain's worker processes would go on prefetching through a final evaluation.
        close = getattr(loader, "close", None)
        if close is not None:
            close()

    summary = {
        "workdir": str(workdir),
        "start_step": start,
        "step": step,
        "trained_steps": step - start,
        "stopped": stopped,
        # Ended by cfg.time_limit_s (a planned end: the final evaluation still runs).
        "time_limited": time_limited,
        # The whole run's losses (earlier calls' steps from the checkpoint's history).
        "losses": [losses[s] for s in sorted(losses)],
        "loss_steps": sorted(losses),
        "checkpoints": str(ckpts.directory),
        "policy": str(policies.policy_dir(workdir, step)) if cfg.checkpoint.policy else None,
        "tensorboard": str(workdir / "tb") if cfg.log.tensorboard else None,
        "skipped_updates": int(state.skipped),
    }
    if held:  # {"steps": [...], "holdout/loss_action": [...], ...}: DataConfig.holdout
        summary["holdout"] = {"steps": sorted(held)} | {
            k: [held[s][k] for s in sorted(held)] for k in held[min(held)]
        }
    if is_main:
        write_text_atomic(workdir / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _agree(received: str | None, step: int, every: int, process_count: int) -> bool:
    """Whether to stop for a signal now. One process decides alone; several decide together
    on log steps (so all of them save the same step), whichever process got the signal."""
    if process_count == 1:
        return bool(received)
    if step % every:
        return False
    from jax.experimental import multihost_utils

    flags = multihost_utils.process_allgather(np.array(bool(received)))
    return bool(np.any(flags))


def _agree_missing(workdir: Path, step: int, process_count: int) -> bool:
    """Whether ``policy_STEP`` is missing or unfinished, as process 0 sees it (the others
    may not share its file system but must join the gather that writes it)."""
    missing = not policies.is_complete(policies.policy_dir(workdir, step))
    if process_count == 1:
        return missing
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.array(missing)))


def _history_json(losses: dict[int, float], upto: int) -> dict:
    """The loss history up to step ``upto`` as JSON (non-finite losses as null)."""
    steps = sorted(s for s in losses if s <= upto)
    values = [losses[s] if np.isfinite(losses[s]) else None for s in steps]
    return {"steps": steps, "values": values}


def loss_history(meta: dict) -> dict[int, float]:
    """``{step: loss}`` of every step up to a checkpoint, from its meta (empty for a
    checkpoint written before the history was kept)."""
    h = meta.get("losses") or {}
    step = int(meta.get("step", 0))
    return {
        int(s): float("nan") if v is None else float(v)
        for s, v in zip(h.get("steps", []), h.get("values", []), strict=True)
        if int(s) <= step
    }


def _stats_from_meta(meta: dict) -> dict:
    from gam_jax.data.stats import DatasetStats

    return {k: DatasetStats.from_dict(v) for k, v in meta.get("stats", {}).items()}


def _log_depth(reporter, cfg: TrainConfig, state, batch, step: int) -> None:
    """Predicted vs true future depth of the first sample, last context step."""
    if "depth" not in batch or not reporter.enabled:
        return
    model = GAM(cfg.model)
    params = state_lib.full_params(state)
    b1 = jax.tree_util.tree_map(lambda x: x[:1], batch)
    out = _depth_fn(model)(params, b1)
    pred = np.asarray(jax.device_get(out))[0, -1]
    true = np.asarray(jax.device_get(b1["depth"]))[0, -1]
    mask = np.asarray(jax.device_get(b1["depth_mask"]))[0, -1] if "depth_mask" in b1 else None
    # The model predicts depth up to the scene scale: show it rescaled to the truth's median.
    if mask is not None and mask.any():
        pred = pred * np.median(true[mask]) / max(np.median(pred[mask]), 1e-6)
    reporter.image(step, "depth/predicted_top_true_bottom", depth_panel(pred, true, mask))


@functools.cache
def _depth_fn(model: GAM):
    @jax.jit
    def fn(params, batch):
        h = batch["step_mask"].shape[1]
        tokens = model.encode(params, batch["images"])[:, :h]
        out = model.forward(
            params,
            tokens,
            batch["proprio"],
            batch["prev_actions"],
            batch.get("language_emb"),
            batch.get("language_mask"),
            batch["step_mask"].astype(bool),
            depth=True,
        )
        return out["depth"]

    return fn


def load_run_config(workdir: str | Path) -> TrainConfig:
    """The config saved in a run directory."""
    path = Path(workdir).expanduser() / "config.json"
    try:
        return from_dict(TrainConfig, json.loads(path.read_text()), _where=str(path))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: not a training run directory (no config.json)") from None
