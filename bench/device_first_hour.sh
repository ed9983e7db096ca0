#!/bin/bash
# Issue 19's GPU result in one device call, without TensorFlow: `launch/pretrain.py --preset
# first-hour-gpu` from scratch (scripted-expert demonstrations written as episode records,
# training through the grain backend, the final MJX evaluation on the nominal and camera:3
# suites), then one JSON record per suite in $OUT/first_hour_<variant>.json (suite, level,
# success_rate, episodes, device, config, train_minutes, stopped, ...; bench/first_hour.py).
#   bash bench/device_first_hour.sh            # variant "full": the preset as it is
#   bash bench/device_first_hour.sh ablation   # variant "no-future-losses": lambda_feat = lambda_depth = 0
#
# The device calls (the carried folders are git-ignored / in .git/info/exclude; sizes in
# bench/NOTES.md, "First hour without TensorFlow"). MuJoCo + Warp (.whl1 55 MB, .whl2 35 MB)
# and the Grain wheels (.whlgrain 18.3 MiB) do not fit one call's 64 MiB together, so a first
# call of a few seconds parks .whl1 in /tmp (the machine stays warm 30 s: make the next call
# at once; if it went back, repeat the first call):
#   run(carry=[".whl1"], command="mkdir -p /tmp/whl1 && cp .whl1/* /tmp/whl1/", timeout_s=120)
#   run(carry=[".whl2", ".whlgrain", ".whlcore", ".whlcache"], command="bash bench/device_first_hour.sh full", timeout_s=600)
#   run(carry=[".whl2", ".whlgrain", ".whlcore", ".whlcache"], command="bash bench/device_first_hour.sh ablation", timeout_s=600)
# (.whlcache/caches.tar.xz: the compile caches an earlier call returned in $OUT, or Warp's sm_90
# kernels built on this CPU by `bash bench/make_carry.sh warp` (~9 min on 2 cores: the first
# hour's demonstrations then take ~116 s instead of ~325 s); optional. A fresh checkout builds
# every carried folder with `bash bench/make_carry.sh`. The four folders and the tracked tree
# share the call's 64 MiB: with a 14.5 MB cache they did not fit (2026-12-24); then park the
# cache first, `run(carry=[".whlcache"], command="ls .whlcache")`: a carried ignored folder
# stays on the warm machine for the calls that follow.)
# The ablation call on the same warm machine reuses the unpacked sites, Warp's kernel cache
# and the demonstrations in $WORKROOT/data (FRESH_DATA=1 writes its own).
#
# What the device image lacks and this script needs (it checks first and exits 3 naming them,
# $OUT/preflight.json, returned when it stops the call):
#   mujoco, mujoco.mjx, warp, tyro   the carried chunks of bench/device_sim_env.sh (.whl1, .whl2)
#   grain, array_record, simplejpeg  .whlgrain via bench/device_grain_env.sh (its pillow,
#                                    psutil, fsspec and zipp wheels are skipped: the image has them)
#   tensorboardX                     optional (.whlcore): without it TensorBoard logging is off
#   av (PyAV)                        optional: without it no rollouts.mp4 (the PNG still comes)
# TensorFlow and tensorflow_datasets are not needed (and not looked for).
#
# Knobs (environment): PRESET (first-hour-gpu), PYTHON (python3), BUDGET_S (seconds from this
# script's start at which training ends, as at its last step: pretrain.py's --time-limit-s;
# 480), EVAL_RESERVE_S (seconds after BUDGET_S for the final evaluation, 110; then pretrain.py
# gets SIGTERM, its trainer saves if still training, and what is left evaluates that policy
# and the training scenes; together inside a 600 s call), WORKROOT (/tmp/first_hour),
# FRESH_DATA (1: new demonstrations per variant), TRAIN_SCENES (1: also evaluate the policy
# on its own demonstrations' scenes, `launch/evaluate.py --demo-layouts`, when the reserve
# has time), REEVAL ("TAG FLAGS": instead evaluate the policy again with more
# launch/evaluate.py flags, e.g. "chunk4 --chunk 4"; bench/device_reevaluate.sh),
# FIRST_HOUR_ARGS (more pretrain.py flags), RUN_TAG (a label for a run of other flags on the
# same demonstrations), XLA_CACHE_MIN_S (5: the shortest compile XLA's persistent cache
# keeps), CACHES (1: keep and return the caches). Each stage line
# carries the seconds since the script started ("== [ 123 s] ..."), pretrain.py's own lines
# the seconds since it started ("[   45 s] ..."). CPU rehearsal at tiny scale with TensorFlow
# hidden from every process (bench/no_tensorflow; 359 s on 2 loaded cores; bench/NOTES.md,
# "First hour without TensorFlow: rehearsal"); BUDGET_S=220 EVAL_RESERVE_S=300 and --steps 400
# rehearse the time limit (training ends at the budget, the trainer evaluates that policy):
#   PYTHONPATH=$PWD/bench/no_tensorflow GAM_NO_TF_LOG=/tmp/fh/no_tf.log PYTHON=.venv/bin/python \
#   OUT=/tmp/fh/out WORKROOT=/tmp/fh/w BUDGET_S=1500 FIRST_HOUR_ARGS="--steps 4 --batch-size 8 \
#   --demos.episodes 1 --demos.num-envs 10 --eval.final-suite lift_can --eval.final-episodes 1 \
#   --eval.num-envs 2 --eval.final-video-envs 2 --log.every 1" bash bench/device_first_hour.sh
set -u
OUT=${OUT:-/tmp/first_hour_out}
mkdir -p "$OUT"
VARIANT_ARG=${1:-full}
PY=${PYTHON:-python3}
PRESET=${PRESET:-first-hour-gpu}
BUDGET_S=${BUDGET_S:-480}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TF_CPP_MIN_LOG_LEVEL=2
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
START=$(date +%s)
say() { echo "== [$(printf '%4d' $(( $(date +%s) - START ))) s] $*"; }
case "$VARIANT_ARG" in
  full) VARIANT=full; LOSS_ARGS="" ;;
  ablation) VARIANT=no-future-losses; LOSS_ARGS="--model.loss.lambda-feat 0 --model.loss.lambda-depth 0" ;;
  *) echo "usage: bash bench/device_first_hour.sh [full|ablation]" >&2; exit 2 ;;
