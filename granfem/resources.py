"""The memory a scene needs, estimated before anything is read or built, against the
machine's; and the sub-assembly orders worth computing on a network.

A scene is refused, in a second and with a one-line error naming the file and the key,
when its estimate per rank exceeds the machine's memory per rank (:func:`machine_memory`:
the physical memory, ``os.sysconf``, or a lower cgroup limit, divided among the ranks
that share the machine). The estimate comes from the packing's *header* (the shapes of
its arrays, :func:`granfem.packing.io.read_header`; a LAMMPS dump's atom count; a text
file's size; a generation's ``n``), the tiling, the methods and the orders: nothing is
read or allocated first.

The costs are calibrated on the real code paths (``scripts/measure_memory.py``, the
peak resident memory of one rank by ``/usr/bin/time -v`` at 2,000, 8,000 and 32,000 disks:
``scripts/results/memory_calibration.jsonl``). They count *rows*, particles plus contacts
(N + M): the arrays of a packing and of its model are per particle (positions, radii,
DOFs) or per contact (pairs, images, forces, element matrices); the calibration packings
have M / N = 1.93 (Γ = 4.08 before filtering).

The estimate is a floor for a refusal, not a promise: a scene is refused when it surely
cannot fit; one that is accepted may still be tight when other programs use the memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from granfem.errors import InputError

DOFS_PER_NODE = 3  # u1, u2 and the rotation of a disk (the 2D model's node)

# -- calibration (scripts/measure_memory.py; one rank, G408_N2000 tiled 1x1, 2x2, 4x4) -----
# max RSS in MB at 2,000 / 8,000 / 32,000 disks (5,856 / 23,424 / 93,696 rows N + M):
#   uniform strain only 107.6 / 109.4 / 118.4: 128 bytes per row above the start-up;
#   global solve (K, G) 122.3 / 156.9 / 299.1: 1.97 and 2.02 kB per row (linear to 3 %);
#   sub-assembly m = 2: 114.1 / 130.2 / 193.0 (914 B per row), m = 4: 115.3 / 134.5 / 210.4
#   (1,080 B per row): 13.5 B more per particle per added patch node (the hop sets'
#   2 int64 per node: 16 B), the rest the system's rows, the union CSR and the loads.
BASE_BYTES = 105e6                # the interpreter, numpy, scipy, mpi4py, petsc4py loaded
READ_BYTES_PER_ROW = 130.0        # read, validate, tile, filter, network: on every rank
GLOBAL_BYTES_PER_ROW = 1900.0     # the global system, MUMPS's factor and the solves
SUBASSEMBLY_BYTES_PER_ROW = 700.0  # the system's rows, the union CSR, the loads, the fields
PATCH_NODE_BYTES = 16.0           # each inner node of each owned patch's hop set (2 int64)
PATCH_NODES_PER_ORDER2 = 3.2      # max N(p; m) over a packing <= 1 + 3.2 m^2 (measured on the
                                  # 2,000-disk G353, G408, G429 at m = 2-12: up to 3.08 m^2)
PATCH_BUFFERS = 3                 # the patch kernel's dense buffers of (d N(p; m))^2 doubles
# a LAMMPS dump read with contact detection (scripts/measure_memory.py text: memory_text.jsonl):
# max RSS 161.2 MB at 8,000 disks (0.48 MB file), 271.1 MB at 200,000 (12.5 MB): 9.1 bytes
# per file byte, the lines, the parsed table, the packing and the detected contacts
TEXT_BYTES_FACTOR = 9.0
CONTACTS_PER_PARTICLE = 3.0       # M <= 3 N for disks (Γ <= 6) where M is not yet known
# the numba DEM compressing a gas (scripts/measure_memory.py dem: memory_dem.jsonl): max RSS
# 161.4 MB at 20,000 disks, 202.4 MB at 200,000: 228 B per disk (state and Verlet list);
# the pressure search keeps two more saved states: three times that
DEM_BASE_BYTES = 160e6            # the interpreter, numpy and numba's compiled kernels
DEM_BYTES_PER_PARTICLE = 700.0


@dataclass
class Estimate:
    """Bytes per rank, by part."""

    parts: dict = field(default_factory=dict)

    @property
    def total(self) -> float:
        return float(sum(self.parts.values()))

    def text(self) -> str:
        shown = ", ".join(f"{k} {_gb(v)}" for k, v in self.parts.items() if v >= 0.05e9)
        return f"about {_gb(self.total)} per rank" + (f" ({shown})" if shown else "")


def _gb(nbytes: float) -> str:
    return f"{nbytes / 1e9:.3g} GB"


def machine_memory() -> tuple[float, str]:
    """(bytes, where the figure comes from): the physical memory, or a lower cgroup limit."""
    physical = float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    best, what = physical, "physical memory"
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            limit = float(Path(path).read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        if 0 < limit < best:
            best, what = limit, f"the cgroup limit ({path})"
    return best, what


def ranks_on_machine(comm) -> int:
    """How many ranks of ``comm`` share this machine's memory (collective)."""
    from mpi4py import MPI

    local = comm.Split_type(MPI.COMM_TYPE_SHARED)
    try:
        return local.Get_size()
    finally:
        local.Free()


def patch_nodes(order: int, n_particles: int) -> int:
    """An upper estimate of N(p; m), the inner particles of an order-m patch."""
    return int(min(n_particles, 1 + PATCH_NODES_PER_ORDER2 * float(order) ** 2))


