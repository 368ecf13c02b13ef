"""A 2D soft-disk Discrete Element Method (Cundall & Strack, 1979) in a periodic box.

Contact law: :mod:`granfem.generator.dem_forces`.

Time integration is leapfrog (velocities at half steps): move, rescale the box
(``L <- L (1 + edot dt)`` with the positions mapped affinely; velocities are the fluctuating
ones), compute forces at the new positions, update velocities. Damping: optional Cundall local
non-viscous damping (``F - alpha |F| sign(v)`` per degree of freedom), viscous normal contact
damping, or FIRE (Bitzek et al., 2006) for the final relaxation to static equilibrium.
Neighbours come from a Verlet list (cell lists of :mod:`granfem.packing.neighbours`, skin),
rebuilt when the particles or the box have moved by more than the skin allows. FIRE is
:mod:`granfem.generator.fire`'s; the static criterion is Section 4's measure
(:mod:`granfem.model.equilibrium`). The hot loops are numba-compiled.

Units are the caller's; granfem's generator uses mean diameter 1, kn = 1, density 1
(mass = pi r^2, moment of inertia m r^2 / 2).
"""

from __future__ import annotations

import math
from enum import IntEnum

import numpy as np
from numba import njit

from granfem.dimension import PLANE
from granfem.generator.dem_forces import _forces
from granfem.generator.dem_parallel import blocks, forces_blocked, kick_fire_blocked, move_blocked
from granfem.generator.equilibrium_kernels import residual_parts, section4_residual
from granfem.generator.fire import (
    FireAction,
    FireParams,
    fire_mixing,
    fire_state,
    fire_update,
    fire_velocities,
)
from granfem.model.equilibrium import residual
from granfem.packing.neighbours import _wrap, _wrap_one, drift, neighbour_pairs
from granfem.solvers.threads import numba_threads

D = PLANE  # the engine is written for disks: the axes of every (n, D) array and axis loop


class Damping(IntEnum):
    """Damping of the equations of motion."""

    NONE = 0  # undamped (energy-conserving) dynamics
    LOCAL = 1  # Cundall's local non-viscous damping, coefficient alpha
    FIRE = 2  # FIRE (granfem.generator.fire), for relaxation to static equilibrium


class Servo(IntEnum):
    """Control of the periodic box."""

    NONE = 0  # fixed box
    PRESSURE = 1  # each axis strained towards the target pressure
    RATE = 2  # constant strain rate edot (2,)


class Stop(IntEnum):
    """Why a call of the stepping kernel returned."""

    STEPS = 0  # the steps asked for are done
    REBUILD = 1  # the Verlet list must be rebuilt
    CONVERGED = 2  # static: Section 4's residual <= stop_ratio (and the servo's pressure)
    UNJAMMED = 3  # the pressure fell below stop_p_min (an unjammed state relaxing to zero stress)


# ---------------------------------------------------------------------------------------------
# Time stepping
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def _servo_rate(servo_mode, sig, p_target, servo_gain, edot_max, edot):
    """The box strain rate of this step (in place in ``edot``)."""
    if servo_mode == Servo.PRESSURE:
        for a in range(D):
            e = (p_target + sig[a, a]) / p_target  # > 0: too little pressure, compress
            rate = -servo_gain * e
            if rate > edot_max:
                rate = edot_max
            elif rate < -edot_max:
                rate = -edot_max
            edot[a] = rate
    elif servo_mode == Servo.NONE:
        for a in range(D):
            edot[a] = 0.0


@njit(cache=True)
def _move(x, v, disp, box, edot, dt):
    """Drift the positions by v dt (then rescale the box and map them affinely when it
    deforms); returns the largest squared displacement since the last rebuild."""
    n = x.shape[0]
    scale_box = False
    for a in range(D):
        scale_box = scale_box or edot[a] != 0.0
    dmax = 0.0
    for i in range(n):
        d = drift(x, v, disp, i, dt)
        if d > dmax:
            dmax = d
        if not scale_box:
            _wrap_one(x, i, box)
    if scale_box:
        for a in range(D):
            s = 1.0 + edot[a] * dt
            box[a] *= s
            for i in range(n):
                x[i, a] *= s
        for i in range(n):
            _wrap_one(x, i, box)
    return dmax


