"""The methods, as a registry (granfem.methods.registry): one module per method, each
registering one :class:`~granfem.methods.registry.Method`, and the per-ratio context they
share (granfem.methods.ratio.RatioStudy). No petsc4py here: the global solve loads it on
use.

- ``mean_field``: Eq. 21 (no system at all);
- ``mean_field_exact``: the affine field over the actual contacts;
- ``global``: the exact response (granfem.methods.exact);
- ``subassembly``: Section 3, every order and stiffness variant;
- ``refined``: the sub-assembly prediction iterated to the exact answer (issue 23).

A new method is one new module registered here (the order is the order they run and
their columns appear in) and its test; the scene schema, ``--help``, dispatch, timing and
the record columns follow from the registry.
"""

from granfem.methods import exact, mean_field, mean_field_exact, registry, subassembly  # noqa: F401
from granfem.methods.ratio import RatioStudy, computes_exact

__all__ = ["RatioStudy", "computes_exact", "registry"]

# registered after subassembly (the order methods run and their columns appear in)
from granfem.methods import refined  # noqa: E402,F401
