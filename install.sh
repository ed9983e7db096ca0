#!/usr/bin/env bash
# Creates .venv (or uses $VENV) and installs gam_jax with every extra, CPU-only.
#   bash install.sh            # everything: torch, data, sim, dev
#   EXTRAS=dev bash install.sh # a lighter install
# Two reference packages go in as code, not as dependencies: their modules are copied into
# site-packages without their distribution records, because their declared requirements
# would break the environment and make `pip check` fail: depth-anything-3 pulls a CUDA
# torch, xformers and GBs of viewers and pins numpy<2 (the bare network, what the parity
# tests run, needs only omegaconf, einops, addict); robosuite pulls mink, numba, OpenCV and
# more (we only read its Panda MJCF assets). `pip check` then speaks for what we depend on.
set -euo pipefail
cd "$(dirname "$0")"
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-torch,data,sim,dev}
PY=${PYTHON:-python3}
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e ".[${EXTRAS}]"
ref_code() {  # ref_code NAME==VERSION: the package's modules, no record (see above)
  local tmp sp
  tmp=$(mktemp -d)
  "$VENV/bin/python" -m pip install -q --no-deps --no-compile --target "$tmp" "$1"
  # An earlier install.sh installed it as a distribution: remove that record and its files.
  "$VENV/bin/python" -m pip uninstall -q -y "${1%%==*}" >/dev/null 2>&1 || true
  sp=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  find "$tmp" -mindepth 1 -maxdepth 1 ! -name '*.dist-info' ! -name bin -exec cp -r {} "$sp/" \;
  rm -rf "$tmp"
}
case ",$EXTRAS," in *,torch,*) ref_code "depth-anything-3==0.1.1" ;; esac
case ",$EXTRAS," in *,sim,*) ref_code "robosuite==1.5.2" ;; esac
echo "gam_jax installed in $VENV ($("$VENV/bin/python" -c 'import jax; print("jax", jax.__version__)'))"
