#!/usr/bin/env python
"""Plot and tabulate a protocol map written by scripts/experiments/protocol_map.py (not a test).

    .venv/bin/python scripts/experiments/plot_protocol_map.py \
        scripts/results/protocol_map_N8000.jsonl \
        --png docs/protocol_map.png [--markdown]

One point per protocol: the mean over its seeds of the coordination Gamma (after rattlers
and filtering) against the packing fraction eta (all disks, filled; disks with contacts,
open), the seeds' range as error bars, the paper's two assemblies as stars. ``--markdown``
prints a table: mean and (min, max) over the seeds of Gamma, eta, eta of the disks with
contacts, rattlers (no contact; after filtering), contacts removed by filtering, DEM steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import OrderedDict
from pathlib import Path

import numpy as np

PAPER = [("paper Γ 3.53", 0.756, 3.53), ("paper Γ 4.08", 0.829, 4.08)]
COLUMNS = [("coordination", "Γ", 3, 1), ("packing_fraction", "η", 3, 1),
           ("packing_fraction_nonrattlers", "η (with contacts)", 3, 1),
           ("rattlers_no_contact", "rattlers, no contact %", 1, 100),
           ("rattlers_after_filtering", "rattlers, after filtering %", 1, 100),
           ("filter_removed_percent", "filtered %", 2, 1), ("steps", "steps", 0, 1)]


def load(path):
    groups = OrderedDict()
    for line in Path(path).read_text().splitlines():
        rec = json.loads(line)
        groups.setdefault(rec["label"], []).append(rec)
    return groups


def summary(recs, key, scale=1.0):
    vals = np.array([r[key] for r in recs if key in r], dtype=float) * scale
    return (vals.mean(), vals.min(), vals.max()) if len(vals) else (np.nan,) * 3


def markdown(groups):
    head = "| protocol | seeds | " + " | ".join(c[1] for c in COLUMNS) + " |"
    print(head)
    print("|" + "---|" * (len(COLUMNS) + 2))
    for label, recs in groups.items():
        ok = [r for r in recs if "error" not in r]
        cells = []
        for key, _, digits, scale in COLUMNS:
            m, lo, hi = summary(ok, key, scale)
            cells.append(f"{m:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})" if ok else "-")
        failed = len(recs) - len(ok)
        print(f"| {label} | {len(ok)}" + (f" (+{failed} failed)" if failed else "") + " | "
              + " | ".join(cells) + " |")


def plot(groups, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    colors = [plt.cm.tab20(i) for i in range(20)]
    for k, (label, recs) in enumerate(groups.items()):
        ok = [r for r in recs if "error" not in r]
        if not ok:
            continue
        c = colors[k % len(colors)]
        g = summary(ok, "coordination")
        for key, face in (("packing_fraction", c), ("packing_fraction_nonrattlers", "none")):
            e = summary(ok, key)
            ax.errorbar(e[0], g[0], xerr=[[e[0] - e[1]], [e[2] - e[0]]],
                        yerr=[[g[0] - g[1]], [g[2] - g[0]]], fmt="o", color=c, mfc=face,
                        ms=6, capsize=2, label=label if face != "none" else None)
    for text, eta, z in PAPER:
        ax.plot(eta, z, "k*", ms=14)
        ax.annotate(text, (eta, z), textcoords="offset points", xytext=(6, -12), fontsize=8)
    ax.set_xlabel("packing fraction η (filled: all disks; open: disks with contacts)")
    ax.set_ylabel("coordination Γ (after rattlers and filtering)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper left", ncol=2)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("jsonl")
    ap.add_argument("--png")
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args(argv)
    groups = load(a.jsonl)
    if a.markdown:
        markdown(groups)
    if a.png:
        plot(groups, a.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