esac
# RUN_TAG names a run of other FIRST_HOUR_ARGS beside an earlier one on a warm machine: its
# own run directory and output files ("full-<tag>"), the same demonstrations.
VARIANT=$VARIANT${RUN_TAG:+-$RUN_TAG}

say "environment"
if ! $PY -c "import mujoco, warp" 2>/dev/null; then source bench/device_sim_env.sh || exit 3; fi
[ -d .whlcore ] && source bench/device_env.sh
[ -d .whlgrain ] && source bench/device_grain_env.sh
# The preflight's JSON comes back only when it stops the call (the call returns 8 files).
mkdir -p "${WORKROOT:-/tmp/first_hour}"
PREFLIGHT=${WORKROOT:-/tmp/first_hour}/preflight.json
GAM_NO_TF_LOG= $PY - "$PREFLIGHT" <<'PY' || { cp "$PREFLIGHT" "$OUT/" 2>/dev/null; exit 3; }  # its own probe of tensorflow is not the run's
import importlib, importlib.util, json, sys
need = ["jax", "flax", "optax", "orbax.checkpoint", "tyro", "mujoco", "mujoco.mjx", "warp",
        "grain", "array_record.python.array_record_module", "simplejpeg", "msgpack", "PIL",
        "tqdm"]
optional = ["tensorboardX", "av"]
found, missing = {}, []
for name in need + optional:
    try:
        m = importlib.import_module(name)
        found[name] = getattr(m, "__version__", "?")
    except Exception as e:  # ImportError, or a broken install
        found[name] = None
        if name in need:
            missing.append(f"{name} ({type(e).__name__}: {e})")
