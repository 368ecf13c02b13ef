"""Every file under scripts/ runs (demos are tests: dolfinx's python/demo/test.py), so that no
benchmark or experiment can rot unseen: each one in its own process, under a timeout.

- Every Python script answers ``--help`` (its argument parsing and the imports at its top);
  ``scripts/bench_global.py`` also runs at a tiny size (it once imported a removed name while
  the solver's docstring cited it).
- Every ``granfem`` import of a script, also those inside functions that ``--help`` never
  reaches, names a module and a name that exist (read with ast); so does an import of a
  sibling script (``scripts/experiments/isostatic.py`` uses ``stability.py``).
- ``measure_memory.py`` (no --help) reads a 2,000-disk LAMMPS dump in a child process.
- ``run.sh`` runs (install check, then ``python -m granfem --help`` under mpiexec);
  ``install.sh`` runs through it; ``test.sh`` is the command that runs this suite, so it is
  only parsed (``bash -n``) here, as is ``bench_threading_layers.sh`` (minutes of paired
  runs writing into scripts/results/; the script it times, bench_dem_step.py, runs above).
  ``check_paraview.py`` needs ParaView's pvbatch: skipped where pvbatch is not installed.

The list of scripts is read from the folder: a new script without an entry in ``RUNS``
fails ``test_every_script_is_covered``. Runs on one rank (the scripts start their own
processes); under mpiexec the tests are skipped on every rank alike.
"""

from __future__ import annotations

import ast
import importlib
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from helpers import child_environment

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"
DATA = ("results",)  # folders of scripts/ that hold data, not scripts
PYTHON = sys.executable
TIMEOUT_S = 120  # per process; each takes 0.1-2 s on a quiet machine
HELP = ["--help"]

# how each file under scripts/ is run: arguments of a Python script, or a shell command
RUNS: dict[str, list[str]] = {
    "bench_3d.py": HELP,
    "bench_dem_step.py": HELP,
    "bench_generate.py": HELP,
    "bench_global.py": HELP,
    "bench_lammps.py": HELP,
    "bench_refined.py": HELP,
    "bench_relaxation.py": HELP,
    "bench_subassembly.py": HELP,
    "bench_threading_layers.sh": ["bash", "-n"],
    "bench_trade.py": HELP,
    "check_paraview.py": ["pvbatch"],
    "install.sh": ["bash", "-n"],
    "make_packing_3d.py": HELP,
    "measure_memory.py": ["text", "100"],  # no --help: reads a 2,000-disk dump in a child
    "run.sh": ["bash", "{script}", "--help"],
    "test.sh": ["bash", "-n"],
    "update_references.py": HELP,
    "experiments/filtering_3d.py": HELP,
    "experiments/frictionless_relaxation_experiments.py": HELP,
    "experiments/history_curves.py": HELP,
    "experiments/isostatic.py": HELP,
    "experiments/lammps_quench_experiment.py": HELP,
    "experiments/lammps_relax_damping.py": HELP,
    "experiments/packing_table.py": HELP,
    "experiments/plot_protocol_map.py": HELP,
    "experiments/protocol_map.py": HELP,
    "experiments/search_experiments.py": HELP,
    "experiments/servo_route.py": HELP,
    "experiments/stability.py": HELP,
}
# what the output of a run that is not --help must hold
OUTPUT = {"measure_memory.py": '"status": 0,'}
# runs at a tiny size as well as --help: (name, arguments, text the output must hold)
TINY = [("bench_global.py", ["--sizes", "2000", "--repeat", "1"], "0.475103, 0.302135"),
        ("bench_3d.py", ["tiny"], "global K, G = 0.939669, 0.989322; m = 1 K, G = 0.940174"),
        ("bench_refined.py", ["--packing", "inputs/packing_G408_N2000.h5", "--ranks", "1",
                              "--orders", "2", "--skip-timing", "--work",
                              str(Path(os.environ.get("TMPDIR", "/tmp")) /
                                  f"granfem-bench-refined-{os.getpid()}")],
         "m = 2: iterate 0 (the prediction) energy-based G error 0.1")]

pytestmark = pytest.mark.serial  # the scripts start their own processes: one rank


def scripts() -> list[str]:
    """Every file under scripts/ but its data folders, as a path relative to scripts/."""
    found = []
    for path in sorted(SCRIPTS.rglob("*")):
        relative = path.relative_to(SCRIPTS)
        if path.is_file() and relative.parts[0] not in DATA and "__pycache__" not in relative.parts:
            found.append(relative.as_posix())
    return found


