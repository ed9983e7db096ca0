#!/bin/bash
# The simulator's GPU run (device machine: Python 3.12, JAX 0.11.2, no MuJoCo/Warp).
# MuJoCo, MJX, Warp and tyro travel as carried chunks (see docs/sim.md, "GPU benchmark"):
#   .whl1/site312.tar.xz        site-packages for Python 3.12 without warp.so (8 MB)
#   .whl1/warp.so.xz.part00     warp.so, xz-compressed, first 49 MB
#   .whl2/warp.so.xz.part01     the rest (carried by a second call while the machine is warm)
#   .whl2/robosuite_panda.tar.xz robosuite's Panda + gripper MJCF and meshes (a stub package)
# Usage: bash bench/device_sim.sh [sizes...]; writes JSON and logs under $OUT.
#        bash bench/device_sim.sh determinism [sim_determinism.py flags]: the same seeds twice.
# Two back-to-back `run` calls within the 30 s the machine stays warm. Carried paths do not
# survive into the next call, so the first copies its chunk to /tmp, where this script
# also looks:
#   run(carry=[".whl1"], command="mkdir -p /tmp/whl1 && cp .whl1/* /tmp/whl1/")
#   run(carry=[".whl2"], command="BENCH_ARGS=--no-physics bash bench/device_sim.sh 1024 256 64 16")
# Rebuilding the chunks on the (Python 3.11) host, all wheels for cp312:
#   pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#     --platform manylinux_2_28_x86_64 --platform any -d .whl mujoco==4.0.1 mujoco-core==4.0.1 \
#     mujoco-mjx==3.17.0 warp-lang==1.20.1 trimesh tyro==1.0.17 docstring-parser typeguard
#   pip install --no-deps --no-compile --only-binary=:all: --target /tmp/site312 \
#     --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64 \
#     --platform manylinux_2_27_x86_64 --platform any <those wheels except warp-lang>
#   unzip the warp-lang wheel, delete warp/tests, warp/examples and warp/bin/warp-clang.so (CPU
#   kernels only), move warp/bin/warp.so out, copy warp/ and its .dist-info into /tmp/site312;
#   tar -cf - -C /tmp/site312 . | xz -6 > .whl1/site312.tar.xz
#   xz -6 -c warp.so > warp.so.xz && split -b 49000000 -d -a 2 warp.so.xz warp.so.xz.part
#   (part00 -> .whl1/, part01 -> .whl2/); robosuite_panda.tar.xz holds robosuite/__init__.py
#   (empty) and models/assets/{robots/panda, grippers/panda_gripper.xml,
#   grippers/meshes/panda_gripper}. .whl1/ .whl2/ are listed in .git/info/exclude.
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
# (a CPU rehearsal with MuJoCo installed skips the carried site: PATH=.venv/bin:$PATH)
python3 -c "import mujoco, warp" 2>/dev/null || source bench/device_sim_env.sh || exit 1
python3 -c "import jax, mujoco, warp; print('jax', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__, 'warp', warp.config.version)" || exit 1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
if [ "${1:-}" = determinism ]; then
  # The scripted expert evaluated twice with the same seeds (bench/sim_determinism.py):
  #   run(carry=[".whl2"], command="bash bench/device_sim.sh determinism")
  shift
  export WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/warp_cache}  # the first hour's kernels, if there
  timeout ${BENCH_TIMEOUT:-480} python3 bench/sim_determinism.py --episodes ${EPISODES:-10} \
    --num-envs ${NUM_ENVS:-100} --out "$OUT" "$@" 2>&1 | grep --line-buffered -v "^Module " \
    | tee "$OUT/run.log"
  exit "${PIPESTATUS[0]}"
fi
SIZES=${*:-16 64 256 1024}
timeout ${BENCH_TIMEOUT:-480} python3 bench/sim.py --num-envs $SIZES --steps ${STEPS:-32} \
  --out "$OUT/sim_mjx_gpu.json" ${BENCH_ARGS:-} 2>&1 | grep --line-buffered -v "^Module " | tee "$OUT/bench.log"
ls -la "$OUT"
