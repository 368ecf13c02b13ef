"""contact.prestress (granfem.model.prestress, docs/prestress.md): the energy-based moduli are
the second derivative of the total contact energy under the imposed strain with the
fluctuations relaxed, checked against a finite-difference Hessian of that energy written out
here independently; JAX-MD's moduli of the shipped G408 packing at kt = 0; stress-based equal
energy-based for the exact field; an unstable prestressed network is reported as such."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from granfem.model.network import build_network
from granfem.moduli import evaluate
from granfem.packing.io import Packing, read_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.solvers.assembly import ContactLaw
from granfem.solvers.global_solve import solve_global
from granfem.solvers.petsc import GlobalSystem

ROOT = Path(__file__).resolve().parents[1]
LOADING = {"K": np.eye(2), "G": np.diag([-1.0, 1.0])}


def prestressed_lattice(seed=0) -> Packing:
    """A disordered network with made-up initial forces (no equilibrium is needed for the
    identity tested): fn > 0 up to 2e-2 kn, ft of either sign up to 5e-3 kn."""
    base = perturbed_lattice(8, 8, seed=seed, keep_fraction=0.85)
    rng = np.random.default_rng(seed)
    fn = rng.uniform(0.0, 0.02, base.n_contacts)
    ft = rng.uniform(-0.005, 0.005, base.n_contacts)
    return Packing(box=base.box, x=base.x, r=base.r, contacts=base.contacts, shift=base.shift,
                   extra={"fn": fn, "ft": ft}).validate()


class ContactEnergy:
    """E = sum_c kn/2 (rest - |l|)^2 + kt/2 xi^2 with xi = ft/kt + |l0| (phi - phi0)
    - a^p theta^p - a^q theta^q (docs/prestress.md), as a function of the fluctuations
    z = (u (N, 2), omega (N,)) and the strain s of a loading alpha = s A (Eq. 10: the centres
    move by s A X, every particle turns by s (A_21 - A_12)/2)."""

    def __init__(self, network, kn, kt, lever_arm):
        self.nw, self.kn, self.kt = network, kn, kt
        self.p, self.q = network.contacts.T
        self.l0 = network.branch
        self.arm = network.arms(lever_arm)
        fn, ft = network.packing.extra["fn"], network.packing.extra["ft"]
        self.fn, self.ft = fn[network.contact_id], ft[network.contact_id]
        # the normal spring's rest length: kn (rest - |l0|) = fn at the initial state (for a
        # DEM packing rest = R^p + R^q; here the forces are made up)
        self.rest = np.linalg.norm(self.l0, axis=1) + self.fn / kn
        self.n = network.n_nodes

    def __call__(self, z, s, a):
        """E at fluctuations z (..., 3N) and strains s (...): batched over the leading axes
        (one evaluation per row; the finite differences below ask for tens of thousands)."""
        z, s = np.asarray(z, dtype=float), np.asarray(s, dtype=float)
        u = z[..., :2 * self.n].reshape(*z.shape[:-1], self.n, 2)
        w = z[..., 2 * self.n:]
        l = self.l0 + s[..., None, None] * (self.l0 @ a.T) + u[..., self.q, :] - u[..., self.p, :]
        r = np.linalg.norm(l, axis=-1)
        energy = 0.5 * self.kn * np.sum((self.rest - r) ** 2, axis=-1)
        if self.kt > 0:
            l0n = np.linalg.norm(self.l0, axis=1)
            cross = self.l0[:, 0] * l[..., 1] - self.l0[:, 1] * l[..., 0]
            turn = np.arctan2(cross, np.einsum("mi,...mi->...m", self.l0, l))
            theta = s[..., None] * 0.5 * (a[1, 0] - a[0, 1]) + w
            xi = (self.ft / self.kt + l0n * turn - self.arm[:, 0] * theta[..., self.p]
                  - self.arm[:, 1] * theta[..., self.q])
            energy = energy + 0.5 * self.kt * np.sum(xi**2, axis=-1)
        return energy


def relaxed_second_derivative(energy: ContactEnergy, a, rotations, h=1e-4):
    """d^2 E*/ds^2 with E*(s) = min_z E(z, s), from a finite-difference Hessian of E in
    (z, s) (central second differences of the energy; E is smooth, h small against the
    geometry, its error O(h^2)), relaxed by a least-squares solve (the translations are
    null modes of E)."""
    nz = 3 * energy.n if rotations else 2 * energy.n
    size = nz + 1
    keep = np.arange(nz)  # without rotations the omega entries are not variables

    def e(points):
        """E at each row of ``points`` (k, size): fluctuations, then the strain."""
        z = np.zeros((len(points), 3 * energy.n))
        z[:, keep] = points[:, :nz]
        return energy(z, points[:, nz], a)

    f0 = e(np.zeros((1, size)))[0]
    step = np.eye(size) * h
    single = e(step) + e(-step)
    hess = np.diag((single - 2 * f0) / h**2)
    i, j = np.tril_indices(size, -1)
    pair = np.empty(len(i))
    for chunk in np.array_split(np.arange(len(i)), max(1, len(i) // 2000)):
        si, sj = step[i[chunk]], step[j[chunk]]
        pair[chunk] = (e(si + sj) - e(si - sj) - e(-si + sj) + e(-si - sj)) / (4 * h**2)
    hess[i, j] = hess[j, i] = pair
    hzz, hzs, hss = hess[:nz, :nz], hess[:nz, nz], hess[nz, nz]
    z = np.linalg.lstsq(hzz, hzs, rcond=1e-12)[0]
    return hss - hzs @ z


def granfem_moduli(network, kt, lever_arm="radius", prestress=True):
    system = GlobalSystem(network, ContactLaw(1.0, kt, lever_arm, prestress=prestress),
                          MPI.COMM_WORLD)
    solution = solve_global(system, loadings=("K", "G"))
    response = evaluate(system, solution.fields)
    system.destroy()
    return response, solution


@pytest.mark.parametrize("kt, lever_arm", [(0.0, "radius"), (0.3, "radius"),
                                          (0.3, "contact_point")])
def test_energy_moduli_are_the_relaxed_second_derivative(kt, lever_arm):
    """The finite-difference check on 64 disks with initial forces: K and G from granfem's
    prestressed system against d^2 E*/ds^2 / (4 A) (Pi = M eps:eps, eps:eps = 2 s^2)."""
    if MPI.COMM_WORLD.Get_size() > 1:
        pytest.skip("the finite-difference Hessian is a serial reference")
    network = build_network(prestressed_lattice(), filtering=False)
    response, _ = granfem_moduli(network, kt, lever_arm)
    energy = ContactEnergy(network, 1.0, kt, lever_arm)
    for name, a in LOADING.items():
        fd = relaxed_second_derivative(energy, a, rotations=kt > 0) / (4 * network.area)
        ours = getattr(response.energy_based, name)
        # finite differences of an O(1) energy with h = 1e-4: about 1e-7 relative
        np.testing.assert_allclose(ours, fd, rtol=2e-6, err_msg=name)
    # and the prestress changes them (it is not a no-op)
    plain, _ = granfem_moduli(network, kt, lever_arm, prestress=False)
    assert abs(plain.energy_based.G - response.energy_based.G) > 1e-3 * plain.energy_based.G


def test_jax_md_moduli_of_the_shipped_g408_packing():
    """JAX-MD's elasticity.athermal_moduli with the harmonic overlap energy's full Hessian on
    packing_G408_N2000.h5 (issue 11): K = 0.3687, G = 0.0064 (4 digits given); without
    prestress K = 0.37506, G = 0.015994."""
    network = build_network(read_packing(ROOT / "inputs" / "packing_G408_N2000.h5"))
    response, solution = granfem_moduli(network, 0.0)
    assert abs(response.energy_based.K - 0.3687) < 5e-5
    assert abs(response.energy_based.G - 0.0064) < 5e-5
    assert solution.negative_pivots == 0
    plain, _ = granfem_moduli(network, 0.0, prestress=False)
    np.testing.assert_allclose([plain.energy_based.K, plain.energy_based.G],
                               [0.37506, 0.015994], atol=5e-6)


@pytest.mark.parametrize("kt", [0.0, 0.5])
def test_stress_based_equals_energy_based_for_the_exact_field(kt):
    network = build_network(read_packing(ROOT / "inputs" / "packing_G429_N2000.h5"))
    response, _ = granfem_moduli(network, kt)
    np.testing.assert_allclose([response.stress_based.K, response.stress_based.G],
                               [response.energy_based.K, response.energy_based.G], rtol=1e-8)


def test_unstable_prestressed_network_is_reported(shared_tmp):
    """G408f (frictional history) with its own forces and kt/kn = 1e-4: the geometric terms
    (fn/|l| ~ 6e-3 kn) beat the tangential springs; the run says the network is unstable."""
    from granfem import scene as scenes
    from granfem.study import run

    if MPI.COMM_WORLD.Get_rank() == 0:
        (shared_tmp / "s.toml").write_text(
            f'[packing]\nfile = "{ROOT / "inputs" / "packing_G408f_N2000.h5"}"\n[contact]\n'
            f'kt_over_kn = [0.0001, 0.5]\nprestress = true\n[analysis]\nmethods = ["global"]\n'
            f'[output]\ndir = "out"\n')
    MPI.COMM_WORLD.Barrier()
    records = run(scenes.load(shared_tmp / "s.toml"), fresh=True)
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    low = [r for r in records if r["kt_over_kn"] == 1e-4][0]
    high = [r for r in records if r["kt_over_kn"] == 0.5][0]
    assert low["negative_pivots"] > 0 and high["negative_pivots"] == 0
    assert low["prestress"] == "file" and high["prestress"] == "file"
    assert any("unstable" in w and "kt/kn = 0.0001" in w for w in meta["warnings"])


@pytest.mark.parametrize("kt", [0.0, 0.3])
def test_sub_assemblies_carry_the_prestress(kt):
    """An order reaching every particle of a small network makes each patch the whole
    prestressed system: the predictions are then the exact prestressed moduli (so the
    patches and their loads hold the geometric terms), and differ from the paper's model."""
    from granfem.solvers.subassembly import predict

    base = perturbed_lattice(4, 6, seed=2)
    rng = np.random.default_rng(1)
    packing = Packing(box=base.box, x=base.x, r=base.r, contacts=base.contacts,
                      shift=base.shift, extra={"fn": rng.uniform(0, 0.05, base.n_contacts),
                                               "ft": rng.uniform(-0.01, 0.01, base.n_contacts)})
    network = build_network(packing.validate())
    system = GlobalSystem(network, ContactLaw(1.0, kt, prestress=True))
    exact = solve_global(system, loadings=("K", "G")).fields
    reference = evaluate(system, exact)
    prediction = predict(system, 30, singular="pinv", exact=exact)
    got = evaluate(system, prediction.fields)
    for m in (got.stress_based, got.energy_based):
        np.testing.assert_allclose([m.K, m.G], [reference.energy_based.K,
                                                reference.energy_based.G], rtol=1e-8)
    system.destroy()
    plain, _ = granfem_moduli(network, kt, prestress=False)
    assert abs(plain.energy_based.G - reference.energy_based.G) > 1e-3
