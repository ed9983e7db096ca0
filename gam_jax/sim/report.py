"""One evaluation, start to files: rollouts, ``report.json``, the video grid, the success table.

    from gam_jax.sim import report
    rep = report.evaluate(env, policy, cfg, out="runs/eval", extra={"checkpoint": "expert"})
    print(report.success_table(rep["suites"]))

``launch/evaluate.py`` and the final evaluation of ``launch/pretrain.py``
(:func:`gam_jax.train.evaluation.final_evaluation`) both go through :func:`evaluate`, so their
``report.json``, ``rollouts.mp4`` and ``rollouts.png`` have one layout.

A *suite* here is one perturbation setting of the task suite: ``nominal`` (no perturbation)
or ``AXIS:LEVEL`` (e.g. ``camera:3``); its success rate is over all episodes of all its
tasks (every task has the same number of episodes, so this is also the mean over tasks).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.sim import evaluator, perturb, stats, tasks

NOMINAL = "nominal"


def suite_name(axis: int, level: int) -> str:
    """``nominal`` for the unperturbed scene, else ``AXIS:LEVEL`` (``camera:3``)."""
    if axis == perturb.NONE or level == 0:
        return NOMINAL
    return f"{perturb.AXES[axis]}:{level}"


def suite_rates(results: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Success per suite, over all its tasks and per task.

    Args:
      results: :func:`gam_jax.sim.evaluator.run`'s per-episode arrays (``task``, ``axis``,
        ``level``, ``success``; all (N,)).

    Returns:
      ``{suite: {"axis", "level", "success_rate", "successes", "episodes", "ci95": [low,
      high], "per_task": {task: rate}, "per_task_ci95": {task: [low, high]}}}`` in the
      plan's order (nominal first); intervals are 95 % Wilson score intervals
      (:func:`gam_jax.sim.stats.wilson_interval`).
    """
    task, axis, level = (np.asarray(results[k]) for k in ("task", "axis", "level"))
    success = np.asarray(results["success"], bool)
    out: dict[str, dict[str, Any]] = {}
    seen = dict.fromkeys(zip(axis.tolist(), level.tolist(), strict=True))  # plan order
    for a, lv in seen:
        m = (axis == a) & (level == lv)
        per_task, per_task_ci = {}, {}
        for t in dict.fromkeys(task[m].tolist()):
            mt = m & (task == t)
            per_task[tasks.TASK_NAMES[t]] = float(success[mt].mean())
            per_task_ci[tasks.TASK_NAMES[t]] = list(
                stats.wilson_interval(int(success[mt].sum()), int(mt.sum()))
            )
        k, n = int(success[m].sum()), int(m.sum())
        out[suite_name(a, lv)] = {
            "axis": "none" if a == perturb.NONE else perturb.AXES[a],
            "level": int(lv),
            "success_rate": float(success[m].mean()),
            "successes": k,
            "episodes": n,
            "ci95": list(stats.wilson_interval(k, n)),
            "per_task": per_task,
            "per_task_ci95": per_task_ci,
        }
    return out


def success_table(suites: dict[str, dict[str, Any]]) -> str:
    """A text table: one row per task, one column per suite, then the suite means.

    Rates are percentages of that task's episodes; a task a suite did not run shows ``-``.
    The last rows are each suite's success over all its episodes and the episode count.
    """
    names = list(suites)
    task_names = list(dict.fromkeys(t for s in suites.values() for t in s["per_task"]))
    width = max([len("task"), len("all tasks"), *map(len, task_names)])
    cols = [max(len(n), 7) for n in names]

    def row(label: str, cells: list[str]) -> str:
        return "  ".join(
            [label.ljust(width), *(c.rjust(w) for c, w in zip(cells, cols, strict=True))]
        )

    def pct(x: float | None) -> str:
        return "-" if x is None or math.isnan(x) else f"{100 * x:.0f}%"

    lines = [row("task", names), row("-" * width, ["-" * w for w in cols])]
    for t in task_names:
        lines.append(row(t, [pct(suites[n]["per_task"].get(t)) for n in names]))
    lines.append(row("-" * width, ["-" * w for w in cols]))
    lines.append(row("all tasks", [pct(suites[n]["success_rate"]) for n in names]))
    lines.append(row("episodes", [str(suites[n]["episodes"]) for n in names]))
    return "\n".join(lines)


