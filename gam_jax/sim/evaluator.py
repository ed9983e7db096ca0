"""Batched evaluation: episodes of a task suite under perturbations, success statistics.

An evaluation is a list of episodes (task x perturbation (axis, level) x repeat). They
run in batches of ``num_envs`` worlds: each batch resets all worlds, waits the protocol's
no-op steps (:mod:`gam_jax.sim.protocol`), then alternates one policy call (all worlds at
once, on device arrays for device policies) and one jitted open-loop chunk of control steps
until every world is done (success, step limit, or unstable physics); ``window`` fuses
several such chunks into one compiled loop for pure-JAX policies. :func:`rates` turns the
run's blocking phase clocks into episodes/hour and env-steps/s; :func:`summarize` gives
success rates with 95 % Wilson intervals. Episode ``i`` draws its
randomness from ``(seed, i)`` alone, so results do not depend on the batch size.
:func:`batch_size` picks ``num_envs`` for a plan (never more worlds than episodes); when the
last batch is not full its spare worlds replay the last episode, and they are neither
counted nor filmed.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from gam_jax.sim import perturb, policies, stats, tasks
from gam_jax.sim import protocol as protocol_lib
from gam_jax.utils.files import write_text_atomic


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """What to evaluate.

    suite: a suite name (``all``) or comma-separated task names.
    episodes: episodes per task and perturbation level.
    perturb: perturbations, each ``axis`` (levels 1-5) or ``axis:L[,L...]``; the
      nominal scene (level 0) is always included.
    chunk: control steps executed open loop per policy call (<= the policy's C).
    seed: base seed of every episode's randomness.
    video_envs: how many worlds of the first batch to record for the video grid.
    wait_steps, crop_area, crop_wrist, flip: see :class:`gam_jax.sim.protocol.Protocol`.
    window: for a policy with a pure JAX step (``jax_step``:
      :class:`~gam_jax.sim.policies.GAMPolicy`, ``JaxFunctionPolicy``), run this many chunks (observe,
      policy, control steps) as one compiled ``lax.scan`` per host call; 0 = one host
      call per chunk. The filmed first batch always takes the per-chunk path.
    max_steps: if set, caps every task's step limit (it can only shorten episodes: the
      environment still ends each at its task's own limit); an episode cut short counts
      as a failure of its length so far (the reference's ``--max-steps``; quick checks).
    image_size: the side of the frames the policy gets; None = the cameras' own. Set it
      when the cameras render at the demonstrations' side (say 96 for a policy trained at
      84 on demonstrations rendered at 96): after the crop the frames are resized to it
      with the data pipeline's bicubic kernel, the image formation of the training frames
      (:func:`gam_jax.sim.protocol.policy_images`).
    protocol: the name of the preset these settings came from (recorded in reports).
    demo_layouts: give trial j of a task the scene of demonstration j of that task as
      ``launch/make_demos.py --suite <demo_suite> --seed <seed>`` wrote it (its episode
      ``j * len(demo_suite) + the task's place in demo_suite``), so a policy is evaluated
      on its own training scenes: success there and not on fresh scenes (the default) says
      the policy memorised its scenes rather than failed in closed loop. Needs the
      demonstrations' seed as ``seed``; trials past their number per task get scenes they
      did not have.
    demo_suite: with ``demo_layouts``, the suite the demonstrations were written for (its
      task order fixes their episode numbers); every evaluated task must be in it.
    """

    suite: str = "all"
    episodes: int = 10
    perturb: tuple[str, ...] = ()
    chunk: int = 8
    seed: int = 0
    video_envs: int = 0
    wait_steps: int = 0
    crop_area: float = 1.0
    crop_wrist: bool = True
    flip: str = "none"
    protocol: str = "default"
    window: int = 0
    max_steps: int | None = None
    image_size: int | None = None
    demo_layouts: bool = False
    demo_suite: str = "all"

    def __post_init__(self):
        protocol_lib.check("EvalConfig", self.episodes, self.wait_steps, self.crop_area, self.flip)
        if self.chunk < 1:
            raise ValueError(f"EvalConfig.chunk must be >= 1, got {self.chunk}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"EvalConfig.max_steps must be >= 1 or None, got {self.max_steps}")
        if self.image_size is not None and self.image_size < 8:
            raise ValueError(f"EvalConfig.image_size must be >= 8 or None, got {self.image_size}")
        if self.window < 0:
            raise ValueError(f"EvalConfig.window must be >= 0 (0 = off), got {self.window}")
        names = tasks.resolve_suite(self.suite)
        parse_perturbations(self.perturb)
        if self.demo_layouts:
            missing = sorted(set(names) - set(tasks.resolve_suite(self.demo_suite)))
            if missing:
                raise ValueError(
                    f"EvalConfig.demo_layouts: tasks {missing} are not in demo_suite "
                    f"{self.demo_suite!r}, the suite the demonstrations were written for"
                )

    @classmethod
    def from_protocol(cls, name: str, **overrides) -> EvalConfig:
        """The preset ``name`` (:data:`gam_jax.sim.protocol.PROTOCOLS`) with the given
        fields overriding it; overrides that are None keep the preset's value."""
        p = protocol_lib.get(name)
        base = {f.name: getattr(p, f.name) for f in dataclasses.fields(p) if f.name != "name"}
        base.update({k: v for k, v in overrides.items() if v is not None})
        return cls(protocol=name, **base)


def policy_image_size(render_size: int, image_size: int) -> int | None:
    """:attr:`EvalConfig.image_size` for cameras rendering ``render_size`` px and a policy
    seeing ``image_size`` px: None (no resize) when they agree."""
    return None if render_size == image_size else image_size


def parse_perturbations(specs) -> list[tuple[int, int]]:
    """``["camera:1,3", "noise"]`` -> [(-1, 0), (camera, 1), (camera, 3), (noise, 1..5)].
    Unknown axes or levels outside 1..5 are errors listing the valid ones."""
    out = [(perturb.NONE, 0)]
    for spec in specs:
        name, _, levels = spec.partition(":")
        axis = perturb.axis_index(name.strip())
        if axis == perturb.NONE:
            continue
        try:
            lv = [int(x) for x in levels.split(",") if x.strip()] if levels else [1, 2, 3, 4, 5]
        except ValueError:
            raise ValueError(
                f"{spec!r}: perturbation levels must be integers in 1..5, e.g. 'camera:1,3'"
            ) from None
        for level in lv:
            if not 1 <= level <= perturb.MAX_LEVEL:
                raise ValueError(f"{spec!r}: perturbation levels must be in 1..5, got {level}")
            if (axis, level) not in out:
                out.append((axis, level))
    return out


@dataclasses.dataclass
class Plan:
    """Episode table: task index, perturbation axis and level per episode, and the id the
    episode's randomness is drawn from (``(seed, key)``: the episode's own index, or with
    :attr:`EvalConfig.demo_layouts` that of the demonstration with its scene)."""

    task: np.ndarray
    axis: np.ndarray
    level: np.ndarray
    key: np.ndarray

    @classmethod
    def of(cls, cfg: EvalConfig) -> Plan:
        names = tasks.resolve_suite(cfg.suite)
        ids = tasks.task_ids(names)
        rows = [
            (t, a, lv, j)
            for a, lv in parse_perturbations(cfg.perturb)
            for t in ids
            for j in range(cfg.episodes)
        ]
        arr = np.array(rows, np.int32).reshape(-1, 4)
        key = np.arange(len(arr), dtype=np.int64)
        if cfg.demo_layouts:
            # make_demos tiles its suite once per trial (gam_jax.sim.demos._batches).
            full = tasks.task_ids(tasks.resolve_suite(cfg.demo_suite))
            place = {int(t): k for k, t in enumerate(full)}
            key = arr[:, 3].astype(np.int64) * len(full) + np.array(
                [place[int(t)] for t in arr[:, 0]], np.int64
            )
        return cls(arr[:, 0], arr[:, 1], arr[:, 2], key)

    def __len__(self) -> int:
        return len(self.task)


def batch_size(cfg: EvalConfig, max_envs: int) -> int:
    """Worlds per batch for ``cfg``'s episodes on at most ``max_envs`` worlds.

    As few batches as ``max_envs`` allows, with the episodes spread evenly over them: never
    more worlds than episodes, and at most ``batches - 1`` spare worlds in the last batch
    (100 episodes on 64 worlds run as 2 x 50, 2 episodes on 64 worlds as 1 x 2).
    """
    if max_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {max_envs}")
    n = len(Plan.of(cfg))
    batches = -(-n // max_envs)
    return -(-n // batches)


def _instructions(task, axis, level) -> list[str]:
    return [
        perturb.instruction(tasks.TASK_NAMES[t], int(a), int(lv))
        for t, a, lv in zip(task, axis, level, strict=True)
    ]


class _Clock:
    """Wall-clock seconds per phase. Every phase blocks on its device results before the
    clock is read (JAX dispatches asynchronously: without the block, time would land in
    whichever phase first touches the result)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def run(self, phase: str, fn, *args, **kwargs):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kwargs))
        self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - t0
        return out


def _view_images(images, cfg: EvalConfig):
    """(N, V, R, R, 3) rendered frames -> the policy's, under ``cfg``'s flip, crop and size."""
    return protocol_lib.policy_images(
        images, cfg.crop_area, cfg.flip, cfg.image_size, crop_wrist=cfg.crop_wrist
    )


def _policy_view(env, cfg: EvalConfig):
    """Jitted observe + the protocol's flip and crop: the policy's observation on device."""

    def view(s):
        obs = env._observe(s)
        obs["images"] = _view_images(obs["images"], cfg)
        return obs

    return jax.jit(view)


def _window_fn(env, policy, cfg: EvalConfig):
    """One compiled call for ``cfg.window`` chunks: observe, policy, ``cfg.chunk`` control
    steps, repeated in a ``lax.scan`` with no host in between. Returns the state and (N,)
    flags of worlds that got a non-finite action while active (the per-chunk path raises
    at once; here the host raises after the window, naming them)."""
    jnp = jax.numpy

    def window(s, params, pcarry):
        def body(carry, _):
            s, pcarry, bad = carry
            obs = env._observe(s)
            obs["images"] = _view_images(obs["images"], cfg)
            a, pcarry = policy.jax_step(params, pcarry, obs)
            a = jnp.asarray(a, jnp.float32)[:, : cfg.chunk]
            bad = bad | (~jnp.all(jnp.isfinite(a), axis=(1, 2)) & ~s.done)
            s, _ = env._run_chunk(s, a)
            return (s, pcarry, bad), None

        bad = jnp.zeros(s.done.shape, bool)
        (s, pcarry, bad), _ = jax.lax.scan(body, (s, pcarry, bad), None, length=cfg.window)
        return s, pcarry, bad

    return jax.jit(window)


def run(
    env,
    policy,
    cfg: EvalConfig,
    progress: bool = True,
    on_batch: Callable[[dict[str, Any]], bool | None] | None = None,
) -> dict[str, Any]:
    """Evaluates ``policy`` (see :mod:`gam_jax.sim.policies`) on ``cfg``'s episodes.

    Args:
      env: a :class:`gam_jax.sim.env.BatchedEnv` (rendering unless the policy is the
        expert; ``video_envs`` > 0 to record).
      on_batch: called after every batch with the results so far (this function's return
        value without ``frames``: the finished episodes only); returning False stops the
        run before the next batch (a caller's time budget). Batches run in plan order, so
        the finished episodes are always the plan's first ones.

    Every batch: reset, ``cfg.wait_steps`` no-op steps (:meth:`BatchedEnv.settle`), then
    one policy call per chunk (observation rendered, flipped and cropped on the device;
    policies with ``device_arrays = True`` get it as device arrays, others as numpy) and
    one jitted call running the chunk's control steps.

    Returns a dict with per-episode arrays (``task``, ``axis``, ``level``, ``success``,
    ``length``, ``failed``) and ``frames`` (T, K, S, S, 3) of the first batch's first
    K = min(``video_envs``, episodes) worlds (or None), with ``video_success`` (K,) and
    ``video_episodes`` (K,): spare worlds of a batch larger than the plan are not filmed;
    ``timing`` (:func:`rates`' input: seconds per phase and batch, control steps run);
    ``planned_episodes`` (the plan's length) and ``stopped`` (True when ``on_batch`` ended
    the run early: the arrays then hold fewer episodes than planned).
    """
    from tqdm.auto import tqdm

    from gam_jax.sim.env import episode_keys  # MJX: imported only when simulating

    plan = Plan.of(cfg)
    N = env.num_envs
    n = len(plan)
    is_expert = isinstance(policy, policies.ExpertPolicy)
    on_device = bool(getattr(policy, "device_arrays", False))
    view = None if is_expert else _policy_view(env, cfg)
    windowed = cfg.window > 0 and not is_expert
    if windowed and not hasattr(policy, "jax_step"):
        raise ValueError(
            f"EvalConfig.window={cfg.window} needs a policy with a pure JAX step (jax_step: "
            f"policies.GAMPolicy, JaxFunctionPolicy); {type(policy).__name__} has none: use "
            "window=0"
        )
    window_fn = _window_fn(env, policy, cfg) if windowed else None
    clock = _Clock()
    batch_seconds, batch_steps = [], []
    success = np.zeros(n, bool)
    length = np.zeros(n, np.int32)
    failed = np.zeros(n, bool)
    frames_out = None
    record = cfg.video_envs > 0 and env.video_envs > 0
    # The bar counts control steps (a batch's step limit each), so one long batch still
    # moves; a batch that finishes early adds the steps it did not need.
    limits = tasks.max_steps_table()
    if cfg.max_steps is not None:
        limits = np.minimum(limits, cfg.max_steps)
    batch_limits = [int(limits[plan.task[s : s + N]].max()) for s in range(0, n, N)]
    bar = tqdm(
        total=sum(-(-b // cfg.chunk) * cfg.chunk for b in batch_limits),
        desc=f"evaluate {getattr(policy, 'name', 'policy')}",
        unit="step",
        disable=not progress,
    )

    def results(done: int) -> dict[str, Any]:
        """The first ``done`` episodes' arrays and the timing so far (copies: a callback
        may keep them while the run goes on)."""
        return {
            "task": plan.task[:done],
            "axis": plan.axis[:done],
            "level": plan.level[:done],
            "success": success[:done].copy(),
            "length": length[:done].copy(),
            "failed": failed[:done].copy(),
            "timing": {
                "num_envs": N,
                "batch_seconds": list(batch_seconds),
                "batch_steps": list(batch_steps),
                "phase_seconds": dict(clock.seconds),
                "recorded_video": bool(record),
            },
            "planned_episodes": n,
            "stopped": done < n,
        }

    finished = 0
    for start in range(0, n, N):
        t_batch = time.perf_counter()
        idx = np.arange(start, start + N)
        real = idx < n
        idx = np.where(real, idx, n - 1)  # pad the last batch with copies of the last one
        task, axis, level = plan.task[idx], plan.axis[idx], plan.level[idx]
        keys = episode_keys(cfg.seed, plan.key[idx])
        s = clock.run(
            "reset",
            env.reset,
            keys,
            jax.numpy.asarray(task),
            jax.numpy.asarray(axis),
            jax.numpy.asarray(level),
        )
        if cfg.wait_steps:
            s = clock.run("physics", env.settle, s, steps=cfg.wait_steps)
        names = [tasks.TASK_NAMES[t] for t in task]
        policy.reset(_instructions(task, axis, level))
        mem = env.expert_memory(s) if is_expert else None
        rec = record and start == 0
        frames = []
        limit = int(limits[task].max())
        steps = 0
        while steps < limit:
            done = np.asarray(s.done)
            if done.all():
                break
            # Windows while a whole one fits the step limit, then single chunks, so both
            # paths run the same control steps.
            if windowed and not rec and steps + cfg.window * cfg.chunk <= limit:
                # observe, policy and physics fused: one phase
                s, pcarry, bad = clock.run(
                    "window", window_fn, s, policy.jax_params(), policy.jax_carry()
                )
                policy.jax_set_carry(pcarry)
                bad = np.asarray(bad)
                if bad.any():
                    e = int(np.flatnonzero(bad)[0])
                    raise ValueError(
                        f"policy returned NaN/inf actions for environment(s) "
                        f"{np.flatnonzero(bad)[:8].tolist()} within control steps {steps}-"
                        f"{steps + cfg.window * cfg.chunk}; env {e} ({names[e]})"
                    )
                steps += cfg.window * cfg.chunk
                bar.update(cfg.window * cfg.chunk)
                continue
            if is_expert:  # experts act inside the jitted rollout: physics and policy at once
                s, mem, _, _, fr = clock.run(
                    "physics",
                    env.run_expert,
                    s,
                    mem,
                    steps=cfg.chunk,
                    record_video=rec,
                    action_noise=policy.action_noise,
                    noise_hold=policy.noise_hold,
                )
            else:
                obs = clock.run("render", view, s)
                if not on_device:
                    obs = {k: np.asarray(v) for k, v in obs.items()}
                a = clock.run("policy", policy.act, obs)
                a = policies.check_actions(a, N, ~done, names)[:, : cfg.chunk]
                s, fr = clock.run("physics", env.run_chunk, s, a, record_video=rec)
            if rec:
                frames.append(np.asarray(fr))
            steps += cfg.chunk
            bar.update(cfg.chunk)
            bar.set_postfix_str(f"{finished}/{n} episodes", refresh=False)
        ok, bad = np.asarray(s.success), np.asarray(s.failed)
        steps_run = np.where(np.asarray(s.length) > 0, np.asarray(s.length), np.asarray(s.t))
        if cfg.max_steps is not None:  # the last chunk may run past the cap: not counted
            within = steps_run <= cfg.max_steps
            ok, bad = ok & within, bad & within
            steps_run = np.minimum(steps_run, cfg.max_steps)
        success[idx[real]] = ok[real]
        length[idx[real]] = steps_run[real]
        failed[idx[real]] = bad[real]
        if rec and frames:
            k = min(cfg.video_envs, env.video_envs, int(real.sum()))  # real episodes only
            frames_out = np.concatenate(frames, 0)[:, :k]
            video_success = ok[:k]
            video_episodes = idx[:k]
        finished += int(real.sum())
        batch_seconds.append(time.perf_counter() - t_batch)
        batch_steps.append(steps + cfg.wait_steps)
        bar.update(max(0, -(-limit // cfg.chunk) * cfg.chunk - steps))
        bar.set_postfix_str(f"{finished}/{n} episodes")
        if on_batch is not None and on_batch(results(finished)) is False:
            break
    bar.close()
    out = {**results(finished), "frames": frames_out}
    if frames_out is not None:
        out["video_success"] = video_success
        out["video_episodes"] = video_episodes
    return out


def rates(results: dict[str, Any]) -> dict[str, Any]:
    """Throughput of a :func:`run`: episodes/hour and env-steps/s with the policy in the loop.

    ``env_steps`` counts world-steps simulated (every world of a batch, spare and finished
    ones too, times the control steps the batch ran, wait steps included: the work the
    device did); ``episode_steps`` the steps of the real episodes alone. Rates divide by the
    rollout wall clock (reset to the last step, video frames included, XLA compilation of
    the first batch included); ``steady`` repeats them without the first batch when there
    were several. ``phase_seconds`` splits the wall clock into ``reset``, ``physics``
    (control steps, with the experts' actions for the expert and the video frames when
    filming), ``render`` (the policy's cameras, flip and crop) and ``policy`` (its calls,
    until their actions are on the host), or ``window`` (all three fused in one compiled
    call: not separable); ``host`` is the rest (checks, bookkeeping).
    """
    t = results["timing"]
    n_env, secs, steps = t["num_envs"], t["batch_seconds"], t["batch_steps"]
    phases = dict(t["phase_seconds"])
    wall = float(sum(secs))
    phases["host"] = max(0.0, wall - sum(phases.values()))

    def of(seconds, episodes, world_steps):
        return {
            "seconds": seconds,
            "episodes": episodes,
            "env_steps": world_steps,
            "episodes_per_hour": 3600.0 * episodes / seconds if seconds > 0 else float("nan"),
            "env_steps_per_s": world_steps / seconds if seconds > 0 else float("nan"),
        }

    n = len(results["task"])
    out = of(wall, n, n_env * int(sum(steps)))
    out["episode_steps"] = int(np.asarray(results["length"]).sum())
    out["phase_seconds"] = phases
    out["num_envs"] = n_env
    out["batches"] = len(secs)
    if len(secs) > 1:
        rest = n - min(n_env, n)
        out["steady"] = of(float(sum(secs[1:])), rest, n_env * int(sum(steps[1:])))
    return out


def _rate(mask: np.ndarray, success: np.ndarray) -> float:
    return float(success[mask].mean()) if mask.any() else float("nan")


def _ci(mask: np.ndarray, success: np.ndarray) -> list[float]:
    """95 % Wilson score interval of the rate over ``mask`` (see :mod:`gam_jax.sim.stats`)."""
    return list(stats.wilson_interval(int(success[mask].sum()), int(mask.sum())))


def summarize(results: dict[str, Any]) -> dict[str, Any]:
    """Success rates per task, per perturbation axis and level, per both, mean lengths.

    Rates come with 95 % Wilson score intervals: ``success_ci95``, ``per_task[t]["ci95"]``
    and ``per_perturbation_ci95[axis][level]`` (``[low, high]``)."""
    task, axis, level = results["task"], results["axis"], results["level"]
    succ, length, failed = results["success"], results["length"], results["failed"]
    axis_name = lambda a: "none" if a == perturb.NONE else perturb.AXES[a]  # noqa: E731
    per_task = {}
    for t in np.unique(task):
        m = task == t
        per_task[tasks.TASK_NAMES[t]] = {
            "success": _rate(m, succ),
            "ci95": _ci(m, succ),
            "episodes": int(m.sum()),
            "mean_length": float(length[m].mean()),
            "unstable": int(failed[m].sum()),
        }
    per_pert: dict[str, dict[str, float]] = {}
    per_pert_ci: dict[str, dict[str, list[float]]] = {}
    per_both: dict[str, dict[str, dict[str, float]]] = {}
    for a, lv in sorted({(int(a), int(b)) for a, b in zip(axis, level, strict=True)}):
        m = (axis == a) & (level == lv)
        per_pert.setdefault(axis_name(a), {})[str(lv)] = _rate(m, succ)
        per_pert_ci.setdefault(axis_name(a), {})[str(lv)] = _ci(m, succ)
        for t in np.unique(task[m]):
            mt = m & (task == t)
            per_both.setdefault(tasks.TASK_NAMES[t], {}).setdefault(axis_name(a), {})[str(lv)] = (
                _rate(mt, succ)
            )
    return {
        "episodes": int(len(task)),
        "success": _rate(np.ones_like(succ), succ),
        "success_ci95": _ci(np.ones_like(succ), succ),
        "mean_length": float(length.mean()),
        "mean_length_success": float(length[succ].mean()) if succ.any() else float("nan"),
        "unstable": int(failed.sum()),
        "per_task": per_task,
        "per_perturbation": per_pert,
        "per_perturbation_ci95": per_pert_ci,
        "per_task_perturbation": per_both,
    }


def environment_info() -> dict[str, Any]:
    """Versions, device and date for reports and benchmark files."""
    import mujoco

    try:
        import warp

        warp_version = warp.config.version
    except Exception:  # pragma: no cover - warp missing
        warp_version = None
    dev = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "device": getattr(dev, "device_kind", str(dev)),
        "platform": dev.platform,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "warp": warp_version,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "loadavg": list(os.getloadavg()),
    }


def write_json(path: str | os.PathLike, data: dict[str, Any]) -> Path:
    """Atomic JSON write (NaN written as null)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, float) and x != x:
            return None
        if isinstance(x, np.generic):
            return clean(x.item())
        return x

    return write_text_atomic(path, json.dumps(clean(data), indent=2, sort_keys=False) + "\n")
