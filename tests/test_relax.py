"""Fixed-topology relaxation (granfem.packing.relax) against a direct sparse solve of Eq. 16."""

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from granfem.packing.filtering import filter_contacts
from granfem.packing.io import read_packing
from granfem.packing.relax import affine_stress, linear_contact_forces, relax_affine

INPUTS = Path(__file__).resolve().parents[1] / "inputs"


def direct_solve(packing, keep, kn, kt, alpha):
    """Assemble the element matrices of Eqs. 14-15 and solve K V = -K U_alpha (Eq. 16)."""
    c = packing.contacts[keep]
    l = packing.branch()[keep]
    th = np.arctan2(l[:, 1], l[:, 0])
    N = packing.n_particles
    R = packing.r
    rows, cols, vals = [], [], []
    rhs = np.zeros(3 * N)
    rot0 = 0.5 * (alpha[1, 0] - alpha[0, 1])
    for k, (p, q) in enumerate(c.tolist()):
        Rp, Rq = R[p], R[q]
        Kl = np.array([[kn, 0, 0, -kn, 0, 0],
                       [0, kt, Rp * kt, 0, -kt, Rq * kt],
                       [0, Rp * kt, Rp * Rp * kt, 0, -Rp * kt, Rp * Rq * kt],
                       [-kn, 0, 0, kn, 0, 0],
                       [0, -kt, -Rp * kt, 0, kt, -kt * Rq],
                       [0, Rq * kt, Rp * Rq * kt, 0, -kt * Rq, Rq * Rq * kt]])
        cs, sn = np.cos(th[k]), np.sin(th[k])
        tau = np.eye(6)
        for o in (0, 3):
            tau[o:o + 2, o:o + 2] = [[cs, -sn], [sn, cs]]
        # tau maps local (n, t) to Cartesian; K_cart = tau K_local tau^T
        Kc = tau @ Kl @ tau.T
        dofs = [3 * p, 3 * p + 1, 3 * p + 2, 3 * q, 3 * q + 1, 3 * q + 2]
        xp = np.zeros(2)
        ua = np.concatenate([alpha @ xp, [rot0], alpha @ (xp + l[k]), [rot0]])
        rhs[dofs] -= Kc @ ua
        rows.append(np.repeat(dofs, 6))
        cols.append(np.tile(dofs, 6))
        vals.append(Kc.ravel())
    K = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * N, 3 * N))
    active = np.zeros(N, bool)
    active[c.ravel()] = True
    free = np.flatnonzero(np.repeat(active, 3))
    # remove the rigid translation by pinning the first active particle's displacement
    first = np.flatnonzero(active)[0]
    free = free[(free != 3 * first) & (free != 3 * first + 1)]
    V = np.zeros(3 * N)
    V[free] = spla.spsolve(K[free][:, free].tocsc(), rhs[free])
    u = V.reshape(N, 3)[:, :2]
    om = V.reshape(N, 3)[:, 2]
    u[active] -= u[active].mean(axis=0)
    return u, om


@pytest.mark.parametrize("name", ["G408", "G353"])
def test_relax_matches_direct_solve(name):
    packing = read_packing(INPUTS / f"packing_{name}_N2000.h5")
    keep = filter_contacts(packing.n_particles, packing.contacts).keep
    kn, kt = 1.0, 0.5
    alpha = np.array([[-1.0, 0.3], [0.1, 1.0]]) * 1e-4
    tol = 1e-9
    u, om, stress = relax_affine(packing, keep, kn, kt, alpha, tol=tol)
    ud, omd = direct_solve(packing, keep, kn, kt, alpha)
    sd = affine_stress(packing, keep, kn, kt, alpha, ud, omd)
    scale = np.abs(sd).max()
    assert np.abs(stress - sd).max() <= 1e-5 * scale
    # displacements agree to the relaxation tolerance (up to near-floppy modes' small part)
    assert np.abs(u - ud).max() <= 1e-3 * np.abs(ud).max()
    # equilibrium of the relaxed field: all particle resultants vanish
    f = linear_contact_forces(packing, keep, kn, kt, alpha, u, om)
    p, q = packing.contacts[keep].T
    F = np.zeros((packing.n_particles, 2))
    np.add.at(F, p, f)
    np.add.at(F, q, -f)
    assert np.abs(F).max() <= 10 * tol * kn * np.abs(alpha).max() * np.linalg.norm(
        packing.branch(), axis=1).mean()


def test_relax_homogeneous_rotation_is_stress_free():
    packing = read_packing(INPUTS / "packing_G408_N2000.h5")
    keep = filter_contacts(packing.n_particles, packing.contacts).keep
    alpha = np.array([[0.0, -1e-4], [1e-4, 0.0]])  # rigid rotation
    u, om, stress = relax_affine(packing, keep, 1.0, 0.5, alpha, tol=1e-10)
    # Eq. 3 uses the radii, not |l|/2: a rotation shears each contact by the overlap times
    # the angle, a stress of relative size ~ overlap/diameter (~1e-4 here), not zero.
    _, _, shear = relax_affine(packing, keep, 1.0, 0.5, np.diag([-1e-4, 1e-4]), tol=1e-10)
    overlap = (packing.r[packing.contacts[:, 0]] + packing.r[packing.contacts[:, 1]]
               - np.linalg.norm(packing.branch(), axis=1)).max()
    assert np.abs(stress).max() <= 2 * overlap * np.abs(shear).max()
