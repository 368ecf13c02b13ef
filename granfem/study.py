"""A study: one scene, every requested stiffness ratio and method, results on disk.

The runner reads (or generates) the packing, builds the modelled network (rattlers and,
if asked, the Section 4 filtering removed) and, for each k_t/k_n, computes the requested
methods only (granfem.methods). Results are rewritten atomically after each stiffness
ratio, so an interrupted study loses at most the ratio in progress and, run again with
the same scene, resumes after the last finished one. ``results.json`` says what was
modelled and what was skipped, and where the run's time went (granfem.timing).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

import granfem
from granfem import scene as scenes
from granfem.errors import InputError, agreed
from granfem.methods import RatioStudy
from granfem.model.network import network_of
from granfem.output import folder
from granfem.output.results import atomic_write, record_key, write_results
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import read_packing
from granfem.packing.readers import read_any
from granfem.packing.tiling import tile
from granfem.timing import Phases

RADIUS_RATIO_WARN = 100.0  # radius ratios above this are warned of


class Log:
    """Messages printed once (rank 0) and warnings kept for the metadata."""

    def __init__(self, comm):
        self.comm, self.warnings = comm, []

    def __call__(self, message: str):
        if self.comm.Get_rank() == 0:
            print(message, flush=True)

    def warn(self, message: str):
        self.warnings.append(message)
        self(f"warning: {message}")


def load_packing(scene: dict, comm=MPI.COMM_WORLD):
    """The scene's packing: read (any supported format) or generated (rank 0, cached);
    a failure on any rank is an error on every rank."""
    pk = scene["packing"]
    if pk["generate"] is not None:
        from granfem.packing.generate import generate_cached

        if pk["generate"].get("engine") == "lammps":  # collective: LAMMPS runs on every rank
            path = str(generate_cached(pk["generate"], pk["cache_dir"], comm=comm))
        else:
            path = agreed(comm, lambda: str(generate_cached(pk["generate"], pk["cache_dir"])),
                          root=0)
        packing = agreed(comm, read_packing, path)
    else:
        extra = {"contacts": pk["contacts_file"]} if pk["contacts_file"] else {}
        packing = agreed(comm, read_any, pk["file"], tol=pk["contact_tol"],
                         box=pk["box"] or None, **extra)
    kx, ky = pk["tile"]
    return agreed(comm, tile, packing, kx, ky) if (kx, ky) != (1, 1) else packing


def model_network(packing, result):
    """The modelled network; one without contacts is an input error."""
    network = network_of(packing, result)
    if network.n_contacts == 0:
        raise InputError(packing.source, "contacts", f"a network with contacts after "
                         f"removing rattlers and unstable contacts; the file has "
                         f"{packing.n_particles} particles and {packing.n_contacts} "
                         f"contacts, none left")
    return network


def packing_warnings(packing) -> list[str]:
    """Oddities of a valid packing that a user should hear of."""
    out = []
    ratio = float(packing.r.max() / packing.r.min())
    if ratio > RADIUS_RATIO_WARN:
        out.append(f"{packing.source}: radius ratio r_max/r_min = {ratio:.3g} (> "
                   f"{RADIUS_RATIO_WARN:g}): patch matrices may be ill-conditioned")
    eta = float(np.pi * np.sum(packing.r**2) / np.prod(packing.box))
    if eta > 1.0:
        out.append(f"{packing.source}: packing fraction {eta:.4g} > 1: the disks overlap "
                   f"more than a packing can")
    return out


def pin_node(network, particle: int, source) -> int:
    """Node of the pinned particle (-1: node of the first modelled particle)."""
    if particle < 0:
        return int(np.argmin(network.particle))
    hit = np.flatnonzero(network.particle == particle)
    if not hit.size:
        raise InputError(source, "analysis.pin_particle",
                         f"a modelled particle (not a rattler or filtered out), got {particle}")
    return int(hit[0])


def fingerprint(scene: dict, packing) -> str:
    """Resume key: the scene's settings (not its output, not its list of ratios) and the
    packing's content (its arrays, wherever they came from)."""
    digest = hashlib.sha256()
    for array in (packing.box, packing.x, packing.r, packing.contacts, packing.shift):
        digest.update(np.ascontiguousarray(array).tobytes())
    return scenes.fingerprint(scene, content=digest.hexdigest()[:16])


def modelled(scene: dict, dim) -> dict:
    """What this scene models and what it skips, and why (for the log and results.json);
    ``dim`` the network's dimension (granfem.model.dimension)."""
    an = scene["analysis"]
    methods = an["methods"]
    exact = "global" in methods or an["compare_exact"]
    sub = "subassembly" in methods
    return {
        "methods": list(methods),
        "loadings": list(dim.loadings_for(an["quantities"])),
        "global_solve": ("run: requested" if "global" in methods else
                         "run for compare_exact (no global rows)" if exact else
                         "skipped: neither requested nor compare_exact"),
        "subassembly_diagnostics": ("condition numbers and worst mode" if sub and
                                    an["diagnostics"] else "skipped: diagnostics = false"
                                    if sub else "no sub-assembly"),
        "deviation_statistics": ("computed" if sub and exact else "skipped: needs the exact "
                                 "field (compare_exact)" if sub else "no sub-assembly"),
        "xdmf": "written" if scene["output"]["xdmf"] else "skipped: output.xdmf = false",
    }


