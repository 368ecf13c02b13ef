"""The refined method (issue 23, docs/refined.md): the order-m sub-assembly prediction
iterated to the exact answer by a Schwarz-preconditioned Krylov method.

Runs under plain pytest and under ``mpiexec -n 2 python -m pytest``."""

from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.methods.refined import relative_estimates
from granfem.model.network import build_network
from granfem.moduli import evaluate
from granfem.packing.io import read_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.solvers import schwarz
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.patches import Schwarz, apply_patches, factor_patches, patch_matrix
from granfem.solvers.petsc import GlobalSystem
from granfem.solvers.subassembly import Union, patch_sets, predict
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
PACKING = ROOT / "inputs" / "packing_G408_N2000.h5"
EPS = 100 * np.finfo(float).eps
# true / estimated energy error of the CG iterates (delay 10) on PACKING, measured with
# this margin: the estimate is a lower bound and underestimates most on CG's plateaus
ESTIMATE_FACTOR = {0.5: 15.0, 1e-4: 150.0}

SCENE = """
[packing]
file = "{packing}"
[contact]
kt_over_kn = [{kt}]
[analysis]
methods = ["global", "refined"]
refined_orders = [{order}]
refined_variants = {variants}
refined_rtol = {rtol}
refined_max_iterations = {max_iterations}
refined_history = {history}
[output]
dir = "out"
"""


def run_scene(directory, kt, order=2, variants='["symmetric"]', rtol=1e-11,
              max_iterations=2000, history="true"):
    if MPI.COMM_WORLD.Get_rank() == 0:
        (directory / "scene.toml").write_text(SCENE.format(
            packing=PACKING, kt=kt, order=order, variants=variants, rtol=rtol,
            max_iterations=max_iterations, history=history))
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(directory / "scene.toml"), fresh=True)
    exact = {r["predictor"]: r for r in records if r["method"] == "global"}
    return exact, [r for r in records if r["method"] == "refined"]


@pytest.fixture(scope="module")
def network():
    return build_network(read_packing(PACKING))


@pytest.mark.parametrize("kt", [0.5, 1e-4])
def test_converges_to_the_global_solve(shared_tmp, kt):
    """Both predictors of the reported iterate within 1e-8 of the global solve's K and G;
    the restricted variant (FGMRES) at kt/kn = 0.5 only: at 1e-4 it stagnates (README)."""
    variants = '["symmetric", "restricted"]' if kt == 0.5 else '["symmetric"]'
    exact, rows = run_scene(shared_tmp, kt, variants=variants, history="false")
    assert len(rows) == (4 if kt == 0.5 else 2)
    for row in rows:
        assert not row["flags"], row["flags"]
        assert row["relative_residual"] <= 1e-11
        for name in ("K", "G"):
            reference = exact[row["predictor"]][name]
            assert row[name] == pytest.approx(reference, rel=1e-8), (row["schwarz"], name)


@pytest.mark.parametrize("kt", [0.5, 1e-4])
def test_symmetric_energy_bounds_decrease_to_the_exact_value(shared_tmp, kt):
    """Every CG iterate's energy-based modulus is an upper bound (Eq. 9) that never
    increases (round-off slack 1e-13); the energy CG tracks equals the field's (Eq. 5,
    granfem.moduli.evaluate) at the reported iterate."""
    exact, rows = run_scene(shared_tmp, kt, max_iterations=200, rtol=1e-13)
    row = next(r for r in rows if r["predictor"] == "energy")
    for name in ("K", "G"):
        bounds = np.array([it["energy_based"] for it in row["iterates"][name]])
        reference = exact["energy"][name]
        assert len(bounds) > 50
        assert np.all(np.diff(bounds) <= 1e-13 * reference)
        assert np.all(bounds >= reference * (1 - 1e-12))
        assert bounds[0] > bounds[-1] > reference * (1 - 1e-12)
        reported = row["iterates"][name][row["diagnostics"]["runs"][name]["reported"]]
        assert reported["energy_based"] == pytest.approx(row[name], rel=1e-10)


