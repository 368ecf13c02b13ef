"""The exact (global) response: exact answers, an independent dense solve, invariances."""

import numpy as np
import pytest
from mpi4py import MPI

from granfem.dimension import dimension
from granfem.model.network import build_network
from granfem.moduli import evaluate, uniform_strain_isotropic
from granfem.packing.io import Packing
from granfem.packing.lattice import perturbed_lattice, triangular_lattice
from granfem.packing.tiling import tile
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem

RTOL = 1e-10

LOADINGS = dimension(2).loadings  # the paper's (Eq. 18)


def respond(packing, kt, comm=MPI.COMM_WORLD, pin_node=0, filtering=True, lever_arm="radius"):
    network = build_network(packing, filtering=filtering)
    system = GlobalSystem(network, ContactLaw(1.0, kt, lever_arm), comm)
    solution = solve_global(system, pin_node=pin_node)
    response = evaluate(system, solution.fields)
    mean_field = evaluate(system, {name: None for name in LOADINGS})
    system.destroy()
    return response, mean_field, solution, network


def assert_moduli_close(a, b, rtol=RTOL):
    np.testing.assert_allclose([a.K, a.G], [b.K, b.G], rtol=rtol, atol=0)


@pytest.mark.parametrize("kt", [0.0, 0.25, 1.0, 3.0])
def test_triangular_lattice_is_exact(kt):
    """Equal touching disks on a triangular lattice: K/kn = sqrt3/2, G/kn = sqrt3/4 (1 + kt/kn),
    and the uniform strain is exact (every particle is a centre of symmetry)."""
    response, mean_field, solution, network = respond(triangular_lattice(6, 8), kt)
    k, g = np.sqrt(3) / 2, np.sqrt(3) / 4 * (1 + kt)
    for m in (response.stress_based, response.energy_based, mean_field.stress_based,
              uniform_strain_isotropic(network, 1.0, kt)):
        np.testing.assert_allclose([m.K, m.G], [k, g], rtol=1e-13)
    assert response.anisotropy < 1e-13
    np.testing.assert_allclose(response.tensor, [[k + g, k - g, 0], [k - g, k + g, 0], [0, 0, g]],
                               atol=1e-13)
    assert max(solution.residual_force.values()) < 1e-13


def dense_reference(packing, kt):
    """Independent route: assemble Eqs. 3-4 by hand in a dense matrix and solve it with
    numpy's least squares (the translation null space is handled by the pseudo-inverse)."""
    n = packing.n_particles
    dof = 3 * n
    stiffness, loads = np.zeros((dof, dof)), {k: np.zeros(dof) for k in ("K", "G")}
    branch = packing.branch()
    rows = []
    for (p, q), l in zip(packing.contacts, branch):
        nrm = l / np.linalg.norm(l)
        tng = np.array([-nrm[1], nrm[0]])
        # Delta = U^q - U^p - (R^p w^p + R^q w^q) t  (Eq. 3) as rows over the DOFs
        rel = np.zeros((2, dof))
        rel[:, 3 * q:3 * q + 2] += np.eye(2)
        rel[:, 3 * p:3 * p + 2] -= np.eye(2)
        rel[:, 3 * p + 2] -= packing.r[p] * tng
        rel[:, 3 * q + 2] -= packing.r[q] * tng
        spring = 1.0 * np.outer(nrm, nrm) + kt * np.outer(tng, tng)  # Eq. 4
        stiffness += rel.T @ spring @ rel
        rows.append((rel, spring, l))
    stress = {}
    for name in loads:
        alpha = LOADINGS[name]
        rhs = -sum(rel.T @ spring @ (alpha @ l) for rel, spring, l in rows)
        u = np.linalg.lstsq(stiffness, rhs, rcond=None)[0]
        sigma = np.zeros((2, 2))
        for rel, spring, l in rows:
            sigma += np.outer(spring @ (alpha @ l + rel @ u), l)
        stress[name] = sigma / np.prod(packing.box)
    k = (stress["K"][0, 0] + stress["K"][1, 1]) / 4
    g = (stress["G"][1, 1] - stress["G"][0, 0]) / 4
    return k, g


@pytest.mark.parametrize("kt", [0.1, 1.0])
def test_small_random_network_against_dense_solve(kt):
    """A disordered 30-disk network, every contact its own image pattern, kt > 0."""
    base = perturbed_lattice(5, 6, seed=4, keep_fraction=0.85)
    packing = Packing(box=base.box, x=base.x, r=np.full(base.n_particles, 0.5),
                      contacts=base.contacts, shift=base.shift).validate()
    response, *_ = respond(packing, kt, filtering=False)
    k, g = dense_reference(packing, kt)
    np.testing.assert_allclose([response.stress_based.K, response.stress_based.G], [k, g],
                               rtol=RTOL)


@pytest.fixture(scope="module")
def network_case():
    return perturbed_lattice(12, 12, seed=11, keep_fraction=0.78)


@pytest.mark.parametrize("kt", [0.0, 0.5])
def test_energy_equals_stress_and_mean_field_bounds(network_case, kt):
    response, mean_field, solution, _ = respond(network_case, kt)
    assert_moduli_close(response.energy_based, response.stress_based)
    assert response.stress_based.K <= mean_field.stress_based.K
    assert response.stress_based.G <= mean_field.stress_based.G


