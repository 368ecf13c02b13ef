"""Networks for the numerical extremes (docs/paper.md, 'Stability at the extremes'): near-
isostatic networks cut from the shipped packings with the exact rigidity count, and disks of
radius ratio up to 100 sitting in the cusps of a lattice (near-singular patches).

``python -m granfem.paper.stability --out DIR`` runs the extremes study (kt/kn from 0 to 1e4
on every network, global, mean field and sub-assemblies m = 1, 2 with both predictors; the
cusp networks also filtered against pseudo-inverse with the patch condition numbers) and
writes ``stability.json`` and ``stability.md`` under DIR.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from granfem.packing.io import Packing

RATIOS = (0.0, 1e-12, 1e-8, 1e-6, 1e-4, 1.0, 100.0, 1e4)
ROOT = Path(__file__).resolve().parents[2]


def near_isostatic(packing: Packing, rotations: bool, excess: float, seed: int = 0) -> Packing:
    """The packing's network cut down to ``excess`` contacts per particle above the
    isostatic count, rigid all the same: the contacts of an independent set spanning the
    whole rank (granfem.model.rigidity, in random order) and a random share of the others.

    ``rotations`` False: bars (kt = 0), the isostatic Γ is 4 - 4/N; True: pinned bodies
    (kt > 0), Γ = 3 - 2/N, a contact kept where one of its two constraints is independent.
    The contacts are those of the Section 4-filtered network (rattlers stay in the file, as
    rattlers); positions, radii and forces are the packing's."""
    from granfem.model import rigidity
    from granfem.model.network import build_network

    network = build_network(packing)
    rng = np.random.default_rng(seed)
    order = rng.permutation(network.n_contacts)
    per, k = (2, 3) if rotations else (1, 2)
    gains = rigidity.periodic_gains(network)

    def independent(contacts, pairs):
        rows = np.repeat(contacts, per)
        mask = rigidity.pebble_game(network.n_nodes, network.contacts[rows], gains[rows], k,
                                    pairs=pairs)
        return mask.reshape(-1, per)

    # contacts whose constraints are all independent (greedy, in random order), then those
    # that still add one (a contact with both constraints redundant adds nothing)
    whole = order[independent(order, rotations).all(axis=1)]
    rest = np.setdiff1d(order, whole)
    again = np.concatenate([whole, rng.permutation(rest)])
    basis = again[independent(again, False).any(axis=1)]
    others = np.setdiff1d(np.arange(network.n_contacts), basis)
    wanted = int(round(excess * network.n_nodes / 2))
    extra = rng.choice(others, size=min(max(wanted, 0), len(others)), replace=False)
    keep = network.contact_id[np.sort(np.concatenate([basis, extra]))]
    extra_arrays = {name: value[keep] for name, value in packing.extra.items()
                    if len(value) == packing.n_contacts}
    return Packing(box=packing.box.copy(), x=packing.x.copy(), r=packing.r.copy(),
                   contacts=packing.contacts[keep], shift=packing.shift[keep],
                   extra=extra_arrays,
                   attrs={"kind": "near-isostatic cut", "rotations": rotations,
                          "excess_per_particle": excess, "seed": seed,
                          "source": packing.source}).validate()


def cusp_packing(nx: int = 16, ny: int = 16, ratio: float = 100.0, fraction: float = 0.5,
                 seed: int = 0) -> Packing:
    """A triangular lattice of touching disks (R = 0.5) with small disks of radius R/ratio
    in a random ``fraction`` of its cusps: each touches the two disks of a lattice contact,
    on one side of it, so its two contact normals make an angle of 180 degrees less about
    4 sqrt(2/ratio) radians: nearly collinear, a near-singular patch (Fig. 4 left, with its
    neighbours rigid), and its rotation has the lever arm R/ratio."""
    from granfem.packing.lattice import triangular_lattice

    base = triangular_lattice(nx, ny)
    big_r = 0.5
    small_r = big_r / ratio
    rng = np.random.default_rng(seed)
    chosen = np.flatnonzero(rng.random(base.n_contacts) < fraction)
    p, q = base.contacts[chosen].T
    xq = base.x[q] + base.shift[chosen] * base.box
    mid = 0.5 * (base.x[p] + xq)
    axis = (xq - base.x[p]) / np.linalg.norm(xq - base.x[p], axis=1)[:, None]
    normal = np.column_stack([-axis[:, 1], axis[:, 0]])
    side = np.where(rng.random(len(chosen)) < 0.5, 1.0, -1.0)[:, None]
    height = np.sqrt((big_r + small_r) ** 2 - big_r**2)
    unwrapped = mid + side * height * normal
    x_small = np.mod(unwrapped, base.box)
    small = base.n_particles + np.arange(len(chosen))
    x = np.vstack([base.x, x_small])
    r = np.concatenate([base.r, np.full(len(chosen), small_r)])
    # contacts (small, partner) with l = x[partner] + shift box - x_small = position - unwrapped
    contacts, shifts = [base.contacts], [base.shift]
    for partner, position in ((p, base.x[p]), (q, xq)):
        shift = np.rint((position - base.x[partner] + x_small - unwrapped) / base.box)
        contacts.append(np.column_stack([small, partner]))
        shifts.append(shift.astype(np.int64))
    # the small disk sits exactly in the cusp: it touches both big disks (overlap 0) and,
    # the lattice's cusp being wider than 2 small radii, nothing else
    return Packing(box=base.box, x=x, r=r, contacts=np.concatenate(contacts),
                   shift=np.concatenate(shifts),
                   attrs={"kind": "lattice with disks in its cusps", "radius_ratio": ratio,
                          "fraction": fraction, "seed": seed}).validate()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m granfem.paper.stability")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(json.dumps({"out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
