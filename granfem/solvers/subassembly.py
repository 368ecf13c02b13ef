"""The sub-assembly (local neighbourhood) method of Section 3: one small solve per particle.

For a particle p and an order m, the inner particles (fewer than m contact hops from p,
granfem.model.neighbourhood) are solved for, the outer ones (exactly m hops) keep the mean
field, i.e. zero fluctuation (Section 3.1, Fig. 2). Every contact of an inner particle
lies inside the sub-assembly, so its system (Eq. 16) is the global stiffness matrix K
restricted to the inner DOFs, with the global affine load b restricted to the same rows:
zero outer fluctuations contribute nothing. Only p's fluctuation {u*, w*} is kept.

Design (measured, see scripts/bench_subassembly.py):

- Each rank solves the sub-assemblies of the nodes it owns. It extracts ONE index-set
  submatrix of the distributed K (``Mat.createSubMatrices``) over the union of the inner
  DOFs of its patches (its owned nodes and an (m-1)-hop halo, some of them owned by the
  other rank), and scatters b to the same DOFs. A rank with no nodes takes part in the
  collective calls with empty index sets.
- A numba kernel loops over the patches: it gathers the dense patch matrix from that
  sequential CSR matrix and factorises it with LAPACK ``dpotrf`` (Cholesky: the patch
  matrix is a principal submatrix of the symmetric positive semi-definite K; called
  through numba's own LAPACK binding so that the kernel is cached on disk), solving all
  loadings with that one factor. The patch is laid out in reverse breadth-first order
  (outermost inner ring first, p last), which makes its matrix block tridiagonal by rings
  (a contact joins particles at most one hop apart). Patches of fewer than ``RING_MIN``
  DOFs get a dense Cholesky and two triangular sweeps (the back substitution only over
  p's last d rows); larger ones are eliminated ring by ring (block Cholesky without the
  zero blocks: ``_ring_solve``), which leaves p's d x d Schur complement system and no
  back substitution at all: 2-2.5x faster from m = 6 on, slower for small patches
  (measured on the G408 packing tiled 2x2). Per-patch Python calls into PETSc or numpy
  cost more than the solves at these sizes; numpy's stacked ``linalg.solve`` was no
  faster than the dense kernel and needs padding (``scripts/bench_subassembly.py
  kernels``). OpenBLAS is held to one thread during the kernel: its threads made solves
  of ~100 rows ~10x slower here.

Singular sub-assemblies (``singular``):

- ``"filter"``: a plain Cholesky solve; the caller filtered the network (Section 4). A
  patch whose Cholesky fails (a floppy patch: K restricted to it is singular) falls back to
  the pseudo-inverse below and is counted in the diagnostics (``fallback_pinv``).
- ``"pinv"`` (Section 5.4): the Moore-Penrose pseudo-inverse of every patch matrix from
  its eigen-decomposition A = V diag(lambda) V^T (A is symmetric, so its singular values
  are |lambda|): eigenvalues with |lambda| <= rcond * max |lambda| are discarded
  (``rcond`` relative to the largest singular value, as ``numpy.linalg.pinv``). The load
  is orthogonal to exact null modes of a patch (b_I = -sum_c T^T B^T S Delta^alpha and a
  null mode v has B_c v = 0 on every contact of the patch), so exact null modes get zero
  fluctuation whatever the cut-off; the cut-off decides only about near-null modes.
- A patch with no outer particle (the order covers the whole connected component, in a
  small periodic box) is held by nothing: its matrix is singular by the two rigid
  translations. It is always solved with the pseudo-inverse, whose minimum-norm solution
  has zero mean translation, i.e. it is then the global solution (counted: ``floating``).

``stiffness = "average"`` (Eqs. 22-24): the left-hand side is assembled from the
orientation-averaged element matrix K-bar of Eq. 22 (R-bar the mean radius of the
non-rattlers) over the same contacts; the right-hand side stays the local affine load
(Eq. 23: averaging it would give zero).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numba
import numpy as np
from mpi4py import MPI
from numba.core import types
from numba.np.linalg import ensure_lapack
from petsc4py import PETSc

from granfem.model.element import average_element_matrix
from granfem.model.neighbourhood import adjacency, hop_sets
from granfem.moduli import LOADINGS
from granfem.solvers.threads import blas_threads

STIFFNESS = ("local", "average")
KERNELS = {"dense": 0, "rings": 3}  # the Cholesky of singular="filter"
RING_MIN = 96  # DOFs from which elimination by rings beats dense Cholesky (measured)
SINGULAR = ("filter", "pinv")
DEFAULT_RCOND = 1e-10
ILL_CONDITIONED = 1e8

# patch status codes
OK, FALLBACK, FLOATING, PINV = 0, 1, 2, 3


@dataclass
class Prediction:
    """Approximate fluctuation field of one order and what it says about itself."""

    fields: dict          # loading -> PETSc Vec {u*, w*}, the layout of system.matrix
    diagnostics: dict     # JSON-serialisable statistics (see predict)
    point_data: dict = field(default_factory=dict)  # name -> array over the owned nodes
    wall_s: float = 0.0   # this order's own time (max over ranks), without diagnostics


# -- LAPACK dpotrf through numba's own binding (cacheable, unlike a ctypes pointer) -----
ensure_lapack()
_potrf = types.ExternalFunction("numba_xxpotrf", types.intc(
    types.char, types.char, types.intp, types.CPointer(types.float64), types.intp))
_KIND_D, _UPLO_L = 100, 76  # 'd', 'L' (Fortran): A = U^T U with U upper in C order


# -- the patch kernel --------------------------------------------------------------------
@numba.njit(cache=True)
def _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b):
    """Dense patch matrix a (n x n) and loads b (nl x n) from the union CSR matrix.

    The patch's nodes are placed in reverse breadth-first order: the centre p (the first
    of ``nodes[s:s+k]``) takes the LAST d rows, so that after a Cholesky factorisation
    A = U^T U only the last d rows of the back substitution are needed."""
    a[:, :] = 0.0
    for j in range(k):
        where[nodes[s + j]] = k - 1 - j
    for j in range(k):
        jpos = k - 1 - j
        for c in range(d):
            row = nodes[s + j] * d + c
            for z in range(a_ptr[row], a_ptr[row + 1]):
                col = a_idx[z]
                jj = where[col // d]
                if jj >= 0:
                    a[jpos * d + c, jj * d + col % d] = a_val[z]
            for load in range(rhs.shape[0]):
                b[load, jpos * d + c] = rhs[load, row]
    for j in range(k):
        where[nodes[s + j]] = -1


@numba.njit(cache=True)
def _pinv_centre(a, b, d, rcond, out_i):
    """x_p = (V diag(1/lambda) V^T b)[-d:] over |lambda| > rcond max|lambda|; returns
    (number discarded, max lambda, min lambda)."""
    w, v = np.linalg.eigh(a)
    n = len(w)
    top = max(abs(w[0]), abs(w[-1]))
    cut = rcond * top
    discarded = 0
    for j in range(len(w)):
        if abs(w[j]) <= cut:
            discarded += 1
            continue
        for load in range(b.shape[0]):
            proj = 0.0
            for r in range(len(w)):
                proj += v[r, j] * b[load, r]
            proj /= w[j]
            for c in range(d):
                out_i[load, c] += v[n - d + c, j] * proj
    return discarded, w[-1], w[0]


@numba.njit(cache=True)
def _solve_patches(ptr, nodes, hops, n_outer, d, a_ptr, a_idx, a_val, rhs, mode, rcond,
                   out, status, discarded, lam_max, lam_min, ring_min=0):
    """Solve every patch. mode 0: dense Cholesky, 3: Cholesky by rings for patches of at
    least ``ring_min`` DOFs, dense below (both with the pinv fallback), 1: pinv, 2:
    eigenvalues only.

    nodes are union-local node indices (patch i: nodes[ptr[i]:ptr[i+1]], centre first);
    rhs (nl, n_union_dofs); out (n_patches, nl, d) the centre's fluctuations."""
    n_union = rhs.shape[1] // d
    where = np.full(n_union, -1, dtype=np.int64)
    kmax = 0
    for i in range(len(ptr) - 1):
        kmax = max(kmax, ptr[i + 1] - ptr[i])
    nmax = kmax * d
    nl = rhs.shape[0]
    abuf = np.empty(nmax * nmax)
    bbuf = np.empty(nl * nmax)
    bounds = np.empty(kmax + 1, dtype=np.int64)
    for i in range(len(ptr) - 1):
        s = ptr[i]
        k = ptr[i + 1] - s
        n = k * d
        a = abuf[:n * n].reshape((n, n))
        b = bbuf[:nl * n].reshape((nl, n))
        _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b)
        out[i, :, :] = 0.0
        if mode == 2:
            w = np.linalg.eigvalsh(a)
            lam_max[i], lam_min[i] = w[-1], w[0]
            continue
        if mode == 1 or n_outer[i] == 0:
            discarded[i], lam_max[i], lam_min[i] = _pinv_centre(a, b, d, rcond, out[i])
            status[i] = PINV if n_outer[i] > 0 else FLOATING
            continue
        if mode == 3 and n >= ring_min:
            # ring blocks in the reversed breadth-first order: outermost inner ring first
            nb = 0
            bounds[0] = 0
            for pos in range(1, k):
                if hops[s + k - 1 - pos] != hops[s + k - pos]:
                    nb += 1
                    bounds[nb] = pos * d
            nb += 1
            bounds[nb] = n
            failed = _ring_solve(a, b, bounds[:nb + 1], d, out[i]) != 0
        else:
            failed = _potrf(_KIND_D, _UPLO_L, n, a.ctypes, n) != 0
            if not failed:
                _centre_solve(a, b, d, out[i])
        if failed:  # not positive definite: a floppy patch
            out[i, :, :] = 0.0
            _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b)
            discarded[i], lam_max[i], lam_min[i] = _pinv_centre(a, b, d, rcond, out[i])
            status[i] = FALLBACK
            continue
        status[i] = OK


