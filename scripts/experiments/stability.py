"""Networks for the numerical extremes (docs/paper.md, 'Stability at the extremes'): near-
isostatic networks cut from the shipped packings with the exact rigidity count, and disks of
radius ratio up to 100 sitting in the cusps of a lattice (near-singular patches).

``python scripts/experiments/stability.py --out DIR [--dim 3]`` runs the extremes study
(kt/kn from 0 to 1e4 on every network, global, mean field and sub-assemblies m = 1, 2 with
both predictors; the cusp networks, pockets in 3D, also filtered against pseudo-inverse with
the patch condition numbers) and writes ``stability.json`` and ``stability.md`` under DIR.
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
    whole rank (in random order) and a random share of the others.

    In the plane the independent set comes from the pebble game (granfem.model.rigidity):
    ``rotations`` False: bars (kt = 0), the isostatic Γ is 4 - 4/N; True: pinned bodies
    (kt > 0), Γ = 3 - 2/N, a contact kept where one of its two constraints is independent.
    In 3D from the numerical rank (:func:`independent_contacts_by_rank`): Γ about 6 for
    central forces, about 4 with rotations. The contacts are those of the Section
    4-filtered network (rattlers stay in the file, as rattlers); positions, radii and forces
    are the packing's."""
    from granfem.model.network import build_network

    network = build_network(packing)
    rng = np.random.default_rng(seed)
    order = rng.permutation(network.n_contacts)
    if network.dim.pebble_game:
        basis = _pebble_basis(network, order, rotations, rng)
    else:
        basis = independent_contacts_by_rank(network, order, rotations)
    return _cut(packing, network, basis, excess, rng, rotations, seed)