# Not needed; recorded so that a log shows the run did without it.
found["tensorflow (not needed)"] = importlib.util.find_spec("tensorflow") is not None
json.dump({"found": found, "missing": missing}, open(sys.argv[1], "w"), indent=1)
print("preflight:", {k: v for k, v in found.items()})
if missing:
    sys.exit("device_first_hour: cannot run, missing " + "; ".join(missing)
             + " (see this script's header for how each gets onto the device)")
PY
# Compile caches: Warp's CUDA kernels (~230 s of the first call's 322 s of demonstrations on a
# fresh H100) and XLA's executables (the train step: 86-96 s). Both live in /tmp, so a second
# call on the warm machine reads them; the end of this script returns them as
# $OUT/caches.tar.xz, which a later call carries back in .whlcache/ (CACHES=0: neither).
source bench/device_caches.sh
caches_in
WARP_CARRIED=$(warp_modules); touch /tmp/warp_mark_$$
LOG_ARGS=""
$PY -c "import tensorboardX" 2>/dev/null || LOG_ARGS="--log.no-tensorboard"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader

WORK=${WORKROOT:-/tmp/first_hour}/$VARIANT
DATA=${WORKROOT:-/tmp/first_hour}/data   # shared by both variants on a warm machine
[ "${FRESH_DATA:-0}" = 1 ] && DATA=${WORKROOT:-/tmp/first_hour}/data_$VARIANT
# A run directory of an earlier call (the same RUN_TAG: this call resumes its checkpoint):
# its evaluations and report are of an older policy, so they go aside and the records below
# are this call's alone.
for f in "$WORK/eval" "$WORK/eval_demo_layouts" "$WORK/report.json"; do
  [ -e "$f" ] && mv "$f" "$f.before_$START" && say "moved aside: $f (an earlier call's)"
done
EVAL_RESERVE_S=${EVAL_RESERVE_S:-110}
TRAIN_S=$(( BUDGET_S - ($(date +%s) - START) ))
say "$PRESET ($VARIANT): pretrain.py trains for $TRAIN_S s at most (to ${BUDGET_S} s), then evaluates"
# shellcheck disable=SC2086  # the flag lists split on purpose
# The trainer's time limit ends training in time for its own final evaluation; SIGTERM after
# the reserve is the fallback (a step or the evaluation overrunning). --foreground: the
# SIGTERM goes to pretrain.py alone. To the whole group (timeout's default) it also ended
# ptxas mid-compile, and the trainer crashed before saving (2026-12-24; the trainer now also
# saves when a side job fails after a signal).
timeout --foreground -s TERM -k 30 "$(( TRAIN_S + EVAL_RESERVE_S ))" $PY launch/pretrain.py \
  --preset "$PRESET" --workdir "$WORK" --data.data-dir "$DATA" --time-limit-s "$TRAIN_S" \
  $LOSS_ARGS $LOG_ARGS ${FIRST_HOUR_ARGS:-} 2>&1 \
  | grep --line-buffered -v "^W[0-9]\{4\}\|^I[0-9]\{4\}" | tee "$OUT/pretrain_$VARIANT.log"
