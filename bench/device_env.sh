#!/usr/bin/env bash
# Source on the GPU device machine (bare image: its own python3, jax, torch) to make
# gam_jax importable there. Installs, from wheels carried in .whlcore/, only the
# modules the image lacks, into /tmp/site (nothing in the image is replaced).
#   carry: [".whlcore"];  command: source bench/device_env.sh && python3 ...
SITE=${DEVICE_SITE:-/tmp/site}  # a local rehearsal can point this elsewhere
mkdir -p "$SITE"
export PYTHONPATH="$PWD:$SITE${PYTHONPATH:+:$PYTHONPATH}"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
# module:wheel-name-prefix
for pair in flax:flax- optax:optax- chex:chex- einops:einops- msgpack:msgpack- \
    treescope:treescope- toolz:toolz- tyro:tyro- docstring_parser:docstring_parser- \
    typeguard:typeguard- shtab:shtab- pytest:pytest-[0-9] pytest_timeout:pytest_timeout- \
    pluggy:pluggy- iniconfig:iniconfig- safetensors:safetensors- tqdm:tqdm- etils:etils- \
    rich:rich- pygments:pygments- markdown_it:markdown_it_py- mdurl:mdurl- yaml:pyyaml- \
    cloudpickle:cloudpickle- filelock:filelock- absl:absl_py- typing_extensions:typing_extensions- \
    opt_einsum:opt_einsum- tensorboardX:tensorboardx-; do
  mod=${pair%%:*}; pre=${pair##*:}
  whl=$(ls .whlcore/${pre}*.whl 2>/dev/null | head -1)
  if [ -n "$whl" ] && ! ${PYTHON:-python3} -c "import $mod" 2>/dev/null; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$SITE" "$whl" \
      && echo "device_env: installed $mod from .whlcore"
  fi
done
${PYTHON:-python3} - <<'PY'
import jax, sys
import flax, optax
print(f"device_env: python {sys.version.split()[0]} jax {jax.__version__} flax {flax.__version__} "
      f"optax {optax.__version__} devices {jax.devices()}")
PY
