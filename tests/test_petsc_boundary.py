"""The PETSc boundary, tested as a user meets it: a run that needs no global solve never
imports petsc4py (the assembly, the sub-assembly method and the moduli are numpy, scipy and
mpi4py: granfem.solvers.assembly); a run with the global solve starts PETSc on first use,
with the command line's PETSc options (granfem.solvers.petsc)."""

import json
import subprocess
import sys

import pytest
from helpers import child_environment, write_scene

pytestmark = pytest.mark.serial  # each test starts processes of its own: one rank

# runs granfem's command line (python -m granfem) in a fresh interpreter, then says which
# PETSc modules it loaded
PROBE = ("import sys, runpy; sys.argv = ['granfem'] + sys.argv[1:]\n"
         "try:\n    runpy.run_module('granfem', run_name='__main__')\n"
         "except SystemExit as exc:\n    assert not exc.code, exc.code\n"
         "import json, os\n"
         "rank = os.environ.get('OMPI_COMM_WORLD_RANK', '0')  # a file per rank: no interleaving\n"
         "with open(f'loaded.{rank}.json', 'w') as f:\n"
         "    json.dump(sorted(m for m in sys.modules if m.split('.')[0] == 'petsc4py'), f)\n")

SCENE = """[packing]
file = "packing.h5"
[contact]
kt_over_kn = [0.5]
[analysis]
methods = {methods}
orders = [1, 2]
compare_exact = {compare}
[output]
dir = "out"
"""


def probe(tmp_path, methods, compare=False, *petsc_args, launcher=()):
    scene = write_scene(tmp_path, SCENE.format(methods=json.dumps(methods),
                                               compare=str(compare).lower()))
    env = child_environment()
    out = subprocess.run([*launcher, sys.executable, "-c", PROBE, str(scene), *petsc_args],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr
    loaded = [json.loads(path.read_text()) for path in sorted(tmp_path.glob("loaded.*.json"))]
    meta = json.loads((tmp_path / "out" / "results.json").read_text())
    return loaded, meta


@pytest.mark.parametrize("methods", [["mean_field"], ["mean_field", "mean_field_exact"],
                                     ["subassembly"]], ids=lambda m: "+".join(m))
def test_run_without_global_solve_never_imports_petsc4py(tmp_path, methods):
    loaded, meta = probe(tmp_path, methods)
    assert loaded == [[]]
    assert meta["metadata"]["petsc"] == "not loaded"
    assert {r["method"] for r in meta["records"]} == set(methods)


def test_subassembly_run_on_two_ranks_never_imports_petsc4py(tmp_path):
    """Under MPI the other ranks' DOFs come through mpi4py (GhostExchange), not PETSc."""
    loaded, meta = probe(tmp_path, ["subassembly"], False,
                         launcher=("mpiexec", "-n", "2"))
    assert loaded == [[], []]
    assert meta["metadata"]["ranks"] == 2


def test_global_solve_starts_petsc_with_the_command_line_options(tmp_path):
    """The control: compare_exact needs the global solve, which starts PETSc lazily, and
    the command line's options still reach its KSP."""
    loaded, meta = probe(tmp_path, ["global", "subassembly"], True,
                         "-granfem_global_ksp_type", "cg", "-granfem_global_pc_type", "gamg",
                         "-granfem_global_ksp_rtol", "1e-12")
    assert loaded and "petsc4py.PETSc" in loaded[0]
    glob = [r for r in meta["records"] if r["method"] == "global"]
    assert glob and all(r["solver"]["ksp_type"] == "cg" for r in glob)
    assert meta["metadata"]["petsc"] != "not loaded"
    assert meta["metadata"]["petsc_options"]["granfem_global_pc_type"] == "gamg"
