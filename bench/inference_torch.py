"""The reference GAM (the official PyTorch code) timed like ``bench_inference.py``.

    GAM_REFERENCE_SRC=.ref/Geometric-Action-Model/src PYTHONPATH=.ref/site:$PYTHONPATH \\
        python bench/inference_torch.py --out /tmp/out/inference_torch.json
    GAM_REFERENCE_SRC=... python bench/inference_torch.py --config gam-small \\
        --image-size 28 --points 1:1 --modes eager --calls 5 --device cpu      # CPU smoke test

The reference is found as the tests find it: ``GAM_REFERENCE_SRC`` (the repository's
``src``, see tests/models/gam/data/make_reference_fixture.py) or ``GAM_REFERENCE_DIR``
(the repository root); it is imported from there, never copied. Its DA3 network comes
from the ``depth_anything_3`` package (omegaconf and addict beside it). Without them
the script writes a record with the error and exits 0, so a benchmark run goes on.

The model: the reference modules with random weights at the preset's shapes
(``DA3GiantEncoder`` on a randomly initialised DA3 network instead of a checkpoint
file, ``GAMFuturePredictor`` in ``concat`` mode = our language prefix, ``ActionHeadV2``
with learned chunk positions), Linear weights in bf16 under bf16 autocast (``--weights
bf16``, the reference evaluator's fast setting) or float32. One step is the work of our
rollout step: the shallow DA3 blocks on the newest frame (``--reencode``: on all H
frames, as the reference evaluator does), the predictor over the H-step window with
the 77 language tokens, the deep DA3 blocks over the H V slots (step-causal for H > 1)
and the action head on the newest step; the reference's fused batch-1 path in
``eval_libero_unified.py`` runs these same module calls.

Modes: ``eager``; ``compile`` (``torch.compile``, default mode); ``cudagraphs``
(``torch.compile(mode="reduce-overhead")``, CUDA graphs: the paper's setting). Each is
timed per call (host clock around the call and a device sync: ``median_ms`` ...; CUDA
events: ``device_median_ms``) from device-resident inputs (``torch_step``), and end to
end from host uint8 images (``torch_act``: upload, normalise, step, actions to the
host). Each mode is compiled just before its first timed block; later rounds alternate
the modes (``--rounds``), and the JSON is rewritten after every block. The predictor's attention uses the
dense mask path (``--flex off``), as the reference's compiled fast path forces it.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import traceback
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import envinfo  # noqa: E402
from bench.stages import say  # noqa: E402
from bench.timing import ClockSampler, Deadline, stats_ms  # noqa: E402

SHAPES = {
    "gam-giant": {"da3": "da3-giant", "d_model": 1024, "depth": 12, "heads": 16},
    "gam-small": {"da3": "da3-small", "d_model": 128, "depth": 2, "heads": 4},
}
VIEWS, CHUNK, LANG_LEN, LANG_DIM, LANG_TOKENS = 2, 8, 77, 768, 12
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
MODES = ("eager", "compile", "cudagraphs")


def reference_src() -> Path:
    """The reference repository's ``src`` from $GAM_REFERENCE_SRC or $GAM_REFERENCE_DIR."""
    if os.environ.get("GAM_REFERENCE_SRC"):
        src = Path(os.environ["GAM_REFERENCE_SRC"])
    elif os.environ.get("GAM_REFERENCE_DIR"):
        src = Path(os.environ["GAM_REFERENCE_DIR"]) / "src"
    else:
        raise RuntimeError(
            "set GAM_REFERENCE_SRC to the src/ folder of a Geometric-Action-Model checkout "
            "(or GAM_REFERENCE_DIR to its root)"
        )
    if not (src / "robot" / "modeling" / "future_predictor.py").is_file():
        raise RuntimeError(
            f"{src}: no robot/modeling/future_predictor.py; is it the reference src/?"
        )
    return src


