#!/bin/bash
# A first-hour run's newest policy evaluated again on the warm machine that trained it, with
# the run's own final-evaluation settings (suites, episodes, worlds, seed, video; bench/
# first_hour.py --eval-args) and more launch/evaluate.py flags, e.g. the chunk executed open
# loop per policy call: does replanning every 4 control steps instead of the model's C 8 help
# the grasps?
#   WORK=/tmp/first_hour/full bash bench/device_reevaluate.sh chunk4 --chunk 4
# (carry nothing: the call after bench/device_first_hour.sh finds the unpacked sites, the
# compile caches and the run in /tmp). $OUT: report_<tag>.json (the simulator's report),
# rollouts_<tag>.png (PNG=0: not; a call returns 8 files); the log goes to stdout and
# $WORK/evaluate_<tag>.log. Knobs: WORK (/tmp/first_hour/full), TOTAL_S (540: evaluate.py's
# deadline), PYTHON (python3).
# CPU rehearsal (a rehearsal run of bench/device_first_hour.sh's header in /tmp/fh/w):
#   PYTHON=.venv/bin/python OUT=/tmp/fh/re WORK=/tmp/fh/w/full bash bench/device_reevaluate.sh chunk4 --chunk 4
set -u
[ $# -ge 1 ] || { echo "usage: bash bench/device_reevaluate.sh TAG [launch/evaluate.py flags]" >&2; exit 2; }
TAG=$1; shift
OUT=${OUT:-/tmp/reevaluate_out}
mkdir -p "$OUT"
PY=${PYTHON:-python3}
WORK=${WORK:-/tmp/first_hour/full}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TF_CPP_MIN_LOG_LEVEL=2
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
START=$(date +%s)
say() { echo "== [$(printf '%4d' $(( $(date +%s) - START ))) s] $*"; }

say "environment"
if ! $PY -c "import mujoco, warp" 2>/dev/null; then source bench/device_sim_env.sh || exit 3; fi
[ -d .whlcore ] && source bench/device_env.sh
{ read -r POLICY; read -r FINAL_ARGS; read -r _; } < <($PY -m bench.first_hour "$WORK" --eval-args)
[ -n "$POLICY" ] || { say "no policy directory in $WORK"; exit 3; }
say "evaluating $POLICY: $FINAL_ARGS $*"
# shellcheck disable=SC2086  # the flag list splits on purpose
timeout -s TERM "${TOTAL_S:-540}" $PY launch/evaluate.py "$POLICY" $FINAL_ARGS "$@" \
  --out "$WORK/eval_$TAG" 2>&1 | grep --line-buffered -v "it/s\|step/s" | tee "$WORK/evaluate_$TAG.log"
RC=${PIPESTATUS[0]}
cp "$WORK/eval_$TAG/report.json" "$OUT/report_$TAG.json" 2>/dev/null
[ "${PNG:-1}" = 1 ] && cp "$WORK/eval_$TAG/rollouts.png" "$OUT/rollouts_$TAG.png" 2>/dev/null
say "evaluate.py exited $RC"
exit "$RC"
