"""The model in three dimensions (docs/three_d.md): spheres as 6-DOF nodes, exact answers
first. Cubic crystals against their closed-form C11, C12, C44; an independent dense solve of
a small random network; objectivity under an arbitrary rotation; energy = stress for the
exact field; the sub-assembly's energy-based prediction an upper bound and its kernels equal
to one another; 1 rank = 2 ranks."""

import dataclasses

import numpy as np
import pytest
from mpi4py import MPI

from granfem.model.network import build_network
from granfem.moduli import evaluate
from granfem.packing.lattice import fcc_lattice, perturbed_cubic_lattice, simple_cubic_lattice
from granfem.solvers.assembly import Assembly, ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem
from granfem.solvers.subassembly import predict

RTOL = 1e-10


def exact_response(network, kt, comm=MPI.COMM_WORLD, lever_arm="radius"):
    system = GlobalSystem(network, ContactLaw(1.0, kt, lever_arm), comm)
    solution = solve_global(system, loadings=tuple(network.dim.loadings), pin_node=0)
    response = evaluate(system, solution.fields)
    mean_field = evaluate(system, {name: None for name in network.dim.loadings})
    system.destroy()
    return response, mean_field, solution


def cubic_tensor(c11, c12, c44):
    c = np.zeros((6, 6))
    c[:3, :3] = c12
    c[np.arange(3), np.arange(3)] = c11
    c[np.arange(3, 6), np.arange(3, 6)] = c44
    return c


# closed forms of docs/three_d.md, touching spheres of radius R = 1/2, kn = 1, lattice
# constant a: simple cubic a = 2R, FCC a = 2 sqrt2 R
CRYSTALS = {
    "simple cubic": (lambda: simple_cubic_lattice(3, 3, 3), 1.0,
                     lambda kt: (1.0, 0.0, kt / 2.0)),
    "fcc": (lambda: fcc_lattice(2, 2, 2), np.sqrt(2.0),
            lambda kt: (2.0 * (1.0 + kt), 1.0 - kt, 1.0 + kt)),
}


@pytest.mark.parametrize("crystal, kt", [("simple cubic", 0.5), ("simple cubic", 3.0),
                                         ("fcc", 0.0), ("fcc", 0.5), ("fcc", 1e-6)])
