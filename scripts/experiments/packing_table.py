#!/usr/bin/env python
"""Statistics of the shipped packings beside the paper's (Section 4), and their E(theta) plots.

    .venv/bin/python scripts/experiments/packing_table.py [inputs/packing_*.h5 ...] [--plots DIR]

Prints a Markdown table; statistics are recomputed from each file (Gamma after rattler removal
and filtering; eta of all disks and of the disks with contacts; rattlers with no contact, the
paper's count, and after filtering; contacts removed by filtering, pressure, fabric anisotropy,
Section 4's residual from the stored forces, force and moment; sliding contacts) plus the
generation time stored in the file.
"""

from __future__ import annotations

import argparse
import glob
import sys
from pathlib import Path

from granfem.generator.plotting import plot_contact_distribution
from granfem.generator.statistics import packing_statistics
from granfem.packing.io import read_packing

PAPER = {"G353": "Γ 3.53, η 0.756, rattlers 8 %, filtering removed 1.5 %",
         "G408": "Γ 4.08, η 0.829, rattlers 2 %, filtering removed 0.3 %",
         "G408f": "Γ 4.08, η 0.829, rattlers 2 %, filtering removed 0.3 % (frictionless)",
         "G429": "Γ 4.29 (η, rattlers not given)"}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="*")
    ap.add_argument("--plots", help="write E(theta) polar plots (PNG) into this directory")
    a = ap.parse_args(argv)
    here = Path(__file__).resolve().parents[2]
    files = a.files or sorted(glob.glob(str(here / "inputs" / "packing_G*_N*.h5")))
    print("| file | N | Γ | η (all disks) | η (disks with contacts) | rattlers: no contact "
          "| rattlers: after filtering | removed by filtering | P/kn | fabric anisotropy "
          "| residual (force / moment) | sliding contacts | generation time | paper |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for f in files:
        p = read_packing(f)
        s = packing_statistics(p)
        name = Path(f).name.split("_")[1]
        t = p.attrs.get("time_s")
        print(f"| {Path(f).name} | {s['N']} | {s['coordination']:.3f} | "
              f"{s['packing_fraction']:.3f} | {s['packing_fraction_nonrattlers']:.3f} | "
              f"{100 * s['rattlers_no_contact']:.1f} % | "
              f"{100 * s['rattlers_after_filtering']:.1f} % | "
              f"{s['filter_removed_percent']:.2f} % | {s['pressure']:.2e} | "
              f"{s['fabric_anisotropy']:.3f} | {s['residual_force']:.1e} / "
              f"{s['residual_moment']:.1e} | {s['sliding_contacts']} | "
              + (f"{t:.0f} s" if t is not None else "") + f" | {PAPER.get(name, '')} |")
        if a.plots:
            plot_contact_distribution(p, Path(a.plots) / f"E_theta_{Path(f).stem}.png",
                                      title=f"{Path(f).stem}: Γ = {s['coordination']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
