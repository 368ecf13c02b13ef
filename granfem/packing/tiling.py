"""Tiling a periodic packing k_1 x ... x k_d times: the same material in a bigger box.

Its exact moduli, mean-field moduli and statistics are those of the original (tested), so
tiling is a fair way to scale N in benchmarks. The tiled packing is valid by construction
when the original is (tested: it passes ``Packing.validate``). One code path for every
dimension d = x.shape[1]: the copies are the cells of a k_1 x ... x k_d lattice."""

from __future__ import annotations

import numpy as np

from granfem.errors import InputError
from granfem.packing.io import Packing

MAX_DOFS = 2**31 - 1  # PETSc's IntType here is 32-bit: every DOF of every particle must fit


def dofs_per_particle(d: int) -> int:
    """The most DOFs a particle can have: d translations and d (d - 1) / 2 rotations."""
    return d * (d + 1) // 2


def tile_counts(packing: Packing, counts) -> tuple[int, ...]:
    """The copies per axis as a length-d tuple: one count for every axis, or d of them
    (``[kx, ky]`` in 2D, ``[kx, ky, kz]`` in 3D); anything else is an InputError naming
    ``packing.tile``."""
    d = packing.dim
    counts = tuple(int(k) for k in np.atleast_1d(counts))
    if len(counts) == 1:
        counts = counts * d
    if len(counts) != d:
        raise InputError(packing.source, "packing.tile", f"{d} copy counts, one per axis of "
                         f"the {d}D packing (x of shape (N, {d})), got {list(counts)}")
    return counts


def tile(packing: Packing, kx, *more: int) -> Packing:
    """``tile(packing, k)`` (k copies along every axis), ``tile(packing, kx, ky)`` (2D),
    ``tile(packing, (k_1, ..., k_d))``.

    Copy c = (c_1, ..., c_d) of particle p is particle index(c) * N + p with index(c) the
    row-major (C order) number of the cell, shifted by c * box; in 2D copy (i, j) is
    (i * ky + j) * N + p, as before."""
    counts = tile_counts(packing, (kx, *more) if more else kx)
    d, n, box = packing.dim, packing.n_particles, packing.box
    copies = int(np.prod(counts))
    max_particles = MAX_DOFS // dofs_per_particle(d)
    if min(counts) < 1 or dofs_per_particle(d) * n * copies > MAX_DOFS:
        raise InputError(packing.source, "packing.tile", f"copies >= 1 along each axis with "
                         f"at most {max_particles:,} particles in all (PETSc's 32-bit "
                         f"indices), got {' x '.join(map(str, counts))} copies of {n:,} "
                         f"particles")
    k = np.array(counts)
    cells = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"),
                     axis=-1).reshape(-1, d)  # (copies, d), row-major: cell index = row
    copy = np.arange(copies)
    x = (packing.x[None, :, :] + (cells * box)[:, None, :]).reshape(-1, d)
    r = np.tile(packing.r, copies)
    p, q = packing.contacts.T
    # the image of q seen from cell c: cell c + s of the big lattice, wrapped
    seen = cells[:, None, :] + packing.shift[None, :, :]  # (copies, M, d)
    q_copy = np.ravel_multi_index(tuple(np.mod(seen, k).transpose(2, 0, 1)), counts)
    contacts = np.column_stack([(copy[:, None] * n + p[None, :]).ravel(),
                                (q_copy * n + q[None, :]).ravel()])
    shift = np.floor_divide(seen, k).reshape(-1, d)
    m = packing.n_contacts
    extra = {}
    for name, value in packing.extra.items():
        value = np.asarray(value)
        if value.shape[:1] in ((m,), (n,)):
            extra[name] = np.tile(value, (copies,) + (1,) * (value.ndim - 1))
    attrs = {**packing.attrs, "tiled": list(counts)}
    # valid by construction from a valid packing: not validated again (seconds at 10^6)
    return Packing(box=box * k, x=x, r=r, contacts=contacts.astype(np.int64),
                   shift=shift.astype(np.int64), extra=extra, attrs=attrs,
                   source=f"{packing.source} tiled {'x'.join(map(str, counts))}")
