"""The contact element of Eqs. 12-15 on its own (plain numpy)."""

import numpy as np
import pytest

from granfem.dimension import dimension
from granfem.model.element import element_matrices, lever_arms

PLANE = dimension(2)  # the paper's element (the tests of d = 2)
affine_relative_displacement = PLANE.affine_relative_displacement
average_element_matrix = PLANE.average_element_matrix
average_kinematics = PLANE.average_kinematics
contact_frames = PLANE.contact_frames
kinematic_matrix = PLANE.kinematic_matrix
spring_stiffness = PLANE.springs

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

EPS = 100 * np.finfo(float).eps


def element(theta, rp, rq, length, kn=1.0, kt=0.5, lever_arm="radius"):
    branch = length * np.array([[np.cos(theta), np.sin(theta)]])
    n, t, ln = contact_frames(branch)
    arm = lever_arms(np.array([rp]), np.array([rq]), ln, lever_arm)
    rot = kt > 0
    return element_matrices(kinematic_matrix(n, t, arm, rot), spring_stiffness(kn, kt, rot))[0]


def paper_element(theta, rp, rq, kn, kt):
    """Eq. 14 written out: local matrix rotated by tau(theta) of Eq. 15.

    tau maps local (n, t) components to Cartesian ones (W_cart = tau W_local), so the
    Cartesian element matrix is tau K_local tau^T."""
    k = np.array([
        [kn, 0, 0, -kn, 0, 0],
        [0, kt, rp * kt, 0, -kt, rq * kt],
        [0, rp * kt, rp * rp * kt, 0, -rp * kt, rp * rq * kt],
        [-kn, 0, 0, kn, 0, 0],
        [0, -kt, -rp * kt, 0, kt, -kt * rq],
        [0, rq * kt, rp * rq * kt, 0, -kt * rq, rq * rq * kt]])
    c, s = np.cos(theta), np.sin(theta)
    tau = np.eye(6)
    tau[:2, :2] = tau[3:5, 3:5] = [[c, -s], [s, c]]
    return tau @ k @ tau.T


@pytest.mark.parametrize("theta", [0.0, 0.3, 2.0, -2.7])
@pytest.mark.parametrize("kt", [0.0, 1e-8, 0.5, 100.0])
def test_matches_eq14_symmetric_psd_rank(theta, kt):
    rp, rq = 0.7, 1.3
    k = element(theta, rp, rq, rp + rq, kt=kt)
    if kt > 0:
        np.testing.assert_allclose(k, paper_element(theta, rp, rq, 1.0, kt), atol=EPS * 10)
    else:
        full = paper_element(theta, rp, rq, 1.0, 0.0)
        keep = [0, 1, 3, 4]
        np.testing.assert_allclose(k, full[np.ix_(keep, keep)], atol=EPS)
    np.testing.assert_array_equal(k, k.T)
    w = np.linalg.eigvalsh(k)
    assert w.min() > -EPS * np.abs(w).max()
    assert np.sum(w > 1e3 * np.finfo(float).eps * w.max()) == (2 if kt > 0 else 1)


def test_null_space():
    rp, rq, theta = 0.6, 1.1, 0.8
    k = element(theta, rp, rq, rp + rq)
    n = np.array([np.cos(theta), np.sin(theta)])
    t = np.array([-n[1], n[0]])
    length = rp + rq
    modes = {
        "translation x": [1, 0, 0, 1, 0, 0],
        "translation y": [0, 1, 0, 0, 1, 0],
        "rolling without slip": [0, 0, 1.0, 0, 0, -rp / rq],
        # rigid rotation by 1 about p's centre: q moves by e x l = |l| t
        "rigid rotation (touching)": [0, 0, 1, *(length * t), 1],
    }
    for name, mode in modes.items():
        assert np.linalg.norm(k @ mode) < EPS * 10, name


@pytest.mark.parametrize("lever_arm", ["radius", "contact_point"])
def test_rigid_rotation_of_overlapping_pair(lever_arm):
    """With radii as arms a rigid rotation theta strains the tangential spring by
    theta (|l| - R^p - R^q); with the contact-point arms it is a null mode."""
    rp, rq, kt, theta = 0.6, 1.1, 0.5, 0.3
    length = 0.9 * (rp + rq)
    k = element(theta, rp, rq, length, kt=kt, lever_arm=lever_arm)
    n = np.array([np.cos(theta), np.sin(theta)])
    t = np.array([-n[1], n[0]])
    rotation = np.array([0, 0, 1, *(length * t), 1])
    energy = 0.5 * rotation @ k @ rotation
    expected = 0.5 * kt * (length - rp - rq) ** 2 if lever_arm == "radius" else 0.0
    assert energy == pytest.approx(expected, abs=EPS)


def test_affine_relative_displacement_is_strain_times_branch():
    """Eq. 11: for a symmetric gradient and touching disks, Delta^alpha = eps l."""
    rng = np.random.default_rng(1)
    branch = rng.normal(size=(5, 2))
    n, t, length = contact_frames(branch)
    arm = np.column_stack([0.4 * length, 0.6 * length])
    eps = np.array([[0.3, -0.2], [-0.2, 0.7]])
    local = affine_relative_displacement(eps, branch, n, t, arm)
    cart = PLANE.to_cartesian(local, n, t)
    np.testing.assert_allclose(cart, branch @ eps.T, atol=EPS)
    # a rigid rotation of the whole assembly strains nothing
    spin = np.array([[0.0, -0.1], [0.1, 0.0]])
    np.testing.assert_allclose(affine_relative_displacement(spin, branch, n, t, arm), 0, atol=EPS)


def test_average_element_matrix_is_orientation_average():
    """Eq. 22: average of Eq. 14 over theta with R^p = R^q = R-bar, except that Eq. 22
    also drops the translation-rotation coupling, which averages to zero."""
    rbar, kn, kt = 0.8, 1.0, 0.3
    thetas = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    mean = np.mean([paper_element(th, rbar, rbar, kn, kt) for th in thetas], axis=0)
    np.testing.assert_allclose(average_element_matrix(kn, kt, rbar), mean, atol=1e-12)


def test_average_kinematics_give_eq_22():
    b, springs = average_kinematics(2, 1.0, 0.3, 0.7, rotations=True)
    k = element_matrices(b, springs)
    np.testing.assert_allclose(k[1], average_element_matrix(1.0, 0.3, 0.7), rtol=0, atol=1e-15)
    b, springs = average_kinematics(1, 1.0, 0.0, 0.7, rotations=False)
    keep = [0, 1, 3, 4]
    np.testing.assert_allclose(element_matrices(b, springs)[0],
                               average_element_matrix(1.0, 0.0, 0.7)[np.ix_(keep, keep)])
