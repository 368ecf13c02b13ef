"""``global``: the exact response (Eqs. 16-17 over the whole assembly), the registry's exact
method.

Assembly, factorisation and one solve per loading (granfem.solvers.global_solve); the
exact field it gives is kept for the other methods' errors and the sub-assembly's
deviation statistics, so it also runs, without rows, when ``compare_exact`` asks for it.
Both predictors are reported; for the exact field they agree (Eq. 9 with Eq. 19).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from granfem.errors import InputError, SolverError, collective
from granfem.keys import Key
from granfem.methods.registry import PREDICTORS, Axis, Method, predicted, register
from granfem.moduli import Moduli

ZERO_MODULUS = 1e-12  # |M| below this fraction of the mean-field value is a mechanism's zero
ROUND_OFF_FACTOR = 10.0  # a residual within this factor of its floor is round-off limited


@dataclass
class Exact:
    """The exact solution at one ratio: its fields, moduli (units of kn) and rows."""

    fields: dict        # loading -> owned-DOF fluctuation array
    moduli: Moduli      # the stress-based moduli, in units of kn (the errors' reference)
    rows: dict          # predictor -> the record of that predictor


def clip_mechanism(moduli: Moduli, reference: Moduli) -> Moduli:
    """Set moduli that are zero within round-off (a mechanism) to exactly zero."""
    def clip(value, ref):
        if value is None:
            return None
        return 0.0 if abs(value) <= ZERO_MODULUS * abs(ref) else value

    return replace(moduli, K=clip(moduli.K, reference.K), G=clip(moduli.G, reference.G))


def residual_status(solution, tol, log, label) -> dict:
    """Each loading's equilibrium residual against the tolerance and its round-off floor
    (granfem.solvers.global_solve.equilibrium_residual): ``ok``, ``round-off limited``
    (within 10x the floor, warned of); above both, the field is not an equilibrium and the
    run fails (SolverError: no row is written for it)."""
    status = {}
    for name in solution.fields:
        floor = solution.residual_floor[name]
        worst = max(solution.residual_force[name], solution.residual_moment[name])
        if worst <= tol:
            state = "ok"
        elif worst <= ROUND_OFF_FACTOR * floor:
            state = "round-off limited"
            log.warn(f"kt/kn = {label}, loading {name}: equilibrium residual {worst:.2e} > "
                     f"{tol:g}, at the double-precision floor {floor:.2e}: the contact terms "
                     f"that cancel in a resultant are far larger than the forces")
        else:
            raise collective(SolverError(
                f"kt/kn = {label}, loading {name}: the global solve's equilibrium residual "
                f"(Section 4) {worst:.2e} > analysis.residual_tol = {tol:g} (round-off floor "
                f"{floor:.2e}): the field is not an equilibrium; check the solver options"))
        status[name] = {"state": state, "residual_force": solution.residual_force[name],
                        "residual_moment": solution.residual_moment[name], "floor": floor}
    return status


def exact_count_text(count) -> str:
    """The exact count in a warning: the number, or why there is none (granfem.model.rigidity:
    the numerical rank of a 3D network above RANK_DOFS_LIMIT DOFs is not computed)."""
    return str(count) if count is not None else "not computed (network above the dense rank's size)"


def pivot_warning(label, negative_pivots: int, prestressed: bool) -> str:
    """What negative pivots of the pinned global matrix (MUMPS INFOG(12)) mean. With
    contact.prestress the geometric stiffness of the initial forces can make the matrix
    indefinite: the network is unstable. Without it the matrix is a sum of element matrices
    B^T diag(kn, kt) B, positive semi-definite: negative pivots are round-off on the null
    pivots of a mechanism, not an instability."""
    if prestressed:
        return (f"kt/kn = {label}: the prestressed network is unstable: {negative_pivots} "
                f"negative pivots (the stiffness is not positive; the energy has no minimum "
                f"there and the moduli are those of a saddle point)")
    return (f"kt/kn = {label}: {negative_pivots} negative pivots in the pinned global matrix, "
            f"which without prestress is positive semi-definite: round-off on the null "
            f"pivots of a mechanism (its floppy modes), not an instability")


def solve(study) -> Exact:
    """The exact response at the study's ratio, with its diagnostics (warned of)."""
    from granfem.errors import agreed
    from granfem.scene import petsc_options

    an, log, label, kn = study.analysis, study.log, study.label, study.kn
    system = study.system  # the PETSc adapter: PETSc starts there, timed as imports
    from granfem.solvers.global_solve import solve_global
    study.matrix()
    options = agreed(study.comm, petsc_options, study.scene, root=0)  # viewer files ready
    solution = solve_global(system, loadings=study.loadings, pin_node=study.pinned,
                            options=options, residual_tol=an["residual_tol"])
    if solution.unused_options:  # as -options_left says: misspelled, or never reached
        message = (f"scene [solver] options never used by PETSc: "
                   f"{', '.join(solution.unused_options)}")
        if message not in log.warnings:
            log.warn(message)
    study.phases.add("factorisation", solution.timings["factorisation_s"])
    study.phases.add("solves", solution.timings["solves_s"] + solution.timings["residual_s"])
    t0 = time.perf_counter()
    response = study.evaluate(solution.fields)
    moduli_s = time.perf_counter() - t0
    maxwell = study.network.maxwell_floppy_modes(study.law.rotations)
    # the exact count (granfem.model.rigidity: the pebble game's generic count in the plane,
    # the numerical rank in 3D up to its size limit, else None): where a mechanism shows
    # (null pivots, or Maxwell's count > 0) or analysis.diagnostics asks for it
    exact_floppy = None
    if solution.floppy_modes or maxwell or an["diagnostics"]:
        with study.phases("rigidity"):
            from granfem.model.rigidity import floppy_modes_exact

            exact_floppy = floppy_modes_exact(study.network, study.law.rotations)
    prestress = system.prestress  # where the initial forces came from (None: the paper's)
    if solution.negative_pivots:
        log.warn(pivot_warning(label, solution.negative_pivots, prestress is not None))
    if solution.floppy_modes or exact_floppy:
        log.warn(f"kt/kn = {label}: the network is a mechanism: MUMPS found "
                 f"{solution.floppy_modes} null pivots in the pinned global matrix (a "
                 f"threshold-based estimate, often low); Maxwell's count gives at least "
                 f"{maxwell} floppy modes, the exact count {exact_count_text(exact_floppy)}")
    moduli = {p: clip_mechanism(predicted(response, p), study.reference) for p in PREDICTORS}
    t0 = time.perf_counter()
    with study.phases("solves"):
        if all(v in (0.0, None) for v in (moduli["stress"].K, moduli["stress"].G)):
            # no stiffness at all: the forces vanish and a residual relative to them is void
            log.warn(f"kt/kn = {label}: moduli zero within round-off (a mechanism that "
                     f"accommodates every strain): reported as 0")
            status = {name: {"state": "mechanism"} for name in solution.fields}
        else:
            status = residual_status(solution, an["residual_tol"], log, label)
    status_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    stem = study.write_fields("global", {}, solution.fields)
    output_s = time.perf_counter() - t0
    timings = {"system_s": study.setup["system"], "assembly_s": study.setup["matrix"],
               **solution.timings, "residual_status_s": status_s, "moduli_s": moduli_s,
               "output_s": output_s}
    tensor = None if response.tensor is None else response.tensor / kn
    rows = {p: study.record(
        "global", {"predictor": p}, m.scaled(kn),
        residual_force=max(solution.residual_force.values()),
        residual_moment=max(solution.residual_moment.values()),
        floppy_modes=solution.floppy_modes, maxwell_floppy_modes=maxwell,
        floppy_modes_exact=exact_floppy, negative_pivots=solution.negative_pivots,
        prestress=None if prestress is None else prestress.source,
        anisotropy=response.anisotropy, tensor=tensor, residual=status, timings=timings,
        iterations=solution.iterations, solver=solution.options, fields=stem)
        for p, m in moduli.items()}
    return Exact(fields=solution.fields, moduli=moduli["stress"].scaled(kn), rows=rows)


