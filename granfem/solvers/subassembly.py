"""The sub-assembly (local neighbourhood) method of Section 3: one small solve per particle.

For a particle p and an order m, the inner particles (fewer than m contact hops from p,
granfem.model.neighbourhood) are solved for, the outer ones (exactly m hops) keep the mean
field, i.e. zero fluctuation (Section 3.1, Fig. 2). Every contact of an inner particle
lies inside the sub-assembly, so its system (Eq. 16) is the global stiffness matrix K
restricted to the inner DOFs, with the global affine load b restricted to the same rows:
zero outer fluctuations contribute nothing. Only p's fluctuation {u*, w*} is kept.

:func:`predict` runs four steps, each timed:

1. index sets: the hop sets of the nodes this rank owns (:func:`patch_sets`);
2. extraction: the rows of K over the union of the rank's patches (its owned nodes and an
   (m-1)-hop halo, some of them owned by the other rank) and the loads on the same DOFs,
   computed by the rank from the contacts that touch them (:class:`Union`; no PETSc);
3. patch solves: the C kernel of granfem.solvers.patches, every requested loading
   with one factorisation, OpenBLAS held to one thread (its threads made solves of ~100
   rows ~10x slower);
4. the report (granfem.solvers.subassembly_report): cheap counts always, condition numbers
   and the worst patch's eigenmode only with ``diagnostics``, deviations from the exact
   field only when it is given.

Singular sub-assemblies (``singular``): ``"filter"`` solves by Cholesky on the filtered
network (Section 4) and falls back to the pseudo-inverse for a patch that is not positive
definite (counted: ``fallback_pinv``); ``"pinv"`` (Section 5.4) takes the Moore-Penrose
pseudo-inverse of every patch, eigenvalues with |lambda| <= rcond max|lambda| discarded.
The load is orthogonal to exact null modes of a patch (b_I = -sum_c T^T B^T S Delta^alpha
and a null mode v has B_c v = 0 on every contact of the patch), so those get zero
fluctuation whatever the cut-off. A patch with no outer particle (the order covers the
whole connected component, in a small periodic box) is singular by the d rigid
translations and always solved by the pseudo-inverse, whose minimum-norm solution is then
the global solution (counted: ``floating``).

``stiffness = "average"`` (Eqs. 22-24): the left-hand side is assembled from the
orientation-averaged element matrix K-bar of Eq. 22 (R-bar the mean radius of the
non-rattlers) over the same contacts; the right-hand side stays the local affine load
(Eq. 23: averaging it would give zero).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from granfem.model.neighbourhood import HopSets, hop_sets
from granfem.solvers import subassembly_report as report
from granfem.solvers.patches import CSR_INDEX, RING_MIN, PatchMode, solve_patches
from granfem.solvers.threads import blas_threads

STIFFNESS = ("local", "average")
SINGULAR = ("filter", "pinv")
KERNELS = {"dense": PatchMode.CHOLESKY, "rings": PatchMode.RINGS}
DEFAULT_RCOND = 1e-10


@dataclass
class Prediction:
    """Approximate fluctuation field of one order and what it says about itself."""

    fields: dict          # loading -> owned-DOF array {u*, w*}, the layout of system.layout
    diagnostics: dict     # JSON-serialisable statistics (granfem.solvers.subassembly_report)
    point_data: dict = field(default_factory=dict)  # name -> array over the owned nodes
    wall_s: float = 0.0   # all of this order's work (max over ranks), the report included


@dataclass
class PatchSets:
    """A rank's patches: their hop sets and the union of their nodes."""

    hops: HopSets          # over the rank's owned nodes (the patch centres)
    union: np.ndarray      # the distinct nodes of all patches, sorted
    local_nodes: np.ndarray  # hops.nodes renumbered into union positions


def patch_sets(system, order: int) -> PatchSets:
    """Step 1: the inner sets (Fig. 2) of the order-``order`` patches of the owned nodes."""
    nw, lay = system.network, system.layout
    indptr, indices = nw.node_graph
    sources = np.arange(lay.node_start, lay.node_end, dtype=np.int64)
    hs = hop_sets(indptr, indices, sources, order)
    member = np.zeros(nw.n_nodes, dtype=bool)
    member[hs.nodes] = True
    union = np.flatnonzero(member)
    where = np.full(nw.n_nodes, -1, dtype=np.int64)
    where[union] = np.arange(len(union))
    return PatchSets(hops=hs, union=union, local_nodes=where[hs.nodes])


