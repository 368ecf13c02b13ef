"""Rattlers and the filtering of unstable contacts (Section 4 of the paper).

Rattlers are particles without contacts. The three criteria, iterated to a fixed point:

1. every particle keeps at least two contacts (a particle with one loses it);
2. no chains of two-contact particles: two two-contact particles in contact with each
   other (Fig. 4, left) both lose all their contacts;
3. of the neighbours of a three-contact particle at most one has two contacts; otherwise
   the three-contact particle loses its contacts (Fig. 4, right).

Each pass applies criterion 1 until nothing changes, then 2, then 3; passes repeat until
none removes anything. Particles left without contacts become rattlers. Contacts are
counted with multiplicity (in a small periodic box a pair may touch through two images).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CRITERIA = ("min_two_contacts", "no_two_contact_chains", "three_contact_stability")


@dataclass
class FilterResult:
    """Which contacts survive, and what each criterion removed."""

    keep: np.ndarray                  # (M,) bool: contact kept
    active: np.ndarray                # (N,) bool: particle has a kept contact
    rattlers: int                     # particles without any contact in the file
    removed_contacts: dict = field(default_factory=dict)   # criterion -> contacts removed
    removed_particles: dict = field(default_factory=dict)  # criterion -> particles made rattlers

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


def filter_contacts(n_particles: int, contacts: np.ndarray, enabled: bool = True) -> FilterResult:
    """Apply the Section 4 criteria to a contact list; with ``enabled=False`` only count
    rattlers. The degrees are kept up to date as contacts are dropped (each pass costs
    one sweep over the contacts, not several)."""
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    keep = np.ones(len(contacts), dtype=bool)
    deg = degree(n_particles, contacts, keep)
    rattlers = int(np.sum(deg == 0))
    removed_c = dict.fromkeys(CRITERIA, 0)
    removed_p = dict.fromkeys(CRITERIA, 0)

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
        return True

    while enabled:
        changed = False
        while drop(deg == 1, CRITERIA[0]):  # criterion 1 to its own fixed point
            changed = True
        two = deg == 2
        chain = keep & two[contacts[:, 0]] & two[contacts[:, 1]]
        in_chain = np.zeros(n_particles, dtype=bool)
        in_chain[contacts[chain].ravel()] = True
        changed |= drop(in_chain, CRITERIA[1])
        if not changed:
            two = (deg == 2).astype(np.int64)
            kc = contacts[keep]
            two_neighbours = (np.bincount(kc[:, 0], weights=two[kc[:, 1]], minlength=n_particles)
                              + np.bincount(kc[:, 1], weights=two[kc[:, 0]], minlength=n_particles))
            changed |= drop((deg == 3) & (two_neighbours > 1), CRITERIA[2])
        if not changed:
            break
    return FilterResult(keep=keep, active=deg > 0, rattlers=rattlers,
                        removed_contacts=removed_c, removed_particles=removed_p)
