"""The contact element of Eqs. 12-15, vectorised over contacts (plain numpy).

A contact c = (p, q) joins a tail particle p and a head particle q, with branch vector
l = X^q - X^p and normal n = l/|l|. With the generalised displacements W of its two nodes
(Eq. 12: [u^p, w^p, u^q, w^q], the DOFs of granfem.dimension) the relative displacement
at the contact (Eq. 3) in contact coordinates is Delta_local = B W, B the kinematic rows of
the dimension (in 2D, W = [u_1^p, u_2^p, w^p, u_1^q, u_2^q, w^q] and

    B = [[-n_1, -n_2,    0,  n_1,  n_2,    0],      (normal)
         [-t_1, -t_2, -a^p,  t_1,  t_2, -a^q]]      (tangential, t = (-n_2, n_1))

where a^p, a^q are the lever arms). The element matrix is K = B^T diag(k_n, k_t) B, which is
Eq. 14 (tau^T K_local tau) written without the rotation matrices. The contact force on p is
f = k_n Delta_n n + k_t Delta_t t (Eq. 4), its moment on p is a^p f_t, and the generalised
load on the element's nodes is F = -K W (Eq. 13).

Lever arms (``lever_arm``):
- ``"radius"`` (the paper, default): a^p = R^p, a^q = R^q. For overlapping disks
  (|l| < R^p + R^q) a rigid rotation theta of the pair then strains the tangential spring
  by theta (|l| - R^p - R^q): the element is not exactly objective, by the overlap.
- ``"contact_point"``: the distance from each centre to the contact point,
  a^p = R^p |l| / (R^p + R^q); then a^p + a^q = |l| and rigid rotation is a null mode.

With k_t = 0 the rotations drop out: the element has only the translations of each particle
and B = [-n, n] (granfem.dimension.Dimension.kinematic_matrix).
"""

from __future__ import annotations

import numpy as np

LEVER_ARMS = ("radius", "contact_point")


def lever_arms(radius_p, radius_q, length, lever_arm: str = "radius") -> np.ndarray:
    """Lever arms (a^p, a^q), shape (M, 2: the two ends), for ``lever_arm`` in LEVER_ARMS."""
    if lever_arm == "radius":
        return np.column_stack([radius_p, radius_q]).astype(float)
    if lever_arm == "contact_point":
        s = length / (radius_p + radius_q)
        return np.column_stack([radius_p * s, radius_q * s])
    raise ValueError(f"lever_arm must be one of {LEVER_ARMS}, got {lever_arm!r}")


def contact_forces(springs: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(f_n, f_t...) in contact coordinates from the relative displacement Delta (Eq. 4)."""
    return delta * springs


def element_matrices(b: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """Element matrices K = B^T S B (Eq. 14), shape (M, width, width), exactly symmetric."""
    k = np.zeros((b.shape[0], b.shape[-1], b.shape[-1]))
    for row, spring in enumerate(springs):
        k += spring * (b[:, row, :, None] * b[:, row, None, :])
    return k
