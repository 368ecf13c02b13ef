"""Threads of a granfem process (granfem.solvers.threads): numba's threading layer, the
threads per rank of numba and OpenBLAS, and BLAS threads around the solves.

The numba tests run a threaded DEM in a fresh interpreter (numba fixes its layer and pool once
per process) with an environment built for the case: no MPI launcher's variables unless the
case sets them, no user's thread settings unless the case sets them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mpi4py import MPI

from granfem.solvers.threads import NUMBA_LAYER, blas_threads, threads_per_rank

# a threaded DEM of the size of tests/test_dem.py's threaded test (1,000 disks, 2 blocks):
# compression and FIRE, then the process's threading metadata as JSON on the last line
DEM_RUN = """
import json, sys
from granfem.generator.dem import DEM
from granfem.generator.gas import initial_gas
from granfem.generator.params import resolve_params
from granfem.solvers.threads import threading_metadata

steps = int(sys.argv[1])
x, r, box = initial_gas(resolve_params({"n": 1000, "eta0": 0.7, "seed": 3}))
dem = DEM(x, r, box, kt=0.5, mu=0.3, threads=2)
dem.run(steps, damping="local", alpha=0.7, servo="rate", edot=[-1e-3, -1e-3])
dem.run(steps, damping="fire", fire_dt_max=3 * dem.dt0, check_every=50, stop_ratio=0)
print(json.dumps(threading_metadata()))
"""
# seconds on a quiet 2-core machine (the busy test's 2 x 300 steps), 69 s for 2 x 1,000 steps
# beside a busy loop at load 16; TBB stalled such a run for > 17 min (issue 25)
TIMEOUT_S = 600
CLEAN = ("NUMBA_", "OMP_", "OPENBLAS_", "OMPI_", "PMIX_", "PMI_", "MPI_LOCALNRANKS",
         "SLURM_", "GOTO_NUM_THREADS")


def clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(CLEAN)}
    env.update(extra)
    return env


def run_dem(env, steps=100, timeout=TIMEOUT_S) -> dict:
    done = subprocess.run([sys.executable, "-c", DEM_RUN, str(steps)], env=env, timeout=timeout,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def tbb_available(env) -> bool:
    """Whether numba can load its TBB layer here (libtbb12 installed)."""
    probe = "from numba.np.ufunc import parallel, tbbpool; parallel._check_tbb_version_compatible()"
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                          timeout=TIMEOUT_S).returncode == 0


def test_tbb_is_installed_so_that_the_suite_meets_it():
    """scripts/install.sh installs libtbb12: the suite runs where numba's default is TBB."""
    assert tbb_available(clean_env()), "numba cannot load TBB: run scripts/install.sh"


@pytest.mark.serial
def test_numba_runs_the_chosen_layer_although_tbb_is_available():
    """numba's default would take TBB (installed: the test above); granfem asks for its own."""
    meta = run_dem(clean_env())
    assert meta["numba_threading_layer"] == NUMBA_LAYER
    assert meta["numba_threading_layer_requested"] == NUMBA_LAYER


@pytest.mark.serial
def test_a_users_threading_layer_wins():
    other = "omp" if NUMBA_LAYER != "omp" else "workqueue"
    meta = run_dem(clean_env(NUMBA_THREADING_LAYER=other))
    assert meta["numba_threading_layer"] == other


@pytest.mark.serial
def test_threaded_dem_finishes_beside_a_busy_process():
    """The threaded DEM (2 threads) with a Python loop busy on one core beside it ends within
    the timeout (over 100x its quiet time) and runs the chosen layer; nothing is timed."""
    # the competitor bounds itself (no `timeout` wrapper: killing the wrapper would leave
    # the loop running), and is killed as soon as the DEM is done
    busy = subprocess.Popen([sys.executable, "-c", "import time\n"
                             f"end = time.monotonic() + {2 * TIMEOUT_S}\n"
                             "while time.monotonic() < end: pass"])
    try:
        meta = run_dem(clean_env(), steps=300)
        assert busy.poll() is None  # the competitor ran throughout
    finally:
        busy.kill()
        busy.wait()
    assert meta["numba_threading_layer"] == NUMBA_LAYER
    assert meta["numba_threads"] == min(2, meta["numba_max_threads"])