@njit(cache=True)
def _kick_local(v, w, m, inertia, F, T, alpha, dt):
    """Velocities under Cundall's local damping (F - alpha |F| sign(v) per degree of freedom)."""
    for i in range(v.shape[0]):
        for a in range(D):
            f = F[i, a]
            if v[i, a] > 0.0:
                f -= alpha * abs(F[i, a])
            elif v[i, a] < 0.0:
                f += alpha * abs(F[i, a])
            v[i, a] += f / m[i] * dt
        tq = T[i]
        if w[i] > 0.0:
            tq -= alpha * abs(T[i])
        elif w[i] < 0.0:
            tq += alpha * abs(T[i])
        w[i] += tq / inertia[i] * dt


@njit(cache=True)
def _kick_free(v, w, m, inertia, F, T, dt):
    """Undamped velocities."""
    for i in range(v.shape[0]):
        v[i, 0] += F[i, 0] / m[i] * dt
        v[i, 1] += F[i, 1] / m[i] * dt
        w[i] += T[i] / inertia[i] * dt


@njit(cache=True)
def _kick_fire(v, w, r, m, inertia, F, T, dt, rotations, fire, fire_params):
    """FIRE step: the kick, then the mixing or the stop that FIRE's controller asks for (its
    power with the velocities before the kick; norms of the velocities after it, of the
    forces, moments over radius). Returns the next time step."""
    n = v.shape[0]
    pw = 0.0
    vv = 0.0
    ff = 0.0
    if rotations:
        for i in range(n):
            pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1] + T[i] * w[i]
            v[i, 0] += F[i, 0] / m[i] * dt
            v[i, 1] += F[i, 1] / m[i] * dt
            w[i] += T[i] / inertia[i] * dt
            vv += v[i, 0] ** 2 + v[i, 1] ** 2 + (w[i] * r[i]) ** 2
            ff += F[i, 0] ** 2 + F[i, 1] ** 2 + (T[i] / r[i]) ** 2
    else:  # without tangential springs no moments act: the spins are left alone
        for i in range(n):
            pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1]
            v[i, 0] += F[i, 0] / m[i] * dt
            v[i, 1] += F[i, 1] / m[i] * dt
            vv += v[i, 0] ** 2 + v[i, 1] ** 2
            ff += F[i, 0] ** 2 + F[i, 1] ** 2
    action, a = fire_update(fire, fire_params, pw)
    sc = fire_mixing(a, vv, ff) if action == FireAction.MIX else 0.0
    fire_velocities(v, w, r, F, T, action, a, sc, rotations, 0, n)
    return fire[0].dt


@njit(cache=True)
def _static(F, T, fn_out, r_mean, sig, servo_mode, p_target, stop_ratio, stop_p_tol):
    """Section 4's residual within ``stop_ratio`` (and, under the pressure servo, both axes'
    pressure within ``stop_p_tol`` of the target)."""
    parts = residual_parts(F, T, fn_out)
    ratio, tratio = section4_residual(parts[0], parts[1], parts[2], parts[3], r_mean)
    ok = ratio <= stop_ratio and tratio <= stop_ratio
    if ok and servo_mode == Servo.PRESSURE:
        for a in range(D):
            if abs(-sig[a, a] - p_target) > stop_p_tol * p_target:
                ok = False
    return ok


