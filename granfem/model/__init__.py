"""The model: the dimension as data (dimension.py: a node's DOFs, the loadings, the element
map of Eqs. 12-15), contacts as two-node elements on the filtered network, and the affine
(mean-field) load of Eqs. 16-17. Plain numpy: no PETSc, no MPI."""