@pytest.mark.serial
def test_ranks_times_threads_stay_within_the_cores():
    """Under a launcher that started 2 ranks on the node, numba's threads and OpenBLAS's are
    held to cores // 2 each (the DEM still cuts its work into 2 blocks)."""
    meta = run_dem(clean_env(OMPI_COMM_WORLD_LOCAL_SIZE="2"))
    share = max(1, len(os.sched_getaffinity(0)) // 2)
    assert meta["local_ranks"] == 2
    assert meta["numba_threads"] == min(share, meta["numba_max_threads"])
    if meta["blas"] is not None:
        assert meta["blas_threads"] == share


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 cores to tell the counts")
@pytest.mark.serial
def test_the_users_thread_counts_win_over_the_limit():
    meta = run_dem(clean_env(OMPI_COMM_WORLD_LOCAL_SIZE="2", NUMBA_NUM_THREADS="2",
                             OPENBLAS_NUM_THREADS="2"))
    assert meta["numba_threads"] == 2
    if meta["blas"] is not None:
        assert meta["blas_threads"] == 2


def test_generated_packings_and_results_record_the_threads():
    """The generator's packing attributes carry the layer numba ran and the thread counts."""
    from granfem.generator.dem import DEM
    from granfem.generator.gas import initial_gas
    from granfem.generator.params import resolve_params
    from granfem.generator.protocol import to_packing
    from granfem.solvers.threads import numba_layer_in_use, threading_metadata

    p = resolve_params({"n": 200, "eta0": 0.6, "seed": 3})
    dem = DEM(*initial_gas(p), threads=2)
    dem.run(20)
    attrs = to_packing(dem, p).attrs
    assert attrs["threading"]["numba_threading_layer"] == numba_layer_in_use() is not None
    assert attrs["threading"] == threading_metadata()


def test_threads_per_rank_shares_the_affinity_among_the_ranks_on_the_node():
    comm = MPI.COMM_WORLD
    cores = len(os.sched_getaffinity(0))
    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    same = sum(1 for a in node.allgather(frozenset(os.sched_getaffinity(0)))
               if a == frozenset(os.sched_getaffinity(0)))
    node.Free()
    assert threads_per_rank(comm) == max(1, cores // same)


def test_blas_threads_restores_the_count():
    from granfem.solvers.threads import _openblas

    lib = _openblas()
    before = lib.openblas_get_num_threads() if lib else None
    with blas_threads(1):
        if lib:
            assert lib.openblas_get_num_threads() == 1
    if lib:
        assert lib.openblas_get_num_threads() == before


@pytest.mark.serial  # processes of its own
def test_numba_cache_follows_the_sources(tmp_path):
    """numba's cache folder is named by a digest of granfem's sources (granfem/__init__.py),
    so a kernel cached against older code of a module it calls is never loaded (that
    crashed the DEM after an update); a user's NUMBA_CACHE_DIR wins."""
    import granfem

    package = Path(granfem.__file__).resolve().parent
    expected = package / "__pycache__" / f"numba-{granfem.source_digest(package)}"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    probe = "import granfem, os; print(os.environ['NUMBA_CACHE_DIR'])"
    got = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert Path(got) == expected
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    got = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert got == str(tmp_path / "mine")
    # the digest changes when a module changes, and only then
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 2\n")
    before = granfem.source_digest(tmp_path / "pkg")
    assert granfem.source_digest(tmp_path / "pkg") == before
    (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 3\n")
    assert granfem.source_digest(tmp_path / "pkg") != before
