"""Generate the paper's packings (Section 4) with granfem's own DEM (:mod:`granfem.generator.dem`).

Protocol, in units of the mean diameter (1), kn (1) and density (1):

1. *Gas*: N disks with lognormal radii (std/mean ``cv``) placed by random sequential addition
   in a square periodic box at packing fraction ``eta0`` (a dilute gas), at rest
   (:mod:`granfem.generator.gas`).
2. *Compressions*: the ``stages`` (:mod:`granfem.generator.params`), each with its own
   friction, rate and end (a packing fraction or a pressure), then the final compression:
   both axes shrink at the rate ``edot`` (local damping ``alpha``) with friction ``mu``
   (kt = kt_ratio kn) until the dynamic pressure reaches the target ``pressure``. A large mu
   and a fast compression freeze a loose network; frictionless disks go on to Gamma ~ 4 and
   above, set by the pressure.
3. *Static equilibrium at the target pressure*: relaxations at fixed box and affine
   rescalings (:mod:`granfem.generator.search`) until a state within ``p_tol`` of the target
   has Section 4's residual <= ``tol``.

Contacts are never deleted: the file holds every geometric contact (overlap > 0) of the final
state with its forces ``fn`` (> 0, repulsive) and ``ft`` (tangential component of the force
on p along t = (-n_2, n_1)), and ``filter_keep`` (M,) bool, the Section 4 filter's mask
(informative: the model applies the filter itself). Statistics
(:mod:`granfem.generator.statistics`) and the versions of the generator (its protocol's and
numba's) are stored as attributes.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from granfem.generator.checkpoint import Progress, load_checkpoint, restore, save_checkpoint
from granfem.generator.dem import DEM
from granfem.generator.gas import initial_gas
from granfem.generator.params import GenerationError, resolve_params
from granfem.generator.search import PressureSearch, relax
from granfem.generator.stages import compress, generator_versions, to_packing
from granfem.packing.io import Packing


def make_dem(p, x, r, box) -> DEM:
    kn = p["kn"]
    threads = int(p.get("threads", 1))  # numba's count: granfem.solvers.threads
    return DEM(x, r, box, kn=kn, kt=p["kt_ratio"] * kn, mu=p["mu"], dt_frac=p["dt_frac"],
               skin=0.25 * p["mean_diameter"], threads=threads)


def generate(params: dict | None = None, *, progress=True, checkpoint=None, comm=None) -> Packing:
    """Generate a packing; ``params`` as in :data:`granfem.generator.params.DEFAULTS` (or
    ``{'preset': 'G353', ...}``).

    ``checkpoint``: a path for periodic atomic checkpoints; when the file exists and was
    written for the same parameters, the run resumes from it. It is removed at the end.
    ``engine = "lammps"`` runs the same protocol in LAMMPS (:mod:`granfem.generator.lammps`)
    on the ranks of ``comm`` (default MPI.COMM_WORLD), every one of which calls this.
    """
    p = resolve_params(params)
    prog = progress if callable(progress) else Progress(enabled=bool(progress))
    if p["engine"] == "lammps":
        from granfem.generator.lammps import generate_lammps

        return generate_lammps(p, progress=prog, comm=comm)
    t0 = time.time()
    dem, search, stage = None, None, "start"
    if checkpoint is not None and Path(checkpoint).exists():
        meta, snaps = load_checkpoint(Path(checkpoint), p)  # another set's: an error
        if meta is not None:
            dem = make_dem(p, *initial_gas(p))
            restore(dem, snaps["dem"])
            dem.steps, stage, info = meta["steps"], meta["stage"], meta["info"]
            lo = dict(info["lo"], snap=snaps["lo"]) if "lo" in snaps else None
            hi = dict(info["hi"], snap=snaps["hi"]) if "hi" in snaps else None
            search = PressureSearch(dem, p, prog, info.get("history", []), lo, hi)
            t0 -= info.get("elapsed", 0.0)
            prog(f"resumed from {checkpoint} at stage {stage}, step {dem.steps}", force=True)

    def save(s):
        if checkpoint is not None:
            extra = dict(s.checkpoint_extra(), elapsed=time.time() - t0)
            save_checkpoint(Path(checkpoint), p, "relax", s.dem, extra)

    if dem is None:
        dem = make_dem(p, *initial_gas(p))
    if search is None:
        search = PressureSearch(dem, p, prog)
    if stage == "start":
        compress(dem, p, prog)
        save(search)
    if not search.run(checkpoint=save):
        raise GenerationError("generate", "max_iterations", f"a static state within "
                              f"{p['p_tol']:.0%} of P = {p['pressure']}: none after "
                              f"{len(search.history)} relaxations (last: "
                              f"{search.history[-1] if search.history else None}); raise "
                              f"max_iterations or max_relax_steps, or loosen p_tol or tol")
    elapsed = time.time() - t0
    packing = to_packing(dem, p, elapsed=elapsed, history=search.history)
    prog(f"done in {elapsed:.1f}s, {dem.steps} steps: N {p['n']} Gamma "
         f"{packing.attrs['stat_coordination']:.3f} eta "
         f"{packing.attrs['stat_packing_fraction']:.4f} P "
         f"{packing.attrs['stat_pressure']:.3e} residual {packing.attrs['stat_residual']:.1e}",
         force=True)
    if checkpoint is not None and Path(checkpoint).exists():
        os.remove(checkpoint)
    return packing


__all__ = ["generate", "to_packing", "make_dem", "compress", "relax", "generator_versions"]
