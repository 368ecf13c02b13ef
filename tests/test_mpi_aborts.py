"""No 2-rank job hangs or ends silently: an error the ranks meet together ends the job with
one message and a non-zero status; an error met by one rank alone (a PETSc viewer's file,
opened by rank 0 alone; a peer stuck in a collective call) ends every rank; SIGINT to any
rank, or to all, ends the whole job promptly with a message. Every job runs under
mpiexec -n 2 with a timeout, so that a hang fails the test; the choice between a message
and MPI_Abort (granfem.cli.fail) is checked with a stand-in communicator."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import GLOBAL_SCENE, QUICK_SCENE, child_environment, write_quick_scene, write_scene

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.serial

SCENE = GLOBAL_SCENE


def environment() -> dict:
    return child_environment(PYTHONUNBUFFERED="1")


def mpiexec(*command, cwd, timeout=120):
    return subprocess.run(["mpiexec", "-n", "2", sys.executable, *command], cwd=cwd,
                          env=environment(), capture_output=True, text=True, timeout=timeout)


def errors(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "granfem: error" in line]


# -- one message, non-zero status ---------------------------------------------------------
@pytest.mark.parametrize("case, expected", [
    ("output_through_a_file", "output.dir"),
    ("bad_scene", "contact.kn"),
    ("missing_packing", "absent.h5"),
    ("unknown_pc_type", "Unable to find requested PC type nosuchpc"),
    ("corrupt_results", "results.json"),
])
def test_two_ranks_end_with_one_message_and_non_zero_status(tmp_path, case, expected):
    text = QUICK_SCENE
    if case == "output_through_a_file":
        (tmp_path / "afile").write_text("a file, not a folder")
        text = QUICK_SCENE.replace('dir = "out"', 'dir = "afile/out"')
    elif case == "bad_scene":
        text = QUICK_SCENE.replace("[contact]", "[contact]\nkn = -1.0")
    elif case == "missing_packing":
        text = QUICK_SCENE.replace("packing.h5", "absent.h5")
    elif case == "unknown_pc_type":
        text = QUICK_SCENE + "[solver]\noptions = { pc_type = 'nosuchpc' }\n"
    elif case == "corrupt_results":
        (tmp_path / "out").mkdir()
        (tmp_path / "out" / "results.json").write_text("{")
    path = write_quick_scene(tmp_path, text)
    out = mpiexec("-m", "granfem", str(path), cwd=tmp_path)  # a hang fails by the timeout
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


# -- viewer files ----------------------------------------------------------------------------
@pytest.mark.parametrize("options, written", [
    ("{ ksp_converged_reason = 'ascii:nodir/r.txt' }", "nodir/r.txt"),
    ("{ ksp_monitor = 'ascii:a/b/m.txt', ksp_view = 'ascii:a/v.txt' }", "a/v.txt"),
    ("{ ksp_view_mat = 'binary:mats/K' }", "mats/K.info"),
])
def test_a_viewer_file_in_a_new_folder_is_written_on_two_ranks(tmp_path, options, written):
    path = write_scene(tmp_path, SCENE + f"[solver]\noptions = {options}\n")
    out = mpiexec("-m", "granfem", str(path), cwd=tmp_path)  # hung before: rank 0 alone failed
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "out" / written).is_file()
    assert (tmp_path / "out" / "results.json").is_file()


@pytest.mark.parametrize("plant", ["folder", "symlink"])
def test_a_viewer_file_that_cannot_be_written_is_one_error_on_two_ranks(tmp_path, plant):
    (tmp_path / "out").mkdir()
    if plant == "folder":  # out/r.txt is a folder: only rank 0 opens the file
        (tmp_path / "out" / "r.txt").mkdir()
    path = write_scene(tmp_path, SCENE + "[solver]\noptions = { ksp_converged_reason = "
                       "'ascii:r.txt' }\n")
    if plant == "symlink":  # planted after the scene is written, before the run reads it
        (tmp_path / "elsewhere").mkdir()
        os.symlink(tmp_path / "elsewhere" / "r.txt", tmp_path / "out" / "r.txt")
    out = mpiexec("-m", "granfem", str(path), cwd=tmp_path)
    assert out.returncode != 0 and len(errors(out.stderr)) == 1, out.stderr
    assert "solver.options.ksp_converged_reason" in errors(out.stderr)[0]
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "elsewhere" / "r.txt").exists()


SOLVER_ON_ONE_RANK = """
import sys
from mpi4py import MPI
from granfem.errors import SolverError
from granfem.model.network import build_network
from granfem.packing.io import read_packing
from granfem.solvers import global_solve
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.petsc import GlobalSystem