def test_cubic_crystals_have_closed_form_moduli(crystal, kt):
    """The exact tensor, the mean field's (exact here: every sphere is a centre of symmetry
    and <n n> is isotropic, so the affine field balances forces and moments) and the
    isotropic projection K = (C11 + 2 C12)/3, G = (C11 - C12 + 3 C44)/5."""
    make, a, closed = CRYSTALS[crystal]
    network = build_network(make(), filtering=False)
    response, mean_field, solution = exact_response(network, kt)
    c11, c12, c44 = (c / a for c in closed(kt))
    expected = cubic_tensor(c11, c12, c44)
    np.testing.assert_allclose(response.tensor, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(mean_field.tensor, expected, rtol=0, atol=1e-12)
    bulk, shear = (c11 + 2 * c12) / 3, (c11 - c12 + 3 * c44) / 5
    for moduli in (response.stress_based, response.energy_based):
        np.testing.assert_allclose([moduli.K, moduli.G], [bulk, shear], rtol=1e-12)
    assert max(solution.residual_force.values()) < 1e-12


@pytest.mark.parametrize("n", [3, 4])
def test_simple_cubic_central_springs_count_line_modes(n):
    """k_t = 0 on the simple cubic lattice: u_i is free along every line of spheres in
    direction i, 3 n^2 modes less the 3 pinned translations (docs/three_d.md); Maxwell's
    count sees none (as many constraints as DOFs)."""
    network = build_network(simple_cubic_lattice(n, n, n), filtering=False)
    _, _, solution = exact_response(network, 0.0)
    assert solution.floppy_modes == 3 * n * n - 3
    assert network.maxwell_floppy_modes(rotations=False) == 0


def dense_reference(network, kt):
    """Independent route: Eq. 3 in 3D written out by hand, Delta = u^q - u^p -
    (R^p w^p + R^q w^q) x n, springs kn n n^T + kt (I - n n^T), assembled densely and solved
    by least squares for each loading; returns loading -> stress (Eq. 2)."""
    n, eye = network.n_nodes, np.eye(3)
    dof = 6 * n
    rows = []
    stiffness = np.zeros((dof, dof))
    for (p, q), l in zip(network.contacts, network.branch):
        nrm = l / np.linalg.norm(l)
        skew = np.array([[0.0, -nrm[2], nrm[1]], [nrm[2], 0.0, -nrm[0]],
                         [-nrm[1], nrm[0], 0.0]])  # skew @ w = n x w = -(w x n)
        rel = np.zeros((3, dof))
        rel[:, 6 * q:6 * q + 3] += eye
        rel[:, 6 * p:6 * p + 3] -= eye
        rel[:, 6 * p + 3:6 * p + 6] += network.radius[p] * skew
        rel[:, 6 * q + 3:6 * q + 6] += network.radius[q] * skew
        spring = np.outer(nrm, nrm) + kt * (eye - np.outer(nrm, nrm))
        stiffness += rel.T @ spring @ rel
        rows.append((rel, spring, l))
    stress = {}
    for name, alpha in network.dim.loadings.items():
        rhs = -sum(rel.T @ spring @ (alpha @ l) for rel, spring, l in rows)
        u = np.linalg.lstsq(stiffness, rhs, rcond=None)[0]
        sigma = sum(np.outer(spring @ (alpha @ l + rel @ u), l) for rel, spring, l in rows)
        stress[name] = sigma / network.area
    return stress


@pytest.mark.parametrize("kt", [0.0, 0.3, 2.0])
def test_random_network_equals_dense_solve(kt):
    """A perturbed FCC network with a fifth of its contacts removed (disordered: the mean
    field is not exact) against the dense reference, every loading's stress."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 2, seed=3,
                                                    keep_fraction=0.8))
    response, mean_field, _ = exact_response(network, kt)
    reference = dense_reference(network, kt)
    scale = max(np.abs(s).max() for s in reference.values())
    for name, sigma in reference.items():
        np.testing.assert_allclose(response.sigma[name], sigma, rtol=0, atol=1e-10 * scale)
    assert response.energy_based.G < mean_field.energy_based.G  # disorder relaxes
    np.testing.assert_allclose([response.energy_based.K, response.energy_based.G],
                               [response.stress_based.K, response.stress_based.G], rtol=1e-10)


def rotation_matrix(seed):
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def voigt_to_tensor(dim, c):
    t = np.zeros((3, 3, 3, 3))
    for a, (i, j) in enumerate(dim.voigt_pairs):
        for b, (k, l) in enumerate(dim.voigt_pairs):
            for ii, jj in {(i, j), (j, i)}:
                for kk, ll in {(k, l), (l, k)}:
                    t[ii, jj, kk, ll] = c[a, b]
    return t


@pytest.mark.parametrize("kt", [0.0, 0.4])
def test_rotated_network_rotates_its_tensor(kt):
    """An arbitrary rigid rotation Q of every branch vector (the contact frames chosen anew)
    leaves K and G unchanged and rotates the stiffness as a fourth-order tensor."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 2, seed=5,
                                                    keep_fraction=0.85))
    rot = rotation_matrix(11)
    branch = network.branch @ rot.T
    normal, tangent, length = network.dim.contact_frames(branch)
    turned = dataclasses.replace(network, branch=branch, normal=normal, tangent=tangent,
                                 length=length)
    base, _, _ = exact_response(network, kt)
    rotated, _, _ = exact_response(turned, kt)
    for a, b in ((base.stress_based, rotated.stress_based),
                 (base.energy_based, rotated.energy_based)):
        np.testing.assert_allclose([b.K, b.G], [a.K, a.G], rtol=1e-10)
    dim = network.dim
    expected = np.einsum("ia,jb,kc,ld,abcd->ijkl", rot, rot, rot, rot,
                         voigt_to_tensor(dim, base.tensor))
    scale = np.abs(base.tensor).max()
    np.testing.assert_allclose(voigt_to_tensor(dim, rotated.tensor), expected, rtol=0,
                               atol=1e-10 * scale)
    assert base.anisotropy == pytest.approx(rotated.anisotropy, rel=1e-8)


def test_kt_zero_has_three_dofs_per_sphere():
    network = build_network(fcc_lattice(2, 2, 2), filtering=False)
    system = Assembly(network, ContactLaw(1.0, 0.0), MPI.COMM_SELF)
    assert system.layout.d == 3 and system.layout.n_dofs == 3 * network.n_nodes
    system = Assembly(network, ContactLaw(1.0, 0.5), MPI.COMM_SELF)
    assert system.layout.d == 6