@numba.njit(cache=True, fastmath=True)
def _ring_solve(a, b, bounds, d, out_i):
    """Block Cholesky elimination of a block-tridiagonal patch, outer ring first.

    In reversed breadth-first order a ring couples only to its two neighbouring rings, so
    the factor of the patch matrix has no fill outside the ring blocks: eliminating ring
    by ring (S = U^T U of the ring block, W = U^-T A_(ring, next), next -= W^T W, and the
    same on the loads) does the useful part of the dense factorisation only, and leaves
    the centre's d x d Schur complement system, solved last (no back substitution). Returns
    0, or 1 if a block is not positive definite."""
    nb = len(bounds) - 1
    nl = b.shape[0]
    for blk in range(nb):
        r0, r1 = bounds[blk], bounds[blk + 1]
        nk = r1 - r0
        sblk = np.ascontiguousarray(a[r0:r1, r0:r1])
        if _potrf(_KIND_D, _UPLO_L, nk, sblk.ctypes, nk) != 0:
            return 1
        # y = U^-T b_k for every load (U: upper triangle of sblk)
        for load in range(nl):
            for ii in range(nk):
                b[load, r0 + ii] /= sblk[ii, ii]
                yi = b[load, r0 + ii]
                for jj in range(ii + 1, nk):
                    b[load, r0 + jj] -= sblk[ii, jj] * yi
        if blk == nb - 1:  # the centre: back substitution U x = y
            for load in range(nl):
                for ii in range(nk - 1, -1, -1):
                    acc = b[load, r0 + ii]
                    for jj in range(ii + 1, nk):
                        acc -= sblk[ii, jj] * b[load, r0 + jj]
                    b[load, r0 + ii] = acc / sblk[ii, ii]
                for c in range(d):
                    out_i[load, c] = b[load, r1 - d + c]
            return 0
        c0, c1 = r1, bounds[blk + 2]
        nn = c1 - c0
        w = np.ascontiguousarray(a[r0:r1, c0:c1])
        for ii in range(nk):  # W = U^-T A_(k, k+1), by rows of U
            inv = 1.0 / sblk[ii, ii]
            for jj in range(nn):
                w[ii, jj] *= inv
            for ll in range(ii + 1, nk):
                f = sblk[ii, ll]
                if f != 0.0:
                    for jj in range(nn):
                        w[ll, jj] -= f * w[ii, jj]
        a[c0:c1, c0:c1] -= np.dot(w.T, w)
        for load in range(nl):
            y = np.ascontiguousarray(b[load, r0:r1])
            b[load, c0:c1] -= np.dot(w.T, y)
    return 0


