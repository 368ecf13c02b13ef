"""The packing generator's entry points and command line.

The generator is split by idea: parameters, presets and their validation
(:mod:`granfem.packing.params`), the initial gas (:mod:`~granfem.packing.gas`), the
compressions and the run (:mod:`~granfem.packing.protocol`), the pressure search
(:mod:`~granfem.packing.search`), progress and checkpoints (:mod:`~granfem.packing.checkpoint`),
statistics (:mod:`~granfem.packing.statistics`), plots (:mod:`~granfem.packing.plotting`),
the cache (:mod:`~granfem.packing.cache`) and the LAMMPS backend
(:mod:`~granfem.packing.lammps`). This module re-exports what callers use.

Command line: ``python -m granfem.packing.generate --preset G353 --n 2000 -o out.h5``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from granfem.packing.cache import generate_cached, params_key
from granfem.packing.gas import initial_gas, lognormal_radii, radii
from granfem.packing.io import read_packing, write_packing
from granfem.packing.params import (
    DEFAULTS,
    PRESETS,
    PROTOCOL_VERSION,
    GenerationParamError,
    resolve_params,
)
from granfem.packing.plotting import plot_contact_distribution
from granfem.packing.protocol import generate, make_dem, to_packing
from granfem.packing.search import affine_pressure_slope, relax, scale_to
from granfem.packing.statistics import (
    contact_distribution,
    packing_statistics,
    stored_contact_forces,
)

__all__ = ["DEFAULTS", "PRESETS", "PROTOCOL_VERSION", "GenerationParamError",
           "affine_pressure_slope", "contact_distribution", "generate", "generate_cached",
           "initial_gas", "lognormal_radii", "make_dem", "packing_statistics", "params_key",
           "plot_contact_distribution", "radii", "relax", "resolve_params", "scale_to",
           "stored_contact_forces", "to_packing", "main"]


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m granfem.packing.generate",
                                 description="Generate a periodic 2D packing with granfem's DEM.")
    ap.add_argument("--preset", choices=sorted(PRESETS))
    ap.add_argument("--n", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--pressure", type=float)
    ap.add_argument("--mu", type=float)
    ap.add_argument("--edot", type=float)
    ap.add_argument("--tol", type=float)
    ap.add_argument("--protocol", choices=["frictionless", "frictional"])
    ap.add_argument("--engine", choices=["numba", "lammps"])
    ap.add_argument("--params", help="more parameters as a JSON object, e.g. "
                    "'{\"stages\": [{\"mu\": 0, \"edot\": 1e-3, \"eta\": 0.7}]}'")
    ap.add_argument("--plot", help="write the E(theta) polar plot here (PNG)")
    ap.add_argument("--checkpoint", help="checkpoint file (resumes when present)")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args(argv)
    params = {k: v for k, v in vars(a).items()
              if v is not None and k not in ("plot", "checkpoint", "output", "params")}
    try:
        params.update(json.loads(a.params) if a.params else {})
        params = resolve_params(params)
    except (ValueError, GenerationParamError) as exc:
        print(f"python -m granfem.packing.generate: {exc}", file=sys.stderr)
        return 2
    ckpt = a.checkpoint or str(Path(a.output).with_suffix(".ckpt.npz"))
    try:
        packing = generate(params, checkpoint=ckpt)
    except KeyboardInterrupt:
        print(f"\ninterrupted; the checkpoint {ckpt} (if any) resumes the run", file=sys.stderr)
        return 130
    write_packing(a.output, packing)
    stats = {k[5:]: v for k, v in packing.attrs.items() if k.startswith("stat_")}
    print(json.dumps(stats, indent=1))
    if a.plot:
        plot_contact_distribution(read_packing(a.output), a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
