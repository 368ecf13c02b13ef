"""A study: one scene, every requested stiffness ratio and method, results on disk.

For each k_t/k_n the runner builds the global system once and computes, as asked:
``global`` (the exact response, Section 4's "DEM"), ``mean_field`` (Eq. 21),
``mean_field_exact`` (the affine field over the actual contacts) and ``subassembly``
(Section 3, every order and stiffness variant). Results are rewritten atomically after
each stiffness ratio, so an interrupted study loses at most the ratio in progress and,
run again with the same scene, resumes after the last finished one.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

import granfem
from granfem import scene as scenes
from granfem.model.network import build_network
from granfem.moduli import LOADINGS, Moduli, contact_forces, evaluate, uniform_strain_isotropic
from granfem.output.xdmf import write_fields
from granfem.output.results import atomic_write, read_results, record_key, write_results
from granfem.packing.io import read_packing
from granfem.packing.readers import read_any
from granfem.packing.tiling import tile
from granfem.solvers.global_solve import solve_global
from granfem.solvers.system import ContactLaw, GlobalSystem

ZERO_MODULUS = 1e-12  # |M| below this fraction of the mean-field value is a mechanism's zero
EPS = np.finfo(float).eps


class Log:
    """Messages printed once (rank 0) and warnings kept for the metadata."""

    def __init__(self, comm):
        self.comm, self.warnings = comm, []

    def __call__(self, message: str):
        PETSc.Sys.Print(message, comm=self.comm)

    def warn(self, message: str):
        self.warnings.append(message)
        self(f"warning: {message}")


def load_packing(scene: dict, comm=MPI.COMM_WORLD):
    """The scene's packing: read (any supported format) or generated (rank 0, cached)."""
    pk = scene["packing"]
    if pk["generate"] is not None:
        from granfem.packing.generate import generate_cached  # every rank: LAMMPS runs on all
        path = str(generate_cached(pk["generate"], pk["cache_dir"], comm=comm))
        packing = read_packing(path)
    else:
        packing = read_any(pk["file"], tol=pk["contact_tol"], box=pk["box"] or None)
    kx, ky = pk["tile"]
    return tile(packing, kx, ky) if (kx, ky) != (1, 1) else packing


def pin_node(network, particle: int, source) -> int:
    """Node of the pinned particle (-1: node of the first modelled particle)."""
    if particle < 0:
        return int(np.argmin(network.particle))
    hit = np.flatnonzero(network.particle == particle)
    if not hit.size:
        from granfem.errors import InputError
        raise InputError(source, "analysis.pin_particle",
                         f"a modelled particle (not a rattler or filtered out), got {particle}")
    return int(hit[0])


def moduli_record(ratio, method, moduli: Moduli, wall_s, **extra) -> dict:
    return {"kt_over_kn": ratio, "method": method, "order": extra.pop("order", None),
            "predictor": extra.pop("predictor", None), "stiffness": extra.pop("stiffness", None),
            **moduli.as_dict(), "wall_s": wall_s, **extra}


def maxwell_floppy_modes(system) -> int:
    """Maxwell's lower bound on the floppy modes of the pinned network: degrees of freedom
    less the two pinned translations less the constraints (one per contact with k_t = 0,
    two with k_t > 0). Exact when the network carries no state of self-stress (checked
    against the dense null space in tests/test_extremes.py)."""
    lay = system.layout
    per_contact = 1 if lay.d == 2 else 2
    return max(0, lay.n_dofs - 2 - per_contact * system.network.n_contacts)


def clip_mechanism(moduli: Moduli, reference: Moduli) -> Moduli:
    """Set moduli that are zero within round-off (a mechanism) to exactly zero."""
    k = 0.0 if abs(moduli.K) <= ZERO_MODULUS * abs(reference.K) else moduli.K
    g = 0.0 if abs(moduli.G) <= ZERO_MODULUS * abs(reference.G) else moduli.G
    return Moduli(K=k, G=g)


