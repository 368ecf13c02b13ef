"""LAMMPS as the generator's DEM engine (``[packing.generate] engine = "lammps"``).

Debian's ``python3-lammps`` / ``liblammps0`` (LAMMPS 29 Sep 2021, GRANULAR package, MPI) run
the same protocol as the embedded numba DEM: the same gas (:mod:`granfem.generator.gas`), the
same compression stages (:func:`granfem.generator.stages.compress`), the same pressure search
and static criterion (:mod:`granfem.generator.search`, Section 4's residual of
:mod:`granfem.model.equilibrium`), through :class:`LammpsDEM`, an object with the interface
of :class:`granfem.generator.dem.DEM` that drives a LAMMPS instance on a communicator
(every rank of it calls the same methods). The final state is written by LAMMPS as a
``dump custom`` of the atoms and a ``dump local`` of the contacts with their forces, and read
back with :func:`granfem.packing.readers.read_lammps_dump` (the contacts as LAMMPS saw them).

The contact law is ``pair_style gran/hooke/history kn kt 0 0 mu 0`` (linear springs,
Cundall-Strack tangential springs with the Coulomb limit; no contact damping), time
integration ``fix nve/sphere disc`` (disk moments of inertia m r^2 / 2) with
``fix enforce2d``, the box strain rate ``fix deform ... trate`` (true strain rate, as the
numba DEM's ``L <- L (1 + edot dt)`` per step). What LAMMPS lacks is replaced as follows:

* Cundall's local damping (compression) by viscous damping ``fix viscous`` of the
  translations, coefficient ``alpha sqrt(kn m_mean)``; FIRE (relaxation) by LAMMPS's own
  FIRE minimizer when frictionless (positions are all such a packing has), by viscous damping
  :data:`RELAX_DAMPING` ``sqrt(kn m_mean)`` when frictional (rotations damped through the
  contacts' tangential springs only: LAMMPS's minimizers ignore spins and springs' history),
  which takes several times the numba FIRE's steps;
* the search's snapshots keep positions, velocities, spins and box but not the tangential
  springs' history (a restored frictional state restarts its springs from zero);
* the residual and the mean normal force are computed here from the gathered forces and
  torques and the overlaps (fn = kn overlap), every :data:`CHECK_STEPS` steps at least.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np

from granfem.dimension import PLANE, dimension
from granfem.generator.params import GenerationError
from granfem.model.equilibrium import residual
from granfem.packing.neighbours import neighbour_pairs

_DEBUG = __import__("os").environ.get("GRANFEM_LAMMPS_SCREEN") == "1"
D = PLANE  # this engine runs LAMMPS in 2d: disks, positions (n, D)
SPACE = 3  # LAMMPS's per-atom vectors (x, v, f, omega, torque) have three components in 2d too
NORMAL = D  # ... the last of them normal to the plane: a disk's spin and torque
CHECK_STEPS = 200  # the smallest interval of the residual checks (a gather of all atoms)
RELAX_DAMPING = 0.3  # viscous damping of the relaxation, in units of sqrt(kn m_mean)
MIN_CHUNK = 20000  # the longest minimize call (each restarts FIRE)
MIN_TMAX = 3.0  # FIRE's largest step over the time step (LAMMPS's default 10 is unstable here)


def _lammps(comm):
    try:
        from lammps import lammps
    except ImportError as exc:  # pragma: no cover - the install script installs it
        raise RuntimeError("engine = 'lammps' needs Debian's python3-lammps and liblammps-dev "
                           "(scripts/install.sh installs them)") from exc
    args = ["-log", "none", "-nocite"] + ([] if _DEBUG else ["-screen", "none"])
    return lammps(cmdargs=args, comm=comm) if comm is not None else lammps(cmdargs=args)


class LammpsDEM:
    """The subset of :class:`granfem.generator.dem.DEM` that the protocol uses, on LAMMPS."""

    def __init__(self, x, r, box, *, kn=1.0, kt=0.5, mu=0.5, dt_frac=0.15, skin=None,
                 comm=None):
        self.comm = comm
        self.lmp = _lammps(comm)
        self.r = np.ascontiguousarray(r, dtype=np.float64)
        self.n = len(self.r)
        self.kn, self.kt, self.mu = float(kn), float(kt), float(mu)
        self.dt_frac = float(dt_frac)
        self.skin = float(0.5 * self.r.mean() if skin is None else skin)
        self.steps = 0
        self.stop_reason = "steps"
        self.fire = None
        self.min_chunk = CHECK_STEPS
        self.ut = np.zeros(0)  # the springs live in LAMMPS (not exposed)
        self.ft = np.zeros(0)
        self.pi = np.zeros(0, np.int64)
        self.pj = np.zeros(0, np.int64)
        box = np.asarray(box, dtype=np.float64)
        cmd = self.lmp.command
        for c in ("units lj", "dimension 2", "atom_style sphere", "boundary p p p",
                  "atom_modify map array sort 1000 0.0", "comm_modify vel yes",
                  f"region box block 0 {box[0]!r} 0 {box[1]!r} -0.5 0.5", "create_box 1 box"):
            cmd(c)
        xs = np.column_stack([np.mod(x, box), np.zeros(self.n)]).ravel()
        self.lmp.create_atoms(self.n, list(range(1, self.n + 1)), [1] * self.n, xs.tolist())
        self._scatter("radius", self.r, 1)
        cmd("set group all density/disc 1.0")
        self._pair()
        for c in (f"neighbor {self.skin!r} bin", "neigh_modify delay 0 every 1 check yes",
                  "fix integrate all nve/sphere disc", "fix plane all enforce2d",
                  "compute pv all pressure NULL virial",
                  "compute pl all property/local patom1 patom2 cutoff radius",
                  "compute pf all pair/local fx fy p1 p2 cutoff radius",
                  "thermo_style custom step c_pv", "thermo 0"):
            cmd(c)
        self.set_masses(uniform=False)
        self.update_forces()

    # -- LAMMPS plumbing -------------------------------------------------------------------
    def _scatter(self, name, values, count):
        values = np.ascontiguousarray(values, dtype=np.float64).ravel()
        self.lmp.scatter_atoms(name, 1, count, (ctypes.c_double * len(values))(*values))

    def _gather(self, name, count):
        return np.ctypeslib.as_array(self.lmp.gather_atoms(name, 1, count)).copy().reshape(
            (self.n, count) if count > 1 else (self.n,))

    def _pair(self):
        self.lmp.command(f"pair_style gran/hooke/history {self.kn!r} {self.kt!r} 0.0 0.0 "
                         f"{self.mu!r} 0")
        self.lmp.command("pair_coeff * *")

    def close(self):
        self.lmp.close()

    # -- state -----------------------------------------------------------------------------
    @property
    def x(self):
        return self._gather("x", SPACE)[:, :D] - self._lo()

    @x.setter
    def x(self, value):
        value = np.mod(np.asarray(value, dtype=np.float64), self.box)
        self._scatter("x", np.column_stack([value + self._lo(), np.zeros(self.n)]), SPACE)

    @property
    def v(self):
        return self._gather("v", SPACE)[:, :D]

    @v.setter
    def v(self, value):
        self._scatter("v", np.column_stack([value, np.zeros(self.n)]), SPACE)

    @property
    def w(self):
        return self._gather("omega", SPACE)[:, NORMAL]

    @w.setter
    def w(self, value):
        om = np.zeros((self.n, SPACE))
        om[:, NORMAL] = value
        self._scatter("omega", om, SPACE)

    def _lo(self):
        boxlo, boxhi = self.lmp.extract_box()[:2]
        return np.array(boxlo[:D])

    @property
    def box(self):
        boxlo, boxhi = self.lmp.extract_box()[:2]
        return np.array(boxhi[:D]) - np.array(boxlo[:D])

    @box.setter
    def box(self, value):
        lo = self._lo()
        self.lmp.command(f"change_box all x final {lo[0]!r} {lo[0] + value[0]!r} "
                         f"y final {lo[1]!r} {lo[1] + value[1]!r} units box")

    def _rebuild(self):
        pass  # LAMMPS rebuilds its lists at the next run

    def update_forces(self, update_ut=False):
        self.lmp.command("run 0 post no")

    def set_friction(self, mu, kt):
        """Friction of the next stage (the pair style is redefined: springs from zero)."""
        self.mu, self.kt = float(mu), float(kt)
        self._pair()
        self.update_forces()

    def set_masses(self, uniform: bool, density: float = 1.0):
        m = density * np.pi * self.r ** 2
        self.m = np.full_like(m, m.mean()) if uniform else m
        self._scatter("rmass", self.m, 1)
        self.dt0 = self.dt_frac * math.sqrt(self.m.min() / self.kn)
        self.dt = self.dt0
        self.lmp.command(f"timestep {self.dt0!r}")

    def at_rest(self):
        self.v = np.zeros((self.n, D))
        self.w = np.zeros(self.n)
        self.fire = None
        self.min_chunk = CHECK_STEPS

    # -- observables -----------------------------------------------------------------------
    @property
    def pressure(self) -> float:
        return float(self.lmp.extract_compute("pv", 0, 0))

    def packing_fraction(self) -> float:
        box = self.box
        return float(np.sum(dimension(D).ball_measure(self.r)) / np.prod(box))

    def _overlaps(self, x=None):
        x = self.x if x is None else x
        box = self.box
        pi, pj = neighbour_pairs(np.mod(x, box), self.r, box, 0.0)
        d = x[pj] - x[pi]
        d -= box * np.rint(d / box)
        delta = self.r[pi] + self.r[pj] - np.linalg.norm(d, axis=1)
        return delta[delta > 0]

    def residual(self, damping=0.0, overlaps=None) -> tuple[float, float]:
        """Section 4's ratios from LAMMPS's forces and torques; fn = kn overlap (``overlaps``
        of the current state, or found here). During a run with ``fix viscous``
        (coefficient ``damping``) LAMMPS's forces include -damping v, which is taken out:
        the residual is the contacts' alone."""
        f = self._gather("f", SPACE)[:, :D]
        if damping:
            f = f + damping * self.v
        t = self._gather("torque", SPACE)[:, NORMAL]
        overlaps = self._overlaps() if overlaps is None else overlaps
        return residual(f, t, self.kn * overlaps, self.r.mean())

    def n_contacts_now(self) -> int:
        return int(len(self._overlaps()))

    def contacts(self):
        """(contacts, shift, fn, ft) as LAMMPS sees them: a dump local of the contacts
        (``cutoff radius``) read back with the per-atom dump."""
        from granfem.packing.readers import read_lammps_dump

        rank0 = self.comm is None or self.comm.Get_rank() == 0
        tmp = tempfile.mkdtemp(prefix="granfem-lammps-") if rank0 else None
        if self.comm is not None:
            tmp = self.comm.bcast(tmp, root=0)
        atoms, local = Path(tmp) / "atoms.dump", Path(tmp) / "contacts.dump"
        try:
            self.write_dumps(atoms, local)  # written by LAMMPS's rank 0
            if self.comm is not None:
                self.comm.Barrier()
            packing = read_lammps_dump(atoms, tol=0.0, contacts=local, contact_columns={
                "id1": "c_pl[1]", "id2": "c_pl[2]", "fx": ["c_pf[1]", "c_pf[3]"],
                "fy": ["c_pf[2]", "c_pf[4]"]})
        finally:
            if self.comm is not None:
                self.comm.Barrier()
            if rank0:
                shutil.rmtree(tmp, ignore_errors=True)
        self.last_comparison = packing.attrs["contact_comparison"]
        return packing.contacts, packing.shift, packing.extra["fn"], packing.extra["ft"]

    def write_dumps(self, atoms, local):
        """The state as LAMMPS writes it: per-atom dump and dump local of the contacts."""
        cmd = self.lmp.command
        cmd(f"dump atoms all custom 1 {atoms} id x y radius")
        cmd(f"dump contacts all local 1 {local} index c_pl[1] c_pl[2] c_pf[1] c_pf[2] "
            "c_pf[3] c_pf[4]")
        cmd("dump_modify atoms format float %.17g")
        cmd("dump_modify contacts format float %.17g")
        cmd("run 0 post no")
        cmd("undump atoms")
        cmd("undump contacts")

    # -- stepping --------------------------------------------------------------------------
    def _minimize(self, nsteps, check_every, stop_ratio, stop_p_min):
        """Frictionless relaxation by LAMMPS's own FIRE (``min_style fire``: positions only,
        which is all a frictionless packing has); iterations are counted as steps.

        Each ``minimize`` restarts FIRE from rest at its smallest time step, so the calls are
        long: they grow from CHECK_STEPS to :data:`MIN_CHUNK` iterations from one call to the
        next, until :meth:`at_rest` (the start of a relaxation) makes them short again, so
        that an unjammed state (pressure below ``stop_p_min``) is caught early. Each call
        stops by itself when the largest force on a disk (``min_modify norm max``) is below
        ``stop_ratio`` x the mean normal force, Section 4's force criterion; the residual
        is tested after each call (a call that stopped short of it tightens its tolerance)."""
        cmd = self.lmp.command
        cmd("min_style fire")
        cmd(f"min_modify tmax {MIN_TMAX!r} norm max")
        done, tighten = 0, 1.0
        self.stop_reason = "steps"
        overlaps = self._overlaps()
        while done < nsteps:
            k = min(max(self.min_chunk, check_every), nsteps - done)
            fn_mean = self.kn * float(overlaps.mean()) if len(overlaps) else 0.0
            before = self.lmp.extract_global("ntimestep")
            cmd(f"minimize 0.0 {tighten * stop_ratio * fn_mean!r} {k} {10 * k}")
            used = max(int(self.lmp.extract_global("ntimestep") - before), 1)
            done += used
            self.steps += used
            overlaps = self._overlaps()  # of the new state: the residual's and the next ftol's
            if max(self.residual(overlaps=overlaps)) <= stop_ratio:
                self.stop_reason = "converged"
                return done, True
            if self.pressure < stop_p_min:
                self.stop_reason = "unjammed"
                return done, False
            if used < k:  # stopped on its own tolerance, short of Section 4's
                tighten *= 0.5
            self.min_chunk = min(2 * self.min_chunk, MIN_CHUNK)
        return done, False

    def run(self, nsteps, *, damping="local", alpha=0.7, servo=None, p_target=0.0,
            servo_gain=0.0, edot_max=0.0, edot=None, check_every=0, stop_ratio=0.0,
            stop_p_tol=np.inf, stop_p_min=-np.inf, fire_dt_max=None):
        """As :meth:`granfem.generator.dem.DEM.run` for ``servo`` None or "rate"."""
        if servo == "pressure":
            raise NotImplementedError("the LAMMPS engine has no pressure servo")
        if damping == "fire" and self.kt == 0.0:
            return self._minimize(nsteps, check_every, stop_ratio, stop_p_min)
        cmd = self.lmp.command
        viscous = ((alpha if damping == "local" else RELAX_DAMPING)
                   * math.sqrt(self.kn * self.m.mean()))
        if damping != "none":
            cmd(f"fix damp all viscous {viscous!r}")
        if servo == "rate":
            cmd(f"fix box all deform 1 x trate {edot[0]!r} y trate {edot[1]!r} remap x")
        chunk = max(check_every, CHECK_STEPS) if check_every > 0 else nsteps
        done, converged, pre = 0, False, "yes"
        damped = damping != "none"
        self.stop_reason = "steps"
        try:
            while done < nsteps:
                k = min(chunk, nsteps - done)
                cmd(f"run {k} pre {pre} post no")
                pre = "no"
                done += k
                self.steps += k
                if check_every > 0:
                    if damped and max(self.residual(viscous)) <= stop_ratio:
                        # the contacts' own residual, without the damping force
                        cmd("unfix damp")
                        damped = False
                        self.update_forces()
                        pre = "yes"
                    if not damped and max(self.residual()) <= stop_ratio:
                        self.stop_reason, converged = "converged", True
                        break
                    if not damped and damping != "none":
                        cmd(f"fix damp all viscous {viscous!r}")
                        damped = True
                    if self.pressure < stop_p_min:
                        self.stop_reason = "unjammed"
                        break
        finally:
            if servo == "rate":
                cmd("unfix box")
            if damped:
                cmd("unfix damp")
        return done, converged


