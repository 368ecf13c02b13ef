#!/usr/bin/env python
"""K(kt/kn) and G(kt/kn) of packings with different histories, side by side (not a test).

    for g in G408 G408f G353; do
        mpiexec -n 1 .venv/bin/python -m granfem inputs/history_${g}_N50000.toml --fresh
    done
    .venv/bin/python scripts/experiments/history_curves.py results/history_G408_N50000 \
        results/history_G408f_N50000 results/history_G353_N50000 --png docs/k_history.png

Reads each run's results.csv (the global solve's stress-based moduli), prints a Markdown
table of K/kn and G/kn per kt/kn with the ratios K(1)/K(kt_min), G(1)/G(kt_min), and plots
both moduli against kt/kn (log-log).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def load(folder):
    rows = {}
    with open(Path(folder) / "results.csv") as f:
        for rec in csv.DictReader(f):
            if rec["method"] == "global" and rec["predictor"] == "stress":
                rows[float(rec["kt_over_kn"])] = (float(rec["K"]), float(rec["G"]))
    meta = {}
    js = Path(folder) / "results.json"
    if js.exists():
        stats = json.loads(js.read_text()).get("metadata", {}).get("network", {})
        meta = {k: stats.get(k) for k in ("coordination", "packing_fraction")}
    return dict(sorted(rows.items())), meta


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--png")
    a = ap.parse_args(argv)
    runs = {Path(f).name.replace("history_", ""): load(f) for f in a.folders}
    kts = sorted({k for rows, _ in runs.values() for k in rows})
    print("| kt/kn | " + " | ".join(f"{n} K/kn | {n} G/kn" for n in runs) + " |")
    print("|---|" + "---|---|" * len(runs))
    for kt in kts:
        cells = []
        for rows, _ in runs.values():
            K, G = rows.get(kt, (float("nan"),) * 2)
            cells.append(f"{K:.4g} | {G:.4g}")
        print(f"| {kt:g} | " + " | ".join(cells) + " |")
    cells = []
    for rows, _ in runs.values():
        lo, hi = rows[min(rows)], rows[max(rows)]
        cells.append(f"{hi[0] / lo[0]:.3g} | {hi[1] / lo[1]:.3g}")
    print(f"| ratio {max(kts):g} / {min(kts):g} | " + " | ".join(cells) + " |")
    if a.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
        for name, (rows, _) in runs.items():
            kt = list(rows)
            for ax, col in zip(axes, (0, 1)):
                ax.loglog(kt, [rows[k][col] for k in kt], "o-", ms=4, label=name)
        for ax, lab in zip(axes, ("K / kn", "G / kn")):
            ax.set_xlabel("kt / kn")
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        fig.suptitle("exact moduli (global solve), 50,000 disks")
        fig.tight_layout()
        Path(a.png).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.png, dpi=130)
    return 0


if __name__ == "__main__":
    sys.exit(main())
