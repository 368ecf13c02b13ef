"""The per-patch kernels of the sub-assembly method (numba; no PETSc).

A patch is the inner node set of one particle's sub-assembly (Section 3.1, Fig. 2). The
kernel loops over a rank's patches: it gathers each dense patch matrix from the rank's
sequential CSR submatrix of K (granfem.solvers.subassembly), solves it for every loading and
keeps only the centre's d fluctuations.

- The patch is laid out in reverse breadth-first order (outermost inner ring first, the
  centre p last), which makes its matrix block tridiagonal by rings (a contact joins
  particles at most one hop apart). Patches of fewer than ``RING_MIN`` DOFs get a dense
  Cholesky factorisation and two triangular sweeps (the back substitution only over p's
  last d rows); larger ones are eliminated ring by ring (:func:`_ring_solve`, block
  Cholesky without the zero blocks), which leaves p's d x d Schur complement system and no
  back substitution. ``RING_MIN`` and the choice of kernels are measured in
  scripts/bench_subassembly.py (``kernels``).
- The patch matrix is a principal submatrix of the symmetric positive semi-definite K, so
  Cholesky applies; one that is not positive definite (a floppy patch) falls back to the
  pseudo-inverse (:func:`_pinv_centre`), as does every patch under ``PatchMode.PINV``.
- LAPACK's dpotrf is reached through numba's own binding (cacheable on disk, unlike a
  ctypes pointer), behind one function, :func:`cholesky_in_place` (tested against numpy).
"""

from __future__ import annotations

import time
from enum import IntEnum

import numba
import numpy as np
from numba.core import types
from numba.np.linalg import ensure_lapack

from granfem.model.neighbourhood import hop_sets

RING_MIN = 96  # DOFs from which elimination by rings beats dense Cholesky (measured)
CSR_INDEX = np.int32  # PETSc's IntType in this build: the submatrix's CSR index type


class PatchMode(IntEnum):
    """How :func:`solve_patches` treats each patch."""

    CHOLESKY = 0        # dense Cholesky (pseudo-inverse fall-back)
    PINV = 1            # pseudo-inverse of every patch (Section 5.4)
    EIGENVALUES = 2     # eigenvalues only (condition numbers), no solve
    RINGS = 3           # Cholesky by rings from ring_min DOFs, dense below


class PatchStatus(IntEnum):
    """How a patch was solved."""

    CHOLESKY = 0        # positive definite: Cholesky
    FALLBACK = 1        # not positive definite under Cholesky: pseudo-inverse instead
    FLOATING = 2        # no outer particle: singular by construction, pseudo-inverse
    PINV = 3            # pseudo-inverse as asked


# -- LAPACK dpotrf through numba's own binding --------------------------------------------
ensure_lapack()
_potrf = types.ExternalFunction("numba_xxpotrf", types.intc(
    types.char, types.char, types.intp, types.CPointer(types.float64), types.intp))
_KIND_D, _UPLO_L = 100, 76  # 'd', 'L' (Fortran): A = U^T U with U upper in C order


@numba.njit(cache=True)
def cholesky_in_place(a):
    """A = U^T U for a C-ordered square array: U overwrites the upper triangle of ``a`` (the
    strict lower triangle is left as it was). Returns 0, or the LAPACK info > 0 when ``a``
    is not positive definite."""
    return _potrf(_KIND_D, _UPLO_L, a.shape[0], a.ctypes, a.shape[0])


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
def solve_patches(ptr, nodes, hops, n_outer, d, a_ptr, a_idx, a_val, rhs, mode, rcond,
                  out, status, discarded, lam_max, lam_min, ring_min=0):
    """Solve every patch as ``mode`` (a :class:`PatchMode`) says; ``status`` gets each
    patch's :class:`PatchStatus`.

    nodes are union-local node indices (patch i: nodes[ptr[i]:ptr[i+1]], centre first);
    rhs (nl, n_union_dofs); out (n_patches, nl, d) the centre's fluctuations. A column
    index n_union * d (the sentinel node n_union, never in a patch) is skipped."""
    n_union = rhs.shape[1] // d
    where = np.full(n_union + 1, -1, dtype=np.int64)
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
        if mode == 2:  # PatchMode.EIGENVALUES
            w = np.linalg.eigvalsh(a)
            lam_max[i], lam_min[i] = w[-1], w[0]
            continue
        if mode == 1 or n_outer[i] == 0:  # PatchMode.PINV, or a floating patch
            discarded[i], lam_max[i], lam_min[i] = _pinv_centre(a, b, d, rcond, out[i])
            status[i] = 3 if n_outer[i] > 0 else 2  # PatchStatus.PINV / FLOATING
            continue
        if mode == 3 and n >= ring_min:  # PatchMode.RINGS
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
            failed = cholesky_in_place(a) != 0
            if not failed:
                _centre_solve(a, b, d, out[i])
        if failed:  # not positive definite: a floppy patch
            out[i, :, :] = 0.0
            _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b)
            discarded[i], lam_max[i], lam_min[i] = _pinv_centre(a, b, d, rcond, out[i])
            status[i] = 1  # PatchStatus.FALLBACK
            continue
        status[i] = 0  # PatchStatus.CHOLESKY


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
        if cholesky_in_place(sblk) != 0:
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
def patch_matrix(ptr, nodes, d, a_ptr, a_idx, a_val, n_union, i):
    """The dense matrix of one patch (for the eigenmode of the worst one)."""
    s = ptr[i]
    k = ptr[i + 1] - s
    a = np.empty((k * d, k * d))
    b = np.empty((1, k * d))
    where = np.full(n_union + 1, -1, dtype=np.int64)
    rhs = np.zeros((1, n_union * d))
    _gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, a, b)
    return a


def load_kernels() -> float:
    """Load (or, the first time on a machine, compile) the numba kernels on tiny inputs of
    the types :func:`granfem.solvers.subassembly.predict` passes (PETSc's 32-bit CSR).

    A once-per-process cost: numba's on-disk cache is read (seconds the first time, when
    the kernels are compiled). Returns the seconds it took."""
    t = time.perf_counter()
    ptr = np.array([0, 1], dtype=np.int64)
    one = np.zeros(1, dtype=np.int64)
    hop_sets(np.array([0, 1, 2], dtype=np.int64), np.array([1, 0], dtype=np.int64), [0], 1)
    a_ptr = np.array([0, 1], dtype=CSR_INDEX)
    a_idx = np.zeros(1, dtype=CSR_INDEX)
    for mode in PatchMode:
        solve_patches(ptr, one.copy(), one.copy(), one + 1, 1, a_ptr, a_idx, np.ones(1),
                      np.ones((1, 1)), int(mode), 1e-10, np.zeros((1, 1, 1)), one.copy(),
                      one.copy(), np.zeros(1), np.zeros(1), 0)
    patch_matrix(ptr, one.copy(), 1, a_ptr, a_idx, np.ones(1), 1, 0)
    return time.perf_counter() - t
