"""Entry-point runner of the simulator's scripts: :func:`gam_jax.utils.cli.run` plus Warp.

Two things differ from the shared runner: the process leaves with ``os._exit`` (the
interpreter can hang at exit after MJX-Warp has run), and the libraries are quiet (Warp
prints its banner and one line per kernel module it loads, dozens on a cold start; see
:mod:`gam_jax.utils.console`) unless the script's ``Args`` has ``verbose`` set or
``GAM_VERBOSE=1``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NoReturn, TypeVar

from gam_jax.utils import cli as _cli
from gam_jax.utils import console

T = TypeVar("T")


def warp_verbosity(verbose: bool) -> None:
    """Sets the libraries' verbosity (:func:`gam_jax.utils.console.setup`: Warp's banner,
    its per-module lines and its native start-up warning, MJX's solver overflow prints) and
    initialises Warp at it. Call it before the first environment is built."""
    console.setup(verbose)
    console.init_warp()


def run(
    main: Callable[[T], int | None], args_type: type[T], description: str | None = None
) -> NoReturn:
    """Parses ``args_type``, sets :func:`warp_verbosity` from its ``verbose`` field (quiet
    when it has none), runs ``main`` and leaves with ``os._exit``; user errors print one
    ``error:`` line and exit 2 (see :mod:`gam_jax.utils.cli`)."""

    def body(args: T) -> int | None:
        # GAM_VERBOSE=1 from a parent (launch/pretrain.py --verbose) counts as --verbose.
        warp_verbosity(bool(getattr(args, "verbose", False)) or console.verbose())
        return main(args)

    _cli.run(body, args_type, hard_exit=True, description=description)
