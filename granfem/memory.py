"""Memory: the machine's, and what granfem's code paths need, calibrated on them.

A run, a read or a generation is refused, with a one-line error naming the file and the
key, when its estimate per rank exceeds the machine's memory per rank
(:func:`machine_memory`: the physical memory, ``os.sysconf``, or a lower cgroup limit,
divided among the ranks that share the machine). This module holds the costs and the
comparison; granfem.resources estimates a whole scene from its packing's header.

The costs are calibrated on the real code paths (``scripts/measure_memory.py``, the
peak resident memory of one rank by ``/usr/bin/time -v`` at 2,000, 8,000 and 32,000 disks:
``scripts/results/memory_calibration.jsonl``). They count *rows*, particles plus contacts
(N + M): the arrays of a packing and of its model are per particle (positions, radii,
DOFs) or per contact (pairs, images, forces, element matrices); the calibration packings
have M / N = 1.93 (Γ = 4.08 before filtering).

In 3D the global solve's cost is not linear: a sparse factor's fill grows with the
separators of a 3D network (n^(2/3) nodes against n^(1/2) in 2D), so it is a power law in
the DOFs D of the global system, c D^b, fitted on the real code path
(``scripts/bench_3d.py global``: ``scripts/results/bench_3d_global.jsonl``;
:data:`GLOBAL_FILL`).
The 2D cost stays the per-row one.

The estimate is a floor for a refusal, not a promise: a scene is refused when it surely
cannot fit; one that is accepted may still be tight when other programs use the memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from granfem.errors import InputError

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
# -- the global solve in 3D (scripts/bench_3d.py global: scripts/results/bench_3d_global.jsonl;
# one rank, MUMPS LDL^T with the default ordering, AMD; perturbed FCC lattices keeping 70 % of
# their contacts, z = 8.4): max RSS minus start-up and the network's rows, against the DOFs D
# of the global system, c D^b, fitted per DOFs per node (6 with rotations fill more than 3
# at equal D: fewer, denser nodes). Measured at kt = 0 (3 DOFs): 4,000 / 10,976 / 23,328
# spheres: 269 / 859 / 2,096 MB (fit within 5 %); kt/kn = 0.5 (6 DOFs): 2,048 / 4,000 /
# 6,912 / 10,976 spheres: 340 / 713 / 1,372 / 2,877 MB (within 6 %); 2D's 1,900 B per row
# would say 110-240 MB above start-up. The factor's entries grow as D^1.58 (AMD), so the
# law is a floor beyond the sizes fitted: 42,592 spheres at kt = 0 held 6.1 GB after 27 min,
# still factorising (the law: 5.1 GB). Jammed frictionless spheres (z = 6.1, the shipped
# packing tiled 1 and 2^3) fill less: 0.66-0.78 of the law.
GLOBAL_FILL = {(3, 3): (314.0, 1.41),  # (d, DOFs per node) -> (c bytes, b) of c D^b
               (3, 6): (304.0, 1.44)}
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


def patch_nodes(order: int, n_particles: int) -> int:
    """An upper estimate of N(p; m), the inner particles of an order-m patch."""
    return int(min(n_particles, 1 + PATCH_NODES_PER_ORDER2 * float(order) ** 2))


def global_solve_bytes(n: int, m: int, dim: int | None, global_dofs_per_node: int | None
                       ) -> float:
    """Bytes of the global solve over all ranks: ``GLOBAL_FILL``'s power law in the DOFs
    where the dimension ``dim`` and its nodes' DOFs have one (3D), else the per-row cost
    (2D)."""
    if (dim, global_dofs_per_node) in GLOBAL_FILL:
        coeff, exponent = GLOBAL_FILL[dim, global_dofs_per_node]
        return coeff * (float(n) * global_dofs_per_node) ** exponent
    return GLOBAL_BYTES_PER_ROW * (float(n) + float(m))


def estimate(n: int, m: int, methods, orders=(), exact: bool = False, ranks: int = 1,
             read_bytes: float | None = None, *, dofs_per_node: int, dim: int | None = None,
             global_dofs_per_node: int | None = None) -> Estimate:
    """Bytes per rank of a run on ``n`` particles and ``m`` contacts (after tiling) in
    dimension ``dim``, whose nodes have ``dofs_per_node`` DOFs with rotations and
    ``global_dofs_per_node`` in the global system (granfem.dimension)."""
    rows = float(n) + float(m)
    parts = {"start-up": BASE_BYTES,
             "packing and network": READ_BYTES_PER_ROW * rows if read_bytes is None
             else max(read_bytes, READ_BYTES_PER_ROW * rows)}
    if "global" in methods or exact:
        parts["global solve"] = global_solve_bytes(n, m, dim, global_dofs_per_node) / ranks
    if "subassembly" in methods and orders:
        worst = max(orders, key=lambda o: patch_nodes(o, n))
        k = patch_nodes(worst, n)
        parts[f"sub-assembly m = {worst}"] = (
            SUBASSEMBLY_BYTES_PER_ROW * rows / ranks
            + PATCH_NODE_BYTES * float(n) * k / ranks
            + PATCH_BUFFERS * 8.0 * (dofs_per_node * float(k)) ** 2)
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


def check_packing_read(header) -> None:
    """Refuse to read a granfem packing whose arrays alone cannot fit (one process)."""
    need = Estimate({"start-up": BASE_BYTES,
                     "packing": max(float(header.nbytes()),
                                    READ_BYTES_PER_ROW * (header.n_particles
                                                          + header.n_contacts))})
    refuse_if_too_big(need, 1, header.path, "file", f"reading {header.n_particles:,} "
                      f"particles and {header.n_contacts:,} contacts")


def check_generation(n: int, source="generate") -> None:
    """Refuse a DEM generation of ``n`` particles that cannot fit (one process)."""
    need = Estimate({"start-up": DEM_BASE_BYTES, "DEM": DEM_BYTES_PER_PARTICLE * float(n)})
    refuse_if_too_big(need, 1, source, "n", f"generating {n:,} particles")  # one process
