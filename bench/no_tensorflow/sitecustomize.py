"""Hides TensorFlow from every Python process started with this folder on PYTHONPATH.

For rehearsing, on a machine that has TensorFlow, what the GPU device image does without
it (``bench/device_first_hour.sh``'s CPU rehearsal, ``tests/train/test_first_hour_no_tf.py``).
Python imports ``sitecustomize`` at start-up from the first folder of ``sys.path`` holding
one, so child processes (``launch/make_demos.py``, ``launch/evaluate.py``) inherit it
through the environment. The mechanism is tests/data/test_grain_no_tensorflow.py's: the path
finder is replaced by one that does not see these packages, so ``import tensorflow`` fails
with ModuleNotFoundError and ``importlib.util.find_spec`` returns None, as on a machine
without TensorFlow (raising from the finder instead would break libraries that merely probe).

``GAM_NO_TF_LOG=FILE`` appends one line ``PID NAME SCRIPT FILE:LINE`` per import that was
refused (the importing frame outside importlib), so a caller can tell "nothing asked for
TensorFlow" from "something probed and went on", and who did.
"""

import os
import sys
import traceback
from importlib.machinery import PathFinder

BLOCKED = ("tensorflow", "tensorflow_datasets", "tf_keras", "keras")


class HideTensorFlow(PathFinder):
    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            log = os.environ.get("GAM_NO_TF_LOG")
            if log:
                frames = [f for f in traceback.extract_stack() if "importlib" not in f.filename]
                where = f"{frames[-2].filename}:{frames[-2].lineno}" if len(frames) > 1 else "?"
                script = sys.argv[0] if sys.argv else "?"
                with open(log, "a") as f:
                    f.write(f"{os.getpid()} {name} {script or '-c'} {where}\n")
            return None
        return PathFinder.find_spec(name, path, target)


sys.meta_path[:] = [HideTensorFlow if f is PathFinder else f for f in sys.meta_path]
