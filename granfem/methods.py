"""The methods of one stiffness ratio, computed only as the scene asks (no petsc4py here).

- ``mean_field``: Eq. 21 (no system at all);
- ``mean_field_exact``: the affine field over the actual contacts (the system's kinematics,
  no matrix);
- ``global``: the exact response (assembly, factorisation, one solve per loading); it also
  runs, without rows, when ``compare_exact`` asks for the exact field;
- ``subassembly``: Section 3, every order and stiffness variant.

Each record's ``wall_s`` is all the work done for it, as if computed alone at this ratio
once the packing is read: its own phases plus the shared set-up it needs (the system's
kinematics, the assembly of the global matrix, the native kernels' loading for the first
sub-assembly record of the run). The run's phases (granfem.timing) count every second once.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from granfem.errors import SolverError, collective
from granfem.model.element import contact_forces
from granfem.moduli import Moduli, evaluate, uniform_strain_isotropic

ZERO_MODULUS = 1e-12  # |M| below this fraction of the mean-field value is a mechanism's zero
OUTLIER_FACTOR = 10.0  # a prediction this many times the uniform-strain value is flagged


def moduli_record(ratio, method, moduli: Moduli, wall_s, **extra) -> dict:
    return {"kt_over_kn": ratio, "method": method, "order": extra.pop("order", None),
            "predictor": extra.pop("predictor", None), "stiffness": extra.pop("stiffness", None),
            **moduli.as_dict(), "wall_s": wall_s, **extra}


def clip_mechanism(moduli: Moduli, reference: Moduli) -> Moduli:
    """Set moduli that are zero within round-off (a mechanism) to exactly zero."""
    def clip(value, ref):
        if value is None:
            return None
        return 0.0 if abs(value) <= ZERO_MODULUS * abs(ref) else value

    return replace(moduli, K=clip(moduli.K, reference.K), G=clip(moduli.G, reference.G))


def prediction_flags(m: Moduli, reference: Moduli, exact: Moduli | None,
                     predictor: str) -> list[str]:
    """What is suspicious about a sub-assembly prediction (in units of kn, as m).

    Stress-based values are no bound and may be negative (the method's own failure on
    loose networks at small or large kt/kn); energy-based ones are upper bounds of the
    exact moduli (Eq. 9). Either way a user must be told."""
    flags = []
    for name in ("K", "G"):
        value, ref = getattr(m, name), getattr(reference, name)
        if value is None:
            continue
        if not np.isfinite(value):
            flags.append(f"{name} not finite")
        elif value < 0:
            flags.append(f"negative {name}")
        elif ref > 0 and value > OUTLIER_FACTOR * ref:
            flags.append(f"{name} above {OUTLIER_FACTOR:g}x the uniform-strain value")
        bound = None if exact is None else getattr(exact, name)
        if bound is not None and predictor == "energy" and value < bound * (1 - 1e-9) - 1e-12 * ref:
            flags.append(f"energy-based {name} below the exact value (violates Eq. 9)")
    if m.nu is not None and np.isfinite(m.nu) and not -1.0 <= m.nu <= 1.0:
        flags.append(f"nu = {m.nu:.3g} outside [-1, 1]")
    return flags


def relative_errors(m: Moduli, exact: Moduli | None) -> dict:
    """``error_K``, ``error_G``: (M - M_exact) / M_exact, where the exact value is known."""
    out = {}
    for name in ("K", "G"):
        value = getattr(m, name)
        ref = None if exact is None else getattr(exact, name)
        if value is not None and ref:
            out[f"error_{name}"] = (value - ref) / ref
    return out


def residual_status(solution, tol, log, ratio) -> dict:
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
        elif worst <= 10 * floor:
            state = "round-off limited"
            log.warn(f"kt/kn = {ratio:g}, loading {name}: equilibrium residual {worst:.2e} > "
                     f"{tol:g}, at the double-precision floor {floor:.2e}: the contact terms "
                     f"that cancel in a resultant are far larger than the forces")
        else:
            raise collective(SolverError(
                f"kt/kn = {ratio:g}, loading {name}: the global solve's equilibrium residual "
                f"(Section 4) {worst:.2e} > analysis.residual_tol = {tol:g} (round-off floor "
                f"{floor:.2e}): the field is not an equilibrium; check the solver options"))
        status[name] = {"state": state, "residual_force": solution.residual_force[name],
                        "residual_moment": solution.residual_moment[name], "floor": floor}
    return status


class RatioStudy:
    """Every requested method at one stiffness ratio k_t/k_n; :meth:`records` runs them."""

    kernels_loaded = False  # the native kernels are loaded once per process

    def __init__(self, scene, network, ratio, pinned, comm, log, out_dir, phases):
        from granfem.solvers.assembly import ContactLaw

        self.scene, self.network, self.ratio, self.pinned = scene, network, ratio, pinned
        self.comm, self.log, self.out_dir, self.phases = comm, log, out_dir, phases
        an = scene["analysis"]
        self.methods, self.kn = an["methods"], scene["contact"]["kn"]
        self.loadings = network.dim.loadings_for(an["quantities"])
        self.law = ContactLaw(kn=self.kn, kt=ratio * self.kn,
                              lever_arm=scene["contact"]["lever_arm"],
                              prestress=scene["contact"]["prestress"])
        self.reference = uniform_strain_isotropic(network, self.law.kn, self.law.kt)
        self._system, self.system_s, self.assembly_s = None, 0.0, None
        self.exact, self.exact_moduli = None, None

    # -- shared set-up -------------------------------------------------------------------
    @property
    def system(self):
        """The distributed system (kinematics of the contacts), built on first use: the
        assembly (no PETSc), or its PETSc adapter where the global solve runs."""
        if self._system is None:
            with self.phases("imports"):  # PETSc starts here, only for the global solve
                if "global" in self.methods or self.scene["analysis"]["compare_exact"]:
                    from granfem.solvers.petsc import GlobalSystem as System
                else:
                    from granfem.solvers.assembly import Assembly as System

            t0 = time.perf_counter()
            with self.phases("system"):
                self._system = System(self.network, self.law, self.comm)
            self.system_s = time.perf_counter() - t0
        return self._system

    def assembled(self) -> float:
        """Assemble the global matrix (once); returns the seconds it took."""
        system = self.system
        if self.assembly_s is None:
            t0 = time.perf_counter()
            with self.phases("assembly"):
                system.matrix  # noqa: B018 -- assembled on first use
            self.assembly_s = time.perf_counter() - t0
        return self.assembly_s

    def _evaluate(self, fields):
        t0 = time.perf_counter()
        with self.phases("moduli"):
            response = evaluate(self.system, fields)
        return response, time.perf_counter() - t0

    def _write_fields(self, name, fields, point_data=None) -> float:
        if not self.scene["output"]["xdmf"]:
            return 0.0
        from granfem.output.xdmf import write_fields

        t0 = time.perf_counter()
        with self.phases("output"):
            system = self.system
            forces = {k: contact_forces(system.springs,
                                        system.relative_displacement(
                                            self.network.dim.loadings[k], f))
                      for k, f in fields.items()}
            write_fields(self.out_dir / f"{name}_kt{self.ratio:g}.xdmf", system, fields, forces,
                         point_data)
        return time.perf_counter() - t0

    # -- the methods -------------------------------------------------------------------
    def records(self) -> list[dict]:
        records = []
        if "mean_field" in self.methods:
            records += self.mean_field()
        if "mean_field_exact" in self.methods:
            records += self.mean_field_exact()
        if "global" in self.methods or self.scene["analysis"]["compare_exact"]:
            rows = self.global_solve()
            if "global" in self.methods:
                records += rows
        if "subassembly" in self.methods:
            records += self.subassembly()
        if self.exact_moduli is not None:
            for rec in records:
                if rec["method"] != "global":
                    rec.update(relative_errors(Moduli(rec["K"], rec["G"]), self.exact_moduli))
        return records

    def mean_field(self) -> list[dict]:
        """Eq. 21 from the contact density and <l^2>."""
        t0 = time.perf_counter()
        with self.phases("moduli"):
            m = self.reference.scaled(self.kn)
            m = replace(m, K=m.K if "K" in self.loadings else None,
                        G=m.G if "G" in self.loadings else None)
        return [moduli_record(self.ratio, "mean_field", m, time.perf_counter() - t0)]

    def mean_field_exact(self) -> list[dict]:
        """The affine field over the actual contacts (both predictors)."""
        self.system  # noqa: B018 -- timed as the system phase
        response, wall = self._evaluate({name: None for name in self.loadings})
        wall += self.system_s
        return [moduli_record(self.ratio, "mean_field_exact", m.scaled(self.kn), wall,
                              predictor=predictor, anisotropy=response.anisotropy,
                              tensor=None if response.tensor is None else response.tensor / self.kn)
                for predictor, m in (("stress", response.stress_based),
                                     ("energy", response.energy_based))]

    def global_solve(self) -> list[dict]:
        """The exact response; keeps the fields for the comparisons."""
        from granfem.solvers.global_solve import solve_global

        assembly_s = self.assembled()
        system = self.system
        solution = solve_global(system, loadings=self.loadings, pin_node=self.pinned,
                                options=self.scene["solver"]["options"],
                                residual_tol=self.scene["analysis"]["residual_tol"])
        self.phases.add("factorisation", solution.timings["factorisation_s"])
        self.phases.add("solves", solution.timings["solves_s"] + solution.timings["residual_s"])
        response, moduli_s = self._evaluate(solution.fields)
        self.exact = solution.fields
        maxwell = self.network.maxwell_floppy_modes(self.law.rotations)
        # the exact generic count (granfem.model.rigidity, numba): where a mechanism shows
        # (null pivots, or Maxwell's count > 0) or analysis.diagnostics asks for it
        exact_floppy = None
        if solution.floppy_modes or maxwell or self.scene["analysis"]["diagnostics"]:
            with self.phases("rigidity"):
                from granfem.model.rigidity import floppy_modes_exact

                exact_floppy = floppy_modes_exact(self.network, self.law.rotations)
        if solution.negative_pivots:  # only with contact.prestress (model/prestress.py)
            self.log.warn(f"kt/kn = {self.ratio:g}: the prestressed network is unstable: "
                          f"{solution.negative_pivots} negative pivots (the stiffness is not "
                          f"positive; the energy has no minimum there and the moduli are those "
                          f"of a saddle point)")
        if solution.floppy_modes or exact_floppy:
            self.log.warn(f"kt/kn = {self.ratio:g}: the network is a mechanism: MUMPS found "
                          f"{solution.floppy_modes} null pivots in the pinned global matrix (a "
                          f"threshold-based estimate, often low); Maxwell's count gives at "
                          f"least {maxwell} floppy modes, the exact (generic) count "
                          f"{exact_floppy}")
        moduli = {predictor: clip_mechanism(m, self.reference)
                  for predictor, m in (("stress", response.stress_based),
                                       ("energy", response.energy_based))}
        self.exact_moduli = moduli["stress"].scaled(self.kn)
        t0 = time.perf_counter()
        with self.phases("solves"):
            if all(v in (0.0, None) for v in (moduli["stress"].K, moduli["stress"].G)):
                # no stiffness at all: the forces vanish and a residual relative to them is void
                self.log.warn(f"kt/kn = {self.ratio:g}: moduli zero within round-off (a "
                              f"mechanism that accommodates every strain): reported as 0")
                status = {name: {"state": "mechanism"} for name in solution.fields}
            else:
                status = residual_status(solution, self.scene["analysis"]["residual_tol"],
                                         self.log, self.ratio)
        status_s = time.perf_counter() - t0
        output_s = self._write_fields("global", solution.fields)
        timings = {"system_s": self.system_s, "assembly_s": assembly_s, **solution.timings,
                   "residual_status_s": status_s, "moduli_s": moduli_s, "output_s": output_s}
        wall = sum(timings.values())
        return [moduli_record(
            self.ratio, "global", m.scaled(self.kn), wall, predictor=predictor,
            residual_force=max(solution.residual_force.values()),
            residual_moment=max(solution.residual_moment.values()),
            floppy_modes=solution.floppy_modes, maxwell_floppy_modes=maxwell,
            floppy_modes_exact=exact_floppy, negative_pivots=solution.negative_pivots,
            prestress=self._prestress_note(), anisotropy=response.anisotropy,
            tensor=None if response.tensor is None else response.tensor / self.kn,
            residual=status, timings=timings, iterations=solution.iterations,
            solver=solution.options) for predictor, m in moduli.items()]

    def _prestress_note(self):
        """Where the initial forces came from (None: the paper's model, no prestress)."""
        prestress = self.system.prestress
        return None if prestress is None else prestress.source

    def subassembly(self) -> list[dict]:
        """Section 3: every requested order and stiffness variant."""
        an = self.scene["analysis"]
        kernel_s = 0.0
        t0 = time.perf_counter()
        with self.phases("kernels"):  # the native (C) kernels: loaded once
            from granfem.solvers.patches import load_kernels
            from granfem.solvers.subassembly import predict

            if not RatioStudy.kernels_loaded:
                load_kernels()
                RatioStudy.kernels_loaded = True
                kernel_s = time.perf_counter() - t0
        shared = self.system_s  # the patches need no global matrix (Union builds its rows)
        records = []
        for order in an["orders"]:
            for stiffness in an["stiffness"]:
                prediction = predict(self.system, order, stiffness=stiffness,
                                     singular=an["singular"], rcond=an["pinv_rcond"],
                                     loadings=self.loadings, exact=self.exact,
                                     diagnostics=an["diagnostics"])
                timing = prediction.diagnostics["timing"]
                for phase, key in (("index_sets", "index_sets_s"), ("extraction", "extraction_s"),
                                   ("patch_solves", "solve_s"), ("report", "report_s")):
                    self.phases.add(phase, timing[key])
                response, moduli_s = self._evaluate(prediction.fields)
                output_s = self._write_fields(f"subassembly_m{order}_{stiffness}",
                                              prediction.fields, prediction.point_data)
                wall = prediction.wall_s + moduli_s + output_s + shared + kernel_s
                kernel_s = 0.0  # charged to the first record only
                records += self._subassembly_rows(order, stiffness, response, wall,
                                                  prediction.diagnostics)
        return records

    def _subassembly_rows(self, order, stiffness, response, wall, diagnostics) -> list[dict]:
        rows = []
        reference = self.reference.scaled(self.kn)
        for predictor in self.scene["analysis"]["predictors"]:
            m = response.stress_based if predictor == "stress" else response.energy_based
            m = m.scaled(self.kn)
            flags = prediction_flags(m, reference, self.exact_moduli, predictor)
            if flags:
                self.log.warn(f"kt/kn = {self.ratio:g}, sub-assembly m = {order} {stiffness} "
                              f"({predictor}): {', '.join(flags)} (K/kn = {m.K}, G/kn = {m.G}; "
                              f"uniform strain K/kn = {reference.K:.4g}, G/kn = "
                              f"{reference.G:.4g})")
            rows.append(moduli_record(self.ratio, "subassembly", m, wall, order=order,
                                      predictor=predictor, stiffness=stiffness, flags=flags,
                                      diagnostics=diagnostics))
        return rows

    def destroy(self):
        if self._system is not None:
            self._system.destroy()
