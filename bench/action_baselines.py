"""How much of a run's action loss needs the images: the training loss of predictors that
never look at them, on the run's own training batches.

The first-hour policy reaches an action loss (L1 of standardised actions, direct + refine)
of ~0.06 yet solves only the tasks a fixed trajectory solves. Its inputs include the
previous C actions (the paper's action history), and a demonstration's actions change
slowly, so a policy can lower the loss by continuing what it did, without locating any
object: behaviour cloning's copycat failure. This measures, on batches from the run's own
loader (``--data.*`` as for ``launch/pretrain.py``; the device or grain backend, no model):

  ``mean``        predict 0 (the standardised mean action)
  ``hold_last``   every future action = the last previous action, prev_actions[h, C-1]
  ``prev_chunk``  future action c = previous action c (the last chunk repeated)
  ``extrapolate`` the last previous action plus c+1 times its last difference

each as the masked L1 the trainer's ``loss_action_direct`` is (compare with half the logged
``loss_action``, which is direct + refine). A copy baseline at or below the policy's loss
says the history alone explains the loss the run reached.

``--fit-steps N`` (N > 0) also trains ``history_mlp``: an MLP from the same history (the
proprio, the previous chunk and the task) to the chunk, the best a policy that ignores the
images can learn. Its L1 is measured on fixed training batches it never fit and, with
``--data.holdout``, on held-out episodes. ``first_chunk`` rows are the windows at an
episode's start (no previous action): there the history says nothing of where the object
is, so a policy that only continues its history fails from the first step.

    python -m bench.action_baselines --preset first-hour-gpu --data.data-dir DIR [--batches 20]
        [--fit-steps 3000 --fit-batches 200]
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np


def masked_l1(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """Mean |pred - target| over ``mask`` (all (B, H, C, A)), as ``losses.action_l1``."""
    m = mask.astype(np.float64)
    return float((np.abs(pred - target) * m).sum() / max(m.sum(), 1.0))


def baselines(batch: dict) -> dict[str, float]:
    """The four history-only predictors' L1 on one model-stage batch (see gam_jax.batch)."""
    prev = np.asarray(batch["prev_actions"], np.float64)  # (B, H, C, A)
    tgt = np.asarray(batch["actions"], np.float64)
    mask = (
        np.asarray(batch["step_mask"], bool)[:, :, None, None]
        & np.asarray(batch["action_pad_mask"], bool)[..., None]
        & np.asarray(batch["action_dim_mask"], bool)[:, None, None, :]
    )
    C = prev.shape[2]
    last = prev[:, :, -1:, :]
    slope = prev[:, :, -1:, :] - prev[:, :, -2:-1, :]
    ahead = np.arange(1, C + 1, dtype=np.float64)[None, None, :, None]
    return {
        "mean": masked_l1(np.zeros_like(tgt), tgt, mask),
        "hold_last": masked_l1(np.broadcast_to(last, tgt.shape), tgt, mask),
        "prev_chunk": masked_l1(prev, tgt, mask),
        "extrapolate": masked_l1(last + ahead * slope, tgt, mask),
    }


TASK_SLOTS = 16  # one-hot width of the instruction in history_features


def history_features(batch: dict, tasks: dict[bytes, int]) -> tuple[np.ndarray, ...]:
    """Per context step: ``(x (N, 7 + C*7 + T), y (N, C*7), mask (N, C*7), first (N,))``
    for the N valid steps of ``batch``; ``tasks`` maps an instruction to its one-hot index
    (new instructions are added; T = 16 slots)."""
    prev = np.asarray(batch["prev_actions"], np.float32)  # (B, H, C, A)
    B, H, C, A = prev.shape
    task = np.array([tasks.setdefault(bytes(t), len(tasks)) for t in batch["language"]])
    if task.max() >= TASK_SLOTS:
        raise ValueError(f"more than {TASK_SLOTS} instructions in the data")
    onehot = np.broadcast_to(
        np.eye(TASK_SLOTS, dtype=np.float32)[task][:, None], (B, H, TASK_SLOTS)
    )
    x = np.concatenate(
        [np.asarray(batch["proprio"], np.float32), prev.reshape(B, H, C * A), onehot], -1
    )
    mask = (
        np.asarray(batch["action_pad_mask"], bool)[..., None]
        & np.asarray(batch["action_dim_mask"], bool)[:, None, None, :]
    )
    valid = np.asarray(batch["step_mask"], bool)
    first = ~np.any(prev != 0, axis=(2, 3))
    y = np.asarray(batch["actions"], np.float32).reshape(B, H, C * A)
    return x[valid], y[valid], mask.reshape(B, H, C * A)[valid], first[valid]


def input_columns(C: int, A: int = 7, inputs: tuple[str, ...] = ("proprio", "prev", "task")):
    """The columns of :func:`history_features`' x holding ``inputs``."""
    spans = {"proprio": (0, 7), "prev": (7, 7 + C * A), "task": (7 + C * A, 7 + C * A + TASK_SLOTS)}
    return np.concatenate([np.arange(*spans[k]) for k in inputs])


