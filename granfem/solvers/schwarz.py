"""The order-m patches as an overlapping Schwarz preconditioner of the global system, and
the iterations it drives from the sub-assembly prediction to the exact field
(docs/refined.md; issue 23).

For the order-m patches i (granfem.solvers.subassembly: the inner nodes of particle i's
sub-assembly, Fig. 2) let R_i restrict a field to patch i's DOFs, A_i = R_i K R_i^T its
matrix (a principal submatrix of K, Eq. 16) and R_i^0 to its centre's DOFs only. Then

- the **restricted** operator M_r^-1 = sum_i R_i^0T R_i^0 A_i^-1 R_i is the sub-assembly
  method itself: M_r^-1 b, with b the affine load (Eqs. 16-17), is the order-m prediction
  {u*, w*} of Section 3 (each patch solved with its outer particles at the mean field, only
  the centre kept). It is not symmetric: its Krylov method is FGMRES;
- the **symmetric** (additive) operator M_a^-1 = sum_i R_i^T A_i^-1 R_i keeps every inner
  DOF of every patch. It is symmetric positive definite (every A_i is, on a filtered
  network; a floppy patch gets its pseudo-inverse, semi-definite), so conjugate gradients
  apply.

Both iterations start from the prediction x_0 = M_r^-1 b and run on the pinned global
system (granfem.solvers.petsc.GlobalSystem.pinned_matrix, the matrix of the global
solve): the pinned particle's translations are zero in x_0 (a uniform translation changes
no relative displacement) and the preconditioners return r_p / K_pp there, so that block
decouples and stays zero; on the other DOFs the pinned matrix is K itself.

Every patch is factorised once (granfem.solvers.patches.factor_patches, C): the additive
variant keeps the packed inverse of each A_i (n(n+1)/2 doubles: Cholesky, then the inverse
from it), the restricted one only the centre's d rows of A_i^-1 (d n doubles), and each
application is a gather, one pass over the stored rows and a scatter. The union of a
rank's patches reaches (m-1) hops into the other ranks' nodes: one PETSc scatter brings
the residual there and, for the additive variant, adds the corrections back (SCATTER_REVERSE).

The conjugate gradient is written out here (petsc4py Vec operations and the PETSc matrix:
KSPCG does not expose its coefficients) so that every step's alpha_k and (r_k, z_k) give
the Hestenes-Stiefel error estimate with a delay d (Strakos and Tichy 2002):

    ||x - x_k||_K^2 = sum_{j>=k} alpha_j (r_j, z_j)  ~  eta_k = sum_{j=k}^{k+d-1} alpha_j (r_j, z_j)

which is a lower bound of the error in exact arithmetic (the terms dropped are
||x - x_{k+d}||_K^2 >= 0) and numerically stable. Each CG step lowers the potential energy
of Eq. 5 by alpha_k (r_k, z_k) / 2A: the energy of every iterate is that of a kinematically
admissible field and bounds the exact one from above (Eq. 9), decreasing to it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from granfem.solvers.patches import PatchStatus, Schwarz, apply_patches, factor_patches
from granfem.solvers.petsc import PETSc, create_vec
from granfem.solvers.subassembly import DEFAULT_RCOND, SINGULAR, Union, patch_sets
from granfem.solvers.threads import blas_threads

VARIANTS = {"symmetric": Schwarz.ADDITIVE, "restricted": Schwarz.RESTRICTED}
KRYLOV = {"symmetric": "cg", "restricted": "fgmres"}
DEFAULT_DELAY = 4  # d of the error estimate: iterations beyond an iterate it looks at
GMRES_RESTART = 100


class SchwarzOperator:
    """A rank's order-``order`` patches, factorised once; applies M_a^-1 or M_r^-1 to
    distributed Vecs (collective) and gives the sub-assembly prediction M_r^-1 b."""

    def __init__(self, system, order: int, variant: str, pinned_matrix, pinned_mine,
                 singular: str = "filter", rcond: float = DEFAULT_RCOND):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {tuple(VARIANTS)}, got {variant!r}")
        if singular not in SINGULAR:
            raise ValueError(f"singular must be one of {SINGULAR}, got {singular!r}")
        self.system, self.order, self.variant = system, int(order), variant
        self.kind = VARIANTS[variant]
        lay = system.layout
        timing = {}
        t = time.perf_counter()
        sets = patch_sets(system, self.order)
        timing["index_sets_s"] = time.perf_counter() - t
        t = time.perf_counter()
        part = Union(system, sets.union, "local", [])
        timing["extraction_s"] = time.perf_counter() - t
        t = time.perf_counter()
        hs = sets.hops
        self.ptr, self.nodes = hs.ptr, sets.local_nodes
        n_union = len(sets.union)
        with blas_threads(1):
            self.offsets, self.store, self.status, self.discarded = factor_patches(
                hs.ptr, sets.local_nodes, hs.n_outer, lay.d, *part.csr, n_union, self.kind,
                singular == "pinv", rcond)
        timing["factorisation_s"] = time.perf_counter() - t
        # the union's DOFs as a sequential Vec, and the scatter from (and back to) the
        # distributed fields
        union_dofs = lay.node_dofs(sets.union).ravel().astype(PETSc.IntType)
        self._local_r = PETSc.Vec().createSeq(len(union_dofs), comm=PETSc.COMM_SELF)
        self._local_z = self._local_r.duplicate()
        template = create_vec(lay)
        index = PETSc.IS().createGeneral(union_dofs, comm=PETSc.COMM_SELF)
        self._scatter = PETSc.Scatter().create(template, index, self._local_r, None)
        index.destroy()
        template.destroy()
        self._pinned = np.asarray(pinned_mine, dtype=np.int64) - lay.dof_start
        diag = pinned_matrix.getDiagonal()
        self._pinned_diag = diag.getArray()[self._pinned].copy()
        diag.destroy()
        self.applications = 0
        self.timing = timing
        counts = np.bincount(self.status, minlength=len(PatchStatus))
        comm = system.comm
        self.counts = {s.name.lower(): int(comm.allreduce(int(counts[s]), op=MPI.SUM))
                       for s in PatchStatus}
        self.stored_doubles = int(comm.allreduce(int(self.offsets[-1]), op=MPI.SUM))

    def _gather(self, r: PETSc.Vec) -> np.ndarray:
        self._scatter.scatter(r, self._local_r, PETSc.InsertMode.INSERT_VALUES,
                              PETSc.ScatterMode.FORWARD)
        return self._local_r.getArray(readonly=True)

    def apply(self, r: PETSc.Vec, z: PETSc.Vec) -> None:
        """z = M^-1 r (collective): the variant's operator on the unpinned DOFs, r / K_pp on
        the pinned ones."""
        self.applications += 1
        local = self._gather(r)
        d = self.system.layout.d
        if self.kind == Schwarz.ADDITIVE:
            self._local_z.set(0.0)
            zl = self._local_z.getArray()
            apply_patches(self.ptr, self.nodes, d, self.kind, self.offsets, self.store,
                          self.status, local, z=zl)
            del zl
            z.set(0.0)
            self._scatter.scatter(self._local_z, z, PETSc.InsertMode.ADD_VALUES,
                                  PETSc.ScatterMode.REVERSE)
        else:
            out = z.getArray()
            apply_patches(self.ptr, self.nodes, d, self.kind, self.offsets, self.store,
                          self.status, local, out=out)
            del out
        if len(self._pinned):
            values = z.getArray()
            values[self._pinned] = r.getArray(readonly=True)[self._pinned] / self._pinned_diag
            del values

    def prediction(self, b: PETSc.Vec) -> np.ndarray:
        """M_r^-1 b on the owned DOFs: the order-m sub-assembly field {u*, w*} of the load
        ``b`` (each patch's centre kept; Section 3), from either variant's factors."""
        local = self._gather(b)
        out = np.zeros(self.system.layout.n_local_dofs)
        apply_patches(self.ptr, self.nodes, self.system.layout.d, self.kind, self.offsets,
                      self.store, self.status, local, out=out)
        return out

    def destroy(self):
        for obj in (self._local_r, self._local_z, self._scatter):
            obj.destroy()


class ShellContext:
    """The operator as petsc4py's Python PC context (PCSHELL): ``apply(pc, r, z)``."""

    def __init__(self, operator: SchwarzOperator):
        self.operator = operator

    def apply(self, pc, r, z):
        self.operator.apply(r, z)


@dataclass
class Iterate:
    """What one iterate x_k of one loading says about itself."""

    iteration: int
    residual: float            # ||b - K x_k|| / ||b|| (2-norm, pinned system)
    energy: float              # 2A Pi(x_k) (Eq. 5 times twice the area), tracked by CG
    time_s: float              # solver seconds to reach it (set-up included, monitor not)
    energy_drop: float = 0.0   # alpha_k (r_k, z_k) = ||x_k - x_{k+1}||_K^2 = 2A (Pi_k - Pi_k+1)
    response: dict = field(default_factory=dict)  # the monitor's figures (moduli)


@dataclass
class Iteration:
    """The iterates of one loading, where the iteration stopped and what it reports."""

    iterates: list
    reported: int = 0                # the iterate reported (its estimate is complete)
    field: np.ndarray | None = None  # that iterate (owned DOFs)
    reason: str = ""                 # rtol, target, max_iterations, breakdown
    converged: bool = False

    def estimate(self, k: int, delay: int) -> tuple[float, int]:
        """eta_k = sum_{j=k}^{k+d-1} alpha_j (r_j, z_j) (an estimate, and in exact
        arithmetic a lower bound, of ||x - x_k||_K^2) over the steps taken, and how many
        of the d terms that was."""
        steps = self.iterates[k:min(k + delay, len(self.iterates) - 1)]
        return float(sum(it.energy_drop for it in steps)), len(steps)

    def relative_estimate(self, k: int, delay: int) -> float:
        """The estimated relative error of iterate k's energy-based moduli,
        (Pi_k - Pi) / Pi ~ eta_k / (2A Pi_k - eta_k)."""
        eta, _ = self.estimate(k, delay)
        rest = self.iterates[k].energy - eta
        return float(eta / rest) if rest > 0 else float("inf")


def shift_to_pin(field: np.ndarray, system, pinned_mine) -> np.ndarray:
    """``field`` shifted by the uniform translation that makes the pinned particle's
    translations zero (no relative displacement changes: Eq. 3). Collective."""
    lay = system.layout
    local = field.reshape(-1, lay.d).copy()
    mine = np.asarray(pinned_mine, dtype=np.int64)
    value = field[mine - lay.dof_start] if len(mine) else np.zeros(
        int(np.arange(lay.d)[system.dim.translation].size))
    value = system.comm.allreduce(np.asarray(value, dtype=float), op=MPI.SUM)
    local[:, system.dim.translation] -= value
    return local.ravel()


def pinned_start(system, operator: SchwarzOperator, pinned_mine, alpha):
    """(b, x0) for the loading ``alpha``: the right-hand side of the pinned system (the
    affine load of Eqs. 16-17, zero on the pinned rows; the caller destroys it) and the
    starting iterate, the operator's order-m prediction shifted so that the pinned particle
    does not move (:func:`shift_to_pin`). Collective."""
    load = system.affine_load(alpha)
    x0 = shift_to_pin(operator.prediction(load), system, pinned_mine)
    load.setValues(pinned_mine, np.zeros(len(pinned_mine)))
    load.assemble()
    return load, x0


def fused_dots(comm, *pairs) -> list[float]:
    """The dot products of the Vec ``pairs`` in one reduction over ``comm`` (one
    synchronisation per CG step for the step's coefficient, residual and energy)."""
    local = np.array([np.dot(a.getArray(readonly=True), b.getArray(readonly=True))
                      for a, b in pairs])
    return [float(v) for v in comm.allreduce(local, op=MPI.SUM)]


def conjugate_gradients(matrix, operator: SchwarzOperator, b, x0: np.ndarray,
                        mean_field_energy: float, *, rtol: float, target: float,
                        max_iterations: int, delay: int = DEFAULT_DELAY, monitor=None,
                        start_s: float = 0.0) -> Iteration:
    """Preconditioned CG on the pinned ``matrix`` x = ``b`` from ``x0`` (owned array, pinned
    DOFs zero) with the additive operator (collective).

    ``mean_field_energy`` is 2A Pi(0), the mean field's; 2A Pi(x) = 2A Pi(0) - x.r - x.b
    (r = b - K x) follows every iterate at the cost of two dot products. Reported is the
    first iterate k whose relative residual is <= ``rtol`` or whose estimated relative
    energy error (:meth:`Iteration.relative_estimate`) is <= ``target`` (0: not asked),
    once the ``delay`` steps its estimate needs are done; else (``max_iterations`` steps,
    or CG broke down: round-off) the run is not converged and reports the last iterate
    whose estimate is complete, ``delay`` before the last one reached.
    ``monitor(k, x)`` (owned array) -> dict is called on each iterate, untimed."""
    x = create_vec(operator.system.layout)
    x.setArray(x0)
    r, z, p, q = x.duplicate(), x.duplicate(), x.duplicate(), x.duplicate()
    matrix.mult(x, r)
    r.aypx(-1.0, b)                      # r = b - K x
    norm_b = b.norm() or 1.0
    operator.apply(r, z)
    z.copy(p)
    comm = operator.system.comm
    rz, rr, xr, xb = fused_dots(comm, (r, z), (r, r), (x, r), (x, b))
    t0, untimed = time.perf_counter(), 0.0
    run = Iteration(iterates=[])
    kept = {0: x.getArray(readonly=True).copy()}
    met, reason, k = None, "max_iterations", 0
    while True:
        it = Iterate(iteration=k, residual=float(np.sqrt(max(rr, 0.0)) / norm_b),
                     energy=float(mean_field_energy - xr - xb),
                     time_s=start_s + time.perf_counter() - t0 - untimed)
        if monitor is not None:
            tm = time.perf_counter()
            it.response = monitor(k, x.getArray(readonly=True))
            untimed += time.perf_counter() - tm
        run.iterates.append(it)
        if met is None and it.residual <= rtol:
            met, reason = k, "rtol"
        if met is None and target > 0 and k >= delay and \
                run.relative_estimate(k - delay, delay) <= target:
            met, reason = k - delay, "target"
        if (met is not None and k >= met + delay) or k >= max_iterations:
            break
        matrix.mult(p, q)
        pq = p.dot(q)
        if not (pq > 0.0 and rz > 0.0):  # r = 0 to round-off, or the matrix is not positive
            if met is None:
                reason = "breakdown"
            break
        alpha = rz / pq
        x.axpy(alpha, p)
        r.axpy(-alpha, q)
        it.energy_drop = float(alpha * rz)
        operator.apply(r, z)
        rz_new, rr, xr, xb = fused_dots(comm, (r, z), (r, r), (x, r), (x, b))
        p.aypx(rz_new / rz, z)            # p = z + beta p
        rz = rz_new
        k += 1
        kept[k] = x.getArray(readonly=True).copy()
        for j in [j for j in kept if j < k - delay and j != met]:
            del kept[j]
    run.converged = met is not None
    run.reason = reason
    # not converged: the last iterate whose estimate has its d terms (iterate 0 if none has)
    run.reported = met if met is not None else max(0, k - delay)
    run.field = kept[run.reported]
    for v in (x, r, z, p, q):
        v.destroy()
    return run


def gmres(matrix, operator: SchwarzOperator, b, x0: np.ndarray, mean_field_energy: float, *,
          rtol: float, max_iterations: int, monitor=None, start_s: float = 0.0,
          restart: int = GMRES_RESTART) -> Iteration:
    """FGMRES (PETSc KSP, right-preconditioned by the restricted operator as a PCSHELL) on
    the pinned ``matrix`` x = ``b`` from ``x0``: every iterate is built
    (``KSPBuildSolution``) for its residual, energy and ``monitor``. Stops at relative
    residual ``rtol`` (unpreconditioned 2-norm, relative to ||b||) or ``max_iterations``."""
    comm = operator.system.comm
    ksp = PETSc.KSP().create(comm=comm)
    ksp.setOperators(matrix)
    ksp.setType("fgmres")
    ksp.setGMRESRestart(restart)
    ksp.setTolerances(rtol=rtol, atol=0.0, max_it=max_iterations)
    ksp.setInitialGuessNonzero(True)
    ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
    pc = ksp.getPC()
    pc.setType("python")  # PETSc's PCSHELL through petsc4py: operator.apply(pc, r, z)
    pc.setPythonContext(ShellContext(operator))
    x = create_vec(operator.system.layout)
    x.setArray(x0)
    norm_b = b.norm() or 1.0
    run = Iteration(iterates=[])
    built = x.duplicate()
    residual = x.duplicate()
    t0 = [time.perf_counter(), 0.0]

    def record(ksp, k, rnorm):
        tm = time.perf_counter()
        ksp.buildSolution(built)
        matrix.mult(built, residual)
        residual.aypx(-1.0, b)
        it = Iterate(iteration=k, residual=float(residual.norm() / norm_b),
                     energy=float(mean_field_energy - built.dot(residual) - built.dot(b)),
                     time_s=start_s + tm - t0[0] - t0[1])
        if monitor is not None:
            it.response = monitor(k, built.getArray(readonly=True))
        run.iterates.append(it)
        t0[1] += time.perf_counter() - tm

    ksp.setMonitor(record)
    ksp.solve(b, x)
    converged = ksp.getConvergedReason()
    run.converged = converged > 0
    run.reason = "rtol" if converged > 0 else "max_iterations" if converged == -3 else \
        f"KSP reason {converged}"
    run.reported = len(run.iterates) - 1
    run.field = x.getArray(readonly=True).copy()
    for obj in (ksp, x, built, residual):
        obj.destroy()
    return run
