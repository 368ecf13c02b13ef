"""The per-ratio context the methods ask (no petsc4py here), and the runner of the methods.

:class:`RatioStudy` holds what every method of one stiffness ratio k_t/k_n shares: the
scene, the network, the contact law, the uniform-strain reference (Eq. 21), the phases and
the log, and builds on first use what a method needs (granfem.methods.registry.NEEDS): the
system (the contacts' kinematics), the assembled global matrix, the native kernels, the
exact field (the global solve, by the registry's exact method). :meth:`RatioStudy.records`
runs the registered methods on the rows asked of them.

Each record's ``wall_s`` is all the work done for it, as if computed alone at this ratio
once the packing is read: the wall time of the batch that produced it plus the shared
set-up its method needs (the system's kinematics, the assembly of the global matrix, the
exact solve, the native kernels' loading for the first record of the run that needs them).
The run's phases (granfem.timing) count every second once.
"""

from __future__ import annotations

import time

import numpy as np

from granfem.methods import registry
from granfem.model.element import contact_forces
from granfem.moduli import Moduli, evaluate, uniform_strain_isotropic
from granfem.output.folder import field_stem, ratio_label

ONCE_PER_PROCESS = ("kernels",)  # set-ups charged to the first record of the run only


def relative_errors(m: Moduli, exact: Moduli | None) -> dict:
    """``error_K``, ``error_G``: (M - M_exact) / M_exact, where the exact value is known."""
    out = {}
    for name in ("K", "G"):
        value = getattr(m, name)
        ref = None if exact is None else getattr(exact, name)
        if value is not None and ref:
            out[f"error_{name}"] = (value - ref) / ref
    return out


def bound_flags(method, record, exact: Moduli | None, reference: Moduli) -> list[str]:
    """The flags of a row whose value is beyond the bound its method declares for its
    predictor (granfem.methods.registry.Bound), in units of kn as the record."""
    bound = method.bounds.get(record.get("predictor"))
    if bound is None or exact is None:
        return []
    flags = []
    for name in ("K", "G"):
        value, ref = record.get(name), getattr(exact, name)
        if value is None or ref is None or not np.isfinite(value):
            continue
        if bound.violated(value, ref, getattr(reference, name)):
            side = "below" if bound.side == "upper" else "above"
            flags.append(f"{record['predictor']}-based {name} {side} the exact value "
                         f"(violates {bound.source})")
    return flags


