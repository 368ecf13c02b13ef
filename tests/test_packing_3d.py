"""3D packings as data: the .h5/.npz format with (N, 3) arrays (round trips, every shape
error naming file and field), tiling in d dimensions (contact counts and branch vectors
invariant; the 2D numbering unchanged), the energy-minimised frictionless packings of
granfem.generator.minimise (forces balanced to the stated residual, the pressure at its
target, jammed: coordination above 2d over the non-rattlers), and the shipped 2,000-sphere
packing."""

from pathlib import Path

import numpy as np
import pytest

from granfem import scene as scenes
from granfem.dimension import dimension
from granfem.errors import InputError
from granfem.generator.minimise import MinimiseParams, make_packing, non_rattlers
from granfem.model.equilibrium import residual
from granfem.packing.io import Packing, read_packing, write_packing
from granfem.packing.lattice import fcc_lattice, perturbed_cubic_lattice, perturbed_lattice
from granfem.packing.readers import detect_contacts
from granfem.packing.tiling import tile
from granfem.study import run

serial = pytest.mark.serial  # numpy, scipy, h5py: the one-rank pass (all but the XDMF run)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "inputs" / "packing_spheres_N2000.h5"
EPS = 100 * np.finfo(float).eps


def spheres_with_forces(seed=4) -> Packing:
    """A perturbed FCC network with normal forces and tangential vectors (perpendicular to
    each contact's normal), all arrays (N, 3)."""
    pk = perturbed_cubic_lattice("face-centred cubic", 2, seed=seed)
    rng = np.random.default_rng(seed)
    n = pk.branch() / np.linalg.norm(pk.branch(), axis=1)[:, None]
    raw = rng.normal(size=(pk.n_contacts, 3))
    pk.extra["fn"] = rng.uniform(0.1, 1.0, pk.n_contacts)
    pk.extra["ft"] = raw - np.einsum("mi,mi->m", raw, n)[:, None] * n
    pk.attrs.update({"pressure": 1e-4, "protocol": {"d": 3}})
    return pk.validate()


@serial
def test_round_trip_hdf5_and_npz_in_3d(tmp_path):
    pk = spheres_with_forces()
    assert pk.dim == 3 and pk.x.shape[1] == pk.shift.shape[1] == pk.extra["ft"].shape[1] == 3
    back = read_packing(write_packing(tmp_path / "p.h5", pk))
    for name in ("box", "x", "r", "contacts", "shift"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pk, name))
    for name in ("fn", "ft"):
        np.testing.assert_array_equal(back.extra[name], pk.extra[name])
    np.testing.assert_array_equal(back.branch(), pk.branch())
    assert back.attrs["protocol"] == {"d": 3} and back.attrs["pressure"] == 1e-4
    np.savez(tmp_path / "p.npz", box=pk.box, x=pk.x, r=pk.r, contacts=pk.contacts,
             shift=pk.shift, fn=pk.extra["fn"], ft=pk.extra["ft"])
    npz = read_packing(tmp_path / "p.npz")
    np.testing.assert_array_equal(npz.branch(), pk.branch())
    np.testing.assert_array_equal(npz.extra["ft"], pk.extra["ft"])


def bad(pk, **change) -> dict:
    a = {"box": pk.box, "x": pk.x, "r": pk.r, "contacts": pk.contacts, "shift": pk.shift,
         "fn": pk.extra["fn"], "ft": pk.extra["ft"]}
    a.update(change)
    return a


SPHERES = spheres_with_forces()
DISKS = perturbed_lattice(4, 4, seed=1)


@serial
@pytest.mark.parametrize("change, field, words", [
    ({"box": SPHERES.box[:2]}, "box", "(d,) with d = x.shape[1] = 3"),  # x (N, 3), box (2,)
    ({"shift": SPHERES.shift[:, :2]}, "shift", "(M, d)"),
    ({"ft": np.zeros(SPHERES.n_contacts)}, "ft", "(M, d)"),            # a 2D ft in 3D
    ({"ft": np.zeros((SPHERES.n_contacts, 2))}, "ft", "(M, d)"),
    ({"fn": np.zeros((SPHERES.n_contacts, 3))}, "fn", "(M,)"),
    ({"x": np.ones((SPHERES.n_particles, 4)), "box": np.ones(4)}, "x", "d in"),
], ids=["box2-x3", "shift2", "ft-scalar", "ft-2", "fn-vector", "d4"])
def test_3d_shape_errors_name_file_and_field(tmp_path, change, field, words):
    path = tmp_path / "bad.npz"
    np.savez(path, **bad(SPHERES, **change))
    with pytest.raises(InputError) as info:
        read_packing(path)
    assert info.value.field == field and words in info.value.expected, info.value
    assert info.value.source.endswith("bad.npz")


