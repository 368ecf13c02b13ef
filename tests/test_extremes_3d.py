"""Stability at the extremes in 3D, as tests/test_extremes.py in 2D (the same rules:
check_extremes): kt/kn from 0 to 1e4 on a small jammed frictionless packing of spheres,
networks cut to just above isostaticity with the exact numerical rank
(scripts/experiments/stability.py: z = 6 - 6/N for central forces, 4 - 2/N with
rotations), and small spheres of radius ratio 10 and 100 in the pockets of a lattice.

The packings (tests/data/spheres_N120.h5, spheres_N300.h5) were made by
`python -m granfem.generator.minimise --n 120 --dim 3 --seed 5` (and --n 300 --seed 3):
harmonic frictionless spheres at P = 1e-4 kn, Section 4 residual below 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_extremes import RATIOS, check_extremes, check_small_particles, slope, stability, study

from granfem.packing.io import read_packing

DATA = Path(__file__).resolve().parent / "data"
SMALL = DATA / "spheres_N120.h5"


def test_jammed_spheres_from_kt_zero_to_1e4(shared_tmp):
    """Every rule of check_extremes at every ratio; jammed frictionless spheres (z above 6
    over the non-rattlers) are rigid with central forces: K finite as kt -> 0 and equal at
    kt = 0 and 1e-12; rigid with rotations at every kt > 0; G grows with kt."""
    records, meta = study(shared_tmp, DATA / "spheres_N300.h5", RATIOS)
    assert meta["packing"]["coordination"] > 6.0
    exact = check_extremes(records, meta)
    assert exact[0.0]["floppy_modes_exact"] == 0 and exact[0.0]["K"] > 1e-3
    np.testing.assert_allclose(exact[1e-12]["K"], exact[0.0]["K"], rtol=1e-6)
    assert all(exact[kt]["floppy_modes_exact"] == 0 for kt in RATIOS[1:])
    assert exact[1e4]["G"] > exact[1.0]["G"] > exact[1e-4]["G"] > 0.0


def test_near_isostatic_spheres_with_central_forces(shared_tmp):
    """Cut to 3N - 3 independent contacts and one more (z just above 6 - 6/N): rigid at
    kt = 0 (no floppy mode by the exact count), K finite there and continuous as kt -> 0."""
    cut = stability.near_isostatic(read_packing(SMALL), rotations=False, excess=0.02)
    records, meta = study(shared_tmp, cut, RATIOS, filtering=False)
    n = meta["packing"]["particles"]
    assert 6.0 - 6.0 / n < meta["packing"]["coordination"] < 6.0 - 6.0 / n + 0.05
    exact = check_extremes(records, meta)
    assert exact[0.0]["floppy_modes_exact"] == 0 and exact[0.0]["K"] > 0.0
    np.testing.assert_allclose(exact[1e-12]["K"], exact[0.0]["K"], rtol=1e-4)


def test_near_isostatic_spheres_with_rotations(shared_tmp):
    """Cut to just above 4 - 2/N, rigid only with rotations: a mechanism at kt = 0 (zero
    moduli, floppy modes counted), rigid for every kt > 0, and K, G proportional to kt
    from 1e-6 to 1e-3 (slope within 0.05 of 1), as the frictional disks below Γ = 4."""
    cut = stability.near_isostatic(read_packing(SMALL), rotations=True, excess=0.05)
    ratios = sorted(set(RATIOS) | {1e-5, 1e-3})
    records, meta = study(shared_tmp, cut, ratios, filtering=False)
    n = meta["packing"]["particles"]
    assert 4.0 - 2.0 / n < meta["packing"]["coordination"] < 4.5
    exact = check_extremes(records, meta)
    assert exact[0.0]["K"] == exact[0.0]["G"] == 0.0 and exact[0.0]["floppy_modes_exact"] > 0
    assert all(exact[kt]["floppy_modes_exact"] == 0 for kt in ratios if kt > 0)
    assert abs(slope(exact, "K") - 1) < 0.05 and abs(slope(exact, "G") - 1) < 0.05


@pytest.mark.parametrize("ratio", [10.0, 100.0])
def test_radius_ratio_up_to_100(shared_tmp, ratio):
    """Small spheres of radius R/ratio in the pockets of an FCC lattice (each held by three
    nearly coplanar contacts, stability.pocket_packing): every rule holds, the patches'
    condition numbers are reported and grow with the ratio, and the pseudo-inverse gives the
    plain solve's moduli (no patch is singular)."""
    conditions = check_small_particles(shared_tmp, stability.pocket_packing(ratio=ratio,
                                                                         cells=2))
    assert max(conditions) > 1e3 * ratio**2  # measured 2.7e7 (ratio 10) and 4.5e9 (100)