def test_one_rank_equals_two_ranks(network_case):
    """In an mpiexec -n 2 run this compares 2 ranks (COMM_WORLD) with 1 (COMM_SELF)."""
    world, *_ = respond(network_case, 0.5, comm=MPI.COMM_WORLD)
    single, *_ = respond(network_case, 0.5, comm=MPI.COMM_SELF)
    assert_moduli_close(world.stress_based, single.stress_based)
    np.testing.assert_allclose(world.tensor, single.tensor, rtol=RTOL, atol=1e-14)


def test_relabelled_shifted_and_tiled_give_the_same_moduli(network_case):
    kt = 0.3
    reference, *_ = respond(network_case, kt)
    pk = network_case
    rng = np.random.default_rng(5)
    perm = rng.permutation(pk.n_particles)  # new index i holds old particle perm[i]
    inverse = np.argsort(perm)
    flip = rng.random(pk.n_contacts) < 0.5  # also swap tail and head of some contacts
    contacts = inverse[pk.contacts]
    shift = pk.shift.copy()
    contacts[flip] = contacts[flip][:, ::-1]
    shift[flip] = -shift[flip]
    relabelled = Packing(box=pk.box, x=pk.x[perm], r=pk.r[perm], contacts=contacts,
                         shift=shift).validate()
    shifted = Packing(box=pk.box, x=pk.x + np.array([3.7, -11.2]), r=pk.r,
                      contacts=pk.contacts, shift=pk.shift).validate()
    tiled = tile(pk, 2, 2)
    tiled.validate()  # valid by construction: the validation finds nothing
    for variant in (relabelled, shifted, tiled):
        response, *_ = respond(variant, kt)
        assert_moduli_close(response.stress_based, reference.stress_based)


def test_pinned_particle_does_not_matter(network_case):
    a, *_ = respond(network_case, 0.5, pin_node=0)
    b, *_ = respond(network_case, 0.5, pin_node=77)
    assert_moduli_close(a.stress_based, b.stress_based)


def test_fluctuations_have_zero_mean_and_solve_equilibrium(network_case):
    _, _, solution, network = respond(network_case, 0.5)
    for field in solution.fields.values():
        local = field.reshape(-1, 3)
        total = MPI.COMM_WORLD.allreduce(local[:, :2].sum(axis=0))
        assert np.abs(total).max() < 1e-12 * network.n_nodes
    assert max(solution.residual_force.values()) < 1e-12
    assert max(solution.residual_moment.values()) < 1e-12
    assert solution.floppy_modes == 0


def test_contact_point_lever_arm_runs_and_differs_for_overlaps():
    pk = perturbed_lattice(8, 8, seed=2, keep_fraction=0.9)
    radius, *_ = respond(pk, 0.5, lever_arm="radius")
    contact, *_ = respond(pk, 0.5, lever_arm="contact_point")
    assert abs(radius.stress_based.G - contact.stress_based.G) > 1e-6
    assert_moduli_close(contact.energy_based, contact.stress_based)


def test_iterative_solver_from_options(network_case):
    """Any KSP can be chosen: CG + GAMG (pinned system is SPD) matches the direct solve."""
    network = build_network(network_case)
    system = GlobalSystem(network, ContactLaw(1.0, 0.5))
    direct = evaluate(system, solve_global(system).fields)
    solution = solve_global(system, options={"ksp_type": "cg", "pc_type": "gamg",
                                             "ksp_rtol": "1e-13", "ksp_max_it": "2000"})
    iterative = evaluate(system, solution.fields)
    assert solution.floppy_modes is None and solution.options["ksp_type"] == "cg"
    assert_moduli_close(iterative.stress_based, direct.stress_based, rtol=1e-8)
    system.destroy()


def test_non_converging_solve_is_an_error(network_case):
    from granfem.errors import SolverError

    system = GlobalSystem(build_network(network_case), ContactLaw(1.0, 0.5))
    with pytest.raises(SolverError, match="did not converge"):
        solve_global(system, options={"ksp_type": "cg", "pc_type": "none", "ksp_max_it": "3"})
    system.destroy()


def test_mumps_workspace_is_enlarged_when_it_runs_out(monkeypatch):
    """Near a mechanism (kt/kn = 1e-8, Gamma = 3.53) a tight workspace makes MUMPS fail with
    INFOG(1) = -9; the solver enlarges ICNTL(14) and refactorises instead of failing."""
    from pathlib import Path

    import granfem.solvers.global_solve as global_solve
    from granfem.packing.io import read_packing

    path = Path(__file__).resolve().parents[1] / "inputs" / "packing_G353_N2000.h5"
    system = GlobalSystem(build_network(read_packing(path)), ContactLaw(1.0, 1e-8),
                          MPI.COMM_WORLD)
    monkeypatch.setattr(global_solve, "MUMPS_WORKSPACE_PERCENT", 1)
    solver = global_solve.GlobalSolver(system)
    assert solver.workspace_percent > 1 and solver.infog(1) == 0
    solver.solve(LOADINGS["K"])
    solver.destroy()
    system.destroy()
