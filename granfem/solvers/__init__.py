"""The solvers: the global system and its KSP solve (system.py, global_solve.py: everything
that touches PETSc), and the sub-assembly method of Section 3 (subassembly.py, its C patch
kernels in patches.py, its report in subassembly_report.py: numpy and mpi4py only).

Outside this package a fluctuation field is a numpy array of the DOFs a rank owns."""
