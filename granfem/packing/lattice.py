"""Packings made without DEM: lattices of equal touching particles and their random
perturbation. In the triangular lattice of disks, and the simple cubic and face-centred
cubic lattices of spheres, every particle is a centre of symmetry and the second moment
of its contact normals is isotropic, so the uniform strain is exact (docs/three_d.md:
closed-form C11, C12, C44)."""

from __future__ import annotations

import numpy as np

from granfem.dimension import SPACE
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


# unit-cell sites and nearest-neighbour offsets (in cells) of the cubic lattices
_CUBIC = {
    "simple cubic": (np.zeros((1, SPACE)),
                     np.eye(SPACE)),
    "face-centred cubic": (np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.5, 0.0, 0.5],
                                     [0.0, 0.5, 0.5]]),
                           np.array([[0.5, 0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.0, 0.5],
                                     [0.5, 0.0, -0.5], [0.0, 0.5, 0.5], [0.0, 0.5, -0.5]])),
}


def cubic_lattice(kind: str, nx: int, ny: int, nz: int, radius: float = 0.5) -> Packing:
    """nx x ny x nz cells of a periodic cubic lattice of equal touching spheres, ``kind``
    in _CUBIC: simple cubic (cell 2 R, 6 neighbours) or face-centred cubic (cell 2 sqrt2 R,
    12 neighbours). Each contact is listed once, with the image of its head."""
    sites, offsets = _CUBIC[kind]
    cell = 2.0 * radius / np.linalg.norm(offsets[0])
    cells = np.array([nx, ny, nz])
    grid = np.array(np.meshgrid(*[np.arange(n) for n in cells], indexing="ij")).reshape(
        SPACE, -1).T
    # particle (cell c, site s) at (c + sites[s]) cell; numbered cell-major
    position = (grid[:, None, :] + sites[None, :, :]).reshape(-1, SPACE)
    key = {tuple(np.round(2 * p).astype(int)): i for i, p in enumerate(position)}
    pairs, shifts = [], []
    for offset in offsets:
        target = position + offset
        image = np.floor_divide(target, cells).astype(int)
        wrapped = target - image * cells
        pairs.append(np.column_stack([np.arange(len(position)),
                                      [key[tuple(np.round(2 * p).astype(int))] for p in wrapped]]))
        shifts.append(image)
    return Packing(box=cells * cell, x=position * cell, r=np.full(len(position), radius),
                   contacts=np.concatenate(pairs), shift=np.concatenate(shifts),
                   attrs={"kind": kind + " lattice", "cells": cells.tolist()}).validate()


def simple_cubic_lattice(nx: int, ny: int, nz: int, radius: float = 0.5) -> Packing:
    """The simple cubic lattice of :func:`cubic_lattice`."""
    return cubic_lattice("simple cubic", nx, ny, nz, radius)


def fcc_lattice(nx: int, ny: int, nz: int, radius: float = 0.5) -> Packing:
    """The face-centred cubic lattice of :func:`cubic_lattice`."""
    return cubic_lattice("face-centred cubic", nx, ny, nz, radius)


def perturbed_cubic_lattice(kind: str, n: int, seed: int = 0, jitter: float = 0.05,
                            radius_spread: float = 0.1, keep_fraction: float = 1.0) -> Packing:
    """A disordered 3D network for tests, as :func:`perturbed_lattice`: the cubic lattice
    of ``kind`` (n cells a side) with jittered centres and radii and a random subset of
    its contacts. Not a mechanical packing: only a contact network."""
    rng = np.random.default_rng(seed)
    base = cubic_lattice(kind, n, n, n)
    x = base.x + jitter * rng.uniform(-1.0, 1.0, base.x.shape)
    r = 0.5 * (1.0 + radius_spread * rng.uniform(-1.0, 1.0, len(x)))
    keep = rng.random(base.n_contacts) < keep_fraction
    return Packing(box=base.box, x=x, r=r, contacts=base.contacts[keep], shift=base.shift[keep],
                   attrs={"kind": "perturbed " + kind + " lattice", "seed": seed}).validate()
