#!/usr/bin/env bash
# The main job on one GPU in one device call (< 9.5 min): launch/pretrain.py --preset
# gam-giant-pretrain on synthetic data (batch 8, one GPU, random init, T5 random):
# trained, SIGTERM once checkpoint 10 is on disk, rerun, resumed, finished at step 30
# with its policy directory; then, in the time left (CKPT_S, 70 s kept for it), the
# trainer's checkpoint save / restore of a gam-giant state (bench/pretrain_resume.py). JAX's persistent compilation cache is on, so the rerun
# reads the step the first run compiled. $OUT: checkpoint_io.json, main_job.json,
# pretrain_first.log, pretrain_resumed.log.
#   run(carry=[".whlcore"], command="bash bench/device_pretrain.sh")
# Rehearse on the CPU first (bench/NOTES.md, "Rehearsals"). Knobs: TOTAL_S (560),
# CKPT_S (70), PRESET (gam-giant-pretrain), RESUME_ARGS (more bench/pretrain_resume.py
# flags, e.g. --steps 20 --every 8).
set -u
OUT=${OUT:-/tmp/pretrain_out}; mkdir -p "$OUT"
START=$(date +%s)
TOTAL=${TOTAL_S:-560}
export BENCH_DEADLINE=$((START + TOTAL - 10))
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TF_CPP_MIN_LOG_LEVEL=2
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/gam_jax_xla_cache}
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
[ -d .whlcore ] && source bench/device_env.sh
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null
P=${PRESET:-gam-giant-pretrain}
echo "== main job (t=$(( $(date +%s) - START )) s)"
timeout -k 5 $(( TOTAL - ${CKPT_S:-70} - ($(date +%s) - START) )) python3 bench/pretrain_resume.py \
  --preset "$P" --parts main_job --seconds $(( TOTAL - ${CKPT_S:-70} - 15 - ($(date +%s) - START) )) \
  --out "$OUT/main_job.json" ${RESUME_ARGS:-} 2>&1 \
  | grep --line-buffered -v -e "^W[0-9]\{4\} " -e "^I[0-9]\{4\} "
LEFT=$(( TOTAL - ($(date +%s) - START) ))
if [ "$LEFT" -lt 40 ]; then echo "== checkpoint I/O skipped ($LEFT s left)"; exit 0; fi
echo "== checkpoint I/O (t=$(( $(date +%s) - START )) s)"
timeout -k 5 $(( TOTAL - ($(date +%s) - START) )) python3 bench/pretrain_resume.py \
  --preset "$P" --parts checkpoint_io --out "$OUT/checkpoint_io.json" ${RESUME_ARGS:-} 2>&1 \
  | grep --line-buffered -v -e "^W[0-9]\{4\} " -e "^I[0-9]\{4\} "
echo "== done in $(( $(date +%s) - START )) s"
