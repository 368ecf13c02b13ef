"""The imposed displacement gradients (Eq. 18) and which of them a scene needs.

alpha_mag = 1 (the model is linear):

- ``K``: alpha = I (isotropic compression; tr eps = 2), for the bulk modulus,
- ``G``: alpha = diag(-1, 1) (pure shear; eps_11 - eps_22 = -2), for the shear modulus,
- ``S``: alpha = [[0, 1/2], [1/2, 0]] (eps_12 = 1/2, engineering shear gamma_12 = 1), with
  K and G for the full stiffness tensor.
"""

from __future__ import annotations

import numpy as np

LOADINGS = {
    "K": np.array([[1.0, 0.0], [0.0, 1.0]]),
    "G": np.array([[-1.0, 0.0], [0.0, 1.0]]),
    "S": np.array([[0.0, 0.5], [0.5, 0.0]]),
}

QUANTITIES = ("K", "G", "tensor")


def loadings_for(quantities) -> tuple[str, ...]:
    """The loadings to solve for the requested quantities: ``K`` alone needs one right-hand
    side, ``G`` one, both two, ``tensor`` all three."""
    quantities = set(quantities)
    if "tensor" in quantities:
        return ("K", "G", "S")
    return tuple(name for name in ("K", "G") if name in quantities)
