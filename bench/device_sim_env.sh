#!/bin/bash
# Source on the GPU device machine to make MuJoCo, MJX, Warp and tyro importable (the image
# has none of them): unpacks the carried chunks .whl1/ (or /tmp/whl1, copied there by an
# earlier call) and .whl2/ into /tmp/gam_site once, then puts it and the repo on PYTHONPATH.
# How the chunks are built: bench/device_sim.sh's header. Returns 1 when a chunk is missing.
SITE=${SITE:-/tmp/gam_site}
if [ ! -f "$SITE/warp/bin/warp.so" ]; then
  python3 - "$SITE" <<'PY' || return 1
import glob, lzma, os, shutil, sys, tarfile
site = sys.argv[1]
w1 = ".whl1" if os.path.isfile(".whl1/site312.tar.xz") else "/tmp/whl1"
if not os.path.isfile(f"{w1}/site312.tar.xz"):
    sys.exit(f"device_sim_env: no .whl1/site312.tar.xz nor /tmp/whl1 (see bench/device_sim.sh)")
with tarfile.open(f"{w1}/site312.tar.xz") as t:
    t.extractall(site)
parts = sorted(glob.glob(f"{w1}/warp.so.xz.part*")) + sorted(glob.glob(".whl2/warp.so.xz.part*"))
print("warp.so parts:", parts)
with open("/tmp/warp.so.xz", "wb") as out:
    for p in parts:
        with open(p, "rb") as f:
            shutil.copyfileobj(f, out)
with lzma.open("/tmp/warp.so.xz") as f, open(f"{site}/warp/bin/warp.so", "wb") as out:
    shutil.copyfileobj(f, out, 1 << 24)
with tarfile.open(".whl2/robosuite_panda.tar.xz") as t:  # robosuite's Panda assets only
    t.extractall(site)
PY
fi
export PYTHONPATH="$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}"
