"""The initial state of a generation: a dilute gas of disks at rest, by random sequential
addition in a square periodic box."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granfem.dimension import PLANE
from granfem.generator.params import GenerationError

D = PLANE  # a gas of disks: positions (n, D)


def radii(n, psd="lognormal", mean_diameter=1.0, cv=0.25, seed=0, d_max=0.0):
    """N radii: ``psd`` 'lognormal' or 'uniform' diameters with mean ``mean_diameter`` and
    std/mean ``cv`` (cv = 0: all equal). ``d_max`` > 0 (lognormal): the tail is cut, the
    diameters above ``d_max`` x the mean redrawn, then all rescaled to the mean (the std/mean
    is then a little below ``cv``)."""
    if psd == "lognormal" and d_max > 0:
        rng = np.random.default_rng(seed)
        s = math.sqrt(math.log1p(cv * cv))
        d = rng.lognormal(-0.5 * s * s, s, n)
        while np.any(d > d_max):
            big = d > d_max
            d[big] = rng.lognormal(-0.5 * s * s, s, int(big.sum()))
        return 0.5 * mean_diameter * d / d.mean()
    if psd == "uniform":
        half = math.sqrt(3.0) * cv * mean_diameter
        rng = np.random.default_rng(seed)
        return 0.5 * rng.uniform(mean_diameter - half, mean_diameter + half, n)
    return lognormal_radii(n, mean_diameter, cv, seed)


def lognormal_radii(n, mean_diameter=1.0, cv=0.25, seed=0):
    """N radii from a lognormal law with std/mean = cv and mean diameter ``mean_diameter``."""
    s = math.sqrt(math.log1p(cv * cv))
    rng = np.random.default_rng(seed)
    return rng.lognormal(math.log(0.5 * mean_diameter) - 0.5 * s * s, s, n)


@njit(cache=True)
def _rsa(r, L, seed):
    """Random sequential addition of disks (in the given order) in a periodic square L x L."""
    np.random.seed(seed)
    n = len(r)
    x = np.zeros((n, D))
    cs = 2.0 * r.max()
    nc = max(1, int(L / cs))
    cs = L / nc
    head = -np.ones(nc * nc, np.int64)
    nxt = -np.ones(n, np.int64)
    for i in range(n):
        px = 0.0
        py = 0.0
        cx = 0
        cy = 0
        placed = False
        for _ in range(1000000):
            px = np.random.random() * L
            py = np.random.random() * L
            cx = int(px / cs) % nc
            cy = int(py / cs) % nc
            ok = True
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    j = head[(cx + ox) % nc + nc * ((cy + oy) % nc)]
                    while j >= 0 and ok:
                        dx = x[j, 0] - px
                        dy = x[j, 1] - py
                        dx -= L * np.rint(dx / L)
                        dy -= L * np.rint(dy / L)
                        if dx * dx + dy * dy < (r[i] + r[j]) ** 2:
                            ok = False
                        j = nxt[j]
            if ok:
                placed = True
                break
        if not placed:
            return x, i
        x[i, 0] = px
        x[i, 1] = py
        c = cx + nc * cy
        nxt[i] = head[c]
        head[c] = i
    return x, n


def initial_gas(p: dict):
    """(x, r, box) of the dilute gas: RSA at packing fraction eta0 (larger disks placed first),
    disks then numbered along rows of the box."""
    r = radii(p["n"], p["psd"], p["mean_diameter"], p["cv"], p["seed"], p["d_max"])
    order = np.argsort(-r, kind="stable")
    L = math.sqrt(np.pi * np.sum(r ** 2) / p["eta0"])
    x_sorted, placed = _rsa(np.ascontiguousarray(r[order]), L, p["seed"])
    if placed < len(r):
        raise GenerationError("generate", "eta0", f"a gas fraction that random sequential "
                              f"addition can place: only {placed} of {len(r)} disks at eta0 = "
                              f"{p['eta0']}; use a smaller eta0")
    # number the disks along rows of cells (2 mean diameters high, boustrophedon) so that
    # neighbours are close in memory: the force loop then runs from cache
    h = 2.0 * p["mean_diameter"]
    row = np.floor(x_sorted[:, 1] / h).astype(np.int64)
    col = np.where(row % 2 == 0, x_sorted[:, 0], L - x_sorted[:, 0])
    spatial = np.lexsort((col, row))
    return x_sorted[spatial].copy(), np.ascontiguousarray(r[order][spatial]), np.array([L, L])