@numba.njit(cache=True, fastmath=True)
def _centre_solve(u, b, d, out_i):
    """The last d unknowns of U^T U x = b for every row of b (U: upper triangle of u).

    Forward sweep U^T y = b over all rows, back substitution U x = y over the last d
    rows only (they involve only the last d unknowns)."""
    n = u.shape[0]
    for load in range(b.shape[0]):
        y = b[load]
        for i in range(n):
            y[i] /= u[i, i]
            yi = y[i]
            for j in range(i + 1, n):
                y[j] -= u[i, j] * yi
        for i in range(n - 1, n - d - 1, -1):
            acc = y[i]
            for j in range(i + 1, n):
                acc -= u[i, j] * y[j]
            y[i] = acc / u[i, i]
        for c in range(d):
            out_i[load, c] = y[n - d + c]


@numba.njit(cache=True)
def _patch_matrix(ptr, nodes, d, a_ptr, a_idx, a_val, n_union, i):
    """The dense matrix of one patch (for the eigenmode of the worst one)."""
    s = ptr[i]
    k = ptr[i + 1] - s
    a = np.empty((k * d, k * d))
    b = np.empty((1, k * d))
    where = np.full(n_union, -1, dtype=np.int64)
    rhs = np.zeros((1, n_union * d))
    _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b)
    return a


