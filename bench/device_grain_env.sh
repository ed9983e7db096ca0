#!/usr/bin/env bash
# Source on the GPU device machine (after bench/device_env.sh) for the grain data
# backend: installs, from wheels carried in .whlgrain/, only the modules the image
# lacks, into /tmp/site (nothing in the image is replaced). No TensorFlow is needed.
#   carry: [".whlcore", ".whlgrain"];
#   command: source bench/device_env.sh && source bench/device_grain_env.sh && python3 ...
# The wheels (Python 3.12, manylinux x86_64) are listed with their sizes in bench/NOTES.md,
# "Wheels for the Grain path"; copy them into .whlgrain/ (git-ignored) before the call.
mkdir -p /tmp/site
case ":${PYTHONPATH:-}:" in *":/tmp/site:"*) ;; *) export PYTHONPATH="$PWD:/tmp/site${PYTHONPATH:+:$PYTHONPATH}" ;; esac
# module:wheel-name-prefix, dependencies first
for pair in psutil:psutil- portpicker:portpicker- zipp:zipp- importlib_resources:importlib_resources- \
    fsspec:fsspec- PIL:pillow- simplejpeg:simplejpeg- array_record:array_record- grain:grain-; do
  mod=${pair%%:*}; pre=${pair##*:}
  if ! ${PYTHON:-python3} -c "import $mod" 2>/dev/null; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whlgrain/${pre}*.whl \
      && echo "device_grain_env: installed $mod from .whlgrain"
  fi
done
${PYTHON:-python3} - <<'PY'
import sys
import grain, simplejpeg, PIL
from array_record.python.array_record_module import ArrayRecordReader  # noqa: F401
from grain.sources import ArrayRecordDataSource  # noqa: F401
from etils import epath  # noqa: F401  (array_record's data source reads paths through it)
print(f"device_grain_env: python {sys.version.split()[0]} grain {grain.__version__} "
      f"simplejpeg {simplejpeg.__version__} pillow {PIL.__version__}; "
      f"tensorflow imported: {'tensorflow' in sys.modules}")
PY
