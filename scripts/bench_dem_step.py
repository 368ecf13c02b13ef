#!/usr/bin/env python
"""Benchmark: cost of one FIRE step of the DEM (granfem.generator.dem) against an older version
of the same module, at several thread counts, and against LAMMPS, in one run (not a test).

    .venv/bin/python scripts/bench_dem_step.py --packing inputs/packing_G353_N50000.h5 \
        [--ref 2e3baf9] [--threads 1 2] [--lammps] [--steps 1000] [--repeat 3]
    mpiexec -n 2 .venv/bin/python scripts/bench_dem_step.py --lammps-only ...
    NUMBA_THREADING_LAYER=tbb .venv/bin/python scripts/bench_dem_step.py --tile 2 \
        --packing inputs/packing_G353_N2000.h5 --threads 2 --jsonl out.jsonl

The packing is compressed affinely by 0.2 % in packing fraction (so that it relaxes) and
advanced by FIRE with uniform masses at dt_max = 3 dt0, as in the generator's relaxations,
alternately with the working tree's module at each ``--threads`` count (NUMBA_NUM_THREADS
must allow the largest), with ``granfem/generator/dem.py`` as of the git revision ``--ref``
(loaded from ``git show``; serial), and with LAMMPS (``--lammps``: the generator's LAMMPS
engine, gran/hooke/history, nve/sphere with viscous damping, on the ranks of the run).
Prints milliseconds per step for each, best of ``--repeat``, and numba's threading layer
(the one :mod:`granfem.solvers.threads` chose, or the user's ``NUMBA_THREADING_LAYER``);
``--tile k`` runs the packing tiled k x k, ``--jsonl`` appends one record per system (the
threading-layer comparison of docs/benchmarks.md: scripts/bench_threading_layers.sh).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granfem.generator import dem as dem_now  # noqa: E402
from granfem.generator.search import scale_to  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402
from granfem.packing.tiling import tile  # noqa: E402
from granfem.solvers.threads import threading_metadata  # noqa: E402

# the DEM's module before the generator left granfem/packing/, and the modules it imported
OLD_PATH = "granfem/packing/dem.py"
OLD_IMPORT = re.compile(r"granfem\.packing\.(dem_forces|dem_parallel|equilibrium_kernels|fire)\b")


def module_at(revision: str):
    """The DEM's module as of ``revision`` (importing today's versions of its siblings)."""
    def show(path):
        return subprocess.run(["git", "-C", str(ROOT), "show", f"{revision}:{path}"],
                              capture_output=True, text=True)

    shown = show(Path(dem_now.__file__).relative_to(ROOT).as_posix())
    if shown.returncode != 0:  # older than the move: the file and its imports had old names
        shown = show(OLD_PATH)
        shown.check_returncode()
    source = OLD_IMPORT.sub(r"granfem.generator.\1", shown.stdout)
    path = Path(tempfile.mkdtemp()) / f"dem_{revision}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def relaxing_system(module, packing, frac):
    p = packing.attrs["params"]
    dem = module.DEM(packing.x, packing.r, packing.box, kn=p["kn"], kt=p["kt_ratio"] * p["kn"],
                     mu=p["mu"], dt_frac=p["dt_frac"], skin=0.25 * p["mean_diameter"])
    scale_to(dem, dem.packing_fraction() * (1.0 + frac))  # the generator's affine rescaling
    dem.set_masses(uniform=True)
    return dem


def lammps_system(packing, frac):
    from mpi4py import MPI

    from granfem.generator.lammps import LammpsDEM

    p = packing.attrs["params"]
    dem = LammpsDEM(packing.x, packing.r, packing.box, kn=p["kn"], kt=p["kt_ratio"] * p["kn"],
                    mu=p["mu"], dt_frac=p["dt_frac"], skin=0.25 * p["mean_diameter"],
                    comm=MPI.COMM_WORLD)
    scale_to(dem, dem.packing_fraction() * (1.0 + frac))
    dem.set_masses(uniform=True)
    return dem


def step_time(dem, steps, lammps=False):
    """Seconds per step of a relaxation (no convergence test inside the timed steps)."""
    t, s0 = time.perf_counter(), dem.steps
    if lammps:
        dem.run(steps, damping="fire")  # viscous damping, one LAMMPS run
    else:
        dem.run(steps, damping="fire", fire_dt_max=3.0 * dem.dt0, check_every=50,
                stop_ratio=0.0)
    return (time.perf_counter() - t) / (dem.steps - s0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--packing", default=str(ROOT / "inputs/packing_G353_N50000.h5"))
    ap.add_argument("--ref", help="git revision of a reference dem.py (serial)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--lammps", action="store_true", help="also LAMMPS, on this run's ranks")
    ap.add_argument("--lammps-only", action="store_true")
    ap.add_argument("--frac", type=float, default=2e-3)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tile", type=int, default=1, help="tile the packing k x k")
    ap.add_argument("--jsonl", help="append one JSON record per system to this file")
    a = ap.parse_args(argv)
    packing = read_packing(a.packing)
    if a.tile > 1:
        packing = tile(packing, a.tile)
    systems = {}
    if not a.lammps_only:
        for th in a.threads:
            dem = relaxing_system(dem_now, packing, a.frac)
            dem.threads = th
            dem._rebuild()
            systems[f"now, {th} thread{'s' if th > 1 else ''}"] = dem
        if a.ref:
            systems[a.ref] = relaxing_system(module_at(a.ref), packing, a.frac)
    if a.lammps or a.lammps_only:
        from mpi4py import MPI

        systems[f"LAMMPS, {MPI.COMM_WORLD.Get_size()} rank(s)"] = lammps_system(packing, a.frac)
    for name, dem in systems.items():  # compile, warm up
        step_time(dem, 100, lammps=name.startswith("LAMMPS"))
    best = {name: np.inf for name in systems}
    for _ in range(a.repeat):
        for name, dem in systems.items():
            best[name] = min(best[name], step_time(dem, a.steps, name.startswith("LAMMPS")))
    rank0 = True
    if a.lammps or a.lammps_only:
        from mpi4py import MPI

        rank0 = MPI.COMM_WORLD.Get_rank() == 0
    if rank0:
        print(f"{Path(a.packing).name}: {packing.n_particles} disks, mu = "
              f"{packing.attrs['params']['mu']}, relaxation steps, best of {a.repeat} x "
              f"{a.steps} steps")
        first = next(iter(best.values()))
        for name, t in best.items():
            print(f"  {name:>22}: {1e3 * t:.2f} ms/step  ({first / t:.2f}x the first)")
        threading = threading_metadata()
        print(f"  numba threading layer: {threading['numba_threading_layer']}")
        if a.jsonl:
            with open(a.jsonl, "a") as f:
                for name, t in best.items():
                    f.write(json.dumps({
                        "system": name, "ms_per_step": 1e3 * t, "n": packing.n_particles,
                        "packing": Path(a.packing).name, "tile": a.tile, "steps": a.steps,
                        "repeat": a.repeat, "load": os.getloadavg()[0],
                        "busy": os.environ.get("BENCH_BUSY", ""), **threading}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
