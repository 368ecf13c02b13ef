"""The memory a scene needs, estimated before anything is read or built (granfem.memory's
costs against the machine's memory), and the sub-assembly orders worth computing on a
network.

The estimate comes from the packing's *header* (the shapes of its arrays,
:func:`granfem.packing.io.read_header`; a LAMMPS dump's atom count; a text file's size; a
generation's ``n``), the tiling, the methods and the orders: nothing is read or allocated
first.
"""

from __future__ import annotations

import math
from pathlib import Path

from granfem.dimension import PLANE, dimension
from granfem.errors import InputError
from granfem.memory import (
    CONTACTS_PER_PARTICLE,
    TEXT_BYTES_FACTOR,
    Estimate,
    check_generation,
    estimate,
    patch_nodes,
    refuse_if_too_big,
)


def max_dofs_per_node(d: int) -> int:
    """The DOFs of a node with rotations (k_t > 0) in dimension ``d``: the patch buffers'
    size (granfem.dimension)."""
    return dimension(d).dofs_per_node(rotations=True)


def ranks_on_machine(comm) -> int:
    """How many ranks of ``comm`` share this machine's memory (collective)."""
    from mpi4py import MPI

    local = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        return local.Get_size()
    finally:
        local.Free()


def packing_size(scene: dict) -> tuple[int, int, str, float | None, int]:
    """(N, M, source, bytes the read takes or None, dimension) of the scene's packing, from
    its header alone; M is an upper estimate where the file has no contacts (detected
    later)."""
    pk = scene["packing"]
    if pk["generate"] is not None:
        n = int(pk["generate"]["n"])
        return n, int(CONTACTS_PER_PARTICLE * n), "packing.generate", None, PLANE
    path = Path(pk["file"])
    if path.suffix.lower() in (".h5", ".hdf5", ".npz"):
        from granfem.packing.io import read_header

        header = read_header(path)
        return (header.n_particles, header.n_contacts, str(path), float(header.nbytes()),
                header.dim)
    if not path.is_file():  # the reader says what is wrong with it
        return 0, 0, str(path), None, PLANE
    size = path.stat().st_size
    n = announced_atoms(path)
    if n is None:  # 'x y r' text: a line per disk (counted in pieces, nothing kept)
        n = count_lines(path)
    read = TEXT_BYTES_FACTOR * size
    if pk["contacts_file"] and Path(pk["contacts_file"]).is_file():
        read += TEXT_BYTES_FACTOR * Path(pk["contacts_file"]).stat().st_size
    return n, int(CONTACTS_PER_PARTICLE * n), str(path), read, PLANE


def count_lines(path: Path, piece: int = 1 << 24) -> int:
    """The number of lines of a text file, read in pieces of ``piece`` bytes."""
    lines = 0
    with open(path, "rb") as f:
        while block := f.read(piece):
            lines += block.count(b"\n")
    return lines


def announced_atoms(path: Path, head_bytes: int = 4096) -> int | None:
    """The atom count a LAMMPS dump announces in its first frame (None if it has none)."""
    try:
        with open(path, "rb") as f:
            lines = f.read(head_bytes).decode("utf-8", errors="replace").splitlines()
    except OSError:
        return None
    for i, line in enumerate(lines[:-1]):
        if line.lstrip("\ufeff").startswith("ITEM: NUMBER OF ATOMS"):
            try:
                return int(lines[i + 1].split()[0])
            except (IndexError, ValueError):
                return None
    return None


