"""Generate the paper's packings (Section 4) with granfem's own DEM (:mod:`granfem.packing.dem`).

Protocol, in units of the mean diameter (1), kn (1) and density (1):

1. *Gas*: N disks with lognormal radii (std/mean ``cv``) placed by random sequential addition
   in a square periodic box at packing fraction ``eta0`` (a dilute gas), at rest
   (:mod:`granfem.packing.gas`).
2. *Compressions*: the ``stages`` (:mod:`granfem.packing.params`), each with its own
   friction, rate and end (a packing fraction or a pressure), then the final compression:
   both axes shrink at the rate ``edot`` (local damping ``alpha``) with friction ``mu``
   (kt = kt_ratio kn) until the dynamic pressure reaches the target ``pressure``. A large mu
   and a fast compression freeze a loose network; frictionless disks go on to Gamma ~ 4 and
   above, set by the pressure.
3. *Static equilibrium at the target pressure*: relaxations at fixed box and affine
   rescalings (:mod:`granfem.packing.search`) until a state within ``p_tol`` of the target
   has Section 4's residual <= ``tol``.

Contacts are never deleted: the file holds every geometric contact (overlap > 0) of the final
state with its forces ``fn`` (> 0, repulsive) and ``ft`` (tangential component of the force
on p along t = (-n_2, n_1)), and ``filter_keep`` (M,) bool, the Section 4 filter's mask
(informative: the model applies the filter itself). Statistics
(:mod:`granfem.packing.statistics`) and the versions of the generator (its protocol's and
numba's) are stored as attributes.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import llvmlite
import numba
import numpy as np

from granfem.packing.checkpoint import Progress, load_checkpoint, restore, save_checkpoint
from granfem.packing.dem import DEM
from granfem.packing.filtering import filter_contacts
from granfem.packing.gas import initial_gas
from granfem.packing.io import Packing
from granfem.packing.params import PROTOCOL_VERSION, GenerationError, resolve_params
from granfem.packing.search import PressureSearch, relax
from granfem.packing.statistics import packing_statistics
from granfem.solvers.threads import threading_metadata


def make_dem(p, x, r, box) -> DEM:
    kn = p["kn"]
    threads = int(p.get("threads", 1))  # numba's count: granfem.solvers.threads
    return DEM(x, r, box, kn=kn, kt=p["kt_ratio"] * kn, mu=p["mu"], dt_frac=p["dt_frac"],
               skin=0.25 * p["mean_diameter"], threads=threads)


def set_friction(dem: DEM, mu: float, kt: float):
    """Friction of the next stage; the tangential springs start from zero when it changes."""
    if (dem.mu, dem.kt) != (mu, kt):
        dem.set_friction(mu, kt)


def _compress_stage(dem: DEM, p, progress, label, edot, alpha, eta_end=None, p_end=None):
    """Compress at the rate ``edot`` until the packing fraction reaches ``eta_end`` or the
    dynamic pressure ``p_end`` (tested every ``compress_check_steps``)."""
    chunk = p["compress_check_steps"]
    while True:
        steps = chunk
        if eta_end is not None:  # the steps to eta_end exactly, eta ~ (1 - edot dt)^(-2 k)
            need = math.log(eta_end / dem.packing_fraction()) / (-2.0 * math.log1p(-edot * dem.dt))
            steps = max(1, min(chunk, math.ceil(need - 1e-9)))
        dem.run(steps, damping="local", alpha=alpha, servo="rate", edot=[-edot, -edot])
        eta = dem.packing_fraction()
        progress(f"compress{label}: steps {dem.steps} eta {eta:.4f} mu {dem.mu:g} "
                 f"P {dem.pressure:.3e}")
        if p_end is not None and dem.pressure >= p_end:
            return
        if eta_end is not None and eta >= eta_end * (1 - 1e-12):
            return
        if eta > 0.95:
            raise GenerationError("generate", "pressure", f"an end the compression{label} "
                                  f"reaches below eta 0.95 (pressure {p_end}, eta {eta_end})")


def compress(dem: DEM, p, progress):
    """The stages, then the final compression to the target pressure (skipped when a stage
    has already overshot it)."""
    dem.set_masses(uniform=False)
    for i, st in enumerate(p["stages"]):
        kt = st.get("kt_ratio", p["kt_ratio"] if p["kt_ratio"] > 0 else 0.5) if st["mu"] > 0 else 0
        set_friction(dem, st["mu"], kt * p["kn"])
        _compress_stage(dem, p, progress, f" stage {i}", st["edot"], st.get("alpha", p["alpha"]),
                        eta_end=st.get("eta"), p_end=st.get("pressure"))
    set_friction(dem, p["mu"], p["kt_ratio"] * p["kn"])
    if dem.pressure < p["pressure"]:
        _compress_stage(dem, p, progress, "", p["edot"], p["alpha"], p_end=p["pressure"])


def generator_versions() -> dict:
    """What made a file: the protocol's version and the compiler that ran the DEM (the
    trajectories are reproducible bit for bit only with the same numba and LLVM)."""
    return {"protocol": PROTOCOL_VERSION, "numba": numba.__version__,
            "llvmlite": llvmlite.__version__, "numpy": np.__version__}


def generate(params: dict | None = None, *, progress=True, checkpoint=None, comm=None) -> Packing:
    """Generate a packing; ``params`` as in :data:`granfem.packing.params.DEFAULTS` (or
    ``{'preset': 'G353', ...}``).

    ``checkpoint``: a path for periodic atomic checkpoints; when the file exists and was
    written for the same parameters, the run resumes from it. It is removed at the end.
    ``engine = "lammps"`` runs the same protocol in LAMMPS (:mod:`granfem.packing.lammps`)
    on the ranks of ``comm`` (default MPI.COMM_WORLD), every one of which calls this.
    """
    p = resolve_params(params)
    prog = progress if callable(progress) else Progress(enabled=bool(progress))
    if p["engine"] == "lammps":
        from granfem.packing.lammps import generate_lammps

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


def to_packing(dem: DEM, p: dict, elapsed=0.0, history=(), generator="granfem.packing.generate",
               extra_attrs=None) -> Packing:
    """The final state as a packing file: every geometric contact with its forces, the
    filter's mask, the parameters, the generator's versions and the statistics."""
    contacts, shift, fn, ft = dem.contacts()
    attrs = {"generator": generator, "params": p, "generator_versions": generator_versions(),
             "threading": threading_metadata(),
             "relaxations": list(history), "steps": int(dem.steps),
             "time_s": float(elapsed), "force_convention":
                 "fn > 0 repulsive normal force; ft = f.t with f the force on p by q, "
                 "t = (-n_2, n_1), n = l/|l|, l = x[q] + shift*box - x[p]; moment on p = r_p ft"}
    attrs.update(extra_attrs or {})
    packing = Packing(dem.box.copy(), dem.x.copy(), dem.r.copy(), contacts, shift,
                      extra={"fn": fn, "ft": ft}, attrs=attrs, source="<generate>")
    packing.validate()
    packing.extra["filter_keep"] = filter_contacts(len(dem.r), contacts).keep
    for k, v in packing_statistics(packing).items():
        attrs[f"stat_{k}"] = v
    return packing


__all__ = ["generate", "to_packing", "make_dem", "compress", "relax", "generator_versions"]