class Union:
    """Step 2: the union of a rank's patch DOFs as one sequential CSR matrix (rows and
    columns numbered by position in the union; a column outside it points at the sentinel
    node ``len(union_nodes)``) and the affine loads of ``alphas`` on the same rows.

    Every rank holds the whole network, so it computes the rows of its union (its owned
    nodes and a halo of other ranks' nodes) and their loads from the contacts that touch
    them (granfem.solvers.assembly.Assembly.rows_and_loads): no communication, and no PETSc
    matrix."""

    def __init__(self, system, union_nodes: np.ndarray, stiffness: str, alphas):
        d = system.layout.d
        rows, self.rhs = system.rows_and_loads(union_nodes, alphas,
                                               average=stiffness == "average")
        position = np.full(system.layout.n_dofs, len(union_nodes) * d, dtype=CSR_INDEX)
        position[(union_nodes[:, None] * d + np.arange(d)).ravel()] = np.arange(
            len(union_nodes) * d, dtype=CSR_INDEX)
        self.csr = (rows.indptr.astype(CSR_INDEX), position[rows.indices],
                    rows.data.astype(np.float64, copy=False))


def _check(stiffness, singular, rcond, kernel):
    if stiffness not in STIFFNESS:
        raise ValueError(f"stiffness must be one of {STIFFNESS}, got {stiffness!r}")
    if singular not in SINGULAR:
        raise ValueError(f"singular must be one of {SINGULAR}, got {singular!r}")
    if not rcond > 0.0:
        raise ValueError(f"rcond must be > 0, got {rcond!r}")
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {tuple(KERNELS)}, got {kernel!r}")


def predict(system, order: int, stiffness: str = "local", singular: str = "filter",
            rcond: float = DEFAULT_RCOND, loadings=("K", "G"), exact: dict | None = None,
            diagnostics: bool = False, kernel: str = "rings",
            ring_min: int = RING_MIN) -> Prediction:
    """The order-``order`` sub-assembly field {u*, w*} of every particle (Section 3).

    Collective over ``system.comm``. ``stiffness``: ``"local"`` (Eq. 16) or ``"average"``
    (Eqs. 22-24). ``singular``: ``"filter"`` or ``"pinv"`` (module docstring). ``loadings``:
    the loadings solved (one right-hand side each). ``exact``: loading -> exact fluctuation
    (owned-DOF array), for the deviation statistics. ``diagnostics``: also the condition
    number of every patch (one eigenvalue pass) and the worst patch's smallest eigenmode.

    The fields are the paper's {u*, w*}: each particle's value from its own sub-assembly,
    not shifted (a uniform translation changes no relative displacement). ``wall_s`` and
    ``diagnostics["timing"]`` count all the work, the report included."""
    _check(stiffness, singular, rcond, kernel)
    order = int(order)
    comm, lay = system.comm, system.layout
    loadings = tuple(loadings)
    timing = {}
    t_start = time.perf_counter()
    cpu_start = time.process_time()

    t = time.perf_counter()
    sets = patch_sets(system, order)
    timing["index_sets_s"] = time.perf_counter() - t

    t = time.perf_counter()
    alphas = system.dim.loadings
    part = Union(system, sets.union, stiffness, [alphas[name] for name in loadings])
    timing["extraction_s"] = time.perf_counter() - t

    t = time.perf_counter()
    hs = sets.hops
    n_patch = len(hs.sources)
    out = np.zeros((n_patch, len(loadings), lay.d))
    status = np.zeros(n_patch, dtype=np.int64)
    discarded = np.zeros(n_patch, dtype=np.int64)
    lam_max = np.full(n_patch, np.nan)
    lam_min = np.full(n_patch, np.nan)
    mode = PatchMode.PINV if singular == "pinv" else KERNELS[kernel]
    with blas_threads(1):
        solve_patches(hs.ptr, sets.local_nodes, hs.hops, hs.n_outer, lay.d, *part.csr, part.rhs,
                      int(mode), float(rcond), out, status, discarded, lam_max, lam_min,
                      int(ring_min))
    fields = {name: np.ascontiguousarray(out[:, k, :]).ravel()
              for k, name in enumerate(loadings)}
    timing["solve_s"] = time.perf_counter() - t

    t = time.perf_counter()
    diag, point_data = report.counts(system, order, sets, status, discarded, loadings,
                                     stiffness, singular, rcond)
    diag["fluctuation"] = report.fluctuation_shares(system, out, loadings)
    if exact:
        diag["deviation"] = report.deviations(system, out, loadings, exact,
                                              diag["fluctuation"], point_data)
    if diagnostics:
        report.conditioning(system, sets, part, mode, lam_max, lam_min, diag, point_data)
    timing["report_s"] = time.perf_counter() - t
    timing["cpu_s"] = time.process_time() - cpu_start
    timing["wall_s"] = time.perf_counter() - t_start
    diag["timing"] = {key: comm.allreduce(value, op=MPI.MAX) for key, value in timing.items()}
    return Prediction(fields=fields, diagnostics=diag, point_data=point_data,
                      wall_s=diag["timing"]["wall_s"])
