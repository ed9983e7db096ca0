#!/usr/bin/env bash
# Issue 9/10/11 GPU checks in one device call (< 9.5 min): the attention GPU tests (cuDNN at
# GAM's odd lengths, forward + gradient), then one gam-giant pretraining step through the
# trainer's own step and sharding code at per-device batch 8 (blocks unrolled, then scanned)
# and 16 (scanned), bf16, remat full, attention auto, one GPU. JSON and logs go to $OUT.
#   run(command="bash bench/device_train.sh")      (nothing to carry)
set -u
OUT=${OUT:-/tmp/train_out}; mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
START=$(date +%s)
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv,noheader | tee "$OUT/gpu.txt"
python3 -c "import jax, jaxlib; print('jax', jax.__version__, jaxlib.__version__, jax.devices())"
echo "== attention GPU tests"
XLA_PYTHON_CLIENT_PREALLOCATE=false timeout ${ATTN_S:-170} python3 -m pytest -q -m gpu -o addopts='' \
  -p no:cacheprovider tests/nn/test_attention.py -s 2>&1 | grep -v "^W[0-9]\{4\}" > "$OUT/attention_gpu.log"
tail -45 "$OUT/attention_gpu.log"
# "BATCH[:FLAGS]" per run: unrolled vs scanned blocks at batch 8, then scan at 16.
for run in ${RUNS:-8:--no-scan 8:--scan 16:--scan}; do
  b=${run%%:*}; flags=""; [ "$run" != "$b" ] && flags=${run#*:}
  tag="b$b${flags:+_${flags#--}}"
  left=$(( ${TOTAL_S:-560} - ($(date +%s) - START) ))
  [ "$left" -lt 60 ] && { echo "== $tag skipped ($left s left)"; continue; }
  echo "== gam-giant train step, per-device batch $b $flags ($left s left)"
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.95 timeout "$left" python3 bench/train_step.py \
    --batch-per-device "$b" --remat full --attn auto --steps 8 --warmup 2 $flags ${TRAIN_ARGS:-} \
    --out "$OUT/train_$tag.json" 2>&1 | grep -v "^W[0-9]\{4\}\|^I[0-9]\{4\}" | tail -5
done
echo "== done in $(( $(date +%s) - START )) s"