@pytest.mark.parametrize("kt", [0.5, 1e-4])
@pytest.mark.parametrize("order", [1, 2, 3])
def test_restricted_iterate_zero_is_the_prediction(network, order, kt):
    """M_r^-1 b from the stored factors equals the sub-assembly kernel's prediction (1e-12
    of its largest entry), and iterate 0 of the restricted FGMRES run has its moduli."""
    system = GlobalSystem(network, ContactLaw(1.0, kt))
    try:
        prediction = predict(system, order, loadings=("K", "G"))
        expected = evaluate(system, prediction.fields)
        matrix, pinned = system.pinned_matrix(0)
        operator = schwarz.SchwarzOperator(system, order, "restricted", matrix, pinned)
        for name in ("K", "G"):
            alpha = network.dim.loadings[name]
            load = system.affine_load(alpha)
            mine = operator.prediction(load)
            scale = MPI.COMM_WORLD.allreduce(np.abs(prediction.fields[name]).max(), op=MPI.MAX)
            assert np.abs(mine - prediction.fields[name]).max() <= 1e-12 * scale
            x0 = schwarz.shift_to_pin(mine, system, pinned)
            load.setValues(pinned, np.zeros(len(pinned)))
            load.assemble()
            mean_field = 2 * network.area * evaluate(system, {name: None}).energy[name]
            first = {}

            def monitor(k, x, name=name, first=first):
                if k == 0:
                    first.update(vars(evaluate(system, {name: np.array(x)})))
                return {}

            result = schwarz.gmres(matrix, operator, load, x0, mean_field, rtol=1e-30,
                                   max_iterations=2, monitor=monitor)
            load.destroy()
            for predictor in ("stress_based", "energy_based"):
                assert getattr(first[predictor], name) == pytest.approx(
                    getattr(getattr(expected, predictor), name), rel=1e-12)
            energy = result.iterates[0].energy / (2 * network.area)
            assert energy == pytest.approx(expected.energy[name], rel=1e-12)
        operator.destroy()
        matrix.destroy()
    finally:
        system.destroy()


@pytest.mark.parametrize("kt", [0.5, 1e-4])
def test_error_estimate_against_the_true_energy_error(network, kt):
    """The delay-10 estimate of every CG iterate's relative energy error is a lower bound of
    the true one (exact arithmetic; round-off slack) and within ESTIMATE_FACTOR of it where
    the true error is above 1e-10 (it underestimates on CG's plateaus: docs/refined.md)."""
    system = GlobalSystem(network, ContactLaw(1.0, kt))
    try:
        exact = evaluate(system, solve_global(system, loadings=("K", "G")).fields)
        matrix, pinned = system.pinned_matrix(0)
        operator = schwarz.SchwarzOperator(system, 2, "symmetric", matrix, pinned)
        for name in ("K", "G"):
            load, x0 = schwarz.pinned_start(system, operator, pinned, network.dim.loadings[name])
            mean_field = 2 * network.area * evaluate(system, {name: None}).energy[name]
            result = schwarz.conjugate_gradients(matrix, operator, load, x0, mean_field,
                                                 rtol=1e-12, target=0.0, max_iterations=3000,
                                                 delay=10)
            load.destroy()
            assert result.converged
            truth = 2 * network.area * exact.energy[name]
            true = np.array([(it.energy - truth) / truth for it in result.iterates])
            rows = relative_estimates(result, 10, mean_field)
            estimate = np.array([r["energy"] for r in rows])
            full = np.array([r["terms"] == 10 for r in rows])
            assert np.all(estimate[full] <= true[full] * (1 + 1e-6) + 1e-12)
            judged = full & (true > 1e-10)
            assert judged.sum() > 50
            assert np.all(true[judged] <= ESTIMATE_FACTOR[kt] * estimate[judged])
        operator.destroy()
        matrix.destroy()
    finally:
        system.destroy()


