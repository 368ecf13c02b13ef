"""Everything that touches PETSc: the distributed global system and its solvers."""