def load_kernels() -> float:
    """Load (or, the first time on a machine, compile) the numba kernels on tiny inputs.

    A once-per-process cost (about 0.2-0.7 s from numba's on-disk cache, several seconds
    when compiling): call it before timing ``predict``. Returns the seconds it took."""
    t = time.perf_counter()
    ptr = np.array([0, 1], dtype=np.int64)
    one = np.zeros(1, dtype=np.int64)
    hop_sets(np.array([0, 1, 2], dtype=np.int64), np.array([1, 0], dtype=np.int64), [0], 1)
    a_ptr = np.array([0, 1], dtype=np.int64)
    for mode in (0, 1, 2, 3):
        _solve_patches(ptr, one.copy(), one.copy(), one + 1, 1, a_ptr,
                       np.zeros(1, dtype=np.int64), np.ones(1), np.ones((1, 1)), mode, 1e-10,
                       np.zeros((1, 1, 1)), one.copy(), one.copy(), np.zeros(1), np.zeros(1), 0)
    _patch_matrix(ptr, one.copy(), 1, a_ptr, np.zeros(1, dtype=np.int64), np.ones(1), 1, 0)
    return time.perf_counter() - t


# -- PETSc side ----------------------------------------------------------------------------
def _average_matrix(system) -> PETSc.Mat:
    """K-bar of Eq. 22 assembled over the network's contacts (Eq. 24's left-hand side)."""
    kbar = average_element_matrix(system.law.kn, system.law.kt, system.network.mean_radius)
    if system.layout.d == 2:
        keep = [0, 1, 3, 4]
        kbar = kbar[np.ix_(keep, keep)]
    elements = np.broadcast_to(kbar, (len(system.touching),) + kbar.shape)
    return system.assemble(np.ascontiguousarray(elements), system.touching)


