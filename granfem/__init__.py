"""granfem: elastic moduli of two-dimensional granular packings from their contact networks.

Implements Kruyt, Agnolin, Luding & Rothenburg, "Micromechanical study of elastic moduli of
loose granular materials" (JMPS). The layout follows the computation:

    scene -> packing -> model (elements, affine load) -> solvers (PETSc) -> moduli -> output
"""

__version__ = "0.1.0"
