"""Section 4's measure of static equilibrium, one definition for every caller.

"The maximum resultant force and moment (i.e. the deviations from equilibrium), measured
relative to the average normal force (and the average particle radius for the moment
equilibrium equation)":

    force ratio  = max_p |F^p|         / <|f_n|>
    moment ratio = max_p |M^p| / (<|f_n|> R-bar)

with F^p, M^p the resultant force and moment on particle p, <|f_n|> the mean magnitude of
the normal force over the contacts that carry one (f_n != 0; a DEM neighbour list also
holds pairs that do not touch) and R-bar the mean radius of the particles counted.

The measure is split in two so that distributed callers can reduce the parts over ranks
(max, max, sum, sum) before forming the ratios. Both functions are plain numpy that numba
also compiles: the DEM's kernels call ``numba.njit(residual_parts)``, the same code.
"""

from __future__ import annotations

import numpy as np


def residual_parts(force, moment, normal_force):
    """(max_p |F^p|, max_p |M^p|, sum_c |f_n^c|, contacts with f_n != 0).

    force (n, d) resultant forces, moment (n,) magnitudes of the resultant moments (an empty
    array without rotations), normal_force (m,) the normal contact forces."""
    fmax = 0.0
    if force.shape[0] > 0:
        square = np.zeros(force.shape[0])
        for k in range(force.shape[1]):
            square += force[:, k] ** 2
        fmax = float(np.max(np.sqrt(square)))
    mmax = float(np.max(np.abs(moment))) if moment.shape[0] > 0 else 0.0
    loaded = normal_force != 0.0
    return fmax, mmax, float(np.sum(np.abs(normal_force[loaded]))), int(np.sum(loaded))


def section4_residual(max_force, max_moment, sum_normal_force, loaded, mean_radius):
    """(force ratio, moment ratio) of Section 4 from the (reduced) parts.

    With no loaded contact the ratios are 0 where the resultants vanish too and inf
    otherwise (a residual relative to no force at all)."""
    if loaded == 0 or sum_normal_force == 0.0:
        return (0.0 if max_force == 0.0 else np.inf), (0.0 if max_moment == 0.0 else np.inf)
    mean = sum_normal_force / loaded
    return max_force / mean, max_moment / (mean * mean_radius)


def residual(force, moment, normal_force, mean_radius) -> tuple[float, float]:
    """Section 4's (force ratio, moment ratio) of arrays held in one process."""
    force = np.asarray(force, dtype=np.float64)
    if force.ndim != 2:
        raise ValueError(f"resultant forces of shape (n, d), got {force.shape}")
    moment = np.asarray(moment if moment is not None else np.zeros(0), dtype=np.float64).ravel()
    parts = residual_parts(force, moment, np.asarray(normal_force, dtype=np.float64).ravel())
    ratios = section4_residual(*parts, float(mean_radius))
    return float(ratios[0]), float(ratios[1])