def check_scene(scene: dict, ranks: int = 1, source="scene") -> Estimate:
    """Refuse a scene that cannot fit in memory, from the packing's header, the tiling, the
    methods and the orders (before anything is read or built); returns the estimate."""
    n, m, where, read_bytes, d = packing_size(scene)
    copies = math.prod(scene["packing"]["tile"])
    n, m = n * copies, m * copies
    an = scene["analysis"]
    orders = an["orders"] if "subassembly" in an["methods"] else []
    if orders and n and max(orders) >= n:
        raise InputError(source, "analysis.orders", f"orders below the number of particles "
                         f"({n:,}: no two particles are that many contact hops apart), got "
                         f"{max(orders)}")
    if scene["packing"]["generate"] is not None:  # the DEM runs first (rank 0, or LAMMPS)
        check_generation(n // copies, source="packing.generate")
    rotations = any(kt > 0 for kt in scene["contact"]["kt_over_kn"])
    need = estimate(n, m, an["methods"], orders, an["compare_exact"], ranks,
                    None if read_bytes is None else read_bytes * copies,
                    dofs_per_node=max_dofs_per_node(d), dim=d,
                    global_dofs_per_node=dimension(d).dofs_per_node(rotations=rotations))
    tile = scene["packing"]["tile"]
    tiled = f" tiled {' x '.join(map(str, tile))}" if copies != 1 else ""
    key = "packing.tile" if copies != 1 else (
        "packing.generate.n" if scene["packing"]["generate"] is not None else "packing.file")
    refuse_if_too_big(need, ranks, where, key, f"{n:,} particles and about {m:,} "
                      f"contacts{tiled}")
    return need


# -- the orders worth computing ----------------------------------------------------------

def hop_diameter_bounds(indptr, indices) -> tuple[int, int]:
    """(lower, upper) bounds of the largest hop distance between two nodes of the largest
    connected component: a double sweep (eccentricity of the node farthest from a start,
    a lower bound) and twice the eccentricity of the middle of that path (an upper bound).
    Four breadth-first searches."""
    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n = len(indptr) - 1
    graph = sp.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    start = int(np.argmax(label == np.bincount(label).argmax()))

    def distances(source):
        order, pred = breadth_first_order(graph, source, directed=False)
        dist = np.full(n, -1, dtype=np.int64)
        dist[source] = 0
        for node in order[1:]:  # BFS order: a predecessor comes before its node
            dist[node] = dist[pred[node]] + 1
        return dist, pred

    dist, _ = distances(start)
    far = int(np.argmax(dist))
    dist, pred = distances(far)
    other = int(np.argmax(dist))
    lower = int(dist[other])
    path = [other]
    while path[-1] != far:
        path.append(int(pred[path[-1]]))
    middle = path[len(path) // 2]
    upper = 2 * int(distances(middle)[0].max())
    return lower, max(lower, upper)


def check_orders(network, orders, source="scene") -> list[str]:
    """Refuse sub-assembly orders beyond which the patches are the whole connected network:
    m greater than the hop eccentricity D0 of a double sweep (a lower bound of the hop
    diameter D; from m = D + 1 on every patch is the whole network and the method repeats
    the global solve once per particle; on a periodic packing the eccentricities of all
    particles are within a few hops of D0). Returns log lines with the work of each order
    (an estimate: N(p; m) <= 1 + 3.2 m^2 inner particles per patch)."""
    from granfem.model.neighbourhood import adjacency

    indptr, indices = adjacency(network.n_nodes, network.contacts)
    lower, upper = hop_diameter_bounds(indptr, indices)
    n = network.n_nodes
    pointless = [o for o in orders if o > lower]
    if pointless:
        raise InputError(source, "analysis.orders", f"orders up to the network's hop "
                         f"eccentricity {lower} (its hop diameter is between {lower} and "
                         f"{upper}): beyond it the patches are the whole connected network "
                         f"and the method repeats the global solve once per particle; got "
                         f"{pointless}")
    lines = []
    for order in orders:
        k = patch_nodes(order, n)
        flops = n * (network.dim.dofs_per_node(rotations=True) * k) ** 3 / 3.0
        lines.append(f"sub-assembly m = {order}: up to {k:,} inner particles per patch, at "
                     f"most {flops / 1e9:.3g} Gflop of dense patch factorisations")
    return lines
