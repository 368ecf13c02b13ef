"""The Section 4 filter in 3D against the exact floppy-mode count (docs/filtering_3d.md).

``check``: diluted perturbed FCC (3 cells a side, 108 spheres) and simple cubic (4 a side,
64) networks from floppy to rigid, and the unperturbed lattices. For each network: what
each criterion removed; for every removed cluster its own floppy modes with the rest of the
unfiltered network held (k_t = 0 and k_t > 0, numerical rank, contact-point arms); the whole
network's floppy modes (rank, Maxwell) before and after filtering, and whether
F_raw = F_filtered + sum of the clusters' modes (it is <= always). Prints a markdown summary.

``time``: the whole rank count (rank_count) on perturbed FCC networks of growing size at
keep 0.5 (z ~ 6), k_t = 0 and k_t > 0: seconds and the dense matrix's size.

    python scripts/experiments/filtering_3d.py check [--seeds 10] [--json FILE]
    python scripts/experiments/filtering_3d.py time [--cells 3 4 5 6]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

FCC, SC = "face-centred cubic", "simple cubic"


def networks(seeds: int):
    """(label, packing) of the check: diluted perturbed lattices, and the perfect ones."""
    from granfem.packing.lattice import fcc_lattice, perturbed_cubic_lattice, simple_cubic_lattice

    for keep in (0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.7):
        for seed in range(seeds):
            yield f"FCC keep {keep}", perturbed_cubic_lattice(FCC, 3, seed=seed,
                                                              keep_fraction=keep)
    for keep in (0.8, 0.9, 1.0):
        for seed in range(seeds):
            yield f"SC keep {keep}", perturbed_cubic_lattice(SC, 4, seed=seed,
                                                             keep_fraction=keep)
    yield "FCC perfect", fcc_lattice(3, 3, 3)
    yield "SC perfect", simple_cubic_lattice(4, 4, 4)


def examine(label, packing) -> dict:
    """The filter's removals, each cluster's own modes and the counts before and after."""
    from granfem.dimension import of_packing
    from granfem.model import rigidity
    from granfem.model.network import build_network, network_of
    from granfem.packing.filtering import filter_contacts, removed_clusters

    dim = of_packing(packing)
    result = filter_contacts(packing.n_particles, packing.contacts, dim)
    raw = build_network(packing, filtering=False)
    node_of = np.full(packing.n_particles, -1)
    node_of[raw.particle] = np.arange(raw.n_nodes)
    clusters = []
    for cluster in removed_clusters(packing.n_particles, packing.contacts, result):
        held = np.ones(raw.n_nodes, dtype=bool)
        held[node_of[cluster]] = False
        own = [rigidity.rank_count(raw, r, held=held) for r in (False, True)]
        clusters.append({"criteria": sorted(set(result.removed_by[cluster].tolist())),
                         "size": len(cluster),
                         "modes": [c.floppy_modes for c in own],
                         "sigma_min_kt": own[1].smallest_nonzero})
    filtered = network_of(packing, result) if result.active.any() else None
    counts = {}
    for rotations in (False, True):
        before = rigidity.rank_count(raw, rotations)
        after = rigidity.rank_count(filtered, rotations) if filtered else None
        own = sum(c["modes"][rotations] for c in clusters)
        counts["kt>0" if rotations else "kt=0"] = {
            "raw": before.floppy_modes, "maxwell_raw": before.maxwell_floppy_modes,
            "filtered": after.floppy_modes if after else 0,
            "maxwell_filtered": after.maxwell_floppy_modes if after else 0,
            "clusters_own": own,
            "equal": before.floppy_modes == (after.floppy_modes if after else 0) + own,
            "gap": [before.largest_zero, before.smallest_nonzero]}
    return {"label": label, "particles": raw.n_nodes,
            "coordination_raw": raw.coordination,
            "coordination_filtered": filtered.coordination if filtered else 0.0,
            "removed_contacts": result.removed_contacts, "clusters": clusters,
            "counts": counts}


def summary(rows) -> str:
    """A markdown table per label, and the totals the docs quote."""
    lines = ["| networks | N | z raw | z filtered | removed (c1/c2/c3 contacts) | clusters "
             "| F kt=0 raw -> filtered | F kt>0 raw -> filtered | F_raw = F_f + own |",
             "|---|---|---|---|---|---|---|---|---|"]
    labels = list(dict.fromkeys(r["label"] for r in rows))
    for label in labels:
        group = [r for r in rows if r["label"] == label]
        removed = np.sum([list(r["removed_contacts"].values()) for r in group], axis=0)
        f = {k: (sum(r["counts"][k]["raw"] for r in group),
                 sum(r["counts"][k]["filtered"] for r in group)) for k in ("kt=0", "kt>0")}
        equal = sum(all(r["counts"][k]["equal"] for k in f) for r in group)
        lines.append(f"| {label} ({len(group)}) | {group[0]['particles']} | "
                     f"{np.mean([r['coordination_raw'] for r in group]):.2f} | "
                     f"{np.mean([r['coordination_filtered'] for r in group]):.2f} | "
                     f"{'/'.join(str(int(v)) for v in removed)} | "
                     f"{sum(len(r['clusters']) for r in group)} | {f['kt=0'][0]} -> "
                     f"{f['kt=0'][1]} | {f['kt>0'][0]} -> {f['kt>0'][1]} | "
                     f"{equal}/{len(group)} |")
    clusters = [c for r in rows for c in r["clusters"]]
    first = [c for c in clusters if c["criteria"] == [0]]
    pairs = [c for c in clusters if c["criteria"] == [1] and c["size"] == 2]
    triples = [c for c in clusters if c["criteria"] == [0, 2] and c["size"] == 3]
    mixed = [c for c in clusters if c not in first + pairs + triples]
    gaps = [r["counts"][k]["gap"] for r in rows for k in ("kt=0", "kt>0")]

    def held(group):
        """Mechanisms with k_t > 0 among ``group``, and the held ones' smallest singular values."""
        sigma = [c["sigma_min_kt"] for c in group if c["modes"][1] == 0]
        text = f"{sum(c['modes'][1] >= 1 for c in group)}/{len(group)}"
        return text + (f" (the held ones' smallest singular value over the largest: "
                       f"{min(sigma):.2g} to {max(sigma):.2g}, median {np.median(sigma):.2g})"
                       if sigma else "")

    lines += ["",
              f"- {len(rows)} networks, {len(clusters)} removed clusters: {len(first)} by "
              f"criterion 1 alone, {len(pairs)} criterion-2 pairs, {len(triples)} criterion-3 "
              f"triples (r and its two d-contact neighbours), {len(mixed)} mixed or larger.",
              f"- k_t = 0: clusters with at least one floppy mode of their own: "
              f"{sum(c['modes'][0] >= 1 for c in clusters)}/{len(clusters)}.",
              f"- k_t > 0, clusters with a floppy mode of their own: criterion 1's "
              f"{held(first)}; pairs {held(pairs)}; triples {held(triples)}; mixed "
              f"{held(mixed)}.",
              f"- networks with F_raw = F_filtered + own modes at both k_t: "
              f"{sum(all(r['counts'][k]['equal'] for k in ('kt=0', 'kt>0')) for r in rows)}"
              f"/{len(rows)}.",
              f"- rank gap: largest zero singular value {max(g[0] for g in gaps):.1e}, "
              f"smallest non-zero {min(g[1] for g in gaps):.1e} (over the largest)."]
    return "\n".join(lines)