@njit(cache=True)
def _run(x, v, w, r, m, inertia, box, pi, pj, ut, disp, box_build, skin, rmax,
         kn, kt, mu, zeta, dt_arr, nsteps, damp_mode, alpha, servo_mode, p_target, servo_gain,
         edot_max, edot, fire, fire_params, F, T, fn_out, ft_out, sig, check_every, stop_ratio,
         stop_p_tol, stop_p_min, r_mean, work):
    """Advance up to ``nsteps``; returns (steps done, :class:`Stop` reason).

    ``fire`` (FIRE mode) is :mod:`granfem.generator.fire`'s state, updated in place.
    Convergence, tested every ``check_every`` steps: :func:`_static`. ``work``: the blocks
    and scratch of the threaded kernels (:mod:`granfem.generator.dem_parallel`), or empty
    arrays for the serial ones.
    """
    pair_blocks, particle_blocks, Fp, Tp, sp, s1, s3 = work
    threaded = pair_blocks.shape[0] > 2
    dt = dt_arr[0]
    cutoff = 2.0 * rmax + skin
    rotations = kt > 0.0
    for step in range(nsteps):
        _servo_rate(servo_mode, sig, p_target, servo_gain, edot_max, edot)
        if threaded:
            dmax = move_blocked(x, v, disp, box, edot, dt, particle_blocks, s1)
            forces_blocked(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, True,
                           F, T, fn_out, ft_out, sig, pair_blocks, Fp, Tp, sp)
        else:
            dmax = _move(x, v, disp, box, edot, dt)
            _forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, True,
                    F, T, fn_out, ft_out, sig)
        if damp_mode == Damping.LOCAL:
            _kick_local(v, w, m, inertia, F, T, alpha, dt)
        elif damp_mode == Damping.FIRE and threaded:
            dt = kick_fire_blocked(v, w, r, m, inertia, F, T, dt, rotations, fire, fire_params,
                                   particle_blocks, s3)
        elif damp_mode == Damping.FIRE:
            dt = _kick_fire(v, w, r, m, inertia, F, T, dt, rotations, fire, fire_params)
        else:
            _kick_free(v, w, m, inertia, F, T, dt)
        strain = max(abs(box[0] / box_build[0] - 1.0), abs(box[1] / box_build[1] - 1.0))
        if 2.0 * math.sqrt(dmax) + strain * cutoff * 1.5 > skin:
            dt_arr[0] = dt
            return step + 1, Stop.REBUILD
        if check_every > 0 and (step + 1) % check_every == 0:
            if _static(F, T, fn_out, r_mean, sig, servo_mode, p_target, stop_ratio, stop_p_tol):
                dt_arr[0] = dt
                return step + 1, Stop.CONVERGED
            if -(sig[0, 0] + sig[1, 1]) / 2.0 < stop_p_min:
                dt_arr[0] = dt
                return step + 1, Stop.UNJAMMED
    dt_arr[0] = dt
    return nsteps, Stop.STEPS


# ---------------------------------------------------------------------------------------------
# Python driver
# ---------------------------------------------------------------------------------------------


