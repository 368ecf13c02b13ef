#!/usr/bin/env python
"""Benchmark: cost of one FIRE step of the DEM (granfem.packing.dem) against an older version
of the same module, in one run (not a test).

    .venv/bin/python scripts/bench_dem_step.py --packing inputs/packing_G408_N50000.h5 \
        --ref 2e3baf9 [--steps 1000] [--repeat 3]

The packing is compressed affinely by 0.2 % in packing fraction (so that it relaxes) and
advanced by FIRE with uniform masses at dt_max = 3 dt0, as in the generator's relaxations,
alternately with the working tree's module and with ``granfem/packing/dem.py`` as of the git
revision ``--ref`` (loaded from ``git show``). Prints milliseconds per step for both.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granfem.packing import dem as dem_now  # noqa: E402
from granfem.packing.search import scale_to  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402


def module_at(revision: str):
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{revision}:granfem/packing/dem.py"],
                            check=True, capture_output=True, text=True).stdout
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--packing", default=str(ROOT / "inputs/packing_G408_N50000.h5"))
    ap.add_argument("--ref", default="2e3baf9", help="git revision of the reference dem.py")
    ap.add_argument("--frac", type=float, default=2e-3)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    packing = read_packing(a.packing)
    systems = {"now": relaxing_system(dem_now, packing, a.frac),
               a.ref: relaxing_system(module_at(a.ref), packing, a.frac)}
    for dem in systems.values():  # compile
        dem.run(100, damping="fire", fire_dt_max=3.0 * dem.dt0, check_every=50, stop_ratio=0.0)
    best = {name: np.inf for name in systems}
    for _ in range(a.repeat):
        for name, dem in systems.items():
            t, s0 = time.perf_counter(), dem.steps
            dem.run(a.steps, damping="fire", fire_dt_max=3.0 * dem.dt0, check_every=50,
                    stop_ratio=0.0)
            best[name] = min(best[name], (time.perf_counter() - t) / (dem.steps - s0))
    print(f"{Path(a.packing).name}: {packing.n_particles} disks, {len(systems['now'].pi)} "
          f"neighbour pairs, FIRE, best of {a.repeat} x {a.steps} steps")
    for name, t in best.items():
        print(f"  dem.py {name:>8}: {1e3 * t:.2f} ms/step")
    print(f"  ratio {a.ref} / now: {best[a.ref] / best['now']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