def test_one_rank_equals_all_ranks(network):
    """The iterates on one rank (COMM_SELF) and on all ranks agree: the first 30 energies
    and the converged moduli to 1e-10 (under mpiexec -n 2 a real two-rank check)."""
    out = {}
    for label, comm in (("one", MPI.COMM_SELF), ("all", MPI.COMM_WORLD)):
        system = GlobalSystem(network, ContactLaw(1.0, 0.5), comm)
        try:
            matrix, pinned = system.pinned_matrix(0)
            operator = schwarz.SchwarzOperator(system, 2, "symmetric", matrix, pinned)
            load, x0 = schwarz.pinned_start(system, operator, pinned, network.dim.loadings["G"])
            mean_field = 2 * network.area * evaluate(system, {"G": None}).energy["G"]
            result = schwarz.conjugate_gradients(matrix, operator, load, x0, mean_field,
                                                 rtol=1e-12, target=0.0, max_iterations=2000)
            load.destroy()
            moduli = evaluate(system, {"G": result.field})
            out[label] = (np.array([it.energy for it in result.iterates[:30]]),
                          moduli.stress_based.G, moduli.energy_based.G)
            operator.destroy()
            matrix.destroy()
        finally:
            system.destroy()
    one, every = out["one"], out["all"]
    assert np.allclose(one[0], every[0], rtol=1e-10, atol=0)
    assert every[1] == pytest.approx(one[1], rel=1e-10)
    assert every[2] == pytest.approx(one[2], rel=1e-10)


@pytest.mark.parametrize("singular", ["filter", "pinv"])
def test_additive_operator_is_the_dense_schwarz_sum(singular):
    """The stored factors applied (C) equal sum_i R_i^T A_i^+ R_i r built densely from the
    patch matrices (numpy), and the operator is symmetric (a small perturbed lattice)."""
    network = build_network(perturbed_lattice(6, 6, seed=2))
    system = GlobalSystem(network, ContactLaw(1.0, 0.3), MPI.COMM_SELF)
    try:
        d = system.layout.d
        sets = patch_sets(system, 2)
        part = Union(system, sets.union, "local", [])
        hs = sets.hops
        n_union = len(sets.union)
        offsets, store, status, _ = factor_patches(
            hs.ptr, sets.local_nodes, hs.n_outer, d, *part.csr, n_union, Schwarz.ADDITIVE,
            singular == "pinv", 1e-10)
        dense = np.zeros((n_union * d, n_union * d))
        for i in range(len(hs.ptr) - 1):
            nodes = sets.local_nodes[hs.ptr[i]:hs.ptr[i + 1]][::-1]  # the kernel's order
            dofs = (nodes[:, None] * d + np.arange(d)).ravel()
            a = patch_matrix(hs.ptr, sets.local_nodes, d, *part.csr, n_union, i)
            dense[np.ix_(dofs, dofs)] += np.linalg.pinv(a, rcond=1e-10, hermitian=True)
        rng = np.random.default_rng(5)
        for _ in range(3):
            r = rng.standard_normal(n_union * d)
            z = np.zeros_like(r)
            apply_patches(hs.ptr, sets.local_nodes, d, Schwarz.ADDITIVE, offsets, store,
                          status, r, z=z)
            assert np.abs(z - dense @ r).max() <= 1e-10 * np.abs(dense @ r).max()
        assert np.abs(dense - dense.T).max() <= EPS * np.abs(dense).max()
    finally:
        system.destroy()


def test_not_converged_is_flagged_with_its_bound(shared_tmp):
    """A run stopped by refined_max_iterations says so, with its last residual, and still
    reports its bound (the energy-based moduli above the exact ones)."""
    exact, rows = run_scene(shared_tmp, 0.5, max_iterations=3, history="false")
    energy = next(r for r in rows if r["predictor"] == "energy")
    assert any("not converged (max_iterations) after 3 iterations" in f
               for f in energy["flags"])
    assert energy["G"] > exact["energy"]["G"]
    assert energy["estimate_G"] is not None and energy["estimate_G"] > 0


