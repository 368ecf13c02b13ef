#!/usr/bin/env python
"""Experiment (not a test): can the static frictional states be looser at Gamma 3.53 when the
network forms under the DEM dynamics at the target pressure, instead of in the pressure
search's FIRE relaxations? docs/packings.md reports the result.

    NUMBA_NUM_THREADS=1 .venv/bin/python scripts/experiments/servo_route.py --n 8000 --seeds 1 2 3 \
        --out scripts/results/servo_route_N8000.jsonl

Each run: the G353 preset's gas and rate compression (friction ``mu``) until the dynamic
pressure reaches the target, then a pressure servo (each axis strained at up to ``edot``
towards the target, Cundall's local damping 0.7, real masses) until Section 4's residual is
below 1e-3 within 5 % of the target, optionally a change of friction to ``relax_mu``, then the
usual pressure search to the residual 1e-6. ``frozen``: the disks' rotations are frozen
(moments of inertia x 1e12) during the compression and the servo, an infinite rolling
resistance that is released for the search. One JSON line per run.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from granfem.generator.gas import initial_gas  # noqa: E402
from granfem.generator.params import resolve_params  # noqa: E402
from granfem.generator.protocol import make_dem  # noqa: E402
from granfem.generator.search import PressureSearch  # noqa: E402
from granfem.generator.stages import _compress_stage, set_friction, to_packing  # noqa: E402

ROUTES = [  # (label, mu, pressure, frozen, relax_mu)
    ("servo mu 0.5", 0.5, 5e-3, False, None),
    ("servo mu 1", 1.0, 5e-3, False, None),
    ("servo mu 10", 10.0, 5e-3, False, None),
    ("servo mu 10, P 1e-2", 10.0, 1e-2, False, None),
    ("servo mu 10, then mu 0.5", 10.0, 5e-3, False, 0.5),
    ("servo mu 10, rotations frozen", 10.0, 5e-3, True, None),
]
SERVO_STEPS = 400_000


def run(n, seed, mu, pressure, frozen, relax_mu):
    quiet = lambda *a, **k: None  # noqa: E731
    p = resolve_params({"preset": "G353", "n": n, "seed": seed, "mu": mu, "pressure": pressure})
    t0 = time.perf_counter()
    dem = make_dem(p, *initial_gas(p))
    dem.set_masses(uniform=False)
    if frozen:
        dem.inertia = dem.inertia * 1e12
    _compress_stage(dem, p, quiet, "", p["edot"], p["alpha"], p_end=pressure)
    eta_compressed = dem.packing_fraction()
    done, servo_static = 0, False
    while done < SERVO_STEPS and not servo_static:
        k, servo_static = dem.run(5000, damping="local", alpha=p["alpha"], servo="pressure",
                                  p_target=pressure, servo_gain=p["edot"], edot_max=p["edot"],
                                  check_every=100, stop_ratio=1e-3, stop_p_tol=0.05)
        done += k
    eta_servo, servo_steps = dem.packing_fraction(), dem.steps
    dem.set_masses(uniform=False)  # the real moments of inertia again
    if relax_mu is not None:
        set_friction(dem, relax_mu, p["kt_ratio"] * p["kn"])
        p["mu"] = relax_mu
    ok = PressureSearch(dem, p, quiet).run()
    a = to_packing(dem, p).attrs
    return {"eta_compressed": eta_compressed, "eta_servo": eta_servo,
            "servo_static": bool(servo_static), "servo_steps": servo_steps, "static": bool(ok),
            "steps": int(dem.steps), "wall_s": time.perf_counter() - t0,
            "coordination": a["stat_coordination"], "packing_fraction": a["stat_packing_fraction"],
            "packing_fraction_nonrattlers": a["stat_packing_fraction_nonrattlers"],
            "rattlers_no_contact_percent": 100 * a["stat_rattlers_no_contact"],
            "filtered_percent": a["stat_filter_removed_percent"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=8000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    for label, mu, pressure, frozen, relax_mu in ROUTES:
        for seed in a.seeds:
            row = {"route": label, "n": a.n, "seed": seed, "mu": mu, "pressure": pressure,
                   "frozen": frozen, "relax_mu": relax_mu}
            row.update(run(a.n, seed, mu, pressure, frozen, relax_mu))
            with open(a.out, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
