"""The dimension as data (granfem.dimension): the tables of d = 2 and d = 3, the moduli
relations that must reproduce Eqs. 18-19 in 2D, and the contact frames of 3D."""

import numpy as np
import pytest

from granfem.dimension import SUPPORTED, dimension
from granfem.model.network import build_network
from granfem.packing.lattice import perturbed_lattice, simple_cubic_lattice

pytestmark = pytest.mark.serial  # numpy checks: no collective code
EPS = 100 * np.finfo(float).eps


def isotropic_stress(d, bulk, shear, eps):
    """sigma = K tr(eps) I + 2 G dev(eps)."""
    tr = np.trace(eps)
    return bulk * tr * np.eye(d) + 2 * shear * (eps - tr / d * np.eye(d))


@pytest.mark.parametrize("d, dofs, dofs_kt0, strains", [(2, 3, 2, 3), (3, 6, 3, 6)])
def test_node_dofs_and_strain_components(d, dofs, dofs_kt0, strains):
    dim = dimension(d)
    assert dim.dofs_per_node(True) == dofs and dim.dofs_per_node(False) == dofs_kt0
    assert dim.n_strains == strains == len(dim.loadings)
    assert dim.constraints_per_contact(False) == 1 and dim.constraints_per_contact(True) == d
    # the loadings span every strain component (the full tensor needs them all)
    basis = np.column_stack([dim.voigt_strain(dim.strain(n)) for n in dim.loadings])
    assert np.linalg.matrix_rank(basis) == strains
    assert dim.loadings_for(["K"]) == ("K",)
    assert dim.loadings_for(["G", "K"]) == ("K",) + dim.shear_loadings
    # G: the paper's one pure shear in 2D; in 3D the five deviatoric loadings, orthogonal
    assert dim.shear_loadings == (("G",) if d == 2 else ("G", "G2", "S23", "S13", "S12"))
    gram = np.array([[np.sum(dim.strain(a) * dim.strain(b)) for b in dim.shear_loadings]
                     for a in dim.shear_loadings])
    np.testing.assert_allclose(gram - np.diag(np.diag(gram)), 0.0, atol=EPS)
    assert all(abs(np.trace(dim.strain(n))) < EPS for n in dim.shear_loadings)
    assert dim.loadings_for(["tensor"]) == tuple(dim.loadings)


def test_plane_loadings_are_eq_18_and_moduli_eq_19():
    """The 2D entry reproduces Eq. 18's loadings and Eq. 19's and Eq. 9's relations, to the
    bit: K = (s11 + s22)/4, G = (s11 - s22)/-4, Pi = M eps:eps with eps:eps = 2."""
    dim = dimension(2)
    np.testing.assert_array_equal(dim.loadings["K"], np.eye(2))
    np.testing.assert_array_equal(dim.loadings["G"], np.diag([-1.0, 1.0]))
    np.testing.assert_array_equal(dim.loadings["S"], [[0.0, 0.5], [0.5, 0.0]])
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = rng.normal(size=(2, 2))
        assert dim.bulk_from_stress(s) == (s[0, 0] + s[1, 1]) / 4.0
        assert dim.shear_from_stress(s) == (s[0, 0] - s[1, 1]) / -4.0
        energy = float(rng.random())
        assert dim.bulk_from_energy(energy) == energy / 2.0
        assert dim.shear_from_energy(energy) == energy / 2.0


@pytest.mark.parametrize("d", [2, 3])
def test_isotropic_tensor_gives_its_moduli(d):
    """From the stresses of an isotropic material under every loading: Eq. 19 and the
    energies give K and G, the Voigt tensor is isotropic and its projection returns K, G."""
    dim, bulk, shear = dimension(d), 0.4751, 0.3021
    sigma = {n: isotropic_stress(d, bulk, shear, dim.strain(n)) for n in dim.loadings}
    assert dim.bulk_from_stress(sigma["K"]) == pytest.approx(bulk, rel=EPS)
    assert dim.shear_from_stress(sigma["G"]) == pytest.approx(shear, rel=EPS)
    energy = {n: 0.5 * float(np.sum(sigma[n] * dim.strain(n))) for n in ("K", "G")}
    assert dim.bulk_from_energy(energy["K"]) == pytest.approx(bulk, rel=EPS)
    assert dim.shear_from_energy(energy["G"]) == pytest.approx(shear, rel=EPS)
    c = dim.stiffness_tensor(sigma)
    k_proj, g_proj, anisotropy = dim.isotropic_projection(c)
    assert (k_proj, g_proj) == pytest.approx((bulk, shear), rel=EPS)
    assert anisotropy < EPS
    # an anisotropic tensor is not isotropic, and its projection is the angle average
    c_aniso = c.copy()
    c_aniso[0, 0] *= 1.5
    assert dim.isotropic_projection(c_aniso)[2] > 0.01