def fit_history_mlp(
    train, evals: dict, *, steps: int, seed: int = 0, width: int = 512, columns=None
):
    """Fits an MLP ``x -> y`` on ``train`` (the arrays of :func:`history_features`; only
    ``columns`` of x if given) by the masked L1, Adam with a cosine decay, minibatches of
    1024; returns its L1 on each of ``evals`` (name -> arrays), whole and on the
    ``first_chunk`` rows."""
    import jax
    import jax.numpy as jnp
    import optax

    if columns is not None:
        train = (train[0][:, columns], *train[1:])
        evals = {k: (v[0][:, columns], *v[1:]) for k, v in evals.items()}
    x, y, m = (jnp.asarray(a) for a in train[:3])
    key = jax.random.key(seed)
    dims = [x.shape[1], width, width, width, y.shape[1]]
    keys = jax.random.split(key, len(dims))
    params = [
        (jax.random.normal(k, (i, o)) * np.sqrt(2.0 / i), jnp.zeros(o))
        for k, i, o in zip(keys, dims[:-1], dims[1:], strict=False)
    ]

    def apply(p, xb):
        for w, b in p[:-1]:
            xb = jax.nn.gelu(xb @ w + b)
        return xb @ p[-1][0] + p[-1][1]

    def loss(p, xb, yb, mb):
        return jnp.sum(jnp.abs(apply(p, xb) - yb) * mb) / jnp.maximum(mb.sum(), 1.0)

    opt = optax.adamw(optax.cosine_decay_schedule(1e-3, steps), weight_decay=1e-4)
    state = opt.init(params)

    @jax.jit
    def step(p, s, k):
        i = jax.random.randint(k, (1024,), 0, x.shape[0])
        g = jax.grad(loss)(p, x[i], y[i], m[i])
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s

    for t in range(steps):
        params, state = step(params, state, jax.random.fold_in(key, t))
    out = {}
    for name, (xe, ye, me, fe) in evals.items():
        out[name] = float(loss(params, xe, ye, me))
        if fe.any():
            out[f"{name}_first_chunk"] = float(loss(params, xe[fe], ye[fe], me[fe]))
            out[f"{name}_first_chunk_mean"] = masked_l1(np.zeros_like(ye[fe]), ye[fe], me[fe])
    return out


def _pool(loader, n: int, tasks: dict) -> tuple[np.ndarray, ...]:
    rows = [history_features(next(loader), tasks) for _ in range(n)]
    return tuple(np.concatenate(c) for c in zip(*rows, strict=True))


def _flag(argv: list[str], name: str, default: int) -> int:
    if name not in argv:
        return default
    i = argv.index(name)
    value = int(argv[i + 1])
    del argv[i : i + 2]
    return value


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from gam_jax.train import config as train_config
    from gam_jax.train.data import make_loader
    from gam_jax.utils.cli import split_preset

    argv = list(sys.argv[1:] if argv is None else argv)
    batches = _flag(argv, "--batches", 20)
    fit_steps = _flag(argv, "--fit-steps", 0)
    fit_batches = _flag(argv, "--fit-batches", 200)
    preset, argv = split_preset(argv, "first-hour-gpu")
    cfg = tyro.cli(train_config.TrainConfig, default=train_config.get_config(preset), args=argv)
    loader = make_loader(cfg, 0, process_index=0, process_count=1)
    sums: dict[str, float] = {}
    for _ in range(batches):
        for k, v in baselines(next(loader)).items():
            sums[k] = sums.get(k, 0.0) + v / batches
    fit = None
    if fit_steps > 0:
        tasks: dict[bytes, int] = {}
        train = _pool(loader, fit_batches, tasks)
        evals = {}
        if hasattr(loader, "fixed"):  # batches 0.. of the stream: not the ones fit above
            evals["training_episodes"] = _pool(loader.fixed(), batches, tasks)
        if cfg.data.holdout > 0:
            evals["held_out_episodes"] = _pool(loader.holdout(), batches, tasks)
        fit = {"steps": fit_steps, "rows": int(train[0].shape[0]), "tasks": len(tasks)}
        C = cfg.data.window.C
        # The whole history, then without each of its two per-episode parts: which input
        # lets the MLP tell the training episodes apart.
        for inputs in (("proprio", "prev", "task"), ("proprio", "task"), ("prev", "task")):
            cols = input_columns(C, 7, inputs)
            l1 = fit_history_mlp(train, evals, steps=fit_steps, columns=cols)
            fit["+".join(inputs)] = l1
            print(f"history_mlp on {'+'.join(inputs)}: {l1}", flush=True)
    close = getattr(loader, "close", None)
    if close is not None:
        close()
    out = {
        "preset": cfg.name,
        "data_dir": cfg.data.data_dir,
        "backend": cfg.data.backend,
        "batches": batches,
        "batch_size": cfg.batch_size,
        "window": dataclasses.asdict(cfg.data.window),
        "l1": sums,
        "history_mlp": fit,
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
