"""A 2D soft-disk Discrete Element Method (Cundall & Strack, 1979) in a periodic box.

Contact law (linear springs, Coulomb friction), for a pair (i, j) with i < j,
branch vector l = x_j - x_i (nearest periodic image), n = l / |l|, t = (-n_2, n_1):

* overlap ``delta = r_i + r_j - |l|``; in contact when ``delta > 0``;
* normal force (repulsive, on i along -n): ``fn = kn * delta - c_n * v_n`` clipped at 0, with
  ``v_n`` the normal separation rate and ``c_n = 2 zeta sqrt(kn m_eff)`` (``zeta = normal_damping``);
* tangential spring: ``ut += [(v_j - v_i + edot * l) . t - (r_i w_i + r_j w_j)] dt`` (the rate of
  the paper's Eq. 3 relative displacement), ``ft = kt * ut``, with the Coulomb limit
  ``|ft| <= mu * fn`` enforced by sliding (``ut`` reset to ``+- mu fn / kt``);
* force on i: ``f = -fn n + ft t`` (on j: ``-f``); moment on i: ``r_i ft``, on j: ``r_j ft``;
* stress (Eq. 2, tensile positive): ``sigma_ab = (1/A) sum_c f_a l_b``; pressure ``P = -tr(sigma)/2``.

Time integration is leapfrog (velocities at half steps): move, rescale the box
(``L <- L (1 + edot dt)`` with the positions mapped affinely; velocities are the fluctuating
ones), compute forces at the new positions, update velocities. Damping: optional Cundall local
non-viscous damping (``F - alpha |F| sign(v)`` per degree of freedom), viscous normal contact
damping, or FIRE (Bitzek et al., 2006) for the final relaxation to static equilibrium.
Neighbours come from a Verlet list (cell lists, skin), rebuilt when the particles or the box
have moved by more than the skin allows. The hot loops are numba-compiled.

Units are the caller's; granfem's generator uses mean diameter 1, kn = 1, density 1
(mass = pi r^2, moment of inertia m r^2 / 2).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit

# ---------------------------------------------------------------------------------------------
# Neighbour lists
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _wrap_one(x, i, box):
    for a in range(2):
        if x[i, a] < 0.0 or x[i, a] >= box[a]:
            x[i, a] -= box[a] * math.floor(x[i, a] / box[a])
            if x[i, a] >= box[a]:
                x[i, a] = 0.0


@njit(cache=True)
def _wrap(x, box):
    for i in range(x.shape[0]):
        _wrap_one(x, i, box)


@njit(cache=True, inline="always")
def _nearest_image(d, length):
    """``d - length * rint(d / length)`` for |d| < 1.5 length (neighbours: |d| << length)."""
    if d > 0.5 * length:
        return d - length
    if d < -0.5 * length:
        return d + length
    return d


@njit(cache=True)
def _cell_pairs(x, r, box, cutoff_extra, out_i, out_j, fill):
    """Count (fill=False) or write (fill=True) the pairs with |l| < r_i + r_j + cutoff_extra."""
    n = x.shape[0]
    rmax = 0.0
    for i in range(n):
        if r[i] > rmax:
            rmax = r[i]
    cs = 2.0 * rmax + cutoff_extra
    ncx = int(box[0] / cs)
    ncy = int(box[1] / cs)
    count = 0
    if ncx < 3 or ncy < 3:
        for i in range(n):
            for j in range(i + 1, n):
                dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
                dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
                rc = r[i] + r[j] + cutoff_extra
                if dx * dx + dy * dy < rc * rc:
                    if fill:
                        out_i[count] = i
                        out_j[count] = j
                    count += 1
        return count
    head = -np.ones(ncx * ncy, dtype=np.int64)
    nxt = -np.ones(n, dtype=np.int64)
    for i in range(n):
        cx = int(x[i, 0] / box[0] * ncx) % ncx
        cy = int(x[i, 1] / box[1] * ncy) % ncy
        c = cx + ncx * cy
        nxt[i] = head[c]
        head[c] = i
    offs = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1))
    for cy in range(ncy):
        for cx in range(ncx):
            c = cx + ncx * cy
            for o in range(5):
                ox, oy = offs[o]
                c2 = (cx + ox) % ncx + ncx * ((cy + oy) % ncy)
                i = head[c]
                while i >= 0:
                    j = head[c2] if o > 0 else nxt[i]
                    while j >= 0:
                        dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
                        dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
                        rc = r[i] + r[j] + cutoff_extra
                        if dx * dx + dy * dy < rc * rc:
                            if fill:
                                if i < j:
                                    out_i[count] = i
                                    out_j[count] = j
                                else:
                                    out_i[count] = j
                                    out_j[count] = i
                            count += 1
                        j = nxt[j]
                    i = nxt[i]
    return count


def neighbour_pairs(x, r, box, cutoff_extra):
    """Pairs (i < j) whose nearest-image distance is below r_i + r_j + cutoff_extra, sorted."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    r = np.ascontiguousarray(r, dtype=np.float64)
    box = np.ascontiguousarray(box, dtype=np.float64)
    dummy = np.empty(0, dtype=np.int64)
    m = _cell_pairs(x, r, box, float(cutoff_extra), dummy, dummy, False)
    pi = np.empty(m, dtype=np.int64)
    pj = np.empty(m, dtype=np.int64)
    _cell_pairs(x, r, box, float(cutoff_extra), pi, pj, True)
    key = pi * len(r) + pj
    order = np.argsort(key, kind="stable")
    return pi[order], pj[order]


