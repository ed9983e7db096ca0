"""What reaches the console: gam_jax's own log lines, and the libraries' chatter, which is
quiet unless asked for.

    from gam_jax.utils import console

    console.setup(verbose="--verbose" in sys.argv)  # an entry point, before heavy imports

:func:`setup` is the one place that decides it. Quiet (the default) means:

* native libraries: ``TF_CPP_MIN_LOG_LEVEL=3`` (TensorFlow's and XLA's C++ logs once they
  are set up: the "SEVERE STARVATION" lines of tf.data) and gRPC's, set only where the user
  has not set them, and before those libraries load (they read them once); what TensorFlow
  prints while it loads, before its logging reads that variable (absl's "log messages
  before absl::InitializeLog()" line, oneDNN's notice), is kept off the console
  (:func:`native_stderr_quiet` around the import in ``gam_jax.data.tf_setup``);
* Python loggers of TensorFlow (deprecations) and absl (orbax's "Waiting for previous save")
  at ERROR; TensorFlow's and TFDS' ``DeprecationWarning`` / ``FutureWarning`` ignored;
* Warp (MJX's backend): its banner and per-module lines off and the CUDA-driver warning of its
  native initialisation on a machine without a GPU kept off the console
  (:func:`init_warp`); MJX-Warp's solver overflow prints ("linesearch iterations limit
  reached") off (:func:`sim_overflow_warnings`).

Verbose (``--verbose`` or ``GAM_VERBOSE=1``) leaves all of that as the libraries have it.
:func:`setup` exports ``GAM_VERBOSE`` so that child processes (the demonstrations
``launch/pretrain.py`` writes in a subprocess) follow the parent.

Whatever the verbosity, gam_jax's own ``logging`` lines at INFO and above (a resume, a skipped
checkpoint, the per-step lines without a progress bar) go to stderr through
:func:`log_to_console`, printed above a tqdm bar instead of through it.

Only the standard library is imported here: entry points call this before JAX or TensorFlow.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator

ENV = "GAM_VERBOSE"

# Environment variables native libraries read when they load (quiet values).
_QUIET_ENV = {
    "TF_CPP_MIN_LOG_LEVEL": "3",  # TensorFlow / XLA C++ logs (tsl); errors still raise
    "GRPC_VERBOSITY": "ERROR",
}
# Python loggers set to ERROR when quiet (not JAX's: "no GPU found, falling back to CPU"
# is news a user needs).
_QUIET_LOGGERS = ("tensorflow", "absl")
# Modules whose deprecation / future warnings are hidden when quiet.
_QUIET_WARNING_MODULES = r"(tensorflow|tensorflow_datasets|tf_keras|keras|absl)(\..*)?"


def verbose() -> bool:
    """Whether the libraries' messages are wanted (``GAM_VERBOSE=1``)."""
    return os.environ.get(ENV, "0") not in ("", "0", "false", "False")


def setup(verbose_: bool | None = None) -> bool:
    """Sets the verbosity of this process and its children and shows gam_jax's log lines
    on the console; returns the verbosity. For an entry point, before its heavy imports.

    Args:
      verbose_: True / False, or None to keep the environment's ``GAM_VERBOSE`` (quiet when
        unset).
    """
    if verbose_ is None:
        verbose_ = verbose()
    os.environ[ENV] = "1" if verbose_ else "0"
    quiet_libraries()
    log_to_console(application=True)
    return verbose_


def quiet_libraries() -> None:
    """Applies the quiet settings of the module docstring unless ``GAM_VERBOSE=1``; for
    library code that loads a noisy library (``gam_jax.data.tf_setup``) and may run without
    an entry point's :func:`setup`."""
    if verbose():
        return
    for key, value in _QUIET_ENV.items():
        os.environ.setdefault(key, value)  # a user's own setting wins
    for name in _QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)
    for category in (DeprecationWarning, FutureWarning, PendingDeprecationWarning):
        warnings.filterwarnings("ignore", category=category, module=_QUIET_WARNING_MODULES)


