"""Shared fixtures. The suite runs under plain pytest and under ``mpiexec -n 2``; tests
that write files collectively use ``shared_tmp`` (rank 0's directory, broadcast)."""

import gc

import pytest
from mpi4py import MPI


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
