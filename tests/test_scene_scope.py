"""A run models only what its scene asks: only the requested methods and their
rows, the global solve only when asked (or for compare_exact), diagnostics only when asked,
only the loadings the quantities need, and the same moduli whatever is switched off."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
PACKING = ROOT / "inputs" / "packing_G408_N2000.h5"


def study(directory: Path, analysis: str, xdmf=False, name="out"):
    path = directory / f"{name}.toml"
    if MPI.COMM_WORLD.Get_rank() == 0:
        path.write_text(f"""
[packing]
file = "{PACKING}"
[contact]
kt_over_kn = [0.5]
[analysis]
{analysis}
[output]
dir = "{name}"
xdmf = {"true" if xdmf else "false"}
""")
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(path), fresh=True)
    meta = json.loads((directory / name / "results.json").read_text())["metadata"]
    return records, meta, directory / name


def by_key(records):
    return {(r["method"], r["order"], r["predictor"]): r for r in records}


def test_subassembly_alone_runs_no_global_solve_and_no_eigenvalues(shared_tmp):
    records, meta, out = study(shared_tmp, 'methods = ["subassembly"]\norders = [2]', xdmf=True)
    assert {r["method"] for r in records} == {"subassembly"}
    assert meta["modelled"]["global_solve"].startswith("skipped")
    assert meta["timing"]["phases_s"]["factorisation"] == 0.0
    assert not list(out.glob("global_*"))  # no global XDMF
    assert list(out.glob("subassembly_m2_local_kt0.5_particles.xdmf"))
    diag = records[0]["diagnostics"]
    assert "condition" not in diag and "deviation" not in diag and "worst" not in diag
    assert "error_K" not in records[0]


def test_compare_exact_adds_errors_but_no_global_rows(shared_tmp):
    records, meta, _ = study(shared_tmp, 'methods = ["subassembly", "mean_field"]\n'
                                         'orders = [2]\ncompare_exact = true')
    assert {r["method"] for r in records} == {"subassembly", "mean_field"}
    assert meta["modelled"]["global_solve"].startswith("run for compare_exact")
    sub = by_key(records)[("subassembly", 2, "stress")]
    assert "deviation" in sub["diagnostics"] and "condition" not in sub["diagnostics"]
    exact, _, _ = study(shared_tmp, 'methods = ["global"]', name="exact")
    k = by_key(exact)[("global", None, "stress")]["K"]
    assert sub["error_K"] == pytest.approx((sub["K"] - k) / k, rel=1e-12)


def test_bulk_modulus_alone_solves_one_loading(shared_tmp):
    records, meta, _ = study(shared_tmp, 'methods = ["global", "subassembly", "mean_field"]\n'
                                         'orders = [2]\nquantities = ["K"]')
    assert meta["modelled"]["loadings"] == ["K"]
    rows = by_key(records)
    assert list(rows[("global", None, "stress")]["iterations"]) == ["K"]
    assert rows[("subassembly", 2, "stress")]["diagnostics"]["loadings"] == ["K"]
    assert all(r["G"] is None and r["K"] > 0 for r in records)


def test_tensor_rows_of_every_field_method(shared_tmp):
    """quantities = ["tensor"]: the global, affine and sub-assembly rows carry the stiffness
    tensor and its anisotropy; on a regular triangular lattice (each patch solves the
    whole fluctuation, which is zero) every order's tensor is the exact one."""
    from helpers import write_scene

    from granfem.packing.lattice import triangular_lattice

    text = """
[packing]
file = "packing.h5"
[contact]
kt_over_kn = [0.5]
[analysis]
methods = ["global", "mean_field_exact", "subassembly"]
orders = [1, 2]
quantities = ["tensor"]
[output]
dir = "out"
"""
    records = run(scenes.load(write_scene(shared_tmp, text, packing=triangular_lattice(6, 6))),
                  fresh=True)
    exact = by_key(records)[("global", None, "stress")]["tensor"]
    scale = np.abs(exact).max()
    for r in records:
        assert np.asarray(r["tensor"]).shape == (3, 3), r["method"]
        np.testing.assert_allclose(r["tensor"], exact, rtol=0, atol=1e-12 * scale)
        assert r["anisotropy"] == pytest.approx(0.0, abs=1e-12)
    lines = (shared_tmp / "out" / "results.csv").read_text().splitlines()
    column = lines[0].split(",").index("anisotropy")
    assert all(line.split(",")[column] != "" for line in lines[1:])


