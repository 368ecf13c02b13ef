"""Relaxation of a frictionless jammed packing to static equilibrium: fixed box against a
pressure servo on the box (why the generator's fixed-box search is slow near jamming, and
what could finish it faster).

The shipped (static) packing is compressed affinely by ``--frac`` in packing fraction and
relaxed with FIRE (uniform masses, as in granfem.generator.generate) until
max |resultant| / mean normal force <= ``--tol``:

- ``fixed``: at fixed box (what the generator's search does after each rescaling; the
  pressure ends wherever the relaxed state puts it);
- ``servo GAIN``: each axis of the box follows ``edot_a = -GAIN (P + sigma_aa) / P`` towards
  the target pressure ``--pressure`` (stop also needs both axial pressures within 2 %).

Usage:
    .venv/bin/python scripts/bench_relaxation.py --packing inputs/packing_G408_N50000.h5 \
        --frac 0.002 --gains 0 1e-4 1e-3
(gain 0 is the fixed box). Prints, per variant, the steps and wall time to 1e-3 and to tol.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granfem.generator.dem import DEM  # noqa: E402
from granfem.generator.params import DEFAULTS  # noqa: E402
from granfem.generator.search import scale_to  # noqa: E402
from granfem.packing.io import read_packing  # noqa: E402


def relax(packing, frac, gain, target, tol, budget, chunk=1000):
    """(steps to residual 1e-3, steps to tol, seconds, final P, final eta, converged)."""
    dem = DEM(packing.x, packing.r, packing.box, kn=1.0, kt=0.0, mu=0.0, skin=0.25)
    scale_to(dem, dem.packing_fraction() * (1.0 + frac))  # the generator's affine rescaling
    dem.set_masses(uniform=True)
    dem.fire = None
    servo = dict(servo="pressure", p_target=target, servo_gain=gain, edot_max=50.0 * gain,
                 stop_p_tol=0.02) if gain > 0 else {}
    coarse = None
    t0 = time.perf_counter()
    ok = False
    while not ok and dem.steps < budget:
        _, ok = dem.run(chunk, damping="fire", fire_dt_max=DEFAULTS["fire_dt_max"] * dem.dt0,
                        check_every=50, stop_ratio=tol, **servo)
        if coarse is None and dem.residual()[0] <= 1e-3:
            coarse = dem.steps
    return coarse, dem.steps, time.perf_counter() - t0, dem.pressure, dem.packing_fraction(), ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--packing", default=str(ROOT / "inputs/packing_G408_N2000.h5"))
    ap.add_argument("--frac", type=float, default=0.002, help="affine compression (eta)")
    ap.add_argument("--gains", type=float, nargs="+", default=[0.0, 1e-4, 1e-3])
    ap.add_argument("--pressure", type=float, help="servo target (default: the file's P)")
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--budget", type=int, default=400000)
    a = ap.parse_args(argv)
    packing = read_packing(a.packing)
    target = a.pressure or float(packing.attrs.get("stat_pressure", 3e-4))
    relax(packing, a.frac, 0.0, target, 1e-1, 200)  # numba's compilation / cache load
    print(f"{Path(a.packing).name}: N {packing.n_particles}, compressed by {a.frac:.2%} in eta, "
          f"target P {target:.3e}, tol {a.tol:.0e}")
    print(f"{'variant':>14} {'to 1e-3':>9} {'to tol':>9} {'wall [s]':>9} {'P':>11} {'eta':>8}")
    for gain in a.gains:
        coarse, steps, wall, P, eta, ok = relax(packing, a.frac, gain, target, a.tol, a.budget)
        name = "fixed box" if gain == 0 else f"servo {gain:g}"
        print(f"{name:>14} {coarse if coarse else '-':>9} {steps:>9} {wall:>9.1f} {P:>11.4e} "
              f"{eta:>8.5f}{'' if ok else '  (budget spent)'}", flush=True)


if __name__ == "__main__":
    main()
