"""Numerical extremes: kt/kn from 0 to 100, near-isostatic and sub-isostatic networks,
mechanisms. The residual stays <= 1e-8 or the run says why; mechanisms give zero moduli
with a warning naming the floppy modes, never garbage."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.packing.io import write_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
RATIOS = [0.0, 1e-8, 1e-4, 1.0, 100.0]
SHIPPED = sorted(str(p) for p in (ROOT / "inputs").glob("*.h5") if "N50000" not in p.name)


def study(directory, packing_file, ratios, filtering=True):
    path = directory / "scene.toml"
    if MPI.COMM_WORLD.Get_rank() == 0:
        path.write_text(f"""
[packing]
file = "{packing_file}"
filter = {"true" if filtering else "false"}
[contact]
kt_over_kn = {ratios}
[analysis]
methods = ["global", "mean_field"]
[output]
dir = "out"
xdmf = false
""")
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(path), fresh=True)
    meta = json.loads((directory / "out" / "results.json").read_text())["metadata"]
    return {(r["kt_over_kn"], r["method"], r["predictor"]): r for r in records}, meta


@pytest.mark.parametrize("packing_file", SHIPPED, ids=[Path(p).stem for p in SHIPPED])
def test_shipped_packings_over_the_stiffness_range(shared_tmp, packing_file):
    records, meta = study(shared_tmp, packing_file, RATIOS)
    for ratio in RATIOS:
        rec = records[(ratio, "global", "stress")]
        for loading, status in rec["residual"].items():
            ok = status["state"] == "ok" and max(status["residual_force"],
                                                 status["residual_moment"]) <= 1e-8
            explained = status["state"] == "round-off limited" and any(
                f"kt/kn = {ratio:g}, loading {loading}" in w for w in meta["warnings"])
            mechanism = status["state"] == "mechanism" and rec["K"] == rec["G"] == 0.0
            assert ok or explained or mechanism, (ratio, loading, status)
        assert 0 <= rec["K"] <= records[(ratio, "mean_field", None)]["K"] * (1 + 1e-12)


def test_sub_isostatic_central_forces_is_a_mechanism(shared_tmp):
    """kt = 0 with Gamma < 4: zero moduli and a warning naming the floppy modes; a tiny
    kt makes it rigid again with K, G proportional to kt (Fig. 9, Gamma = 3.53)."""
    pk = perturbed_lattice(30, 30, seed=1, keep_fraction=0.6)
    if MPI.COMM_WORLD.Get_rank() == 0:
        write_packing(shared_tmp / "loose.h5", pk)
    MPI.COMM_WORLD.Barrier()
    records, meta = study(shared_tmp, shared_tmp / "loose.h5", [0.0, 1e-8, 1e-6])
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
    unfiltered, meta = study(shared_tmp, shared_tmp / "chains.h5", [1e-4], filtering=False)
    filtered, _ = study(shared_tmp, shared_tmp / "chains.h5", [1e-4], filtering=True)
    rec = unfiltered[(1e-4, "global", "stress")]
    assert rec["floppy_modes"] > 0 and rec["K"] > 0
    assert filtered[(1e-4, "global", "stress")]["floppy_modes"] == 0
