#!/usr/bin/env python
"""Benchmark: time to generate each paper-scale packing and its growth with N (not a test).

    NUMBA_NUM_THREADS=1 .venv/bin/python scripts/bench_generate.py --n 2000 8000 20000 50000 \
        --presets G353 G408 G429 [--out DIR]

Runs one generation at a time on one core (the DEM kernels are serial) and prints one line
per run (wall time, DEM steps, time per particle-step, Gamma, eta, residual), then a table.
The first run includes numba compilation unless the cache is warm (run a small N first).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from granfem.generator.generate import generate  # noqa: E402
from granfem.packing.io import write_packing  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[2000, 8000, 20000, 50000])
    ap.add_argument("--presets", nargs="+", default=["G353", "G408", "G429"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", help="directory for the packings (not written if absent)")
    ap.add_argument("--json", help="write the results as JSON here")
    a = ap.parse_args(argv)
    generate({"preset": "G429", "n": 200}, progress=False)  # warm numba's cache
    rows = []
    for preset in a.presets:
        for n in a.n:
            t = time.perf_counter()
            packing = generate({"preset": preset, "n": n, "seed": a.seed}, progress=False)
            wall = time.perf_counter() - t
            at = packing.attrs
            row = {"preset": preset, "N": n, "wall_s": wall, "steps": at["steps"],
                   "us_per_particle_step": 1e6 * wall / (at["steps"] * n),
                   "coordination": at["stat_coordination"],
                   "packing_fraction": at["stat_packing_fraction"],
                   "residual": at["stat_residual"], "pressure": at["stat_pressure"]}
            rows.append(row)
            print(f"{preset} N={n:6d}: {wall:8.1f} s, {at['steps']:7d} steps, "
                  f"{row['us_per_particle_step']:.3f} us/particle/step, Gamma "
                  f"{row['coordination']:.3f}, eta {row['packing_fraction']:.4f}, "
                  f"residual {row['residual']:.1e}",
                  flush=True)
            if a.out:
                write_packing(Path(a.out) / f"packing_{preset}_N{n}.h5", packing)
    print("\npreset      N    wall [s]   steps")
    for r in rows:
        print(f"{r['preset']}  {r['N']:6d}  {r['wall_s']:9.1f}  {r['steps']:7d}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
