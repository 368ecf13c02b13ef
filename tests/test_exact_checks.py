"""The exact solve meets its own checks or the run fails (issue 25, kind 5): PETSc options
that make the KSP return a field that is not the solution, and a packing scaled beyond
what double precision resolves, never give a valid row with exit 0."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError, SolverError
from granfem.methods.exact import residual_status
from granfem.packing.io import read_packing, write_packing
from granfem.solvers.global_solve import Solution
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
PACKING = ROOT / "inputs" / "packing_G408_N2000.h5"
EXACT = {"K": 0.47510285035689087, "G": 0.3021351352824126}  # kt/kn = 0.5 (the 1-rank run)


def scene_file(directory: Path, options: str = "{}", packing: Path = PACKING,
               ratios: str = "[1.0, 0.5]") -> Path:
    """The scene, written by rank 0 for every rank."""
    path = directory / "scene.toml"
    if MPI.COMM_WORLD.Get_rank() == 0:
        path.write_text(f'[packing]\nfile = "{packing}"\n[contact]\nkt_over_kn = {ratios}\n'
                        f'[analysis]\nmethods = ["global", "mean_field"]\n[solver]\n'
                        f'options = {options}\n[output]\ndir = "{directory / "out"}"\n')
    MPI.COMM_WORLD.Barrier()
    return path


def rows(directory: Path) -> list[dict]:
    path = directory / "out" / "results.json"
    return json.loads(path.read_text())["records"] if path.exists() else []


@pytest.mark.parametrize("options, what", [
    ('{ ksp_type = "preonly", pc_type = "none" }', "preonly without a factorisation"),
    ('{ ksp_type = "cg", pc_type = "none", ksp_rtol = 0.9 }', "a loose rtol"),
    ("{ mat_mumps_cntl_3 = 1e300 }", "MUMPS taking every pivot for null"),
], ids=["preonly-none", "cg-rtol0.9", "mumps-cntl3"])
def test_options_that_give_no_solution_fail_the_run(shared_tmp, options, what):
    """Each variant converges by PETSc's account (K 0.399, +7 %, +11 % before the check);
    the relative residual ||K u - b|| / ||b|| of the pinned system is far above the tolerance:
    a SolverError, and no row of that ratio is written (kt/kn = 1.0 is, with defaults it
    would be too)."""
    path = scene_file(shared_tmp, options)
    with pytest.raises(SolverError, match=r"relative residual \|\|K u - b\|\| / \|\|b\|\|"):
        run(scenes.load(path), fresh=True)
    assert rows(shared_tmp) == []  # the first ratio failed: nothing is written as valid


def test_the_defaults_pass_both_checks(shared_tmp):
    records = run(scenes.load(scene_file(shared_tmp)), fresh=True)
    glob = [r for r in records if r["method"] == "global" and r["kt_over_kn"] == 0.5]
    for rec in glob:
        assert rec["K"] == pytest.approx(EXACT["K"], rel=1e-12)
        assert rec["G"] == pytest.approx(EXACT["G"], rel=1e-12)
        assert all(s["state"] == "ok" for s in rec["residual"].values())


@pytest.mark.serial
def test_section4_residual_above_tolerance_fails():
    """The second check: a field whose particles are not in equilibrium (Section 4's
    measure above the tolerance and its round-off floor) is an error, not a warning."""
    solution = Solution(fields={"K": np.zeros(3)}, residual_force={"K": 2.4},
                        residual_moment={"K": 3.3}, residual_floor={"K": 1e-14},
                        floppy_modes=None)
    with pytest.raises(SolverError, match=r"equilibrium residual \(Section 4\) 3\.30e\+00"):
        residual_status(solution, 1e-8, log=None, label="0.5")
    ok = Solution(fields={"K": np.zeros(3)}, residual_force={"K": 1e-13},
                  residual_moment={"K": 1e-14}, residual_floor={"K": 1e-14}, floppy_modes=None)
    assert residual_status(ok, 1e-8, log=None, label="0.5")["K"]["state"] == "ok"


def scaled(directory: Path, factor: float) -> Path:
    path = directory / f"scaled_{factor:g}.h5"
    if MPI.COMM_WORLD.Get_rank() == 0:
        packing = read_packing(PACKING)
        packing.x, packing.r, packing.box = packing.x * factor, packing.r * factor, \
            packing.box * factor
        write_packing(path, packing)
    MPI.COMM_WORLD.Barrier()
    return path


@pytest.mark.parametrize("factor", [1e-150, 1e-120, 1e120, 1e150])
def test_a_scale_double_precision_cannot_resolve_is_refused(shared_tmp, factor):
    """x, r and box scaled by 1e-150 gave K 0.4895, G 0.3617, a false mechanism and a force
    residual of 0.0; from about 1e-115 and 1e120 on the moduli are wrong: refused, naming
    the file and the field (the mean radius, granfem.model.network.LENGTH_SCALE; lengths
    above 1e100 already at reading, granfem.packing.io.LENGTH_LIMIT)."""
    path = scene_file(shared_tmp, packing=scaled(shared_tmp, factor))
    with pytest.raises(InputError, match=r"scaled_.*field '(r|x|box)'"):
        run(scenes.load(path), fresh=True)


@pytest.mark.parametrize("factor", [1e-100, 1e50])
def test_scaled_packings_within_the_range_give_the_same_moduli(shared_tmp, factor):
    """What held must keep holding: packings scaled by 1e-100 to 1e50 give the moduli of
    the unscaled packing."""
    path = scene_file(shared_tmp, packing=scaled(shared_tmp, factor), ratios="[0.5]")
    records = run(scenes.load(path), fresh=True)
    for rec in (r for r in records if r["method"] == "global"):
        assert rec["K"] == pytest.approx(EXACT["K"], rel=1e-12)
        assert rec["G"] == pytest.approx(EXACT["G"], rel=1e-12)


def test_an_interrupted_solve_reports_the_interrupt_not_the_clean_up(monkeypatch):
    """Ctrl-C inside the solve (granfem.cli turns KeyboardInterrupt into 'interrupted'):
    when the solver's collective clean-up then fails, as MUMPS's MatDestroy did with
    INFOG(1) = -3 where the other rank had left, the interrupt is what propagates."""
    from granfem.model.network import build_network
    from granfem.packing.lattice import perturbed_lattice
    from granfem.solvers import global_solve
    from granfem.solvers.assembly import ContactLaw
    from granfem.solvers.petsc import GlobalSystem, PETSc

    clean_up = global_solve.GlobalSolver.destroy

    def interrupted(self, alpha):
        raise KeyboardInterrupt

    def failing_clean_up(self):
        clean_up(self)  # the real clean-up (the scene's options leave the database) ...
        raise PETSc.Error(76)  # ... then the error MUMPS's MatDestroy raised

    network = build_network(perturbed_lattice(6, 6, seed=1))
    system = GlobalSystem(network, ContactLaw(1.0, 0.5), MPI.COMM_SELF)
    monkeypatch.setattr(global_solve.GlobalSolver, "solve", interrupted)
    monkeypatch.setattr(global_solve.GlobalSolver, "destroy", failing_clean_up)
    with pytest.raises(KeyboardInterrupt):
        global_solve.solve_global(system, loadings=("K",))
    system.destroy()
