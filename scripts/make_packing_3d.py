"""Make the shipped 3D packing, inputs/packing_spheres_N2000.h5: 2,000 frictionless soft
spheres (lognormal radii, std/mean 0.25) in a periodic cube, minimised with FIRE to
P/kn = 1e-4, near jamming (granfem.generator.minimise; its statistics in the file's attrs).

    .venv/bin/python scripts/make_packing_3d.py [--n 2000] [--seed 1] [--pressure 1e-4] [-o FILE]

Every option of ``python -m granfem.generator.minimise`` applies; the defaults below are
the shipped file's (seed 1), so a run without options remakes it.
"""

from __future__ import annotations

from pathlib import Path

from granfem.generator.minimise import MinimiseParams, main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = MinimiseParams(n=2000, dim=3, seed=1, pressure=1e-4)

if __name__ == "__main__":
    main(defaults=SHIPPED, output=str(ROOT / "inputs" / "packing_spheres_N2000.h5"))