def test_bad_keys_are_refused():
    base = {"packing": {"file": "p.h5"}, "analysis": {"methods": ["refined"]}}
    for key, value, field in (("refined_delay", 0, "analysis.refined_delay"),
                              ("refined_rtol", 2.0, "analysis.refined_rtol"),
                              ("refined_orders", [0], "analysis.refined_orders"),
                              ("refined_variants", ["both"], "analysis.refined_variants[0]")):
        scene = {**base, "analysis": {**base["analysis"], key: value}}
        with pytest.raises(InputError) as info:
            scenes.resolve(scene)
        assert info.value.field == field


def test_hand_written_cg_is_petsc_cg(network):
    """The CG written out in granfem.solvers.schwarz (for its coefficients) takes the steps
    of PETSc's KSPCG with the same Schwarz PC (PCSHELL) from the same start: the first 40
    unpreconditioned residual norms agree to 1e-8 relative."""
    from granfem.solvers.petsc import PETSc, create_vec

    system = GlobalSystem(network, ContactLaw(1.0, 0.5))
    try:
        matrix, pinned = system.pinned_matrix(0)
        operator = schwarz.SchwarzOperator(system, 2, "symmetric", matrix, pinned)
        load, x0 = schwarz.pinned_start(system, operator, pinned, network.dim.loadings["G"])
        mean_field = 2 * network.area * evaluate(system, {"G": None}).energy["G"]
        mine = schwarz.conjugate_gradients(matrix, operator, load, x0, mean_field,
                                           rtol=1e-30, target=0.0, max_iterations=40)
        ksp = PETSc.KSP().create(comm=system.comm)
        ksp.setOperators(matrix)
        ksp.setType("cg")
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        ksp.setTolerances(rtol=1e-30, atol=0.0, max_it=40)
        ksp.setInitialGuessNonzero(True)
        ksp.getPC().setType("python")
        ksp.getPC().setPythonContext(schwarz.ShellContext(operator))
        norms = []
        ksp.setMonitor(lambda ksp, k, rnorm: norms.append(rnorm))
        x = create_vec(system.layout)
        x.setArray(x0)
        ksp.solve(load, x)
        theirs = np.array(norms[:41]) / load.norm()
        ours = np.array([it.residual for it in mine.iterates[:41]])
        assert len(ours) == len(theirs) == 41
        assert np.allclose(ours, theirs, rtol=1e-8, atol=0)
        for obj in (ksp, x, load, matrix):
            obj.destroy()
        operator.destroy()
    finally:
        system.destroy()


def test_three_d_converges_with_monotone_bounds(shared_tmp):
    """The same method on a disordered 3D network (perturbed FCC, a fifth of its contacts
    removed), through the dimension-generic interfaces: both variants within 1e-8 of the
    global solve's K and G, and every loading's energy-based modulus non-increasing under
    CG (G is the mean over the five shear loadings: granfem.dimension)."""
    from granfem.packing.io import write_packing
    from granfem.packing.lattice import perturbed_cubic_lattice

    if MPI.COMM_WORLD.Get_rank() == 0:
        write_packing(shared_tmp / "packing.h5", perturbed_cubic_lattice(
            "face-centred cubic", 3, seed=3, keep_fraction=0.8))
        (shared_tmp / "scene.toml").write_text(SCENE.replace(
            '"{packing}"', '"packing.h5"').format(
            kt=0.5, order=2, variants='["symmetric", "restricted"]', rtol=1e-12,
            max_iterations=2000, history="true"))
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(shared_tmp / "scene.toml"), fresh=True)
    exact = {r["predictor"]: r for r in records if r["method"] == "global"}
    rows = [r for r in records if r["method"] == "refined"]
    assert len(rows) == 4
    for row in rows:
        assert not row["flags"], row["flags"]
        assert len(row["iterates"]) == 6  # K and the five shear loadings
        for name in ("K", "G"):
            assert row[name] == pytest.approx(exact[row["predictor"]][name], rel=1e-8)
        if row["schwarz"] == "symmetric" and row["predictor"] == "energy":
            for name, iterates in row["iterates"].items():
                bounds = np.array([it["energy_based"] for it in iterates])
                assert np.all(np.diff(bounds) <= 1e-13 * bounds[0]), name
