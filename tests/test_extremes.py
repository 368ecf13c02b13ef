"""Stability at the extremes (docs/paper.md): kt/kn from 0 to 1e4 on the shipped 2,000-disk
packings, on near-isostatic networks cut from them with the exact rigidity count
(scripts/experiments/stability.py), on sub-isostatic and unfiltered networks (mechanisms)
and on disks of radius ratio 10 and 100 in the cusps of a lattice.

Every global, mean-field and energy-based modulus is finite and non-negative, and the exact
K at most the uniform-strain one (Eq. 21 bounds it); the global residual is <= 1e-8 or its
status says why (round-off floor, warned of; a mechanism); mechanisms give zero moduli with
a warning naming the floppy modes, never garbage;
stress-based sub-assembly values are finite, and flagged where negative; energy-based ones
bound the exact value (Eq. 9); K and G are proportional to kt below Γ = 4 and K stays
finite as kt -> 0 above Γ = 4 where kt = 0 is rigid; lattices are exact."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.packing.io import read_packing, write_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts" / "experiments"))
import stability  # noqa: E402 - the extremes experiment's networks (scripts/experiments/)

RATIOS = list(stability.RATIOS)
SHIPPED = ("G353", "G408", "G408f", "G429")
BOUND_RTOL = 1e-9  # energy-based >= exact (1 - BOUND_RTOL): Eq. 9 up to round-off


def study(directory: Path, packing, ratios, methods=("global", "mean_field",
                                                     "mean_field_exact", "subassembly"),
          orders=(1, 2), filtering=True, singular="filter", diagnostics=True):
    comm = MPI.COMM_WORLD
    if comm.Get_rank() == 0:
        if not isinstance(packing, (str, Path)):
            write_packing(directory / "packing.h5", packing)
            packing = directory / "packing.h5"
        (directory / "scene.toml").write_text(f"""
[packing]
file = "{packing}"
filter = {str(filtering).lower()}
[contact]
kt_over_kn = {list(ratios)}
[analysis]
methods = {json.dumps(list(methods))}
orders = {list(orders)}
predictors = ["stress", "energy"]
singular = "{singular}"
diagnostics = {str(diagnostics).lower()}
[output]
dir = "out"
""")
    comm.Barrier()
    records = run(scenes.load(directory / "scene.toml"), fresh=True)
    meta = json.loads((directory / "out" / "results.json").read_text())["metadata"]
    return records, meta


def check_extremes(records, meta) -> dict:
    """The rules of the module docstring; returns the exact (stress-based global) moduli."""
    exact = {r["kt_over_kn"]: r for r in records
             if r["method"] == "global" and r["predictor"] == "stress"}
    uniform = {r["kt_over_kn"]: r for r in records if r["method"] == "mean_field"}
    for kt, rec in exact.items():  # the uniform-strain upper bound (Eq. 21)
        if kt in uniform:
            assert rec["K"] <= uniform[kt]["K"] * (1 + 1e-12), (rec, uniform[kt])
    for rec in records:
        kt, values = rec["kt_over_kn"], [rec["K"], rec["G"]]
        assert all(np.isfinite(v) for v in values), rec
        if rec["method"] in ("global", "mean_field", "mean_field_exact") or \
                rec["predictor"] == "energy":
            assert min(values) >= 0.0, rec
        if rec["method"] == "subassembly" and rec["predictor"] == "stress" and min(values) < 0:
            assert any(f.startswith("negative") for f in rec["flags"]), rec
        if rec["method"] == "subassembly" and rec["predictor"] == "energy":
            for q in ("K", "G"):
                assert rec[q] >= exact[kt][q] * (1 - BOUND_RTOL) - 1e-14, (rec, exact[kt][q])
        if rec["method"] == "global":
            for loading, status in rec["residual"].items():
                worst = max(status.get("residual_force", 0.0), status.get("residual_moment", 0.0))
                ok = status["state"] == "ok" and worst <= 1e-8
                explained = status["state"] == "round-off limited" and any(
                    f"kt/kn = {kt:g}, loading {loading}" in w for w in meta["warnings"])
                mechanism = status["state"] == "mechanism" and rec["K"] == rec["G"] == 0.0
                assert ok or explained or mechanism, (kt, loading, status)
    return exact


def keyed(records, meta):
    """The records by (ratio, method, predictor), with the run's metadata."""
    return {(r["kt_over_kn"], r["method"], r["predictor"]): r for r in records}, meta


