#!/usr/bin/env bash
# Rebuilds, on this (Python 3.11, x86-64) host, the git-ignored folders that device calls
# carry, so a fresh checkout needs one command before its first `run`:
#   bash bench/make_carry.sh            # all of them
#   bash bench/make_carry.sh core grain # some: core grain sim ref warp
# What each holds and why: bench/NOTES.md (".whlcore", "Wheels for the Grain path",
# "Running it") and bench/device_sim.sh's header (.whl1 / .whl2). Every wheel is for the
# device image (CPython 3.12, manylinux x86-64). A folder that already exists is left alone
# (delete it to rebuild). Sizes are printed at the end: one call carries 64 MiB at most.
# .whlcache/caches.tar.xz holds compile caches: the ones a device call of
# bench/device_first_hour.sh returned in $OUT (copy it in by hand: Warp's kernels and that
# card's XLA executables), or, built here by the part "warp" (~6 min), Warp's CUDA kernels
# for sm_90 (H100 / H200) alone, compiled on this CPU while the first hour's rehearsal runs
# (bench/warp_aot/sitecustomize.py): the ~3 min a fresh GPU spends compiling them mostly go.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
WHAT=${*:-core grain sim ref warp}
# The device's MuJoCo / MJX / Warp: the wheels of "sim" and the kernels of "warp" must agree.
MUJOCO_PINS="mujoco==4.0.1 mujoco-core==4.0.1 mujoco-mjx==3.17.0"
WARP_PIN=warp-lang==1.20.1
dl() {  # dl DIR NAME==VERSION...: cp312 manylinux wheels, no dependencies
  local dir=$1; shift
  "$PY" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_24_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux2010_x86_64 --platform any -d "$dir" "$@"
}
t0=$SECONDS
say() { printf '[%4d s] %s\n' $((SECONDS - t0)) "$*"; }

for w in $WHAT; do case $w in
core)
  [ -d .whlcore ] && { say ".whlcore exists"; continue; }
  say ".whlcore: tyro and what the trainer's entry points lack on the image"
  dl .whlcore tyro==1.0.17 docstring_parser==0.18.0 typeguard==4.7.0 tensorboardX==2.6.5 ;;
grain)
  [ -d .whlgrain ] && { say ".whlgrain exists"; continue; }
  # The five the device image lacks (pillow, psutil, fsspec and zipp are there, KINDS.md):
  # 11.1 MiB instead of 18.3, room in the call for .whlcache. GRAIN_ALL=1: all nine.
  say ".whlgrain: the grain backend's wheels"
  dl .whlgrain array_record==0.10.0 grain==0.2.18 simplejpeg==1.9.0 portpicker==1.6.0 \
    importlib_resources==7.1.0
  [ "${GRAIN_ALL:-0}" = 1 ] && dl .whlgrain pillow==13.0.0 psutil==7.2.2 fsspec==2026.9.0 zipp==4.1.2 ;;
