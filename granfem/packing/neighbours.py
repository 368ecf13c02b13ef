"""Periodic neighbour search: pairs of particles closer than their radii and a margin.

- ``periodic_pairs`` (scipy's cKDTree with ``boxsize``, any dimension d = x.shape[1]): the
  pairs (i < j) whose nearest-image distance is below r_i + r_j + a margin, sorted; the
  contact detection of :mod:`granfem.packing.readers` (LAMMPS dumps, ``x y r`` / ``x y z r``
  text) and the 3D minimiser (:mod:`granfem.generator.minimise`) use it.
- ``neighbour_pairs`` (numba cell lists, the plane): the same pairs for the 2D DEM
  (:mod:`granfem.generator.dem`, its Verlet skin as the margin); the numba helpers are shared
  with its force loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _wrap_one(x, i, box):
    for a in range(x.shape[1]):
        if x[i, a] < 0.0 or x[i, a] >= box[a]:
            x[i, a] -= box[a] * math.floor(x[i, a] / box[a])
            if x[i, a] >= box[a]:
                x[i, a] = 0.0


@njit(cache=True)
def _wrap(x, box):
    for i in range(x.shape[0]):
        _wrap_one(x, i, box)


@njit(cache=True, inline="always")
def _nearest_image(d, length):
    """``d - length * rint(d / length)`` for |d| < 1.5 length (neighbours: |d| << length)."""
    if d > 0.5 * length:
        return d - length
    if d < -0.5 * length:
        return d + length
    return d


@njit(cache=True)
def _cell_pairs(x, r, box, cutoff_extra, out_i, out_j, fill):
    """Count (fill=False) or write (fill=True) the pairs with |l| < r_i + r_j + cutoff_extra."""
    n = x.shape[0]
    rmax = 0.0
    for i in range(n):
        if r[i] > rmax:
            rmax = r[i]
    cs = 2.0 * rmax + cutoff_extra
    ncx = int(box[0] / cs)
    ncy = int(box[1] / cs)
    count = 0
    if ncx < 3 or ncy < 3:
        for i in range(n):
            for j in range(i + 1, n):
                dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
                dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
                rc = r[i] + r[j] + cutoff_extra
                if dx * dx + dy * dy < rc * rc:
                    if fill:
                        out_i[count] = i
                        out_j[count] = j
                    count += 1
        return count
    head = -np.ones(ncx * ncy, dtype=np.int64)
    nxt = -np.ones(n, dtype=np.int64)
    for i in range(n):
        cx = int(x[i, 0] / box[0] * ncx) % ncx
        cy = int(x[i, 1] / box[1] * ncy) % ncy
        c = cx + ncx * cy
        nxt[i] = head[c]
        head[c] = i
    offs = ((0, 0), (1, 0), (1, 1), (0, 1), (-1, 1))
    for cy in range(ncy):
        for cx in range(ncx):
            c = cx + ncx * cy
            for o in range(5):
                ox, oy = offs[o]
                c2 = (cx + ox) % ncx + ncx * ((cy + oy) % ncy)
                i = head[c]
                while i >= 0:
                    j = head[c2] if o > 0 else nxt[i]
                    while j >= 0:
                        dx = _nearest_image(x[j, 0] - x[i, 0], box[0])
                        dy = _nearest_image(x[j, 1] - x[i, 1], box[1])
                        rc = r[i] + r[j] + cutoff_extra
                        if dx * dx + dy * dy < rc * rc:
                            if fill:
                                if i < j:
                                    out_i[count] = i
                                    out_j[count] = j
                                else:
                                    out_i[count] = j
                                    out_j[count] = i
                            count += 1
                        j = nxt[j]
                    i = nxt[i]
    return count


def periodic_pairs(x, r, box, cutoff_extra):
    """Pairs (i < j) whose nearest-image distance is below r_i + r_j + cutoff_extra, sorted
    by (i, j), in any dimension d = x.shape[1] (x inside [0, box) or not: it is wrapped).

    Returns ``(i, j, l)`` with ``l = x[j] - x[i]`` taken to its nearest image (M, d)."""
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    if len(r) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, x.shape[1]))
    from scipy.spatial import cKDTree

    inside = np.mod(x, box)
    inside[inside >= box] = 0.0  # np.mod of a tiny negative coordinate can round to the box
    reach = 2.0 * float(r.max()) + float(cutoff_extra)
    pairs = cKDTree(inside, boxsize=box).query_pairs(reach, output_type="ndarray")
    pi, pj = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    l = inside[pj] - inside[pi]
    l -= box * np.rint(l / box)
    cutoff = r[pi] + r[pj] + cutoff_extra
    keep = np.einsum("mi,mi->m", l, l) < cutoff * cutoff
    pi, pj, l = pi[keep], pj[keep], l[keep]
    order = np.argsort(pi * len(r) + pj, kind="stable")
    return pi[order], pj[order], l[order]


def neighbour_pairs(x, r, box, cutoff_extra):
    """Pairs (i < j) whose nearest-image distance is below r_i + r_j + cutoff_extra, sorted."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    r = np.ascontiguousarray(r, dtype=np.float64)
    box = np.ascontiguousarray(box, dtype=np.float64)
    dummy = np.empty(0, dtype=np.int64)
    m = _cell_pairs(x, r, box, float(cutoff_extra), dummy, dummy, False)
    pi = np.empty(m, dtype=np.int64)
    pj = np.empty(m, dtype=np.int64)
    _cell_pairs(x, r, box, float(cutoff_extra), pi, pj, True)
    key = pi * len(r) + pj
    order = np.argsort(key, kind="stable")
    return pi[order], pj[order]


@njit(cache=True, inline="always")
def drift(x, v, disp, i, dt):
    """Particle i moves by v dt (also its displacement since the last rebuild, disp);
    returns |disp|^2 (the Verlet list is rebuilt when it grows past the skin)."""
    dxi = v[i, 0] * dt
    dyi = v[i, 1] * dt
    x[i, 0] += dxi
    x[i, 1] += dyi
    disp[i, 0] += dxi
    disp[i, 1] += dyi
    return disp[i, 0] ** 2 + disp[i, 1] ** 2