def generate_lammps(p: dict, progress, comm=None):
    """The protocol of :func:`granfem.generator.protocol.generate` with LAMMPS as the engine
    (on ``comm``, default MPI.COMM_WORLD); returns the packing on every rank."""
    import time

    from granfem.generator.gas import initial_gas
    from granfem.generator.search import PressureSearch
    from granfem.generator.stages import compress, to_packing

    if comm is None:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    t0 = time.time()
    x, r, box = initial_gas(p)
    dem = LammpsDEM(x, r, box, kn=p["kn"], kt=p["kt_ratio"] * p["kn"], mu=p["mu"],
                    dt_frac=p["dt_frac"], skin=0.25 * p["mean_diameter"], comm=comm)
    quiet = progress if comm.Get_rank() == 0 else (lambda *a, **k: None)
    try:
        compress(dem, p, quiet)
        search = PressureSearch(dem, p, quiet)
        if not search.run():
            raise GenerationError("generate", "max_iterations", f"a static state (LAMMPS) "
                                  f"within {p['p_tol']:.0%} of P = {p['pressure']}: none after "
                                  f"{len(search.history)} relaxations")
        packing = to_packing(_Frozen(dem), p, elapsed=time.time() - t0, history=search.history,
                             generator="granfem.generator.lammps",
                             extra_attrs={"lammps_version": int(dem.lmp.version()),
                                          "lammps_ranks": int(comm.Get_size())})
        packing.attrs["contact_comparison"] = dem.last_comparison
    finally:
        dem.close()
    return packing


class _Frozen:
    """The final state of a :class:`LammpsDEM` as :func:`to_packing` reads it."""

    def __init__(self, dem: LammpsDEM):
        self.contacts_now = dem.contacts()
        self.box, self.x, self.r, self.steps = dem.box, dem.x, dem.r, dem.steps

    def contacts(self):
        return self.contacts_now