say "pretrain.py exited ${PIPESTATUS[0]} (124: stopped by SIGTERM after the reserve)"
# The records after every stage (success null where no evaluation ran, "missing" says why):
# a call cut during a later stage still returns what the earlier ones measured.
records() {
  cp "$WORK/report.json" "$OUT/run_report_$VARIANT.json" 2>/dev/null
  cp "$WORK/eval/rollouts.png" "$OUT/rollouts_$VARIANT.png" 2>/dev/null
  cp "$WORK/plots/loss.png" "$OUT/loss_$VARIANT.png" 2>/dev/null
  $PY -m bench.first_hour "$WORK" --variant "$VARIANT" --out "$OUT/first_hour_$VARIANT.json"
}
records >/dev/null 2>&1
# The newest policy directory, and in one Python start the launch/evaluate.py flags of the
# run's final evaluation and of its training-scenes evaluation (bench/first_hour.py).
{ read -r POLICY; read -r FINAL_ARGS; read -r SCENE_ARGS; } < <($PY -m bench.first_hour "$WORK" --eval-args 2>/dev/null)
if [ ! -f "$WORK/eval/report.json" ]; then
  # Training was cut short (SIGTERM: the trainer saved a policy directory) or failed: evaluate
  # the newest policy directory with what time is left, the same settings as the final one.
  LEFT=$(( BUDGET_S + EVAL_RESERVE_S - ($(date +%s) - START) ))
  if [ -n "$POLICY" ] && [ "$LEFT" -gt 30 ]; then
    say "no final evaluation: evaluating $POLICY ($LEFT s left)"
    # shellcheck disable=SC2086  # the flag list splits on purpose
    timeout -s TERM "$LEFT" $PY launch/evaluate.py "$POLICY" ${FINAL_ARGS:-} --out "$WORK/eval" 2>&1 \
      | tee "$OUT/evaluate_$VARIANT.log"
    say "evaluate.py exited ${PIPESTATUS[0]}"
    records >/dev/null 2>&1
  else
    say "no final evaluation and no time or policy for one (policy: ${POLICY:-none}, $LEFT s left)"
  fi
fi
# The same policy on the scenes of its own demonstrations, with what is left of the
# evaluation reserve: success there and not on the fresh scenes above says the policy
# memorised its scenes (TRAIN_SCENES=0: skip). REEVAL="TAG FLAGS" instead evaluates the
# policy once more with the final evaluation's settings and those launch/evaluate.py flags,
# e.g. REEVAL="chunk4 --chunk 4" (bench/device_reevaluate.sh: $OUT/report_chunk4.json).
LEFT=$(( BUDGET_S + EVAL_RESERVE_S - ($(date +%s) - START) ))
if [ -n "${REEVAL:-}" ] && [ -n "$POLICY" ] && [ "$LEFT" -gt 30 ]; then
  say "REEVAL: $REEVAL ($LEFT s left)"
  # shellcheck disable=SC2086  # TAG and flags split on purpose
  WORK=$WORK TOTAL_S=$LEFT OUT=$OUT PYTHON=$PY PNG=0 bash bench/device_reevaluate.sh $REEVAL
fi
LEFT=$(( BUDGET_S + EVAL_RESERVE_S - ($(date +%s) - START) ))
if [ "${TRAIN_SCENES:-1}" = 1 ] && [ -z "${REEVAL:-}" ] && [ -n "$POLICY" ] && [ -n "${SCENE_ARGS:-}" ] && [ "$LEFT" -gt 30 ]; then
  say "training scenes: evaluating $POLICY on its demonstrations' scenes ($LEFT s left)"
  # shellcheck disable=SC2086
  timeout -s TERM "$LEFT" $PY launch/evaluate.py "$POLICY" $SCENE_ARGS \
    --out "$WORK/eval_demo_layouts" 2>&1 | grep -v "it/s\|step/s" | tail -25
  say "evaluate.py --demo-layouts exited ${PIPESTATUS[0]}"
fi
say "records"
records || exit 4
NEW=$(warp_new_since /tmp/warp_mark_$$)
say "Warp's kernel cache: $WARP_CARRIED modules carried or left by an earlier call, $(echo "$NEW" | grep -c .) compiled in this call${NEW:+:}"
[ -n "$NEW" ] && echo "$NEW" | head -20 | sed 's/^/   /'  # a cold cache has ~57: the first 20
# Warp's kernels and XLA's executables in one file, else apart (bench/device_caches.sh; the
# call returns 8 files at most, 16 MB each).
caches_out
say "done"