def slope(exact, quantity, low=1e-6, high=1e-3):
    kt = np.array([k for k in exact if low <= k <= high])
    values = np.array([exact[k][quantity] for k in kt])
    return np.polyfit(np.log(kt), np.log(values), 1)[0]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_packings_from_kt_zero_to_1e4(shared_tmp, name):
    records, meta = study(shared_tmp, ROOT / "inputs" / f"packing_{name}_N2000.h5", RATIOS)
    exact = check_extremes(records, meta)
    coordination = meta["packing"]["coordination"]
    if coordination < 4:  # a mechanism without tangential springs, counted exactly
        assert exact[0.0]["K"] == exact[0.0]["G"] == 0.0
        assert exact[0.0]["floppy_modes_exact"] == exact[0.0]["maxwell_floppy_modes"] > 0
        np.testing.assert_allclose(exact[1e-6]["K"] / exact[1e-8]["K"], 100.0, rtol=2e-3)
    else:  # rigid with central forces: K finite as kt -> 0 (G408f's soft modes move it by
        # 2e-6 at kt/kn = 1e-12: a slope dK/dkt of 2e5 there, docs/paper.md)
        assert exact[0.0]["floppy_modes_exact"] == 0 and exact[0.0]["K"] > 0.1
        np.testing.assert_allclose(exact[1e-12]["K"], exact[0.0]["K"], rtol=1e-4)
    for kt in RATIOS[1:]:
        assert exact[kt]["floppy_modes_exact"] == 0  # rigid with rotations (Γ > 3)


def test_near_isostatic_with_central_forces(shared_tmp):
    """G408 cut to Γ = 4.003 keeping it rigid at kt = 0: K finite and equal at kt = 0 and
    1e-12, every ratio stable. (Its K(0) is 0.014 kn against 0.375 for the whole packing:
    docs/paper.md, on the paper's K(1)/K(0) of about 40.)"""
    cut = stability.near_isostatic(read_packing(ROOT / "inputs" / "packing_G408_N2000.h5"),
                                   rotations=False, excess=0.005)
    records, meta = study(shared_tmp, cut, RATIOS, filtering=False)
    assert 4.0 < meta["packing"]["coordination"] < 4.02
    exact = check_extremes(records, meta)
    assert exact[0.0]["floppy_modes_exact"] == 0 and exact[0.0]["K"] > 0.005
    np.testing.assert_allclose(exact[1e-12]["K"], exact[0.0]["K"], rtol=1e-4)
    assert exact[1.0]["K"] > exact[1e-4]["K"] >= exact[0.0]["K"] * (1 - 1e-9)


def test_near_isostatic_with_rotations(shared_tmp):
    """G353 cut to Γ = 3.06, rigid with rotations: a mechanism at kt = 0, and K, G
    proportional to kt/kn from 1e-6 to 1e-3 (slope within 0.05 of 1, Fig. 9)."""
    cut = stability.near_isostatic(read_packing(ROOT / "inputs" / "packing_G353_N2000.h5"),
                                   rotations=True, excess=0.02)
    ratios = sorted(set(RATIOS) | {1e-5, 1e-3})
    records, meta = study(shared_tmp, cut, ratios, filtering=False)
    assert 3.0 < meta["packing"]["coordination"] < 3.1
    exact = check_extremes(records, meta)
    assert exact[0.0]["K"] == exact[0.0]["G"] == 0.0 and exact[0.0]["floppy_modes_exact"] > 0
    assert all(exact[kt]["floppy_modes_exact"] == 0 for kt in ratios if kt > 0)
    assert abs(slope(exact, "K") - 1) < 0.05 and abs(slope(exact, "G") - 1) < 0.05


def test_triangular_lattice_exact_at_every_ratio(shared_tmp):
    """K/kn = sqrt3/2, G/kn = sqrt3/4 (1 + kt/kn): the uniform strain and every sub-assembly
    order are exact (every particle a centre of symmetry)."""
    from granfem.packing.lattice import triangular_lattice

    records, meta = study(shared_tmp, triangular_lattice(8, 8), RATIOS)
    check_extremes(records, meta)
    for rec in records:
        kt = rec["kt_over_kn"]
        expected = (np.sqrt(3) / 2, np.sqrt(3) / 4 * (1 + kt))
        np.testing.assert_allclose([rec["K"], rec["G"]], expected, rtol=1e-9,
                                   err_msg=str((rec["method"], rec["order"], kt)))


