"""Fixed-topology DEM relaxation under an imposed affine strain (the paper's Section 4 DEM).

The contacts selected by ``contacts_mask`` are cemented (no creation, no disruption, no sliding,
linear springs; Eqs. 3, 4, 12-14 of the paper). The periodic cell undergoes the small affine
displacement gradient ``alpha`` (2x2, ``alpha_ij = dU_i/dx_j``); particles move as

    U^p = alpha X^p + u^p,    Omega^p = (alpha_21 - alpha_12)/2 + omega^p      (Eq. 10)

and the fluctuations (u, omega) relax by damped dynamics (FIRE with a diagonal, Jacobi-like
mass) until every active particle is in force and moment equilibrium.

Contact law, for contact c = (p, q) with branch l = x[q] + shift * box - x[p] (the file's),
n = l/|l| and t = (-n_2, n_1):

    Delta = U^q - U^p - (R^p Omega^p + R^q Omega^q) t,   U^q - U^p = alpha l + u^q - u^p
    f     = kn (Delta . n) n + kt (Delta . t) t          force on p (tail) by q (head)
    moment on p: R^p f_t, moment on q: R^q f_t, force on q: -f      (f_t = f . t)

The returned stress is the increment due to alpha (Eq. 2, tensile positive):
sigma_ij = (1/A) sum_c f_i l_j with A = Lx Ly; the pre-stress of the DEM forces is not included.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granfem.packing.io import Packing


@njit(cache=True)
def _contact_forces(p, q, n, t, l, R, kn, kt, alpha, rot0, u, om, F, M):
    for i in range(F.shape[0]):
        F[i, 0] = 0.0
        F[i, 1] = 0.0
        M[i] = 0.0
    for c in range(p.shape[0]):
        a = p[c]
        b = q[c]
        d0 = alpha[0, 0] * l[c, 0] + alpha[0, 1] * l[c, 1] + u[b, 0] - u[a, 0]
        d1 = alpha[1, 0] * l[c, 0] + alpha[1, 1] * l[c, 1] + u[b, 1] - u[a, 1]
        rot = R[a] * (rot0 + om[a]) + R[b] * (rot0 + om[b])
        dn = d0 * n[c, 0] + d1 * n[c, 1]
        dt = d0 * t[c, 0] + d1 * t[c, 1] - rot
        fn = kn * dn
        ft = kt * dt
        f0 = fn * n[c, 0] + ft * t[c, 0]
        f1 = fn * n[c, 1] + ft * t[c, 1]
        F[a, 0] += f0
        F[a, 1] += f1
        F[b, 0] -= f0
        F[b, 1] -= f1
        M[a] += R[a] * ft
        M[b] += R[b] * ft


@njit(cache=True)
def _fire(p, q, n, t, l, R, kn, kt, alpha, rot0, mu_, mo, active, tol, fscale, max_steps,
          u, om):
    """FIRE on the fluctuations; returns (steps, residual)."""
    N = u.shape[0]
    F = np.zeros((N, 2))
    M = np.zeros(N)
    v = np.zeros((N, 2))
    w = np.zeros(N)
    dt = 0.1
    dt_max = 1.0
    a0 = 0.1
    a = a0
    npos = 0
    res = np.inf
    for step in range(max_steps):
        _contact_forces(p, q, n, t, l, R, kn, kt, alpha, rot0, u, om, F, M)
        res = 0.0
        for i in range(N):
            if active[i]:
                fr = math.sqrt(F[i, 0] ** 2 + F[i, 1] ** 2)
                if fr > res:
                    res = fr
                if mo[i] > 0.0 and abs(M[i]) / R[i] > res:
                    res = abs(M[i]) / R[i]
        res /= fscale
        if res <= tol:
            return step, res
        pw = 0.0
        for i in range(N):
            if active[i]:
                pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1]
                if mo[i] > 0.0:
                    pw += M[i] * w[i]
        if pw < 0.0:
            for i in range(N):
                v[i, 0] = 0.0
                v[i, 1] = 0.0
                w[i] = 0.0
            dt = max(0.5 * dt, 1e-3)
            a = a0
            npos = 0
        # kick (mass-scaled), then FIRE mixing in the scaled velocity space
        vv = 0.0
        ff = 0.0
        for i in range(N):
            if active[i]:
                v[i, 0] += F[i, 0] / mu_[i] * dt
                v[i, 1] += F[i, 1] / mu_[i] * dt
                vv += mu_[i] * (v[i, 0] ** 2 + v[i, 1] ** 2)
                ff += (F[i, 0] ** 2 + F[i, 1] ** 2) / mu_[i]
                if mo[i] > 0.0:
                    w[i] += M[i] / mo[i] * dt
                    vv += mo[i] * w[i] ** 2
                    ff += M[i] ** 2 / mo[i]
        if pw > 0.0:
            sc = a * math.sqrt(vv / ff) if ff > 0.0 else 0.0
            for i in range(N):
                if active[i]:
                    v[i, 0] = (1 - a) * v[i, 0] + sc * F[i, 0] / mu_[i]
                    v[i, 1] = (1 - a) * v[i, 1] + sc * F[i, 1] / mu_[i]
                    if mo[i] > 0.0:
                        w[i] = (1 - a) * w[i] + sc * M[i] / mo[i]
            npos += 1
            if npos > 5:
                dt = min(1.1 * dt, dt_max)
                a *= 0.99
        for i in range(N):
            if active[i]:
                u[i, 0] += v[i, 0] * dt
                u[i, 1] += v[i, 1] * dt
                if mo[i] > 0.0:
                    om[i] += w[i] * dt
    return max_steps, res


def relax_affine(packing: Packing, contacts_mask, kn, kt, alpha, tol=1e-8, max_steps=2_000_000):
    """Relax the fluctuations of the cemented network under the affine gradient ``alpha``.

    ``contacts_mask`` (M,) bool selects the contacts (e.g. ``filter_contacts(...).keep``);
    particles without a selected contact stay at u = 0, omega = 0. ``tol``: the largest
    resultant force (and moment / radius) on a particle over the mean contact force
    ``kn |alpha| <|l|>``. Returns ``(u (N, 2), omega (N,), stress (2, 2))``: fluctuations
    (mean of u over the active particles removed) and the stress increment (Eq. 2).
    Raises RuntimeError when ``max_steps`` do not reach ``tol``.
    """
    mask = np.asarray(contacts_mask, dtype=bool)
    alpha = np.asarray(alpha, dtype=np.float64).reshape(2, 2)
    p, q = (np.ascontiguousarray(a) for a in packing.contacts[mask].T)
    l = np.ascontiguousarray(packing.branch()[mask])
    d = np.linalg.norm(l, axis=1)
    n = l / d[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    N = packing.n_particles
    R = np.ascontiguousarray(packing.r, dtype=np.float64)
    active = np.zeros(N, dtype=bool)
    active[p] = True
    active[q] = True
    # diagonal of the stiffness matrix as mass (Jacobi scaling): stable with dt <= 1
    mu_ = np.zeros(N)
    np.add.at(mu_, p, kn + kt)
    np.add.at(mu_, q, kn + kt)
    mo = np.zeros(N)
    if kt > 0:
        np.add.at(mo, p, kt * R[p] ** 2)
        np.add.at(mo, q, kt * R[q] ** 2)
    mu_ *= 2.0
    mo *= 2.0
    mu_[~active] = 1.0
    rot0 = 0.5 * (alpha[1, 0] - alpha[0, 1])
    fscale = kn * max(np.abs(alpha).max(), 1e-300) * d.mean()
    u = np.zeros((N, 2))
    om = np.zeros(N)
    steps, res = _fire(p, q, np.ascontiguousarray(n), np.ascontiguousarray(t), l, R, float(kn),
                       float(kt), alpha, rot0, mu_, mo, active, float(tol), fscale,
                       int(max_steps), u, om)
    if res > tol:
        raise RuntimeError(f"relax_affine: residual {res:.3e} > tol {tol:.1e} after {steps} steps")
    u[active] -= u[active].mean(axis=0)
    stress = affine_stress(packing, mask, kn, kt, alpha, u, om)
    relax_affine.last_info = {"steps": int(steps), "residual": float(res)}
    return u, om, stress


def contact_forces_linear(packing: Packing, contacts_mask, kn, kt, alpha, u, omega):
    """Forces f (M_sel, 2) on p by q (Eq. 4) for the fluctuations (u, omega) under alpha."""
    mask = np.asarray(contacts_mask, dtype=bool)
    alpha = np.asarray(alpha, dtype=np.float64).reshape(2, 2)
    p, q = packing.contacts[mask].T
    l = packing.branch()[mask]
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    R = packing.r
    rot0 = 0.5 * (alpha[1, 0] - alpha[0, 1])
    D = l @ alpha.T + u[q] - u[p]
    rot = R[p] * (rot0 + omega[p]) + R[q] * (rot0 + omega[q])
    dn = np.einsum("ca,ca->c", D, n)
    dt = np.einsum("ca,ca->c", D, t) - rot
    return kn * dn[:, None] * n + kt * dt[:, None] * t


def affine_stress(packing: Packing, contacts_mask, kn, kt, alpha, u, omega):
    """sigma_ij = (1/A) sum_c f_i l_j (Eq. 2) for the fluctuations (u, omega) under alpha."""
    mask = np.asarray(contacts_mask, dtype=bool)
    f = contact_forces_linear(packing, mask, kn, kt, alpha, u, omega)
    l = packing.branch()[mask]
    return np.einsum("ci,cj->ij", f, l) / (packing.box[0] * packing.box[1])
