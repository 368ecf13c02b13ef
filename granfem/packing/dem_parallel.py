"""Threaded variants of the DEM's per-step kernels (numba ``prange``), for ``threads > 1``.

The work is cut into a fixed number of blocks (the thread count): the pairs of the Verlet list
into contiguous ranges, the particles likewise. Each block accumulates its forces, moments and
stress into its own arrays, which are then summed in block order, so a run is deterministic
for a given thread count (and the same physics as the serial kernels of
:mod:`granfem.packing.dem_forces` and :mod:`granfem.packing.dem`: only the order of the
floating-point sums differs).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from granfem.packing.fire import FireAction, fire_mixing, fire_update
from granfem.packing.neighbours import _nearest_image, _wrap_one


def blocks(n: int, nb: int) -> np.ndarray:
    """Boundaries (nb + 1,) of nb contiguous, nearly equal ranges of 0..n."""
    return np.linspace(0, n, nb + 1).round().astype(np.int64)


@njit(cache=True, inline="always")
def _pair(k, x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
          fn_out, ft_out):
    """One pair of the contact law of :func:`granfem.packing.dem_forces._frictional_forces`
    (also the frictionless one with kt = 0): (touching, fx, fy, ft, dx, dy)."""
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
        return False, 0.0, 0.0, 0.0, dx, dy
    d = math.sqrt(d2)
    n0 = dx / d
    n1 = dy / d
    t0 = -n1
    t1 = n0
    fn = kn * (rs - d)
    rv0 = v[j, 0] - v[i, 0] + edot[0] * dx
    rv1 = v[j, 1] - v[i, 1] + edot[1] * dy
    if zeta > 0.0:
        meff = m[i] * m[j] / (m[i] + m[j])
        fn -= 2.0 * zeta * math.sqrt(kn * meff) * (rv0 * n0 + rv1 * n1)
    if fn < 0.0:
        fn = 0.0
    ft = 0.0
    if kt > 0.0:
        if update_ut:
            ut[k] += (rv0 * t0 + rv1 * t1 - (r[i] * w[i] + r[j] * w[j])) * dt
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
    return True, -fn * n0 + ft * t0, -fn * n1 + ft * t1, ft, dx, dy


@njit(cache=True, parallel=True)
def forces_blocked(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
                   F, T, fn_out, ft_out, sig, pair_blocks, Fp, Tp, sp):
    """Forces, moments and stress (Eq. 2) as :func:`granfem.packing.dem_forces._forces`,
    with the pairs in ``pair_blocks`` ranges; ``Fp`` (nb, n, 2), ``Tp`` (nb, n), ``sp`` (nb, 5)
    the blocks' scratch. Returns the number of contacts."""
    nb = pair_blocks.shape[0] - 1
    n = x.shape[0]
    for b in prange(nb):
        for i in range(n):
            Fp[b, i, 0] = 0.0
            Fp[b, i, 1] = 0.0
            Tp[b, i] = 0.0
        s00 = 0.0
        s01 = 0.0
        s10 = 0.0
        s11 = 0.0
        nc = 0
        for k in range(pair_blocks[b], pair_blocks[b + 1]):
            touching, fx, fy, ft, dx, dy = _pair(k, x, v, w, r, m, box, edot, pi, pj, ut, kn,
                                                 kt, mu, zeta, dt, update_ut, fn_out, ft_out)
            if touching:
                i = pi[k]
                j = pj[k]
                Fp[b, i, 0] += fx
                Fp[b, i, 1] += fy
                Fp[b, j, 0] -= fx
                Fp[b, j, 1] -= fy
                Tp[b, i] += r[i] * ft
                Tp[b, j] += r[j] * ft
                s00 += fx * dx
                s01 += fx * dy
                s10 += fy * dx
                s11 += fy * dy
                nc += 1
        sp[b, 0] = s00
        sp[b, 1] = s01
        sp[b, 2] = s10
        sp[b, 3] = s11
        sp[b, 4] = nc
    for i in prange(n):
        f0 = 0.0
        f1 = 0.0
        t = 0.0
        for b in range(nb):
            f0 += Fp[b, i, 0]
            f1 += Fp[b, i, 1]
            t += Tp[b, i]
        F[i, 0] = f0
        F[i, 1] = f1
        T[i] = t
    area = box[0] * box[1]
    s = np.zeros(5)
    for b in range(nb):
        for c in range(5):
            s[c] += sp[b, c]
    sig[0, 0] = s[0] / area
    sig[0, 1] = s[1] / area
    sig[1, 0] = s[2] / area
    sig[1, 1] = s[3] / area
    return int(s[4])


