"""Tiling a periodic packing k_x x k_y times: the same material in a bigger box.

Its exact moduli, mean-field moduli and statistics are those of the original (tested), so
tiling is a fair way to scale N in benchmarks. The tiled packing is valid by construction
when the original is (tested: it passes ``Packing.validate``)."""

from __future__ import annotations

import numpy as np

from granfem.errors import InputError
from granfem.packing.io import Packing

MAX_DOFS = 2**31 - 1  # PETSc's IntType here is 32-bit: three DOFs per particle must fit


def tile(packing: Packing, kx: int, ky: int | None = None) -> Packing:
    """Copy (i, j) of particle p is particle (i * ky + j) * N + p, shifted by (i Lx, j Ly)."""
    ky = kx if ky is None else ky
    n, box = packing.n_particles, packing.box
    if kx < 1 or ky < 1 or 3 * n * kx * ky > MAX_DOFS:
        raise InputError(packing.source, "packing.tile", f"copies kx, ky >= 1 with at most "
                         f"{MAX_DOFS // 3:,} particles in all (PETSc's 32-bit indices), got "
                         f"{kx} x {ky} copies of {n:,} particles")
    new_box = box * np.array([kx, ky])
    i, j = np.meshgrid(np.arange(kx), np.arange(ky), indexing="ij")
    i, j = i.ravel(), j.ravel()
    copy = i * ky + j
    x = (packing.x[None, :, :] + (np.column_stack([i, j]) * box)[:, None, :]).reshape(-1, 2)
    r = np.tile(packing.r, kx * ky)
    p, q = packing.contacts.T
    # the image of q seen from copy (i, j): cell (i + s_x, j + s_y) of the big lattice
    ci = i[:, None] + packing.shift[None, :, 0]
    cj = j[:, None] + packing.shift[None, :, 1]
    q_copy = np.mod(ci, kx) * ky + np.mod(cj, ky)
    contacts = np.column_stack([(copy[:, None] * n + p[None, :]).ravel(),
                                (q_copy * n + q[None, :]).ravel()])
    shift = np.column_stack([np.floor_divide(ci, kx).ravel(), np.floor_divide(cj, ky).ravel()])
    m = packing.n_contacts
    extra = {}
    for name, value in packing.extra.items():
        value = np.asarray(value)
        if value.shape[:1] == (m,):
            extra[name] = np.tile(value, (kx * ky,) + (1,) * (value.ndim - 1))
        elif value.shape[:1] == (n,):
            extra[name] = np.tile(value, (kx * ky,) + (1,) * (value.ndim - 1))
    attrs = {**packing.attrs, "tiled": [kx, ky]}
    # valid by construction from a valid packing: not validated again (seconds at 10^6)
    return Packing(box=new_box, x=x, r=r, contacts=contacts.astype(np.int64),
                   shift=shift.astype(np.int64), extra=extra, attrs=attrs,
                   source=f"{packing.source} tiled {kx}x{ky}")
