"""Packing generation protocols (placeholder; filled below)."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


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
    x = np.zeros((n, 2))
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
