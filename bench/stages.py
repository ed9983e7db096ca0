"""Progress lines and a JSON record that survive a benchmark cut off at its limit.

A device call that is killed at its time limit returns only what is already on disk and
on stdout. So every stage prints a line with the seconds since the process started, and
the record is rewritten (atomically) after every stage, failed ones included::

    run = Stages("/out/train.json", log="/out/train.log")
    rec = run.new_record(name="bench_train", batch=8)
    with run.stage("compile", rec):              # rec["compile_s"], then the JSON rewritten
        compiled = lowered.compile()
    rec["step_ms"] = ...
    run.save()

A stage that raises records ``rec["error"] = "<stage>: <Type>: <message>"`` and the
error propagates (``soft=True`` swallows it, for stages a record can do without).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
import traceback
from pathlib import Path

from gam_jax.utils.files import write_text_atomic

T0 = time.time()  # the process start, near enough: this module is imported first


def say(*parts, sep: str = " ", **_print_kw) -> None:
    """``print`` with the seconds since the process started in front: ``[  12.3 s] ...``
    (flushed: a device call returns only what reached stdout before it was cut)."""
    print(f"[{time.time() - T0:7.1f} s] " + sep.join(str(p) for p in parts), flush=True)


class Stages:
    """Records (a list of dicts) in one JSON file, plus a log file of the progress lines."""

    def __init__(self, out: str | os.PathLike | None, log: str | os.PathLike | None = None):
        self.out = Path(out) if out else None
        self.log = Path(log) if log else None
        self.records: list[dict] = []
        if self.log:
            self.log.parent.mkdir(parents=True, exist_ok=True)

    def say(self, msg: str) -> None:
        """One progress line, ``[  12.3 s] msg``, to stdout and the log file."""
        line = f"[{time.time() - T0:7.1f} s] {msg}"
        print(line, flush=True)
        if self.log:
            with self.log.open("a") as f:
                f.write(line + "\n")

    def new_record(self, **fields) -> dict:
        rec = dict(fields)
        self.records.append(rec)
        self.save()
        return rec

    def save(self) -> None:
        """Rewrites the JSON file (write to a temporary, then rename: never half a file)."""
        if not self.out:
            return
        write_text_atomic(self.out, json.dumps(self.records, indent=1, default=str) + "\n")

    @contextlib.contextmanager
    def stage(self, name: str, rec: dict, *, soft: bool = False):
        """Times the block into ``rec[name + "_s"]``; prints start and end; saves."""
        self.say(f"{name} ...")
        rec.setdefault("stages", []).append(name)
        t = time.perf_counter()
        try:
            yield
        except BaseException as e:  # KeyboardInterrupt / SystemExit (SIGTERM) too: keep it
            rec[f"{name}_s"] = time.perf_counter() - t
            first = (str(e).strip().splitlines() or [""])[0][:500]
            rec["error"] = f"{name}: {type(e).__name__}: {first}"
            self.say(f"{name} FAILED after {rec[f'{name}_s']:.1f} s: {rec['error']}")
            if not isinstance(e, KeyboardInterrupt | SystemExit):
                traceback.print_exc(file=sys.stdout)
            self.save()
            if soft and isinstance(e, Exception):
                return
            raise
        rec[f"{name}_s"] = time.perf_counter() - t
        self.say(f"{name} done in {rec[f'{name}_s']:.1f} s")
        self.save()
