"""Reliability and security (issue 13): a scene is data, no rank hangs, no silent wrong
answer, a one-line message naming the file and the key instead of a traceback, and
nothing left behind in an output folder."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import write_scene
from mpi4py import MPI
from petsc4py import PETSc

from granfem import scene as scenes
from granfem.errors import InputError, SolverError
from granfem.model.network import build_network
from granfem.packing.io import read_packing, write_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.solvers import global_solve
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.petsc import GlobalSystem
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
[packing]
file = "packing.h5"
[contact]
kt_over_kn = [0.5]
[analysis]
methods = ["global", "mean_field"]
[output]
dir = "out"
xdmf = false
"""


def write(directory: Path, text: str, packing=None) -> Path:
    return write_scene(directory, text, packing or perturbed_lattice(6, 6, seed=2))


def error_of(tmp_path, text) -> InputError:
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        scenes.load(path)
    return info.value


def g408_system(kt=0.5):
    packing = read_packing(ROOT / "inputs" / "packing_G408_N2000.h5")
    return GlobalSystem(build_network(packing), ContactLaw(1.0, kt), MPI.COMM_WORLD)


def test_scene_options_reach_mumps_and_the_ksp_and_then_leave():
    """MUMPS reads its ICNTL options at PCSetUp, after KSPSetFromOptions: the scene's must
    still be in the database then, and gone after the solver."""
    system = g408_system()
    default = global_solve.GlobalSolver(system)
    ordering = global_solve.mumps_ordering(MPI.COMM_WORLD.Get_size())
    assert default.infog(7) == ordering == (0 if MPI.COMM_WORLD.Get_size() == 1 else 2)
    default.destroy()
    other = 4  # PORD, never a default
    scene = global_solve.GlobalSolver(system, options={"mat_mumps_icntl_7": other})
    assert scene.infog(7) == other  # the scene's ordering was used
    scene.destroy()
    cg = global_solve.GlobalSolver(system, options={"ksp_type": "cg", "pc_type": "jacobi",
                                                    "ksp_rtol": 1e-3})
    assert cg.ksp.getType() == "cg" and cg.ksp.getTolerances()[0] == 1e-3
    cg.destroy()
    assert not [k for k in PETSc.Options().getAll() if k.startswith(global_solve.PREFIX)]
    system.destroy()


def test_options_leave_the_database_when_a_solve_fails():
    system = g408_system()
    with pytest.raises(SolverError):
        global_solve.solve_global(system, options={"ksp_type": "cg", "pc_type": "none",
                                                   "ksp_max_it": 2})
    assert not [k for k in PETSc.Options().getAll() if k.startswith(global_solve.PREFIX)]
    system.destroy()


def test_unknown_petsc_type_is_a_one_line_error():
    system = g408_system()
    with pytest.raises(SolverError) as info:
        global_solve.solve_global(system, options={"pc_type": "nosuchpc"})
    assert "Unable to find requested PC type nosuchpc" in str(info.value)
    assert "\n" not in str(info.value) and info.value.collective
    system.destroy()


# -- every number checked ---------------------------------------------------------------------
@pytest.mark.parametrize("text, field, words", [
    ("[contact]\nkt_over_kn = [nan]\n", "contact.kt_over_kn[0]", "finite"),
    ("[contact]\nkn = nan\n", "contact.kn", "finite"),
    ("[contact]\nkn = inf\n", "contact.kn", "finite"),
    ("[contact]\nkt_over_kn = [inf]\n", "contact.kt_over_kn[0]", "finite"),
    ("[contact]\nkn = 1e200\n", "contact.kn", "1e150"),
    ("[contact]\nkn = 1e100\nkt_over_kn = [1e100]\n", "contact.kt_over_kn", "at most"),
    ("[analysis]\nresidual_tol = nan\n", "analysis.residual_tol", "finite"),
    ("[analysis]\npinv_rcond = -inf\n", "analysis.pinv_rcond", "finite"),
    ("[packing]\ncontact_tol = -0.5\n", "packing.contact_tol", "[0, 1)"),
    ("[packing]\ntile = [4611686018427387904, 1]\n", "packing.tile", "[1, 1024]"),
    ("[contact]\nkt_over_kn = [0.5, 1.0, 0.5]\n", "contact.kt_over_kn", "each value once"),
    ("[analysis]\norders = [2, 2]\n", "analysis.orders", "each value once"),
    ("[analysis]\npin_particle = -3\n", "analysis.pin_particle", "-1"),
])
def test_scene_numbers_are_finite_in_range_and_unique(tmp_path, text, field, words):
    text = text.replace("[packing]\n", "")
    extra = text if "contact_tol" not in text and "tile" not in text else ""
    packing = "[packing]\nfile = 'p.h5'\n" + (text if not extra else "")
    err = error_of(tmp_path, packing + extra)
    assert err.field == field and words in err.expected, err


