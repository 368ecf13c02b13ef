"""The model's assembly of a contact network, distributed over MPI ranks (numpy, scipy and
mpi4py; no PETSc).

Particles are nodes with ``layout.d`` DOFs each (the network's dimension says which:
granfem.dimension; u_1, u_2, w in 2D with rotations, u_1, u_2 when k_t = 0), numbered
dof = d * node + k. Rank r owns a contiguous range of nodes (the network's nodes are in
Morton order, so that range is a compact region) and computes only the rows of the DOFs it
owns, with global indices, from the contacts that touch them.

The unknowns are the fluctuations (Eq. 10); an imposed displacement gradient alpha enters
as the load b = -sum_c T^cT K^c U^{alpha,c} of Eqs. 16-17 (the sign makes K u = b the
equilibrium condition: the generalised force on the nodes is b - K u). The matrix K here
is the full, singular one (its null space holds the rigid translations); the global
solver pins a particle on a copy, and the sub-assembly method extracts submatrices of it.

:class:`Assembly` holds the element rows, the loads, the owned ranges and the kinematics;
the PETSc adapter (granfem.solvers.petsc) hands its rows to a PETSc matrix for the global
solve, as dolfinx keeps ``fem/`` apart from ``fem/petsc.py``. Outside the adapter a
fluctuation field is a numpy array of the DOFs this rank owns
(``layout.dof_start:dof_end``); the other ranks' DOFs a rank needs are fetched here with
mpi4py (:class:`GhostExchange`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from mpi4py import MPI

from granfem.model.network import Network


@dataclass(frozen=True)
class ContactLaw:
    """Linear contact springs of Eq. 4 and the lever arm convention of Eq. 14."""

    kn: float
    kt: float
    lever_arm: str = "radius"
    prestress: bool = False  # geometric stiffness of the initial forces (model/prestress.py)

    @property
    def rotations(self) -> bool:
        """Particle rotations are modelled only where a tangential spring can turn them."""
        return self.kt > 0.0



class Layout:
    """Which rank owns which nodes and DOFs (``dofs_per_node`` of the network's dimension)."""

    def __init__(self, comm: MPI.Comm, n_nodes: int, dofs_per_node: int):
        self.comm, self.n_nodes, self.d = comm, n_nodes, dofs_per_node
        size, rank = comm.Get_size(), comm.Get_rank()
        bounds = [n_nodes * k // size for k in range(size + 1)]
        self.node_start, self.node_end = bounds[rank], bounds[rank + 1]
        self.dof_start, self.dof_end = self.d * self.node_start, self.d * self.node_end
        self.n_dofs = self.d * n_nodes

    @property
    def n_local_dofs(self) -> int:
        return self.dof_end - self.dof_start

    def owns(self, nodes: np.ndarray) -> np.ndarray:
        return (nodes >= self.node_start) & (nodes < self.node_end)

    def node_dofs(self, nodes: np.ndarray) -> np.ndarray:
        """Global DOFs of ``nodes``, shape (len(nodes), d)."""
        return self.d * np.asarray(nodes)[:, None] + np.arange(self.d)

    def owner(self, dofs: np.ndarray) -> np.ndarray:
        """The rank owning each global DOF."""
        size = self.comm.Get_size()
        bounds = np.array([self.n_nodes * k // size for k in range(size + 1)]) * self.d
        return np.searchsorted(bounds, dofs, side="right") - 1


class GhostExchange:
    """Fetches given global DOFs of a distributed field (owned-DOF arrays on every rank)
    from the ranks that own them, with mpi4py: the index lists are exchanged once, each
    :meth:`gather` is one Alltoallv of the values (plain copies)."""

    def __init__(self, layout: Layout, needed: np.ndarray):
        self.layout, self.comm = layout, layout.comm
        order = np.argsort(needed, kind="stable")
        self._order = order  # needed[order] is sorted, hence grouped by owner rank
        wanted = np.asarray(needed, dtype=np.int64)[order]
        size = self.comm.Get_size()
        self._recv_counts = np.bincount(layout.owner(wanted), minlength=size)
        if size == 1:
            self._send_index = wanted - layout.dof_start
            return
        self._send_counts = np.array(self.comm.alltoall(self._recv_counts.tolist()))
        asked = np.empty(int(self._send_counts.sum()), dtype=np.int64)
        self.comm.Alltoallv([wanted, self._recv_counts], [asked, self._send_counts])
        self._send_index = asked - layout.dof_start

    def gather(self, field: np.ndarray) -> np.ndarray:
        """The ``needed`` DOFs of ``field`` (this rank's owned DOFs), in the order given."""
        field = np.asarray(field, dtype=float)
        if field.shape != (self.layout.n_local_dofs,):
            raise ValueError(f"a field of this rank's {self.layout.n_local_dofs} DOFs, got "
                             f"shape {field.shape}")
        send = np.ascontiguousarray(field[self._send_index])
        if self.comm.Get_size() == 1:
            got = send
        else:
            got = np.empty(int(self._recv_counts.sum()))
            self.comm.Alltoallv([send, self._send_counts], [got, self._recv_counts])
        out = np.empty_like(got)
        out[self._order] = got
        return out


class Assembly:
    """K (Eqs. 14, 16 summed over every contact) as rows, and the affine loads, for one
    contact law: everything but the PETSc objects (granfem.solvers.petsc)."""

    def __init__(self, network: Network, law: ContactLaw, comm: MPI.Comm = MPI.COMM_WORLD):
        self.network, self.law, self.comm = network, law, comm
        self.dim = network.dim
        self.layout = Layout(comm, network.n_nodes, self.dim.dofs_per_node(law.rotations))
        lay = self.layout
        tail, head = network.contacts.T
        # contacts this rank computes forces of (its tail particles) ...
        self.owned = np.flatnonzero(lay.owns(tail))
        # ... and those touching its rows (for assembly)
        self.touching = np.flatnonzero(lay.owns(tail) | lay.owns(head))
        self.springs = self.dim.springs(law.kn, law.kt, law.rotations)
        self.arm = network.arms(law.lever_arm)
        self._b_touching = self.kinematics(self.touching)
        self._b_owned = self._b_touching[np.searchsorted(self.touching, self.owned)]
        self._touching_dofs = self.contact_dofs(self.touching)
        rows = self._touching_dofs.ravel()
        self._load_mine = (rows >= lay.dof_start) & (rows < lay.dof_end)
        self._load_rows = rows[self._load_mine] - lay.dof_start
        self._loads = {}
        self._ghosts = None
        self.prestress = None  # contact.prestress: granfem.model.prestress
        if law.prestress:
            from granfem.model.prestress import Prestress

            self.prestress = Prestress.build(network, law.kn, law.rotations)

    def stiffness_rows(self) -> sp.csr_matrix:
        """This rank's rows of the global stiffness matrix (sorted CSR, global columns),
        from the contacts touching them: what the PETSc adapter hands to its matrix."""
        lay = self.layout
        b, springs = self._with_prestress(self._b_touching, self.touching)
        return self._row_product(b, springs, self.touching, slice(lay.dof_start, lay.dof_end))

    # -- element algebra on a subset of contacts ---------------------------------------
    def kinematics(self, contacts: np.ndarray) -> np.ndarray:
        """B matrices (granfem.dimension.Dimension.kinematic_matrix) of ``contacts``."""
        nw = self.network
        return self.dim.kinematic_matrix(nw.normal[contacts], nw.tangent[contacts],
                                         self.arm[contacts], self.law.rotations)

    def affine_relative_displacement(self, alpha, contacts: np.ndarray) -> np.ndarray:
        nw = self.network
        return self.dim.affine_relative_displacement(
            alpha, nw.branch[contacts], nw.normal[contacts], nw.tangent[contacts],
            self.arm[contacts], self.law.rotations)

    def contact_dofs(self, contacts: np.ndarray) -> np.ndarray:
        """Global DOFs [tail dofs, head dofs] of each contact, shape (len, 2 ends x d)."""
        ends = self.network.contacts[contacts]
        return np.concatenate([self.layout.node_dofs(ends[:, 0]),
                               self.layout.node_dofs(ends[:, 1])], axis=1)

    # -- assembly --------------------------------------------------------------------
    def rows_and_loads(self, nodes: np.ndarray, alphas, average: bool = False):
        """The rows of K (Eqs. 14, 16; with ``average`` the K-bar of Eq. 22, Eq. 24's
        left-hand side) of the DOFs of ``nodes`` (sorted node numbers, any rank's), with
        global column numbers, and the affine loads (Eqs. 16-17, always the local
        stiffness: Eq. 23) of each ``alphas`` on them, shape (len(alphas), d len(nodes)),
        from the contacts that touch those nodes: no communication."""
        d = self.layout.d
        position = np.full(self.network.n_nodes, -1, dtype=np.int64)
        position[nodes] = np.arange(len(nodes))
        tail, head = self.network.contacts.T
        contacts = np.flatnonzero((position[tail] >= 0) | (position[head] >= 0))
        b = self.kinematics(contacts)
        if average:  # the paper's K-bar, with or without prestress (docs/prestress.md)
            lhs_b, lhs_springs = self.dim.average_kinematics(
                len(contacts), self.law.kn, self.law.kt, self.network.mean_radius,
                self.law.rotations)
        else:
            lhs_b, lhs_springs = self._with_prestress(b, contacts)
        rows = self._row_product(lhs_b, lhs_springs, contacts,
                                 self.layout.node_dofs(nodes).ravel())
        ends = position[self.network.contacts[contacts]]  # among ``nodes``, -1 outside
        slot = (ends[:, :, None] * d + np.arange(d)).reshape(ends.shape[0], ends.shape[1] * d)
        inside = np.repeat(ends >= 0, d, axis=1)
        loads = np.empty((len(alphas), len(nodes) * d))
        for k, alpha in enumerate(alphas):
            force = self._affine_force(alpha, contacts, b)
            loads[k] = np.bincount(slot[inside], weights=force[inside],
                                   minlength=len(nodes) * d)
        return rows, loads

    def _row_product(self, b, springs, contacts, row_dofs) -> sp.csr_matrix:
        """K = sum_c T^cT B^cT S B^c T^c as one sparse product: with B the (k M) x n_dofs
        matrix stacking the kinematic rows ``b`` (M, k, 2d) of ``contacts`` and
        S = diag(``springs``) repeated, the rows ``row_dofs`` of B^T S B, sorted CSR with
        global columns. ``contacts`` must hold every contact touching those rows."""
        m, k, width = b.shape
        dofs = self._touching_dofs if contacts is self.touching else self.contact_dofs(contacts)
        cols = np.broadcast_to(dofs[:, None, :], (m, k, width))
        big_b = sp.csr_matrix((b.reshape(-1), cols.reshape(-1),
                               np.arange(0, m * k * width + 1, width)),
                              shape=(m * k, self.layout.n_dofs))
        rows_bt = big_b.T.tocsr()[row_dofs]
        weights = np.broadcast_to(springs, (m, k)).ravel()  # (k,) or per contact (m, k)
        rows_bt.data *= weights[rows_bt.indices]
        rows = rows_bt @ big_b
        rows.sort_indices()
        return rows

    # -- prestress (contact.prestress: granfem.model.prestress) -------------------------
    def _with_prestress(self, b, contacts):
        """The kinematic rows and spring weights of ``contacts``, with the geometric rows of
        the initial forces appended when ``contact.prestress`` (weights then per contact)."""
        if self.prestress is None:
            return b, self.springs
        m = len(contacts)
        return (np.concatenate([b, self.prestress.rows[contacts]], axis=1),
                np.concatenate([np.broadcast_to(self.springs, (m, len(self.springs))),
                                self.prestress.weights[contacts]], axis=1))

    def _affine_force(self, alpha, contacts, b) -> np.ndarray:
        """-B^T S Delta^alpha per contact (M, 2d), with the geometric rows on the mean field
        when ``contact.prestress``."""
        force = -np.einsum("mki,k,mk->mi", b, self.springs,
                           self.affine_relative_displacement(alpha, contacts))
        if self.prestress is not None:
            force -= np.einsum("mki,mk,mk->mi", self.prestress.rows[contacts],
                               self.prestress.weights[contacts],
                               self.prestress.affine_rows(self.network, alpha, contacts))
        return force

    def prestress_terms(self, alpha, field: np.ndarray | None) -> tuple[np.ndarray, float]:
        """The geometric parts of the stress (Eq. 2) and of the energy density (Eq. 5) of a
        field with ``contact.prestress`` (granfem.model.prestress), summed over ranks."""
        d, u = self.layout.d, self.dim.translation
        translations = None
        if field is not None:
            w = self.gather_contact_dofs(field)
            translations = w[:, d:][:, u] - w[:, u]
        g = self.prestress.frame_displacement(self.network, alpha, self.owned, translations)
        sigma, energy = self.prestress.stress_energy(self.network, self.owned, g)
        area = self.network.area
        return (self.comm.allreduce(sigma, op=MPI.SUM) / area,
                self.comm.allreduce(energy, op=MPI.SUM) / area)

    def affine_load_array(self, alpha) -> np.ndarray:
        """The owned rows of the affine load b = -sum_c T^cT K^c U^{alpha,c}
        = -sum_c T^cT B^T S Delta^alpha (Eqs. 16-17); kept per alpha."""
        key = tuple(np.asarray(alpha, dtype=float).ravel())
        if key not in self._loads:
            force = self._affine_force(alpha, self.touching, self._b_touching)
            self._loads[key] = np.bincount(self._load_rows,
                                           weights=force.ravel()[self._load_mine],
                                           minlength=self.layout.n_local_dofs)
        return self._loads[key]

    # -- contact quantities from a fluctuation field ------------------------------------
    def gather_contact_dofs(self, field: np.ndarray) -> np.ndarray:
        """Fluctuation DOFs W (Eq. 12) of every owned contact, shape (len(owned), 2 ends x d)."""
        if self._ghosts is None:
            # the DOFs of the nodes the owned contacts touch, fetched from their owners
            ends = self.network.contacts[self.owned]
            nodes, inverse = np.unique(ends, return_inverse=True)
            needed = self.layout.node_dofs(nodes).ravel()
            slots = self.layout.node_dofs(inverse.reshape(ends.shape).ravel()).reshape(
                ends.shape[0], ends.shape[1] * self.layout.d)
            self._ghosts = (GhostExchange(self.layout, needed), slots)
        exchange, slots = self._ghosts
        return exchange.gather(field)[slots]

    def relative_displacement(self, alpha, field: np.ndarray | None) -> np.ndarray:
        """Delta = Delta^alpha + B W in contact coordinates for the owned contacts.

        ``field`` None is the mean field (all fluctuations zero, Eq. 11)."""
        delta = self.affine_relative_displacement(alpha, self.owned)
        if field is not None:
            delta = delta + np.einsum("mki,mi->mk", self._b_owned,
                                      self.gather_contact_dofs(field))
        return delta

    def largest_contact_term(self, alpha, field: np.ndarray) -> float:
        """max over owned contacts of k (|Delta^alpha| + |B| |W|): the size of the terms that
        cancel in a particle's resultant (for its round-off floor)."""
        terms = np.abs(self.affine_relative_displacement(alpha, self.owned))
        terms += np.einsum("mki,mi->mk", np.abs(self._b_owned),
                           np.abs(self.gather_contact_dofs(field)))
        return float(np.max(terms @ self.springs, initial=0.0))

    def destroy(self):
        """Nothing to release here (the PETSc adapter's objects are collective)."""
        self._ghosts = None