def environment() -> dict:
    """The child's environment: no MPI job of the parent leaks into it."""
    return child_environment(NUMBA_NUM_THREADS="1", MPLBACKEND="Agg")


def command(name: str, args: list[str] | None = None) -> list[str] | None:
    script = SCRIPTS / name
    how = RUNS[name] if args is None else args
    if name.endswith(".py") and how != ["pvbatch"]:
        return [PYTHON, str(script), *how]
    if how == ["bash", "-n"]:
        return ["bash", "-n", str(script)]
    if how == ["pvbatch"]:
        return None  # run by test_check_paraview
    return [part.format(script=script) for part in how]


def run(cmd: list[str]) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, cwd=ROOT, env=environment(), capture_output=True, text=True,
                              timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        return subprocess.CompletedProcess(cmd, -9, exc.stdout or "", f"timed out: {exc}")


@pytest.fixture(scope="module")
def results():
    """Every command at once, a few at a time (the machine has few cores)."""
    jobs = {name: command(name) for name in RUNS}
    jobs.update({f"{name} (tiny)": command(name, args) for name, args, _ in TINY})
    jobs = {k: v for k, v in jobs.items() if v is not None}
    with ThreadPoolExecutor(max_workers=3) as pool:
        done = dict(zip(jobs, pool.map(run, jobs.values())))
    return done


def test_every_script_is_covered():
    on_disk = set(scripts())
    assert on_disk - set(RUNS) == set(), "scripts without an entry in RUNS"
    assert set(RUNS) - on_disk == set(), "RUNS names scripts that are gone"


@pytest.mark.parametrize("name", [n for n in scripts() if RUNS.get(n) != ["pvbatch"]])
def test_script_runs(results, name):
    assert name in RUNS, f"scripts/{name} is not covered: add it to RUNS"
    out = results[name]
    assert out.returncode == 0, (name, out.stdout[-2000:], out.stderr[-2000:])
    if RUNS[name][-1:] == ["--help"]:
        assert "usage" in out.stdout.lower(), (name, out.stdout[-2000:])
    assert OUTPUT.get(name, "") in out.stdout, (name, out.stdout[-2000:])


@pytest.mark.parametrize("name, args, expected", TINY, ids=[t[0] for t in TINY])
def test_script_runs_at_a_tiny_size(results, name, args, expected):
    out = results[f"{name} (tiny)"]
    assert out.returncode == 0, (name, out.stdout[-2000:], out.stderr[-2000:])
    assert expected in out.stdout, out.stdout[-2000:]


def test_check_paraview():
    if shutil.which("pvbatch") is None:
        pytest.skip("ParaView's pvbatch is not installed (apt-get install paraview)")
    folder = Path(os.environ.get("TMPDIR", "/tmp")) / f"granfem-paraview-{os.getpid()}"
    scene = folder / "scene.toml"
    folder.mkdir(parents=True, exist_ok=True)
    scene.write_text(f'[packing]\nfile = "{ROOT / "inputs" / "perturbed_lattice_N400.h5"}"\n'
                     '[analysis]\nmethods = ["global"]\n[output]\ndir = "out"\nxdmf = true\n')
    made = run([PYTHON, "-m", "granfem", str(scene), "--fresh"])
    assert made.returncode == 0, made.stderr[-2000:]
    out = run(["pvbatch", "--force-offscreen-rendering", str(SCRIPTS / "check_paraview.py"),
               str(folder / "out" / "global_kt0.5")])
    assert out.returncode == 0 and "points" in out.stdout, (out.stdout, out.stderr)
    shutil.rmtree(folder, ignore_errors=True)


def imports(path: Path) -> list[tuple[str, str | None, int]]:
    """(module, name or None, line) of every absolute import in ``path``, at any depth."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found += [(node.module, a.name, node.lineno) for a in node.names]
    return found


def sibling_names(path: Path) -> set[str]:
    """The names a sibling script defines at its top level."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    return names


@pytest.mark.parametrize("name", [n for n in scripts() if n.endswith(".py")])
def test_every_import_of_a_script_exists(name):
    path = SCRIPTS / name
    stale = []
    for module, attr, line in imports(path):
        sibling = path.parent / f"{module}.py"
        if sibling.exists():
            if attr is not None and attr not in sibling_names(sibling):
                stale.append(f"line {line}: {module}.{attr} (scripts/{name})")
            continue
        if module.split(".")[0] != "granfem":
            continue
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            stale.append(f"line {line}: {module} ({exc})")
            continue
        if attr is not None and not hasattr(mod, attr):
            try:
                importlib.import_module(f"{module}.{attr}")
            except ImportError:
                stale.append(f"line {line}: {module}.{attr}")
    assert not stale, stale
