#!/usr/bin/env python
"""Experiment (not a test): variants of the frictionless pressure search, counted in DEM steps.

    NUMBA_NUM_THREADS=1 .venv/bin/python scripts/experiments/search_experiments.py \
        --n 8000 --seeds 1 2 3 \
        --variants base fine_near slope07 jam3k all --out scripts/results/search_G408_N8000.jsonl

G408 spends most of its steps in the relaxations of the pressure search
(:mod:`granfem.generator.search`) after the first jammed state; each restarts FIRE from rest.
The variants change how the search picks its next state, nothing in the DEM:

* ``base``: the shipped search;
* ``fine_near``: once a jammed static state is within ``FINE_NEAR`` (relative pressure) of the
  target, the next relaxation goes to the final tolerance at once (the shipped search relaxes
  it to the coarse one first, then again to the final one);
* ``slope07``: the first step along the jammed branch uses 0.7 x the affine slope bound
  instead of the bound (the relaxed bulk modulus is softer than the affine one);
* ``jam3k``: the near-jamming check after 3,000 relaxation steps instead of 10,000;
* ``all``: the three together.

A variant's steps are deterministic (not a timing); its time is steps x the cost per step.
Each run appends one JSON line: variant, seed, steps, relaxations, Γ, η, P, residual, wall.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from granfem.generator import protocol  # noqa: E402
from granfem.generator.generate import generate  # noqa: E402
from granfem.generator.search import PressureSearch, is_jammed  # noqa: E402

FINE_NEAR = 0.3
SLOPE_FACTOR = 0.7


class Variant(PressureSearch):
    fine_near = False
    slope_factor = 1.0

    def along_jammed_branch(self) -> float:
        eta_new = super().along_jammed_branch()
        now = self.history[-1]
        first = not any(is_jammed(h, self.target) and h["eta"] != now["eta"]
                        for h in self.history[:-1])
        if first and self.slope_factor != 1.0:  # the parent stepped with the bound itself
            step = eta_new - now["eta"]
            eta_new = now["eta"] + step / self.slope_factor
            lo, hi = self.lo, self.hi
            if lo is not None and hi is not None and not lo["eta"] < eta_new < hi["eta"]:
                eta_new = 0.5 * (lo["eta"] + hi["eta"])
        if self.fine_near and abs(now["pressure"] / self.target - 1.0) <= FINE_NEAR:
            self.fine = True  # the next relaxation goes to the final tolerance
        return eta_new


VARIANTS = {
    "base": ({}, {}),
    "fine_near": ({"fine_near": True}, {}),
    "slope07": ({"slope_factor": SLOPE_FACTOR}, {}),
    "jam3k": ({}, {"jam_check_steps": 3000}),
    "all": ({"fine_near": True, "slope_factor": SLOPE_FACTOR}, {"jam_check_steps": 3000}),
}


def run(variant: str, n: int, seed: int, preset: str) -> dict:
    attrs, params = VARIANTS[variant]
    protocol.PressureSearch = type(f"Search_{variant}", (Variant,), attrs)
    t = time.perf_counter()
    pk = generate({"preset": preset, "n": n, "seed": seed, **params}, progress=False)
    wall = time.perf_counter() - t
    at = pk.attrs
    return {"variant": variant, "preset": preset, "N": n, "seed": seed, "steps": at["steps"],
            "relaxations": len(at["relaxations"]),
            "relaxation_steps": [h["steps"] for h in at["relaxations"]],
            "gamma": at["stat_coordination"], "eta": at["stat_packing_fraction"],
            "rattlers": at["stat_rattlers_after_filtering"], "pressure": at["stat_pressure"],
            "residual": at["stat_residual"], "wall_s": wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--preset", default="G408")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--out", required=True, help="JSON lines, appended")
    a = ap.parse_args(argv)
    generate({"preset": "G429", "n": 200}, progress=False)  # warm numba's cache
    for seed in a.seeds:
        for variant in a.variants:
            row = run(variant, a.n, seed, a.preset)
            with open(a.out, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"{variant:>10} seed {seed}: {row['steps']:7d} steps, {row['relaxations']} "
                  f"relaxations, Gamma {row['gamma']:.3f}, eta {row['eta']:.4f}, "
                  f"P {row['pressure']:.3e}, {row['wall_s']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