def import_reference(src: Path):
    """(da3_giant_encoder, future_predictor, action_head_v2) modules of the reference.

    ``robot/__init__.py`` imports the reference's data and evaluation stacks (LIBERO,
    h5py, ...) that a forward pass does not need, so the two packages are registered as
    bare namespaces and only the three model files are executed.
    """
    sys.path.insert(0, str(src))
    for name, path in (("robot", src / "robot"), ("robot.modeling", src / "robot" / "modeling")):
        if name not in sys.modules:
            mod = types.ModuleType(name)
            mod.__path__ = [str(path)]
            sys.modules[name] = mod
    names = ("da3_giant_encoder", "future_predictor", "action_head_v2")
    return tuple(importlib.import_module(f"robot.modeling.{n}") for n in names)


def build(args, device):
    """The reference encoder, predictor and action head with random weights on device."""
    import torch

    dge, fpm, ahm = import_reference(reference_src())
    fpm._HAS_FLEX = args.flex == "on"
    dge._install_da3_optional_stubs()  # the reference's own stubs for DA3's I/O deps
    from depth_anything_3.cfg import create_object, load_config
    from depth_anything_3.registry import MODEL_REGISTRY

    class Holder(torch.nn.Module):  # the shape DA3GiantEncoder expects: holder.model = net
        def __init__(self, net):
            super().__init__()
            self.model = net

    def random_da3(self, ckpt_path, model_name):
        cfg = load_config(MODEL_REGISTRY[model_name])
        for key in ("gs_head", "gs_adapter"):  # Gaussian head: needs evo, no part in GAM
            if key in cfg:
                del cfg[key]
        return Holder(create_object(cfg))

    dge.DA3GiantEncoder._load_full_model = random_da3  # random weights, no checkpoint file
    shp = SHAPES[args.config]
    grid = args.image_size // 14
    torch.manual_seed(0)
    with torch.device(device):
        enc = dge.DA3GiantEncoder(
            ckpt_path="(random weights)",
            model_name=shp["da3"],
            encoder_input_size=args.image_size,
            n_action_steps=CHUNK,
            views_per_timestep=VIEWS,
            action_steps_per_token=CHUNK,
        )
        pred = fpm.build_future_predictor(
            {
                "d_da3": enc.embed_dim,
                "d_model": shp["d_model"],
                "depth": shp["depth"],
                "num_heads": shp["heads"],
                "ffn_ratio": 4.0,
                "num_patches_per_view": grid * grid,
                "num_register_tokens": 0,
                "use_language": True,
                "language_dim": LANG_DIM,
                "language_len": LANG_LEN,
                "action_chunk_size": CHUNK,
                "condition_mode": "concat",
            }
        )
        head = ahm.ActionHeadV2(
            input_dim=enc.embed_dim,
            n_views=VIEWS,
            hidden_dim=enc.embed_dim,
            chunk_size=CHUNK,
            num_blocks=2,
            pool_mode="mean",
            chunk_position_encoding="learned",
        )
    mods = (enc.eval(), pred.eval(), head.eval())
    gen = torch.Generator(device=device).manual_seed(1)
    with torch.no_grad():
        for m in mods:
            for p in m.parameters():  # zero-initialised LayerScales etc.: make them live
                if p.is_floating_point() and not bool(p.abs().max() > 0):
                    p.copy_(0.1 + 0.02 * torch.randn(p.shape, generator=gen, device=device))
            if args.weights == "bf16":
                for sub in m.modules():
                    if isinstance(sub, torch.nn.Linear):
                        sub.to(torch.bfloat16)
    n_params = sum(p.numel() for m in mods for p in m.parameters())
    return mods, n_params, {"flex_predictor": fpm._HAS_FLEX}


