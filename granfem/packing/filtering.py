"""Rattlers and the filtering of unstable contacts (Section 4 of the paper), in d dimensions.

Rattlers are particles without contacts. The paper's three criteria (2D), iterated to a
fixed point, and their d-dimensional form (derived in docs/filtering_3d.md), with
h = Dimension.holding_contacts = d the fewest contacts that can hold a particle (d
normals spanning R^d with k_t = 0; d contact points fixing a rigid body with k_t > 0):

1. every particle keeps at least h contacts: a particle with fewer loses them (2D: a
   particle with one; 3D: with one or two, which with k_t > 0 still turns about the line
   through its two contact points);
2. no chains of h-contact particles: two h-contact particles in contact with each other
   (Fig. 4, left) both lose all their contacts;
3. of the neighbours of an (h + 1)-contact particle at most one has h contacts; otherwise
   the (h + 1)-contact particle loses its contacts (Fig. 4, right).

Each criterion removes a cluster S of particles (one particle; a pair; a particle and two
neighbours) that has fewer contacts than its d |S| translations: with k_t = 0 it is a
mechanism whatever the rest of the network (floppy with the rest held fixed); with k_t > 0
criterion 1's particles are mechanisms too, criteria 2 and 3 remove near-singular clusters
(the paper's Fig. 4). In 2D these are the paper's criteria, unchanged.

Each pass applies criterion 1 until nothing changes, then 2, then 3 (only if 1 and 2
removed nothing); passes repeat until none removes anything. Particles left without
contacts become rattlers. Contacts are counted with multiplicity (in a small periodic box
a pair may touch through two images). The criteria's names are the paper's (2D) words.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from granfem.dimension import Dimension

CRITERIA = ("min_two_contacts", "no_two_contact_chains", "three_contact_stability")


@dataclass
class FilterResult:
    """Which contacts survive, and what each criterion removed."""

    keep: np.ndarray                  # (M,) bool: contact kept
    active: np.ndarray                # (N,) bool: particle has a kept contact
    rattlers: int                     # particles without any contact in the file
    removed_contacts: dict = field(default_factory=dict)   # criterion -> contacts removed
    removed_particles: dict = field(default_factory=dict)  # criterion -> particles made rattlers
    removed_by: np.ndarray | None = None  # (N,) index in CRITERIA of the pass that took a
                                          # particle's last contact; -1 if it kept one or had none

    def summary(self) -> dict:
        return {"rattlers_in_file": int(self.rattlers),
                "contacts_kept": int(self.keep.sum()), "particles_kept": int(self.active.sum()),
                "removed_contacts": {k: int(v) for k, v in self.removed_contacts.items()},
                "removed_particles": {k: int(v) for k, v in self.removed_particles.items()}}


def degree(n_particles: int, contacts: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Number of kept contacts of each particle."""
    weights = keep.astype(np.int64)
    return (np.bincount(contacts[:, 0], weights=weights, minlength=n_particles)
            + np.bincount(contacts[:, 1], weights=weights, minlength=n_particles)
            ).astype(np.int64)


def filter_contacts(n_particles: int, contacts: np.ndarray, dim: Dimension,
                    enabled: bool = True) -> FilterResult:
    """Apply the Section 4 criteria in the dimension ``dim`` (granfem.dimension) to a
    contact list; with ``enabled=False`` only count rattlers. The degrees are kept up to
    date as contacts are dropped (each pass costs one sweep over the contacts, not several)."""
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    hold = dim.holding_contacts
    keep = np.ones(len(contacts), dtype=bool)
    deg = degree(n_particles, contacts, keep)
    rattlers = int(np.sum(deg == 0))
    removed_c = dict.fromkeys(CRITERIA, 0)
    removed_p = dict.fromkeys(CRITERIA, 0)
    removed_by = np.full(n_particles, -1, dtype=np.int8)

    def drop(particles: np.ndarray, criterion: str) -> bool:
        """Remove every kept contact touching ``particles`` (bool mask over particles)."""
        if not particles.any():
            return False
        hit = keep & (particles[contacts[:, 0]] | particles[contacts[:, 1]])
        if not hit.any():
            return False
        ends = contacts[hit].ravel()
        before = deg[ends] > 0
        keep[hit] = False
        np.subtract.at(deg, ends, 1)
        removed_c[criterion] += int(hit.sum())
        touched = np.unique(ends)
        removed_p[criterion] += int(np.sum(deg[touched] == 0)) if before.any() else 0
        removed_by[touched[deg[touched] == 0]] = CRITERIA.index(criterion)
        return True

    while enabled:
        changed = False
        while drop((deg > 0) & (deg < hold), CRITERIA[0]):  # criterion 1 to its fixed point
            changed = True
        held = deg == hold
        chain = keep & held[contacts[:, 0]] & held[contacts[:, 1]]
        in_chain = np.zeros(n_particles, dtype=bool)
        in_chain[contacts[chain].ravel()] = True
        changed |= drop(in_chain, CRITERIA[1])
        if not changed:
            held = (deg == hold).astype(np.int64)
            kc = contacts[keep]
            held_neighbours = (np.bincount(kc[:, 0], weights=held[kc[:, 1]],
                                           minlength=n_particles)
                               + np.bincount(kc[:, 1], weights=held[kc[:, 0]],
                                             minlength=n_particles))
            changed |= drop((deg == hold + 1) & (held_neighbours > 1), CRITERIA[2])
        if not changed:
            break
    return FilterResult(keep=keep, active=deg > 0, rattlers=rattlers,
                        removed_contacts=removed_c, removed_particles=removed_p,
                        removed_by=removed_by)


def removed_clusters(n_particles: int, contacts: np.ndarray, result: FilterResult,
                     ) -> list[np.ndarray]:
    """The particles the filter made rattlers, grouped in clusters: the connected components
    of the removed contacts' graph restricted to those particles (the kept particles they
    touched hold them). Each cluster is what the criteria claim to be a (near-)mechanism;
    granfem.model.rigidity.numerical_count(..., held=...) counts its floppy modes with the
    rest of the network held fixed."""
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    had = degree(n_particles, contacts, np.ones(len(contacts), dtype=bool)) > 0
    gone = had & ~result.active
    inner = ~result.keep & gone[contacts[:, 0]] & gone[contacts[:, 1]]
    p, q = contacts[inner].T
    graph = sp.coo_matrix((np.ones(len(p)), (p, q)), shape=(n_particles, n_particles))
    _, label = connected_components(graph, directed=False)
    ids = np.flatnonzero(gone)
    return [ids[label[ids] == c] for c in np.unique(label[ids])]
