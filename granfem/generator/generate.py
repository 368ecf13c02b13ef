"""The packing generator's entry points and command line.

The generator is split by idea: parameters, presets and their validation
(:mod:`granfem.generator.params`), the initial gas (:mod:`~granfem.generator.gas`), the
compressions and the run (:mod:`~granfem.generator.protocol`), the pressure search
(:mod:`~granfem.generator.search`), progress and checkpoints (:mod:`~granfem.generator.checkpoint`),
statistics (:mod:`~granfem.generator.statistics`), plots (:mod:`~granfem.generator.plotting`),
the cache (:mod:`~granfem.generator.cache`) and the LAMMPS backend
(:mod:`~granfem.generator.lammps`). This module re-exports what callers use.

Command line: ``python -m granfem.generator.generate --preset G353 --n 2000 -o out.h5``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from granfem.errors import GranfemError, InputError
from granfem.generator.cache import generate_cached, params_key
from granfem.generator.checkpoint import load_checkpoint
from granfem.generator.gas import initial_gas, lognormal_radii, radii
from granfem.generator.params import (
    DEFAULTS,
    PRESETS,
    PROTOCOL_VERSION,
    GenerationParamError,
    params_digest,
    resolve_params,
)
from granfem.generator.plotting import plot_contact_distribution
from granfem.generator.protocol import generate, make_dem, to_packing
from granfem.generator.search import affine_pressure_slope, relax, scale_to
from granfem.generator.statistics import (
    contact_distribution,
    packing_statistics,
    stored_contact_forces,
)
from granfem.packing.io import read_packing, write_packing

__all__ = ["DEFAULTS", "PRESETS", "PROTOCOL_VERSION", "GenerationParamError",
           "affine_pressure_slope", "contact_distribution", "generate", "generate_cached",
           "initial_gas", "lognormal_radii", "make_dem", "packing_statistics", "params_key",
           "plot_contact_distribution", "radii", "relax", "resolve_params", "scale_to",
           "stored_contact_forces", "to_packing", "main"]


def writable_file(path, what: str) -> Path:
    """``path`` if a file can be written there: not a folder, in a folder that exists or can
    be made and written (checked before the work, so that a generation is never lost)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, what, "a file name, got an existing folder")
    if path.exists() and not path.is_file():
        raise InputError(path, what, "a regular file name, got a device, pipe or socket")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".probe")
        os.close(fd)
        os.remove(probe)
    except OSError as exc:
        raise InputError(path, what, f"a file in a folder that can be made and written "
                         f"({exc.strerror or exc})") from None
    return path


def default_checkpoint(output, params: dict) -> Path:
    """The checkpoint beside ``output``, named by the parameters' digest (reusing an output
    name for other parameters never reaches another run's checkpoint)."""
    output = Path(output)
    return output.with_name(f".{output.stem}.{params_digest(params)}.ckpt.npz")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m granfem.generator.generate",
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
    ap.add_argument("--checkpoint", help="checkpoint file (resumes when present and written "
                    "for the same parameters; one of other parameters is an error). Default: "
                    "beside the output, named by the parameters' digest")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args(argv)
    prog = "python -m granfem.generator.generate"
    params = {k: v for k, v in vars(a).items()
              if v is not None and k not in ("plot", "checkpoint", "output", "params")}
    try:
        more = json.loads(a.params) if a.params else {}
        if not isinstance(more, dict):
            raise GenerationParamError("--params", "a JSON object of parameters", more)
        params.update(more)
        params = resolve_params(params)
    except (ValueError, RecursionError, GenerationParamError) as exc:
        print(f"{prog}: {str(exc)[:400]}", file=sys.stderr)
        return 2
    ckpt = None
    try:  # everything that can be checked is checked before the work
        from granfem import resources

        resources.check_generation(params["n"], source="--n")
        output = writable_file(a.output, "-o")
        if a.plot:
            writable_file(a.plot, "--plot")
        ckpt = Path(a.checkpoint) if a.checkpoint else default_checkpoint(output, params)
        load_checkpoint(ckpt, params)  # another parameter set's or corrupt: refused now
        packing = generate(params, checkpoint=ckpt)
        write_packing(output, packing)
    except KeyboardInterrupt:
        print(f"\ninterrupted; the checkpoint {ckpt} (if any) resumes the run", file=sys.stderr)
        return 130
    except GranfemError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    stats = {k[5:]: v for k, v in packing.attrs.items() if k.startswith("stat_")}
    print(json.dumps(stats, indent=1))
    if a.plot:
        plot_contact_distribution(read_packing(output), a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
