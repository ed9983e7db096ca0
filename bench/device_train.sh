#!/usr/bin/env bash
# The gam-giant pretraining step on one GPU, in one device call (< 9.5 min): per-device
# batch 8 and 16 with the preset's settings (bf16, full remat, lax.scan, attention auto =
# cuDNN where it runs), and batch 8 unrolled (the scan-vs-unrolled cost). Each
# configuration is its own process (its own peak_bytes_in_use): all three compile at once
# (XLA compiles on the CPU cores; the GPU is idle but for autotuning), then they take the
# GPU one at a time in the order below (bench/train_step.py --wait-for), so no timing
# shares the card with another run. Every stage rewrites $OUT/train_<tag>.json; each
# run's whole output is $OUT/train_<tag>.log; the table comes last.
#   run(carry=[".whlcore"], command="bash bench/device_train.sh")
# Rehearse on the CPU first (bench/NOTES.md, "Rehearsals"). Knobs: TOTAL_S (560), RUNS
# ("8:--scan 16:--scan 8:--no-scan"), TRAIN_ARGS (more bench/train_step.py flags).
set -u
OUT=${OUT:-/tmp/train_out}; mkdir -p "$OUT"
START=$(date +%s)
TOTAL=${TOTAL_S:-560}
export BENCH_DEADLINE=$((START + TOTAL - 10))
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
[ -d .whlcore ] && source bench/device_env.sh
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv,noheader \
  | tee "$OUT/gpu.txt"
FLAGS=$(mktemp -d)
prev=""; tags=()
for run in ${RUNS:-8:--scan 16:--scan 8:--no-scan}; do tags+=("$run"); done
i=0
for run in "${tags[@]}"; do
  b=${run%%:*}; flags=""; [ "$run" != "$b" ] && flags=${run#*:}
  tag="b$b${flags:+_${flags#--}}"
  if [ -z "$prev" ]; then  # the first run waits for every other compile to finish
    wait_for=""
    for other in "${tags[@]:1}"; do
      ob=${other%%:*}; of=""; [ "$other" != "$ob" ] && of=${other#*:}
      wait_for+=" $FLAGS/compiled_b$ob${of:+_${of#--}}"
    done
  else
    wait_for="$FLAGS/done_$prev"
  fi
  echo "== $tag: batch $b/device $flags (t=$(( $(date +%s) - START )) s)"
  # shellcheck disable=SC2086
  ( timeout -k 5 $(( TOTAL - ($(date +%s) - START) )) python3 bench/train_step.py \
      --batch-per-device "$b" $flags --remat full --attn auto --steps 10 --warmup 2 \
      --compiled-flag "$FLAGS/compiled_$tag" --wait-for $wait_for --tag "$tag" \
      --out "$OUT/train_$tag.json" ${TRAIN_ARGS:-} 2>&1 \
      | grep --line-buffered -v -e "^W[0-9]\{4\} " -e "^I[0-9]\{4\} " > "$OUT/train_$tag.log"
    touch "$FLAGS/compiled_$tag" "$FLAGS/done_$tag" ) &
  prev=$tag; i=$((i + 1))
done
# Progress while they run: each run's newest stage line, every 30 s.
while [ -n "$(jobs -r)" ]; do
  sleep 30
  for run in "${tags[@]}"; do
    b=${run%%:*}; flags=""; [ "$run" != "$b" ] && flags=${run#*:}; tag="b$b${flags:+_${flags#--}}"
    echo "t=$(( $(date +%s) - START )) s $tag: $(grep '^\[' "$OUT/train_$tag.log" 2>/dev/null | tail -1)"
  done
done
wait
for f in "$OUT"/train_*.log; do echo "== $f"; grep -e '^\[' -e Error -e error "$f" | tail -25; done
python3 bench/summarize.py --train "$OUT" 2>&1 | tee "$OUT/summary.txt"
echo "== done in $(( $(date +%s) - START )) s"