# ---------------------------------------------------------------------------------------------
# Forces
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def _forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
            F, T, fn_out, ft_out, sig):
    """Contact forces and moments at the current positions; returns the number of contacts.

    Without tangential springs and damping (kt = 0, zeta = 0: the frictionless generation) a
    lean loop, without a branch on the overlap (fn = kn max(delta, 0)), leaves the velocities,
    the tangential springs and the moments alone; the forces are the same to rounding.
    """
    n = x.shape[0]
    for i in range(n):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        T[i] = 0.0
    s00 = 0.0
    s01 = 0.0
    s10 = 0.0
    s11 = 0.0
    nc = 0
    if kt == 0.0 and zeta == 0.0:
        for k in range(pi.shape[0]):
            i = pi[k]
            j = pj[k]
            dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
            dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
            d = math.sqrt(dx * dx + dy * dy)
            delta = r[i] + r[j] - d
            fn = kn * delta if delta > 0.0 else 0.0
            c = fn / d
            fx = -c * dx
            fy = -c * dy
            fn_out[k] = fn
            F[i, 0] += fx
            F[i, 1] += fy
            F[j, 0] -= fx
            F[j, 1] -= fy
            s00 += fx * dx
            s01 += fx * dy
            s10 += fy * dx
            s11 += fy * dy
            nc += delta > 0.0
        _store_stress(sig, s00, s01, s10, s11, box)
        return nc
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
        dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
        rs = r[i] + r[j]
        d2 = dx * dx + dy * dy
        if d2 >= rs * rs:
            ut[k] = 0.0
            fn_out[k] = 0.0
            ft_out[k] = 0.0
            continue
        d = math.sqrt(d2)
        n0 = dx / d
        n1 = dy / d
        t0 = -n1
        t1 = n0
        delta = rs - d
        rv0 = v[j, 0] - v[i, 0] + edot[0] * dx
        rv1 = v[j, 1] - v[i, 1] + edot[1] * dy
        fn = kn * delta
        if zeta > 0.0:
            vn = rv0 * n0 + rv1 * n1
            meff = m[i] * m[j] / (m[i] + m[j])
            fn -= 2.0 * zeta * math.sqrt(kn * meff) * vn
        if fn < 0.0:
            fn = 0.0
        ft = 0.0
        if kt > 0.0:
            if update_ut:
                vt = rv0 * t0 + rv1 * t1 - (r[i] * w[i] + r[j] * w[j])
                ut[k] += vt * dt
            ft = kt * ut[k]
            lim = mu * fn
            if ft > lim:
                ft = lim
                ut[k] = ft / kt
            elif ft < -lim:
                ft = -lim
                ut[k] = ft / kt
        fn_out[k] = fn
        ft_out[k] = ft
        fx = -fn * n0 + ft * t0
        fy = -fn * n1 + ft * t1
        F[i, 0] += fx
        F[i, 1] += fy
        F[j, 0] -= fx
        F[j, 1] -= fy
        T[i] += r[i] * ft
        T[j] += r[j] * ft
        s00 += fx * dx
        s01 += fx * dy
        s10 += fy * dx
        s11 += fy * dy
        nc += 1
    _store_stress(sig, s00, s01, s10, s11, box)
    return nc


@njit(cache=True, inline="always")
def _store_stress(sig, s00, s01, s10, s11, box):
    """Eq. 2: sigma_ab = (1/A) sum_c f_a l_b."""
    area = box[0] * box[1]
    sig[0, 0] = s00 / area
    sig[0, 1] = s01 / area
    sig[1, 0] = s10 / area
    sig[1, 1] = s11 / area


