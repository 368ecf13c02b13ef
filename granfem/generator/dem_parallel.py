"""Threaded variants of the DEM's per-step kernels (numba ``prange``), for ``threads > 1``.

The work is cut into a fixed number of blocks (the thread count): the pairs of the Verlet list
into contiguous ranges, the particles likewise. Each block accumulates its forces, moments and
stress into its own arrays, which are then summed in block order, so a run is deterministic
for a given thread count (and the same physics as the serial kernels of
:mod:`granfem.generator.dem_forces` and :mod:`granfem.generator.dem`: only the order of the
floating-point sums differs). numba's threading layer is granfem's choice
(:mod:`granfem.solvers.threads`), made on import, before any of these kernels can run.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from granfem.generator.dem_forces import frictional_pairs
from granfem.generator.fire import FireAction, fire_mixing, fire_update, fire_velocities
from granfem.packing.neighbours import _wrap_one, drift
from granfem.solvers.threads import choose_numba_layer

choose_numba_layer()


def blocks(n: int, nb: int) -> np.ndarray:
    """Boundaries (nb + 1,) of nb contiguous, nearly equal ranges of 0..n."""
    return np.linspace(0, n, nb + 1).round().astype(np.int64)


@njit(cache=True, parallel=True)
def forces_blocked(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
                   F, T, fn_out, ft_out, sig, pair_blocks, Fp, Tp, sp):
    """Forces, moments and stress (Eq. 2) as :func:`granfem.generator.dem_forces._forces`,
    with the pairs in ``pair_blocks`` ranges; ``Fp`` (nb, n, 2), ``Tp`` (nb, n), ``sp`` (nb, 5)
    the blocks' scratch. Returns the number of contacts."""
    nb = pair_blocks.shape[0] - 1
    n = x.shape[0]
    for b in prange(nb):
        Fb = Fp[b]
        Tb = Tp[b]
        for i in range(n):
            Fb[i, 0] = 0.0
            Fb[i, 1] = 0.0
            Tb[i] = 0.0
        s, nc = frictional_pairs(pair_blocks[b], pair_blocks[b + 1], x, v, w, r, m, box, edot,
                                 pi, pj, ut, kn, kt, mu, zeta, dt, update_ut, Fb, Tb, fn_out,
                                 ft_out)
        for c in range(4):
            sp[b, c] = s[c]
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
    """:func:`granfem.generator.dem._move` by particle blocks; ``scratch`` (nb,)."""
    nb = particle_blocks.shape[0] - 1
    s0 = 1.0 + edot[0] * dt
    s1 = 1.0 + edot[1] * dt
    scale_box = edot[0] != 0.0 or edot[1] != 0.0
    for b in prange(nb):
        dmax = 0.0
        for i in range(particle_blocks[b], particle_blocks[b + 1]):
            d = drift(x, v, disp, i, dt)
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
    """:func:`granfem.generator.dem._kick_fire` by particle blocks; ``scratch`` (nb, 3)."""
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
    sc = fire_mixing(a, vv, ff) if action == FireAction.MIX else 0.0
    if action != FireAction.KEEP:
        for b in prange(nb):
            fire_velocities(v, w, r, F, T, action, a, sc, rotations, particle_blocks[b],
                            particle_blocks[b + 1])
    return fire[0].dt

