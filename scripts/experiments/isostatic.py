"""What sets K(1)/K(kt -> 0) at equal Γ (Section 5.5, Fig. 9: the paper's ~40 at Γ 4.08):
networks of the same coordination that differ in where their redundant contacts are.

- the shipped packings as they are (frictionless G408, G429; frictional G408f);
- *rigid cuts* (``near_isostatic`` of scripts/experiments/stability.py): a packing's network
  with contacts removed, but only redundant ones, so that it stays rigid with central
  forces, down to Γ = 4 + excess;
- *random cuts*: contacts removed at random (rigidity not kept) down to the same Γ.

For each: the exact K and G (global solve) at kt/kn = 0, 1e-6, 1e-4, 1e-2, 1, the exact
floppy-mode count at kt = 0 and, on 2,000-disk networks, the softest modes of the central-force
stiffness (dense eigenvalues, the two translations left out).

    python scripts/experiments/isostatic.py --out DIR [--n 2000|50000]   (docs/paper.md)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

RATIOS = (0.0, 1e-6, 1e-4, 1e-2, 1.0)
ROOT = Path(__file__).resolve().parents[2]
DENSE_MAX_NODES = 5000  # softest modes from dense eigenvalues up to this size


def random_cut(packing, coordination: float, seed: int = 0):
    """The Section 4-filtered network of ``packing`` with contacts removed at random down to
    the coordination number ``coordination`` over its particles (rattlers stay in the file
    as rattlers)."""
    from granfem.model.network import build_network
    from granfem.packing.io import Packing

    network = build_network(packing)
    wanted = int(round(coordination * network.n_nodes / 2))
    rng = np.random.default_rng(seed)
    keep = network.contact_id[np.sort(rng.choice(network.n_contacts, wanted, replace=False))]
    extra = {k: v[keep] for k, v in packing.extra.items() if len(v) == packing.n_contacts}
    return Packing(box=packing.box.copy(), x=packing.x.copy(), r=packing.r.copy(),
                   contacts=packing.contacts[keep], shift=packing.shift[keep], extra=extra,
                   attrs={"kind": "random cut", "coordination": coordination,
                          "seed": seed}).validate()


def networks(n: int) -> list[tuple[str, object, str]]:
    """(label, packing, how it was made) for the experiment at ``n`` disks."""
    from stability import near_isostatic  # scripts/experiments/stability.py, beside this file

    from granfem.packing.io import read_packing

    read = {name: read_packing(ROOT / "inputs" / f"packing_{name}_N{n}.h5")
            for name in ("G408", "G408f", "G429")}
    out = [(name, pk, "the packing (Section 4 filtering)") for name, pk in read.items()]
    for source in ("G429", "G408"):
        for coordination in (4.08, 4.04, 4.01):
            if source == "G408" and coordination >= 4.08:
                continue
            out.append((f"{source} rigid cut to {coordination}",
                        near_isostatic(read[source], rotations=False, excess=coordination - 4),
                        "redundant contacts removed at random, rigid at kt = 0"))
    for coordination in (4.2, 4.08):
        out.append((f"G429 random cut to {coordination}", random_cut(read["G429"], coordination),
                    "contacts removed at random"))
    return out


def softest_modes(network) -> dict:
    """The smallest eigenvalues of the kt = 0 stiffness of the network (dense), over kn, with
    the two translations left out: how close to floppy the central-force network is."""
    import scipy.sparse as sp
    from mpi4py import MPI

    from granfem.solvers.assembly import ContactLaw
    from granfem.solvers.petsc import GlobalSystem

    system = GlobalSystem(network, ContactLaw(1.0, 0.0), MPI.COMM_SELF)
    ai, aj, av = system.matrix.getValuesCSR()
    eig = np.linalg.eigvalsh(sp.csr_matrix((av, aj, ai)).toarray())[2:]
    system.destroy()
    return {"lambda_min": float(eig[0]), "below_1e-4": int(np.sum(eig < 1e-4)),
            "below_1e-6": int(np.sum(eig < 1e-6)), "lambda_10": float(eig[min(9, len(eig) - 1)])}


def measure(label, packing, how, folder: Path) -> dict:
    """The kt sweep of one network (global solve): the packings filtered as in Section 4,
    the cuts as built (they are cut from the filtered networks)."""
    from granfem import scene as scenes
    from granfem.packing.io import write_packing
    from granfem.study import run

    folder.mkdir(parents=True, exist_ok=True)
    write_packing(folder / "packing.h5", packing)
    (folder / "scene.toml").write_text(
        f'[packing]\nfile = "packing.h5"\nfilter = {str("cut" not in label).lower()}\n'
        f'[contact]\nkt_over_kn = '
        f'{list(RATIOS)}\n[analysis]\nmethods = ["global", "mean_field"]\ndiagnostics = true\n'
        f'[output]\n'
        f'dir = "out"\n')
    records = run(scenes.load(folder / "scene.toml"), fresh=True)
    exact = {r["kt_over_kn"]: r for r in records if r["method"] == "global"
             and r["predictor"] == "stress"}
    row = {"label": label, "how": how,
           "coordination": float(json.loads((folder / "out" / "results.json").read_text())
                                 ["metadata"]["packing"]["coordination"]),
           "floppy_modes_exact_kt0": exact[0.0]["floppy_modes_exact"],
           "K": {str(k): exact[k]["K"] for k in RATIOS},
           "G": {str(k): exact[k]["G"] for k in RATIOS}}
    row["K_ratio_1_to_0"] = exact[1.0]["K"] / exact[0.0]["K"] if exact[0.0]["K"] else None
    row["K_ratio_1_to_1e-6"] = exact[1.0]["K"] / exact[1e-6]["K"]
    from granfem.model.network import build_network
    from granfem.paper.bounds import summary

    network = build_network(packing, filtering="cut" not in label)
    row["force_bound"] = summary(network, RATIOS)
    if packing.n_particles <= DENSE_MAX_NODES:
        row["softest"] = softest_modes(network)
    return row


def markdown(rows: list[dict], n: int) -> str:
    lines = [f"| network ({n:,} disks) | Γ | floppy at kt = 0 | K(0) | K(1e-6) | K(1e-2) | K(1) "
             f"| K(1)/K(0) | K(1)/K(1e-6) | G(0) | G(1) | K_s(0) from the forces "
             f"| normal-force imbalance | softest λ/kn at kt = 0 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        k, g = r["K"], r["G"]
        ratio = f"{r['K_ratio_1_to_0']:.3g}" if r["K_ratio_1_to_0"] else "-"
        soft = f"{r['softest']['lambda_min']:.2e}" if "softest" in r else "-"
        fb = r.get("force_bound") or {}
        bound = f"{fb['K_lower'][0]:.4g}" if fb and fb["K_lower"] else "-"
        unbalanced = f"{fb['imbalance_normal_only']:.2g}" if fb else "-"
        lines.append(f"| {r['label']} | {r['coordination']:.3f} | {r['floppy_modes_exact_kt0']} "
                     f"| {k['0.0']:.4g} | {k['1e-06']:.4g} | {k['0.01']:.4g} | {k['1.0']:.4g} "
                     f"| {ratio} | {r['K_ratio_1_to_1e-6']:.3g} | {g['0.0']:.3g} "
                     f"| {g['1.0']:.3g} | {bound} | {unbalanced} | {soft} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python scripts/experiments/isostatic.py")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=2000, choices=(2000, 50000))
    a = ap.parse_args(argv)
    out = Path(a.out)
    rows = []
    for i, (label, packing, how) in enumerate(networks(a.n)):
        rows.append(measure(label, packing, how, out / f"n{a.n}_{i:02d}"))
    (out / f"isostatic_N{a.n}.json").write_text(json.dumps(rows, indent=1))
    (out / f"isostatic_N{a.n}.md").write_text(markdown(rows, a.n))
    print(markdown(rows, a.n))
    return 0


if __name__ == "__main__":
    sys.exit(main())
