"""Contact-hop neighbourhoods of Fig. 2: the sub-assembly sets of Section 3.1.

For a particle p and an order m >= 1, a node is *inner* when it is fewer than m contact
hops from p (p itself is 0 hops away) and *outer* when it is exactly m hops away. Inner
nodes are solved for, outer nodes keep the mean field (zero fluctuation), all others are
ignored. N(p; m) is the number of inner particles (Fig. 5 counts the particles whose
displacements and rotations are computed; the unknowns are d N(p; m)).

Hops are counted on the graph of the network's nodes: a particle is one node whichever
periodic image path reaches it, and two contacts joining the same pair of nodes (through
different images, in tiny boxes) are one edge of that graph.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


def adjacency(n_nodes: int, contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR (indptr, indices) of the symmetric node graph: unique neighbours, no self-loops."""
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    p, q = contacts[:, 0], contacts[:, 1]
    keep = p != q
    rows = np.concatenate([p[keep], q[keep]])
    cols = np.concatenate([q[keep], p[keep]])
    graph = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)),
                          shape=(n_nodes, n_nodes))
    graph.sum_duplicates()
    graph.sort_indices()
    return graph.indptr.astype(np.int64), graph.indices.astype(np.int64)


@dataclass
class HopSets:
    """Inner node sets of the order-m sub-assemblies of ``sources``, concatenated (CSR).

    ``nodes[ptr[i]:ptr[i+1]]`` are the inner nodes of source i in breadth-first order
    (the source first), ``hops`` their hop distance (0 .. m-1), ``n_outer[i]`` the number
    of its outer nodes (0: the sub-assembly covers the source's whole connected component,
    so nothing holds it in place)."""

    order: int
    sources: np.ndarray
    ptr: np.ndarray
    nodes: np.ndarray
    hops: np.ndarray
    n_outer: np.ndarray

    @property
    def n_inner(self) -> np.ndarray:
        """N(p; m) of every source."""
        return np.diff(self.ptr)

    def members(self, i: int) -> np.ndarray:
        return self.nodes[self.ptr[i]:self.ptr[i + 1]]


def hop_sets(indptr: np.ndarray, indices: np.ndarray, sources, order: int) -> HopSets:
    """N(p; m) inner sets (Fig. 2) of every node in ``sources`` for sub-assembly order m:
    one breadth-first search per source (granfem.native: C), into buffers sized for about
    N(p; m) (Fig. 5) and searched again, exactly sized, if that was too little."""
    from granfem import native

    if int(order) < 1:
        raise ValueError(f"sub-assembly order must be >= 1, got {order}")
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    indptr = np.ascontiguousarray(indptr, dtype=np.int64)
    indices = np.ascontiguousarray(indices, dtype=np.int64)
    capacity = len(sources) * (1 + 3 * int(order) * int(order))
    ptr = np.zeros(len(sources) + 1, dtype=np.int64)
    outer = np.zeros(len(sources), dtype=np.int64)
    while True:
        nodes = np.empty(max(capacity, 1), dtype=np.int64)
        hops = np.empty(max(capacity, 1), dtype=np.int64)
        total = native.library().hop_sets(len(indptr) - 1, indptr, indices, len(sources),
                                          sources, int(order), capacity, ptr, nodes, hops,
                                          outer)
        if total <= capacity:
            return HopSets(order=int(order), sources=sources, ptr=ptr, nodes=nodes[:total],
                           hops=hops[:total], n_outer=outer)
        capacity = int(total)