def flag(argv: list[str], name: str = "--verbose") -> bool | None:
    """The value of a boolean tyro flag (``--verbose`` / ``--no-verbose``, the last one
    wins) in raw ``argv``, or None when absent: read before the parser, whose imports are
    the ones to quiet."""
    value = None
    neg = "--no-" + name[2:]
    for a in argv:
        if a == name or a == f"{name}=True":
            value = True
        elif a == neg or a == f"{name}=False":
            value = False
    return value


class _Formatter(logging.Formatter):
    """gam_jax's lines as they are (warnings marked), other libraries' with their name."""

    def format(self, record):
        text = record.getMessage()
        if record.exc_info and verbose():
            text += "\n" + self.formatException(record.exc_info)
        if record.name == "gam_jax" or record.name.startswith("gam_jax."):
            return text if record.levelno < logging.WARNING else f"warning: {text}"
        return f"{record.levelname.lower()}: {record.name}: {text}"


class _TqdmHandler(logging.StreamHandler):
    """A stderr handler that prints above an active tqdm bar instead of breaking it."""

    def __init__(self):
        super().__init__(sys.stderr)
        self.setFormatter(_Formatter())

    def emit(self, record):
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def _ours(logger: logging.Logger) -> bool:
    return any(isinstance(h, _TqdmHandler) for h in logger.handlers)


def log_to_console(level: int = logging.INFO, *, application: bool = False) -> None:
    """Shows gam_jax's log records at ``level`` and above on stderr, once per process.

    Args:
      level: the lowest level of gam_jax's records shown.
      application: the caller is the program's entry point (:func:`setup`): the handler
        goes on the root logger, before a library's first log call installs Python's
        default one (absl does), so every library's warnings print the same way. Otherwise
        (``train()`` from a notebook or a test) a handler is added to the ``gam_jax`` logger
        only where the root logger has none: an application's own logging setup (a notebook's,
        pytest's, ``logging.basicConfig``) already receives gam_jax's records.
    """
    logger = logging.getLogger("gam_jax")
    if logger.level == logging.NOTSET or logger.level > level:
        logger.setLevel(level)
    root = logging.getLogger()
    if _ours(root) or _ours(logger):
        return
    if application and not root.handlers:
        root.addHandler(_TqdmHandler())
    elif not root.handlers:
        logger.addHandler(_TqdmHandler())


@contextlib.contextmanager
def native_stderr_quiet() -> Iterator[None]:
    """When quiet, keeps what C / C++ code prints to file descriptor 2 inside the block off
    the console, for the native start-up of a library whose loggers are not configured yet
    (TensorFlow's import prints absl's "log messages before absl::InitializeLog()" line and
    oneDNN's notice whatever ``TF_CPP_MIN_LOG_LEVEL`` says; Warp's initialisation its
    CUDA-driver warning). If the block raises, what was captured is printed with it.
    Verbose: nothing is captured."""
    if verbose():
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        except BaseException:
            os.dup2(saved, 2)
            tmp.seek(0)
            os.write(2, tmp.read())
            raise
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def init_warp() -> None:
    """Initialises Warp at the current verbosity: quiet hides its banner, its per-module
    lines and what its native start-up prints (on a machine without a GPU: "Could not find
    or load the NVIDIA CUDA driver"). Warnings raised later still show."""
    try:
        import warp
    except ImportError:  # pragma: no cover - no simulator installed
        return
    if hasattr(warp.config, "log_level"):  # warp >= 1.10
        warp.config.log_level = warp.LOG_INFO if verbose() else warp.LOG_WARNING
    else:  # older warp
        warp.config.quiet = not verbose()
    with native_stderr_quiet():
        warp.init()


def sim_overflow_warnings(mjx_model):
    """``mjx_model`` (an MJX-Warp model) with the solver's overflow prints off when quiet
    (they print from inside the kernels, once per world and step, so they cannot be
    filtered afterwards); as it is when verbose."""
    if verbose():
        return mjx_model
    opt = getattr(mjx_model, "opt", None)
    impl = getattr(opt, "_impl", None)
    if impl is None or not hasattr(impl, "warn_overflow"):
        return mjx_model  # another MJX backend: nothing to turn off
    return mjx_model.replace(opt=opt.replace(_impl=impl.replace(warn_overflow=0)))