def test_tiling_beyond_32_bit_indices_is_refused():
    from granfem.packing.tiling import tile

    with pytest.raises(InputError) as info:
        tile(perturbed_lattice(4, 4), 2**20, 2**20)
    assert info.value.field == "packing.tile"


# -- no silent wrong answers ------------------------------------------------------------------
def test_suspicious_subassembly_predictions_are_flagged(shared_tmp):
    """The shipped perturbed lattice at kt/kn = 1e8, m = 4: the stress-based G is huge and
    negative (the method's own failure at large kt/kn); it must be flagged and warned of."""
    text = f"""
[packing]
file = "{ROOT / 'inputs' / 'perturbed_lattice_N400.h5'}"
[contact]
kt_over_kn = [1e8]
[analysis]
methods = ["subassembly"]
orders = [4]
predictors = ["stress"]
[output]
dir = "out"
xdmf = false
"""
    path = shared_tmp / "scene.toml"
    if MPI.COMM_WORLD.Get_rank() == 0:
        path.write_text(text)
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(path), fresh=True)
    sub = [r for r in records if r["method"] == "subassembly"][0]
    assert sub["G"] < 0 and "negative G" in sub["flags"]
    assert any("outside [-1, 1]" in f for f in sub["flags"])
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert any("negative G" in w for w in meta["warnings"])
    glob = [r for r in records if r["method"] == "global"]
    assert all(r["G"] > 0 for r in glob)


def test_coincident_and_oversized_disks_are_refused(tmp_path):
    pk = perturbed_lattice(4, 4, seed=1)
    x = pk.x.copy()
    x[5] = x[9]
    pk.x = x
    with pytest.raises(InputError) as info:
        pk.validate()
    assert info.value.field == "x" and "coincide" in info.value.expected
    pk = perturbed_lattice(4, 4, seed=1)
    r = pk.r.copy()
    r[3] = 1e6 * r[3]
    pk.r = r
    with pytest.raises(InputError) as info:
        pk.validate()
    assert info.value.field == "r" and "narrower than the box" in info.value.expected


def test_many_bad_indices_are_listed_briefly(tmp_path):
    pk = perturbed_lattice(4, 4, seed=1)
    contacts = np.repeat(pk.contacts[:1], 100_000, axis=0)
    shift = np.repeat(pk.shift[:1], 100_000, axis=0)
    bad = dict(box=pk.box, x=pk.x, r=pk.r, contacts=contacts, shift=shift)
    np.savez(tmp_path / "dup.npz", **bad)
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "dup.npz")
    assert "100000 in all" in str(info.value) and len(str(info.value)) < 400


