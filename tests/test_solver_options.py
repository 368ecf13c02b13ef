"""The scene's PETSc options for the global solve: they reach MUMPS and the KSP, and they
leave the options database after the solver (after a failed solve too); an unknown PETSc
type is a one-line error that every rank agrees on."""

from pathlib import Path

import pytest
from mpi4py import MPI
from petsc4py import PETSc

from granfem.errors import SolverError
from granfem.model.network import build_network
from granfem.packing.io import read_packing
from granfem.solvers import global_solve
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.petsc import GlobalSystem

ROOT = Path(__file__).resolve().parents[1]


def g408_system(kt=0.5):
    packing = read_packing(ROOT / "inputs" / "packing_G408_N2000.h5")
    return GlobalSystem(build_network(packing), ContactLaw(1.0, kt), MPI.COMM_WORLD)


def test_scene_options_reach_mumps_and_the_ksp_and_then_leave():
    """MUMPS reads its ICNTL options at PCSetUp, after KSPSetFromOptions: the scene's must
    still be in the database then, and gone after the solver."""
    system = g408_system()
    default = global_solve.GlobalSolver(system)
    ordering = global_solve.mumps_ordering(MPI.COMM_WORLD.Get_size())
    assert default.infog(7) == ordering == (0 if MPI.COMM_WORLD.Get_size() == 1 else 2)
    default.destroy()
    other = 4  # PORD, never a default
    scene = global_solve.GlobalSolver(system, options={"mat_mumps_icntl_7": other})
    assert scene.infog(7) == other  # the scene's ordering was used
    scene.destroy()
    cg = global_solve.GlobalSolver(system, options={"ksp_type": "cg", "pc_type": "jacobi",
                                                    "ksp_rtol": 1e-3})
    assert cg.ksp.getType() == "cg" and cg.ksp.getTolerances()[0] == 1e-3
    cg.destroy()
    assert not [k for k in PETSc.Options().getAll() if k.startswith(global_solve.PREFIX)]
    system.destroy()


def test_options_leave_the_database_when_a_solve_fails():
    system = g408_system()
    with pytest.raises(SolverError):
        global_solve.solve_global(system, options={"ksp_type": "cg", "pc_type": "none",
                                                   "ksp_max_it": 2})
    assert not [k for k in PETSc.Options().getAll() if k.startswith(global_solve.PREFIX)]
    system.destroy()


def test_unknown_petsc_type_is_a_one_line_error():
    system = g408_system()
    with pytest.raises(SolverError) as info:
        global_solve.solve_global(system, options={"pc_type": "nosuchpc"})
    assert "Unable to find requested PC type nosuchpc" in str(info.value)
    assert "\n" not in str(info.value) and info.value.collective
    system.destroy()
