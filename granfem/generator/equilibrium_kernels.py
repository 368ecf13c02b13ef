"""Section 4's residual measure (:mod:`granfem.model.equilibrium`, plain numpy) compiled by
numba for the DEM kernels: the same code, one definition."""

from numba import njit

from granfem.model import equilibrium

residual_parts = njit(cache=True)(equilibrium.residual_parts)
section4_residual = njit(cache=True)(equilibrium.section4_residual)