@serial
def test_tangential_vectors_must_be_tangential(tmp_path):
    n = SPHERES.branch()[0] / np.linalg.norm(SPHERES.branch()[0])
    ft = SPHERES.extra["ft"].copy()
    ft[0] += 1e-3 * n  # a normal part of 1e-3 beside forces of order 1
    np.savez(tmp_path / "normal.npz", **bad(SPHERES, ft=ft))
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "normal.npz")
    assert info.value.field == "ft" and "contacts [0]" in info.value.expected
    ft[0] -= (1e-3 - 1e-9) * n  # 1e-9: rounding, within the tolerance
    np.savez(tmp_path / "fine.npz", **bad(SPHERES, ft=ft))
    assert read_packing(tmp_path / "fine.npz").n_contacts == SPHERES.n_contacts


@serial
def test_a_2d_file_keeps_its_scalar_ft(tmp_path):
    """2D files are read as before: ft (M,), and a vector ft in 2D is refused."""
    m = DISKS.n_contacts
    base = {"box": DISKS.box, "x": DISKS.x, "r": DISKS.r, "contacts": DISKS.contacts,
            "shift": DISKS.shift, "fn": np.ones(m)}
    np.savez(tmp_path / "ok.npz", **base, ft=np.linspace(-1, 1, m))
    np.testing.assert_array_equal(read_packing(tmp_path / "ok.npz").extra["ft"],
                                  np.linspace(-1, 1, m))
    np.savez(tmp_path / "bad.npz", **base, ft=np.zeros((m, 2)))
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "bad.npz")
    assert info.value.field == "ft" and "(M,)" in info.value.expected


@serial
@pytest.mark.parametrize("counts", [(2, 1, 3), (2,)], ids=["2x1x3", "2x2x2"])
def test_tiling_in_3d_keeps_contacts_and_branch_vectors(counts):
    base = spheres_with_forces()
    tiled = tile(base, counts)
    k = counts * 3 if len(counts) == 1 else counts
    copies = int(np.prod(k))
    assert tiled.attrs["tiled"] == list(k)
    assert (tiled.n_particles, tiled.n_contacts) == (copies * base.n_particles,
                                                    copies * base.n_contacts)
    np.testing.assert_array_equal(tiled.box, base.box * np.array(k))
    tiled.validate()  # valid by construction
    # every copy holds the original contacts with the same branch vectors and forces
    reach = EPS * np.max(tiled.box)
    branch = tiled.branch().reshape(copies, base.n_contacts, 3)
    np.testing.assert_allclose(branch, np.broadcast_to(base.branch(), branch.shape), rtol=0,
                               atol=reach)
    np.testing.assert_array_equal(tiled.extra["ft"].reshape(copies, -1, 3)[-1],
                                  base.extra["ft"])
    # and per particle the same coordination
    counts_base = np.bincount(base.contacts.ravel(), minlength=base.n_particles)
    counts_tiled = np.bincount(tiled.contacts.ravel(), minlength=tiled.n_particles)
    np.testing.assert_array_equal(counts_tiled, np.tile(counts_base, copies))


@serial
def test_tiling_counts_per_axis_and_the_2d_key():
    with pytest.raises(InputError) as info:
        tile(spheres_with_forces(), 2, 2)  # two counts for a 3D packing
    assert info.value.field == "packing.tile" and "3 copy counts" in info.value.expected
    # 2D: copy (i, j) of particle p is (i ky + j) N + p at x + (i Lx, j Ly), as always
    kx, ky = 2, 3
    tiled = tile(DISKS, kx, ky)
    assert tile(DISKS, (kx, ky)).x.tolist() == tiled.x.tolist()
    n = DISKS.n_particles
    for i in range(kx):
        for j in range(ky):
            block = slice((i * ky + j) * n, (i * ky + j + 1) * n)
            np.testing.assert_array_equal(tiled.x[block], DISKS.x + np.array([i, j]) * DISKS.box)
    assert tiled.n_contacts == kx * ky * DISKS.n_contacts


# -- the minimiser ---------------------------------------------------------------------------

PARAMS = MinimiseParams(n=96, dim=3, seed=3, pressure=1e-3, pressure_rtol=0.05,
                        residual_tol=1e-9)


@pytest.fixture(scope="module")
def minimised():
    return make_packing(PARAMS)


