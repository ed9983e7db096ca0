#!/bin/bash
# Issue 13's GPU recipe in one device call: `launch/pretrain.py --preset first-hour-gpu` from
# scratch (scripted-expert demonstrations, training, the final MJX evaluation on the nominal
# and camera:3 suites), then one JSON record per suite in $OUT/first_hour_<variant>.json
# (suite, level, success_rate, episodes, device, config, train_minutes, ...; bench/first_hour.py).
#   bash bench/device_first_hour.sh            # variant "full": the preset as it is
#   bash bench/device_first_hour.sh ablation   # variant "no-future-losses": lambda_feat = lambda_depth = 0
#
# What the device image lacks and this script needs (it checks first and exits 3 naming them):
#   mujoco, mujoco.mjx, warp, tyro   the carried chunks of bench/device_sim_env.sh (.whl1, .whl2)
#   tensorflow, tensorflow_datasets  the RLDS pipeline that writes and reads the demonstrations;
#                                    put a Python 3.12 site with both at $TF_SITE (/tmp/tf_site)
#   tensorboardX                     optional: without it TensorBoard logging is turned off
#   av (PyAV)                        optional: without it no rollouts.mp4 (the PNG still comes)
# flax/optax/orbax/chex and friends are in the image (or come from .whlcore via
# bench/device_env.sh when that folder is carried).
#
# Knobs (environment): PRESET (first-hour-gpu), PYTHON (python3), BUDGET_S (seconds for
# pretrain.py, SIGTERM after it: 450), EVAL_RESERVE_S (seconds kept for a separate evaluation
# when training was cut short: 90; both together stay inside a 600 s call), WORKROOT
# (/tmp/first_hour), FIRST_HOUR_ARGS (more
# pretrain.py flags). A CPU smoke test at tiny scale (minutes on 2 cores):
#   PYTHON=.venv/bin/python PRESET=demo BUDGET_S=1500 OUT=/tmp/fh WORKROOT=/tmp/fh/w \
#   FIRST_HOUR_ARGS="--steps 4 --demos.episodes 1 --demos.num-envs 10 --eval.final-suite lift_can \
#   --eval.final-episodes 1 --eval.final-video-envs 2" bash bench/device_first_hour.sh ablation
set -u
OUT=${OUT:-/tmp/first_hour_out}
mkdir -p "$OUT"
VARIANT_ARG=${1:-full}
PY=${PYTHON:-python3}
PRESET=${PRESET:-first-hour-gpu}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false TF_CPP_MIN_LOG_LEVEL=2
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
START=$(date +%s)
case "$VARIANT_ARG" in
  full) VARIANT=full; LOSS_ARGS="" ;;
  ablation) VARIANT=no-future-losses; LOSS_ARGS="--model.loss.lambda-feat 0 --model.loss.lambda-depth 0" ;;
  *) echo "usage: bash bench/device_first_hour.sh [full|ablation]" >&2; exit 2 ;;
esac

if ! $PY -c "import mujoco, warp" 2>/dev/null; then source bench/device_sim_env.sh || exit 3; fi
[ -d .whlcore ] && source bench/device_env.sh
TF_SITE=${TF_SITE:-/tmp/tf_site}
[ -d "$TF_SITE" ] && export PYTHONPATH="$PYTHONPATH:$TF_SITE"
$PY - "$OUT/preflight.json" <<'PY' || exit 3
import importlib, json, sys
need = ["jax", "flax", "optax", "orbax.checkpoint", "tyro", "mujoco", "mujoco.mjx", "warp",
        "tensorflow", "tensorflow_datasets", "PIL", "tqdm"]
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
json.dump({"found": found, "missing": missing}, open(sys.argv[1], "w"), indent=1)
print("preflight:", {k: v for k, v in found.items()})
if missing:
    sys.exit("device_first_hour: cannot run, missing " + "; ".join(missing)
             + " (see this script's header for how each gets onto the device)")
PY
LOG_ARGS=""
$PY -c "import tensorboardX" 2>/dev/null || LOG_ARGS="--log.no-tensorboard"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader

WORK=${WORKROOT:-/tmp/first_hour}/$VARIANT
DATA=${WORKROOT:-/tmp/first_hour}/data   # shared by both variants on a warm machine
echo "== $PRESET ($VARIANT): pretrain.py with a ${BUDGET_S:-450} s budget"
# shellcheck disable=SC2086  # the flag lists split on purpose
timeout -s TERM -k 60 "${BUDGET_S:-450}" $PY launch/pretrain.py --preset "$PRESET" \
  --workdir "$WORK" --data.data-dir "$DATA" $LOSS_ARGS $LOG_ARGS \
  ${FIRST_HOUR_ARGS:-} 2>&1 | grep --line-buffered -v "^W[0-9]\{4\}\|^I[0-9]\{4\}" | tee "$OUT/pretrain_$VARIANT.log"
if [ ! -f "$WORK/eval/report.json" ]; then
  # Training was cut short (SIGTERM: the trainer saved a policy directory) or failed: evaluate
  # the newest policy directory with what time is left, the same settings as the final one.
  POLICY=$(ls -d "$WORK"/policy_* 2>/dev/null | awk -F_ '{print $NF, $0}' | sort -n | tail -1 | cut -d' ' -f2-)
  LEFT=$(( ${BUDGET_S:-450} + ${EVAL_RESERVE_S:-90} - ($(date +%s) - START) ))
  if [ -n "$POLICY" ] && [ "$LEFT" -gt 30 ]; then
    echo "== no final evaluation: evaluating $POLICY ($LEFT s left)"
    EV=$($PY -c "import dataclasses as d, json, sys
from gam_jax.train.evaluation import final_sim_config
from gam_jax.train.trainer import load_run_config
c = load_run_config(sys.argv[1]); e = final_sim_config(c)
print(' '.join(['--suite', e.suite, '--episodes', str(e.episodes), '--seed', str(e.seed),
  '--num-envs', str(c.eval.num_envs), '--video-envs', str(e.video_envs), '--perturb', *e.perturb]))" "$WORK")
    # shellcheck disable=SC2086
    timeout -s TERM "$LEFT" $PY launch/evaluate.py "$POLICY" $EV --out "$WORK/eval" 2>&1 \
      | tee "$OUT/evaluate_$VARIANT.log"
  fi
fi
cp "$WORK/report.json" "$OUT/run_report_$VARIANT.json" 2>/dev/null
cp "$WORK/eval/rollouts.png" "$OUT/rollouts_$VARIANT.png" 2>/dev/null
cp "$WORK/plots/loss.png" "$OUT/loss_$VARIANT.png" 2>/dev/null
$PY -m bench.first_hour "$WORK" --variant "$VARIANT" --out "$OUT/first_hour_$VARIANT.json" || exit 4
echo "== done in $(( $(date +%s) - START )) s"