class RatioStudy:
    """Every requested method at one stiffness ratio k_t/k_n; :meth:`records` runs them."""

    kernels_loaded = False  # the native kernels are loaded once per process

    def __init__(self, scene, network, ratio, pinned, comm, log, out_dir, phases):
        from granfem.solvers.assembly import ContactLaw

        self.scene, self.network, self.ratio, self.pinned = scene, network, ratio, pinned
        self.comm, self.log, self.out_dir, self.phases = comm, log, out_dir, phases
        self.label = ratio_label(ratio)  # the ratio as the log and file names show it
        self.analysis, self.kn = scene["analysis"], scene["contact"]["kn"]
        self.loadings = network.dim.loadings_for(self.analysis["quantities"])
        self.law = ContactLaw(kn=self.kn, kt=ratio * self.kn,
                              lever_arm=scene["contact"]["lever_arm"],
                              prestress=scene["contact"]["prestress"])
        self.reference = uniform_strain_isotropic(network, self.law.kn, self.law.kt)
        self.setup: dict[str, float] = {}  # need -> seconds of its set-up at this ratio
        self._system = self._exact = None

    # -- what the methods need (granfem.methods.registry.NEEDS) ----------------------------
    def _set_up(self, need, build, phase=None):
        """Run ``build`` once, timed as ``setup[need]`` without the set-ups it triggers."""
        if need in self.setup:
            return
        nested = sum(self.setup.values())
        t0 = time.perf_counter()
        if phase is None:
            build()
        else:
            with self.phases(phase):
                build()
        self.setup[need] = max(0.0, time.perf_counter() - t0 - (sum(self.setup.values())
                                                                 - nested))

    @property
    def system(self):
        """The distributed system (kinematics of the contacts), built on first use: the
        assembly (no PETSc), or its PETSc adapter where the global matrix is needed."""
        if "system" not in self.setup:
            with self.phases("imports"):  # PETSc starts here, only for the global matrix
                if self.computes_exact or any("matrix" in m.needs
                                              for m in registry.registered()
                                              if m.name in self.analysis["methods"]):
                    from granfem.solvers.petsc import GlobalSystem as System
                else:
                    from granfem.solvers.assembly import Assembly as System

        def build():
            self._system = System(self.network, self.law, self.comm)

        self._set_up("system", build, "system")
        return self._system

    def matrix(self):
        """The assembled global matrix (once)."""
        system = self.system
        self._set_up("matrix", lambda: system.matrix, "assembly")
        return system.matrix

    def kernels(self):
        """The native (C) kernels of the patch solves: loaded once per process (its seconds
        are charged to the first record of the run that needs them)."""
        if "kernels" in self.setup:
            return
        seconds, t0 = 0.0, time.perf_counter()
        with self.phases("kernels"):
            from granfem.solvers.patches import load_kernels

            if not RatioStudy.kernels_loaded:
                load_kernels()
                RatioStudy.kernels_loaded = True
                seconds = time.perf_counter() - t0
        self.setup["kernels"] = seconds

    @property
    def computes_exact(self) -> bool:
        """Whether the scene computes the exact field (its method, or compare_exact)."""
        return computes_exact(self.scene)

    @property
    def exact(self):
        """The exact solution (the registry's exact method: the global solve), or None if
        no exact method is registered."""
        method = registry.exact_method()
        if method is not None:
            def build():
                self._exact = method.exact(self)

            self._set_up("exact", build)
        return self._exact

    @property
    def exact_fields(self):
        """The exact fluctuation fields where the scene computes them, else None."""
        return self.exact.fields if self.computes_exact and self.exact else None

    @property
    def exact_moduli(self) -> Moduli | None:
        """The exact moduli (units of kn) where the scene computes them, else None."""
        return self.exact.moduli if self.computes_exact and self.exact else None

    def provide(self, need: str):
        """Set ``need`` (one of granfem.methods.registry.NEEDS) up now."""
        {"system": lambda: self.system, "matrix": self.matrix, "kernels": self.kernels,
         "exact": lambda: self.exact}[need]()

    def charge(self, needs) -> float:
        """The set-up seconds of ``needs`` a batch of rows is charged (those done once per
        process go to the first batch that needs them)."""
        seconds = 0.0
        for need in needs:
            seconds += self.setup.get(need, 0.0)
            if need in ONCE_PER_PROCESS:
                self.setup[need] = 0.0
        return seconds

    # -- what the methods share --------------------------------------------------------
    def evaluate(self, fields):
        """The field's response (granfem.moduli.evaluate), timed as the moduli phase."""
        with self.phases("moduli"):
            return evaluate(self.system, fields)

    def record(self, method: str, row: dict, moduli: Moduli, **extra) -> dict:
        """One row: its identity (every key column; None where it has no such axis), the
        moduli (units of kn) and what the method reports beside them."""
        key = dict.fromkeys(registry.key_columns()[len(registry.HEAD):])
        return {"kt_over_kn": self.ratio, "method": method, **key, **row, **moduli.as_dict(),
                "wall_s": 0.0, **extra}

    def write_fields(self, method: str, row: dict, fields, point_data=None) -> str | None:
        """The fields as XDMF + HDF5 (with output.xdmf; None otherwise): returns the files'
        stem (granfem.output.folder.field_stem), which the records keep."""
        if not self.scene["output"]["xdmf"]:
            return None
        from granfem.output.xdmf import write_fields

        stem = field_stem(self.ratio, method, registry.lookup(method).file_parts(row))
        with self.phases("output"):
            system = self.system
            forces = {k: contact_forces(system.springs,
                                        system.relative_displacement(
                                            self.network.dim.loadings[k], f))
                      for k, f in fields.items()}
            write_fields(self.out_dir / f"{stem}.xdmf", system, fields, forces, point_data)
        return stem

    # -- the runner ----------------------------------------------------------------------
    def records(self, missing: dict[str, list[dict]]) -> list[dict]:
        """The records of the ``missing`` rows (method name -> rows), method by method in
        the registry's order, each batch timed; errors against the exact field and bound
        flags added where the scene computes it."""
        wanted = [m for m in registry.registered() if missing.get(m.name)]
        if wanted and self.computes_exact:
            self.exact  # noqa: B018 -- first: every row's errors, the deviations
        out = []
        reference = self.reference.scaled(self.kn)
        for method in wanted:
            for need in method.needs:
                self.provide(need)
            batches = iter(method.compute(self, missing[method.name]))
            while True:
                before, t0 = sum(self.setup.values()), time.perf_counter()
                batch = next(batches, None)
                if batch is None:
                    break
                own = time.perf_counter() - t0 - (sum(self.setup.values()) - before)
                charged = self.charge(method.needs)
                for rec in batch:
                    rec["wall_s"] = own + charged
                    self._judge(method, rec, reference)
                out += batch
        return out

    def _judge(self, method, rec, reference):
        """Errors against the exact moduli, and the row's flags (warned of)."""
        exact = self.exact_moduli
        if exact is not None and method.exact is None:
            rec.update(relative_errors(Moduli(rec["K"], rec["G"]), exact))
        bounds = bound_flags(method, rec, exact, reference)
        if bounds or "flags" in rec:
            rec["flags"] = list(rec.get("flags") or []) + bounds
        if rec.get("flags"):
            predictor = f" ({rec['predictor']})" if rec.get("predictor") else ""
            self.log.warn(f"kt/kn = {self.label}, {method.label(rec)}{predictor}: "
                          f"{', '.join(rec['flags'])} (K/kn = {rec['K']}, G/kn = {rec['G']}; "
                          f"uniform strain K/kn = {reference.K:.4g}, G/kn = "
                          f"{reference.G:.4g})")

    def destroy(self):
        if self._system is not None:
            self._system.destroy()


def computes_exact(scene) -> bool:
    """Whether a scene computes the exact field: a requested method needs it (the global
    solve's own rows), or analysis.compare_exact asks for it."""
    an = scene["analysis"]
    if registry.exact_method() is None:
        return False
    return an["compare_exact"] or any("exact" in m.needs for m in registry.registered()
                                      if m.name in an["methods"])
