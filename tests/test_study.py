"""Scenes, the command line, results files, resume and XDMF output, end to end."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import write_scene
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.methods import registry
from granfem.packing.lattice import perturbed_lattice, triangular_lattice
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]


BASIC = """
[packing]
file = "packing.h5"
[contact]
kn = 2.0
kt_over_kn = [0.5, 1.0]
[analysis]
methods = ["global", "mean_field", "mean_field_exact"]
[output]
dir = "out"
xdmf = true
"""


@pytest.mark.serial
@pytest.mark.parametrize("text, field", [
    ("[packing]\nfile = 'p.h5'\n[contact]\nkt = 1\n", "contact.kt"),
    ("[packing]\nfile = 'p.h5'\n[contakt]\nkn = 1\n", "contakt"),
    ("[packing]\nfile = 'p.h5'\n[contact]\nkn = '1'\n", "contact.kn"),
    ("[packing]\nfile = 'p.h5'\n[contact]\nkt_over_kn = 0.5\n", "contact.kt_over_kn"),
    ("[packing]\nfile = 'p.h5'\n[contact]\nkt_over_kn = [0.5, 'a']\n", "contact.kt_over_kn[1]"),
    ("[packing]\nfile = 'p.h5'\n[contact]\nkt_over_kn = [-1.0]\n", "contact.kt_over_kn"),
    ("[packing]\nfile = 'p.h5'\n[contact]\nkn = 0\n", "contact.kn"),
    ("[packing]\nfile = 'p.h5'\n[analysis]\nmethods = ['globl']\n", "analysis.methods[0]"),
    ("[packing]\nfile = 'p.h5'\nfilter = 1\n", "packing.filter"),
    ("[packing]\nfile = 'p.h5'\n[analysis]\nmethods = ['subassembly']\norders = [0]\n",
     "analysis.orders"),
    ("[contact]\nkn = 1\n", "packing.file"),
    ("[packing]\nfile = 'p.h5'\n[packing.generate]\nn = 100\n", "packing.file"),
    ("[packing.generate]\nN = 100\n", "packing.generate"),
    ("[packing]\ngenerate = 3\n", "packing.generate"),
    ("[packing]\nfile = 'p.txt'\nbox = [1.0]\n", "packing.box"),
    ("[packing\nfile = 'p.h5'\n", "file"),
])
def test_scene_errors_name_the_key(tmp_path, text, field):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        scenes.load(path)
    assert info.value.field == field and str(path) in str(info.value)


@pytest.mark.serial
def test_resolved_scene_round_trips(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASIC)
    resolved = scenes.load(path)
    assert resolved["analysis"]["residual_tol"] == 1e-8  # defaults filled in
    again = tmp_path / "again.toml"
    again.write_text(scenes.to_toml(resolved))
    assert scenes.load(again) == resolved


def test_study_writes_results_and_resumes(shared_tmp):
    scene = scenes.load(write_scene(shared_tmp, BASIC))
    records = run(scene)
    out = shared_tmp / "out"
    lines = (out / "results.csv").read_text().splitlines()
    assert lines[0].split(",") == list(registry.columns())
    assert len(lines) == 1 + 2 * 5  # per ratio: global x2, mean_field, mean_field_exact x2
    data = json.loads((out / "results.json").read_text())
    assert data["metadata"]["ranks"] == MPI.COMM_WORLD.Get_size()
    assert data["metadata"]["packing"]["particles"] == 100
    glob = [r for r in records if r["method"] == "global" and r["predictor"] == "stress"]
    assert all(r["residual_force"] < 1e-10 for r in glob)
    # moduli in units of kn: kn = 2 gives the same K/kn as the network at kn = 1
    assert (out / "scene.resolved.toml").exists()
    assert (out / "global_kt0.5_particles.xdmf").exists()
    # a second run resumes: nothing is recomputed, the records are identical
    again = run(scene)
    assert [r["K"] for r in again] == [r["K"] for r in records]
    assert [r["wall_s"] for r in again] == [r["wall_s"] for r in records]
    # a shorter list of ratios reuses the finished one (the other is copied aside)
    scene["contact"]["kt_over_kn"] = [0.5]
    assert len(run(scene)) == 5


def test_moduli_are_reported_in_units_of_kn(shared_tmp):
    text = BASIC.replace("kn = 2.0", "kn = 1.0")
    one = run(scenes.load(write_scene(shared_tmp, text)), fresh=True)
    two = run(scenes.load(write_scene(shared_tmp, BASIC)), fresh=True)
    np.testing.assert_allclose([r["K"] for r in one], [r["K"] for r in two], rtol=1e-12)


def test_xdmf_reads_back_with_the_solution(shared_tmp):
    import meshio

    pk = triangular_lattice(4, 4)
    text = BASIC.replace("kt_over_kn = [0.5, 1.0]", "kt_over_kn = [0.5]")
    run(scenes.load(write_scene(shared_tmp, text, packing=pk)), fresh=True)
    parts = meshio.read(shared_tmp / "out" / "global_kt0.5_particles.xdmf")
    lines = meshio.read(shared_tmp / "out" / "global_kt0.5_contacts.xdmf")
    assert len(parts.points) == 16 and len(lines.cells[0].data) == pk.n_contacts
    # the lattice's exact fluctuation is zero; the forces are the affine ones (kn = 2, |l| = 1)
    assert np.abs(parts.point_data["u_K"]).max() < 1e-12
    np.testing.assert_allclose(lines.cell_data["fn_K"][0], 2.0, rtol=1e-12)
    # every contact is drawn with its branch length: wrap-around goes to the image point
    ends = lines.points[lines.cells[0].data]
    np.testing.assert_allclose(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1), 1.0, rtol=1e-12)
    assert lines.point_data["image"].sum() > 0
    np.testing.assert_allclose(parts.point_data["radius"], 0.5)


def test_rattlers_are_counted_and_left_out(shared_tmp):
    pk = perturbed_lattice(10, 10, seed=3)
    keep = ~np.any(pk.contacts == 0, axis=1)  # particle 0 loses all its contacts
    pk.contacts, pk.shift = pk.contacts[keep], pk.shift[keep]
    run(scenes.load(write_scene(shared_tmp, BASIC, packing=pk)), fresh=True)
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert meta["packing"]["filtering"]["rattlers_in_file"] == 1
    assert meta["packing"]["particles"] == 99


def run_cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "granfem", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.serial
def test_cli_help_documents_scene_and_petsc_options():
    out = run_cli("--help")
    assert out.returncode == 0
    for words in ("kt_over_kn", "[analysis]", "-granfem_global_ksp_type", "results.csv"):
        assert words in out.stdout


@pytest.mark.serial
def test_cli_errors_exit_non_zero_without_traceback(tmp_path):
    bad = write_scene(tmp_path, BASIC.replace("kn = 2.0", "kn = -2.0"))
    out = run_cli(str(bad))
    assert out.returncode != 0 and "contact.kn" in out.stderr and "Traceback" not in out.stderr
    missing = tmp_path / "scene2.toml"
    missing.write_text(BASIC.replace("packing.h5", "absent.h5"))
    out = run_cli(str(missing))
    assert out.returncode != 0 and "absent.h5" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.serial
def test_cli_runs_a_scene_with_petsc_options(tmp_path):
    scene = write_scene(tmp_path, BASIC)
    out = run_cli(str(scene), "-granfem_global_ksp_type", "cg", "-granfem_global_pc_type", "gamg",
                  "-granfem_global_ksp_rtol", "1e-12")
    assert out.returncode == 0, out.stderr
    records = json.loads((tmp_path / "out" / "results.json").read_text())["records"]
    glob = [r for r in records if r["method"] == "global"]
    assert glob and all(r["solver"]["ksp_type"] == "cg" for r in glob)


def test_generated_packing_scene_is_cached(shared_tmp):
    text = BASIC.replace('file = "packing.h5"', 'cache_dir = "cache"\n[packing.generate]\n'
                         'preset = "G429"\nn = 200\nseed = 5').replace("[0.5, 1.0]", "[1.0]")
    path = write_scene(shared_tmp, text)
    scene = scenes.load(path)
    assert scene["packing"]["generate"]["n"] == 200  # the preset's parameters filled in
    run(scene)
    cached = sorted((shared_tmp / "cache").glob("*.h5"))
    assert len(cached) == 1
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert meta["packing"]["file"] == str(cached[0])
    assert meta["packing"]["particles_in_file"] == 200


def test_text_packing_scene_detects_contacts(shared_tmp):
    """An 'x y r' file of a triangular lattice: contacts found by overlap, exact moduli."""
    pk = triangular_lattice(6, 6)
    xyr = shared_tmp / "lattice.xyr"
    if MPI.COMM_WORLD.Get_rank() == 0:
        np.savetxt(xyr, np.column_stack([pk.x, pk.r]))
    box = ", ".join(repr(float(v)) for v in pk.box)
    text = BASIC.replace('file = "packing.h5"', f'file = "lattice.xyr"\nbox = [{box}]\n'
                         'contact_tol = 1e-9')
    records = run(scenes.load(write_scene(shared_tmp, text)), fresh=True)
    glob = {r["kt_over_kn"]: r for r in records
            if r["method"] == "global" and r["predictor"] == "stress"}
    exact = {r["kt_over_kn"]: r for r in records if r["method"] == "mean_field_exact"
             and r["predictor"] == "stress"}
    for ratio, rec in glob.items():  # a lattice deforms affinely: global = uniform strain
        assert rec["K"] == pytest.approx(exact[ratio]["K"], rel=1e-10)
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert meta["packing"]["contacts"] == pk.n_contacts
