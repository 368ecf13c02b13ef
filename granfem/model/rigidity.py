"""Exact counts of the floppy modes of a periodic contact network: pebble games (2D, any N)
and the numerical rank of the kinematic matrix (any d, small N).

The global system of granfem (Eqs. 14-16 over the whole assembly) is the stiffness of a
periodic framework on a *fixed* torus: the unknowns are periodic fluctuations, the box does
not deform with them. Its null space holds the two rigid translations and the floppy modes
(mechanisms); ``floppy_modes = dofs - 2 - rank``, where ``rank`` is the rank of the
compatibility (rigidity) matrix, one row per constraint. For a network in *generic* position
that rank is a property of the graph alone and is counted here exactly with integers.

Central forces (k_t = 0): a bar framework. Each contact is one constraint n . (u^q - u^p) = 0
on 2 DOF per particle. A subnetwork's motions that strain no bar include its rigid motions:
2 translations and, if the subnetwork is *balanced* (its lift to the plane is a set of
disjoint finite clusters: every cycle closes without winding round the torus, i.e. the sum
of the periodic images ``gain`` along every cycle is zero), also its rotation; a subnetwork
that winds round the torus cannot rotate (a rotation is not periodic). Hence the generic
count on the fixed torus (Ross, Discrete Comput. Geom. 2015): a set F of contacts is
independent iff every nonempty F' in F has

    |F'| <= 2 |V(F')| - 3   if F' is balanced,      |F'| <= 2 |V(F')| - 2   otherwise.

Without periodicity this is Laman's count, decided by the (2,3) pebble game (Jacobs &
Thorpe 1995); the balanced/unbalanced distinction is what the periodic box adds.

Tangential springs (k_t > 0): each particle has 3 DOF (u_1, u_2, w) and each contact gives
2 constraints: Delta_n = 0 and Delta_t = t . (u^q - u^p) - a^p w^p - a^q w^q = 0 (Eq. 3 in
the element's B, granfem.model.element). With the lever arms at the contact point c
(``lever_arm = "contact_point"``, a^p + a^q = |l|) these two rows say that the material
points of p and q at c move together: a *pin* joining two rigid bodies. Two bodies pinned at
a point are, infinitesimally, joined by two bars through that point, so the network is a
body-bar framework with every contact doubled; its trivial motions are again 2 translations
plus, for a balanced part, a rotation. The generic count is Tay's body-bar count with the
same periodic refinement: each contact is two parallel edges, and F is independent iff

    |F'| <= 3 |V(F')| - 3   if F' is balanced,      |F'| <= 3 |V(F')| - 2   otherwise.

With the paper's lever arms (a^p = R^p, a^q = R^q, Eq. 14, the default) the two constraint
lines of a contact are the pin's shifted apart by the overlap delta = R^p + R^q - |l|: a
rigid rotation of a pair strains the tangential spring by theta delta (element.py). The pin
count then counts the modes that are floppy up to that: modes whose stiffness is of order
k_t (delta / R)^2 (about 1e-7 k_t in the shipped packings), which the radius model stiffens
slightly. It is exact for ``contact_point`` and for touching disks (delta = 0).

Generic position is an assumption about the geometry: special positions (collinear
two-contact particles of a frictionless packing, a perfect lattice) can have more floppy
modes than the count. The count is tested against dense null spaces in tests/test_rigidity.py.

Algorithm: the (k, l) pebble game of Lee & Streinu (Discrete Math. 2008) with k = 2 (bars)
or 3 (bodies) pebbles per vertex and l = 2 (the unbalanced count, which every set obeys),
extended for the balanced count. An edge e = (u, v) joins the independent set I if

1. l + 1 = 3 pebbles can be gathered on u and v (I + e obeys the unbalanced count), and
2. either a 4th pebble can be gathered (no set holding u, v has |I[T]| >= k|T| - 3, so no
   balanced violation is possible), or, where that search fails, the set R of vertices it
   reached (the smallest T holding u, v with |I[T]| = k|T| - 3, which spans a connected
   subgraph) is unbalanced or e closes it with a winding cycle. Why R is enough: a balanced
   violating F' holds e and a balanced B of k|T| - 3 edges of I on T = V(F'), T contains R,
   and B together with I[R] has at most k|T| - 2 edges, so B[R] has at least k|R| - 4; with
   k|R| - 4 the set T would have k|T| - 2 edges of I and step 1 would have failed, so
   B[R] = I[R], which is then balanced and e-consistent.

Balance of R is checked by giving every vertex of I[R] a potential phi in Z^2 along a
spanning tree (phi(q) = phi(p) + gain) and testing every other edge and e against it.

In 3D no pebble game decides bar (k_t = 0) rigidity, and the 2D proof for pinned bodies
does not carry over either (Dimension.pebble_game). There the count is the numerical rank
of the kinematic (compatibility) matrix B itself, the element's rows of every contact
(Dimension.kinematic_matrix) with the network's real geometry, so it needs no genericity
assumption: floppy_modes = dofs - d - rank(B), the d periodic translations being the
trivial null space (a rotation is not periodic). The rank is that of the singular values
of B (dense, columns scaled to unit norm, which leaves the rank unchanged and puts
translations and rotations in one unit): a singular value below ZERO_SINGULAR_VALUE of the
largest is a zero (round-off leaves them near 1e-15; near-mechanisms of the test networks
sit at 1e-5 and above), and the result carries the largest zero and the smallest non-zero
one so that a caller sees the gap. (The Gram matrix B^T B would be 3x cheaper, but squares
them: its floor, 1e-8 in singular values, then hides genuine near-mechanisms, measured at
9e-6 on a diluted FCC network.) A dense SVD costs O(m n min(m, n)) time and m n doubles:
it runs up to RANK_DOFS_LIMIT on the smaller side (1,000 spheres with rotations, 2,000
without; docs/filtering_3d.md has the measured times) and refuses beyond.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numba
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from granfem.dimension import dimension

# the trivial motions l of a subnetwork: its translations if it winds round the torus, also
# its rotations if it is finite (balanced): Dimension.translations and .rigid_motions
UNBALANCED, INCONSISTENT, CONSISTENT = 0, 1, 2  # the balance of R and of R + e (_balance)


@dataclass(frozen=True)
class RigidityCount:
    """What the count says about one network and contact model."""

    pebbles_per_vertex: int   # k: 2 (bars, k_t = 0) or 3 (pinned bodies, k_t > 0)
    edges_per_contact: int    # 1 (bars) or 2 (a pin)
    dofs: int                 # k * particles
    constraints: int          # edges_per_contact * contacts
    rank: int                 # independent constraints (generic)
    floppy_modes: int         # dofs - 2 - rank: mechanisms, the 2 translations excluded
    self_stresses: int        # constraints - rank: redundant constraints
    maxwell_floppy_modes: int  # max(0, dofs - 2 - constraints), a lower bound

    def as_dict(self) -> dict:
        return dict(self.__dict__)


# -- the pebble game (numba) ---------------------------------------------------------------
@numba.njit(cache=True)
def _search(start, peb, out, other, stamp, mark, reach, n_reach, parent, stack):
    """Breadth-first search along out-edges from ``start`` for the nearest unmarked vertex
    holding a free pebble; marks every vertex it visits (appending it to ``reach``). On
    success the path is reversed, which moves that pebble to ``start``. Returns (found,
    n_reach). (Breadth-first: the nearest pebble, found after visiting only a ball around
    ``start``; a depth-first search wanders off and visits far more.)"""
    k = out.shape[1]
    head, tail = 0, 1
    stack[0] = start
    found = -1
    while head < tail and found < 0:
        x = stack[head]
        head += 1
        for s in range(k):
            e = out[x, s]
            if e < 0:
                continue
            y = other[e, 0] if other[e, 1] == x else other[e, 1]
            if mark[y] == stamp:
                continue
            mark[y] = stamp
            reach[n_reach] = y
            n_reach += 1
            parent[y] = e
            if peb[y] > 0:
                found = y
                break
            stack[tail] = y
            tail += 1
    if found < 0:
        return False, n_reach
    # reverse the path start -> ... -> found: each edge is now covered by its other end
    y = found
    peb[y] -= 1
    while y != start:
        e = parent[y]
        x = other[e, 0] if other[e, 1] == y else other[e, 1]
        for s in range(k):  # move e from x's out-slots to y's
            if out[x, s] == e:
                out[x, s] = -1
                break
        for s in range(k):
            if out[y, s] < 0:
                out[y, s] = e
                break
        y = x
    peb[start] += 1
    return True, n_reach


@numba.njit(cache=True)
def _gather(u, v, peb, out, other, stamp, mark, reach, parent, stack):
    """Bring one more free pebble onto u or v (their own pebbles stay). Returns (found,
    number of vertices reached): on failure reach[:n] is the set R the search could reach."""
    mark[u] = stamp
    mark[v] = stamp
    reach[0], reach[1] = u, v
    n = 2
    k = out.shape[1]
    if peb[u] < k:
        found, n = _search(u, peb, out, other, stamp, mark, reach, n, parent, stack)
        if found:
            return True, n
    if peb[v] < k:
        found, n = _search(v, peb, out, other, stamp, mark, reach, n, parent, stack)
        if found:
            return True, n
    return False, n


@numba.njit(cache=True)
def _balance(u, v, gain_uv, reach, n, out, other, gains, local, phi, queue):
    """Balance of I[R] (the out-edges of the vertices reach[:n], which all end in R) and of
    I[R] + (u, v, gain_uv): a potential phi along a breadth-first tree from u (phi(q) =
    phi(p) + gain on every edge p -> q, phi[local[x]] for x in R), every edge checked.
    Returns UNBALANCED, INCONSISTENT (I[R] balanced, the edge winds) or CONSISTENT."""
    k = out.shape[1]
    for i in range(n):
        local[reach[i]] = i
    m = 0
    for i in range(n):
        for s in range(k):
            if out[reach[i], s] >= 0:
                m += 1
    # undirected adjacency (CSR over local indices) of the m edges of I[R]
    start = np.zeros(n + 1, dtype=np.int64)
    eid = np.empty(m, dtype=np.int64)
    j = 0
    for i in range(n):
        for s in range(k):
            e = out[reach[i], s]
            if e >= 0:
                eid[j] = e
                start[local[other[e, 0]] + 1] += 1
                start[local[other[e, 1]] + 1] += 1
                j += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    adj = np.empty(2 * m, dtype=np.int64)
    for j in range(m):
        for c in range(2):
            a = local[other[eid[j], c]]
            adj[fill[a]] = eid[j]
            fill[a] += 1
    seen = np.zeros(n, dtype=np.bool_)
    lu = local[u]
    phi[lu, :] = 0
    seen[lu] = True
    head, tail = 0, 1
    queue[0] = lu
    while head < tail:
        a = queue[head]
        head += 1
        for z in range(start[a], start[a + 1]):
            e = adj[z]
            p, q = local[other[e, 0]], local[other[e, 1]]
            b, sign = (q, 1) if p == a else (p, -1)
            if not seen[b]:
                seen[b] = True
                for axis in range(gains.shape[1]):
                    phi[b, axis] = phi[a, axis] + sign * gains[e, axis]
                queue[tail] = b
                tail += 1
            elif not _closes(phi, a, b, sign, gains[e]):
                return UNBALANCED  # a cycle of I[R] winds round the torus
    lv = local[v]
    if seen[lv] and _closes(phi, lu, lv, 1, gain_uv):
        return CONSISTENT
    return INCONSISTENT


@numba.njit(cache=True)
def _closes(phi, a, b, sign, gain):
    """phi(b) = phi(a) + sign * gain in every periodic direction: the edge a -> b closes
    its cycle without winding round the torus."""
    for axis in range(gain.shape[0]):
        if phi[b, axis] != phi[a, axis] + sign * gain[axis]:
            return False
    return True


@numba.njit(cache=True)
def _find(root, x):
    """Union-find root of x, with path halving."""
    while root[x] != x:
        root[x] = root[root[x]]
        x = root[x]
    return x


@numba.njit(cache=True)
def _merge(root, members, n):
    """One union-find set of members[:n] and every set they touch."""
    r0 = _find(root, members[0])
    for i in range(1, n):
        ri = _find(root, members[i])
        if ri != r0:
            root[ri] = r0


@numba.njit(cache=True)
def _pebble_game(n_vertices, ends, gains, k, trivial, independent, pairs):
    """Play the game over the edges in order; independent[e] is set for accepted edges.
    ``ends`` (m, 2) vertex pairs (tail p, head q), ``gains`` (m, 2) periodic images of q.
    ``pairs``: edges 2i and 2i + 1 are accepted together or not at all (the first is taken
    back if the second is dependent; no records are kept then, as a set recorded tight with
    the first edge would not stay so). ``trivial``: (l unbalanced, l balanced), the rigid
    motions of a winding and of a finite subnetwork. Returns the rank."""
    peb = np.full(n_vertices, k, dtype=np.int64)
    out = np.full((n_vertices, k), -1, dtype=np.int64)
    mark = np.full(n_vertices, -1, dtype=np.int64)
    reach = np.empty(n_vertices, dtype=np.int64)
    parent = np.empty(n_vertices, dtype=np.int64)
    stack = np.empty(n_vertices + 1, dtype=np.int64)
    local = np.empty(n_vertices, dtype=np.int64)
    phi = np.zeros((n_vertices, gains.shape[1]), dtype=np.int64)
    queue = np.empty(n_vertices, dtype=np.int64)
    # Two records of sets found by failed searches, so that later edges inside them need no
    # search (the searches are what costs; an edge set only grows, so a record stays true):
    # - tight: sets T with |I[T]| = k|T| - 2, in a union-find (sets sharing a vertex: their
    #   union is one too); an edge inside one is dependent;
    # - balanced blocks: a balanced T with |I[T]| = k|T| - 3, its id on its vertices (a later
    #   block overwrites) with the potentials phi; an edge inside one consistent with them
    #   closes a balanced violation, so it is dependent (an inconsistent one is searched).
    root = np.arange(n_vertices)
    block = np.full(n_vertices, -1, dtype=np.int64)
    blocks = np.zeros(1, dtype=np.int64)  # the last block id given
    potential = np.zeros((n_vertices, gains.shape[1]), dtype=np.int64)
    stamp = 0
    rank = 0
    record = not pairs
    for e in range(len(ends)):
        u, v = ends[e, 0], ends[e, 1]
        second = pairs and e % 2 == 1
        if second and not independent[e - 1]:
            continue  # the pair's first edge was dependent
        accepted = _insert(e, u, v, k, trivial, gains, peb, out, ends, mark, reach, parent,
                           stack, local, phi, queue, root, block, blocks, potential, record,
                           stamp)
        stamp = accepted[1]
        if accepted[0]:
            independent[e] = True
            rank += 1
        elif second:  # take the first edge back: its pebble returns to its tail
            for x in (ends[e - 1, 0], ends[e - 1, 1]):
                for s in range(k):
                    if out[x, s] == e - 1:
                        out[x, s] = -1
                        peb[x] += 1
            independent[e - 1] = False
            rank -= 1
    return rank


@numba.njit(cache=True)
def _insert(e, u, v, k, trivial, gains, peb, out, ends, mark, reach, parent, stack, local,
            phi, queue, root, block, blocks, potential, record, stamp):
    """Try edge e = (u, v): (accepted, stamp). Steps 1 and 2 of the module docstring, with
    the records of tight sets and balanced blocks (read always, written if ``record``)."""
    if _find(root, u) == _find(root, v):
        return False, stamp  # both ends in one (k, 2)-tight set
    unbalanced_l, balanced_l = trivial
    if block[u] >= 0 and block[u] == block[v] and _closes(potential, u, v, 1, gains[e]):
        return False, stamp  # closes a balanced block without winding
    # 1. l + 1 pebbles on u, v: the unbalanced count holds with e
    while peb[u] + peb[v] < unbalanced_l + 1:
        stamp += 1
        found, n = _gather(u, v, peb, out, ends, stamp, mark, reach, parent, stack)
        if not found:
            if record:
                _merge(root, reach, n)  # reach[:n] is (k, 2)-tight
            return False, stamp
    # 2. a fourth pebble (no balanced count at stake), or else the balance of R + e
    if peb[u] + peb[v] < balanced_l + 1:
        stamp += 1
        found, n = _gather(u, v, peb, out, ends, stamp, mark, reach, parent, stack)
        if not found:
            state = _balance(u, v, gains[e], reach, n, out, ends, gains, local, phi, queue)
            if state == CONSISTENT:  # dependent; R is a balanced block
                if record:
                    blocks[0] += 1
                    for i in range(n):
                        block[reach[i]] = blocks[0]
                        potential[reach[i], :] = phi[i, :]
                return False, stamp
            if record:
                _merge(root, reach, n)  # independent, and R + e is (k, 2)-tight
    # accept: a free pebble of u (or v) covers e
    x = u if peb[u] > 0 else v
    peb[x] -= 1
    for s in range(k):
        if out[x, s] < 0:
            out[x, s] = e
            break
    return True, stamp


def pebble_game(n_vertices: int, ends, gains, pebbles_per_vertex: int,
                pairs: bool = False) -> np.ndarray:
    """Independent edges of a periodic gain graph under the fixed-torus count (module
    docstring): a bool mask over the edges, ``k = pebbles_per_vertex`` (the translations of
    a node for bars, all its DOFs for bodies: granfem.dimension). ``ends`` (m, 2) are
    vertex pairs (no loops), ``gains`` (m, d) the integer periodic image of the head (branch
    vector l = X^q + gain * box - X^p); d must be one whose generic count the pebble game
    decides (Dimension.pebble_game). Its sum is the rank. ``pairs``: edges 2i, 2i + 1 (a
    contact's two constraints) join together or not at all (greedy; slower, for building
    networks)."""
    ends = np.ascontiguousarray(ends, dtype=np.int64).reshape(-1, 2)
    gains = np.ascontiguousarray(gains, dtype=np.int64)
    if gains.ndim != 2 or len(gains) != len(ends):
        raise ValueError(f"{len(ends)} edges need gains of shape ({len(ends)}, d), got "
                         f"{gains.shape}")
    dim = dimension(gains.shape[1])
    if not dim.pebble_game:
        raise ValueError(f"no pebble game decides the generic rigidity in d = {dim.d}")
    if np.any(ends[:, 0] == ends[:, 1]):
        raise ValueError("the pebble game here takes no loops (a particle touching itself)")
    if len(ends) and (ends.min() < 0 or ends.max() >= n_vertices):
        raise ValueError("edge ends out of range")
    allowed = (dim.dofs_per_node(False), dim.dofs_per_node(True))
    if pebbles_per_vertex not in allowed:
        raise ValueError(f"pebbles_per_vertex must be one of {allowed}, got "
                         f"{pebbles_per_vertex}")
    independent = np.zeros(len(ends), dtype=np.bool_)
    if pairs and len(ends) % 2:
        raise ValueError("pairs needs an even number of edges")
    trivial = (dim.translations, dim.rigid_motions)
    _pebble_game(int(n_vertices), ends, gains, int(pebbles_per_vertex), trivial, independent,
                 bool(pairs))
    return independent


def periodic_gains(network) -> np.ndarray:
    """Integer image of each contact's head in the node positions (wrapped into the box):
    l = X^q + gain * box - X^p, for the network of granfem.model.network."""
    p, q = network.contacts.T
    box = np.asarray(network.packing.box, dtype=float)
    offset = (network.branch - (network.position[q] - network.position[p])) / box
    gains = np.rint(offset).astype(np.int64)
    if np.any(np.abs(offset - gains) > 1e-6):
        raise ValueError("branch vectors are not node differences plus whole periods")
    return gains


def count(network, rotations: bool) -> RigidityCount:
    """The exact generic count of a network: bars (``rotations`` False: k_t = 0, a node's
    translations, one constraint per contact) or pinned bodies (True: k_t > 0, all its
    DOFs, the constraints of a contact's B rows: granfem.dimension)."""
    dim = network.dim
    k, per = dim.dofs_per_node(rotations), dim.constraints_per_contact(rotations)
    # a random order (seeded: the count does not depend on it, the time does): rigid regions
    # then form late and at once, and most later edges fall inside a recorded tight set; in
    # the file's order or a spatial sweep they grow by accretion, each new particle costing a
    # search over the whole region (5x slower at 50,000 disks, measured)
    order = np.random.default_rng(0).permutation(network.n_contacts)
    ends = np.repeat(network.contacts[order], per, axis=0)
    gains = np.repeat(periodic_gains(network)[order], per, axis=0)
    rank = int(pebble_game(network.n_nodes, ends, gains, k).sum())
    dofs, constraints = k * network.n_nodes, per * network.n_contacts
    pinned = dim.translations  # the rigid translations of the periodic assembly
    return RigidityCount(pebbles_per_vertex=k, edges_per_contact=per, dofs=dofs,
                         constraints=constraints, rank=rank, floppy_modes=dofs - pinned - rank,
                         self_stresses=constraints - rank,
                         maxwell_floppy_modes=max(0, dofs - pinned - constraints))


_COUNTS: dict = {}  # (contacts and gains digest, rotations) -> RigidityCount, per process


def floppy_modes_exact(network, rotations: bool) -> int | None:
    """The ``floppy_modes_exact`` column of a study, computed once per network and contact
    model in a process: count(network, rotations).floppy_modes where a pebble game decides
    the dimension (50,000 disks: 0.1-14 s for bars, 11-23 s for bodies on the shipped
    packings, one core), else rank_count(network, rotations).floppy_modes up to
    RANK_DOFS_LIMIT (DOFs or constraints, the fewer), and None (not counted) beyond."""
    dim = network.dim
    game = dim.pebble_game
    if not game and min(dim.dofs_per_node(rotations) * network.n_nodes,
                        dim.constraints_per_contact(rotations) * network.n_contacts
                        ) > RANK_DOFS_LIMIT:
        return None
    parts = [np.ascontiguousarray(network.contacts), periodic_gains(network)]
    if not game:  # the rank depends on the geometry too
        parts += [np.ascontiguousarray(network.branch), np.ascontiguousarray(network.radius)]
    digest = hashlib.sha1(b"".join(a.tobytes() for a in parts)).hexdigest()
    key = (digest, network.n_nodes, bool(rotations))
    if key not in _COUNTS:
        _COUNTS[key] = count(network, rotations) if game else rank_count(network, rotations)
    return _COUNTS[key].floppy_modes


# -- the numerical rank of the kinematic matrix (any d, small N) ----------------------------
RANK_DOFS_LIMIT = 6_000      # the largest smaller side of B that rank_count takes (dense:
                             # m n doubles, 0.9 GB for 18,000 x 6,000; docs/filtering_3d.md)
ZERO_SINGULAR_VALUE = 1e-10  # singular value / the largest counted as zero


@dataclass(frozen=True)
class RankCount:
    """The floppy modes of a network (or of its free part, the rest held) by the rank."""

    dofs: int                  # free DOFs
    constraints: int           # rows of B acting on them
    rank: int                  # numerical rank of B
    trivial: int               # the d periodic translations (0 when some node is held)
    floppy_modes: int          # dofs - trivial - rank
    self_stresses: int         # constraints - rank
    maxwell_floppy_modes: int  # max(0, dofs - trivial - constraints), a lower bound
    largest_zero: float        # the largest singular value counted as zero, over the largest
    smallest_nonzero: float    # the smallest counted as non-zero, over the largest

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def compatibility_matrix(n_nodes: int, contacts, b) -> sp.csr_matrix:
    """The kinematic matrix of a network: contact c's rows b[c] (Delta_local = B W, shape
    (rows, 2 width): the DOFs of its tail p, then of its head q) placed in the columns of p
    and q. Shape (M rows, n_nodes width)."""
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    b = np.asarray(b, dtype=float)
    m, rows, two_width = b.shape
    width = two_width // 2
    local = np.arange(width)
    cols = np.concatenate([contacts[:, :1] * width + local, contacts[:, 1:] * width + local],
                          axis=1)  # (M, 2 width)
    row = np.arange(m * rows).reshape(m, rows)
    return sp.csr_matrix((b.ravel(), (np.repeat(row, two_width, axis=1).ravel(),
                                      np.tile(cols, (1, rows)).ravel())),
                         shape=(m * rows, n_nodes * width))


def numerical_count(n_nodes: int, contacts, b, dim, held=None,
                    limit: int = RANK_DOFS_LIMIT) -> RankCount:
    """Floppy modes by the numerical rank of the kinematic matrix (module docstring) of the
    contacts ``contacts`` with the element rows ``b`` (Dimension.kinematic_matrix) in the
    dimension ``dim``. ``held``: a bool mask of nodes held fixed (their DOFs removed; the
    count is then that of the others' mechanisms whatever the held ones do, and no motion
    is trivial). A matrix whose smaller side (free DOFs or their constraints) exceeds
    ``limit`` is refused (ValueError)."""
    c = compatibility_matrix(n_nodes, contacts, b)
    c.eliminate_zeros()
    width = c.shape[1] // max(n_nodes, 1)
    free = np.ones(n_nodes, dtype=bool) if held is None else ~np.asarray(held, dtype=bool)
    c = c[:, np.repeat(free, width)]
    c = c[np.flatnonzero(np.diff(c.indptr) > 0)]  # rows acting on the free DOFs
    dofs, constraints = c.shape[1], c.shape[0]
    if min(dofs, constraints) > limit:
        raise ValueError(f"the rank count is dense: {dofs} DOFs and {constraints} "
                         f"constraints exceed its limit of {limit} (RANK_DOFS_LIMIT; the "
                         f"pebble game counts 2D networks of any size)")
    trivial = dim.translations if held is None or not np.any(held) else 0
    norm = np.sqrt(np.asarray(c.multiply(c).sum(axis=0))).ravel()
    c = c @ sp.diags(np.where(norm > 0, 1.0 / np.where(norm > 0, norm, 1.0), 0.0))
    sigma = np.zeros(0)
    if min(dofs, constraints):
        dense = c.toarray()
        try:
            sigma = scipy.linalg.svd(dense, compute_uv=False, check_finite=False)
        except np.linalg.LinAlgError:  # gesdd did not converge: the slower, surer gesvd
            sigma = scipy.linalg.svd(dense, compute_uv=False, lapack_driver="gesvd")
    top = sigma.max() if len(sigma) and sigma.max() > 0 else 1.0
    sigma = sigma / top
    zero = sigma <= ZERO_SINGULAR_VALUE
    rank = int(np.sum(~zero))
    return RankCount(dofs=dofs, constraints=constraints, rank=rank, trivial=trivial,
                     floppy_modes=dofs - trivial - rank, self_stresses=constraints - rank,
                     maxwell_floppy_modes=max(0, dofs - trivial - constraints),
                     largest_zero=float(sigma[zero].max()) if zero.any() else 0.0,
                     smallest_nonzero=float(sigma[~zero].min()) if rank else 0.0)


def rank_count(network, rotations: bool, lever_arm: str = "contact_point", held=None,
               limit: int = RANK_DOFS_LIMIT) -> RankCount:
    """numerical_count of a network (granfem.model.network) with the rows of its element
    (Dimension.kinematic_matrix) and ``lever_arm``: ``contact_point`` (default) makes a
    contact a pin, the model the 2D pebble game counts; ``radius`` (the paper's) is the
    null space of the global matrix itself."""
    b = network.dim.kinematic_matrix(network.normal, network.tangent, network.arms(lever_arm),
                                     rotations)
    return numerical_count(network.n_nodes, network.contacts, b, network.dim, held=held,
                           limit=limit)
