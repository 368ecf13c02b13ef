"""The contact network a run models: active particles as nodes, kept contacts as elements.

Rattlers and the contacts removed by the Section 4 filtering are left out. Nodes are the
active particles in a space-filling-curve (Morton) order of their centres, so that a
contiguous range of nodes, the part of one MPI rank, is a compact region of the box.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from granfem.dimension import Dimension, dimension, of_packing
from granfem.errors import InputError
from granfem.model.element import lever_arms
from granfem.packing.filtering import FilterResult, filter_contacts
from granfem.packing.io import Packing

# The mean radius a model is computed for, in the packing's length unit. The global matrix
# holds k_n (translations) beside k_t R^2 (rotations) and the stress sums f l over A ~ R^d:
# measured on the 2,000-disk G408 packing at k_t/k_n = 0.5 (x, r, box scaled), the moduli
# are those of the unscaled packing for mean radii from 5e-111 to 5e109 and wrong, with a
# failed residual check, from 5e-116 and 5e119 on (MUMPS takes the rotation pivots for
# null ones): five decades of margin on either side. (Reading already refuses lengths
# above granfem.packing.io.LENGTH_LIMIT = 1e100, whose squares must stay finite.)
LENGTH_SCALE = (1e-105, 1e105)


@dataclass
class Network:
    """Geometry of the modelled contact network (no stiffness, no PETSc)."""

    packing: Packing
    filtering: FilterResult
    particle: np.ndarray   # (n_nodes,) packing index of each node
    contacts: np.ndarray   # (M, 2) node indices (tail p, head q) of the kept contacts
    contact_id: np.ndarray  # (M,) index of each kept contact in the packing's contact list
    branch: np.ndarray     # (M, d) l = X^q - X^p, with the periodic image
    normal: np.ndarray     # (M, d)
    tangent: np.ndarray    # (M, d - 1, d) tangents t_k (granfem.dimension frame)
    length: np.ndarray     # (M,)
    radius: np.ndarray     # (n_nodes,)
    position: np.ndarray   # (n_nodes, d) centres wrapped into [0, box)

    @property
    def dim(self) -> Dimension:
        """The dimension (granfem.dimension): d = x.shape[1] of the centres."""
        return dimension(self.position.shape[1])

    @property
    def n_nodes(self) -> int:
        return len(self.particle)

    @property
    def n_contacts(self) -> int:
        return len(self.contacts)

    @property
    def area(self) -> float:
        """A of Eq. 2: the box's area (its volume in 3D), voids included."""
        return float(np.prod(self.packing.box))

    @property
    def coordination(self) -> float:
        """Gamma = 2 M / N over the modelled (non-rattler) particles."""
        return 2.0 * self.n_contacts / max(self.n_nodes, 1)

    @property
    def mean_radius(self) -> float:
        """R-bar of Eq. 22: the mean radius of the non-rattlers."""
        return float(self.radius.mean())

    @functools.cached_property
    def node_graph(self) -> tuple[np.ndarray, np.ndarray]:
        """CSR (indptr, indices) of the node graph (granfem.model.neighbourhood.adjacency),
        built once."""
        from granfem.model.neighbourhood import adjacency

        return adjacency(self.n_nodes, self.contacts)

    def maxwell_floppy_modes(self, rotations: bool) -> int:
        """Maxwell's lower bound on the floppy modes of the network with one particle's
        translations pinned: degrees of freedom less the d pinned translations less the
        constraints (one per contact with k_t = 0, d with k_t > 0: granfem.dimension).
        Exact when the network carries no state of self-stress (checked against the dense
        null space in tests/test_extremes.py)."""
        dim = self.dim
        return max(0, dim.dofs_per_node(rotations) * self.n_nodes - dim.translations
                   - dim.constraints_per_contact(rotations) * self.n_contacts)

    def arms(self, lever_arm: str) -> np.ndarray:
        """Lever arms (a^p, a^q) of every contact, see granfem.model.element."""
        p, q = self.contacts.T
        return lever_arms(self.radius[p], self.radius[q], self.length, lever_arm)

    def statistics(self) -> dict:
        pk = self.packing
        solids = float(np.sum(self.dim.ball_measure(pk.r)))
        return {"particles_in_file": pk.n_particles, "contacts_in_file": pk.n_contacts,
                "particles": self.n_nodes, "contacts": self.n_contacts,
                "coordination": self.coordination,
                "rattler_fraction": 1.0 - self.n_nodes / pk.n_particles,
                "packing_fraction": solids / self.area, "mean_radius": self.mean_radius,
                "filtering": self.filtering.summary()}


def morton_order(position: np.ndarray, box: np.ndarray, bits: int = 16) -> np.ndarray:
    """Permutation sorting points along a Z-order curve of the box (bits per axis: the
    d interleaved axes fill bits * d of the code)."""
    d = position.shape[1]
    cells = np.clip((position / box * (1 << bits)).astype(np.int64), 0, (1 << bits) - 1)
    code = np.zeros(len(position), dtype=np.int64)
    for b in range(bits):
        for axis in range(d):
            code |= ((cells[:, axis] >> b) & 1) << (d * b + axis)
    return np.argsort(code, kind="stable")


def build_network(packing: Packing, filtering: bool = True) -> Network:
    """The network of Section 4: rattlers removed, then (if ``filtering``) unstable contacts."""
    return network_of(packing, filter_contacts(packing.n_particles, packing.contacts,
                                               dimension(packing.dim), enabled=filtering))


def network_of(packing: Packing, result: FilterResult) -> Network:
    """The network of the particles and contacts that ``result`` keeps, nodes in Morton
    order. A dimension the model is not written for, or a length scale outside
    LENGTH_SCALE, is an InputError."""
    dim = of_packing(packing)
    check_length_scale(packing)
    active = np.flatnonzero(result.active)
    wrapped = np.mod(packing.x[active], packing.box)
    particle = active[morton_order(wrapped, packing.box)]
    node_of = np.full(packing.n_particles, -1, dtype=np.int64)
    node_of[particle] = np.arange(len(particle))
    contact_id = np.flatnonzero(result.keep)
    branch = packing.branch()[contact_id]
    normal, tangent, length = dim.contact_frames(branch)
    return Network(packing=packing, filtering=result, particle=particle,
                   contacts=node_of[packing.contacts[contact_id]], contact_id=contact_id,
                   branch=branch, normal=normal, tangent=tangent, length=length,
                   radius=packing.r[particle], position=np.mod(packing.x[particle], packing.box))


def check_length_scale(packing: Packing) -> None:
    """Refuse a packing whose mean radius lies outside LENGTH_SCALE: its moduli would be
    meaningless in double precision (the bound's comment says what was measured)."""
    low, high = LENGTH_SCALE
    mean = float(np.mean(packing.r))
    if not low <= mean <= high:
        raise InputError(packing.source, "r", f"a mean radius in [{low:g}, {high:g}] (the "
                         f"range where double precision resolves the stiffness of rotations "
                         f"beside translations; rescale x, r and box), got {mean:.3g}")
