"""Merges one device run's JSON files, adds ``ratio_vs_torch`` and prints the summary.

    python bench/summarize.py $OUT          # reads matmul.json, inference_jax*.json,
                                            # inference_torch.json; writes inference.json
    python bench/summarize.py --train $OUT  # the train_*.json of bench/device_train.sh

``ratio_vs_torch`` on a JAX record is the best PyTorch configuration's median over
ours at the same batch and H, same run: ``jax_step`` against ``torch_step`` (device-
resident inputs), ``jax_policy_act`` against ``torch_act`` (host uint8 images in,
actions on the host out). > 1 means JAX is faster.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PAIRS = {"jax_step": "torch_step", "jax_policy_act": "torch_act"}


def load(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def add_ratios(jax_records: list[dict], torch_records: list[dict]) -> None:
    """Sets ``ratio_vs_torch`` / ``torch_best_*`` on JAX records in place."""
    for rec in jax_records:
        twin = PAIRS.get(rec.get("name"))
        if twin is None or "median_ms" not in rec:
            continue
        same = [
            t
            for t in torch_records
            if t.get("name") == twin
            and t.get("batch") == rec["batch"]
            and t.get("history") == rec["history"]
            and "median_ms" in t
        ]
        if not same:
            continue
        best = min(same, key=lambda t: t["median_ms"])
        rec["torch_best_mode"] = best["mode"]
        rec["torch_best_median_ms"] = best["median_ms"]
        rec["ratio_vs_torch"] = best["median_ms"] / rec["median_ms"]


def matmul_lines(mm: dict) -> list[str]:
    lines = []
    for run in mm.get("runs", []):
        fs = run.get("flag_set")
        if "error" in run:
            lines.append(f"  {fs:15s} error: {run['error'].strip().splitlines()[-1][:90]}")
            continue
        rounds = run["jax"]["rounds"] + run["jax_repeat"]["rounds"]
        best = lambda key: max(r[key]["tflops"] for r in rounds)
        per_call = max(r["per_call"]["tflops_median"] for r in rounds)
        torch = max(t["events_loop"]["tflops"] for t in run["torch"])
        hlo = run["jax"]["hlo"]
        kind = "triton" if hlo["triton_gemm"] else ("cublas" if hlo["cublas"] else "?")
        lines.append(
            f"  {fs:15s} jax marginal {best('marginal'):6.1f}  fori {best('fori_loop'):6.1f}  "
            f"async {best('async_loop'):6.1f}  per-call {per_call:6.1f} ({kind})  |  torch "
            f"{torch:6.1f} TFLOP/s"
        )
    return lines


def inference_lines(jax_records: list[dict], torch_records: list[dict]) -> list[str]:
    lines = [
        "  B    H attn   | act ms  step ms  pipe ms  TFLOP/s chunks/s | torch step ms "
        "(eager/compile/graphs)  best/ours"
    ]
    steps = [r for r in jax_records if r.get("name") == "jax_step"]
    for s in steps:
        key = (s["batch"], s["history"], s["attn"], s.get("tag", ""))
        find = lambda name, key=key: next(
            (
                r
                for r in jax_records
                if r.get("name") == name
                and (r["batch"], r["history"], r["attn"], r.get("tag", "")) == key
            ),
            {},
        )
        act, pipe = find("jax_policy_act"), find("jax_step_pipelined")
        tmodes = {
            t["mode"]: t["median_ms"]
            for t in torch_records
            if t.get("name") == "torch_step"
            and (t["batch"], t["history"]) == (s["batch"], s["history"])
        }
        tm = "/".join(
            f"{tmodes[m]:.1f}" if m in tmodes else "-" for m in ("eager", "compile", "cudagraphs")
        )
        ratio = f"{s['ratio_vs_torch']:.2f}x" if "ratio_vs_torch" in s else "-"
        tag = f" [{s['tag']}]" if s.get("tag") else ""
        lines.append(
            f"  {s['batch']:<4d} {s['history']}  {s['attn']:6s}| {act.get('median_ms', 0):6.2f} "
            f"{s['median_ms']:8.2f} {pipe.get('median_ms', 0):8.2f} {s.get('tflops', 0):8.1f} "
            f"{s.get('chunks_per_s', 0):8.1f} | {tm:34s} {ratio}{tag}"
        )
    for r in jax_records + torch_records:
        if r.get("name") in ("error", "skipped", "torch_error", "in_progress"):
            why = r.get("error") or r.get("why") or ""
            if r["name"] == "in_progress":  # the call ended inside this point
                why = f"killed in this point (started {r['started_utc']} UTC, {r['left_s']} s left)"
            lines.append(
                f"  {r['name']}: B={r.get('batch')} H={r.get('history')} "
                f"{r.get('attn', r.get('mode', ''))}: {why[:110]}"
            )
    return lines


def train_lines(records: list[dict]) -> list[str]:
    """One row per bench/train_step.py record: where it got to, and its numbers."""

    def gib(x):
        return f"{x / 2**30:.1f}" if isinstance(x, int | float) else "-"

    def num(x, f):
        return format(x, f) if isinstance(x, int | float) else "-"

    rows = [
        "| tag | batch/dev | scan | compile s | XLA GiB | peak GiB | step ms | samples/s | MFU |"
        " loss | reached / error |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        mfu = f"{100 * r['mfu']:.1f}%" if isinstance(r.get("mfu"), float) else "-"
        end = r.get("error") or (r.get("stages") or ["-"])[-1]
        rows.append(
            f"| {r.get('tag', '')} | {r.get('batch_per_device', '-')} | {r.get('scan', '-')} | "
            f"{num(r.get('compile_s'), '.0f')} | {gib(r.get('total_bytes_per_device'))} | "
            f"{gib(r.get('peak_bytes_in_use'))} | {num(r.get('step_ms'), '.1f')} | "
            f"{num(r.get('samples_per_s'), '.2f')} | {mfu} | {num(r.get('loss'), '.3f')} | "
            f"{str(end)[:120]} |"
        )
    return rows


def main_train(out_dir: str) -> int:
    records = []
    for path in sorted(Path(out_dir).glob("train_*.json")):
        data = load(path)
        records += data if isinstance(data, list) else []
    print("\n".join(train_lines(records)))
    return 0


def main(out_dir: str) -> int:
    d = Path(out_dir)
    jax_files = sorted(d.glob("inference_jax*.json"))
    jax_runs = [r for r in (load(p) for p in jax_files) if r]
    torch_run = load(d / "inference_torch.json") or {}
    jax_records = [rec for run in jax_runs for rec in run.get("records", [])]
    torch_records = torch_run.get("records", [])
    add_ratios(jax_records, torch_records)
    merged = {
        "name": "inference",
        "what": "GAM inference, JAX (ours) and the reference PyTorch code, same device run",
        "jax_runs": [{k: v for k, v in r.items() if k != "records"} for r in jax_runs],
        "torch_run": {k: v for k, v in torch_run.items() if k != "records"},
        "records": jax_records + torch_records,
    }
    if jax_records or torch_records:
        (d / "inference.json").write_text(json.dumps(merged, indent=1))
    mm = load(d / "matmul.json")
    print("=" * 100)
    if mm:
        print(f"matmul bf16 {mm['args']['size']}^3 on {mm.get('device')} (best round):")
        print("\n".join(matmul_lines(mm)))
    if jax_runs:
        r0 = jax_runs[0]
        flops = r0.get("flops", {})
        print(f"inference on {r0.get('device')}; FLOPs per chunk (B=1): " + ", ".join(
            f"H={h} {f['rollout'] / 1e12:.3f} T (+depth {f['rollout_with_depth_head'] / 1e12:.3f})"
            for h, f in flops.items()
        ))  # fmt: skip
        print("\n".join(inference_lines(jax_records, torch_records)))
    if torch_run.get("error"):
        print(f"torch reference: {torch_run['error'][:200]}")
    print("=" * 100)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--train":
        raise SystemExit(main_train(sys.argv[2] if len(sys.argv) > 2 else "."))
    raise SystemExit(main(sys.argv[1] if len(sys.argv) > 1 else "."))
