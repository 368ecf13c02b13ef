"""Shared fixtures. The suite runs under plain pytest and under ``mpiexec -n 2``; tests
that write files collectively use ``shared_tmp`` (rank 0's directory, broadcast).

A test marked ``serial`` runs no collective code in its own process (it checks numpy or
numba code, or spawns processes of its own, ``mpiexec -n 2`` ones included): under
``mpiexec -n 2`` it would only repeat the same serial work on each rank, so it is skipped
there and runs once, in the one-rank pass."""

import gc

import pytest
from mpi4py import MPI


def pytest_collection_modifyitems(config, items):
    if MPI.COMM_WORLD.Get_size() == 1:
        return
    skip = pytest.mark.skip(reason="serial: runs in the one-rank pass (tests/conftest.py)")
    for item in items:
        if item.get_closest_marker("serial"):
            item.add_marker(skip)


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