sim)
  [ -d .whl1 ] && [ -d .whl2 ] && { say ".whl1 / .whl2 exist"; continue; }
  say ".whl1 / .whl2: MuJoCo 4.0.1, MJX, Warp 1.20.1, trimesh, tyro; robosuite's Panda"
  tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
  # shellcheck disable=SC2086  # the pin list splits on purpose
  dl "$tmp/whl" $MUJOCO_PINS $WARP_PIN trimesh \
    tyro==1.0.17 docstring-parser==0.18.0 typeguard==4.7.0
  "$PY" -m pip install -q --no-deps --no-compile --only-binary=:all: --target "$tmp/site" \
    --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64 \
    --platform manylinux_2_27_x86_64 --platform any $(ls "$tmp"/whl/*.whl | grep -v warp_lang)
  rm -rf "$tmp/site/mujoco/mjx/test_data"  # MJX's own test models and meshes (5 MB of xz)
  (cd "$tmp" && unzip -q whl/warp_lang-*.whl -d warp_unz)
  rm -rf "$tmp"/warp_unz/warp/tests "$tmp"/warp_unz/warp/examples "$tmp"/warp_unz/warp/bin/warp-clang.so
  mv "$tmp"/warp_unz/warp/bin/warp.so "$tmp"/warp.so  # too big for one chunk: split below
  cp -r "$tmp"/warp_unz/warp "$tmp"/warp_unz/warp_lang-*.dist-info "$tmp/site/"
  mkdir -p .whl1 .whl2
  tar -cf - -C "$tmp/site" . | xz -6 -T2 > .whl1/site312.tar.xz
  xz -6 -T2 -c "$tmp/warp.so" > "$tmp/warp.so.xz"
  split -b 49000000 -d -a 2 "$tmp/warp.so.xz" "$tmp/warp.so.xz.part"
  mv "$tmp/warp.so.xz.part00" .whl1/; mv "$tmp"/warp.so.xz.part0[1-9] .whl2/
  # robosuite's Panda and gripper MJCF with meshes, as a stub package (the image has no robosuite)
  # find_spec, not import: robosuite's __init__ needs cv2, which nothing else here does
  rs=$("$PY" -c 'import importlib.util as u; print(u.find_spec("robosuite").submodule_search_locations[0])')
  mkdir -p "$tmp/rs/robosuite/models/assets/robots" "$tmp/rs/robosuite/models/assets/grippers/meshes"
  : > "$tmp/rs/robosuite/__init__.py"
  cp -r "$rs/models/assets/robots/panda" "$tmp/rs/robosuite/models/assets/robots/"
  cp "$rs/models/assets/grippers/panda_gripper.xml" "$tmp/rs/robosuite/models/assets/grippers/"
  cp -r "$rs/models/assets/grippers/meshes/panda_gripper" "$tmp/rs/robosuite/models/assets/grippers/meshes/"
  tar -cf - -C "$tmp/rs" robosuite | xz -6 > .whl2/robosuite_panda.tar.xz
  rm -rf "$tmp"; trap - EXIT ;;
ref)
  [ -d .ref ] && { say ".ref exists"; continue; }
  say ".ref: the reference GAM code and the packages it imports, for bench/inference_torch.py"
  mirror=${GAM_MIRROR:-/work/.mirror/cvlab-kaist+Geometric-Action-Model/repo}
  [ -d "$mirror" ] || { echo "no mirror of cvlab-kaist/Geometric-Action-Model at $mirror" \
    "(the fetch tool: github:cvlab-kaist/Geometric-Action-Model; or set GAM_MIRROR)" >&2; exit 1; }
  mkdir -p .ref/site
  git -C "$mirror" archive --format=tar --prefix=Geometric-Action-Model/ HEAD src/robot LICENSE README.md \
    | tar -x -C .ref
  sp=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  for p in depth_anything_3 omegaconf addict; do cp -r "$sp/$p" .ref/site/; done
  find .ref/site -name __pycache__ -prune -exec rm -rf {} + ;;
warp)
  [ -f .whlcache/caches.tar.xz ] && { say ".whlcache/caches.tar.xz exists"; continue; }
  say ".whlcache: Warp's sm_90 kernels from a CPU rehearsal of the first hour (~6 min)"
  have=$("$PY" -c 'import warp; print(warp.__version__)')
  [ "warp-lang==$have" = "$WARP_PIN" ] || { echo "make_carry warp: this Python has Warp $have," \
    "the device $WARP_PIN: the kernels would not match (install $WARP_PIN here)" >&2; exit 1; }
  tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
  # The device's MuJoCo for this Python, ahead of the venv's: MJX-Warp's kernel sources
  # (and so their hashes) are the device's.
  # shellcheck disable=SC2086
  "$PY" -m pip install -q --no-deps --target "$tmp/mj" $MUJOCO_PINS
  mkdir -p "$tmp/cache/warp_cache"
  PYTHONPATH="$PWD/bench/warp_aot:$tmp/mj:$PWD/bench/no_tensorflow" WARP_AOT_ARCH=90 \
    WARP_AOT_LOG="$tmp/aot.log" WARP_CACHE_PATH="$tmp/cache/warp_cache" CACHES=0 \
    GAM_NO_TF_LOG="$tmp/no_tf.log" PYTHON="$PY" OUT="$tmp/out" WORKROOT="$tmp/w" BUDGET_S=3000 \
    FIRST_HOUR_ARGS="--steps 2 --batch-size 8 --demos.episodes 1 --demos.num-envs 10 \
      --eval.final-suite lift_can --eval.final-episodes 1 --eval.num-envs 2 \
      --eval.final-video-envs 2 --log.every 1" \
    bash bench/device_first_hour.sh > "$tmp/run.log" 2>&1 \
    || { tail -30 "$tmp/run.log" >&2; echo "make_carry warp: the rehearsal failed ($tmp/run.log)" >&2; exit 1; }
  # The demonstrations step every task; one evaluated task suffices: the modules do not
  # depend on the task, the number of worlds or the image side (bench/NOTES.md).
  # Only the modules built for the GPU travel (not the CPU objects of the rehearsal itself).
  (cd "$tmp/cache/warp_cache"/*/ && for d in */; do ls "$d" | grep -q '\.sm90\.' || rm -rf "$d"; done)
  n=$(find "$tmp/cache" -name '*.sm90.cubin' | wc -l)
  [ "$n" -gt 0 ] || { echo "make_carry warp: no module was compiled for the GPU ($tmp/aot.log)" >&2; exit 1; }
  mkdir -p .whlcache
  tar -cf - -C "$tmp/cache" warp_cache | xz -6 -T2 > .whlcache/caches.tar.xz
  say ".whlcache/caches.tar.xz: $n modules for sm_90 ($(grep -c compiled "$tmp/aot.log") compiles," \
    "$(awk -F'\t' '{s += $4} END {printf "%.0f", s}' "$tmp/aot.log") s of NVRTC here)"
  rm -rf "$tmp"; trap - EXIT ;;
*) echo "make_carry: unknown part '$w' (core grain sim ref warp)" >&2; exit 2 ;;
esac; done
say "sizes (MiB; one call carries at most 64 with the tracked tree):"
for d in .whlcore .whlgrain .whl1 .whl2 .ref .whlcache; do
  [ -d $d ] && printf '  %-10s %6.1f\n' $d "$(du -sb $d | awk '{print $1 / 1048576}')"
done
printf '  %-10s %6.1f\n' tracked "$(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | awk '{print $1 / 1048576}')"
