#!/usr/bin/env python
"""Benchmark: the generator's LAMMPS engine beside the numba DEM (not a test).

    NUMBA_NUM_THREADS=1 .venv/bin/python scripts/bench_lammps.py --preset G353 --n 8000 \
        --seeds 1 2 3 --engines numba lammps --out scripts/results/lammps_N8000.jsonl
    mpiexec -n 2 .venv/bin/python scripts/bench_lammps.py --preset G353 --n 8000 --seeds 1 \
        --engines lammps --out scripts/results/lammps_N8000.jsonl
    mpiexec -n 2 .venv/bin/python scripts/bench_lammps.py --preset G429 --n 200000 --seeds 1 \
        --engines lammps --params '{"edot": 2e-3, "compress_check_steps": 50}' \
        --out scripts/results/lammps_N200000.jsonl --write DIR

One generation per (engine, seed), one after the other; appends one JSON line per run with
the engine, ranks, wall time, DEM steps, time per step and per particle-step, and the
statistics (coordination, packing fractions, rattlers, filtered fraction, pressure, residual).
With ``--write`` the packings are written there. The numba engine runs on rank 0 only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from mpi4py import MPI  # noqa: E402

from granfem.generator.protocol import generate  # noqa: E402
from granfem.packing.io import write_packing  # noqa: E402

KEYS = ("coordination", "packing_fraction", "packing_fraction_nonrattlers",
        "rattlers_no_contact", "rattlers_after_filtering", "filter_removed_percent",
        "pressure", "residual", "sliding_contacts")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="G353")
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--engines", nargs="+", default=["numba", "lammps"])
    ap.add_argument("--out", required=True)
    ap.add_argument("--write", help="directory for the packings")
    ap.add_argument("--params", default="{}",
                    help='more generation parameters as a JSON object, e.g. \'{"edot": 2e-3}\'')
    a = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    rank0 = comm.Get_rank() == 0
    generate({"preset": a.preset, "n": 200}, progress=False)  # warm numba's cache
    for engine in a.engines:
        if engine == "numba" and not rank0:
            continue
        for seed in a.seeds:
            params = {"preset": a.preset, "n": a.n, "seed": seed, "engine": engine,
                      **json.loads(a.params)}
            comm_used = comm if engine == "lammps" else None
            t = time.perf_counter()
            packing = generate(params, progress=rank0, comm=comm_used)
            wall = time.perf_counter() - t
            if not rank0:
                continue
            at = packing.attrs
            rec = {"preset": a.preset, "N": a.n, "seed": seed, "engine": engine,
                   "ranks": comm.Get_size() if engine == "lammps" else 1, "wall_s": wall,
                   "steps": at["steps"], "ms_per_step": 1e3 * wall / at["steps"],
                   "us_per_particle_step": 1e6 * wall / (at["steps"] * a.n)}
            rec.update({k: at[f"stat_{k}"] for k in KEYS})
            with open(a.out, "a") as f:
                f.write(json.dumps(rec) + "\n")
            print(json.dumps(rec), flush=True)
            if a.write:
                Path(a.write).mkdir(parents=True, exist_ok=True)
                write_packing(Path(a.write) / f"packing_{a.preset}_N{a.n}_{engine}_s{seed}.h5",
                              packing)
    return 0


if __name__ == "__main__":
    sys.exit(main())
