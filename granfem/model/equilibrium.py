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
(max, max, sum, sum) before forming the ratios: ``residual_parts`` (numba, callable from
numba kernels and from Python alike) and ``section4_residual``.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def residual_parts(force, moment, normal_force):
    """(max_p |F^p|, max_p |M^p|, sum_c |f_n^c|, contacts with f_n != 0).

    force (n, 2) resultant forces, moment (n,) resultant moments (zeros, or an empty
    array, without rotations), normal_force (m,) the normal contact forces."""
    fmax = 0.0
    for i in range(force.shape[0]):
        f = math.sqrt(force[i, 0] ** 2 + force[i, 1] ** 2)
        if f > fmax:
            fmax = f
    mmax = 0.0
    for i in range(moment.shape[0]):
        if abs(moment[i]) > mmax:
            mmax = abs(moment[i])
    total = 0.0
    loaded = 0
    for c in range(normal_force.shape[0]):
        if normal_force[c] != 0.0:
            total += abs(normal_force[c])
            loaded += 1
    return fmax, mmax, total, loaded


@numba.njit(cache=True)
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
    force = np.ascontiguousarray(force, dtype=np.float64).reshape(-1, 2)
    moment = np.ascontiguousarray(moment if moment is not None else np.zeros(0),
                                  dtype=np.float64).ravel()
    parts = residual_parts(force, moment,
                           np.ascontiguousarray(normal_force, dtype=np.float64).ravel())
    ratios = section4_residual(*parts, float(mean_radius))
    return float(ratios[0]), float(ratios[1])
