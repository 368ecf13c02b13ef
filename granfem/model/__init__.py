"""The model: contacts as two-node elements (Eqs. 12-15) on the filtered network, and the
affine (mean-field) load of Eqs. 16-17. Plain numpy: no PETSc, no MPI."""