def compute(study, rows):
    """The exact rows asked for (the solve is the study's exact set-up, charged to them)."""
    exact = study.exact
    yield [exact.rows[row["predictor"]] for row in rows]


def check(src, an):
    """The values of the global solve's keys."""
    if an["residual_tol"] <= 0:
        raise InputError(src, "analysis.residual_tol", f"> 0, got {an['residual_tol']}")
    if an["pin_particle"] < -1:
        raise InputError(src, "analysis.pin_particle", f"-1 or a particle index >= 0, got "
                         f"{an['pin_particle']}")


METHOD = register(Method(
    name="global", doc="the exact response (the global solve, Eqs. 16-17)",
    compute=compute, exact=solve, check=check,
    keys={
        "pin_particle": Key("int", -1, "packing index of the particle whose translations are "
                            "pinned in the global solve (-1: the first modelled particle)"),
        "residual_tol": Key("float", 1e-8, "largest acceptable equilibrium residual (Section 4 "
                            "measure) of the global solve; larger is reported with its cause"),
    },
    axes=(Axis("predictor", values=PREDICTORS, show=None, file=None),),
    needs=("system", "matrix", "exact"),
    columns=("residual_force", "residual_moment", "floppy_modes", "maxwell_floppy_modes",
             "floppy_modes_exact", "anisotropy"),
    modelled=lambda scene: {"global_solve": (
        "run: requested" if "global" in scene["analysis"]["methods"] else
        "run for compare_exact (no global rows)" if scene["analysis"]["compare_exact"] else
        "skipped: neither requested nor compare_exact")},
))