def resultants(pk):
    """Resultant force on every particle from the stored normal forces (frictionless)."""
    n = pk.branch() / np.linalg.norm(pk.branch(), axis=1)[:, None]
    f = -pk.extra["fn"][:, None] * n  # on p by q: repulsive, along -n
    out = np.zeros_like(pk.x)
    np.add.at(out, pk.contacts[:, 0], f)
    np.add.at(out, pk.contacts[:, 1], -f)
    return out


@serial
def test_minimised_forces_are_balanced_to_the_stated_residual(minimised):
    pk = minimised
    force_ratio, _ = residual(resultants(pk), None, pk.extra["fn"], pk.r.mean())
    assert force_ratio <= PARAMS.residual_tol
    np.testing.assert_allclose(force_ratio, pk.attrs["residual_force"], rtol=1e-6, atol=1e-14)
    np.testing.assert_array_equal(pk.extra["ft"], np.zeros((pk.n_contacts, 3)))


@serial
def test_minimised_contacts_are_the_overlapping_pairs(minimised):
    pk = minimised
    p, q = pk.contacts.T
    overlap = pk.r[p] + pk.r[q] - np.linalg.norm(pk.branch(), axis=1)
    assert np.all(overlap > 0)
    np.testing.assert_allclose(pk.extra["fn"], overlap, rtol=0, atol=EPS)  # kn = 1
    found, shift, _ = detect_contacts(pk.x, pk.r, pk.box, tol=0)
    assert found.tolist() == pk.contacts.tolist() and shift.tolist() == pk.shift.tolist()


@serial
def test_minimised_pressure_and_fraction(minimised):
    pk = minimised
    volume = float(np.prod(pk.box))
    p = np.sum(pk.extra["fn"] * np.linalg.norm(pk.branch(), axis=1)) / (3 * volume)
    np.testing.assert_allclose(p, pk.attrs["pressure"], rtol=1e-12)
    assert abs(p / PARAMS.pressure - 1) <= PARAMS.pressure_rtol
    phi = np.sum(4.0 / 3.0 * np.pi * pk.r**3) / volume
    np.testing.assert_allclose(phi, pk.attrs["solid_fraction"], rtol=1e-12)
    assert 0.60 < phi < 0.70  # near random close packing of polydisperse spheres
    cv = pk.r.std() / pk.r.mean()
    assert abs(cv - 0.25) < 0.06  # lognormal, std/mean 0.25 (96 samples)


@serial
def test_minimised_packing_is_jammed(minimised):
    """Coordination over the non-rattlers above 2d = 6 (frictionless spheres jammed above
    isostaticity at P > 0), counted here independently."""
    pk = minimised
    keep = np.ones(pk.n_particles, bool)
    while True:  # remove particles with fewer than d + 1 = 4 contacts, to a fixed point
        live = keep[pk.contacts].all(axis=1)
        few = keep & (np.bincount(pk.contacts[live].ravel(), minlength=pk.n_particles) < 4)
        if not few.any():
            break
        keep &= ~few
    z = 2 * keep[pk.contacts].all(axis=1).sum() / keep.sum()
    np.testing.assert_allclose(z, pk.attrs["coordination_non_rattlers"], rtol=1e-12)
    assert z > 6.0
    assert non_rattlers(pk.n_particles, pk.contacts, 3).tolist() == keep.tolist()


@serial
def test_minimiser_in_2d():
    """The same code in the plane: jammed disks, coordination above 2d = 4."""
    pk = make_packing(MinimiseParams(n=64, dim=2, seed=2, pressure=1e-3))
    assert pk.dim == 2 and pk.extra["ft"].shape == (pk.n_contacts,)
    assert abs(pk.attrs["pressure"] / 1e-3 - 1) <= 0.05 and pk.attrs["residual_force"] <= 1e-9
    assert pk.attrs["coordination_non_rattlers"] > 4.0
    assert 0.80 < pk.attrs["solid_fraction"] < 0.88


# -- the shipped packing ---------------------------------------------------------------------

@serial
@pytest.mark.skipif(not SHIPPED.exists(), reason="inputs/packing_spheres_N2000.h5 not made")
def test_shipped_sphere_packing():
    pk = read_packing(SHIPPED)
    a = pk.attrs
    assert pk.dim == 3 and pk.n_particles == 2000 and a["params"]["seed"] == 1
    force_ratio, _ = residual(resultants(pk), None, pk.extra["fn"], pk.r.mean())
    assert force_ratio <= a["params"]["residual_tol"]
    assert abs(a["pressure"] / 1e-4 - 1) <= 0.05
    assert a["coordination_non_rattlers"] > 6.0
    ball = dimension(3).ball_measure(pk.r).sum() / np.prod(pk.box)
    np.testing.assert_allclose(ball, a["solid_fraction"], rtol=1e-12)
    found, shift, _ = detect_contacts(pk.x, pk.r, pk.box, tol=0)  # the overlapping pairs
    assert found.tolist() == pk.contacts.tolist() and shift.tolist() == pk.shift.tolist()


