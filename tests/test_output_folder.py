"""The output folder (issue 25, kinds 2 and 3): a run deletes or moves only the files a run
of its scene wrote (the manifest), never a user's whatever its name, and one run at a time
holds the folder (a lock taken before anything is read or deleted)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import QUICK_SCENE, write_scene
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.output import folder, manifest
from granfem.packing.io import write_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]

SCENE = QUICK_SCENE


def user_files(out: Path) -> dict:
    """A user's files in the output folder, named as granfem's temporaries and fields are
    (and were, before the manifest); rank 0 writes them. Returns name -> content."""
    files = {".notes.tmp": "mine", ".results.tmp": "mine too",
             ".results.json.abcdefgh.tmp": "named as granfem's temporaries are",
             ".xdmf-a1b2c3d4/global_kt1_particles.h5": "named as a claimed field is",
             "lattice_kt1_particles.h5": None,  # a packing, read by the scene below
             "other_kt0.5_contacts.xdmf": "<Xdmf/>", "global_kt0.25_particles.h5": "mine",
             ".xdmf-mine/keep.txt": "kept", ".xdmf-abcdefgh/notes.txt": "kept"}
    if MPI.COMM_WORLD.Get_rank() == 0:
        out.mkdir(parents=True, exist_ok=True)
        write_packing(out / "lattice_kt1_particles.h5", perturbed_lattice(6, 6, seed=4))
        for name, text in files.items():
            if text is not None:
                (out / name).parent.mkdir(exist_ok=True)
                (out / name).write_text(text)
    MPI.COMM_WORLD.Barrier()
    return {n: (out / n).read_bytes() for n in files}


def assert_kept(out: Path, files: dict):
    for name, content in files.items():
        assert (out / name).is_file(), f"{name} was deleted or moved"
        assert (out / name).read_bytes() == content, name


@pytest.mark.parametrize("xdmf", [False, True])
def test_a_users_files_are_never_deleted_or_moved(shared_tmp, xdmf):
    """A packing named like a field file, read from the output folder, and files named like
    temporaries survive a run, its resume and a --fresh run of another scene."""
    out = shared_tmp / "out"
    mine = user_files(out)
    text = SCENE.replace('"packing.h5"', '"out/lattice_kt1_particles.h5"')
    text = text.replace("xdmf = false", f"xdmf = {str(xdmf).lower()}")
    path = write_scene(shared_tmp, text)
    first = run(scenes.load(path))
    assert_kept(out, mine)
    assert run(scenes.load(path))[0]["wall_s"] == first[0]["wall_s"]  # resumed
    assert_kept(out, mine)
    write_scene(shared_tmp, text.replace("[0.5]", "[1.0]").replace(
        "[contact]", "[contact]\nlever_arm = 'contact_point'"))
    run(scenes.load(path), fresh=True)  # another scene: its results go aside, not the user's
    assert_kept(out, mine)
    aside = list(out.glob("previous-*"))
    assert len(aside) == 1 and (aside[0] / "results.json").is_file()
    names = sorted(p.name for p in aside[0].iterdir())
    if xdmf:  # the run's own fields moved aside with its results
        assert "global_kt0.5_particles.xdmf" in names and "global_kt0.5_particles.h5" in names
    assert not set(names) & set(mine)


def test_an_interrupted_runs_temporaries_and_unfinished_fields_are_cleaned(shared_tmp):
    """What an interrupted run leaves (fields claimed for a ratio whose records were never
    written, an atomic write's temporary, meshio's temporary folder) is deleted by the next
    run; a user's look-alike files are not."""
    out = shared_tmp / "out"
    path = write_scene(shared_tmp, SCENE.replace("xdmf = false", "xdmf = true"))
    run(scenes.load(path), fresh=True)
    mine = user_files(out)
    unfinished = ["global_kt1_particles.xdmf", "global_kt1_particles.h5"]
    if MPI.COMM_WORLD.Get_rank() == 0:  # the state a run killed during ratio 1.0's fields left
        manifest.lock(out)  # as the run held it
        manifest.claim(out, unfinished)
        (out / unfinished[0]).write_text("written before the kill")
        (out / ".xdmf-k2j4h5g6").mkdir()
        manifest.temporary_made(out / ".xdmf-k2j4h5g6")
        (out / ".xdmf-k2j4h5g6" / unfinished[1]).write_text("partial")
        (out / ".results.json.k2j4h5g6.tmp").write_text("partial")
        manifest.temporary_made(out / ".results.json.k2j4h5g6.tmp")
        (out / "..granfem-manifest.json.k2j4h5g6.tmp").write_text("partial")
        manifest.release(out)  # killed
    MPI.COMM_WORLD.Barrier()
    run(scenes.load(path))
    names = {p.name for p in out.iterdir()}
    assert not names & {unfinished[0], ".xdmf-k2j4h5g6", ".results.json.k2j4h5g6.tmp",
                        "..granfem-manifest.json.k2j4h5g6.tmp"}
    assert {"global_kt0.5_particles.xdmf", "global_kt0.5_particles.h5"} <= names
    assert_kept(out, mine)
    listed = json.loads((out / manifest.MANIFEST_FILE).read_text())
    assert listed["pending"] == [] and listed["temporaries"] == []
    assert listed["files"]["global_kt0.5_particles.h5"] == 0.5


