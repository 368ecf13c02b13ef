"""A study: one scene, every requested stiffness ratio and method, results on disk.

The runner reads (or generates) the packing, builds the modelled network (rattlers and,
if asked, the Section 4 filtering removed) and, for each k_t/k_n, computes the rows the
requested methods report (granfem.methods). Results are rewritten atomically after each
stiffness ratio, so an interrupted study loses at most the ratio in progress.

Resume: a record is identified by its key (kt_over_kn as the exact float, method, and the
method's axes: order, predictor, stiffness). Run again, a scene computes only the rows it
asks for that are not finished (a new ratio, order, predictor or stiffness variant, a new
method); settings that change finished numbers (the packing, the contact law, the
filtering, the solver options, the methods' other keys, whether the exact field is
computed) make it another scene (:func:`fingerprint`). ``results.json`` says what was
modelled and what was skipped, and where the run's time went (granfem.timing).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

import granfem
from granfem import resources
from granfem import scene as scenes
from granfem.dimension import of_packing
from granfem.errors import InputError, agreed
from granfem.methods import RatioStudy, computes_exact, registry
from granfem.model.network import network_of
from granfem.output import folder, manifest
from granfem.output.manifest import atomic_write
from granfem.output.results import record_key, write_csv, write_results
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import read_packing
from granfem.packing.readers import read_any
from granfem.packing.tiling import tile
from granfem.solvers.threads import threading_metadata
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
        from granfem.generator.generate import generate_cached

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
    counts = tuple(pk["tile"])  # one per axis of the packing (granfem.packing.tiling)
    return agreed(comm, tile, packing, counts) if any(k != 1 for k in counts) else packing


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
    dim = of_packing(packing)
    eta = float(np.sum(dim.ball_measure(packing.r)) / np.prod(packing.box))
    if eta > 1.0:
        out.append(f"{packing.source}: packing fraction {eta:.4g} > 1: the {dim.particles} "
                   f"overlap more than a packing can")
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


def settings(scene: dict) -> dict:
    """The scene without what lists rows (the methods, and each method's row keys: orders,
    predictors, stiffness), but with whether the exact field is computed (it adds error
    columns and deviations to every row): what every finished row depends on."""
    an = {k: v for k, v in scene["analysis"].items()
          if k not in registry.row_keys() | {"methods", "compare_exact"}}
    return {**scene, "analysis": {**an, "exact_field": computes_exact(scene)}}


def _content(packing) -> str:
    digest = hashlib.sha256()
    for array in (packing.box, packing.x, packing.r, packing.contacts, packing.shift):
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def fingerprint(scene: dict, packing) -> str:
    """Resume key: the scene's :func:`settings` (not its output, not its list of ratios)
    and the packing's content (its arrays, wherever they came from)."""
    return scenes.fingerprint(settings(scene), content=_content(packing))


def fingerprints(scene: dict, packing) -> tuple[str, str]:
    """The scene's fingerprint, and the one of results written before rows were keyed
    (the whole analysis section: such results resume only with the same lists)."""
    content = _content(packing)
    return (scenes.fingerprint(settings(scene), content=content),
            scenes.fingerprint(scene, content=content))


def wanted_rows(scene: dict) -> dict[str, list[dict]]:
    """Method name -> the rows the scene asks of it, in the registry's order."""
    methods = scene["analysis"]["methods"]
    return {m.name: m.rows(scene) for m in registry.registered() if m.name in methods}


def wanted_keys(scene: dict) -> set[tuple]:
    """The record keys of every row the scene asks for, at every ratio."""
    columns = registry.key_columns()
    return {record_key({"kt_over_kn": ratio, "method": name, **row}, columns)
            for ratio in scene["contact"]["kt_over_kn"]
            for name, rows in wanted_rows(scene).items() for row in rows}


def missing_rows(scene: dict, ratio: float, done: set[tuple]) -> dict[str, list[dict]]:
    """The rows at ``ratio`` the scene asks for and ``done`` (record keys) lacks."""
    columns = registry.key_columns()
    out = {}
    for name, rows in wanted_rows(scene).items():
        todo = [row for row in rows if record_key({"kt_over_kn": ratio, "method": name, **row},
                                                  columns) not in done]
        if todo:
            out[name] = todo
    return out


def modelled(scene: dict, dim) -> dict:
    """What this scene models and what it skips, and why (for the log and results.json)."""
    an = scene["analysis"]
    out = {"methods": list(an["methods"]),
           "loadings": list(dim.loadings_for(an["quantities"]))}  # the network's dimension
    for method in registry.registered():
        if method.modelled is not None:
            out.update(method.modelled(scene))
    out["xdmf"] = "written" if scene["output"]["xdmf"] else "skipped: output.xdmf = false"
    return out