@pytest.mark.parametrize("kt, stiffness", [(0.5, "local"), (0.5, "average"), (0.0, "local")])
def test_subassembly_3d_energy_is_upper_bound_and_kernels_agree(kt, stiffness):
    """The energy-based sub-assembly moduli (local stiffness) bound the exact ones from above
    at every order; the dense and ring kernels and (on a non-singular network) the
    pseudo-inverse give the same field."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 3, seed=7,
                                                    keep_fraction=0.9))
    exact, _, _ = exact_response(network, kt)
    system = Assembly(network, ContactLaw(1.0, kt), MPI.COMM_WORLD)
    loadings = network.dim.loadings_for(["K", "G"])
    previous = None
    for order in (1, 2, 3):
        fields = {kernel: predict(system, order, stiffness=stiffness, loadings=loadings,
                                  kernel=kernel).fields for kernel in ("dense", "rings")}
        pinv = predict(system, order, stiffness=stiffness, loadings=loadings,
                       singular="pinv").fields
        for name in loadings:
            scale = max(np.abs(fields["dense"][name]).max(), 1e-300)
            np.testing.assert_allclose(fields["rings"][name], fields["dense"][name], rtol=0,
                                       atol=1e-10 * scale)
            np.testing.assert_allclose(pinv[name], fields["dense"][name], rtol=0,
                                       atol=1e-8 * scale)
        energy = evaluate(system, fields["dense"]).energy_based
        if stiffness == "local":
            assert energy.K >= exact.energy_based.K * (1 - 1e-12)
            assert energy.G >= exact.energy_based.G * (1 - 1e-12)
        previous = energy
    assert previous is not None


def test_one_rank_equals_two_ranks():
    """The exact moduli and tensor on the communicator (2 ranks under mpiexec -n 2) equal
    those of one rank alone."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 2, seed=9,
                                                    keep_fraction=0.9))
    world, _, _ = exact_response(network, 0.5, MPI.COMM_WORLD)
    alone, _, _ = exact_response(network, 0.5, MPI.COMM_SELF)
    np.testing.assert_allclose(world.tensor, alone.tensor, rtol=0,
                               atol=RTOL * np.abs(alone.tensor).max())
    loadings = network.dim.loadings_for(["K", "G"])
    moduli = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        system = Assembly(network, ContactLaw(1.0, 0.5), comm)
        moduli.append(evaluate(system, predict(system, 2, loadings=loadings).fields))
    np.testing.assert_allclose([moduli[0].stress_based.K, moduli[0].energy_based.G],
                               [moduli[1].stress_based.K, moduli[1].energy_based.G], rtol=RTOL)


def prestressed_fcc(seed=0):
    """A perturbed FCC network with made-up normal initial forces (fn > 0 up to 2e-2 kn)."""
    base = perturbed_cubic_lattice("face-centred cubic", 2, seed=seed, keep_fraction=0.85)
    fn = np.random.default_rng(seed).uniform(0.0, 0.02, base.n_contacts)
    return dataclasses.replace(base, extra={"fn": fn}).validate()


def contact_energy(network, kt, alpha, points):
    """E = sum_c kn/2 (rest - |l|)^2 + kt/2 |xi|^2, xi = |l0| (n - n0) - (a^p th^p + a^q th^q)
    x n0 (ft = 0: xi vanishes at the initial state, so how it would turn does not enter), at
    each row of ``points`` (k, 6N + 1): fluctuations u (N, 3), theta (N, 3), then the strain
    s of the loading alpha (centres by s alpha X, particles turned by s Omega-bar(alpha))."""
    p, q = network.contacts.T
    l0, n = network.branch, network.n_nodes
    rest = np.linalg.norm(l0, axis=1) + network.packing.extra["fn"][network.contact_id]
    strain = points[:, -1, None, None]
    u = points[:, :3 * n].reshape(-1, n, 3)
    theta = points[:, 3 * n:-1].reshape(-1, n, 3)
    l = l0 + strain * (l0 @ alpha.T) + u[:, q] - u[:, p]
    r = np.linalg.norm(l, axis=-1)
    energy = 0.5 * np.sum((rest - r) ** 2, axis=-1)
    if kt > 0:
        arm = network.arms("radius")
        n0 = l0 / np.linalg.norm(l0, axis=1)[:, None]
        turn = theta + strain * network.dim.spin(alpha)
        xi = (np.linalg.norm(l0, axis=1)[:, None] * (l / r[..., None] - n0)
              - np.cross(arm[:, :1] * turn[:, p] + arm[:, 1:] * turn[:, q], n0))
        energy = energy + 0.5 * kt * np.sum(xi**2, axis=(-1, -2))
    return energy


