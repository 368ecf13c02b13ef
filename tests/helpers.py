"""Helpers shared by the tests (importable: pytest puts tests/ on the path)."""

import os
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


# The global solve alone at kt/kn = 0.5.
GLOBAL_SCENE = """
[packing]
file = "packing.h5"
[contact]
kt_over_kn = [0.5]
[analysis]
methods = ["global"]
[output]
dir = "out"
"""

# A whole run in a second: the global solve and the mean field at kt/kn = 0.5, no XDMF.
QUICK_SCENE = """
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


def write_quick_scene(directory: Path, text: str = QUICK_SCENE, packing=None) -> Path:
    """``write_scene`` with a 6 x 6 perturbed lattice unless ``packing`` is given."""
    return write_scene(directory, text, packing or perturbed_lattice(6, 6, seed=2))


# what mpiexec needs here (root, more ranks than cores, no CMA in containers), and ranks that
# yield their core while they wait for each other (the suite's other processes share the cores)
MPI_LAUNCH = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
              "OMPI_MCA_rmaps_base_oversubscribe": "1",
              "OMPI_MCA_btl_vader_single_copy_mechanism": "none",
              "OMPI_MCA_mpi_yield_when_idle": "1"}


def child_environment(**extra) -> dict:
    """The environment of a process a test starts: without this process's MPI variables (a
    launcher's, or those MPI's singleton start sets, such as OMPI_MCA_ess=singleton, which
    make a child's mpiexec fail without a word), with what mpiexec needs here, and
    ``extra``."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "ORTE_", "OPAL_"))}
    return {**env, **MPI_LAUNCH, **extra}