def estimate(n: int, m: int, methods, orders=(), exact: bool = False, ranks: int = 1,
             read_bytes: float | None = None) -> Estimate:
    """Bytes per rank of a run on ``n`` particles and ``m`` contacts (after tiling)."""
    rows = float(n) + float(m)
    parts = {"start-up": BASE_BYTES,
             "packing and network": READ_BYTES_PER_ROW * rows if read_bytes is None
             else max(read_bytes, READ_BYTES_PER_ROW * rows)}
    if "global" in methods or exact:
        parts["global solve"] = GLOBAL_BYTES_PER_ROW * rows / ranks
    if "subassembly" in methods and orders:
        worst = max(orders, key=lambda o: patch_nodes(o, n))
        k = patch_nodes(worst, n)
        parts[f"sub-assembly m = {worst}"] = (
            SUBASSEMBLY_BYTES_PER_ROW * rows / ranks
            + PATCH_NODE_BYTES * float(n) * k / ranks
            + PATCH_BUFFERS * 8.0 * (DOFS_PER_NODE * float(k)) ** 2)
    return Estimate(parts)


def refuse_if_too_big(need: Estimate, ranks: int, source, key: str, what: str):
    """InputError naming ``source`` and ``key`` when ``need`` exceeds the memory per rank."""
    have, where = machine_memory()
    per_rank = have / max(ranks, 1)
    if need.total > per_rank:
        raise InputError(source, key, f"a size that fits in memory: {what} needs "
                         f"{need.text()}, the machine has {_gb(per_rank)} per rank "
                         f"({_gb(have)} of {where} over {ranks} rank(s) here); use a smaller "
                         f"packing, tile, order or method, or more machines")


# -- the packing's size from its header ------------------------------------------------------

def check_packing_read(header) -> None:
    """Refuse to read a granfem packing whose arrays alone cannot fit (one process)."""
    need = Estimate({"start-up": BASE_BYTES,
                     "packing": max(float(header.nbytes()),
                                    READ_BYTES_PER_ROW * (header.n_particles
                                                          + header.n_contacts))})
    refuse_if_too_big(need, 1, header.path, "file", f"reading {header.n_particles:,} "
                      f"particles and {header.n_contacts:,} contacts")


def packing_size(scene: dict) -> tuple[int, int, str, float | None]:
    """(N, M, source, bytes the read takes or None) of the scene's packing, from its header
    alone; M is an upper estimate where the file has no contacts (detected later)."""
    pk = scene["packing"]
    if pk["generate"] is not None:
        n = int(pk["generate"]["n"])
        return n, int(CONTACTS_PER_PARTICLE * n), "packing.generate", None
    path = Path(pk["file"])
    if path.suffix.lower() in (".h5", ".hdf5", ".npz"):
        from granfem.packing.io import read_header

        header = read_header(path)
        return header.n_particles, header.n_contacts, str(path), float(header.nbytes())
    if not path.is_file():  # the reader says what is wrong with it
        return 0, 0, str(path), None
    size = path.stat().st_size
    n = announced_atoms(path)
    if n is None:  # 'x y r' text: a line per disk (counted in pieces, nothing kept)
        n = count_lines(path)
    read = TEXT_BYTES_FACTOR * size
    if pk["contacts_file"] and Path(pk["contacts_file"]).is_file():
        read += TEXT_BYTES_FACTOR * Path(pk["contacts_file"]).stat().st_size
    return n, int(CONTACTS_PER_PARTICLE * n), str(path), read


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
    n, m, where, read_bytes = packing_size(scene)
    kx, ky = scene["packing"]["tile"]
    n, m = n * kx * ky, m * kx * ky
    an = scene["analysis"]
    orders = an["orders"] if "subassembly" in an["methods"] else []
    if orders and n and max(orders) >= n:
        raise InputError(source, "analysis.orders", f"orders below the number of particles "
                         f"({n:,}: no two particles are that many contact hops apart), got "
                         f"{max(orders)}")
    if scene["packing"]["generate"] is not None:  # the DEM runs first (rank 0, or LAMMPS)
        check_generation(n // (kx * ky), source="packing.generate")
    need = estimate(n, m, an["methods"], orders, an["compare_exact"], ranks,
                    None if read_bytes is None else read_bytes * kx * ky)
    tiled = f" tiled {kx} x {ky}" if (kx, ky) != (1, 1) else ""
    key = "packing.tile" if (kx, ky) != (1, 1) else (
        "packing.generate.n" if scene["packing"]["generate"] is not None else "packing.file")
    refuse_if_too_big(need, ranks, where, key, f"{n:,} particles and about {m:,} "
                      f"contacts{tiled}")
    return need


def check_generation(n: int, source="generate") -> None:
    """Refuse a DEM generation of ``n`` particles that cannot fit (one process)."""
    need = Estimate({"start-up": DEM_BASE_BYTES, "DEM": DEM_BYTES_PER_PARTICLE * float(n)})
    refuse_if_too_big(need, 1, source, "n", f"generating {n:,} particles")  # one process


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
        flops = n * (DOFS_PER_NODE * k) ** 3 / 3.0
        lines.append(f"sub-assembly m = {order}: up to {k:,} inner particles per patch, at "
                     f"most {flops / 1e9:.3g} Gflop of dense patch factorisations")
    return lines
