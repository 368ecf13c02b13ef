"""The PETSc adapter: the assembly's rows as a PETSc matrix, its loads and fields as Vecs.

granfem's PETSc boundary is this module and the global solve built on it
(granfem.solvers.global_solve: the KSP, its options and MUMPS). Everything else, the
assembly (granfem.solvers.assembly), the sub-assembly method and the moduli, is numpy,
scipy and mpi4py, so a mean-field or sub-assembly run never loads petsc4py (tested).

PETSc is initialised on the first import of this module, with the PETSc options of the
command line (granfem.solvers.petsc_command_line, which granfem.cli sets): a run that needs
no global solve never starts PETSc. Modules that use PETSc take ``PETSc`` from here, so
that it is initialised with those options whichever module comes first.
"""

from __future__ import annotations

import sys

import numpy as np
import petsc4py
import scipy.sparse as sp
from mpi4py import MPI

from granfem import solvers
from granfem.solvers.assembly import Assembly, Layout

if "petsc4py.PETSc" not in sys.modules:  # not yet initialised (by a caller of its own)
    petsc4py.init(solvers.PETSC_COMMAND_LINE)
from petsc4py import PETSc  # noqa: E402 -- after petsc4py.init

__all__ = ["PETSc", "GlobalSystem", "create_vec", "wrap", "petsc_metadata"]


def create_vec(layout: Layout) -> PETSc.Vec:
    """A zero distributed Vec over the layout's owned DOFs."""
    vec = PETSc.Vec().createMPI((layout.n_local_dofs, layout.n_dofs), comm=layout.comm)
    vec.set(0.0)
    return vec


def wrap(layout: Layout, field: np.ndarray) -> PETSc.Vec:
    """A distributed Vec sharing the memory of an owned-DOF array (destroy it after)."""
    field = np.ascontiguousarray(field, dtype=PETSc.ScalarType)
    if field.shape != (layout.n_local_dofs,):
        raise ValueError(f"a field of this rank's {layout.n_local_dofs} DOFs, got shape "
                         f"{field.shape}")
    return PETSc.Vec().createWithArray(field, size=(layout.n_local_dofs, layout.n_dofs),
                                       comm=layout.comm)



def _aij_with_arrays(local: sp.csr_matrix, lay: Layout, comm) -> PETSc.Mat:
    """A distributed AIJ matrix over this rank's rows ``local`` (sorted CSR, global columns),
    handed over without copies: split into the diagonal block (owned columns, local
    numbering) and the off-diagonal part (global numbering), as PETSc stores it."""
    index = PETSc.IntType
    sizes = ((lay.n_local_dofs, lay.n_dofs),) * 2
    if comm.Get_size() == 1:
        csr = (local.indptr.astype(index), local.indices.astype(index), local.data)
    else:
        # the off-diagonal entries (columns owned by other ranks) are few: find them, cut
        # them out of the rows, and shift the rest to local column numbers
        cols = local.indices
        off = np.flatnonzero((cols < lay.dof_start) | (cols >= lay.dof_end))
        rows = np.searchsorted(local.indptr, off, side="right") - 1
        off_ptr = np.zeros(local.shape[0] + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=local.shape[0]), out=off_ptr[1:])
        diagonal = ((local.indptr - off_ptr).astype(index),
                    (np.delete(cols, off) - lay.dof_start).astype(index),
                    np.delete(local.data, off))
        csr = (diagonal, (off_ptr.astype(index), cols[off].astype(index), local.data[off]))
    mat = PETSc.Mat().createAIJWithArrays(size=sizes, csr=csr, comm=comm)
    mat.assemble()
    return mat


class GlobalSystem(Assembly):
    """The assembly (granfem.solvers.assembly.Assembly) with its global PETSc matrix and the
    PETSc Vecs of the global solve."""

    def __init__(self, network, law, comm: MPI.Comm = MPI.COMM_WORLD):
        super().__init__(network, law, comm)
        self._matrix = None

    @property
    def matrix(self) -> PETSc.Mat:
        """The global stiffness matrix, assembled on first use (collective): this rank's
        rows (Assembly.stiffness_rows) handed to PETSc as they are
        (``MatCreateMPIAIJWithSplitArrays``: no copy, no MatSetValues)."""
        if self._matrix is None:
            self._matrix = _aij_with_arrays(self.stiffness_rows(), self.layout, self.comm)
            self._matrix.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return self._matrix

    def pinned_matrix(self, pin_node: int = 0):
        """A copy of the global matrix with particle ``pin_node``'s translations pinned
        (their rows and columns replaced by the identity scaled by K's mean diagonal:
        granfem.solvers.global_solve) and the pinned DOFs this rank owns (collective)."""
        lay = self.layout
        matrix = self.matrix.duplicate(copy=True)
        translations = np.arange(lay.d)[self.dim.translation]
        pinned = (lay.d * pin_node + translations).astype(PETSc.IntType)
        mine = pinned[(pinned >= lay.dof_start) & (pinned < lay.dof_end)]
        diag = self.matrix.getDiagonal()
        scale = diag.sum() / diag.getSize()
        diag.destroy()
        matrix.zeroRowsColumns(mine, diag=scale)
        return matrix, mine

    def affine_load(self, alpha) -> PETSc.Vec:
        """b = -sum_c T^cT K^c U^{alpha,c} = -sum_c T^cT B^T S Delta^alpha (Eqs. 16-17)."""
        vec = create_vec(self.layout)
        vec.setArray(self.affine_load_array(alpha))
        return vec

    def generalised_force(self, alpha, field: np.ndarray) -> np.ndarray:
        """b - K u on the owned DOFs: each particle's resultant force (and moment) under the
        displacement gradient ``alpha`` with the fluctuations ``field`` (zero: equilibrium)."""
        u = wrap(self.layout, field)
        r = create_vec(self.layout)
        self.matrix.mult(u, r)
        out = self.affine_load_array(alpha) - r.getArray(readonly=True)
        u.destroy()
        r.destroy()
        return out

    def destroy(self):
        super().destroy()
        if self._matrix is not None:
            self._matrix.destroy()
            self._matrix = None


def petsc_metadata() -> dict:
    """Versions of PETSc and petsc4py and the options database, for a run's metadata."""
    return {"petsc": ".".join(map(str, PETSc.Sys.getVersion())),
            "petsc4py": petsc4py.__version__, "petsc_options": PETSc.Options().getAll()}