@njit(cache=True, parallel=True)
def move_blocked(x, v, disp, box, edot, dt, particle_blocks, scratch):
    """:func:`granfem.packing.dem._move` by particle blocks; ``scratch`` (nb,)."""
    nb = particle_blocks.shape[0] - 1
    s0 = 1.0 + edot[0] * dt
    s1 = 1.0 + edot[1] * dt
    scale_box = edot[0] != 0.0 or edot[1] != 0.0
    for b in prange(nb):
        dmax = 0.0
        for i in range(particle_blocks[b], particle_blocks[b + 1]):
            dxi = v[i, 0] * dt
            dyi = v[i, 1] * dt
            x[i, 0] += dxi
            x[i, 1] += dyi
            disp[i, 0] += dxi
            disp[i, 1] += dyi
            d = disp[i, 0] ** 2 + disp[i, 1] ** 2
            if d > dmax:
                dmax = d
            if scale_box:
                x[i, 0] *= s0
                x[i, 1] *= s1
        scratch[b] = dmax
    if scale_box:
        box[0] *= s0
        box[1] *= s1
    for b in prange(nb):
        for i in range(particle_blocks[b], particle_blocks[b + 1]):
            _wrap_one(x, i, box)
    return scratch.max()


@njit(cache=True, parallel=True)
def kick_fire_blocked(v, w, r, m, inertia, F, T, dt, rotations, fire, fire_params,
                      particle_blocks, scratch):
    """:func:`granfem.packing.dem._kick_fire` by particle blocks; ``scratch`` (nb, 3)."""
    nb = particle_blocks.shape[0] - 1
    for b in prange(nb):
        pw = 0.0
        vv = 0.0
        ff = 0.0
        for i in range(particle_blocks[b], particle_blocks[b + 1]):
            pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1]
            v[i, 0] += F[i, 0] / m[i] * dt
            v[i, 1] += F[i, 1] / m[i] * dt
            vv += v[i, 0] ** 2 + v[i, 1] ** 2
            ff += F[i, 0] ** 2 + F[i, 1] ** 2
            if rotations:
                pw += T[i] * w[i]
                w[i] += T[i] / inertia[i] * dt
                vv += (w[i] * r[i]) ** 2
                ff += (T[i] / r[i]) ** 2
        scratch[b, 0] = pw
        scratch[b, 1] = vv
        scratch[b, 2] = ff
    pw = 0.0
    vv = 0.0
    ff = 0.0
    for b in range(nb):
        pw += scratch[b, 0]
        vv += scratch[b, 1]
        ff += scratch[b, 2]
    action, a = fire_update(fire, fire_params, pw)
    if action == FireAction.MIX:
        sc = fire_mixing(a, vv, ff)
        for b in prange(nb):
            for i in range(particle_blocks[b], particle_blocks[b + 1]):
                v[i, 0] = (1.0 - a) * v[i, 0] + sc * F[i, 0]
                v[i, 1] = (1.0 - a) * v[i, 1] + sc * F[i, 1]
                if rotations:
                    w[i] = (1.0 - a) * w[i] + sc * T[i] / (r[i] * r[i])
    elif action == FireAction.STOP:
        for b in prange(nb):
            for i in range(particle_blocks[b], particle_blocks[b + 1]):
                v[i, 0] = 0.0
                v[i, 1] = 0.0
                w[i] = 0.0
    return fire[0].dt
