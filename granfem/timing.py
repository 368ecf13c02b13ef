"""Where a run's time goes, from the start of its process to its last write, by phase.

A user pays for the whole process (``mpiexec``, the interpreter, imports, every phase,
output). :class:`Phases` accumulates the wall time of named phases on one rank and reports
them beside the time since the process started (read from ``/proc``: this process's age),
so that the phases can be checked to account for the whole run.
"""

from __future__ import annotations

import contextlib
import os
import time

PHASES = ("startup", "imports", "scene", "read", "filter", "network", "system", "assembly",
          "factorisation", "solves", "rigidity", "kernels", "index_sets", "extraction",
          "patch_solves", "report", "moduli", "output")


def process_age() -> float:
    """Seconds since this process started (Linux ``/proc``; 0 where it cannot be read)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start_ticks = int(fields[19])  # field 22 of stat(5): starttime, in clock ticks
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


class Phases:
    """Wall seconds per phase on this rank, and the process start they are counted from."""

    def __init__(self):
        self.started = time.time() - process_age()  # the process's start, epoch seconds
        self.seconds = dict.fromkeys(PHASES, 0.0)

    def add(self, name: str, seconds: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)

    def since_start(self, name: str) -> None:
        """Charge everything from the process start until now to ``name`` (start-up)."""
        self.add(name, max(0.0, time.time() - self.started - sum(self.seconds.values())))

    @contextlib.contextmanager
    def __call__(self, name: str):
        """Time the block as phase ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def report(self) -> dict:
        """``process_s`` (process start to now), ``phases`` and the share they account for."""
        whole = time.time() - self.started
        counted = sum(self.seconds.values())
        return {"process_s": whole, "phases_s": dict(self.seconds),
                "accounted": counted / whole if whole > 0 else 1.0}