def independent_contacts_by_rank(network, order, rotations: bool, block: int = 64,
                                 rtol: float = 1e-9) -> np.ndarray:
    """Contacts (in ``order``) whose kinematic rows (granfem.dimension) add to the rank
    of those taken before: first those all of whose rows are independent, then those that
    still add one. Each contact's rows are orthogonalised (twice, for stability) against an
    orthonormal basis of the rows taken so far, by blocks of ``block`` contacts against the
    basis and one by one within a block; what is left of them has a new direction where a
    singular value exceeds ``rtol`` of the largest entry of B. Dense: for networks of up to
    some hundred particles (n DOFs x rank doubles)."""
    from granfem.solvers.assembly import Assembly, ContactLaw

    system = Assembly(network, ContactLaw(1.0, 1.0 if rotations else 0.0))
    contacts = np.arange(network.n_contacts)
    b, dofs = system.kinematics(contacts), system.contact_dofs(contacts)
    k, n = b.shape[1], system.layout.n_dofs
    tol = rtol * float(np.abs(b).max())
    basis, rank = np.zeros((n, n)), 0
    taken = np.zeros(network.n_contacts, dtype=bool)
    for whole in (True, False):
        for chunk in np.array_split(np.asarray(order), max(1, len(order) // block)):
            chunk = chunk[~taken[chunk]]
            rows = np.zeros((len(chunk), k, n))
            for slot, c in enumerate(chunk):
                rows[slot][:, dofs[c]] = b[c]
            for _ in range(2):
                rows -= (rows @ basis[:, :rank]) @ basis[:, :rank].T
            start = rank  # the directions taken within this block
            for slot, c in enumerate(chunk):
                left = rows[slot]
                for _ in range(2):
                    left = left - (left @ basis[:, start:rank]) @ basis[:, start:rank].T
                _, sigma, vt = np.linalg.svd(left, full_matrices=False)
                fresh = sigma > tol
                if fresh.all() if whole else fresh.any():
                    basis[:, rank:rank + fresh.sum()] = vt[fresh].T
                    rank += int(fresh.sum())
                    taken[c] = True
    return np.flatnonzero(taken)


def _pebble_basis(network, order, rotations, rng):
    """The plane's independent set by the periodic pebble game (granfem.model.rigidity)."""
    from granfem.model import rigidity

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
    return again[independent(again, False).any(axis=1)]


def _cut(packing, network, basis, excess, rng, rotations, seed) -> Packing:
    """The network's ``basis`` contacts and ``excess`` per particle of the others."""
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


def pocket_packing(ratio: float = 100.0, cells: int = 3, overlap: float = 0.15,
                   fraction: float = 0.2, seed: int = 0) -> Packing:
    """The 3D counterpart of :func:`cusp_packing`: an FCC lattice of spheres (R = 0.5)
    pressed together until neighbours overlap by ``overlap`` of a diameter, so that every
    triangle of mutual neighbours bounds a pocket, and small spheres of radius R/``ratio``
    in a random ``fraction`` of the pockets, each touching the three spheres of its
    triangle (a two-contact sphere would turn about the line through its contacts, so three
    is the fewest that hold one with kt > 0). Its contact normals are nearly coplanar (the
    pocket is shallow: h = sqrt((R + r)^2 - s^2/3) above the triangle, s the spacing), a
    near-singular patch, and its rotation has the lever arm R/ratio. Contacts are the
    overlapping pairs (granfem.packing.readers.detect_contacts)."""
    from granfem.packing.lattice import fcc_lattice
    from granfem.packing.readers import detect_contacts

    big_r, small_r = 0.5, 0.5 / ratio
    base = fcc_lattice(cells, cells, cells, big_r)
    scale = 1.0 - overlap
    box, x = base.box * scale, base.x * scale
    spacing = 2.0 * big_r * scale
    height = np.sqrt((big_r + small_r) ** 2 - spacing**2 / 3.0)
    offsets = [[] for _ in range(base.n_particles)]  # each sphere's neighbour branches
    branch = (base.branch() * scale)
    for (p, q), l in zip(base.contacts, branch):
        offsets[p].append(l)
        offsets[q].append(-l)
    rng = np.random.default_rng(seed)
    seen, small = set(), []
    for i, near in enumerate(offsets):
        near = np.array(near)
        for a in range(len(near)):
            for b in range(a + 1, len(near)):
                if abs(np.linalg.norm(near[a] - near[b]) - spacing) > 1e-9 * spacing:
                    continue  # not a triangle of mutual neighbours
                normal = np.cross(near[a], near[b])
                normal /= np.linalg.norm(normal)
                for side in (1.0, -1.0):
                    spot = np.mod(x[i] + (near[a] + near[b]) / 3.0 + side * height * normal,
                                  box)
                    key = tuple(np.round(spot / spacing, 6) % np.round(box / spacing, 6))
                    if key not in seen:
                        seen.add(key)
                        small.append(spot)
    small = np.array(small)[rng.random(len(small)) < fraction]
    # keep small spheres apart from one another (two in facing pockets would touch)
    kept = []
    for spot in small:
        gaps = [np.linalg.norm((spot - o) - box * np.rint((spot - o) / box)) for o in kept]
        if all(g > 4 * small_r for g in gaps):
            kept.append(spot)
    x = np.vstack([x, np.array(kept).reshape(-1, 3)])
    r = np.concatenate([base.r, np.full(len(kept), small_r)])
    contacts, shift, _ = detect_contacts(x, r, box, tol=1e-9)
    return Packing(box=box, x=x, r=r, contacts=contacts, shift=shift,
                   attrs={"kind": "FCC lattice with spheres in its pockets",
                          "radius_ratio": ratio, "overlap": overlap, "fraction": fraction,
                          "seed": seed}).validate()


def run_study(folder: Path, packing, ratios, filtering=True, singular="filter",
              orders=(1, 2), diagnostics=True) -> tuple[list[dict], dict]:
    """granfem.study.run on one network (one process); returns (records, metadata)."""
    from granfem import scene as scenes
    from granfem.packing.io import write_packing
    from granfem.study import run

    folder.mkdir(parents=True, exist_ok=True)
    if not isinstance(packing, (str, Path)):
        write_packing(folder / "packing.h5", packing)
        packing = folder / "packing.h5"
    (folder / "scene.toml").write_text(
        f'[packing]\nfile = "{packing}"\nfilter = {str(filtering).lower()}\n[contact]\n'
        f'kt_over_kn = {list(ratios)}\n[analysis]\nmethods = ["global", "mean_field", '
        f'"mean_field_exact", "subassembly"]\norders = {list(orders)}\nsingular = '
        f'"{singular}"\ndiagnostics = {str(diagnostics).lower()}\n[output]\ndir = "out"\n')
    records = run(scenes.load(folder / "scene.toml"), fresh=True)
    meta = json.loads((folder / "out" / "results.json").read_text())["metadata"]
    return records, meta


def rows(label: str, records, meta) -> list[dict]:
    """One row per kt/kn: the exact moduli and their residual's state, the floppy counts,
    the mean field and the m = 2 predictions with their flags, the patches' conditioning."""
    out = []
    for kt in sorted({r["kt_over_kn"] for r in records}):
        at = [r for r in records if r["kt_over_kn"] == kt]
        exact = next(r for r in at if r["method"] == "global" and r["predictor"] == "stress")
        mean = next(r for r in at if r["method"] == "mean_field")
        sub = {(r["order"], r["predictor"]): r for r in at if r["method"] == "subassembly"}
        states = sorted({v["state"] for v in exact["residual"].values()})
        worst = max(max(v.get("residual_force", 0), v.get("residual_moment", 0))
                    for v in exact["residual"].values())
        floor = max(v.get("floor", 0) or 0 for v in exact["residual"].values())
        m2 = sub.get((2, "stress"), {})
        cond = (m2.get("diagnostics") or {}).get("condition", {})
        out.append({"network": label, "coordination": meta["packing"]["coordination"],
                    "kt_over_kn": kt, "K": exact["K"], "G": exact["G"],
                    "residual": worst, "residual_floor": floor, "state": "/".join(states),
                    "floppy_exact": exact.get("floppy_modes_exact"),
                    "floppy_mumps": exact.get("floppy_modes"),
                    "maxwell": exact.get("maxwell_floppy_modes"),
                    "K_eq21": mean["K"], "G_eq21": mean["G"],
                    "K_m2_stress": m2.get("K"), "G_m2_stress": m2.get("G"),
                    "K_m2_energy": sub.get((2, "energy"), {}).get("K"),
                    "G_m2_energy": sub.get((2, "energy"), {}).get("G"),
                    "flags": sorted({f for r in sub.values() for f in r.get("flags", [])}),
                    "condition_median": cond.get("quantiles", {}).get("median"),
                    "condition_max": cond.get("quantiles", {}).get("max"),
                    "patches_above_1e8": cond.get("count_above_1e8")})
    return out


def networks_3d() -> list[tuple[str, object, bool]]:
    """(label, packing or file, filtering) of the extremes study in 3D (tests/data: jammed
    frictionless spheres made by granfem.generator.minimise)."""
    from granfem.packing.io import read_packing

    data = ROOT / "tests" / "data"
    small = read_packing(data / "spheres_N120.h5")
    return [("spheres N = 300 (z 6.09)", data / "spheres_N300.h5", True),
            ("spheres N = 2,000 (z 6.11)", ROOT / "inputs" / "packing_spheres_N2000.h5", True),
            ("N = 120 cut to 6 - 6/N + (kt = 0 rigid)",
             near_isostatic(small, rotations=False, excess=0.02), False),
            ("N = 120 cut to 4 - 2/N + (rigid with rotations)",
             near_isostatic(small, rotations=True, excess=0.05), False)] + [
            (f"FCC pockets, radius ratio {ratio:g}", pocket_packing(ratio=ratio), True)
            for ratio in (10.0, 100.0)]


def networks() -> list[tuple[str, object, bool]]:
    """(label, packing or file, filtering) of the extremes study."""
    from granfem.packing.io import read_packing
    from granfem.packing.lattice import triangular_lattice

    out = [(f"{name} (2,000 disks)", ROOT / "inputs" / f"packing_{name}_N2000.h5", True)
           for name in ("G353", "G408", "G408f", "G429")]
    out.append(("G408 rigid cut to 4.003 (kt = 0 rigid)",
                near_isostatic(read_packing(ROOT / "inputs" / "packing_G408_N2000.h5"),
                               rotations=False, excess=0.005), False))
    out.append(("G353 cut to 3.06 (rigid with rotations)",
                near_isostatic(read_packing(ROOT / "inputs" / "packing_G353_N2000.h5"),
                               rotations=True, excess=0.02), False))
    out.append(("triangular lattice 8 x 8", triangular_lattice(8, 8), True))
    for ratio in (10.0, 100.0):
        out.append((f"lattice cusps, radius ratio {ratio:g}", cusp_packing(ratio=ratio), True))
    return out


def cusp_comparison(folder: Path, ratio: float, ratios=(1e-4, 0.5, 1e4),
                    dim: int = 2) -> list[dict]:
    """Plain patch solves against the pseudo-inverse on the cusp network (the pocket network
    in 3D): per kt/kn and m, the relative difference of the moduli and the patches'
    condition numbers."""
    packing = cusp_packing(ratio=ratio) if dim == 2 else pocket_packing(ratio=ratio)
    plain, _ = run_study(folder / "plain", packing, ratios)
    pinv, _ = run_study(folder / "pinv", packing, ratios, filtering=False, singular="pinv")
    other = {(r["kt_over_kn"], r["order"], r["predictor"]): r for r in pinv
             if r["method"] == "subassembly"}
    out = []
    for rec in plain:
        if rec["method"] != "subassembly":
            continue
        twin = other[(rec["kt_over_kn"], rec["order"], rec["predictor"])]
        cond = rec["diagnostics"]["condition"]
        out.append({"radius_ratio": ratio, "kt_over_kn": rec["kt_over_kn"],
                    "order": rec["order"], "predictor": rec["predictor"],
                    "K": rec["K"], "G": rec["G"],
                    "K_pinv_minus_plain": (twin["K"] - rec["K"]) / rec["K"],
                    "G_pinv_minus_plain": (twin["G"] - rec["G"]) / rec["G"],
                    "condition_median": cond["quantiles"]["median"],
                    "condition_max": cond["quantiles"]["max"],
                    "discarded_modes": twin["diagnostics"]["patches"]["discarded_modes"]})
    return out


def markdown(table: list[dict], cusps: list[dict]) -> str:
    lines = ["| network | Γ | kt/kn | K/kn | G/kn | residual (state) | floppy: exact / MUMPS / "
             "Maxwell | K, G Eq. 21 | m = 2 stress K, G | m = 2 energy K, G | patch condition "
             "median / max | flags |", "|" + "---|" * 12]
    for r in table:
        lines.append(
            f"| {r['network']} | {r['coordination']:.3f} | {r['kt_over_kn']:g} | {r['K']:.4g} | "
            f"{r['G']:.4g} | {r['residual']:.1e} ({r['state']}) | {r['floppy_exact']} / "
            f"{r['floppy_mumps']} / {r['maxwell']} | {r['K_eq21']:.3g}, {r['G_eq21']:.3g} | "
            f"{r['K_m2_stress']:.4g}, {r['G_m2_stress']:.4g} | {r['K_m2_energy']:.4g}, "
            f"{r['G_m2_energy']:.4g} | {r['condition_median']:.3g} / {r['condition_max']:.3g} | "
            f"{'; '.join(r['flags'])} |")
    lines += ["", "| radius ratio | kt/kn | m | predictor | K/kn | G/kn | pinv - plain, K | "
              "pinv - plain, G | condition median / max | modes dropped by pinv |",
              "|" + "---|" * 10]
    for c in cusps:
        lines.append(f"| {c['radius_ratio']:g} | {c['kt_over_kn']:g} | {c['order']} | "
                     f"{c['predictor']} | {c['K']:.5g} | {c['G']:.5g} | "
                     f"{c['K_pinv_minus_plain']:.1e} | {c['G_pinv_minus_plain']:.1e} | "
                     f"{c['condition_median']:.3g} / {c['condition_max']:.3g} | "
                     f"{c['discarded_modes']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python scripts/experiments/stability.py")
    ap.add_argument("--out", required=True)
    ap.add_argument("--dim", type=int, choices=(2, 3), default=2,
                    help="the disks' study (2, default) or the spheres' (3)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table = []
    for i, (label, packing, filtering) in enumerate(networks() if a.dim == 2 else
                                                     networks_3d()):
        records, meta = run_study(out / f"net{i:02d}", packing, RATIOS, filtering=filtering)
        table += rows(label, records, meta)
    cusps = []
    for ratio in (10.0, 100.0):
        cusps += cusp_comparison(out / f"cusp{ratio:g}", ratio, dim=a.dim)
    (out / "stability.json").write_text(json.dumps({"extremes": table, "cusps": cusps},
                                                   indent=1))
    (out / "stability.md").write_text(markdown(table, cusps))
    print(markdown(table, cusps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