def test_plane_tensor_is_the_voigt_columns_of_the_loadings():
    """The 2D tensor: columns e11 = (K - G)/2, e22 = (K + G)/2, gamma_12 = S (the former
    granfem.moduli.stiffness_tensor)."""
    dim = dimension(2)
    rng = np.random.default_rng(3)
    sigma = {n: rng.normal(size=(2, 2)) for n in dim.loadings}
    voigt = {n: np.array([s[0, 0], s[1, 1], 0.5 * (s[0, 1] + s[1, 0])]) for n, s in sigma.items()}
    expected = np.column_stack([0.5 * (voigt["K"] - voigt["G"]), 0.5 * (voigt["K"] + voigt["G"]),
                                voigt["S"]])
    np.testing.assert_allclose(dim.stiffness_tensor(sigma), expected, rtol=0, atol=EPS)


@pytest.mark.parametrize("d", [2, 3])
def test_uniform_strain_is_the_voigt_average(d):
    """Eq. 21's K and G are the isotropic projection of the affine stiffness
    C_ijkl = c <l_i l_j l_k l_l (kn - kt) / l^2 + kt delta_ik l_j l_l> for isotropically
    distributed branch vectors; checked here with many random unit branches."""
    dim, kn, kt = dimension(d), 1.0, 0.3
    rng = np.random.default_rng(1)
    n = rng.normal(size=(200000, d))
    n /= np.linalg.norm(n, axis=1)[:, None]
    eye = np.eye(d)
    c4 = (kn - kt) * np.einsum("mi,mj,mk,ml->ijkl", n, n, n, n) / len(n) \
        + kt * np.einsum("ik,mj,ml->ijkl", eye, n, n) / len(n)
    c4 = 0.5 * (c4 + c4.transpose(1, 0, 2, 3))  # sigma is symmetric,
    c4 = 0.5 * (c4 + c4.transpose(0, 1, 3, 2))  # and only sym(alpha) strains a contact
    pairs = dim.voigt_pairs
    c = np.array([[c4[i, j, k, l] for k, l in pairs] for i, j in pairs])
    bulk, shear, _ = dim.isotropic_projection(c)
    k_voigt, g_voigt = dim.uniform_strain(1.0, 1.0, kn, kt)
    assert bulk == pytest.approx(k_voigt, rel=1e-2) and shear == pytest.approx(g_voigt, rel=1e-2)
    if d == 2:  # Eq. 21 exactly
        assert (k_voigt, g_voigt) == (kn / 4.0, kn * (1.0 + kt / kn) / 8.0)


def test_3d_packing_has_right_handed_contact_frames():
    """A packing of spheres (x of shape (N, 3)) is a 3D network: every contact frame
    (n, t_1, t_2) is orthonormal and right-handed, whatever the direction of n."""
    network = build_network(simple_cubic_lattice(3, 3, 3))
    assert network.dim.d == 3 and 3 in SUPPORTED
    rng = np.random.default_rng(4)
    branch = np.vstack([rng.normal(size=(500, 3)), np.eye(3), -np.eye(3), [[1.0, 1.0, 1.0]]])
    normal, tangent, length = network.dim.contact_frames(branch)
    frame = network.dim.frame(normal, tangent)
    np.testing.assert_allclose(frame @ frame.transpose(0, 2, 1),
                               np.broadcast_to(np.eye(3), frame.shape), atol=EPS)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=EPS)
    np.testing.assert_allclose(normal * length[:, None], branch, rtol=EPS)


def test_plane_packing_has_dimension_two():
    network = build_network(perturbed_lattice(4, 4, seed=0))
    assert network.packing.dim == network.dim.d == 2
    assert network.dim.dofs_per_node(True) == 3


def test_young_and_poisson_are_eq_20_in_2d_and_isotropic_elasticity_in_3d():
    from granfem.moduli import Moduli

    rng = np.random.default_rng(2)
    for bulk, shear in rng.random((200, 2)) * 10.0 ** rng.uniform(-5, 5, (200, 2)):
        plane = Moduli(bulk, shear, dimension(2))
        assert plane.nu == (bulk - shear) / (bulk + shear)  # Eq. 20, to the bit
        assert plane.Y == 4 * bulk * shear / (bulk + shear)
        space = Moduli(bulk, shear, dimension(3))
        assert space.nu == pytest.approx((3 * bulk - 2 * shear) / (2 * (3 * bulk + shear)),
                                         rel=EPS)
        assert space.Y == pytest.approx(9 * bulk * shear / (3 * bulk + shear), rel=EPS)
        for m in (plane, space):  # the sub-assembly's flag: nu of K, G >= 0 lies in the range
            low, high = m.dim.poisson_range
            assert low <= m.nu <= high
    assert dimension(2).poisson_range == (-1.0, 1.0) and dimension(3).poisson_range == (-1.0, 0.5)
    assert Moduli(1.0, 1e-300, dimension(3)).nu == pytest.approx(0.5)
    assert Moduli(1.0, None, dimension(2)).nu is None and Moduli(1.0, 2.0).Y is None
