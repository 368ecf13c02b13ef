"""The architecture's boundaries, read from the source: PETSc stays behind the solvers."""

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

PACKAGE = Path(__file__).resolve().parents[1] / "granfem"
# petsc4py is imported only by the PETSc adapter (which initialises PETSc with the command
# line's options; granfem.solvers.global_solve takes PETSc from it) and by the paper's
# command, which starts PETSc for its own runs
PETSC_ALLOWED = {"solvers/petsc.py", "paper/command.py"}


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")),
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_petsc4py_only_behind_the_solver_boundary(path):
    relative = str(path.relative_to(PACKAGE))
    if relative not in PETSC_ALLOWED:
        assert "petsc4py" not in imported_modules(path), relative


def test_the_boundary_list_is_not_stale():
    for relative in PETSC_ALLOWED:
        assert "petsc4py" in imported_modules(PACKAGE / relative), relative
