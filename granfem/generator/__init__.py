"""The packing generator: makes periodic packings of disks as the paper's Section 4 describes,
with granfem's own DEM (numba) or LAMMPS as the engine. It writes packings as data
(:mod:`granfem.packing`), measures them with the model's Section 4 residual
(:mod:`granfem.model.equilibrium`) and takes numba's thread count from
:mod:`granfem.solvers.threads`: it sits above those layers, and nothing below imports it.

Parameters and presets (:mod:`~granfem.generator.params`), the initial gas
(:mod:`~granfem.generator.gas`), the DEM (:mod:`~granfem.generator.dem` with its force and
threaded kernels and FIRE), the protocol's stages shared by the engines
(:mod:`~granfem.generator.stages`) and its run (:mod:`~granfem.generator.protocol`), the
pressure search (:mod:`~granfem.generator.search`), checkpoints, the LAMMPS engine, the
cache, statistics and plots of packings; the entry points and the command line are
:mod:`~granfem.generator.generate` (``python -m granfem.generator.generate --help``).
Small random frictionless packings in any dimension (the 3D ones to work with while a 3D
DEM is built) come from FIRE energy minimisation of soft spheres,
:mod:`~granfem.generator.minimise` (``python -m granfem.generator.minimise --help``).
"""
