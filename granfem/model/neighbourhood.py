"""Contact-hop neighbourhoods of Fig. 2: the sub-assembly sets of Section 3.1 (plain numpy/numba).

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

import numba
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


@numba.njit(cache=True)
def _bfs(indptr, indices, sources, order, capacity):
    """Breadth-first search to ``order`` hops from every source, in one pass: the inner
    nodes go to growing buffers (doubled when full). Returns (ptr, nodes, hops, n_outer)."""
    n = len(indptr) - 1
    stamp = np.full(n, -1, dtype=np.int64)
    dist = np.zeros(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    ptr = np.zeros(len(sources) + 1, dtype=np.int64)
    n_outer = np.zeros(len(sources), dtype=np.int64)
    nodes = np.empty(max(capacity, 1), dtype=np.int64)
    hops = np.empty(max(capacity, 1), dtype=np.int64)
    for i in range(len(sources)):
        p = sources[i]
        head, tail = 0, 1
        queue[0] = p
        stamp[p] = i
        dist[p] = 0
        inner, outer = 0, 0
        while head < tail:
            v = queue[head]
            head += 1
            if dist[v] >= order:
                outer += 1
                continue
            inner += 1
            for k in range(indptr[v], indptr[v + 1]):
                u = indices[k]
                if stamp[u] != i:
                    stamp[u] = i
                    dist[u] = dist[v] + 1
                    queue[tail] = u
                    tail += 1
        n_outer[i] = outer
        start = ptr[i]
        if start + inner > len(nodes):
            grown = max(2 * len(nodes), start + inner)
            nodes = np.concatenate((nodes, np.empty(grown - len(nodes), dtype=np.int64)))
            hops = np.concatenate((hops, np.empty(grown - len(hops), dtype=np.int64)))
        # BFS order: distances never decrease along the queue, so inner nodes lead
        for j in range(inner):
            nodes[start + j] = queue[j]
            hops[start + j] = dist[queue[j]]
        ptr[i + 1] = start + inner
    return ptr, nodes[:ptr[-1]], hops[:ptr[-1]], n_outer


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
    """N(p; m) inner sets (Fig. 2) of every node in ``sources`` for sub-assembly order m."""
    if int(order) < 1:
        raise ValueError(f"sub-assembly order must be >= 1, got {order}")
    sources = np.ascontiguousarray(sources, dtype=np.int64)
    capacity = len(sources) * (1 + 3 * int(order) * int(order))  # about N(p; m), Fig. 5
    ptr, nodes, hops, outer = _bfs(np.asarray(indptr, dtype=np.int64),
                                   np.asarray(indices, dtype=np.int64), sources, int(order),
                                   capacity)
    return HopSets(order=int(order), sources=sources, ptr=ptr, nodes=nodes, hops=hops,
                   n_outer=outer)