system = GlobalSystem(build_network(read_packing(sys.argv[1])), ContactLaw(1.0, 0.5),
                      MPI.COMM_WORLD)
try:  # unchecked options: rank 0 alone fails to open the file, in KSPSolve
    global_solve.solve_global(system, loadings=("K",), options={
        "ksp_converged_reason": "ascii:/nonexistent-granfem/r.txt"})
except SolverError as exc:  # a file per rank: mpiexec may drop a rank's last output
    rank = MPI.COMM_WORLD.Get_rank()
    open(f"rank{rank}.txt", "w").write(f"rank {rank} collective={exc.collective}: {exc}")
"""


def test_a_petsc_error_on_one_rank_is_every_ranks_error(tmp_path):
    """The global solver's PETSc calls agree on a failure: rank 0's error (a viewer file it
    alone opens) reaches rank 1, and both destroy the solver together (no hang)."""
    script = tmp_path / "one_rank.py"
    script.write_text(SOLVER_ON_ONE_RANK)
    out = mpiexec(str(script), str(ROOT / "inputs" / "packing_G408_N2000.h5"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = [(tmp_path / f"rank{rank}.txt").read_text() for rank in (0, 1)]
    assert [line[:22] for line in lines] == ["rank 0 collective=True", "rank 1 collective=True"]
    assert all("Cannot open PetscViewer file" in line for line in lines)


STUCK_PEER = """
import sys, time
from mpi4py import MPI
from granfem.errors import SolverError, agreed_or_abort

comm, other = MPI.COMM_WORLD, MPI.COMM_WORLD.Dup()

def action():
    if comm.Get_rank() == 0:
        raise SolverError("rank 0 alone failed")
    other.Barrier()  # rank 1 waits inside a collective call that rank 0 left

t0 = time.monotonic()
agreed_or_abort(comm, action, wait_s=float(sys.argv[1]))
print("returned", flush=True)
"""


def test_an_error_whose_peers_stay_stuck_ends_the_job(tmp_path):
    script = tmp_path / "stuck.py"
    script.write_text(STUCK_PEER)
    t0 = time.monotonic()
    out = mpiexec(str(script), "2", cwd=tmp_path, timeout=60)
    assert out.returncode != 0 and "returned" not in out.stdout
    assert "[rank 0] granfem: error: rank 0 alone failed" in out.stderr
    assert "did not come back within 2 s" in out.stderr
    assert time.monotonic() - t0 < 30


# -- SIGINT ------------------------------------------------------------------------------------
LONG = """
[packing]
file = "P.h5"
tile = [2, 2]
[contact]
kt_over_kn = [0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05]
[analysis]
methods = ["global", "subassembly"]
orders = [1, 2]
[output]
dir = "out"
"""


def ranks_of(launcher: int, timeout=30) -> dict:
    """rank -> pid of mpiexec ``launcher``'s two ranks."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = {}
        for entry in os.listdir("/proc"):
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                if int(stat.rsplit(") ", 1)[1].split()[1]) != launcher:
                    continue
                env = Path(f"/proc/{entry}/environ").read_bytes().split(b"\0")
            except (OSError, ValueError, IndexError):
                continue
            for item in env:
                if item.startswith(b"OMPI_COMM_WORLD_RANK="):
                    found[int(item.split(b"=")[1])] = int(entry)
        if len(found) == 2:
            return found
        time.sleep(0.1)
    raise AssertionError("the two ranks were not found")


