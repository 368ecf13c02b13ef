"""The solvers: the model's assembly (assembly.py: element rows, loads, owned ranges,
kinematics; numpy, scipy and mpi4py), the PETSc adapter and the global KSP solve
(petsc.py, global_solve.py: everything that touches PETSc), and the sub-assembly method of
Section 3 (subassembly.py, its C patch kernels in patches.py, its report in
subassembly_report.py: numpy and mpi4py only, on an Assembly).

Outside this package a fluctuation field is a numpy array of the DOFs a rank owns. PETSc is
started only when the global solve first needs it (granfem.solvers.petsc), with the options
the command line gave (:func:`petsc_command_line`)."""

import sys

PETSC_COMMAND_LINE: list[str] = []  # argv[0] and the PETSc options, for petsc4py.init


def petsc_command_line(args: list[str]) -> None:
    """The command line PETSc will start with (``[argv0, -option, value, ...]``): PETSc reads
    it once, when it starts (as petsc4py.init, it does nothing once PETSc runs)."""
    PETSC_COMMAND_LINE[:] = list(args)


def backend_metadata() -> dict:
    """PETSc's versions and options database if this process started PETSc (the global
    solve), else ``"not loaded"``, for a run's metadata."""
    if "granfem.solvers.petsc" not in sys.modules:
        return {"petsc": "not loaded", "petsc4py": "not loaded"}
    from granfem.solvers.petsc import petsc_metadata

    return petsc_metadata()
