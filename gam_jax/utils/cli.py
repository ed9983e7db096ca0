"""The entry-point runner every ``launch/`` script ends with: parse, run, report mistakes.

    if __name__ == "__main__":
        from gam_jax.utils import cli

        cli.run(main, Args, description=__doc__)

(``cli.run_main(main)`` for a script that parses its own arguments), and inside ``main``,
around the code that checks what the user typed or named::

    with cli.user_errors():
        cfg = TrainConfig(...)            # __post_init__ raises ValueError naming the field
        params = load_params(args.init)   # FileNotFoundError names the path

**What a user error is.** A mistake the person at the command line fixes by changing the
command or the files it names, never a defect of the code. Exactly these count:

* :class:`UserError`, raised anywhere (its message says what is wrong and what to do);
* :data:`USER_ERROR_TYPES` (ValueError, FileNotFoundError, FileExistsError,
  NotADirectoryError, IsADirectoryError) raised *inside* a ``with user_errors():`` block: a
  script wraps the code that validates its input there (config construction, name lookup,
  opening the files named on the command line), and nothing that runs after it;
* the narrower types named in ``with user_errors(DataError):``, around longer work (the
  training run: a missing or corrupt dataset found an hour in is still the user's to fix);
* tyro's parse errors (unknown option, bad type, a ValueError from the ``Args`` dataclass'
  ``__post_init__``), which tyro reports in its own box before ``main`` runs.

A user error prints ``error: <message>`` (one line) on stderr and exits with status 2 (as
argparse and tyro do). Anything else is a bug: it keeps its full traceback and exits with
status 1, even a ValueError, when raised outside ``user_errors()``. ``GAM_TRACEBACK=1`` in
the environment prints the traceback of user errors too. Ctrl-C prints ``interrupted`` and
exits with 130.
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import NoReturn, TypeVar

T = TypeVar("T")

USER_ERROR_EXIT = 2
INTERRUPT_EXIT = 130
USER_ERROR_TYPES: tuple[type[Exception], ...] = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
)


def split_preset(argv: list[str], default: str) -> tuple[str, list[str]]:
    """``--preset NAME`` (or ``--preset=NAME``) taken out of ``argv``: (preset, the rest).
    The entry points that start from a named TrainConfig preset share it."""
    out, preset, i = [], default, 0
    while i < len(argv):
        a = argv[i]
        if a == "--preset" and i + 1 < len(argv):
            preset, i = argv[i + 1], i + 2
            continue
        if a.startswith("--preset="):
            preset = a.split("=", 1)[1]
        else:
            out.append(a)
        i += 1
    return preset, out


class UserError(Exception):
    """A mistake in the command line or the files it names; :func:`run` prints its message
    as one ``error:`` line and exits with status 2 (no traceback)."""


@contextlib.contextmanager
def user_errors(*types: type[Exception]) -> Iterator[None]:
    """Turns :data:`USER_ERROR_TYPES` (or ``types``) raised inside the block into
    :class:`UserError` (chained, so ``GAM_TRACEBACK=1`` still shows where).

    Without ``types`` put only input validation inside. With them the block may be long
    (a whole training run): only errors of exactly those kinds, which always mean bad
    input (``gam_jax.data.DataError`` names the dataset and file at fault), become one line.
    """
    caught = tuple(types) or USER_ERROR_TYPES
    try:
        yield
    except UserError:
        raise
    except caught as e:
        raise UserError(str(e) or type(e).__name__) from e


def _exit(code: int, hard: bool) -> NoReturn:
    sys.stdout.flush()
    sys.stderr.flush()
    if hard:
        os._exit(code)
    sys.exit(code)


def _exit_code(e: SystemExit) -> int:
    if e.code is None:
        return 0
    if isinstance(e.code, int):
        return e.code
    print(e.code, file=sys.stderr)  # sys.exit("message"), as the interpreter does
    return 1


def run(
    main: Callable[[T], int | None],
    args_type: type[T],
    *,
    hard_exit: bool = False,
    description: str | None = None,
    argv: Sequence[str] | None = None,
) -> NoReturn:
    """Parses ``args_type`` with tyro, runs ``main(args)`` and exits with its status.

    Args:
      main: the script's body; returns an exit status (None, or a summary dict that tests
        read, means 0).
      args_type: a dataclass; each field's help is the string literal right after it.
      hard_exit: leave with ``os._exit`` after flushing stdout / stderr, skipping the
        interpreter's teardown (MJX-Warp can hang it at exit; the simulator's scripts use
        :func:`gam_jax.sim.cli.run`, which sets this).
      description: the ``--help`` text above the options (default: ``args_type``'s docstring);
        scripts pass their module ``__doc__`` so the usage examples show.
      argv: arguments to parse instead of ``sys.argv[1:]`` (tests).

    Exits with main's status, 2 after a user error (see the module docstring), 1 after a
    bug (traceback printed), 130 after Ctrl-C.
    """
    import tyro

    def parse_and_run() -> int | None:
        # tyro exits 2 itself on a parse error or a ValueError from Args.__post_init__
        return main(tyro.cli(args_type, description=description, args=argv))

    run_main(parse_and_run, hard_exit=hard_exit)


def run_main(main: Callable[[], int | None], *, hard_exit: bool = False) -> NoReturn:
    """:func:`run` for a script that parses its own command line: calls ``main()`` (which
    may call tyro itself) and exits the same way, user errors as one ``error:`` line."""
    try:
        code = main()
        code = code if isinstance(code, int) else 0  # None, or a script's summary dict
    except SystemExit as e:
        code = _exit_code(e)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = INTERRUPT_EXIT
    except UserError as e:
        if os.environ.get("GAM_TRACEBACK"):
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        code = USER_ERROR_EXIT
    except BaseException:
        if not hard_exit:
            raise  # the interpreter prints the traceback and exits 1
        traceback.print_exc()
        code = 1
    _exit(code, hard_exit)
