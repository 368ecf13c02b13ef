"""Statistics of a packing: coordination after rattlers and filtering (Section 4), packing
fractions, rattlers, fabric, and from the stored forces the stress, Section 4's residual and
the sliding contacts."""

from __future__ import annotations

import math

import numpy as np

from granfem.dimension import PLANE, dimension
from granfem.model.equilibrium import residual
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import Packing

D = PLANE  # the 2D generator's packings: forces (N, D), stress (D, D), t = (-n_2, n_1)
SLIDING_RTOL = 1e-9  # a contact with |ft| >= (1 - SLIDING_RTOL) mu fn is sliding


def stored_contact_forces(packing: Packing):
    """(F (N, D), T (N,), sigma (D, D)): resultant forces and moments on the particles and
    the stress (Eq. 2) from the file's stored forces ``fn``, ``ft`` (None if absent)."""
    if "fn" not in packing.extra or "ft" not in packing.extra:
        return None
    l = packing.branch()
    d = np.linalg.norm(l, axis=1)
    n = l / d[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    fn, ft = packing.extra["fn"], packing.extra["ft"]
    f = -fn[:, None] * n + ft[:, None] * t  # on p by q
    p, q = packing.contacts.T
    N = packing.n_particles
    F = np.zeros((N, D))
    np.add.at(F, p, f)
    np.add.at(F, q, -f)
    T = np.zeros(N)
    np.add.at(T, p, packing.r[p] * ft)
    np.add.at(T, q, packing.r[q] * ft)
    area = packing.box[0] * packing.box[1]
    sigma = np.einsum("ca,cb->ab", f, l) / area
    return F, T, sigma


def packing_statistics(packing: Packing) -> dict:
    """N, coordination (after rattlers and filtering), packing fractions, rattlers (with no
    contact, the paper's count; and after filtering), filtering, fabric; with stored forces
    also the pressure, stress, Section 4's residual and the sliding contacts."""
    N = packing.n_particles
    fr = filter_contacts(N, packing.contacts, dimension(packing.dim))
    m_all = packing.n_contacts
    m_kept = int(fr.keep.sum())
    n_active = int(fr.active.sum())
    deg = np.bincount(packing.contacts.ravel(), minlength=N)
    nonratt = deg > 0
    l = packing.branch()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    nk = n[fr.keep]
    fabric = np.einsum("ca,cb->ab", nk, nk) / max(len(nk), 1)
    ev = np.linalg.eigvalsh(fabric)
    area = packing.box[0] * packing.box[1]
    disk = np.pi * packing.r ** 2
    stats = {
        "N": int(N),
        "coordination": float(2 * m_kept / n_active) if n_active else 0.0,
        "coordination_nonrattlers": float(2 * m_all / max(int(nonratt.sum()), 1)),
        "coordination_all": float(2 * m_all / N),
        "packing_fraction": float(disk.sum() / area),
        "packing_fraction_nonrattlers": float(disk[nonratt].sum() / area),
        "packing_fraction_active": float(disk[fr.active].sum() / area),
        "rattlers_no_contact": float(1.0 - nonratt.mean()),
        "rattlers_after_filtering": float(1.0 - n_active / N),
        "contacts": int(m_all),
        "contacts_kept": m_kept,
        "filter_removed_percent": float(100.0 * (m_all - m_kept) / max(m_all, 1)),
        "filter_removed_by_criterion": {k: int(v) for k, v in fr.removed_contacts.items()},
        "filter_rattlers_by_criterion": {k: int(v) for k, v in fr.removed_particles.items()},
        "fabric_anisotropy": float(2.0 * (ev[1] - ev[0])),
        "box": [float(b) for b in packing.box],
        "box_over_mean_diameter": float(packing.box.mean() / (2 * packing.r.mean())),
    }
    forces = stored_contact_forces(packing)
    if forces is not None:
        stats.update(_force_statistics(packing, *forces))
    return stats


def _force_statistics(packing: Packing, F, T, sigma) -> dict:
    fn, ft = packing.extra["fn"], packing.extra["ft"]
    pressure = float(-np.trace(sigma) / D)
    res_f, res_t = residual(F, T, fn, packing.r.mean())
    out = {
        "pressure": pressure,
        "stress": sigma.tolist(),
        "stress_deviator_over_p": float(math.hypot((sigma[0, 0] - sigma[1, 1]) / 2, sigma[0, 1])
                                        / max(pressure, 1e-300)),
        "residual_force": res_f,
        "residual_moment": res_t,
        "residual": max(res_f, res_t),
        "sliding_contacts": 0,
        "sliding_fraction": 0.0,
        "max_mobilisation": 0.0,
    }
    mu = float(packing.attrs.get("params", {}).get("mu", 0.0) or 0.0)
    if mu > 0 and len(fn):
        mobilised = np.abs(ft) / (mu * np.maximum(fn, 1e-300))
        sliding = mobilised >= 1.0 - SLIDING_RTOL
        out["sliding_contacts"] = int(sliding.sum())
        out["sliding_fraction"] = float(sliding.mean())
        out["max_mobilisation"] = float(mobilised.max())
    return out


def contact_distribution(packing: Packing, bins_deg=1.0, filtered=True):
    """E(theta) on [0, 2 pi) with ``bins_deg`` bins; each contact counted at theta and theta+pi."""
    l = packing.branch()
    if filtered:
        l = l[filter_contacts(packing.n_particles, packing.contacts,
                              dimension(packing.dim)).keep]
    th = np.mod(np.arctan2(l[:, 1], l[:, 0]), 2 * np.pi)
    th = np.concatenate([th, np.mod(th + np.pi, 2 * np.pi)])
    nb = int(round(360 / bins_deg))
    hist, edges = np.histogram(th, bins=nb, range=(0, 2 * np.pi))
    width = 2 * np.pi / nb
    return 0.5 * (edges[1:] + edges[:-1]), hist / (len(th) * width)
