"""Latency statistics, a time budget and an SM-clock sampler for the GPU benchmarks.

Example::

    from bench.timing import ClockSampler, Deadline, stats_ms

    deadline = Deadline.from_env(seconds=300)          # BENCH_DEADLINE (epoch s) wins
    with ClockSampler() as clocks:                     # nvidia-smi every 100 ms
        times = [timed(fn) for _ in range(500)]
    rec = {**stats_ms(times), "clocks": clocks.summary()}
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import threading
import time

import numpy as np


def stats_ms(seconds) -> dict:
    """n, median / p10 / p90 / p99 / mean / min / max in milliseconds of per-call times."""
    t = np.asarray(list(seconds), np.float64) * 1e3
    if t.size == 0:
        return {"n": 0}
    q = np.percentile(t, [10, 50, 90, 99])
    return {
        "n": int(t.size),
        "median_ms": float(q[1]),
        "p10_ms": float(q[0]),
        "p90_ms": float(q[2]),
        "p99_ms": float(q[3]),
        "mean_ms": float(t.mean()),
        "min_ms": float(t.min()),
        "max_ms": float(t.max()),
    }


@dataclasses.dataclass
class Deadline:
    """An absolute end time (``time.time()`` seconds) that a benchmark plans around."""

    end: float

    @classmethod
    def from_env(cls, seconds: float, var: str = "BENCH_DEADLINE") -> Deadline:
        """``$var`` (epoch seconds) if set and sooner, else now + ``seconds``."""
        end = time.time() + seconds
        if os.environ.get(var):
            end = min(end, float(os.environ[var]))
        return cls(end)

    def left(self) -> float:
        return self.end - time.time()

    def allows(self, seconds: float) -> bool:
        """True if ``seconds`` more still fit."""
        return self.left() >= seconds


class ClockSampler:
    """Samples SM clock, power and temperature with ``nvidia-smi -lms`` while active.

    Inert (``summary()`` returns None) where nvidia-smi is missing. Only the process it
    started is stopped on exit.
    """

    FIELDS = ("clocks.sm", "power.draw", "temperature.gpu")

    def __init__(self, period_ms: int = 100):
        self.period_ms = period_ms
        self._proc: subprocess.Popen | None = None
        self._lines: list[str] = []
        self._thread: threading.Thread | None = None

    def __enter__(self) -> ClockSampler:
        try:
            self._proc = subprocess.Popen(
                [
                    "nvidia-smi",
                    f"--query-gpu={','.join(self.FIELDS)}",
                    "--format=csv,noheader,nounits",
                    "-i",
                    "0",
                    f"-lms={self.period_ms}",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
        except OSError:
            self._proc = None
            return self
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        return self

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            self._lines.append(line.strip())

    def __exit__(self, *exc) -> None:
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def summary(self) -> dict | None:
        """Median / min / max of each field over the samples, or None without samples."""
        rows = []
        for line in self._lines:
            try:
                rows.append([float(x) for x in line.split(",")])
            except ValueError:
                continue
        if not rows:
            return None
        a = np.asarray([r for r in rows if len(r) == len(self.FIELDS)])
        if a.size == 0:
            return None
        out = {"samples": int(a.shape[0])}
        for i, f in enumerate(self.FIELDS):
            key = f.replace(".", "_")
            out[key] = {
                "median": float(np.median(a[:, i])),
                "min": float(a[:, i].min()),
                "max": float(a[:, i].max()),
            }
        return out
