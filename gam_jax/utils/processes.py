"""Worker processes for CPU-bound Python beside a JAX process."""

from __future__ import annotations

import concurrent.futures
import multiprocessing


def spawn_pool(workers: int, **kw) -> concurrent.futures.ProcessPoolExecutor:
    """A process pool that starts its workers with ``spawn``: the parent runs JAX's (and
    XLA's) threads, which a fork would copy mid-state. The workers import the function's
    module afresh, so a script that makes one needs the ``if __name__ == "__main__":``
    guard. ``kw``: ``initializer``, ``initargs`` of :class:`ProcessPoolExecutor`."""
    return concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context("spawn"), **kw
    )
