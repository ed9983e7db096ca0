#!/bin/bash
# Issue 20's headline run in one device call: bench/eval_scale.py, 2,000 episodes (10 tasks x
# 50 trials x nominal + camera:3, lighting:3, noise:3) with GAM-Giant (random weights in the
# real shapes, bf16, two 224 px views, cuDNN attention, history 1) in batches of NUM_ENVS
# worlds, a video of the first batch's first 16 worlds, and the split of the evaluation's wall
# clock into simulation, rendering, policy, reset and host ($OUT/eval_scale.json).
#
# The device image (Python 3.12, jax 0.11.2) has no MuJoCo nor Warp: they come as the carried
# chunks of bench/device_sim_env.sh (.whl1, parked in /tmp/whl1 by a first call because it and
# .whl2 do not fit one call's 64 MiB together; .whl2), tyro from .whlcore if it is carried
# (bench/eval_scale.py itself needs none). `bash bench/make_carry.sh core sim` builds them. The
# machine stays warm 30 s after a call: make the second call at once (if it went back, repeat
# the first):
#   run(carry=[".whl1"], command="mkdir -p /tmp/whl1 && cp .whl1/* /tmp/whl1/", timeout_s=120)
#   run(carry=[".whl2", ".whlcore", ".whlcache"], command="bash bench/device_eval_scale.sh", timeout_s=600)
# .whlcache/caches.tar.xz is optional: the compile caches a call of this script (or of
# bench/device_first_hour.sh: the same Warp kernels) returned in $OUT; without it Warp
# compiles its CUDA kernels first (~180 s on a fresh H100, bench/results/sim_mjx_robosuite_h100.json).
# A repeat on the same warm machine (second call again) finds both caches in /tmp.
#
# Knobs (environment): TOTAL_S (560: this script's own deadline in seconds from its start;
# bench/eval_scale.py plans its batches to end 15 s before it and is killed at it), NUM_ENVS
# (500 worlds a batch), EPISODES (50 per task and suite), MODEL (gam-giant), WINDOW (0: one
# host call per chunk; K: K chunks per compiled lax.scan, compiled again at the second batch),
# EVAL_ARGS (more bench/eval_scale.py flags, e.g. "--tasks lift_can --episodes 4"), PYTHON
# (python3), CACHES (1: compile caches in from .whlcache, out as $OUT/caches.tar.xz when <= 16 MB;
# 0: neither).
# $OUT, 8 files at most: eval_scale.json (the record, rewritten after every stage and batch),
# eval_scale.log (its progress lines), run.log (stdout + stderr, Warp's module lines dropped),
# report.json, rollouts.mp4 (OpenCV's mp4v where PyAV is missing), rollouts.png, gpu.csv
# (nvidia-smi each second: memory used, utilisation, SM clock, power), caches.tar.xz.
# CPU rehearsal of this script and the prediction: bench/NOTES.md, "Evaluation at scale".
set -u
START=$(date +%s)
TOTAL=${TOTAL_S:-560}
OUT=${OUT:-/tmp/eval_scale_out}
mkdir -p "$OUT"
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TF_CPP_MIN_LOG_LEVEL=2
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
say() { echo "== [$(printf '%4d' $(( $(date +%s) - START ))) s] $*" | tee -a "$OUT/run.log"; }

say "environment"
if ! $PY -c "import mujoco, warp" 2>/dev/null; then source bench/device_sim_env.sh || exit 3; fi
[ -d .whlcore ] && source bench/device_env.sh >/dev/null
$PY -c "import jax, mujoco, warp, mujoco.mjx; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__, 'warp', warp.config.version)" 2>&1 | tee -a "$OUT/run.log" || exit 3
source bench/device_caches.sh
caches_in
GPU_PID=""
if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$OUT/run.log"
  nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu,clocks.sm,power.draw \
    --format=csv,noheader,nounits -l 1 > "$OUT/gpu.csv" 2>/dev/null &
  GPU_PID=$!
fi

LEFT=$(( TOTAL - ($(date +%s) - START) ))
say "bench/eval_scale.py: $LEFT s left of $TOTAL"
# shellcheck disable=SC2086  # EVAL_ARGS splits on purpose
BENCH_DEADLINE=$(( START + TOTAL - 15 )) timeout -s TERM -k 10 "$LEFT" $PY bench/eval_scale.py \
  --model "${MODEL:-gam-giant}" --num-envs "${NUM_ENVS:-500}" --episodes "${EPISODES:-50}" \
  --window "${WINDOW:-0}" --seconds "$TOTAL" --out "$OUT" ${EVAL_ARGS:-} 2>&1 \
  | grep --line-buffered -v "^Module " | tee -a "$OUT/run.log"
say "bench/eval_scale.py exited ${PIPESTATUS[0]} (124: killed at the deadline)"
[ -n "$GPU_PID" ] && kill "$GPU_PID" 2>/dev/null
caches_out
ls -la "$OUT" | tee -a "$OUT/run.log"
say "done"
