"""The exact ("DEM-equivalent") response: the global equilibrium solve under an imposed
periodic affine deformation (Eq. 16 over the whole assembly, every particle inner).

Rigid modes: the fluctuation system is singular by the d rigid translations of the
periodic assembly (granfem.dimension). One particle's translations are pinned (its
rows and columns replaced by the identity, scaled by K's mean diagonal) because that works
with any KSP, direct or iterative, and costs nothing; the solution is then shifted to zero
mean translation (Eq. 10: fluctuations average to zero), which changes no relative
displacement. Which
particle is pinned does not change the moduli (tested).

The KSP has the options prefix ``granfem_global_``. Defaults: ``preonly`` + MUMPS
Cholesky (LDL^T, symmetric) ordered by AMD on one rank and AMF on more (ICNTL(7),
:func:`mumps_ordering`), null-pivot detection (ICNTL(24) = 1), one factorisation for all
loadings, one BLAS thread per core share of each rank (the choices are measured in
scripts/bench_global.py and scripts/bench_trade.py). Near a
mechanism (k_t/k_n -> 0) MUMPS can run out of workspace (INFOG(1) = -8, -9); the
factorisation is then repeated with more. Anything can be overridden on the command line
or in the scene, e.g. ``-granfem_global_ksp_type cg -granfem_global_pc_type gamg``. A KSP
that does not converge raises SolverError. With MUMPS, the null pivots found (INFOG(28))
flag a mechanism; their number is a threshold-based estimate of its floppy modes (often
low: the runner also reports Maxwell's count).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from granfem.errors import SolverError, agreed_or_abort, collective
from granfem.model.element import contact_forces
from granfem.model.equilibrium import residual_parts, section4_residual
from granfem.solvers.petsc import GlobalSystem, PETSc
from granfem.solvers.threads import blas_threads, threads_per_rank

PREFIX = "granfem_global_"
DEFAULTS = {"ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}
# ICNTL(7), measured fastest (scripts/bench_trade.py solvers; this MUMPS has no METIS or
# SCOTCH): AMD on one rank, AMF on more, each 10-18 % ahead of the other there. For spheres
# PORD measured 1.6-2.3x faster than AMD on one rank (scripts/bench_3d.py, docs/benchmarks.md)
# but is not the default: granfem/memory.py's 3D law is calibrated on AMD's fill, and PORD's
# growth with N was not measured (a user asks for it with mat_mumps_icntl_7 = 4)
MUMPS_ORDERING_ONE_RANK = 0  # AMD
MUMPS_ORDERING_RANKS = 2     # AMF
MUMPS_WORKSPACE_PERCENT = 100  # ICNTL(14): workspace over the analysis estimate, in %
MUMPS_WORKSPACE_RETRIES = 3     # x4 (at least 20 %) each time a factorisation runs out
EPS = np.finfo(float).eps
DEFAULT_RESIDUAL_TOL = 1e-8  # the scene's analysis.residual_tol default
ROUND_OFF_MARGIN = 10.0  # a residual within this factor of its round-off floor is accepted


def mumps_ordering(ranks: int) -> int:
    """The default ICNTL(7) of a factorisation over ``ranks`` ranks."""
    return MUMPS_ORDERING_ONE_RANK if ranks == 1 else MUMPS_ORDERING_RANKS


@dataclass
class Solution:
    """Fluctuation fields of the global solve and their quality, per loading."""

    fields: dict                       # loading -> owned-DOF array (zero-mean fluctuations)
    residual_force: dict               # loading -> max |resultant force| / mean |f_n|
    residual_moment: dict              # loading -> max |moment| / (mean |f_n| R-bar)
    residual_floor: dict               # loading -> what double precision can resolve
    floppy_modes: int | None           # MUMPS null pivots (None: not a MUMPS factorisation)
    linear_residual: dict = field(default_factory=dict)  # loading -> ||K u - b|| / ||b||
    linear_floor: dict = field(default_factory=dict)     # loading -> its round-off floor
    iterations: dict = field(default_factory=dict)
    negative_pivots: int | None = None  # MUMPS INFOG(12) of LDL^T: > 0, not positive (prestress)
    timings: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    unused_options: list = field(default_factory=list)  # scene options PETSc never read


class InsertedOptions:
    """Options put into the PETSc database under a prefix for the life of one solver.

    Firedrake's ``OptionsManager.inserted_options`` pattern: the scene's options go in
    where the command line says nothing (the command line wins), stay there while the
    solver is set up and used (MUMPS reads its ICNTL options at ``PCSetUp``, after
    ``KSPSetFromOptions``), and are taken out when it is destroyed: nothing leaks into
    the next solver."""

    def __init__(self, prefix: str, options: dict):
        self.prefix, self.options, self.added = prefix, dict(options), []

    def insert(self):
        db = PETSc.Options()
        for key, value in self.options.items():
            name = self.prefix + key
            if not db.hasName(name):
                db[name] = str(value)
                self.added.append(name)

    def unused(self) -> list[str]:
        """The options put in that no PETSc object has read (misspelled, or of a solver
        that was never made), without the prefix."""
        return [name[len(self.prefix):] for name in self.added if not option_used(name)]

    def remove(self):
        db = PETSc.Options()
        for name in self.added:
            db.delValue(name)
        self.added = []


def option_used(name: str) -> bool:
    """Whether a PETSc object read option ``name`` (``PetscOptionsUsed``, what
    ``-options_left`` reports; petsc4py does not expose it)."""
    import ctypes

    used = ctypes.c_int(0)
    function = ctypes.CDLL(PETSc.__file__).PetscOptionsUsed
    function.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.POINTER(ctypes.c_int)]
    if function(None, name.encode(), ctypes.byref(used)) != 0:
        return True  # cannot tell: say nothing
    return bool(used.value)


def apply_options(ksp: PETSc.KSP, options: dict) -> dict:
    """Set the defaults, then ``ksp.setFromOptions()`` (the database holds the scene's
    and the command line's options); returns the options in effect."""
    db = PETSc.Options()
    ksp.setType(DEFAULTS["ksp_type"])
    pc = ksp.getPC()
    pc.setType(DEFAULTS["pc_type"])
    pc.setFactorSolverType(DEFAULTS["pc_factor_mat_solver_type"])
    ksp.setFromOptions()
    factor_key = PREFIX + "pc_factor_mat_solver_type"
    if pc.getType() in ("lu", "cholesky") and not db.hasName(factor_key):
        pc.setFactorSolverType(DEFAULTS["pc_factor_mat_solver_type"])  # survive a new pc_type
    resolved = {"ksp_type": ksp.getType(), "pc_type": pc.getType()}
    if pc.getType() in ("lu", "cholesky"):
        resolved["pc_factor_mat_solver_type"] = pc.getFactorSolverType()
    return {**resolved, **{k: str(v) for k, v in options.items()}}


def petsc_message(exc: PETSc.Error) -> str:
    """The one line of a PETSc error that says what went wrong (its last line)."""
    lines = [line.split("] ", 1)[-1].strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else f"PETSc error code {exc.ierr}"


def petsc_agreed(comm, what, call, *args):
    """``call(*args)``, a collective PETSc call that may fail on some ranks only (a viewer's
    file is opened on rank 0 alone): a PETSc error becomes a SolverError ``what()``: its
    message, on every rank together, or the job ends if the other ranks stay stuck in the
    call (granfem.errors.agreed_or_abort). Never a hang."""
    def attempt():
        try:
            return call(*args)
        except PETSc.Error as exc:
            raise SolverError(f"{what()}: {petsc_message(exc)}") from None

    return agreed_or_abort(comm, attempt)


class GlobalSolver:
    """Pinned copy of the global matrix, one KSP, solves for any affine loading."""

    def __init__(self, system: GlobalSystem, pin_node: int = 0, options: dict | None = None):
        self.system = system
        lay = system.layout
        self._t0 = time.perf_counter()
        self.matrix, self._pinned_mine = system.pinned_matrix(pin_node)
        # what the residual check of each solve needs: ||K||_inf of the pinned matrix and
        # the most entries in a row (a node's DOFs coupled to itself and its neighbours)
        self.matrix_norm = self.matrix.norm(PETSc.NormType.INFINITY)
        degree = np.bincount(system.network.contacts.ravel(), minlength=lay.n_nodes).max()
        self.row_width = lay.d * (1 + int(degree))
        self.residuals = {}  # alpha key -> (relative residual, its round-off floor)
        options = options or {}
        self.workspace_percent = MUMPS_WORKSPACE_PERCENT
        # one share of the cores per rank: BLAS threads of several ranks must not contend
        self.blas_threads = threads_per_rank(system.comm)
        # the default ordering goes in through the database, as a scene's would: MUMPS
        # resets ICNTL(7) from its options at set-up, so MatMumpsSetIcntl cannot set it
        ordering = {"mat_mumps_icntl_7": mumps_ordering(system.comm.Get_size())}
        self._scope = InsertedOptions(PREFIX, {**ordering, **options})
        self._scope.insert()
        self.scene_options = list(options)
        self.ksp = None
        try:
            self._set_up(options)
        except BaseException:
            self.destroy()
            raise

    def _set_up(self, options: dict):
        self._factorise(options)
        # near a mechanism (k_t/k_n -> 0) the null and delayed pivots can exhaust MUMPS's
        # workspace estimate (INFOG(1) = -8 or -9, which depends on the pivot sequence): the
        # MUMPS guide's remedy is a larger ICNTL(14); retried up to MUMPS_WORKSPACE_RETRIES times
        for _ in range(MUMPS_WORKSPACE_RETRIES):
            if not (self.mumps and self.infog(1) in (-8, -9)):
                break
            self.ksp.destroy()
            self.workspace_percent = max(4 * self.workspace_percent, 20)
            self._factorise(options)
        self.setup_s = time.perf_counter() - self._t0
        if self.mumps:  # the ordering in effect (default, scene or command line)
            self.options["mat_mumps_icntl_7"] = PETSc.Options().getString(
                PREFIX + "mat_mumps_icntl_7")
        self.floppy_modes = self.infog(28) if self.mumps else None
        # negative pivots of the symmetric factorisation (Sylvester's inertia): a stiffness
        # that is not positive, possible only with contact.prestress (an unstable network)
        self.negative_pivots = self.infog(12) if self.mumps else None

    def _factorise(self, options: dict):
        self.ksp = PETSc.KSP().create(comm=self.system.comm)
        self.ksp.setOptionsPrefix(PREFIX)
        self.ksp.setOperators(self.matrix)
        scene = f", scene options {options}" if options else ""
        self.options = petsc_agreed(self.system.comm, lambda: f"global solver (options "
                                    f"prefix -{PREFIX}{scene})", apply_options, self.ksp,
                                    options)
        self.ksp.setErrorIfNotConverged(False)
        pc = self.ksp.getPC()
        self.mumps = pc.getType() in ("lu", "cholesky") and pc.getFactorSolverType() == "mumps"
        if self.mumps:
            pc.setFactorSetUpSolverType()
            factor = pc.getFactorMatrix()
            factor.setMumpsIcntl(24, 1)  # null-pivot detection: flags a mechanism
            factor.setMumpsIcntl(14, self.workspace_percent)  # command line still wins
        with blas_threads(self.blas_threads):
            petsc_agreed(self.system.comm, lambda: f"setting up the global solver "
                         f"{self.options}", self.ksp.setUp)

    def infog(self, i: int) -> int:
        """MUMPS's global information INFOG(i) of the factorisation."""
        return self.ksp.getPC().getFactorMatrix().getMumpsInfog(i)

    def solve(self, alpha) -> tuple[np.ndarray, int]:
        """Zero-mean fluctuation field (owned DOFs) for the displacement gradient ``alpha``,
        and the KSP's iteration count."""
        b = self.system.affine_load(alpha)
        b.setValues(self._pinned_mine, np.zeros(len(self._pinned_mine)))
        b.assemble()
        x = b.duplicate()
        with blas_threads(self.blas_threads):
            petsc_agreed(self.system.comm, lambda: f"global solve {self.options}",
                         self.ksp.solve, b, x)
        reason = self.ksp.getConvergedReason()
        if reason > 0:
            self.residuals[_key(alpha)] = self._relative_residual(b, x)
        b.destroy()
        if reason <= 0:
            x.destroy()
            detail = ""
            if self.mumps:
                detail = (f"; MUMPS INFOG(1) = {self.infog(1)}, INFOG(2) = {self.infog(2)} "
                          f"with ICNTL(14) = {self.workspace_percent} (MUMPS users' guide, "
                          f"'Error diagnostics')")
            raise collective(SolverError(
                f"global KSP ({self.options}) did not converge: reason {reason} after "
                f"{self.ksp.getIterationNumber()} iterations{detail}"))
        field = x.getArray().copy()
        x.destroy()
        remove_mean_translation(field, self.system.layout, self.system.dim.translation)
        return field, self.ksp.getIterationNumber()

    def _relative_residual(self, b, x) -> tuple[float, float]:
        """||K u - b||_inf / ||b||_inf of the pinned system (K u as PETSc computes it) and
        its round-off floor eps (entries per row) ||K||_inf ||u||_inf / ||b||_inf: what
        computing K u in double precision can resolve."""
        r = b.duplicate()
        self.matrix.mult(x, r)
        r.axpy(-1.0, b)
        norm_r, norm_b = r.norm(PETSc.NormType.INFINITY), b.norm(PETSc.NormType.INFINITY)
        r.destroy()
        if norm_b == 0.0:
            return (0.0 if norm_r == 0.0 else float("inf")), 0.0
        floor = EPS * self.row_width * self.matrix_norm * x.norm(PETSc.NormType.INFINITY)
        return float(norm_r / norm_b), float(floor / norm_b)

    def destroy(self):
        if self.ksp is not None:
            self.ksp.destroy()
        self.matrix.destroy()
        self._scope.remove()

    def unused_options(self) -> list[str]:
        """The scene's options that PETSc has not read so far (as -options_left says)."""
        return [k for k in self._scope.unused() if k in self.scene_options]


def _key(alpha) -> tuple:
    return tuple(np.asarray(alpha, dtype=float).ravel())


def remove_mean_translation(field: np.ndarray, layout, translation: slice) -> None:
    """Shift the translation fluctuations to zero mean over all particles (Eq. 10)."""
    local = field.reshape(-1, layout.d)
    u = translation
    mean = layout.comm.allreduce(local[:, u].sum(axis=0), op=MPI.SUM) / layout.n_nodes
    local[:, u] -= mean


def equilibrium_residual(system: GlobalSystem, alpha, field: np.ndarray):
    """Section 4's measure (granfem.model.equilibrium) of the field under ``alpha``, and its
    round-off floor: (force ratio, moment ratio, floor).

    A particle's resultant is a sum of contact terms k (Delta^alpha + B W) that cancel;
    where the equilibrium forces are far smaller than those terms (k_t/k_n -> 0 below
    isostaticity, where the fluctuations nearly cancel the mean field), double precision
    cannot resolve the resultant better than about eps * (largest contact term) * (most
    contacts on a particle), which relative to the mean normal force is the floor."""
    dim = system.dim
    res = system.generalised_force(alpha, field).reshape(-1, system.layout.d)
    rotations = res[:, dim.rotation]  # none without rotations (k_t = 0)
    moment = np.hypot.reduce(np.abs(rotations), axis=1) if rotations.size else np.zeros(0)
    fn = contact_forces(system.springs, system.relative_displacement(alpha, field))[:, 0]
    fmax, mmax, total, loaded = residual_parts(res[:, dim.translation], moment, fn)
    comm = system.comm
    largest = comm.allreduce(system.largest_contact_term(alpha, field), op=MPI.MAX)
    fmax, mmax = comm.allreduce(fmax, op=MPI.MAX), comm.allreduce(mmax, op=MPI.MAX)
    total, loaded = comm.allreduce(np.array([total, loaded], dtype=float), op=MPI.SUM)
    force, moment = section4_residual(fmax, mmax, total, int(loaded), system.network.mean_radius)
    nw = system.network
    degree = int(np.bincount(nw.contacts.ravel(), minlength=nw.n_nodes).max())
    mean_fn = total / loaded if loaded else 0.0
    floor = EPS * degree * largest / mean_fn if mean_fn > 0 else float("inf")
    return float(force), float(moment), float(floor)


def check_linear_residual(name: str, residual: float, floor: float, tol: float,
                          options: dict) -> None:
    """The solve's own check: ||K u - b|| / ||b|| of the pinned system within ``tol`` or
    within 10x its round-off floor; otherwise a (collective) SolverError, never a row. A KSP
    can report convergence for a field that is not the solution (``preonly`` with no
    factorisation, a loose ``ksp_rtol``, MUMPS options that discard pivots)."""
    if residual <= tol or residual <= ROUND_OFF_MARGIN * floor:
        return
    raise collective(SolverError(
        f"global solve ({options}), loading {name}: relative residual ||K u - b|| / ||b|| = "
        f"{residual:.3g} > analysis.residual_tol = {tol:g} (round-off floor {floor:.2g}): the "
        f"field is not the solution; use a direct solver or tighten ksp_rtol"))


def solve_global(system: GlobalSystem, loadings=None, pin_node: int = 0,
                 options: dict | None = None,
                 residual_tol: float = DEFAULT_RESIDUAL_TOL) -> Solution:
    """Factorise once, solve every loading (all the dimension's when ``loadings`` is
    None), check each solve's relative residual against ``residual_tol``
    (:func:`check_linear_residual`), measure the equilibrium residual of each.

    ``timings``: ``factorisation_s`` (pinned copy, options, symbolic and numeric
    factorisation, or the preconditioner's set-up), ``solves_s`` and ``residual_s``."""
    solver = GlobalSolver(system, pin_node=pin_node, options=options)
    try:
        fields, res_f, res_m, floor, its = {}, {}, {}, {}, {}
        linear, linear_floor = {}, {}
        t0 = time.perf_counter()
        alphas = system.dim.loadings
        loadings = tuple(alphas) if loadings is None else loadings
        for name in loadings:
            fields[name], its[name] = solver.solve(alphas[name])
            linear[name], linear_floor[name] = solver.residuals[_key(alphas[name])]
            check_linear_residual(name, linear[name], linear_floor[name], residual_tol,
                                  solver.options)
        solves_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        for name in loadings:
            res_f[name], res_m[name], floor[name] = equilibrium_residual(
                system, alphas[name], fields[name])
        residual_s = time.perf_counter() - t0
        solution = Solution(fields=fields, residual_force=res_f, residual_moment=res_m,
                        residual_floor=floor, floppy_modes=solver.floppy_modes, iterations=its,
                        negative_pivots=solver.negative_pivots, linear_residual=linear,
                        linear_floor=linear_floor,
                        timings={"factorisation_s": solver.setup_s, "solves_s": solves_s,
                                 "residual_s": residual_s},
                        options=solver.options, unused_options=solver.unused_options())
    except BaseException:
        # the solve did not finish (an error, or Ctrl-C through granfem.cli's Interrupts):
        # the collective clean-up can fail where another rank has already left (MUMPS's
        # MatDestroy, INFOG(1) = -3, seen under SIGINT to both ranks), and the first
        # exception is the one to report
        with contextlib.suppress(PETSc.Error):
            solver.destroy()
        raise
    solver.destroy()  # also takes the scene's options out of the database
    return solution