def metadata(scene, network, comm, log, key, phases) -> dict:
    versions = {"granfem": granfem.__version__, "numpy": np.__version__,
                "python": sys.version.split()[0]}
    for name in ("scipy", "meshio", "h5py", "numba"):  # those this run loaded
        module = sys.modules.get(name)
        versions[name] = getattr(module, "__version__", None) if module else "not loaded"
    from granfem.solvers import backend_metadata  # PETSc's, if the global solve loaded it

    return {**versions, **backend_metadata(), "ranks": comm.Get_size(),
            "threading": threading_metadata(),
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
    with phases("read"):  # the memory the scene needs, from the packing's header: first
        agreed(comm, resources.check_scene, scene, resources.ranks_on_machine(comm))
        packing = load_packing(scene, comm)
    with phases("filter"):
        result = filter_contacts(packing.n_particles, packing.contacts,
                                 of_packing(packing), enabled=scene["packing"]["filter"])
    with phases("network"):
        network = agreed(comm, model_network, packing, result)
        pinned = agreed(comm, pin_node, network, scene["analysis"]["pin_particle"], "scene")
        if "subassembly" in scene["analysis"]["methods"]:
            for line in agreed(comm, resources.check_orders, network,
                               scene["analysis"]["orders"]):
                log(f"  {line}")
        accepted = fingerprints(scene, packing)  # this scene's, and its earlier form
        key = accepted[0]
        for message in packing_warnings(packing):
            log.warn(message)
        introduce(log, network, scene)
        if scene["packing"]["generate"] is not None:  # a file outside the output folder
            log(f"  generated packing cached in {packing.source} (packing.cache_dir; kept for "
                f"reuse by any scene with the same parameters)")
    ratios = scene["contact"]["kt_over_kn"]
    key_columns = registry.key_columns()
    wanted = wanted_keys(scene)
    with phases("output"):  # rank 0 takes the folder's lock here, for the run's life
        records = agreed(comm, folder.prepare, out_dir, accepted,
                         lambda r: record_key(r, key_columns) in wanted, fresh, root=0)
    try:
        return _run_ratios(scene, network, ratios, records, pinned, key, comm, log, phases)
    finally:
        manifest.release(out_dir)


def _run_ratios(scene, network, ratios, records, pinned, key, comm, log, phases):
    out_dir = Path(scene["output"]["dir"])
    key_columns, columns = registry.key_columns(), registry.columns()
    with phases("output"):
        agreed(comm, atomic_write, out_dir / "scene.resolved.toml", scenes.to_toml(scene),
               root=0)
    done = {record_key(r, key_columns) for r in records}
    for ratio in ratios:
        label = folder.ratio_label(ratio)
        missing = missing_rows(scene, ratio, done)
        if not missing:
            log(f"kt/kn = {label}: already in {out_dir / 'results.json'}, skipped (resume)")
            continue
        reused = sum(1 for r in records if r["kt_over_kn"] == ratio)
        log(f"kt/kn = {label}" + (f": {reused} rows reused, "
                                  f"{sum(map(len, missing.values()))} to compute (resume)"
                                  if reused else ""))
        study = RatioStudy(scene, network, ratio, pinned, comm, log, out_dir, phases)
        try:
            new = study.records(missing)
        finally:
            study.destroy()
        with phases("output"):
            new = agree_on_records(comm, new)
            for rec in new:
                log(summary(rec))
            records += new
            done |= {record_key(r, key_columns) for r in new}
            records.sort(key=lambda r: tuple(str(x) for x in record_key(r, key_columns)))
            meta = metadata(scene, network, comm, log, key, phases)
            agreed(comm, manifest.commit, out_dir, ratio, root=0)  # its fields, then its rows
            agreed(comm, write_results, out_dir, records, meta, columns, root=0)
    with phases("output"):  # a results.csv deleted by hand is made again from the records
        agreed(comm, _rebuild_csv, out_dir, records, columns, root=0)
    log(f"results in {out_dir}")
    return records


def _rebuild_csv(out_dir: Path, records, columns):
    if records and not (out_dir / "results.csv").exists():
        write_csv(out_dir, records, columns)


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
    label = registry.lookup(rec["method"]).label(rec)
    pred = f" ({rec['predictor']})" if rec["predictor"] else ""
    values = "  ".join(f"{name}/kn = {rec[name]:.6g}" for name in ("K", "G")
                       if rec.get(name) is not None)
    errors = "".join(f"  err {name} {rec[f'error_{name}']:+.2%}" for name in ("K", "G")
                     if rec.get(f"error_{name}") is not None)
    flags = f"  FLAGGED: {', '.join(rec['flags'])}" if rec.get("flags") else ""
    return f"  {label:<27}{pred:<9} {values}{errors}  [{rec['wall_s']:.2f} s]{flags}"