def interrupt_two_rank_job(args, cwd, targets) -> str:
    """Start ``mpiexec -n 2 python -m granfem ARGS``, send SIGINT to the ranks ``targets``
    once the first ratio's work is under way, require the job to end within 30 s with a
    non-zero status (a hang fails), and return its standard error."""
    job = subprocess.Popen(["mpiexec", "-n", "2", sys.executable, "-m", "granfem", *args],
                           cwd=cwd, env=environment(), text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           start_new_session=True)
    try:
        for line in job.stdout:
            if line.startswith("kt/kn"):
                break
        time.sleep(1.0)  # inside the first ratio's work
        pids = ranks_of(job.pid)
        sent = time.monotonic()
        for rank in targets:
            os.kill(pids[rank], signal.SIGINT)
        _, err = job.communicate(timeout=60)  # a hang fails the test
        assert time.monotonic() - sent < 30
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
            job.wait()
    assert job.returncode != 0
    return err


@pytest.mark.parametrize("targets", [(0,), (1,), (0, 1)])
def test_sigint_to_any_rank_ends_the_job_promptly(tmp_path, targets):
    os.symlink(ROOT / "inputs" / "packing_G408_N2000.h5", tmp_path / "P.h5")
    (tmp_path / "long.toml").write_text(LONG)
    err = interrupt_two_rank_job(["long.toml"], tmp_path, targets)
    assert "granfem: interrupted; finished kt_over_kn values are saved" in err, err


@pytest.mark.parametrize("targets", [(1,), (0, 1)])
def test_sigint_ends_a_two_rank_paper_run_promptly(tmp_path, targets):
    """The paper command (python -m granfem paper) under the same interrupt handling."""
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "moduli_G408_N2000.toml").write_text(
        (ROOT / "inputs" / "paper" / "moduli_G408_N2000.toml").read_text()
        .replace('base = "base/', f'base = "{ROOT}/inputs/paper/base/')
        .replace('file = "../', f'file = "{ROOT}/inputs/'))
    err = interrupt_two_rank_job(["paper", "--quick", "--scenes", str(scenes),
                                  "--out", str(tmp_path / "out")], tmp_path, targets)
    assert "granfem: interrupted" in err, err


STUCK_IN_NATIVE_CODE = """
import os, sys, time
from mpi4py import MPI
from granfem.cli import Interrupts

comm = MPI.COMM_WORLD
interrupts = Interrupts(comm)
print(os.getpid(), flush=True)
try:
    if comm.Get_rank() == 1:
        time.sleep(120)
    comm.Barrier()  # rank 0 waits here, in native code, for rank 1
except KeyboardInterrupt:
    sys.exit(interrupts.end())
"""


def test_sigint_to_a_rank_stuck_in_native_code_ends_the_job(tmp_path):
    """Python cannot raise KeyboardInterrupt in a rank that waits inside a collective call:
    the watcher ends it, and mpiexec the others."""
    script = tmp_path / "native.py"
    script.write_text(STUCK_IN_NATIVE_CODE)
    job = subprocess.Popen(["mpiexec", "-n", "2", sys.executable, str(script)], cwd=tmp_path,
                           env=environment(), text=True, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, start_new_session=True)
    try:
        job.stdout.readline(), job.stdout.readline()
        pids = ranks_of(job.pid)
        time.sleep(0.5)
        sent = time.monotonic()
        os.kill(pids[0], signal.SIGINT)
        _, err = job.communicate(timeout=60)
        assert time.monotonic() - sent < 30
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
            job.wait()
    assert job.returncode != 0
    assert "[rank 0] granfem: interrupted" in err and "inside a native call" in err, err