def residual_status(system, solution, tol, log, ratio) -> dict:
    """Compare the equilibrium residual with the tolerance and with its round-off floor.

    A particle's resultant is a sum of contact terms k (Delta^alpha + B W) that cancel;
    where the equilibrium forces are far smaller than those terms (k_t/k_n -> 0 below
    isostaticity, where the fluctuations nearly cancel the mean field), double precision
    cannot resolve the resultant better than about eps * (largest contact term) * (most
    contacts on a particle), which relative to the mean normal force is the floor here."""
    status = {}
    degree = np.bincount(system.network.contacts.ravel(), minlength=system.network.n_nodes).max()
    b_abs = np.abs(system.kinematics(system.owned))
    for name, field in solution.fields.items():
        alpha = LOADINGS[name]
        fn = contact_forces(system.springs, system.relative_displacement(alpha, field))[:, 0]
        affine = np.abs(system.affine_relative_displacement(alpha, system.owned))
        terms = affine + np.einsum("mki,mi->mk", b_abs,
                                   np.abs(system.gather_contact_dofs(field)))
        largest = float(np.max(terms @ system.springs, initial=0.0))
        largest = system.comm.allreduce(largest, op=MPI.MAX)
        sums = system.comm.allreduce(np.array([np.abs(fn).sum(), len(fn)]), op=MPI.SUM)
        mean_fn = sums[0] / max(sums[1], 1)
        floor = EPS * degree * largest / mean_fn if mean_fn > 0 else float("inf")
        worst = max(solution.residual_force[name], solution.residual_moment[name])
        if worst <= tol:
            state = "ok"
        elif worst <= 10 * floor:
            state = "round-off limited"
            log.warn(f"kt/kn = {ratio:g}, loading {name}: equilibrium residual {worst:.2e} > "
                     f"{tol:g}, at the double-precision floor {floor:.2e}: the contact terms "
                     f"that cancel in a resultant are up to {largest / mean_fn:.2e} times the "
                     f"mean normal force")
        else:
            state = "above tolerance"
            log.warn(f"kt/kn = {ratio:g}, loading {name}: equilibrium residual {worst:.2e} > "
                     f"{tol:g} (round-off floor {floor:.2e}); check the solver options")
        status[name] = {"state": state, "residual_force": solution.residual_force[name],
                        "residual_moment": solution.residual_moment[name], "floor": floor}
    return status


def run_ratio(scene, network, ratio, pinned, comm, log, out_dir) -> list[dict]:
    """All requested records for one stiffness ratio k_t/k_n."""
    an, kn = scene["analysis"], scene["contact"]["kn"]
    methods = an["methods"]
    law = ContactLaw(kn=kn, kt=ratio * kn, lever_arm=scene["contact"]["lever_arm"])
    records = []
    t0 = time.perf_counter()
    reference = uniform_strain_isotropic(network, law.kn, law.kt)
    if "mean_field" in methods:
        records.append(moduli_record(ratio, "mean_field",
                                     Moduli(reference.K / kn, reference.G / kn),
                                     time.perf_counter() - t0))
    t0 = time.perf_counter()
    system = GlobalSystem(network, law, comm)
    setup_s = time.perf_counter() - t0
    if "mean_field_exact" in methods:
        t0 = time.perf_counter()
        affine = evaluate(system, {name: None for name in LOADINGS})
        wall = setup_s + time.perf_counter() - t0
        for predictor, m in (("stress", affine.stress_based), ("energy", affine.energy_based)):
            records.append(moduli_record(ratio, "mean_field_exact", Moduli(m.K / kn, m.G / kn),
                                         wall, predictor=predictor, anisotropy=affine.anisotropy,
                                         tensor=affine.tensor / kn))
    exact = None
    if "global" in methods or "subassembly" in methods:
        t0 = time.perf_counter()
        system.matrix  # assembly, timed here  # noqa: B018
        assembly_s = time.perf_counter() - t0
        solution = solve_global(system, loadings=tuple(LOADINGS), pin_node=pinned,
                                options=scene["solver"]["options"])
        response = evaluate(system, solution.fields)
        wall = setup_s + time.perf_counter() - t0
        exact = solution.fields
        maxwell = maxwell_floppy_modes(system)
        if solution.floppy_modes:
            log.warn(f"kt/kn = {ratio:g}: the network is a mechanism: MUMPS found "
                     f"{solution.floppy_modes} null pivots in the pinned global matrix (a "
                     f"threshold-based estimate, often low); Maxwell's count gives at least "
                     f"{maxwell} floppy modes")
        moduli = {}
        for predictor, m in (("stress", response.stress_based), ("energy", response.energy_based)):
            moduli[predictor] = clip_mechanism(m, reference)
        if moduli["stress"] == Moduli(0.0, 0.0):
            # no stiffness at all: the forces vanish and a residual relative to them is void
            log.warn(f"kt/kn = {ratio:g}: moduli zero within round-off (a mechanism that "
                     f"accommodates every strain): reported as 0")
            status = {name: {"state": "mechanism"} for name in solution.fields}
        else:
            status = residual_status(system, solution, an["residual_tol"], log, ratio)
        timings = {"network_s": setup_s, "assembly_s": assembly_s, **solution.timings}
        for predictor, m in moduli.items():
            records.append(moduli_record(
                ratio, "global", Moduli(m.K / kn, m.G / kn), wall, predictor=predictor,
                residual_force=max(solution.residual_force.values()),
                residual_moment=max(solution.residual_moment.values()),
                floppy_modes=solution.floppy_modes, maxwell_floppy_modes=maxwell,
                anisotropy=response.anisotropy,
                tensor=response.tensor / kn, residual=status, timings=timings,
                iterations=solution.iterations, solver=solution.options))
        if scene["output"]["xdmf"]:
            forces = {name: contact_forces(system.springs,
                                           system.relative_displacement(LOADINGS[name], f))
                      for name, f in solution.fields.items()}
            write_fields(out_dir / f"global_kt{ratio:g}.xdmf", system, solution.fields,
                                forces)
    if "subassembly" in methods:
        records += run_subassembly(scene, system, ratio, exact, log, out_dir)
    if exact is not None:
        for vec in exact.values():
            vec.destroy()
    system.destroy()
    return records