def make_step(mods, history: int, bf16: bool, device: str):
    """(images (B, F, V, 3, S, S) normalised, proprio (B, H, 7), prev (B, H, C, 7), lang,
    lang_mask, past tokens (B, H-1, V, N, D) or None) -> actions (B, 1, C, 7) float32."""
    import torch

    enc, pred, head = mods

    def step(images, proprio, prev, lang, lang_mask, past):
        b, f = images.shape[:2]
        with torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
            flat = images.reshape(b, f * VIEWS, *images.shape[3:])
            z = enc.encode_shallow_visual_slots(flat, T=f, V=VIEWS)["visual_tokens"]
            if past is not None:
                z = torch.cat([past, z.to(past.dtype)], dim=1)
            out = pred(
                past_visual_tokens=z,
                proprio_history=proprio,
                past_action_history=prev,
                lang_feats=lang,
                lang_padding_mask=lang_mask,
            )
            deep = enc.propagate_shallow_with_actions(
                out["predicted_next_visual_tokens"],
                out["predicted_action_tokens"],
                decode_visuals=False,
                deep_temporal_causal_mask=history > 1,
            )
            tok = deep["action_tokens"].reshape(b, history, VIEWS, -1)
            return head(tok[:, -1:]).float()

    return step


def inputs(args, mods, batch: int, history: int, device: str, seed: int = 0):
    """Device-resident step inputs and host uint8 observations (3 sets to rotate)."""
    import numpy as np
    import torch

    enc = mods[0]
    s = args.image_size
    frames = history if args.reencode else 1
    rng = np.random.default_rng(seed)
    host = [
        {
            "images": rng.integers(0, 256, (batch, frames, VIEWS, s, s, 3), dtype=np.uint8),
            "proprio": rng.uniform(-0.5, 0.5, (batch, history, 7)).astype(np.float32),
        }
        for _ in range(3)
    ]
    g = torch.Generator(device=device).manual_seed(seed)
    rnd = lambda *shape: torch.randn(*shape, generator=g, device=device)
    mask = torch.zeros(batch, LANG_LEN, dtype=torch.bool, device=device)
    mask[:, :LANG_TOKENS] = True
    tok_dtype = torch.bfloat16 if args.weights == "bf16" else torch.float32
    n_tok = 1 + (s // 14) ** 2
    past = None
    if history > 1 and not args.reencode:
        past = rnd(batch, history - 1, VIEWS, n_tok, enc.embed_dim).to(tok_dtype)
    fixed = {
        "prev": rnd(batch, history, CHUNK, 7),
        "lang": rnd(batch, LANG_LEN, LANG_DIM),
        "lang_mask": mask,
        "past": past,
    }
    mean = torch.tensor(MEAN, device=device).view(1, 1, 1, 3, 1, 1)
    std = torch.tensor(STD, device=device).view(1, 1, 1, 3, 1, 1)

    def upload(obs):
        """Host uint8 (B, F, V, S, S, 3) -> normalised (B, F, V, 3, S, S) on device."""
        x = torch.from_numpy(obs["images"]).to(device).permute(0, 1, 2, 5, 3, 4)
        return (x.float() / 255.0 - mean) / std, torch.from_numpy(obs["proprio"]).to(device)

    dev = [upload(o) for o in host]
    return host, dev, fixed, upload


def sync(device: str):
    import torch

    if device == "cuda":
        torch.cuda.synchronize()


def _prepare(mode, base, fixed, dev, device):
    """(call, info): the mode's step function, compiled / captured and warmed up."""
    import numpy as np
    import torch

    fn = base
    if mode == "compile":
        fn = torch.compile(base, dynamic=False)
    elif mode == "cudagraphs":
        fn = torch.compile(base, mode="reduce-overhead", dynamic=False)

    def call(images, proprio):
        if mode == "cudagraphs":  # a new graph step: earlier outputs may be overwritten
            torch.compiler.cudagraph_mark_step_begin()
        return fn(images, proprio, fixed["prev"], fixed["lang"], fixed["lang_mask"], fixed["past"])

    t0 = time.perf_counter()
    with torch.no_grad():
        first = call(*dev[0]).float().cpu().numpy()  # compiles / captures
        for i in range(2 if mode == "eager" else 4):  # warm up
            call(*dev[(i + 1) % len(dev)])
        sync(device)
        prepare_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        call(*dev[1 % len(dev)])
        sync(device)
    return call, {
        "prepare_s": prepare_s,
        "finite": bool(np.isfinite(first).all()),
        "one_call_s": time.perf_counter() - t0,
    }


def _time_mode(call, dev, host, upload, n: int, device: str, times: dict, batch: int) -> None:
    """n timed steps from device-resident inputs, then n end to end from host images."""
    import torch

    events = device == "cuda"
    with torch.no_grad():
        for i in range(n):
            images, proprio = dev[i % len(dev)]
            if events:
                start = torch.cuda.Event(enable_timing=True)
                end = torch.cuda.Event(enable_timing=True)
                start.record()
            t0 = time.perf_counter()
            call(images, proprio)
            if events:
                end.record()
            sync(device)
            times["step"].append(time.perf_counter() - t0)
            if events:
                times["device"].append(start.elapsed_time(end) / 1e3)
        for i in range(n):
            t0 = time.perf_counter()
            actions = call(*upload(host[i % len(host)])).cpu().numpy()
            times["act"].append(time.perf_counter() - t0)
    if actions.shape != (batch, 1, CHUNK, 7):
        raise RuntimeError(f"reference actions have shape {actions.shape}")


def measure_point(args, mods, batch, history, device, dl, modes, emit):
    """Per mode torch_step and torch_act records of one (batch, history) point.

    Round 0 prepares each mode (compile / capture) just before timing it; later rounds
    alternate the ready modes. ``emit(records)`` is called after every timed block, so a
    run cut off by its time limit keeps what it measured.
    """
    import torch

    host, dev, fixed, upload = inputs(args, mods, batch, history, device)
    base = make_step(mods, history, args.weights == "bf16", device)
    calls, prep, errors = {}, {}, {}
    times = {m: {"step": [], "device": [], "act": []} for m in modes}
    per_round: dict[str, int] = {}
    sampler = ClockSampler().__enter__()

    def records():
        common = {
            "device": args.device_name,
            "model": args.config,
            "batch": batch,
            "history": history,
            "weights": args.weights,
            "reencode": args.reencode,
            "work": (
                "reference modules; shallow DA3 on "
                + ("all H frames" if args.reencode else "the newest frame (like ours)")
                + ", predictor over H steps + 77 language tokens, deep DA3 over H*V slots, head"
            ),
            "clocks": sampler.summary(),
            "peak_memory_gib": (
                torch.cuda.max_memory_allocated() / 2**30 if device == "cuda" else None
            ),
        }
        out = []
        for mode in modes:
            if mode in errors:
                out.append({"name": "torch_error", "mode": mode, **common, "error": errors[mode]})
                continue
            t = times[mode]
            if not t["step"]:
                continue
            note = f"{len(t['step'])} calls per type" + (
                "" if batch == 1 else f" (batch > 1: budget {args.point_seconds:.0f} s)"
            )
            step = {
                "name": "torch_step", "mode": mode, **common, "calls_note": note,
                **stats_ms(t["step"]), **prep[mode],
            }  # fmt: skip
            if t["device"]:
                d = stats_ms(t["device"])
                step.update(device_median_ms=d["median_ms"], device_p90_ms=d["p90_ms"])
            out.append(step)
            act = {"name": "torch_act", "mode": mode, **common, "calls_note": note}
            out.append({**act, **stats_ms(t["act"])})
        return out

    try:
        for r in range(args.rounds):
            for mode in modes:
                if mode in errors:
                    continue
                if mode not in calls:
                    need = 15.0 if mode == "eager" else args.min_mode_seconds
                    if r > 0 or not dl.allows(need):
                        errors[mode] = f"skipped: time budget ({dl.left():.0f} s left)"
                        continue
                    try:
                        calls[mode], prep[mode] = _prepare(mode, base, fixed, dev, device)
                    except Exception as e:
                        errors[mode] = f"{type(e).__name__}: {str(e)[:1500]}"
                        traceback.print_exc()
                        continue
                    one = prep[mode]["one_call_s"]
                    n = args.calls if batch == 1 else int(args.point_seconds / (2 * one))
                    per_round[mode] = max(1, max(args.min_calls, min(args.calls, n)) // args.rounds)
                    say(f"torch B={batch} H={history} {mode}: ready in "
                          f"{prep[mode]['prepare_s']:.1f} s", flush=True)  # fmt: skip
                need = 2 * per_round[mode] * prep[mode]["one_call_s"] + 5
                if r > 0 and not dl.allows(need):
                    continue
                _time_mode(
                    calls[mode], dev, host, upload, per_round[mode], device, times[mode], batch
                )
                emit(records())
    finally:
        sampler.__exit__(None, None, None)
    return records()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="gam-giant", choices=tuple(SHAPES))
    p.add_argument("--points", default="1:1,1:4,64:1", help="BATCH:HISTORY list, in run order")
    p.add_argument("--modes", default="eager,cudagraphs,compile", help=f"of {MODES}, first point")
    p.add_argument("--later-modes", default="eager,cudagraphs", help="modes of later points")
    p.add_argument("--calls", type=int, default=500, help="calls per type and mode, batch 1")
    p.add_argument("--min-calls", type=int, default=10)
    p.add_argument("--point-seconds", type=float, default=20.0, help="timing budget, batch > 1")
    p.add_argument("--min-mode-seconds", type=float, default=60.0, help="left to try a mode")
    p.add_argument("--rounds", type=int, default=2, help="mode alternations")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--weights", default="bf16", choices=("bf16", "fp32"))
    p.add_argument("--reencode", action="store_true", help="shallow DA3 on all H frames")
    p.add_argument("--flex", default="off", choices=("on", "off"), help="predictor flex attn")
    p.add_argument("--device", default="auto", choices=("auto", "cuda", "cpu"))
    p.add_argument("--seconds", type=float, default=1e9, help="budget; $BENCH_DEADLINE wins")
    p.add_argument("--tag", default="")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    dl = Deadline.from_env(args.seconds)
    args.device_name = envinfo.device_name()
    record = {"name": "bench_inference_torch", **envinfo.environment(), "records": []}
    record["args"] = vars(args)

    def save():
        envinfo.write_record(args.out, record)

    try:
        import torch

        record["software"].update(envinfo.software(("torch",)))
        device = args.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        t0 = time.perf_counter()
        mods, n_params, info = build(args, device)
        sync(device)
        record.update(build_s=time.perf_counter() - t0, params=n_params, **info)
        record["reference_src"] = str(reference_src())
        say(f"reference GAM: {n_params:,} params on {device} in {record['build_s']:.1f} s",
              flush=True)  # fmt: skip
    except Exception as e:  # no reference checkout / package: say so, do not fail the run
        record["error"] = f"{type(e).__name__}: {e}"
        traceback.print_exc()
        save()
        say(f"torch reference not run: {record['error']}")
        return 0
    save()
    points = [tuple(int(v) for v in s.split(":")) for s in args.points.split(",") if s]
    for i, (b, h) in enumerate(points):
        modes = [m for m in (args.modes if i == 0 else args.later_modes).split(",") if m]
        bad = [m for m in modes if m not in MODES]
        if bad:
            raise SystemExit(f"--modes: unknown {bad}; choose from {MODES}")
        if not dl.allows(15):
            record["records"].append(
                {"name": "skipped", "batch": b, "history": h, "why": f"time budget ({dl.left():.0f} s left)"}
            )  # fmt: skip
            continue
        mark = len(record["records"])

        def emit(recs, mark=mark):  # replaces this point's records, then saves
            record["records"][mark:] = [{**r, "tag": args.tag} for r in recs]
            save()

        try:
            recs = measure_point(args, mods, b, h, device, dl, modes, emit)
        except Exception as e:
            traceback.print_exc()
            recs = [{"name": "torch_error", "batch": b, "history": h, "error": f"{type(e).__name__}: {str(e)[:1500]}"}]  # fmt: skip
        emit(recs)
        for r in recs:
            if "median_ms" in r:
                extra = f" (device {r['device_median_ms']:.2f})" if "device_median_ms" in r else ""
                say(f"torch B={b:4d} H={h} {r['mode']:10s} {r['name']:10s} "
                      f"{r['median_ms']:8.2f} ms{extra} p90 {r['p90_ms']:.2f}", flush=True)  # fmt: skip
        save()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
