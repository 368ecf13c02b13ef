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


# -- layers -------------------------------------------------------------------------------
# granfem/__init__.py's order, lowest first: a module imports only from its own layer or
# lower ones (every import, also inside functions and under TYPE_CHECKING), and no modules
# import each other round a cycle. A module in no layer fails: a new package takes a place.
LAYERS = (
    ("foundation", ("granfem", "granfem.errors", "granfem.keys", "granfem.memory", "granfem.timing",
                    "granfem.native", "granfem.dimension")),
    ("packing", ("granfem.packing",)),      # packings as data
    ("model", ("granfem.model",)),
    ("solvers", ("granfem.solvers",)),
    ("generator", ("granfem.generator",)),  # makes packings: packing, model, solvers.threads
    ("moduli", ("granfem.moduli",)),
    ("output", ("granfem.output",)),
    ("run", ("granfem.scene", "granfem.resources", "granfem.methods", "granfem.study")),
    ("commands", ("granfem.paper", "granfem.cli", "granfem.__main__")),
)


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_imports(root: Path = PACKAGE) -> dict[str, dict[str, int]]:
    """{module: {imported granfem module: line}} for every module of the package ``root``;
    ``from a.b import c`` counts as an import of a.b.c when that is a module."""
    paths = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = {}
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in paths else base
                           for a in node.names]
            for target in targets:
                if target.split(".")[0] == root.name and target != name:
                    edges.setdefault(target, node.lineno)
        graph[name] = edges
    return graph


# Known breaches, each to be removed when fixed (a listed one that is gone fails too):
KNOWN_UPWARD: set = set()
KNOWN_CYCLES: list = []


def layer_of(module: str) -> int | None:
    best, index = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            inside = module == prefix or ("." in prefix and module.startswith(prefix + "."))
            if inside and len(prefix) > best:  # the root package holds only itself
                best, index = len(prefix), i
    return index


def upward_imports(graph, known=frozenset()) -> list[str]:
    found = []
    for module, edges in sorted(graph.items()):
        for target, line in sorted(edges.items()):
            if (module, target) in known:
                continue
            if layer_of(target) is not None and layer_of(target) > layer_of(module):
                found.append(f"{module} (line {line}, layer {LAYERS[layer_of(module)][0]}) "
                             f"imports {target} (layer {LAYERS[layer_of(target)][0]})")
    return found


def cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan). A module's import
    of its own package (``from granfem import solvers`` in granfem.solvers.petsc) is left
    out: Python imports a package before any of its modules anyway."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, {}):
            if w not in graph or v.startswith(w + "."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    assert [m for m in module_imports() if layer_of(m) is None] == []


def test_modules_import_only_their_own_layer_or_lower_ones():
    graph = module_imports()
    assert upward_imports(graph, KNOWN_UPWARD) == []
    assert sorted(KNOWN_UPWARD - {(m, t) for m in graph for t in graph[m]}) == [], \
        "a known breach is fixed: take it off KNOWN_UPWARD"


def test_no_modules_import_each_other_round_a_cycle():
    found = cycles(module_imports())
    assert [c for c in found if c not in KNOWN_CYCLES] == []
    assert [c for c in KNOWN_CYCLES if c not in found] == [], \
        "a known cycle is broken: take it off KNOWN_CYCLES"


def test_the_layer_check_finds_an_upward_import_and_a_cycle(tmp_path):
    root = tmp_path / "granfem"
    for name, text in {
        "__init__.py": "",
        "packing/__init__.py": "",
        "packing/io.py": "def read():\n    from granfem.model.network import build\n",
        "model/__init__.py": "",
        "model/network.py": "from granfem.packing import io\n",
    }.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    graph = module_imports(root)
    assert upward_imports(graph) == ["granfem.packing.io (line 2, layer packing) imports "
                                     "granfem.model.network (layer model)"]
    assert cycles(graph) == [["granfem.model.network", "granfem.packing.io"]]