def ci_table(suites: dict[str, dict[str, Any]]) -> str:
    """The 95 % Wilson intervals of :func:`success_table`'s cells, laid out the same way
    (``low-high`` in percent; ``-`` where a suite did not run a task).

    A table of its own rather than wider cells, so the success table's columns stay one
    number each for the scripts and tests that read them."""
    names = list(suites)
    task_names = list(dict.fromkeys(t for s in suites.values() for t in s["per_task"]))
    width = max([len("task"), len("all tasks"), *map(len, task_names)])
    cols = [max(len(n), 7) for n in names]

    def row(label: str, cells: list[str]) -> str:
        return "  ".join(
            [label.ljust(width), *(c.rjust(w) for c, w in zip(cells, cols, strict=True))]
        )

    def cell(ci) -> str:
        if ci is None or ci[0] is None or math.isnan(ci[0]):
            return "-"
        return f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f}"

    lines = [
        "95% confidence intervals (Wilson score), percent:",
        row("task", names),
        row("-" * width, ["-" * w for w in cols]),
    ]
    for t in task_names:
        lines.append(row(t, [cell(suites[n].get("per_task_ci95", {}).get(t)) for n in names]))
    lines.append(row("-" * width, ["-" * w for w in cols]))
    lines.append(row("all tasks", [cell(suites[n].get("ci95")) for n in names]))
    return "\n".join(lines)


STILL_MIN_WIDTH = 800  # pixels: rollouts.png is enlarged to at least this width


def write_rollouts(results: dict[str, Any], out: str | Path, fps: float) -> dict[str, str]:
    """``rollouts.mp4`` (the filmed episodes as a grid without empty tiles, green frame =
    success, red = failure) and ``rollouts.png`` (its last frame, enlarged to at least
    :data:`STILL_MIN_WIDTH` pixels) in ``out``; ``{}`` when nothing was
    filmed. Returns ``{"video": path, "still": path}``; without PyAV (``av``) and OpenCV
    (:func:`gam_jax.sim.video.write_mp4`) only the still, with ``"video_error"`` saying why."""
    from gam_jax.sim import video

    frames = results.get("frames")
    if frames is None or not len(frames):
        return {}
    ok = np.asarray(results["video_success"], bool)
    border = np.where(ok[:, None], np.array(video.GREEN), np.array(video.RED)).astype(np.uint8)
    tiles = np.stack([video.grid(f, border=border) for f in frames])
    out = Path(out)
    # The still at a size one can look at (tiles of 96-128 px make a ~400 px grid).
    still = video.upscaled(tiles[-1], STILL_MIN_WIDTH)
    files = {"still": str(video.write_png(out / "rollouts.png", still))}
    try:
        files["video"] = str(video.write_mp4(out / "rollouts.mp4", tiles, fps=fps))
    except ImportError as e:  # PyAV and OpenCV missing: the still still comes
        files["video_error"] = f"no rollouts.mp4: {e} (pip install av)"
    except RuntimeError as e:  # an encoder that would not open: keep the evaluation's report
        files["video_error"] = f"no rollouts.mp4: {e}"
    return files


