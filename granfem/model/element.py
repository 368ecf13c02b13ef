"""The contact element of Eqs. 12-15, vectorised over contacts (plain numpy).

A contact c = (p, q) joins a tail particle p and a head particle q, with branch vector
l = X^q - X^p, normal n = l/|l| and tangent t = (-n_2, n_1). With the generalised
displacements W = [u_1^p, u_2^p, w^p, u_1^q, u_2^q, w^q] (Eq. 12) the relative displacement
at the contact (Eq. 3) in contact coordinates is Delta_local = B W with

    B = [[-n_1, -n_2,    0,  n_1,  n_2,    0],      (normal)
         [-t_1, -t_2, -a^p,  t_1,  t_2, -a^q]]      (tangential)

where a^p, a^q are the lever arms. The element matrix is K = B^T diag(k_n, k_t) B, which is
Eq. 14 (tau^T K_local tau) written without the rotation matrices. The contact force on p is
f = k_n Delta_n n + k_t Delta_t t (Eq. 4), its moment on p is a^p f_t, and the
generalised load on the element's nodes is F = -K W (Eq. 13).

Lever arms (``lever_arm``):
- ``"radius"`` (the paper, default): a^p = R^p, a^q = R^q. For overlapping disks
  (|l| < R^p + R^q) a rigid rotation theta of the pair then strains the tangential spring
  by theta (|l| - R^p - R^q): the element is not exactly objective, by the overlap.
- ``"contact_point"``: the distance from each centre to the contact point,
  a^p = R^p |l| / (R^p + R^q); then a^p + a^q = |l| and rigid rotation is a null mode.

With k_t = 0 the rotations drop out: the element has 2 DOF per particle (u_1, u_2) and
B = [-n, n].
"""

from __future__ import annotations

import numpy as np

LEVER_ARMS = ("radius", "contact_point")


def contact_frames(branch: np.ndarray):
    """Unit normal n = l/|l|, tangent t = (-n_2, n_1) and length |l| for each branch vector."""
    length = np.linalg.norm(branch, axis=1)
    normal = branch / length[:, None]
    tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
    return normal, tangent, length


def lever_arms(radius_p, radius_q, length, lever_arm: str = "radius") -> np.ndarray:
    """Lever arms (a^p, a^q), shape (M, 2), for ``lever_arm`` in LEVER_ARMS."""
    if lever_arm == "radius":
        return np.column_stack([radius_p, radius_q]).astype(float)
    if lever_arm == "contact_point":
        s = length / (radius_p + radius_q)
        return np.column_stack([radius_p * s, radius_q * s])
    raise ValueError(f"lever_arm must be one of {LEVER_ARMS}, got {lever_arm!r}")


def kinematic_matrix(normal, tangent, arm, rotations: bool = True) -> np.ndarray:
    """B of Delta_local = B W: shape (M, 2, 6) with rotations, (M, 1, 4) without."""
    m = len(normal)
    if not rotations:
        b = np.zeros((m, 1, 4))
        b[:, 0, 0:2], b[:, 0, 2:4] = -normal, normal
        return b
    b = np.zeros((m, 2, 6))
    b[:, 0, 0:2], b[:, 0, 3:5] = -normal, normal
    b[:, 1, 0:2], b[:, 1, 3:5] = -tangent, tangent
    b[:, 1, 2], b[:, 1, 5] = -arm[:, 0], -arm[:, 1]
    return b


def spring_stiffness(kn: float, kt: float, rotations: bool) -> np.ndarray:
    """diag(k_n, k_t) of Eq. 4 in contact coordinates (only k_n without rotations)."""
    return np.array([kn, kt]) if rotations else np.array([kn])


def contact_forces(springs: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(f_n, f_t) in contact coordinates from the relative displacement Delta (Eq. 4)."""
    return delta * springs


def element_matrices(b: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """Element matrices K = B^T S B (Eq. 14), shape (M, d, d), exactly symmetric."""
    k = np.zeros((b.shape[0], b.shape[2], b.shape[2]))
    for row, spring in enumerate(springs):
        k += spring * (b[:, row, :, None] * b[:, row, None, :])
    return k


def average_element_matrix(kn: float, kt: float, mean_radius: float) -> np.ndarray:
    """The orientation-averaged element matrix K-bar of Eq. 22 (6 x 6), E(theta) = 1/(2 pi)."""
    a = 0.5 * (kn + kt)
    rr = mean_radius**2 * kt
    k = np.zeros((6, 6))
    for i in (0, 1):
        k[i, i] = k[i + 3, i + 3] = a
        k[i, i + 3] = k[i + 3, i] = -a
    k[2, 2] = k[5, 5] = k[2, 5] = k[5, 2] = rr
    return k


def average_kinematics(m: int, kn: float, kt: float, mean_radius: float, rotations: bool):
    """(B-bar, S-bar) with B-bar^T S-bar B-bar = K-bar of Eq. 22 for each of ``m`` contacts:
    rows u^q - u^p (both components, stiffness (k_n + k_t)/2) and, with rotations,
    w^p + w^q (stiffness R-bar^2 k_t). Shapes (m, 3, 6) and (3,), or (m, 2, 4) and (2,)."""
    d = 3 if rotations else 2
    b = np.zeros((m, d, 2 * d))
    for i in (0, 1):
        b[:, i, i], b[:, i, d + i] = -1.0, 1.0
    springs = [0.5 * (kn + kt)] * 2
    if rotations:
        b[:, 2, 2] = b[:, 2, 5] = 1.0
        springs.append(mean_radius**2 * kt)
    return b, np.array(springs)


def affine_relative_displacement(alpha, branch, normal, tangent, arm, rotations=True):
    """Delta^alpha in contact coordinates, (M, 2) or (M, 1): B U^{alpha,c} of Eqs. 16-17.

    The mean field moves particle centres by alpha X and rotates every particle by
    Omega-bar = (alpha_21 - alpha_12)/2 (Eq. 10). With X^q = X^p + l (wrap-around, Eq. 17)
    the result depends only on the branch vector: Delta_n = n . (alpha l) and
    Delta_t = t . (alpha l) - (a^p + a^q) Omega-bar.
    """
    alpha = np.asarray(alpha, dtype=float)
    al = branch @ alpha.T
    dn = np.einsum("mi,mi->m", normal, al)
    if not rotations:
        return dn[:, None]
    spin = 0.5 * (alpha[1, 0] - alpha[0, 1])
    dt = np.einsum("mi,mi->m", tangent, al) - arm.sum(axis=1) * spin
    return np.column_stack([dn, dt])