class _Union:
    """The union of the DOFs of a rank's patches: a sequential submatrix and loads."""

    def __init__(self, system, union_nodes: np.ndarray, matrix: PETSc.Mat, alphas):
        d = system.layout.d
        dofs = (union_nodes[:, None] * d + np.arange(d)).ravel().astype(PETSc.IntType)
        index = PETSc.IS().createGeneral(dofs, comm=PETSc.COMM_SELF)
        sub = matrix.createSubMatrices([index], [index])[0]
        indptr, indices, data = sub.getValuesCSR()
        self.csr = (indptr.astype(np.int64), indices.astype(np.int64), data.copy())
        sub.destroy()
        local = PETSc.Vec().createSeq(len(dofs), comm=PETSc.COMM_SELF)
        rhs = np.empty((len(alphas), len(dofs)))
        scatter = None
        for k, alpha in enumerate(alphas):
            b = system.affine_load(alpha)
            if scatter is None:
                scatter = PETSc.Scatter().create(b, index, local, None)
            scatter.scatter(b, local, PETSc.InsertMode.INSERT_VALUES, PETSc.ScatterMode.FORWARD)
            rhs[k] = local.getArray(readonly=True)
            b.destroy()
        self.rhs = rhs
        for obj in (scatter, local, index):
            if obj is not None:
                obj.destroy()


def _stats(comm, values: np.ndarray) -> dict:
    """min / mean / max over all ranks of a per-node quantity."""
    values = np.asarray(values, dtype=float)
    n = comm.allreduce(len(values), op=MPI.SUM)
    total = comm.allreduce(float(values.sum()), op=MPI.SUM)
    lo = comm.allreduce(float(values.min()) if len(values) else np.inf, op=MPI.MIN)
    hi = comm.allreduce(float(values.max()) if len(values) else -np.inf, op=MPI.MAX)
    return {"min": lo, "mean": total / max(n, 1), "max": hi}


def _gathered_quantiles(comm, values: np.ndarray, qs) -> list:
    allv = np.concatenate(comm.allgather(np.asarray(values, dtype=float)))
    finite = allv[np.isfinite(allv)]
    if len(finite) == 0:
        return [float("nan")] * len(qs)
    return [float(x) for x in np.quantile(finite, qs)]


