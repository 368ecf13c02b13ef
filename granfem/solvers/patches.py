"""The per-patch solves of the sub-assembly method (C kernels, granfem.native; no PETSc).

A patch is the inner node set of one particle's sub-assembly (Section 3.1, Fig. 2). The
kernel loops over a rank's patches: it gathers each dense patch matrix from the rank's
union CSR matrix of K (granfem.solvers.subassembly), solves it for every loading and keeps
only the centre's d fluctuations.

- The patch is laid out in reverse breadth-first order (outermost inner ring first, the
  centre p last), which makes its matrix block tridiagonal by rings (a contact joins
  particles at most one hop apart). Patches of fewer than ``RING_MIN`` DOFs get a dense
  Cholesky factorisation and two triangular sweeps (the back substitution only over p's
  last d rows); larger ones are eliminated ring by ring (block Cholesky without the zero
  blocks), which leaves p's d x d Schur complement system and no back substitution.
  ``RING_MIN`` and the choice of kernels are measured in scripts/bench_subassembly.py
  (``kernels``).
- The patch matrix is a principal submatrix of the symmetric positive semi-definite K, so
  Cholesky applies; one that is not positive definite (a floppy patch) falls back to the
  pseudo-inverse, as does every patch under ``PatchMode.PINV``.
- LAPACK's dpotrf is reached from one C function, :func:`cholesky_in_place` (tested
  against numpy).
"""

from __future__ import annotations

import time
from enum import IntEnum

import numpy as np

from granfem import native

RING_MIN = 96  # DOFs from which elimination by rings beats dense Cholesky (measured)
CSR_INDEX = np.int32  # PETSc's IntType in this build: the union CSR's index type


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


def cholesky_in_place(a: np.ndarray) -> int:
    """A = U^T U for a C-ordered square float64 array: U overwrites the upper triangle of
    ``a`` (the strict lower triangle is left as it was). Returns 0, or the LAPACK info > 0
    when ``a`` is not positive definite."""
    return native.library().cholesky_upper(a, a.shape[0])


def solve_patches(ptr, nodes, hops, n_outer, d, a_ptr, a_idx, a_val, rhs, mode, rcond,
                  out, status, discarded, lam_max, lam_min, ring_min=0) -> None:
    """Solve every patch as ``mode`` (a :class:`PatchMode`) says; ``status`` gets each
    patch's :class:`PatchStatus`.

    Patch i is ``nodes[ptr[i]:ptr[i+1]]`` (union-local node indices, centre first, BFS
    order, ``hops`` their hop distances), ``n_outer[i]`` its outer nodes; the union CSR
    (``a_ptr``, ``a_idx`` int32 with the sentinel column ``n_union * d``, ``a_val``) and the
    loads ``rhs`` (nl, n_union * d). ``out`` (n_patches, nl, d) gets the centres'
    fluctuations; ``discarded``, ``lam_max``, ``lam_min`` the pseudo-inverse's figures (or
    the eigenvalues of ``PatchMode.EIGENVALUES``)."""
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    n_union = rhs.shape[1] // d
    native.library().solve_patches(
        len(ptr) - 1, ptr, nodes, hops, n_outer, int(d), int(n_union), a_ptr, a_idx, a_val,
        rhs, rhs.shape[0], int(mode), float(rcond), out, status, discarded, lam_max, lam_min,
        int(ring_min))


def patch_matrix(ptr, nodes, d, a_ptr, a_idx, a_val, n_union, i) -> np.ndarray:
    """The dense matrix of patch ``i`` (for the eigenmode of the worst one)."""
    k = int(ptr[i + 1] - ptr[i])
    a = np.empty((k * d, k * d))
    native.library().patch_matrix(ptr, nodes, int(d), int(n_union), a_ptr, a_idx, a_val,
                                  int(i), a)
    return a


def load_kernels() -> float:
    """Load (or, the first time, build) the native kernels; returns the seconds it took."""
    t = time.perf_counter()
    native.library()
    return time.perf_counter() - t


class Schwarz(IntEnum):
    """What :func:`factor_patches` stores of each patch (granfem.solvers.schwarz)."""

    ADDITIVE = 0     # the whole patch inverse: packed (Cholesky-inverted, or pseudo-inverse)
    RESTRICTED = 1   # the centre's d rows of the patch inverse only


def stored_sizes(ptr, d: int, variant: Schwarz) -> np.ndarray:
    """Doubles :func:`factor_patches` stores per patch: n (n + 1) / 2 for the additive
    variant's packed triangle, d n for the restricted one's rows (n = d nodes)."""
    n = np.diff(np.asarray(ptr, dtype=np.int64)) * d
    return n * (n + 1) // 2 if variant == Schwarz.ADDITIVE else d * n


def factor_patches(ptr, nodes, n_outer, d, a_ptr, a_idx, a_val, n_union, variant, pinv,
                   rcond):
    """Factorise every patch once (the C kernel ``factor_patches``): returns the offsets,
    the stored factors, each patch's :class:`PatchStatus` and the eigenvalues its
    pseudo-inverse discarded. Cholesky where the patch is positive definite, the
    pseudo-inverse where not (or everywhere with ``pinv``), as :func:`solve_patches`."""
    sizes = stored_sizes(ptr, d, variant)
    offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    store = np.empty(max(int(offsets[-1]), 1))
    status = np.zeros(len(sizes), dtype=np.int64)
    discarded = np.zeros(len(sizes), dtype=np.int64)
    native.library().factor_patches(
        len(sizes), ptr, nodes, n_outer, int(d), int(n_union), a_ptr, a_idx, a_val,
        int(variant), int(bool(pinv)), float(rcond), offsets, store, status, discarded)
    return offsets, store, status, discarded


def apply_patches(ptr, nodes, d, variant, offsets, store, status, r, z=None, out=None):
    """Apply the stored patches to ``r`` (union positions, n_union * d): with ``z`` (same
    shape) add the additive correction sum_i R_i^T A_i^-1 R_i r to it; with ``out``
    (n_patches * d) write each patch's centre entries of A_i^-1 R_i r (the restricted
    operator, the sub-assembly prediction's)."""
    keep_centre = z is None
    dummy = np.zeros(1)
    native.library().apply_patches(
        len(ptr) - 1, ptr, nodes, int(d), int(variant), int(keep_centre), offsets, store,
        status, r, dummy if z is None else z, dummy if out is None else out)