def evaluate(
    env,
    policy,
    cfg: evaluator.EvalConfig,
    out: str | Path,
    *,
    extra: dict[str, Any] | None = None,
    progress: bool = True,
    on_batch=None,
) -> dict[str, Any]:
    """Runs ``cfg``'s episodes and writes ``out/report.json`` and the rollout video.

    Args:
      env: a :class:`gam_jax.sim.env.BatchedEnv` (``video_envs`` > 0 to film).
      policy: a :mod:`gam_jax.sim.policies` adapter.
      cfg: what to evaluate.
      out: output directory.
      extra: entries put first in the report (checkpoint, arguments, ...).
      on_batch: :func:`gam_jax.sim.evaluator.run`'s per-batch callback (False stops the
        run; the report then covers the finished episodes and says ``complete: false``).

    Returns:
      The report: ``extra``, ``num_envs``, ``image_size`` (the cameras' side),
      ``policy_image_size`` (the side of the frames the policy got), ``chunk``,
      ``planned_episodes``, ``complete`` (every planned episode ran), the fields of
      :func:`gam_jax.sim.evaluator.summarize`, ``suites`` (:func:`suite_rates`),
      ``protocol`` (its settings), ``rates`` (:func:`gam_jax.sim.evaluator.rates`:
      episodes/hour, env-steps/s, seconds per phase), ``seconds``, ``files`` (report,
      video, still) and :func:`environment_info`'s
      versions and device.
    """
    out = Path(out)
    t0 = time.time()
    results = evaluator.run(env, policy, cfg, progress=progress, on_batch=on_batch)
    files = {"report": str(out / "report.json")}
    files.update(write_rollouts(results, out, fps=env.config.control.control_hz))
    report = {
        **(extra or {}),
        "num_envs": env.num_envs,
        "image_size": env.config.image_size,
        "policy_image_size": cfg.image_size or env.config.image_size,
        "chunk": cfg.chunk,
        "planned_episodes": results["planned_episodes"],
        "complete": not results["stopped"],
        "protocol": {
            "name": cfg.protocol,
            "episodes": cfg.episodes,
            "seed": cfg.seed,
            "wait_steps": cfg.wait_steps,
            "crop_area": cfg.crop_area,
            "crop_wrist": cfg.crop_wrist,
            "flip": cfg.flip,
            "demo_layouts": cfg.demo_layouts,
            "demo_suite": cfg.demo_suite if cfg.demo_layouts else None,
        },
        "rates": evaluator.rates(results),
        **evaluator.summarize(results),
        "suites": suite_rates(results),
        "seconds": time.time() - t0,
        "files": files,
        **evaluator.environment_info(),
    }
    evaluator.write_json(out / "report.json", report)
    return report


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The console summary of a report: overall success (with its 95 % interval), the
    success table, its intervals, and the rates (:func:`rate_line`) when measured."""
    ci = report.get("success_ci95")
    ci_text = f" (95% CI {ci[0]:.3f}-{ci[1]:.3f})" if ci and ci[0] is not None else ""
    cut = ""
    if report.get("complete") is False:  # never let a partial run read as the whole plan
        cut = f" (stopped early: {report['episodes']} of {report['planned_episodes']} planned)"
    lines = [
        f"success {report['success']:.3f}{ci_text} over {report['episodes']} episodes{cut} "
        f"(mean length {report['mean_length']:.1f} steps, {report['unstable']} unstable)",
        success_table(report["suites"]),
        ci_table(report["suites"]),
    ]
    if report.get("rates"):
        lines.append(rate_line(report["rates"]))
    return lines


def rate_line(r: dict[str, Any]) -> str:
    """``1234 episodes/hour, 56.7 env-steps/s (N = 16, 12.3 s: physics 40%, render 30%,
    policy 25%, reset 2%, host 3%)`` and the steady rates without the first batch."""
    secs = r["seconds"]
    split = ", ".join(
        f"{k} {100 * v / secs:.0f}%" for k, v in r["phase_seconds"].items() if secs > 0
    )
    line = (
        f"{r['episodes_per_hour']:.0f} episodes/hour, {r['env_steps_per_s']:.1f} env-steps/s "
        f"with the policy in the loop (N = {r['num_envs']}, {secs:.1f} s: {split})"
    )
    if "steady" in r:
        st = r["steady"]
        line += (
            f"; without the first batch (compilation): {st['episodes_per_hour']:.0f} "
            f"episodes/hour, {st['env_steps_per_s']:.1f} env-steps/s"
        )
    return line