def run_subassembly(scene, system, ratio, exact, log, out_dir) -> list[dict]:
    """Section 3 predictions: every requested order and stiffness variant."""
    from granfem.solvers.subassembly import load_kernels, predict

    an, kn = scene["analysis"], scene["contact"]["kn"]
    records = []
    load_kernels()  # once per process (numba's disk cache): not any order's own time
    for order in an["orders"]:
        for stiffness in an["stiffness"]:
            prediction = predict(system, order, stiffness=stiffness, singular=an["singular"],
                                 rcond=an["pinv_rcond"], loadings=("K", "G"), exact=exact)
            t0 = time.perf_counter()
            response = evaluate(system, prediction.fields)
            wall = prediction.wall_s + time.perf_counter() - t0
            for predictor in an["predictors"]:
                m = response.stress_based if predictor == "stress" else response.energy_based
                records.append(moduli_record(ratio, "subassembly", Moduli(m.K / kn, m.G / kn),
                                             wall, order=order, predictor=predictor,
                                             stiffness=stiffness,
                                             diagnostics=prediction.diagnostics))
            if scene["output"]["xdmf"]:
                forces = {name: contact_forces(system.springs,
                                               system.relative_displacement(LOADINGS[name], f))
                          for name, f in prediction.fields.items()}
                write_fields(out_dir / f"subassembly_m{order}_{stiffness}_kt{ratio:g}.xdmf",
                                    system, prediction.fields, forces, prediction.point_data)
            for vec in prediction.fields.values():
                vec.destroy()
    return records


def metadata(scene, network, comm, log) -> dict:
    import meshio
    import petsc4py
    import scipy

    return {"granfem": granfem.__version__, "petsc": ".".join(map(str, PETSc.Sys.getVersion())),
            "petsc4py": petsc4py.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "meshio": meshio.__version__, "ranks": comm.Get_size(),
            "petsc_options": PETSc.Options().getAll(), "scene_fingerprint": scenes.fingerprint(scene),
            "packing": {"file": network.packing.source, "attrs": network.packing.attrs,
                        **network.statistics()},
            "warnings": log.warnings}


def run(scene: dict, comm=MPI.COMM_WORLD, fresh: bool = False) -> list[dict]:
    """Run a resolved scene; returns the records (also written to the output directory)."""
    log = Log(comm)
    out_dir = Path(scene["output"]["dir"])
    network = build_network(load_packing(scene, comm), filtering=scene["packing"]["filter"])
    stats = network.statistics()
    log(f"granfem {granfem.__version__} on {comm.Get_size()} rank(s): {network.packing.source}")
    log(f"  {stats['particles']} particles ({stats['particles_in_file'] - stats['particles']} "
        f"rattlers or filtered out), {stats['contacts']} contacts, Gamma = "
        f"{stats['coordination']:.4f}, eta = {stats['packing_fraction']:.4f}")
    removed = stats["filtering"]["removed_contacts"]
    if scene["packing"]["filter"]:
        log("  filtering removed contacts: " + ", ".join(f"{k} {v}" for k, v in removed.items()))
    pinned = pin_node(network, scene["analysis"]["pin_particle"], "scene")
    fingerprint = scenes.fingerprint(scene)
    records = []
    previous = None if fresh else (read_results(out_dir) if comm.Get_rank() == 0 else None)
    previous = comm.bcast(previous, root=0)
    if previous and previous.get("metadata", {}).get("scene_fingerprint") == fingerprint:
        records = previous["records"]
    done = {r["kt_over_kn"] for r in records}
    if comm.Get_rank() == 0:
        atomic_write(out_dir / "scene.resolved.toml", scenes.to_toml(scene))
    for ratio in scene["contact"]["kt_over_kn"]:
        if ratio in done:
            log(f"kt/kn = {ratio:g}: already in {out_dir / 'results.json'}, skipped (resume)")
            continue
        log(f"kt/kn = {ratio:g}")
        new = run_ratio(scene, network, ratio, pinned, comm, log, out_dir)
        # a row's time is its slowest rank's; every rank returns rank 0's records
        slowest = np.array([r["wall_s"] for r in new], dtype=float)
        comm.Allreduce(MPI.IN_PLACE, slowest, op=MPI.MAX)
        for rec, wall in zip(new, slowest):
            rec["wall_s"] = float(wall)
        new = comm.bcast(new, root=0)
        for rec in new:
            label = rec["method"]
            if rec["method"] == "subassembly":
                label += f" m={rec['order']} {rec['stiffness']}"
            pred = f" ({rec['predictor']})" if rec["predictor"] else ""
            log(f"  {label:<27}{pred:<9} K/kn = {rec['K']:.6g}  G/kn = {rec['G']:.6g}"
                f"  [{rec['wall_s']:.2f} s]")
        records += new
        records.sort(key=lambda r: tuple(str(x) for x in record_key(r)))
        meta = metadata(scene, network, comm, log)
        if comm.Get_rank() == 0:
            write_results(out_dir, records, meta)
        comm.Barrier()  # every rank returns only once the files are on disk
    log(f"results in {out_dir}")
    return records
