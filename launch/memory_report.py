"""Compiled memory of the GAM training gradient, from parameter shapes only.

Lowers and compiles ``jax.value_and_grad(gam.loss)`` with respect to the trainable
params (fp32) while the frozen ones (shallow DA3 blocks, embeddings, DPT head) enter in
the compute dtype, as the trainer stores them; nothing is allocated. Prints one JSON
line: XLA's ``memory_analysis()`` bytes and the lower / compile seconds.

    XLA_FLAGS=--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED \\
        python launch/memory_report.py --remat full --predictor-remat full --scan

Use the memory-optimised scheduler on CPU: the default one hoists recomputation and
hides what remat saves. gam-giant at batch 1 takes ~2-3 minutes and < 3 GB of RAM. This
is one device and the loss gradient only (no optimizer); the trainer's sharded step is
measured by the trainer.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models import gam
from gam_jax.models.da3.remat import REMAT_POLICIES
from gam_jax.models.gam.synthetic import random_batch
from gam_jax.nn.attention import IMPLEMENTATIONS


def build_config(args) -> gam.GAMConfig:
    cfg = gam.get_config(args.config, history=args.history, image_size=args.image_size)
    backbone = cfg.backbone.replace(
        dtype=args.dtype,
        head_dtype=args.dtype,
        remat=args.remat,
        scan=args.scan,
        attn_impl=args.attn_impl,
    )
    predictor = dataclasses.replace(
        cfg.predictor, dtype=args.dtype, remat=args.predictor_remat, attn_impl=args.attn_impl
    )
    loss = dataclasses.replace(cfg.loss, lambda_depth=3.0 if args.depth else 0.0)
    return cfg.replace(backbone=backbone, predictor=predictor, loss=loss)


def gradient_fn(cfg: gam.GAMConfig, treedef, trainable: list[bool]):
    """(trainable leaves, frozen leaves, batch) -> ((loss, metrics), d loss / d trainable)."""
    model = gam.GAM(cfg)

    def loss(train, frozen, batch):
        it_t, it_f = iter(train), iter(frozen)
        leaves = [next(it_t) if m else next(it_f) for m in trainable]
        return model.loss(jax.tree_util.tree_unflatten(treedef, leaves), batch)

    return jax.value_and_grad(loss, has_aux=True)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="gam-giant", choices=gam.CONFIG_NAMES)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--history", type=int, default=4)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--dtype", default="bfloat16", choices=("float32", "bfloat16"))
    ap.add_argument("--remat", default="none", choices=REMAT_POLICIES)
    ap.add_argument("--predictor-remat", default="none", choices=REMAT_POLICIES)
    ap.add_argument("--scan", action="store_true")
    ap.add_argument("--attn-impl", default="xla", choices=IMPLEMENTATIONS)
    ap.add_argument("--no-depth", dest="depth", action="store_false", help="depth loss off")
    args = ap.parse_args(argv)

    cfg = build_config(args)
    shapes = gam.GAM(cfg).param_shapes()
    leaves, treedef = jax.tree_util.tree_flatten(shapes)
    trainable = jax.tree_util.tree_leaves(gam.trainable_mask(shapes, cfg))
    dt = jnp.dtype(args.dtype)
    train = [x for x, m in zip(leaves, trainable, strict=True) if m]
    frozen = [
        jax.ShapeDtypeStruct(x.shape, dt) for x, m in zip(leaves, trainable, strict=True) if not m
    ]
    batch = {
        k: jax.ShapeDtypeStruct(v.shape, v.dtype)
        for k, v in random_batch(cfg, args.batch, seed=0, depth=args.depth).items()
    }
    fn = jax.jit(gradient_fn(cfg, treedef, trainable))
    t0 = time.perf_counter()
    lowered = fn.lower(train, frozen, batch)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    mem = compiled.memory_analysis()
    nbytes = lambda xs: int(sum(np.prod(x.shape) * x.dtype.itemsize for x in xs))
    report = {
        **vars(args),
        "trainable_param_bytes": nbytes(train),
        "frozen_param_bytes": nbytes(frozen),
        "temp_bytes": int(mem.temp_size_in_bytes),
        "argument_bytes": int(mem.argument_size_in_bytes),
        "output_bytes": int(mem.output_size_in_bytes),
        "temp_gib": round(mem.temp_size_in_bytes / 2**30, 3),
        "lower_s": round(t1 - t0, 1),
        "compile_s": round(t2 - t1, 1),
        "backend": jax.default_backend(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
