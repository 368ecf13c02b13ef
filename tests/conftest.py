"""Shared fixtures. The suite runs under plain pytest and under ``mpiexec -n 2``; tests
that write files collectively use ``shared_tmp`` (rank 0's directory, broadcast).

A test marked ``serial`` runs no collective code in its own process (it checks numpy or
numba code, or spawns processes of its own, ``mpiexec -n 2`` ones included): under
``mpiexec -n 2`` it would only repeat the same serial work on each rank, so it is skipped
there and runs once, in the one-rank pass. A file whose every test is serial (``pytestmark =
pytest.mark.serial`` at its top) is not even collected there.

A test marked ``two_rank_pass`` (the paper ``--quick`` check) is deselected by the one-rank
pass of scripts/test.sh, which checks it on two ranks only; plain ``pytest`` runs it.

Under pytest-xdist's ``--dist loadfile`` the files are handed out in collection order: the
longest (:data:`LONGEST_FIRST`) go first, so that none of them is the pass's tail.

Each test process (an xdist worker, an MPI rank) keeps numba's cache in a folder of its own
inside granfem's (granfem/__init__.py): numba names a function's cached overloads by their
order in an index that two processes compiling different signatures at once can both
rewrite, and a kernel then loaded another signature's code and crashed (seen: the DEM's
_run, on a fresh clone, with four workers)."""

import ast
import gc
import os
from pathlib import Path

import pytest
from mpi4py import MPI

import granfem  # noqa: E402 - sets numba's cache folder for this version of the sources

_package = Path(granfem.__file__).resolve().parent
_process = os.environ.get("PYTEST_XDIST_WORKER") or \
    f"rank{os.environ.get('OMPI_COMM_WORLD_RANK', '0')}"
os.environ["NUMBA_CACHE_DIR"] = str(_package / "__pycache__" /
                                    f"numba-{granfem.source_digest(_package)}" / _process)

# The files of the one-rank pass that take longest, longest first (whole files, from
# --durations of the one-rank pass, 2026-12-18); the others follow in name order.
LONGEST_FIRST = ("test_extremes_3d.py",  # 2,000-sphere packings from kt = 0 to 1e4
                 "test_mpi_aborts.py",   # 2-rank jobs of its own
                 "test_generate.py",     # regenerates the shipped 2,000-disk packings
                 "test_rigidity.py",     # dense spectra of the shipped loose packing, 3D
                 "test_hostile_inputs.py",  # one process per case
                 "test_three_d.py", "test_extremes.py", "test_filtering_3d.py",
                 "test_threads.py", "test_dem.py", "test_scripts.py", "test_prestress.py")


def serial_file(path: Path) -> bool:
    """Whether the test file marks all its tests serial at its top (read, not imported)."""
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError):
        return False  # collected as usual: pytest reports what is wrong with it
    return any(isinstance(node, ast.Assign) and ast.unparse(node.value) == "pytest.mark.serial"
               and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets)
               for node in tree.body)


def pytest_ignore_collect(collection_path, config):
    if (MPI.COMM_WORLD.Get_size() > 1 and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_") and serial_file(collection_path)):
        return True  # every test in it would be skipped: not imported at all
    return None


def pytest_collection_modifyitems(config, items):
    if MPI.COMM_WORLD.Get_size() == 1:
        rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
        items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: name order
        return
    skip = pytest.mark.skip(reason="serial: runs in the one-rank pass (tests/conftest.py)")
    for item in items:
        if item.get_closest_marker("serial"):
            item.add_marker(skip)


def pytest_collection_finish(session):
    """Everything that exists once the tests are collected (the modules, the items, the
    libraries' state) is moved out of the collector's sight (gc.freeze): the collection after
    each test (below) then looks only at what the tests made, in milliseconds rather than
    the ~0.05-0.1 s a full collection costs per test in a process that has loaded PETSc,
    numba and matplotlib."""
    gc.collect()
    gc.freeze()


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def shared_tmp(tmp_path):
    from pathlib import Path

    return Path(MPI.COMM_WORLD.bcast(str(tmp_path), root=0))


@pytest.fixture(autouse=True)
def _collective_cleanup():
    """Destroy PETSc objects together on every rank, then line the ranks up."""
    yield
    gc.collect()
    MPI.COMM_WORLD.Barrier()