# -- clear messages for bad files -----------------------------------------------------------
def test_corrupt_files_give_one_line_errors(tmp_path):
    good = tmp_path / "good.h5"
    write_packing(good, perturbed_lattice(4, 4, seed=1))
    data = good.read_bytes()
    (tmp_path / "truncated.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "truncated.h5")
    assert info.value.field == "file" and "HDF5" in info.value.expected
    with h5py.File(good, "a") as h5:
        h5.attrs["params.json"] = "{not json"
    with pytest.raises(InputError) as info:
        read_packing(good)
    assert info.value.field == "params.json"
    folder = tmp_path / "scene_dir.toml"
    folder.mkdir()
    with pytest.raises(InputError, match="directory"):
        scenes.load(folder)
    latin = tmp_path / "latin.toml"
    latin.write_bytes("[packing]\nfile = 'caf\xe9.h5'\n".encode("latin-1"))
    with pytest.raises(InputError, match="UTF-8"):
        scenes.load(latin)


def test_a_network_without_contacts_is_an_input_error(shared_tmp):
    pk = perturbed_lattice(4, 4, seed=1)
    pk.contacts, pk.shift = pk.contacts[:1], pk.shift[:1]  # one contact: filtered away
    path = write(shared_tmp, SCENE, packing=pk)
    with pytest.raises(InputError) as info:
        run(scenes.load(path), fresh=True)
    assert info.value.field == "contacts" and "none left" in info.value.expected


def test_a_symlinked_packing_is_judged_by_its_own_name(shared_tmp):
    path = write(shared_tmp, SCENE.replace("packing.h5", "link.h5"))
    if MPI.COMM_WORLD.Get_rank() == 0:
        os.replace(shared_tmp / "packing.h5", shared_tmp / "data.bin")
        os.symlink(shared_tmp / "data.bin", shared_tmp / "link.h5")
    MPI.COMM_WORLD.Barrier()
    scene = scenes.load(path)
    assert scene["packing"]["file"].endswith("link.h5")
    assert run(scene, fresh=True)


# -- resume keyed on content; nothing left behind ---------------------------------------------
def test_a_regenerated_packing_does_not_resume_old_records(shared_tmp):
    path = write(shared_tmp, SCENE)
    first = run(scenes.load(path), fresh=True)
    write(shared_tmp, SCENE, packing=perturbed_lattice(6, 6, seed=7))  # same path, new content
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert info.value.field == "output.dir" and "another scene" in info.value.expected
    again = run(scenes.load(path), fresh=True)  # --fresh: the old results are moved aside
    assert again[0]["K"] != first[0]["K"]
    aside = list(shared_tmp.joinpath("out").glob("previous-*/results.json"))
    assert len(aside) == 1
    assert json.loads(aside[0].read_text())["records"][0]["K"] == first[0]["K"]


def test_resume_reuses_finished_ratios_and_keeps_dropped_ones(shared_tmp):
    path = write(shared_tmp, SCENE.replace("[0.5]", "[0.5, 1.0]"))
    both = run(scenes.load(path), fresh=True)
    write(shared_tmp, SCENE)  # the list shrinks to [0.5]: reused, 1.0 copied aside
    one = run(scenes.load(path))
    assert [r["wall_s"] for r in one] == [r["wall_s"] for r in both if r["kt_over_kn"] == 0.5]
    assert list(shared_tmp.joinpath("out").glob("previous-*/results.json"))


def test_a_corrupt_results_file_is_not_overwritten(shared_tmp):
    path = write(shared_tmp, SCENE)
    out = shared_tmp / "out"
    if MPI.COMM_WORLD.Get_rank() == 0:
        out.mkdir(exist_ok=True)
        (out / "results.json").write_text('{"records": [')
    MPI.COMM_WORLD.Barrier()
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert info.value.field == "file" and "JSON" in info.value.expected
    assert (out / "results.json").read_text() == '{"records": ['


# -- no rank hangs: the command line under mpiexec -n 2 -------------------------------------
def mpiexec(*args, cwd, timeout=120):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "ORTE_", "OPAL_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1",
               OMPI_MCA_btl_vader_single_copy_mechanism="none")
    return subprocess.run(["mpiexec", "-n", "2", sys.executable, "-m", "granfem", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.serial
@pytest.mark.parametrize("case, expected", [
    ("output_through_a_file", "output.dir"),
    ("bad_scene", "contact.kn"),
    ("missing_packing", "absent.h5"),
    ("unknown_pc_type", "Unable to find requested PC type nosuchpc"),
    ("corrupt_results", "results.json"),
])
def test_two_ranks_end_with_one_message_and_non_zero_status(tmp_path, case, expected):
    text = SCENE
    if case == "output_through_a_file":
        (tmp_path / "afile").write_text("a file, not a folder")
        text = SCENE.replace('dir = "out"', 'dir = "afile/out"')
    elif case == "bad_scene":
        text = SCENE.replace("[contact]", "[contact]\nkn = -1.0")
    elif case == "missing_packing":
        text = SCENE.replace("packing.h5", "absent.h5")
    elif case == "unknown_pc_type":
        text = SCENE + "[solver]\noptions = { pc_type = 'nosuchpc' }\n"
    elif case == "corrupt_results":
        (tmp_path / "out").mkdir()
        (tmp_path / "out" / "results.json").write_text("{")
    path = write(tmp_path, text)
    out = mpiexec(str(path), cwd=tmp_path)  # a hang fails the test by its timeout
    assert out.returncode != 0
    mine = [line for line in out.stderr.splitlines() if line.startswith("granfem: error")]
    assert len(mine) == 1 and expected in mine[0], out.stderr
    assert "Traceback" not in out.stderr


def test_an_error_met_by_one_rank_aborts_the_whole_job(capsys):
    """A non-collective error (met by one rank only) ends every rank through MPI_Abort after
    its message; a collective one is printed once (rank 0) and returns status 1."""
    from granfem.cli import fail

    class FakeComm:
        def __init__(self, rank, size):
            self.rank, self.size, self.aborted = rank, size, None

        def Get_rank(self):
            return self.rank

        def Get_size(self):
            return self.size

        def Abort(self, code):
            self.aborted = code

    comm = FakeComm(1, 2)
    assert fail(comm, "granfem: error: x", collective=False) == 1
    assert comm.aborted == 1 and "[rank 1] granfem: error: x" in capsys.readouterr().err
    comm = FakeComm(1, 2)
    assert fail(comm, "granfem: error: y", collective=True) == 1
    assert comm.aborted is None and capsys.readouterr().err == ""  # rank 0 prints it
    comm = FakeComm(0, 1)
    assert fail(comm, "granfem: error: z", collective=False) == 1 and comm.aborted is None
