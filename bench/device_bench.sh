#!/usr/bin/env bash
# Issue 11's inference measurement in one device call (< 9.5 minutes): the bf16 matmul
# question, GAM-Giant inference in JAX, the reference PyTorch GAM on the same card, and a
# JAX repeat of batch 1 (JAX -> torch -> JAX alternation, drift check). JSON goes to $OUT
# (matmul.json, inference_jax.json, inference_torch.json, inference_jax_repeat.json,
# inference.json = merged with ratio_vs_torch, bench.log); the summary table comes last.
#
# The reference code and its pure-Python dependencies travel in .ref/ (ignored through
# .git/info/exclude; see bench/NOTES.md for how it is made):
#   .ref/Geometric-Action-Model/src/robot/...   cvlab-kaist/Geometric-Action-Model
#   .ref/site/{depth_anything_3,omegaconf,addict}
# Lead's call:   run(carry=[".ref"], timeout_s=600, command="bash bench/device_bench.sh")
# Knobs (env): BENCH_SECONDS (total, default 560); MATMUL_END / JAX_END / TORCH_END (phase
# ends in s from the start, default 110 / 325 / total-40); PROFILE=1 (jax.profiler trace
# of batch-1 steps -> $OUT/profile.tgz); JAX_POINTS / TORCH_POINTS (BATCH:HISTORY lists);
# EXTRA_XLA_FLAGS (added to XLA_FLAGS of the JAX inference runs only); REPEAT_XLA_FLAGS /
# REPEAT_TAG (added to the JAX repeat's flags only, and its records' tag, "repeat": one call
# then compares a flag set with the JAX phase's batch 1); DISPATCH_END (a phase of
# bench/dispatch.py ending there: the host's cost of a jit call by argument count; 0 = none,
# the default; -> $OUT/dispatch.json); MATMUL_ARGS /
# JAX_ARGS / TORCH_ARGS (appended to each script's arguments: later ones win). CPU smoke
# test of this script: see bench/NOTES.md.
set -u
START=$(date +%s)
TOTAL=${BENCH_SECONDS:-560}
OUT=${OUT:-/tmp/bench_out}
mkdir -p "$OUT"
LOG="$OUT/bench.log"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export PYTHONPATH="$PWD:$PWD/.ref/site${PYTHONPATH:+:$PYTHONPATH}"
export GAM_REFERENCE_SRC=${GAM_REFERENCE_SRC:-$PWD/.ref/Geometric-Action-Model/src}
export TORCHINDUCTOR_CACHE_DIR=${TORCHINDUCTOR_CACHE_DIR:-/tmp/torchinductor_bench}
if [ -d .whlcore ]; then source bench/device_env.sh; fi

# phase NAME END_OFFSET_S CMD...: runs CMD until START + END_OFFSET_S (hard timeout), with
# BENCH_DEADLINE a few seconds earlier so the script plans its own stop first.
phase() {
  local name=$1 end=$((START + $2)); shift 2
  local left=$((end - $(date +%s)))
  if [ "$left" -lt 25 ]; then echo "== $name: skipped ($left s left)" | tee -a "$LOG"; return; fi
  echo "== $name: $left s (t=$(( $(date +%s) - START )) s)" | tee -a "$LOG"
  BENCH_DEADLINE=$((end - 8)) timeout -k 5 "$left" "$@" 2>&1 \
    | grep --line-buffered -v -e "^W[0-9]\{4\} " -e "^I[0-9]\{4\} " -e "UserWarning" \
    | tee -a "$LOG"
  echo "== $name: done, rc=${PIPESTATUS[0]} (t=$(( $(date +%s) - START )) s)" | tee -a "$LOG"
}

{
  nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm,power.limit \
    --format=csv,noheader
  python3 -c "import jax, torch; print('jax', jax.__version__, jax.devices(), '| torch', torch.__version__, torch.cuda.get_device_name(0))"
  ls .ref/site .ref/Geometric-Action-Model/src/robot/modeling 2>&1 | tr '\n' ' '; echo
} 2>&1 | tee -a "$LOG"

phase matmul "${MATMUL_END:-110}" python3 bench/matmul.py --timeout 60 \
  --out "$OUT/matmul.json" ${MATMUL_ARGS:-}

if [ "${DISPATCH_END:-0}" -gt 0 ]; then
  phase dispatch "$DISPATCH_END" python3 bench/dispatch.py --out "$OUT/dispatch.json"
fi

# Unquoted echo trims: XLA reads a blank XLA_FLAGS as a file name and aborts.
JAX_XLA_FLAGS="$(echo ${XLA_FLAGS:-} ${EXTRA_XLA_FLAGS:-})"
PROF=""
if [ "${PROFILE:-0}" = 1 ]; then PROF="--profile-dir /tmp/jax_profile"; fi
# FLOP counts come from the CPU shape check (bench/inference.py --shapes-only).
phase jax "${JAX_END:-325}" env XLA_FLAGS="$JAX_XLA_FLAGS" python3 bench/inference.py \
  --points "${JAX_POINTS:-1:1,1:4,64:1,8:1,256:1}" --attn cudnn,xla $PROF \
  --flops-from bench/results/gam_giant_flops.json --out "$OUT/inference_jax.json" ${JAX_ARGS:-}

phase torch "${TORCH_END:-$((TOTAL - 40))}" python3 bench/inference_torch.py \
  --points "${TORCH_POINTS:-1:1,1:4,64:1}" --calls 300 --out "$OUT/inference_torch.json" \
  ${TORCH_ARGS:-}

# Same compiled executable from the persistent cache: seconds, not a recompile (unless
# REPEAT_XLA_FLAGS changes the flags: then a compile, and the comparison of the two).
REPEAT_FLAGS="$(echo $JAX_XLA_FLAGS ${REPEAT_XLA_FLAGS:-})"
phase jax_repeat "$TOTAL" env XLA_FLAGS="$REPEAT_FLAGS" python3 bench/inference.py \
  --points 1:1 --attn cudnn --calls 300 --tag "${REPEAT_TAG:-repeat}" \
  --flops-from bench/results/gam_giant_flops.json --out "$OUT/inference_jax_repeat.json" \
  ${JAX_ARGS:-}

if [ -d /tmp/jax_profile ]; then
  tar -czf "$OUT/profile.tgz" -C /tmp jax_profile
  if [ "$(stat -c %s "$OUT/profile.tgz")" -gt 16000000 ]; then
    echo "profile.tgz over 16 MB: not returned" | tee -a "$LOG"; rm -f "$OUT/profile.tgz"
  fi
fi
python3 bench/summarize.py "$OUT" 2>&1 | tee -a "$LOG"
echo "total $(( $(date +%s) - START )) s" | tee -a "$LOG"
ls -la "$OUT"