def test_switches_do_not_change_the_moduli(shared_tmp):
    """Quantities, compare_exact and diagnostics change what is computed, not the numbers."""
    full, _, _ = study(shared_tmp, 'methods = ["global", "subassembly", "mean_field"]\n'
                                   'orders = [1, 3]\ndiagnostics = true', name="full")
    k_only, _, _ = study(shared_tmp, 'methods = ["global", "subassembly", "mean_field"]\n'
                                     'orders = [1, 3]\nquantities = ["K"]', name="k")
    g_only, _, _ = study(shared_tmp, 'methods = ["subassembly"]\norders = [1, 3]\n'
                                     'quantities = ["G"]\ncompare_exact = true', name="g")
    tensor, _, _ = study(shared_tmp, 'methods = ["global"]\nquantities = ["tensor"]',
                         name="tensor")
    full = by_key(full)
    for key, rec in by_key(k_only).items():
        assert rec["K"] == pytest.approx(full[key]["K"], rel=1e-12, abs=0)
    for key, rec in by_key(g_only).items():
        assert rec["G"] == pytest.approx(full[key]["G"], rel=1e-12, abs=0)
    glob = by_key(tensor)[("global", None, "stress")]
    assert glob["K"] == pytest.approx(full[("global", None, "stress")]["K"], rel=1e-12)
    assert np.isfinite(glob["anisotropy"]) and np.asarray(glob["tensor"]).shape == (3, 3)


@pytest.mark.serial
def test_phases_account_for_the_whole_process(tmp_path):
    """results.json times the run from its process's start; the phases cover >= 95 % of it."""
    path = tmp_path / "s.toml"
    path.write_text(f"""
[packing]
file = "{PACKING}"
[contact]
kt_over_kn = [0.5, 1.0]
[analysis]
methods = ["global", "subassembly", "mean_field_exact"]
orders = [2]
[output]
dir = "out"
""")
    out = subprocess.run([sys.executable, "-m", "granfem", str(path)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    timing = data["metadata"]["timing"]
    assert timing["accounted"] >= 0.95, timing
    phases = timing["phases_s"]
    assert phases["startup"] > 0 and phases["imports"] > 0 and phases["factorisation"] > 0
    assert phases["patch_solves"] > 0 and phases["read"] > 0
    # a record's time counts all its work: the global row includes assembly and solves
    glob = [r for r in data["records"] if r["method"] == "global"][0]
    assert glob["wall_s"] >= glob["timings"]["assembly_s"] + glob["timings"]["factorisation_s"]


@pytest.mark.serial
def test_a_global_only_run_loads_no_numba_meshio_or_matplotlib(tmp_path):
    """Imports follow the scene: numba (sub-assembly kernels, DEM), meshio (XDMF) and
    matplotlib (plots) stay unloaded when the scene needs none of them."""
    path = tmp_path / "s.toml"
    path.write_text(f'[packing]\nfile = "{PACKING}"\n[contact]\nkt_over_kn = [0.5]\n'
                    '[analysis]\nmethods = ["global", "mean_field"]\n[output]\ndir = "out"\n')
    probe = ("import sys, runpy; sys.argv = ['granfem', sys.argv[1]]\n"
             "try:\n    runpy.run_module('granfem', run_name='__main__')\n"
             "except SystemExit:\n    pass\n"
             "print(sorted(m for m in ('numba', 'meshio', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe, str(path)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