def predict(system, order: int, stiffness: str = "local", singular: str = "filter",
            rcond: float = DEFAULT_RCOND, loadings=("K", "G"), exact: dict | None = None,
            diagnostics: bool = True, kernel: str = "rings",
            ring_min: int = RING_MIN) -> Prediction:
    """The order-``order`` sub-assembly field {u*, w*} of every particle (Section 3).

    Collective over ``system.comm``. ``stiffness``: ``"local"`` (Eq. 16) or ``"average"``
    (Eqs. 22-24). ``singular``: ``"filter"`` (plain Cholesky solve; floppy patches fall
    back to the pseudo-inverse and are counted) or ``"pinv"`` (pseudo-inverse of every
    patch, cut-off ``rcond`` relative to the largest singular value). ``exact``: loading ->
    exact fluctuation Vec, for the deviation statistics. ``diagnostics``: also compute the
    condition number of every patch (one eigvalsh per patch, not counted in ``wall_s``)
    and the smallest eigenmode of the worst one.

    The fields are the paper's {u*, w*}: each particle's value from its own sub-assembly,
    not shifted (a uniform translation changes no relative displacement).

    ``diagnostics`` (JSON-serialisable, identical on every rank):
    ``N_avg`` (Fig. 5) and ``N`` / ``N_outer`` min/mean/max over all particles;
    ``patches``: how many were solved by Cholesky, by the pseudo-inverse (``pinv``), fell
    back to it (``fallback_pinv``: not positive definite under ``"filter"``), were
    ``floating`` (no outer particle), and the number of eigenvalues discarded;
    ``fluctuation[loading]``: rms |u*|, R-bar rms |w*|, the translation and rotation shares
    of rms^2 (u*) + R-bar^2 rms^2 (w*), and the mean translation;
    ``deviation[loading]`` (when ``exact`` is given): relative rms, mean and max over the
    particles of |u* - <u*> - u| (the mean translation <u*> removed: it is immaterial)
    and of |w* - w|;
    ``condition`` (when ``diagnostics``): quantiles, a log10 histogram and the count above
    1e8 of lambda_max/lambda_min of the held patches (floating ones are singular by
    construction and left out), ``worst`` the worst patch (centre node, N, lambda's);
    ``timing``: index_sets_s, extraction_s, solve_s, cpu_s, wall_s (max over ranks),
    diagnostics_s and system_matrix_s (lazy assembly of the global matrix, if it happened
    here: not part of wall_s).

    ``point_data`` (over the owned nodes): ``N_inner``; ``condition`` (patch of which the
    node is the centre); ``deviation_u_<L>``, ``deviation_w_<L>``; ``worst_mode`` (n, d):
    the eigenvector of the smallest eigenvalue of the worst patch on its inner nodes, zero
    elsewhere.
    """
    if stiffness not in STIFFNESS:
        raise ValueError(f"stiffness must be one of {STIFFNESS}, got {stiffness!r}")
    if singular not in SINGULAR:
        raise ValueError(f"singular must be one of {SINGULAR}, got {singular!r}")
    if not rcond > 0.0:
        raise ValueError(f"rcond must be > 0, got {rcond!r}")
    order = int(order)
    comm, lay, nw = system.comm, system.layout, system.network
    d = lay.d
    loadings = tuple(loadings)
    timing = {}
    # the global matrix is assembled lazily by GlobalSystem: a cost of the system, shared
    # with the global solve, not of this order
    t = time.perf_counter()
    system.matrix
    system_matrix_s = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
    t_start, cpu_start = time.perf_counter(), time.process_time()

    # index sets: the hop sets of the owned nodes and their union
    t = time.perf_counter()
    indptr, indices = adjacency(nw.n_nodes, nw.contacts)
    sources = np.arange(lay.node_start, lay.node_end, dtype=np.int64)
    hs = hop_sets(indptr, indices, sources, order)
    union = np.unique(hs.nodes)
    where = np.full(nw.n_nodes, -1, dtype=np.int64)
    where[union] = np.arange(len(union))
    patch_nodes = where[hs.nodes]
    timing["index_sets_s"] = time.perf_counter() - t

    # extraction: one submatrix per rank (collective), the loads on the same DOFs
    t = time.perf_counter()
    matrix = system.matrix if stiffness == "local" else _average_matrix(system)
    part = _Union(system, union, matrix, [LOADINGS[name] for name in loadings])
    if matrix is not system.matrix:
        matrix.destroy()
    timing["extraction_s"] = time.perf_counter() - t

    # the patch solves
    t = time.perf_counter()
    n_patch = len(sources)
    out = np.zeros((n_patch, len(loadings), d))
    status = np.zeros(n_patch, dtype=np.int64)
    discarded = np.zeros(n_patch, dtype=np.int64)
    lam_max = np.full(n_patch, np.nan)
    lam_min = np.full(n_patch, np.nan)
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {tuple(KERNELS)}, got {kernel!r}")
    mode = 1 if singular == "pinv" else KERNELS[kernel]
    with blas_threads(1):
        _solve_patches(hs.ptr, patch_nodes, hs.hops, hs.n_outer, d, *part.csr, part.rhs, mode,
                       float(rcond), out, status, discarded, lam_max, lam_min, int(ring_min))
    fields = {}
    for k, name in enumerate(loadings):
        vec = lay.create_vec()
        vec.setArray(out[:, k, :].ravel())
        fields[name] = vec
    timing["solve_s"] = time.perf_counter() - t
    local_wall = time.perf_counter() - t_start
    # CPU time of this process: what the work costs when a core is free (the wall time
    # of a rank that shares its core with other jobs is longer)
    timing["cpu_s"] = time.process_time() - cpu_start
    wall = comm.allreduce(local_wall, op=MPI.MAX)
    timing = {key: comm.allreduce(value, op=MPI.MAX) for key, value in timing.items()}

    n_inner = hs.n_inner
    point_data = {"N_inner": n_inner.astype(float)}
    diag = {"order": order, "stiffness": stiffness, "singular": singular,
            "rcond": float(rcond), "dofs_per_node": d, "loadings": list(loadings),
            "ranks": comm.Get_size(),
            "N_avg": _stats(comm, n_inner)["mean"], "N": _stats(comm, n_inner),
            "N_outer": _stats(comm, hs.n_outer),
            "union_nodes_per_rank": comm.allgather(int(len(union))),
            "patches": {"cholesky": comm.allreduce(int(np.sum(status == OK)), op=MPI.SUM),
                        "pinv": comm.allreduce(int(np.sum(status == PINV)), op=MPI.SUM),
                        "fallback_pinv": comm.allreduce(int(np.sum(status == FALLBACK)),
                                                        op=MPI.SUM),
                        "floating": comm.allreduce(int(np.sum(status == FLOATING)),
                                                   op=MPI.SUM),
                        "discarded_modes": comm.allreduce(int(discarded.sum()), op=MPI.SUM)},
            "timing": {**timing, "wall_s": wall, "system_matrix_s": system_matrix_s}}

    # translation / rotation share of the fluctuation
    rbar = nw.mean_radius
    share = {}
    for k, name in enumerate(loadings):
        u2 = comm.allreduce(float(np.sum(out[:, k, :2] ** 2)), op=MPI.SUM) / max(lay.n_nodes, 1)
        w2 = (comm.allreduce(float(np.sum(out[:, k, 2] ** 2)), op=MPI.SUM) / max(lay.n_nodes, 1)
              if d == 3 else 0.0)
        mean_u = comm.allreduce(out[:, k, :2].sum(axis=0), op=MPI.SUM) / max(lay.n_nodes, 1)
        tot = u2 + rbar**2 * w2
        share[name] = {"rms_u": float(np.sqrt(u2)), "rms_w_times_Rbar": float(rbar * np.sqrt(w2)),
                       "translation_share": float(u2 / tot) if tot > 0 else float("nan"),
                       "rotation_share": float(rbar**2 * w2 / tot) if tot > 0 else float("nan"),
                       "mean_u": [float(x) for x in mean_u]}
    diag["fluctuation"] = share

    if exact:
        dev = {}
        for k, name in enumerate(loadings):
            if name not in exact:
                continue
            ref = exact[name].getArray(readonly=True).reshape(-1, d)
            mean_u = np.array(share[name]["mean_u"])
            du = out[:, k, :2] - mean_u - ref[:, :2]
            eu = np.hypot(du[:, 0], du[:, 1])
            point_data[f"deviation_u_{name}"] = eu
            sums = [np.sum(eu**2), np.sum(ref[:, :2] ** 2)]
            if d == 3:
                ew = np.abs(out[:, k, 2] - ref[:, 2])
                point_data[f"deviation_w_{name}"] = ew
                sums += [np.sum(ew**2), np.sum(ref[:, 2] ** 2)]
            sums = comm.allreduce(np.array(sums, dtype=float), op=MPI.SUM)
            entry = {"relative_rms_u": float(np.sqrt(sums[0] / sums[1])) if sums[1] > 0 else 0.0,
                     "max_u": _stats(comm, eu)["max"],
                     "mean_u": _stats(comm, eu)["mean"]}
            if d == 3:
                entry.update({"relative_rms_w": float(np.sqrt(sums[2] / sums[3]))
                              if sums[3] > 0 else 0.0,
                              "max_w": _stats(comm, ew)["max"], "mean_w": _stats(comm, ew)["mean"]})
            dev[name] = entry
        diag["deviation"] = dev

    if diagnostics:
        t = time.perf_counter()
        if mode != 1:
            # eigenvalues of every patch (the Cholesky pass does not give them)
            dummy_out = np.zeros_like(out)
            with blas_threads(1):
                _solve_patches(hs.ptr, patch_nodes, hs.hops, hs.n_outer, d, *part.csr, part.rhs, 2,
                               float(rcond), dummy_out, np.zeros(n_patch, dtype=np.int64),
                               np.zeros(n_patch, dtype=np.int64), lam_max, lam_min, 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(lam_min > 0.0, lam_max / lam_min, np.inf)
        floating = hs.n_outer == 0
        cond_held = cond[~floating]
        point_data["condition"] = cond
        qs = [0.0, 0.5, 0.9, 0.99, 1.0]
        quant = _gathered_quantiles(comm, cond_held, qs)
        edges = np.arange(0, 21)
        hist = np.histogram(np.log10(np.clip(cond_held[np.isfinite(cond_held)], 1.0, 1e20)),
                            bins=edges)[0]
        hist = comm.allreduce(hist, op=MPI.SUM)
        diag["condition"] = {
            "quantiles": dict(zip(["min", "median", "p90", "p99", "max"], quant)),
            "count_above_1e8": comm.allreduce(int(np.sum(cond_held > ILL_CONDITIONED)),
                                              op=MPI.SUM),
            "count_singular": comm.allreduce(int(np.sum(~np.isfinite(cond_held))), op=MPI.SUM),
            "log10_histogram": {"edges": edges.tolist(), "counts": [int(c) for c in hist]},
            "floating_patches_excluded": comm.allreduce(int(floating.sum()), op=MPI.SUM)}
        # the worst held patch: its smallest eigenmode, as a point field
        key = np.where(np.isfinite(cond_held), cond_held, 1e300)
        local_best = (float(key.max()) if len(key) else -1.0, comm.Get_rank())
        worst_value, worst_rank = comm.allreduce(local_best, op=MPI.MAXLOC)
        payload = None
        if comm.Get_rank() == worst_rank and worst_value >= 0.0:
            i = int(np.flatnonzero(~floating)[np.argmax(key)])
            a = _patch_matrix(hs.ptr, patch_nodes, d, *part.csr, len(union), i)
            w, v = np.linalg.eigh(a)
            members = hs.members(i)
            payload = {"node": int(sources[i]), "N": int(len(members)),
                       "condition": float(cond[i]), "lambda_min": float(w[0]),
                       "lambda_max": float(w[-1]), "members": members,
                       "mode": v[:, 0].reshape(-1, d)[::-1]}  # reverse BFS order
        payload = comm.bcast(payload, root=worst_rank) if worst_value >= 0.0 else None
        mode_field = np.zeros((n_patch, d))
        if payload is not None:
            mine = lay.owns(payload["members"])
            mode_field[payload["members"][mine] - lay.node_start] = payload["mode"][mine]
            diag["worst"] = {k: payload[k] for k in ("node", "N", "condition", "lambda_min",
                                                     "lambda_max")}
        point_data["worst_mode"] = mode_field
        diag["timing"]["diagnostics_s"] = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)

    return Prediction(fields=fields, diagnostics=diag, point_data=point_data, wall_s=wall)
