"""Entry-point runner of the simulator's scripts: :func:`gam_jax.utils.cli.run` plus Warp.

Two things differ from the shared runner: the process leaves with ``os._exit`` (the
interpreter can hang at exit after MJX-Warp has run), and Warp's log is quiet (Warp prints
its banner and one line per kernel module it loads, dozens on a cold start) unless the
script's ``Args`` has ``verbose`` set.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NoReturn, TypeVar

from gam_jax.utils import cli as _cli

T = TypeVar("T")


def warp_verbosity(verbose: bool) -> None:
    """Shows (``verbose``) or hides Warp's info messages: its banner and the line it prints
    per kernel module loaded; warnings and errors always show. Takes effect for the
    messages after the call, so call it before the first environment is built."""
    try:
        import warp
    except ImportError:  # pragma: no cover - warp missing: nothing prints
        return
    if hasattr(warp.config, "log_level"):  # warp >= 1.10
        warp.config.log_level = warp.LOG_INFO if verbose else warp.LOG_WARNING
    else:  # older warp
        warp.config.quiet = not verbose


def run(
    main: Callable[[T], int | None], args_type: type[T], description: str | None = None
) -> NoReturn:
    """Parses ``args_type``, sets :func:`warp_verbosity` from its ``verbose`` field (quiet
    when it has none), runs ``main`` and leaves with ``os._exit``; user errors print one
    ``error:`` line and exit 2 (see :mod:`gam_jax.utils.cli`)."""

    def body(args: T) -> int | None:
        warp_verbosity(bool(getattr(args, "verbose", False)))
        return main(args)

    _cli.run(body, args_type, hard_exit=True, description=description)
