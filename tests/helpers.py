"""Helpers shared by the tests (importable: pytest puts tests/ on the path)."""

from pathlib import Path

from mpi4py import MPI

from granfem.packing.io import write_packing
from granfem.packing.lattice import perturbed_lattice


def write_scene(directory: Path, text: str, packing=None) -> Path:
    """``directory``/scene.toml holding ``text`` beside packing.h5 (a 10 x 10 perturbed
    lattice unless ``packing`` is given), written by rank 0 for every rank."""
    if MPI.COMM_WORLD.Get_rank() == 0:
        write_packing(directory / "packing.h5", packing or perturbed_lattice(10, 10, seed=3))
        (directory / "scene.toml").write_text(text)
    MPI.COMM_WORLD.Barrier()
    return directory / "scene.toml"
