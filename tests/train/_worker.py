"""Runs trainer scenarios in a fresh process (fake CPU devices need XLA_FLAGS set before
jax starts). ``python -m tests.train._worker SCENARIO WORKDIR [JSON]`` prints one JSON line
prefixed with ``RESULT `` on success."""

import json
import os
import sys

import numpy as np


def _params(path):
    from gam_jax.weights import params_io

    flat = params_io.flatten(params_io.load_params(path)[0])
    return {k: np.asarray(v, np.float32) for k, v in flat.items()}


def max_param_diff(a: str, b: str) -> float:
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys()
    return max(float(np.max(np.abs(pa[k] - pb[k]))) for k in pa)


def main():
    from gam_jax.train import distributed

    distributed.initialize()  # no-op unless GAM_COORDINATOR is set
    import jax

    from gam_jax.train import config as C
    from gam_jax.train import train
    from tests.train import tiny

    scenario, workdir = sys.argv[1], sys.argv[2]
    opts = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    devs = jax.devices()
    out = {"devices": len(devs)}
    if scenario == "mesh_equal":
        # One step on (data 2, fsdp 4) vs one device, same data and init (tiny's Adam eps
        # 1e-3 keeps the comparison about the step's math, see tiny.train_config).
        base = dict(steps=1, checkpoint=C.CheckpointConfig(every=1, async_save=False))
        sharded = tiny.train_config(
            f"{workdir}/mesh", mesh=C.MeshConfig(data=2, fsdp=4, min_shard_mb=0), **base
        )
        single = tiny.train_config(f"{workdir}/one", mesh=C.MeshConfig(data=1, fsdp=1), **base)
        a = train(sharded)
        b = train(single, devices=devs[:1])
        out.update(
            loss_mesh=a["losses"][0],
            loss_one=b["losses"][0],
            param_diff=max_param_diff(
                f"{workdir}/mesh/policy_1/params.safetensors",
                f"{workdir}/one/policy_1/params.safetensors",
            ),
            fsdp_sharded=_count_sharded(f"{workdir}/mesh"),
        )
    elif scenario == "restore_mesh":
        # 2 steps on fsdp 8, then resume on 2 devices (fsdp 2) for 2 more; reference: 4 on 8.
        ck = C.CheckpointConfig(every=2, async_save=False)
        big = tiny.train_config(
            f"{workdir}/run",
            steps=4,
            mesh=C.MeshConfig(data=1, fsdp=8, min_shard_mb=0),
            checkpoint=ck,
        )
        first = train(big, stop_after=2)
        small = big.replace(mesh=C.MeshConfig(data=1, fsdp=2, min_shard_mb=0))
        second = train(small, devices=devs[:2])
        ref = train(big.replace(workdir=f"{workdir}/ref"))
        # The resumed call's summary holds the whole run: steps 1-2 from the checkpoint.
        steps, losses = second["loss_steps"], second["losses"]
        out.update(
            first=first["losses"],
            second=[v for s, v in zip(steps, losses, strict=True) if s > second["start_step"]],
            second_history=[v for s, v in zip(steps, losses, strict=True) if s <= 2],
            ref=ref["losses"],
            second_start=second["start_step"],
        )
    elif scenario == "multiprocess":
        # Started once per process with GAM_COORDINATOR & co. set; 3 steps on data 2 x fsdp 4.
        cfg = tiny.train_config(
            workdir, steps=3, mesh=C.MeshConfig(data=2, fsdp=4, min_shard_mb=0), **_kwargs(opts)
        )
        out.update(train(cfg), process_index=jax.process_index(), process_count=jax.process_count())
    elif scenario == "truncated_resume":
        # The console of a run, then of its rerun after the newest checkpoint was cut short
        # (as a user's terminal shows them: gam_jax.utils.console set up as an entry point).
        from gam_jax.utils import console

        console.setup(False)
        kw = _kwargs(opts)
        cfg = tiny.train_config(workdir, steps=4, **kw)
        out["first"] = train(cfg)
        print("=== rerun", flush=True)
        truncate_newest(workdir, 4)
        out["second"] = train(cfg.replace(steps=5))
    elif scenario == "train":
        cfg = tiny.train_config(workdir, **_kwargs(opts))
        out.update(train(cfg))
    else:
        raise SystemExit(f"unknown scenario {scenario}")
    print("RESULT " + json.dumps(out), flush=True)
    sys.stdout.flush()
    os._exit(0)


def truncate_newest(workdir, step: int) -> None:
    """Cuts the largest file of checkpoint ``step``'s state to a third (a disk filled up)."""
    from pathlib import Path

    state = Path(workdir) / "checkpoints" / str(step) / "state"
    files = sorted((f for f in state.rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    big = files[-1]
    big.write_bytes(big.read_bytes()[: big.stat().st_size // 3])


def _kwargs(opts: dict) -> dict:
    from gam_jax.train import config as C

    kw = dict(opts)
    if "checkpoint" in kw:
        kw["checkpoint"] = C.CheckpointConfig(**kw["checkpoint"])
    if "log" in kw:
        kw["log"] = C.LogConfig(**kw["log"])
    if "mesh" in kw:
        kw["mesh"] = C.MeshConfig(**kw["mesh"])
    if "data" in kw:  # {"mixture": {...}, other DataConfig fields}
        from gam_jax.data.config import DataConfig, MixtureConfig

        d = dict(kw["data"])
        mix = d.pop("mixture", {})
        if "datasets" in mix:
            mix["datasets"] = tuple(mix["datasets"])
        kw["data"] = DataConfig(mixture=MixtureConfig(**mix), **d)
    return kw


def _count_sharded(workdir: str) -> int:
    """How many params the run's sharding rules split over fsdp (from its config)."""
    import jax

    from gam_jax.models.gam import GAM
    from gam_jax.train import sharding, trainer

    cfg = trainer.load_run_config(workdir)
    mesh = sharding.make_mesh(cfg.mesh)
    shapes = GAM(cfg.model).param_shapes()
    sh = sharding.tree_shardings(shapes, mesh, cfg.mesh)
    return sum(1 for s in jax.tree_util.tree_leaves(sh) if "fsdp" in str(s.spec))


if __name__ == "__main__":
    main()