def metadata(scene, network, comm, log, key, phases) -> dict:
    versions = {"granfem": granfem.__version__, "numpy": np.__version__,
                "python": sys.version.split()[0]}
    for name in ("scipy", "meshio", "h5py", "numba"):  # those this run loaded
        module = sys.modules.get(name)
        versions[name] = getattr(module, "__version__", None) if module else "not loaded"
    from granfem.solvers import backend_metadata  # PETSc's, if the global solve loaded it

    return {**versions, **backend_metadata(), "ranks": comm.Get_size(),
            "scene_fingerprint": key, "modelled": modelled(scene, network.dim),
            "packing": {"file": network.packing.source, "attrs": network.packing.attrs,
                        **network.statistics()},
            "timing": phases.report(), "warnings": log.warnings}


def run(scene: dict, comm=MPI.COMM_WORLD, fresh: bool = False,
        phases: Phases | None = None) -> list[dict]:
    """Run a resolved scene; returns the records (also written to the output directory)."""
    phases = phases or Phases()
    log = Log(comm)
    out_dir = Path(scene["output"]["dir"])
    with phases("read"):
        packing = load_packing(scene, comm)
    with phases("filter"):
        result = filter_contacts(packing.n_particles, packing.contacts,
                                 enabled=scene["packing"]["filter"])
    with phases("network"):
        network = agreed(comm, model_network, packing, result)
        pinned = agreed(comm, pin_node, network, scene["analysis"]["pin_particle"], "scene")
        key = fingerprint(scene, packing)
        for message in packing_warnings(packing):
            log.warn(message)
        introduce(log, network, scene)
    ratios = scene["contact"]["kt_over_kn"]
    with phases("output"):
        records = agreed(comm, folder.prepare, out_dir, key, ratios, fresh, root=0)
        agreed(comm, atomic_write, out_dir / "scene.resolved.toml", scenes.to_toml(scene),
               root=0)
    done = {folder.ratio_label(r["kt_over_kn"]) for r in records}
    for ratio in ratios:
        if folder.ratio_label(ratio) in done:
            log(f"kt/kn = {ratio:g}: already in {out_dir / 'results.json'}, skipped (resume)")
            continue
        log(f"kt/kn = {ratio:g}")
        study = RatioStudy(scene, network, ratio, pinned, comm, log, out_dir, phases)
        try:
            new = study.records()
        finally:
            study.destroy()
        with phases("output"):
            new = agree_on_records(comm, new)
            for rec in new:
                log(summary(rec))
            records += new
            records.sort(key=lambda r: tuple(str(x) for x in record_key(r)))
            meta = metadata(scene, network, comm, log, key, phases)
            agreed(comm, write_results, out_dir, records, meta, root=0)
    log(f"results in {out_dir}")
    return records


def introduce(log, network, scene):
    stats = network.statistics()
    log(f"granfem {granfem.__version__} on {log.comm.Get_size()} rank(s): "
        f"{network.packing.source}")
    log(f"  {stats['particles']} particles ({stats['particles_in_file'] - stats['particles']} "
        f"rattlers or filtered out), {stats['contacts']} contacts, Gamma = "
        f"{stats['coordination']:.4f}, eta = {stats['packing_fraction']:.4f}")
    if scene["packing"]["filter"]:
        removed = stats["filtering"]["removed_contacts"]
        log("  filtering removed contacts: " + ", ".join(f"{k} {v}" for k, v in removed.items()))
    for what, value in modelled(scene, network.dim).items():
        log(f"  {what}: {value}")


def agree_on_records(comm, records: list[dict]) -> list[dict]:
    """Every rank returns rank 0's records, with each row's time its slowest rank's."""
    slowest = np.array([r["wall_s"] for r in records], dtype=float)
    comm.Allreduce(MPI.IN_PLACE, slowest, op=MPI.MAX)
    for rec, wall in zip(records, slowest):
        rec["wall_s"] = float(wall)
    return comm.bcast(records, root=0)


def summary(rec: dict) -> str:
    """One log line per record."""
    label = rec["method"]
    if rec["method"] == "subassembly":
        label += f" m={rec['order']} {rec['stiffness']}"
    pred = f" ({rec['predictor']})" if rec["predictor"] else ""
    values = "  ".join(f"{name}/kn = {rec[name]:.6g}" for name in ("K", "G")
                       if rec.get(name) is not None)
    errors = "".join(f"  err {name} {rec[f'error_{name}']:+.2%}" for name in ("K", "G")
                     if rec.get(f"error_{name}") is not None)
    flags = f"  FLAGGED: {', '.join(rec['flags'])}" if rec.get("flags") else ""
    return f"  {label:<27}{pred:<9} {values}{errors}  [{rec['wall_s']:.2f} s]{flags}"