@njit(cache=True)
def _residual(F, T, r, fn_out):
    """(max |F_i| / mean fn, max |T_i| / (r_i mean fn), mean fn) over the contacts in force."""
    s = 0.0
    c = 0
    for k in range(fn_out.shape[0]):
        if fn_out[k] > 0.0:
            s += fn_out[k]
            c += 1
    if c == 0:
        return np.inf, np.inf, 0.0
    mean = s / c
    fmax = 0.0
    tmax = 0.0
    for i in range(F.shape[0]):
        f = math.sqrt(F[i, 0] ** 2 + F[i, 1] ** 2)
        if f > fmax:
            fmax = f
        t = abs(T[i]) / r[i]
        if t > tmax:
            tmax = t
    return fmax / mean, tmax / mean, mean


# ---------------------------------------------------------------------------------------------
# Time stepping
# ---------------------------------------------------------------------------------------------

MODE_NONE, MODE_LOCAL, MODE_FIRE = 0, 1, 2
SERVO_NONE, SERVO_PRESSURE, SERVO_RATE = 0, 1, 2


@njit(cache=True)
def _run(x, v, w, r, m, inertia, box, pi, pj, ut, disp, box_build, skin, rmax,
         kn, kt, mu, zeta, dt_arr, nsteps, damp_mode, alpha, servo_mode, p_target, servo_gain,
         edot_max, edot, fire, F, T, fn_out, ft_out, sig, check_every, stop_ratio, stop_p_tol,
         stop_p_min):
    """Advance up to ``nsteps``; returns (steps done, reason): 0 done, 1 rebuild, 2 converged,
    3 pressure fell below ``stop_p_min`` (an unjammed state relaxing to zero stress).

    ``fire`` = [dt, alpha, n_positive, dt_max, alpha0] is updated in place (FIRE mode).
    Convergence (reason 2), tested every ``check_every`` steps: max resultant / mean fn <=
    stop_ratio and (without servo) or (|P_aa - p_target| <= stop_p_tol p_target for both axes).
    """
    n = x.shape[0]
    dt = dt_arr[0]
    cutoff = 2.0 * rmax + skin
    rotations = kt > 0.0  # without tangential springs no moments act: FIRE skips the spins
    for step in range(nsteps):
        # box rate
        if servo_mode == SERVO_PRESSURE:
            for a in range(2):
                e = (p_target + sig[a, a]) / p_target  # > 0: too little pressure, compress
                rate = -servo_gain * e
                if rate > edot_max:
                    rate = edot_max
                elif rate < -edot_max:
                    rate = -edot_max
                edot[a] = rate
        elif servo_mode == SERVO_NONE:
            edot[0] = 0.0
            edot[1] = 0.0
        # move (and the largest displacement since the last rebuild, for the rebuild test)
        scale_box = edot[0] != 0.0 or edot[1] != 0.0
        dmax = 0.0
        for i in range(n):
            dxi = v[i, 0] * dt
            dyi = v[i, 1] * dt
            x[i, 0] += dxi
            x[i, 1] += dyi
            disp[i, 0] += dxi
            disp[i, 1] += dyi
            d = disp[i, 0] ** 2 + disp[i, 1] ** 2
            if d > dmax:
                dmax = d
            if not scale_box:
                _wrap_one(x, i, box)
        if scale_box:
            for a in range(2):
                s = 1.0 + edot[a] * dt
                box[a] *= s
                for i in range(n):
                    x[i, a] *= s
            for i in range(n):
                _wrap_one(x, i, box)
        _forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, True,
                F, T, fn_out, ft_out, sig)
        # velocities (FIRE: its power with the velocities before the kick, and the norms
        # of the velocities after it and of the forces)
        pw = 0.0
        vv = 0.0
        ff = 0.0
        if damp_mode == MODE_LOCAL:
            for i in range(n):
                for a in range(2):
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
        elif damp_mode == MODE_FIRE and not rotations:
            for i in range(n):
                pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1]
                v[i, 0] += F[i, 0] / m[i] * dt
                v[i, 1] += F[i, 1] / m[i] * dt
                vv += v[i, 0] ** 2 + v[i, 1] ** 2
                ff += F[i, 0] ** 2 + F[i, 1] ** 2
        elif damp_mode == MODE_FIRE:
            for i in range(n):
                pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1] + T[i] * w[i]
                v[i, 0] += F[i, 0] / m[i] * dt
                v[i, 1] += F[i, 1] / m[i] * dt
                w[i] += T[i] / inertia[i] * dt
                vv += v[i, 0] ** 2 + v[i, 1] ** 2 + (w[i] * r[i]) ** 2
                ff += F[i, 0] ** 2 + F[i, 1] ** 2 + (T[i] / r[i]) ** 2
        else:
            for i in range(n):
                v[i, 0] += F[i, 0] / m[i] * dt
                v[i, 1] += F[i, 1] / m[i] * dt
                w[i] += T[i] / inertia[i] * dt
        if damp_mode == MODE_FIRE:
            if pw > 0.0:
                a = fire[1]
                sc = a * math.sqrt(vv) / math.sqrt(ff) if ff > 0.0 else 0.0
                for i in range(n):
                    v[i, 0] = (1.0 - a) * v[i, 0] + sc * F[i, 0]
                    v[i, 1] = (1.0 - a) * v[i, 1] + sc * F[i, 1]
                    if rotations:
                        w[i] = (1.0 - a) * w[i] + sc * T[i] / (r[i] * r[i])
                fire[2] += 1.0
                if fire[2] > 5.0:
                    fire[0] = min(fire[0] * 1.1, fire[3])
                    fire[1] *= 0.99
            elif pw < 0.0:
                fire[0] = max(fire[0] * 0.5, 0.02 * fire[3])
                fire[1] = fire[4]
                fire[2] = 0.0
                for i in range(n):
                    v[i, 0] = 0.0
                    v[i, 1] = 0.0
                    w[i] = 0.0
            dt = fire[0]
        # rebuild test
        strain = max(abs(box[0] / box_build[0] - 1.0), abs(box[1] / box_build[1] - 1.0))
        if 2.0 * math.sqrt(dmax) + strain * cutoff * 1.5 > skin:
            dt_arr[0] = dt
            return step + 1, 1
        if check_every > 0 and (step + 1) % check_every == 0:
            ratio, tratio, _ = _residual(F, T, r, fn_out)
            ok = ratio <= stop_ratio and tratio <= stop_ratio
            if ok and servo_mode == SERVO_PRESSURE:
                for a in range(2):
                    if abs(-sig[a, a] - p_target) > stop_p_tol * p_target:
                        ok = False
            if ok:
                dt_arr[0] = dt
                return step + 1, 2
            if -(sig[0, 0] + sig[1, 1]) / 2.0 < stop_p_min:
                dt_arr[0] = dt
                return step + 1, 3
    dt_arr[0] = dt
    return nsteps, 0