@pytest.mark.parametrize("ratio", [10.0, 100.0])
def test_cusp_disks_radius_ratio(shared_tmp, ratio):
    """Small disks (radius R/ratio) in the cusps of a lattice: the condition numbers of the
    patches are reported and grow with the ratio, the results stay finite and bounded, and
    the pseudo-inverse gives the plain solve's moduli (no patch is singular)."""
    check_small_particles(shared_tmp, stability.cusp_packing(ratio=ratio))


def check_small_particles(directory: Path, packing) -> list[float]:
    """The rules of check_extremes on a network of small particles held in the cusps (2D) or
    pockets (3D) of a lattice, at kt/kn 1e-4, 0.5, 1e4; the patches' largest condition
    numbers are finite and above 1, and the pseudo-inverse gives the plain solve's moduli
    (1e-6: no patch is singular). Returns those condition numbers."""
    ratios = [1e-4, 0.5, 1e4]
    plain, meta = study(directory, packing, ratios, diagnostics=True)
    check_extremes(plain, meta)
    pinv, _ = study(directory, packing, ratios, filtering=False, singular="pinv")
    conditions = [r["diagnostics"]["condition"]["quantiles"]["max"] for r in plain
                  if r["method"] == "subassembly"]
    assert all(np.isfinite(c) and c > 1 for c in conditions)
    pairs = {(r["kt_over_kn"], r["order"], r["predictor"]): r for r in pinv
             if r["method"] == "subassembly"}
    for rec in plain:
        if rec["method"] == "subassembly":
            other = pairs[(rec["kt_over_kn"], rec["order"], rec["predictor"])]
            np.testing.assert_allclose([other["K"], other["G"]], [rec["K"], rec["G"]],
                                       rtol=1e-6)
    return conditions


def test_sub_isostatic_central_forces_is_a_mechanism(shared_tmp):
    """kt = 0 with Gamma < 4: zero moduli and a warning naming the floppy modes; a tiny
    kt makes it rigid again with K, G proportional to kt (Fig. 9, Gamma = 3.53)."""
    pk = perturbed_lattice(30, 30, seed=1, keep_fraction=0.6)
    if MPI.COMM_WORLD.Get_rank() == 0:
        write_packing(shared_tmp / "loose.h5", pk)
    MPI.COMM_WORLD.Barrier()
    records, meta = keyed(*study(shared_tmp, shared_tmp / "loose.h5", [0.0, 1e-8, 1e-6],
                                       methods=("global", "mean_field")))
    assert meta["packing"]["coordination"] < 4
    zero = records[(0.0, "global", "stress")]
    assert zero["K"] == 0.0 and zero["G"] == 0.0 and zero["floppy_modes"] > 0
    assert any(f"{zero['floppy_modes']} null pivots" in w and
               f"at least {zero['maxwell_floppy_modes']} floppy modes" in w
               for w in meta["warnings"])
    small, smaller = records[(1e-6, "global", "stress")], records[(1e-8, "global", "stress")]
    assert small["floppy_modes"] == 0 and small["K"] > 0 and small["G"] > 0
    np.testing.assert_allclose(small["K"] / smaller["K"], 100.0, rtol=1e-3)
    np.testing.assert_allclose(small["G"] / smaller["G"], 100.0, rtol=1e-3)


def test_unfiltered_chains_are_floppy_but_the_rest_is_rigid(shared_tmp):
    """Without filtering, two-contact chains are local floppy modes: they are counted and
    warned about, and the moduli of the rigid rest are still computed."""
    pk = perturbed_lattice(20, 20, seed=1, keep_fraction=0.66)
    if MPI.COMM_WORLD.Get_rank() == 0:
        write_packing(shared_tmp / "chains.h5", pk)
    MPI.COMM_WORLD.Barrier()
    unfiltered, meta = keyed(*study(shared_tmp, shared_tmp / "chains.h5", [1e-4],
                                        methods=("global",), filtering=False))
    filtered, _ = keyed(*study(shared_tmp, shared_tmp / "chains.h5", [1e-4],
                                     methods=("global",), filtering=True))
    rec = unfiltered[(1e-4, "global", "stress")]
    assert rec["floppy_modes"] > 0 and rec["K"] > 0
    assert filtered[(1e-4, "global", "stress")]["floppy_modes"] == 0