def relaxed_energy(network, kt, alpha, h=1e-4):
    """Pi at unit strain of ``alpha`` with the fluctuations relaxed: d^2 E*/ds^2 / (2 V) from
    a central finite-difference Hessian of E (error O(h^2)), relaxed by least squares."""
    size = 6 * network.n_nodes + 1
    step = np.eye(size) * h
    f0 = contact_energy(network, kt, alpha, np.zeros((1, size)))[0]
    hess = np.diag((contact_energy(network, kt, alpha, step)
                    + contact_energy(network, kt, alpha, -step) - 2 * f0) / h**2)
    i, j = np.tril_indices(size, -1)
    for chunk in np.array_split(np.arange(len(i)), max(1, len(i) // 1000)):
        si, sj = step[i[chunk]], step[j[chunk]]
        hess[i[chunk], j[chunk]] = hess[j[chunk], i[chunk]] = sum(
            sign * contact_energy(network, kt, alpha, a + b) for sign, a, b in
            ((1, si, sj), (-1, si, -sj), (-1, -si, sj), (1, -si, -sj))) / (4 * h**2)
    hzz, hzs = hess[:-1, :-1], hess[:-1, -1]
    return 0.5 * (hess[-1, -1] - hzs @ np.linalg.lstsq(hzz, hzs, rcond=1e-12)[0]) / network.area


@pytest.mark.parametrize("kt", [0.0, 0.3])
def test_prestress_3d_is_the_relaxed_second_derivative(kt):
    """contact.prestress in 3D with normal initial forces: each loading's energy density
    (Eq. 5) of the exact field is the second derivative of the contact energy with the
    fluctuations relaxed (h = 1e-4: O(1e-7) relative), for K and a shear loading; and the
    prestress changes them."""
    if MPI.COMM_WORLD.Get_size() > 1:
        pytest.skip("the finite-difference Hessian is a serial reference")
    network = build_network(prestressed_fcc(), filtering=False)
    loadings = ("K", "S13")
    energies = {}
    for prestress in (True, False):
        system = GlobalSystem(network, ContactLaw(1.0, kt, prestress=prestress), MPI.COMM_SELF)
        energies[prestress] = evaluate(system, solve_global(system, loadings=loadings).fields
                                       ).energy
        system.destroy()
    for name in loadings:
        reference = relaxed_energy(network, kt, network.dim.loadings[name])
        np.testing.assert_allclose(energies[True][name], reference, rtol=2e-6, err_msg=name)
        assert abs(energies[False][name] - reference) > 1e-3 * reference


def test_prestress_3d_refuses_tangential_initial_forces():
    from granfem.errors import InputError

    base = prestressed_fcc()
    ft = np.tile([[1e-3, 0.0, 0.0]], (base.n_contacts, 1))
    normal = base.branch() / np.linalg.norm(base.branch(), axis=1)[:, None]
    ft -= np.sum(ft * normal, axis=1)[:, None] * normal  # tangential
    packing = dataclasses.replace(base, extra={"fn": base.extra["fn"], "ft": ft})
    with pytest.raises(InputError, match="ft.*3D"):
        Assembly(build_network(packing, filtering=False), ContactLaw(1.0, 0.3, prestress=True),
                 MPI.COMM_SELF)


def test_patch_solves_equal_a_dense_reference():
    """The order-m sub-assembly of a sphere by hand: the rows of K (Eq. 16) over the nodes
    fewer than m hops away, found here by breadth-first search, solved densely by numpy
    with the same affine load; its centre equals the C kernels' field (1e-10)."""
    network = build_network(perturbed_cubic_lattice("face-centred cubic", 3, seed=4,
                                                    keep_fraction=0.85))
    system = Assembly(network, ContactLaw(1.0, 0.5), MPI.COMM_SELF)
    stiffness = system.stiffness_rows().toarray()
    width = system.layout.d
    loadings = ("K", "S12")
    loads = np.array([system.affine_load_array(network.dim.loadings[n]) for n in loadings])
    neighbours = [set() for _ in range(network.n_nodes)]
    for p, q in network.contacts:
        neighbours[p].add(q)
        neighbours[q].add(p)
    for order in (1, 2, 3):
        fields = predict(system, order, loadings=loadings, kernel="dense").fields
        for centre in (0, 17, 63):
            inner, front = {centre}, {centre}
            for _ in range(order - 1):
                front = {q for p in front for q in neighbours[p]} - inner
                inner |= front
            dofs = np.concatenate([np.arange(width * n, width * n + width) for n in sorted(inner)])
            where = sorted(inner).index(centre)
            for k, name in enumerate(loadings):
                u = np.linalg.solve(stiffness[np.ix_(dofs, dofs)], loads[k][dofs])
                np.testing.assert_allclose(
                    fields[name][width * centre:width * centre + width],
                    u[width * where:width * where + width], rtol=0,
                    atol=1e-10 * np.abs(u).max())