# ---------------------------------------------------------------------------------------------
# Python driver
# ---------------------------------------------------------------------------------------------


class DEM:
    """State and parameters of a periodic 2D DEM system.

    ``x`` (N, 2) positions, ``r`` (N,) radii, ``box`` (2,). Masses ``density * pi r^2``.
    Call :meth:`run` to advance; :meth:`contacts` gives the final contact list and forces.
    """

    def __init__(self, x, r, box, *, kn=1.0, kt=0.5, mu=0.5, density=1.0, dt_frac=0.15,
                 skin=None, normal_damping=0.0, v=None, w=None):
        self.r = np.ascontiguousarray(r, dtype=np.float64)
        self.box = np.array(box, dtype=np.float64)
        self.x = np.array(x, dtype=np.float64)
        _wrap(self.x, self.box)
        n = len(self.r)
        self.m = density * np.pi * self.r ** 2
        self.inertia = 0.5 * self.m * self.r ** 2
        self.v = np.zeros((n, 2)) if v is None else np.array(v, dtype=np.float64)
        self.w = np.zeros(n) if w is None else np.array(w, dtype=np.float64)
        self.kn, self.kt, self.mu = float(kn), float(kt), float(mu)
        self.zeta = float(normal_damping)
        self.dt_frac = float(dt_frac)
        self.dt0 = dt_frac * math.sqrt(self.m.min() / self.kn)
        self.dt = self.dt0
        self.skin = float(0.5 * self.r.mean() if skin is None else skin)
        self.rmax = float(self.r.max())
        self.edot = np.zeros(2)
        self.F = np.zeros((n, 2))
        self.T = np.zeros(n)
        self.sig = np.zeros((2, 2))
        self.steps = 0
        self.rebuilds = 0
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
        self.disp = np.zeros((n, 2))
        self.box_build = self.box.copy()
        self.rebuilds += 1

    def set_masses(self, uniform: bool, density: float = 1.0):
        """Real masses (density pi r^2) or all equal to the mean (mass scaling for relaxation:
        the static state does not depend on the masses, and a uniform mass allows a larger step).
        The time step dt0 follows."""
        m = density * np.pi * self.r ** 2
        self.m = np.full_like(m, m.mean()) if uniform else m
        self.inertia = 0.5 * self.m * self.r ** 2
        self.dt0 = self.dt_frac * math.sqrt(self.m.min() / self.kn)
        self.dt = self.dt0

    def update_forces(self, update_ut=False):
        """Recompute forces at the current state (no tangential increment by default)."""
        return _forces(self.x, self.v, self.w, self.r, self.m, self.box, self.edot, self.pi,
                       self.pj, self.ut, self.kn, self.kt, self.mu, self.zeta, self.dt,
                       update_ut, self.F, self.T, self.fn, self.ft, self.sig)

    # -- stepping --------------------------------------------------------------------------
    def run(self, nsteps, *, damping="local", alpha=0.7, servo=None, p_target=0.0,
            servo_gain=0.0, edot_max=0.0, edot=None, check_every=0, stop_ratio=0.0,
            stop_p_tol=np.inf, stop_p_min=-np.inf, fire_dt_max=None):
        """Advance ``nsteps`` steps or until converged; returns (steps done, converged).

        damping: "none", "local" (Cundall, coefficient ``alpha``) or "fire".
        servo: None (fixed box), "pressure" (each axis: edot_a = -gain (P + sigma_aa) / P,
        clipped to +-edot_max) or "rate" (the given ``edot`` (2,) kept constant).
        """
        mode = {"none": MODE_NONE, "local": MODE_LOCAL, "fire": MODE_FIRE}[damping]
        smode = {None: SERVO_NONE, "pressure": SERVO_PRESSURE, "rate": SERVO_RATE}[servo]
        if smode == SERVO_RATE:
            self.edot[:] = edot
        elif smode == SERVO_NONE:
            self.edot[:] = 0.0
        if mode == MODE_FIRE:
            if not hasattr(self, "fire") or self.fire is None:
                self.fire = np.array([self.dt0, 0.1, 0.0,
                                      fire_dt_max if fire_dt_max else 2.0 * self.dt0, 0.1])
        else:
            self.dt = self.dt0
            self.fire = None
        done = 0
        dt_arr = np.array([self.fire[0] if mode == MODE_FIRE else self.dt])
        fire = self.fire if mode == MODE_FIRE else np.zeros(5)
        while done < nsteps:
            k, reason = _run(self.x, self.v, self.w, self.r, self.m, self.inertia, self.box,
                             self.pi, self.pj, self.ut, self.disp, self.box_build, self.skin,
                             self.rmax, self.kn, self.kt, self.mu, self.zeta, dt_arr,
                             nsteps - done, mode, alpha, smode, p_target, servo_gain,
                             edot_max, self.edot, fire, self.F, self.T, self.fn, self.ft,
                             self.sig, check_every, stop_ratio, stop_p_tol, stop_p_min)
            done += k
            self.steps += k
            if reason == 1:
                self._rebuild()
                self.update_forces(update_ut=False)
            elif reason >= 2:
                self.dt = dt_arr[0]
                self.stop_reason = "converged" if reason == 2 else "unjammed"
                return done, reason == 2
        self.stop_reason = "steps"
        self.dt = dt_arr[0]
        return done, False

    # -- observables -----------------------------------------------------------------------
    @property
    def pressure(self) -> float:
        return float(-(self.sig[0, 0] + self.sig[1, 1]) / 2)

    @property
    def stress(self) -> np.ndarray:
        return self.sig.copy()

    def residual(self):
        """(max |F_i| / mean fn, max |T_i|/r_i / mean fn, mean fn) at the current forces."""
        return _residual(self.F, self.T, self.r, self.fn)

    def n_contacts_now(self) -> int:
        """Contacts carrying a force at the last force evaluation."""
        return int(np.sum(self.fn > 0))

    def packing_fraction(self) -> float:
        return float(np.pi * np.sum(self.r ** 2) / (self.box[0] * self.box[1]))

    def kinetic_energy(self) -> float:
        return float(0.5 * np.sum(self.m[:, None] * self.v ** 2) + 0.5 * np.sum(self.inertia * self.w ** 2))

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


def set_threads(n: int | None = None):
    """Limit numba's threads (the kernels are serial; this only matters for other numba code)."""
    if n:
        numba.set_num_threads(n)
