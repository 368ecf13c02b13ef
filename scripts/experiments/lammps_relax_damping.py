#!/usr/bin/env python
"""Experiment (not a test): the LAMMPS engine's frictional relaxation against its viscous
damping (``granfem.generator.lammps.RELAX_DAMPING``, in units of sqrt(kn m_mean)) and its time
step (``--dt``, in units of dt0; the engine relaxes at dt0).

    .venv/bin/python scripts/experiments/lammps_relax_damping.py --n 2000 \
        --damping 0.03 0.1 0.3 1 3 \
        --out scripts/results/lammps_relax_damping_N2000.jsonl
    .venv/bin/python scripts/experiments/lammps_relax_damping.py --n 2000 \
        --damping 0.3 --dt 1 2 3 \
        --out scripts/results/lammps_relax_dt_N2000.jsonl

One G353 generation per (time step, damping), one after the other on one rank; appends one
JSON line per run (damping, time step, wall time, DEM steps, coordination, packing fraction,
residual).
"""

from __future__ import annotations

import argparse
import json
import time

import granfem.generator.lammps as lammps_engine
from granfem.generator.protocol import generate


class SteppedLammpsDEM(lammps_engine.LammpsDEM):
    """The engine with its frictional relaxation run at ``dt_factor`` x dt0."""

    dt_factor = 1.0

    def run(self, nsteps, *, damping="local", **kw):
        if damping != "fire" or self.kt == 0.0:
            return super().run(nsteps, damping=damping, **kw)
        self.lmp.command(f"timestep {self.dt_factor * self.dt0!r}")
        try:
            return super().run(nsteps, damping=damping, **kw)
        finally:
            self.lmp.command(f"timestep {self.dt0!r}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--damping", type=float, nargs="+", default=[0.03, 0.1, 0.3, 1.0, 3.0])
    ap.add_argument("--dt", type=float, nargs="+", default=[1.0],
                    help="the frictional relaxation's time step over dt0")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    original = lammps_engine.LammpsDEM
    for dt in a.dt:
        for damping in a.damping:
            lammps_engine.RELAX_DAMPING = damping
            lammps_engine.LammpsDEM = type("Stepped", (SteppedLammpsDEM,), {"dt_factor": dt})
            t = time.perf_counter()
            try:
                packing = generate({"preset": "G353", "n": a.n, "seed": a.seed,
                                    "engine": "lammps"}, progress=False)
            finally:
                lammps_engine.LammpsDEM = original
            at = packing.attrs
            row = {"damping": damping, "dt_over_dt0": dt, "n": a.n, "seed": a.seed,
                   "wall_s": time.perf_counter() - t, "steps": at["steps"],
                   "coordination": at["stat_coordination"],
                   "packing_fraction": at["stat_packing_fraction"], "residual": at["stat_residual"]}
            with open(a.out, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