# -- XDMF in 3D --------------------------------------------------------------------------------

XDMF_SCENE = """
[packing]
file = "packing.h5"
[contact]
kn = 2.0
kt_over_kn = [0.5]
[analysis]
methods = ["global"]
[output]
dir = "out"
xdmf = true
"""


def test_xdmf_fields_of_spheres(shared_tmp):
    """ParaView's fields of an FCC crystal (every sphere a centre of symmetry: the exact
    fluctuation is zero, the forces the affine ones): points (N, 3) with radius, u and omega
    vectors (N, 3), one line per contact drawn to the periodic image, fn and the tangential
    force vector ft (M, 3) = kt (alpha l - (n . alpha l) n) under the G loading."""
    import meshio
    from helpers import write_scene

    pk = fcc_lattice(2, 2, 2)
    run(scenes.load(write_scene(shared_tmp, XDMF_SCENE, packing=pk)), fresh=True)
    parts = meshio.read(shared_tmp / "out" / "global_kt0.5_particles.xdmf")
    lines = meshio.read(shared_tmp / "out" / "global_kt0.5_contacts.xdmf")
    assert parts.points.shape == (pk.n_particles, 3)
    np.testing.assert_allclose(parts.point_data["radius"], 0.5, rtol=1e-15)
    for name in ("u_K", "u_G", "omega_K", "omega_G"):
        assert parts.point_data[name].shape == (pk.n_particles, 3)
        assert np.abs(parts.point_data[name]).max() < 1e-12
    ends = lines.points[lines.cells[0].data]
    assert len(ends) == pk.n_contacts and lines.point_data["image"].sum() > 0
    branch = ends[:, 1] - ends[:, 0]
    np.testing.assert_allclose(np.linalg.norm(branch, axis=1), 1.0, rtol=1e-12)  # no crossing
    n = branch / np.linalg.norm(branch, axis=1)[:, None]
    alpha = dimension(3).loadings["G"]
    stretch = branch @ alpha.T
    along = np.einsum("mi,mi->m", n, stretch)
    np.testing.assert_allclose(lines.cell_data["fn_G"][0], 2.0 * along, rtol=0, atol=1e-12)
    ft = lines.cell_data["ft_G"][0]
    assert ft.shape == (pk.n_contacts, 3)
    np.testing.assert_allclose(ft, 1.0 * (stretch - along[:, None] * n), rtol=0, atol=1e-12)
    assert np.abs(ft).max() > 0.1  # the shear loads the tangential springs


# -- scene keys for 3D inputs ------------------------------------------------------------------

def test_scene_box_and_tile_per_axis(shared_tmp):
    """A Yade 'x y z r' file needs packing.box with three lengths; packing.tile takes one
    count per axis of the packing (a 2-count tile of a 3D packing names packing.tile)."""
    from mpi4py import MPI

    from granfem.study import load_packing

    lattice = fcc_lattice(2, 2, 2)
    if MPI.COMM_WORLD.Get_rank() == 0:
        (shared_tmp / "spheres.txt").write_text("#format x_y_z_r\n" + "".join(
            f"{x!r}\t{y!r}\t{z!r}\t{r!r}\n" for (x, y, z), r in zip(lattice.x, lattice.r)))
        for name, tile_counts in (("good", "[1, 2, 1]"), ("bad", "[2, 2]")):
            (shared_tmp / f"{name}.toml").write_text(
                f'[packing]\nfile = "spheres.txt"\nbox = {lattice.box.tolist()}\n'
                f'tile = {tile_counts}\n[analysis]\nmethods = ["mean_field"]\n'
                f'[output]\ndir = "out_{name}"\n')
    MPI.COMM_WORLD.Barrier()
    pk = load_packing(scenes.load(shared_tmp / "good.toml"))
    assert pk.dim == 3 and pk.n_particles == 2 * lattice.n_particles
    assert pk.n_contacts == 2 * lattice.n_contacts  # 12 touching neighbours per sphere / 2
    np.testing.assert_allclose(pk.box, lattice.box * [1, 2, 1], rtol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(pk.branch(), axis=1), 1.0, rtol=1e-12)
    with pytest.raises(InputError) as info:
        load_packing(scenes.load(shared_tmp / "bad.toml"))
    assert info.value.field == "packing.tile" and "3 copy counts" in info.value.expected