def timing(cells) -> list[dict]:
    """Seconds of rank_count on perturbed FCC networks at keep 0.5, k_t = 0 and > 0."""
    from granfem.model import rigidity
    from granfem.model.network import build_network
    from granfem.packing.lattice import perturbed_cubic_lattice

    out = []
    for n in cells:
        network = build_network(perturbed_cubic_lattice(FCC, n, seed=0, keep_fraction=0.5))
        for rotations in (False, True):
            t0 = time.perf_counter()
            count = rigidity.rank_count(network, rotations)
            out.append({"spheres": network.n_nodes, "rotations": rotations,
                        "dofs": count.dofs, "constraints": count.constraints,
                        "dense_MB": 8e-6 * count.dofs * count.constraints,
                        "seconds": time.perf_counter() - t0,
                        "floppy_modes": count.floppy_modes})
            print(json.dumps(out[-1]), flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    check = sub.add_parser("check")
    check.add_argument("--seeds", type=int, default=10)
    check.add_argument("--json", default=None)
    tm = sub.add_parser("time")
    tm.add_argument("--cells", type=int, nargs="+", default=[3, 4, 5, 6])
    a = ap.parse_args()
    if a.what == "time":
        timing(a.cells)
        return
    rows = [examine(label, packing) for label, packing in networks(a.seeds)]
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    print(summary(rows))


if __name__ == "__main__":
    main()
