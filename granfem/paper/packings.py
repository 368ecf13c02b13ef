"""What the paper reports of its packings, computed from ours: Section 4's statistics, the
contact distribution E(theta) of Fig. 3 and the sub-assembly sizes N_avg(m) of Fig. 5; and
measures of the contact network's structure used to explain K(1)/K(kt -> 0) (Fig. 9)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

FIG5_ORDERS = tuple(range(1, 9))


@lru_cache(maxsize=16)
def packing(path: str):
    from granfem.packing.io import read_packing

    return read_packing(path)


@lru_cache(maxsize=16)
def network(path: str, filtering: bool = True):
    from granfem.model.network import build_network

    return build_network(packing(path), filtering=filtering)


def statistics(path: str) -> dict:
    """Section 4's numbers: N, Γ after rattlers and filtering, η, rattlers (particles without
    contacts, the paper's count, and after filtering), contacts removed by filtering, fabric
    anisotropy, P/kn and the residual of the stored forces (granfem.generator.statistics)."""
    from granfem.generator.statistics import packing_statistics  # may move: imported on use

    s = packing_statistics(packing(path))
    keys = ("N", "coordination", "packing_fraction", "packing_fraction_active",
            "rattlers_no_contact", "rattlers_after_filtering", "filter_removed_percent",
            "fabric_anisotropy", "pressure", "residual", "sliding_fraction")
    out = {k: s.get(k) for k in keys}
    params = packing(path).attrs.get("params", {})
    out["protocol"] = params.get("protocol")
    out["mu"] = params.get("mu")
    return out


def contact_distribution(path: str, bins_deg: float = 1.0):
    """E(theta) (Fig. 3) of the filtered contacts: (bin centres, E), 1 degree bins."""
    from granfem.generator.statistics import contact_distribution as distribution

    return distribution(packing(path), bins_deg=bins_deg, filtered=True)


def subassembly_sizes(path: str, orders=FIG5_ORDERS) -> dict[int, float]:
    """N_avg(m) of Fig. 5: the mean number of inner particles (fewer than m contact hops from
    the centre, granfem.model.neighbourhood) over every particle of the filtered network."""
    from granfem.model.neighbourhood import adjacency, hop_sets

    nw = network(path)
    indptr, indices = adjacency(nw.n_nodes, nw.contacts)
    sources = np.arange(nw.n_nodes, dtype=np.int64)
    return {m: float(hop_sets(indptr, indices, sources, m).n_inner.mean()) for m in orders}


def quadratic_fit(sizes: dict[int, float]) -> np.ndarray:
    """Least-squares N_avg(m) = a m^2 + b m + c (Fig. 5: 'approximately quadratic in m')."""
    m = np.array(sorted(sizes), dtype=float)
    return np.polyfit(m, [sizes[int(k)] for k in m], 2)


def structure(path: str) -> dict:
    """Measures of the filtered network that bear on its stiffness at kt -> 0: degree shares,
    the share of particles held only with friction (contact normals within a half-plane, so
    that normal forces alone cannot balance: largest angular gap between normals > pi), the
    mean overlap over the mean radius and the coordination of the particles with >= 3
    contacts."""
    nw = network(path)
    degree = np.bincount(nw.contacts.ravel(), minlength=nw.n_nodes)
    angle = np.arctan2(nw.normal[:, 1], nw.normal[:, 0])
    # normals seen from each particle: n for the tail, -n for the head
    ends = np.concatenate([nw.contacts[:, 0], nw.contacts[:, 1]])
    theta = np.mod(np.concatenate([angle, angle + np.pi]), 2 * np.pi)
    order = np.lexsort((theta, ends))
    ends, theta = ends[order], theta[order]
    start = np.searchsorted(ends, np.arange(nw.n_nodes))
    stop = np.searchsorted(ends, np.arange(nw.n_nodes), side="right")
    gap = np.zeros(nw.n_nodes)
    for i in range(nw.n_nodes):  # largest angular gap between a particle's contact normals
        t = theta[start[i]:stop[i]]
        if len(t):
            gap[i] = np.max(np.diff(np.append(t, t[0] + 2 * np.pi)))
    p, q = nw.contacts.T
    overlap = nw.radius[p] + nw.radius[q] - nw.length
    return {"share_2_contacts": float(np.mean(degree == 2)),
            "share_3_contacts": float(np.mean(degree == 3)),
            "share_half_plane": float(np.mean(gap > np.pi + 1e-9)),
            "mean_overlap_over_radius": float(np.mean(overlap) / nw.mean_radius),
            "coordination": float(nw.coordination)}


def force_bound(path: str, kt_over_kn=(0.0, 1e-6, 1e-4, 1e-2, 1.0)) -> dict | None:
    """The lower bound on K from the stored contact forces (granfem.paper.bounds) on the
    filtered network, and the forces' balance there (None: the file has no forces)."""
    from granfem.paper.bounds import summary

    return summary(network(path), kt_over_kn)


def label(path) -> str:
    stem = Path(path).stem
    return stem[len("packing_"):] if stem.startswith("packing_") else stem
