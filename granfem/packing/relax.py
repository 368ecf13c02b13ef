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

import numpy as np
from numba import njit

from granfem.packing.dem_forces import add_pair_force
from granfem.packing.equilibrium_kernels import residual_parts, section4_residual
from granfem.packing.fire import FIRE_STATE, FireAction, FireParams, fire_mixing, fire_update
from granfem.packing.io import Packing

# FIRE's constants in the Jacobi-scaled time unit (stable for dt <= 1)
FIRE_PARAMS = FireParams(dt_max=1.0, dt_min=1e-3)


@njit(cache=True)
def _linear_forces(p, q, n, t, l, R, kn, kt, alpha, rot0, u, om, F, M, fn):
    """Resultant forces F and moments M on the particles, and the normal forces fn of the
    contacts, for the fluctuations (u, om) under alpha (the contact law of the docstring)."""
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
        fn[c] = kn * dn
        ft = kt * dt
        f0 = fn[c] * n[c, 0] + ft * t[c, 0]
        f1 = fn[c] * n[c, 1] + ft * t[c, 1]
        add_pair_force(F, a, b, f0, f1)
        M[a] += R[a] * ft
        M[b] += R[b] * ft


@njit(cache=True)
def _fire(p, q, n, t, l, R, kn, kt, alpha, rot0, mass, rot_inertia, active, tol, r_mean,
          max_steps, fire_params, u, om):
    """FIRE (:mod:`granfem.packing.fire`) on the fluctuations, with the diagonal masses
    ``mass`` and ``rot_inertia``; returns (steps, Section 4 residual)."""
    N = u.shape[0]
    F = np.zeros((N, 2))
    M = np.zeros(N)
    fn = np.zeros(p.shape[0])
    v = np.zeros((N, 2))
    w = np.zeros(N)
    state = np.zeros(1, dtype=FIRE_STATE)
    state[0].dt = 0.1
    state[0].alpha = fire_params.alpha_start
    res = np.inf
    for step in range(max_steps):
        _linear_forces(p, q, n, t, l, R, kn, kt, alpha, rot0, u, om, F, M, fn)
        parts = residual_parts(F, M, fn)
        ratios = section4_residual(parts[0], parts[1], parts[2], parts[3], r_mean)
        res = max(ratios[0], ratios[1])
        if res <= tol:
            return step, res
        pw = 0.0
        for i in range(N):
            if active[i]:
                pw += F[i, 0] * v[i, 0] + F[i, 1] * v[i, 1]
                if rot_inertia[i] > 0.0:
                    pw += M[i] * w[i]
        dt_old = state[0].dt
        action, a = fire_update(state, fire_params, pw)
        if action == FireAction.STOP:  # from rest, with the shorter step
            for i in range(N):
                v[i, 0] = 0.0
                v[i, 1] = 0.0
                w[i] = 0.0
            dt_old = state[0].dt
        # kick (mass-scaled), then FIRE mixing in the scaled velocity space
        vv = 0.0
        ff = 0.0
        for i in range(N):
            if active[i]:
                v[i, 0] += F[i, 0] / mass[i] * dt_old
                v[i, 1] += F[i, 1] / mass[i] * dt_old
                vv += mass[i] * (v[i, 0] ** 2 + v[i, 1] ** 2)
                ff += (F[i, 0] ** 2 + F[i, 1] ** 2) / mass[i]
                if rot_inertia[i] > 0.0:
                    w[i] += M[i] / rot_inertia[i] * dt_old
                    vv += rot_inertia[i] * w[i] ** 2
                    ff += M[i] ** 2 / rot_inertia[i]
        if action == FireAction.MIX:
            sc = fire_mixing(a, vv, ff)
            for i in range(N):
                if active[i]:
                    v[i, 0] = (1 - a) * v[i, 0] + sc * F[i, 0] / mass[i]
                    v[i, 1] = (1 - a) * v[i, 1] + sc * F[i, 1] / mass[i]
                    if rot_inertia[i] > 0.0:
                        w[i] = (1 - a) * w[i] + sc * M[i] / rot_inertia[i]
        dt = state[0].dt
        for i in range(N):
            if active[i]:
                u[i, 0] += v[i, 0] * dt
                u[i, 1] += v[i, 1] * dt
                if rot_inertia[i] > 0.0:
                    om[i] += w[i] * dt
    return max_steps, res


def relax_affine(packing: Packing, contacts_mask, kn, kt, alpha, tol=1e-8, max_steps=2_000_000):
    """Relax the fluctuations of the cemented network under the affine gradient ``alpha``.

    ``contacts_mask`` (M,) bool selects the contacts (e.g. ``filter_contacts(...).keep``);
    particles without a selected contact stay at u = 0, omega = 0. ``tol``: Section 4's
    residual (:mod:`granfem.model.equilibrium`: the largest resultant force over the mean
    |normal force| of the contacts, the largest moment over that times the mean radius of
    the active particles), of the incremental forces. Returns
    ``(u (N, 2), omega (N,), stress (2, 2))``: fluctuations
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
    # twice the diagonal of the stiffness matrix as mass (Jacobi scaling): stable with dt <= 1
    mass = np.zeros(N)
    np.add.at(mass, p, kn + kt)
    np.add.at(mass, q, kn + kt)
    rot_inertia = np.zeros(N)
    if kt > 0:
        np.add.at(rot_inertia, p, kt * R[p] ** 2)
        np.add.at(rot_inertia, q, kt * R[q] ** 2)
    mass *= 2.0
    rot_inertia *= 2.0
    mass[~active] = 1.0
    rot0 = 0.5 * (alpha[1, 0] - alpha[0, 1])
    u = np.zeros((N, 2))
    om = np.zeros(N)
    steps, res = _fire(p, q, np.ascontiguousarray(n), np.ascontiguousarray(t), l, R, float(kn),
                       float(kt), alpha, rot0, mass, rot_inertia, active, float(tol),
                       float(R[active].mean()), int(max_steps), FIRE_PARAMS, u, om)
    if res > tol:
        raise RuntimeError(f"relax_affine: residual {res:.3e} > tol {tol:.1e} after {steps} steps")
    u[active] -= u[active].mean(axis=0)
    stress = affine_stress(packing, mask, kn, kt, alpha, u, om)
    relax_affine.last_info = {"steps": int(steps), "residual": float(res)}
    return u, om, stress


def linear_contact_forces(packing: Packing, contacts_mask, kn, kt, alpha, u, omega):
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
    f = linear_contact_forces(packing, mask, kn, kt, alpha, u, omega)
    l = packing.branch()[mask]
    return np.einsum("ci,cj->ij", f, l) / (packing.box[0] * packing.box[1])