def test_a_tampered_manifest_cannot_delete_outside_the_folder(shared_tmp):
    out = shared_tmp / "out"
    victim = shared_tmp / "victim.txt"
    path = write_scene(shared_tmp, SCENE)
    if MPI.COMM_WORLD.Get_rank() == 0:
        out.mkdir()
        victim.write_text("keep")
        (out / manifest.MANIFEST_FILE).write_text(json.dumps(
            {"files": {"../victim.txt": 0.25}, "pending": ["../victim.txt"]}))
    MPI.COMM_WORLD.Barrier()
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert manifest.MANIFEST_FILE in info.value.source and victim.read_text() == "keep"


# -- one run at a time -----------------------------------------------------------------------
HOLD = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
fcntl.flock(fd, fcntl.LOCK_EX)
os.write(fd, b"%d on elsewhere" % os.getpid())
print("held", flush=True)
time.sleep(60)
"""


@pytest.mark.serial
def test_a_locked_folder_is_refused_before_anything_is_deleted(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    claimed = ["global_kt1_particles.h5"]
    manifest.lock(out)  # a pending file of a run and its listed temporary
    manifest.claim(out, claimed)
    (out / claimed[0]).write_text("being written")
    (out / ".results.json.a1b2c3d4.tmp").write_text("being written")
    manifest.temporary_made(out / ".results.json.a1b2c3d4.tmp")
    manifest.release(out)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out / manifest.LOCK_FILE)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(InputError) as info:
            folder.prepare(out, ["f"], lambda record: True, fresh=False)
        message = str(info.value)
        assert str(out) in message and f"pid {holder.pid}" in message and "\n" not in message
        assert (out / claimed[0]).is_file() and (out / ".results.json.a1b2c3d4.tmp").is_file()
    finally:
        holder.kill()
        holder.wait()
    # free again: cleaned up
    assert folder.prepare(out, ["f"], lambda record: True, fresh=False) == []
    assert not (out / claimed[0]).exists()
    assert not (out / ".results.json.a1b2c3d4.tmp").exists()
    manifest.release(out)


def granfem(*args, cwd, ranks=1, **kwargs):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "ORTE_", "OPAL_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1",
               OMPI_MCA_btl_vader_single_copy_mechanism="none", PYTHONUNBUFFERED="1")
    command = [sys.executable, "-m", "granfem", *args]
    if ranks > 1:
        command = ["mpiexec", "-n", str(ranks), *command]
    return subprocess.Popen(command, cwd=cwd, env=env, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, **kwargs)


LONG = """
[packing]
file = "P.h5"
tile = [2, 2]
[contact]
kt_over_kn = [0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05]
lever_arm = "{lever}"
[analysis]
methods = ["global"]
[output]
dir = "out"
"""


@pytest.mark.serial
def test_a_second_run_into_a_busy_folder_is_refused_and_the_first_keeps_its_results(tmp_path):
    """Two scenes that differ only in lever_arm, the second started (on 2 ranks) while the
    first runs: the second ends at once with one line naming the folder and the first's
    pid; the first's results and resolved scene are its own."""
    os.symlink(ROOT / "inputs" / "packing_G408_N2000.h5", tmp_path / "P.h5")
    (tmp_path / "a.toml").write_text(LONG.format(lever="radius"))
    (tmp_path / "b.toml").write_text(LONG.format(lever="contact_point"))
    first = granfem("a.toml", cwd=tmp_path)
    try:
        for line in first.stdout:  # the folder is prepared (and locked) before the first ratio
            if line.startswith("kt/kn"):
                break
        second = granfem("b.toml", cwd=tmp_path, ranks=2)
        _, err = second.communicate(timeout=120)  # a hang fails the test
        assert first.poll() is None, "the first run ended before the second was refused"
        assert second.returncode != 0
        mine = [line for line in err.splitlines() if line.startswith("granfem: error")]
        assert len(mine) == 1, err
        assert str(tmp_path / "out") in mine[0] and f"pid {first.pid} " in mine[0]
        first.communicate(timeout=300)
        assert first.returncode == 0
    finally:
        first.kill()
    out = tmp_path / "out"
    results = json.loads((out / "results.json").read_text())
    assert len(results["records"]) == 2 * 10  # stress and energy rows of every ratio
    resolved = scenes.load(out / "scene.resolved.toml")
    assert resolved["contact"]["lever_arm"] == "radius"


@pytest.mark.serial
def test_a_run_refused_for_another_scenes_results_changes_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text(json.dumps(
        {"metadata": {"scene_fingerprint": "another"}, "records": []}))
    manifest.lock(out)  # an interrupted run of that scene left a pending field and a temporary
    manifest.claim(out, ["global_kt1_particles.h5"])
    (out / "global_kt1_particles.h5").write_text("partial")
    (out / ".results.json.a1b2c3d4.tmp").write_text("partial")
    manifest.temporary_made(out / ".results.json.a1b2c3d4.tmp")
    manifest.release(out)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(InputError) as info:
        folder.prepare(out, ["this"], lambda record: True, fresh=False)
    assert "another scene's results" in info.value.expected
    assert sorted(p.name for p in out.iterdir()) == before
    manifest.lock(out)  # the lock was released with the refusal
    manifest.release(out)


def test_a_users_file_named_as_a_field_is_never_overwritten(shared_tmp):
    out = shared_tmp / "out"
    if MPI.COMM_WORLD.Get_rank() == 0:
        out.mkdir()
        write_packing(out / "global_kt0.5_particles.h5", perturbed_lattice(6, 6, seed=5))
    MPI.COMM_WORLD.Barrier()
    mine = (out / "global_kt0.5_particles.h5").read_bytes()
    path = write_scene(shared_tmp, SCENE.replace("xdmf = false", "xdmf = true"))
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert info.value.field == "output.xdmf" and "global_kt0.5_particles.h5" in info.value.source
    assert (out / "global_kt0.5_particles.h5").read_bytes() == mine