class DEM:
    """State and parameters of a periodic 2D DEM system.

    ``x`` (N, 2) positions, ``r`` (N,) radii, ``box`` (2,). Masses ``density * pi r^2``.
    Call :meth:`run` to advance; :meth:`contacts` gives the final contact list and forces.
    """

    def __init__(self, x, r, box, *, kn=1.0, kt=0.5, mu=0.5, density=1.0, dt_frac=0.15,
                 skin=None, normal_damping=0.0, v=None, w=None, threads=1):
        self.r = np.ascontiguousarray(r, dtype=np.float64)
        self.box = np.array(box, dtype=np.float64)
        self.x = np.array(x, dtype=np.float64)
        _wrap(self.x, self.box)
        n = len(self.r)
        self.m = density * np.pi * self.r ** 2
        self.inertia = 0.5 * self.m * self.r ** 2
        self.v = np.zeros((n, D)) if v is None else np.array(v, dtype=np.float64)
        self.w = np.zeros(n) if w is None else np.array(w, dtype=np.float64)
        self.kn, self.kt, self.mu = float(kn), float(kt), float(mu)
        self.zeta = float(normal_damping)
        self.dt_frac = float(dt_frac)
        self.dt0 = dt_frac * math.sqrt(self.m.min() / self.kn)
        self.dt = self.dt0
        self.skin = float(0.5 * self.r.mean() if skin is None else skin)
        self.rmax = float(self.r.max())
        self.edot = np.zeros(D)
        self.F = np.zeros((n, D))
        self.T = np.zeros(n)
        self.sig = np.zeros((D, D))
        self.steps = 0
        self.rebuilds = 0
        self.threads = int(threads)
        self.pi = np.empty(0, dtype=np.int64)
        self.pj = np.empty(0, dtype=np.int64)
        self.ut = np.empty(0)
        self._rebuild()
        self.update_forces(update_ut=False)

    # -- neighbour list --------------------------------------------------------------------
    def _rebuild(self):
        pi, pj = neighbour_pairs(self.x, self.r, self.box, self.skin)
        n = len(self.r)
        ut = np.zeros(len(pi))
        if len(self.pi):
            old = self.pi * n + self.pj
            new = pi * n + pj
            pos = np.searchsorted(old, new)
            pos[pos >= len(old)] = 0
            hit = old[pos] == new
            ut[hit] = self.ut[pos[hit]]
        self.pi, self.pj, self.ut = pi, pj, ut
        self.fn = np.zeros(len(pi))
        self.ft = np.zeros(len(pi))
        self.disp = np.zeros((n, D))
        self.box_build = self.box.copy()
        self.rebuilds += 1
        self._work = self._thread_work()

    def _thread_work(self):
        """Blocks and scratch of the threaded kernels (``threads > 1``), else empty ones.
        numba's threads share the blocks: as many as the blocks, at most this rank's share
        of the cores (:func:`granfem.solvers.threads.numba_threads`)."""
        nb = self.threads
        if nb <= 1:
            e1, e2, e3 = np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0, 0))
            return (np.zeros(2, np.int64), np.zeros(2, np.int64), e3, e2, e2, e1, e2)
        numba_threads(nb)
        n = len(self.r)
        return (blocks(len(self.pi), nb), blocks(n, nb), np.zeros((nb, n, D)),
                np.zeros((nb, n)), np.zeros((nb, 5)), np.zeros(nb), np.zeros((nb, 3)))

    def set_masses(self, uniform: bool, density: float = 1.0):
        """Real masses (density pi r^2) or all equal to the mean (mass scaling for relaxation:
        the static state does not depend on the masses, and a uniform mass allows a larger step).
        The time step dt0 follows."""
        m = density * np.pi * self.r ** 2
        self.m = np.full_like(m, m.mean()) if uniform else m
        self.inertia = 0.5 * self.m * self.r ** 2
        self.dt0 = self.dt_frac * math.sqrt(self.m.min() / self.kn)
        self.dt = self.dt0

    def set_friction(self, mu: float, kt: float):
        """Friction and tangential stiffness from now on; the tangential springs restart from
        zero (a stage of the protocol with other contact properties)."""
        self.mu, self.kt = float(mu), float(kt)
        self.ut[:] = 0.0
        self.ft[:] = 0.0
        self.update_forces()

    def update_forces(self, update_ut=False):
        """Recompute forces at the current state (no tangential increment by default)."""
        return _forces(self.x, self.v, self.w, self.r, self.m, self.box, self.edot, self.pi,
                       self.pj, self.ut, self.kn, self.kt, self.mu, self.zeta, self.dt,
                       update_ut, self.F, self.T, self.fn, self.ft, self.sig)

    # -- stepping --------------------------------------------------------------------------
    def fire_params(self, dt_max=None) -> FireParams:
        """FIRE's constants for this system: dt_max (default 2 dt0), dt_min = dt_max / 50."""
        dt_max = float(dt_max) if dt_max else 2.0 * self.dt0
        return FireParams(dt_max=dt_max, dt_min=0.02 * dt_max)

    def at_rest(self):
        """Stop every particle and restart FIRE (its next run starts from dt0, alpha_start)."""
        self.v[:] = 0.0
        self.w[:] = 0.0
        self.fire = None

    def run(self, nsteps, *, damping="local", alpha=0.7, servo=None, p_target=0.0,
            servo_gain=0.0, edot_max=0.0, edot=None, check_every=0, stop_ratio=0.0,
            stop_p_tol=np.inf, stop_p_min=-np.inf, fire_dt_max=None):
        """Advance ``nsteps`` steps or until converged; returns (steps done, converged).

        damping: "none", "local" (Cundall, coefficient ``alpha``) or "fire" (see
        :class:`Damping`). servo: None (fixed box), "pressure" (each axis: edot_a = -gain
        (P + sigma_aa) / P, clipped to +-edot_max) or "rate" (the given ``edot`` (2,) kept
        constant). Convergence: Section 4's residual (force and moment ratios, moment over
        the mean radius) <= ``stop_ratio``, tested every ``check_every`` steps.
        ``self.stop_reason`` is then the :class:`Stop` member's name in lower case.
        """
        mode = {"none": Damping.NONE, "local": Damping.LOCAL, "fire": Damping.FIRE}[damping]
        smode = {None: Servo.NONE, "pressure": Servo.PRESSURE, "rate": Servo.RATE}[servo]
        if smode == Servo.RATE:
            self.edot[:] = edot
        elif smode == Servo.NONE:
            self.edot[:] = 0.0
        if mode == Damping.FIRE:
            if getattr(self, "fire", None) is None:
                self._fire_params = self.fire_params(fire_dt_max)
                self.fire = fire_state(self.dt0, self._fire_params)
            fire, fire_params = self.fire, self._fire_params
        else:
            self.dt = self.dt0
            self.fire = None
            fire, fire_params = fire_state(self.dt0, self.fire_params()), self.fire_params()
        done = 0
        dt_arr = np.array([fire[0]["dt"] if mode == Damping.FIRE else self.dt])
        r_mean = float(self.r.mean())
        while done < nsteps:
            k, reason = _run(self.x, self.v, self.w, self.r, self.m, self.inertia, self.box,
                             self.pi, self.pj, self.ut, self.disp, self.box_build, self.skin,
                             self.rmax, self.kn, self.kt, self.mu, self.zeta, dt_arr,
                             nsteps - done, int(mode), alpha, int(smode), p_target, servo_gain,
                             edot_max, self.edot, fire, fire_params, self.F, self.T, self.fn,
                             self.ft, self.sig, check_every, stop_ratio, stop_p_tol, stop_p_min,
                             r_mean, self._work)
            done += k
            self.steps += k
            if reason == Stop.REBUILD:
                self._rebuild()
                self.update_forces(update_ut=False)
            elif reason in (Stop.CONVERGED, Stop.UNJAMMED):
                self.dt = dt_arr[0]
                self.stop_reason = Stop(reason).name.lower()
                return done, reason == Stop.CONVERGED
        self.stop_reason = "steps"
        self.dt = dt_arr[0]
        return done, False

    # -- observables -----------------------------------------------------------------------
    @property
    def pressure(self) -> float:
        return float(-np.trace(self.sig) / D)

    @property
    def stress(self) -> np.ndarray:
        return self.sig.copy()

    def residual(self) -> tuple[float, float]:
        """Section 4's (force ratio, moment ratio) at the current forces (moment over the
        mean normal force times the mean radius)."""
        return residual(self.F, self.T, self.fn, self.r.mean())

    def n_contacts_now(self) -> int:
        """Contacts carrying a force at the last force evaluation."""
        return int(np.sum(self.fn > 0))

    def packing_fraction(self) -> float:
        return float(np.pi * np.sum(self.r ** 2) / (self.box[0] * self.box[1]))

    def contacts(self):
        """Geometric contacts (overlap > 0) now: (contacts (M,2), shift (M,2), fn, ft).

        shift is such that l = x[q] + shift * box - x[p]; fn > 0 is the normal force magnitude
        (repulsive), ft the tangential component of the force on p along t = (-n_2, n_1).
        """
        self.update_forces(update_ut=False)
        p, q = self.pi, self.pj
        dx = self.x[q] - self.x[p]
        img = -np.rint(dx / self.box)
        dx = dx + img * self.box
        d = np.linalg.norm(dx, axis=1)
        touch = d < self.r[p] + self.r[q]
        return (np.column_stack([p[touch], q[touch]]), img[touch].astype(np.int64),
                self.fn[touch].copy(), self.ft[touch].copy())

