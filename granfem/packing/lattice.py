"""Packings made without DEM: the triangular lattice of equal touching disks (an exact
test case: every particle is a centre of symmetry, so the uniform strain is exact) and
its random perturbation."""

from __future__ import annotations

import numpy as np

from granfem.packing.io import Packing


def triangular_lattice(nx: int, ny: int, radius: float = 0.5, overlap: float = 0.0) -> Packing:
    """nx x ny disks on a periodic triangular lattice (ny even), spacing 2 radius (1 - overlap).

    Every disk touches its six neighbours; contacts are listed once with their images."""
    if ny % 2:
        raise ValueError("ny must be even for a periodic triangular lattice")
    d = 2.0 * radius * (1.0 - overlap)
    h = d * np.sqrt(3.0) / 2.0
    box = np.array([nx * d, ny * h])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x = np.column_stack([(i + 0.5 * (j % 2)) * d, j * h])
    index = lambda a, b: (a % nx) * ny + (b % ny)  # noqa: E731
    pairs, shifts = [], []
    # three neighbours per particle: east, north-east, north-west (depending on row parity)
    for di_even, di_odd, dj in ((1, 1, 0), (0, 1, 1), (-1, 0, 1)):
        di = np.where(j % 2 == 0, di_even, di_odd)
        a, b = i + di, j + dj
        pairs.append(np.column_stack([index(i, j), index(a, b)]))
        shifts.append(np.column_stack([np.floor_divide(a, nx), np.floor_divide(b, ny)]))
    contacts, shift = np.concatenate(pairs), np.concatenate(shifts)
    return Packing(box=box, x=x, r=np.full(len(x), radius), contacts=contacts, shift=shift,
                   attrs={"kind": "triangular lattice", "nx": nx, "ny": ny}).validate()


def perturbed_lattice(nx: int, ny: int, seed: int = 0, jitter: float = 0.1,
                      radius_spread: float = 0.1, keep_fraction: float = 1.0) -> Packing:
    """A disordered network for tests: the triangular lattice with jittered centres and
    radii, and (``keep_fraction`` < 1) a random subset of its contacts. Not a mechanical
    packing (no DEM, forces not balanced): only a contact network."""
    rng = np.random.default_rng(seed)
    base = triangular_lattice(nx, ny)
    x = base.x + jitter * rng.uniform(-1.0, 1.0, base.x.shape)
    r = 0.5 * (1.0 + radius_spread * rng.uniform(-1.0, 1.0, len(x)))
    keep = rng.random(base.n_contacts) < keep_fraction
    return Packing(box=base.box, x=x, r=r, contacts=base.contacts[keep], shift=base.shift[keep],
                   attrs={"kind": "perturbed triangular lattice", "seed": seed}).validate()
