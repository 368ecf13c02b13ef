"""The DEM's contact law (Cundall & Strack, 1979) as numba kernels: forces, moments and
stress of all the pairs of a Verlet list at the current positions.

Contact law (linear springs, Coulomb friction), for a pair (i, j) with i < j,
branch vector l = x_j - x_i (nearest periodic image), n = l / |l|, t = (-n_2, n_1):

* overlap ``delta = r_i + r_j - |l|``; in contact when ``delta > 0``;
* normal force (repulsive, on i along -n): ``fn = kn * delta - c_n * v_n`` clipped at 0, with
  ``v_n`` the normal separation rate and ``c_n = 2 zeta sqrt(kn m_eff)``
  (``zeta = normal_damping``);
* tangential spring: ``ut += [(v_j - v_i + edot * l) . t - (r_i w_i + r_j w_j)] dt`` (the rate of
  the paper's Eq. 3 relative displacement), ``ft = kt * ut``, with the Coulomb limit
  ``|ft| <= mu * fn`` enforced by sliding (``ut`` reset to ``+- mu fn / kt``);
* force on i: ``f = -fn n + ft t`` (on j: ``-f``); moment on i: ``r_i ft``, on j: ``r_j ft``;
* stress (Eq. 2, tensile positive): ``sigma_ab = (1/A) sum_c f_a l_b``; pressure
  ``P = -tr(sigma)/2``.
"""

from __future__ import annotations

import math

from numba import njit

from granfem.packing.neighbours import _nearest_image


@njit(cache=True)
def _forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
            F, T, fn_out, ft_out, sig):
    """Contact forces and moments at the current positions; returns the number of contacts.

    Without tangential springs and damping (kt = 0, zeta = 0: the frictionless generation)
    :func:`_central_forces`, a lean loop; otherwise :func:`_frictional_forces`.
    """
    for i in range(x.shape[0]):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        T[i] = 0.0
    if kt == 0.0 and zeta == 0.0:
        return _central_forces(x, r, box, pi, pj, kn, F, fn_out, sig)
    return _frictional_forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt,
                              update_ut, F, T, fn_out, ft_out, sig)


@njit(cache=True)
def _central_forces(x, r, box, pi, pj, kn, F, fn_out, sig):
    """Frictionless, undamped forces without a branch on the overlap (fn = kn max(delta, 0));
    the velocities, tangential springs and moments are left alone."""
    s = (0.0, 0.0, 0.0, 0.0)
    nc = 0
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
        add_pair_force(F, i, j, fx, fy)
        s = add_pair_stress(s, fx, fy, dx, dy)
        nc += delta > 0.0
    store_stress(sig, s, box)
    return nc


@njit(cache=True)
def _frictional_forces(x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt, update_ut,
                       F, T, fn_out, ft_out, sig):
    """Linear springs with Coulomb friction and optional viscous normal damping."""
    s, nc = frictional_pairs(0, pi.shape[0], x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu,
                             zeta, dt, update_ut, F, T, fn_out, ft_out)
    store_stress(sig, s, box)
    return nc


@njit(cache=True)
def frictional_pairs(lo, hi, x, v, w, r, m, box, edot, pi, pj, ut, kn, kt, mu, zeta, dt,
                     update_ut, F, T, fn_out, ft_out):
    """The contact law of the module docstring for the pairs lo..hi-1 of the Verlet list (also
    the frictionless one with kt = 0): stores their fn, ft, updates their springs ut, adds
    their forces and moments into F and T; returns the stress sums and the contact count.
    One loop for the serial kernel and each block of the threaded one. The law is written
    out in the loop, not called per pair: numba compiles an inlined per-pair function into a
    much slower loop (docs/benchmarks.md, 2026-12-17)."""
    s = (0.0, 0.0, 0.0, 0.0)
    nc = 0
    for k in range(lo, hi):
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
        s = add_contact(F, T, s, r, i, j, -fn * n0 + ft * t0, -fn * n1 + ft * t1, ft, dx, dy)
        nc += 1
    return s, nc


@njit(cache=True, inline="always")
def add_contact(F, T, s, r, i, j, fx, fy, ft, dx, dy):
    """A touching pair's force f (on i; -f on j) and moments r ft added into F and T; returns
    the stress sums ``s`` with its f_a l_b added."""
    add_pair_force(F, i, j, fx, fy)
    T[i] += r[i] * ft
    T[j] += r[j] * ft
    return add_pair_stress(s, fx, fy, dx, dy)


@njit(cache=True, inline="always")
def add_pair_force(F, i, j, fx, fy):
    """Newton's third law: f on i, -f on j."""
    F[i, 0] += fx
    F[i, 1] += fy
    F[j, 0] -= fx
    F[j, 1] -= fy


@njit(cache=True, inline="always")
def add_pair_stress(s, fx, fy, dx, dy):
    """The stress sums (s_00, s_01, s_10, s_11) with one contact's f_a l_b added (Eq. 2 before
    the division by the area). A tuple, not an array: the sums stay in registers."""
    return (s[0] + fx * dx, s[1] + fx * dy, s[2] + fy * dx, s[3] + fy * dy)


@njit(cache=True, inline="always")
def store_stress(sig, s, box):
    """Eq. 2: sigma_ab = (1/A) sum_c f_a l_b, from the sums ``s``."""
    area = box[0] * box[1]
    sig[0, 0] = s[0] / area
    sig[0, 1] = s[1] / area
    sig[1, 0] = s[2] / area
    sig[1, 1] = s[3] / area
