"""Memory before the work (issue 25, kind 6): a scene is refused from its packing's header,
in well under 2 s, when it cannot fit; the shipped scenes and the 759,024-disk tiled G408
fit a 24 GB machine; a file's unannounced or unwritten arrays are never read; orders beyond
the network's reach are refused."""

import json
import time
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from granfem import memory, resources
from granfem import scene as scenes
from granfem.dimension import dimension
from granfem.errors import InputError
from granfem.model.neighbourhood import adjacency
from granfem.model.network import network_of
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import read_header, read_packing, write_packing
from granfem.packing.lattice import perturbed_lattice

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass

ROOT = Path(__file__).resolve().parents[1]
GB24 = 24 * 2**30  # a 24 GB machine (what the paper-scale runs are documented on)
SHIPPED = sorted((ROOT / "inputs" / "paper").glob("*_N50000.toml")) + sorted(
    (ROOT / "inputs").glob("*.toml"))


@pytest.fixture
def machine_24gb(monkeypatch):
    monkeypatch.setattr(memory, "machine_memory", lambda: (float(GB24), "a 24 GB test"))


def quickly(action, *args, limit=2.0, **kwargs):
    """``action(*args, **kwargs)``, asserting it took under ``limit`` seconds."""
    t0 = time.perf_counter()
    try:
        return action(*args, **kwargs)
    finally:
        assert time.perf_counter() - t0 < limit


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("ranks", [1, 2])
def test_shipped_scenes_fit_a_24_gb_machine(machine_24gb, path, ranks):
    scene = scenes.load(path)
    need = quickly(resources.check_scene, scene, ranks)
    assert need.total < GB24 / ranks


@pytest.mark.parametrize("ranks", [1, 2])
def test_tiled_4x4_g408_fits_a_24_gb_machine(machine_24gb, ranks):
    scene = scenes.load(ROOT / "inputs" / "paper" / "moduli_G408_N50000.toml")
    scene["packing"]["tile"] = [4, 4]
    # 800,000 disks in the tiled file, 759,024 of them modelled (rattlers removed)
    assert read_header(scene["packing"]["file"]).n_particles * 16 == 800_000
    need = quickly(resources.check_scene, scene, ranks)
    assert need.total < GB24 / ranks


@pytest.mark.parametrize("tile", [[300, 300], [1024, 1024], [100, 300]])
def test_a_huge_tile_is_refused_quickly(machine_24gb, tile):
    scene = scenes.load(ROOT / "inputs" / "paper" / "moduli_G408_N2000.toml")
    scene["packing"]["tile"] = tile
    with pytest.raises(InputError) as info:
        quickly(resources.check_scene, scene, 2)
    assert info.value.field == "packing.tile"
    assert "GB per rank" in info.value.expected and "the machine has 12" in info.value.expected


def test_the_estimate_matches_the_calibration_runs():
    """The constants reproduce the measured peaks (scripts/measure_memory.py, one rank) to
    15 %: the data they were fitted on, and the 32,000-disk runs they extrapolate to."""
    rows = [json.loads(s) for s in
            (ROOT / "scripts" / "results" / "memory_calibration.jsonl").read_text().splitlines()]
    cases = {"floor": (["mean_field"], []), "global": (["global"], []),
             "sub_m2": (["subassembly"], [2]), "sub_m4": (["subassembly"], [4]),
             "sub_m8": (["subassembly"], [8])}
    assert len(rows) == 15
    for row in rows:
        methods, orders = cases[row["case"]]
        need = memory.estimate(row["particles"], row["contacts"], methods, orders,
                               dofs_per_node=resources.max_dofs_per_node(2)).total
        measured = row["max_rss_kb"] * 1024.0
        assert abs(need / measured - 1) < 0.15, (row, need / 1e6)


def unwritten_h5(path: Path, **shapes):
    """A small HDF5 packing (the 36-disk lattice) plus chunked datasets of the given shapes
    that are never written: the file stays kilobytes, the arrays read as gigabytes."""
    write_packing(path, perturbed_lattice(6, 6, seed=2))
    with h5py.File(path, "a") as f:
        for name, shape in shapes.items():
            if name in f:
                del f[name]
            f.create_dataset(name, shape=shape, dtype="f8", chunks=True)
    return path


def test_an_unwritten_billion_value_dataset_is_not_read(tmp_path):
    path = unwritten_h5(tmp_path / "p.h5", huge=(10**9,))
    assert path.stat().st_size < 200_000
    packing = quickly(read_packing, path)
    assert "huge" not in packing.extra
    assert packing.attrs["unread_arrays"] == {"huge": [10**9]}


def test_a_packing_announcing_a_billion_disks_is_refused_before_reading(tmp_path):
    path = unwritten_h5(tmp_path / "p.h5", x=(10**9, 2), r=(10**9,))
    with pytest.raises(InputError) as info:
        quickly(read_packing, path)
    assert info.value.field == "file" and "fits in memory" in info.value.expected


def test_a_mismatched_huge_array_is_refused_by_its_shape(tmp_path):
    path = unwritten_h5(tmp_path / "p.h5", fn=(10**9,))
    with pytest.raises(InputError) as info:
        quickly(read_packing, path)
    assert info.value.field == "fn" and "shape" in info.value.expected


def deflated_zeros_npz(path: Path, name: str, count: int):
    """The 36-disk lattice as .npz plus ``name``: ``count`` float64 zeros, deflated (written in
    pieces, so that the test never holds them)."""
    packing = perturbed_lattice(6, 6, seed=2)
    np.savez(path, box=packing.box, x=packing.x, r=packing.r, contacts=packing.contacts,
             shift=packing.shift)
    header = {"descr": "<f8", "fortran_order": False, "shape": (count,)}
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, header)
            block = bytes(8 << 20)
            for _ in range(count * 8 // len(block)):
                f.write(block)
    return path


def test_deflated_zeros_in_an_npz_are_not_inflated(tmp_path):
    path = deflated_zeros_npz(tmp_path / "p.npz", "zeros", 100 << 20)  # 800 MB inflated
    assert path.stat().st_size < 5_000_000
    packing = quickly(read_packing, path)
    assert packing.attrs["unread_arrays"] == {"zeros": [100 << 20]}
    assert "zeros" not in packing.extra


def lattice_scene(tmp_path, orders) -> dict:
    write_packing(tmp_path / "p.h5", perturbed_lattice(20, 20, seed=1))
    (tmp_path / "s.toml").write_text(f'[packing]\nfile = "p.h5"\n[analysis]\nmethods = '
                                     f'["subassembly"]\norders = {orders}\n')
    return scenes.load(tmp_path / "s.toml")


@pytest.mark.parametrize("order", [2**63 - 1, 400, 10**6])
def test_orders_beyond_the_particle_count_are_refused_before_reading(tmp_path, order):
    scene = lattice_scene(tmp_path, [1, order])
    with pytest.raises(InputError) as info:
        quickly(resources.check_scene, scene)
    assert info.value.field == "analysis.orders" and str(order) in info.value.expected


def network_of_file(path):
    packing = read_packing(path)
    return network_of(packing, filter_contacts(packing.n_particles, packing.contacts,
                                               dimension(packing.dim)))


@pytest.mark.parametrize("order", [50, 30])
def test_orders_beyond_the_networks_reach_are_refused(tmp_path, order):
    """On the 400-disk lattice an order of 50 ran for minutes: every patch is the whole
    network from the hop eccentricity on (at most 40 hops across a 20 x 20 periodic
    lattice, whose hop diameter is 20)."""
    lattice_scene(tmp_path, [order])
    network = network_of_file(tmp_path / "p.h5")
    with pytest.raises(InputError) as info:
        quickly(resources.check_orders, network, [1, order])
    assert info.value.field == "analysis.orders" and f"[{order}]" in info.value.expected


def test_orders_within_reach_are_accepted_with_their_work(tmp_path):
    lattice_scene(tmp_path, [1])
    network = network_of_file(tmp_path / "p.h5")
    lower, upper = resources.hop_diameter_bounds(*adjacency(network.n_nodes,
                                                              network.contacts))
    assert 10 <= lower <= upper  # a 20 x 20 triangular torus: 10 hops and more across
    lines = resources.check_orders(network, [1, 4, lower])
    assert len(lines) == 3 and "m = 4: up to 52 inner particles" in lines[1]


def test_the_hop_diameter_bounds_hold_on_a_path():
    """A path of 9 nodes: diameter 8, found exactly by the double sweep."""
    contacts = np.column_stack([np.arange(8), np.arange(1, 9)])
    assert resources.hop_diameter_bounds(*adjacency(9, contacts)) == (8, 8)


def test_generating_a_billion_disks_is_refused():
    with pytest.raises(InputError) as info:
        quickly(memory.check_generation, 10**9)
    assert info.value.field == "n" and "GB" in info.value.expected


def test_a_lammps_dump_is_sized_from_its_announced_count(tmp_path, machine_24gb):
    path = tmp_path / "big.dump"
    path.write_text("ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n1000000000\nITEM: BOX BOUNDS "
                    "pp pp pp\n0 1\n0 1\n0 1\nITEM: ATOMS id x y radius\n1 0 0 0.1\n")
    (tmp_path / "s.toml").write_text('[packing]\nfile = "big.dump"\n')
    with pytest.raises(InputError) as info:
        quickly(resources.check_scene, scenes.load(tmp_path / "s.toml"))
    assert info.value.field == "packing.file" and "1,000,000,000 particles" in \
        info.value.expected


# -- 3D: the global solve's fill is a power law in the DOFs (memory.GLOBAL_FILL) -----------

def announced_packing(path: Path, n: int, m: int, d: int) -> Path:
    """A packing file announcing ``n`` particles and ``m`` contacts in dimension ``d``
    (chunked datasets never written: kilobytes on disk, its header says the sizes)."""
    with h5py.File(path, "w") as f:
        f["box"] = np.full(d, 100.0)
        f.create_dataset("x", shape=(n, d), dtype="f8", chunks=True)
        f.create_dataset("r", shape=(n,), dtype="f8", chunks=True)
        f.create_dataset("contacts", shape=(m, 2), dtype="i8", chunks=True)
        f.create_dataset("shift", shape=(m, d), dtype="i8", chunks=True)
    return path


def global_scene(tmp_path, n, m, d, kt) -> dict:
    announced_packing(tmp_path / f"p{d}.h5", n, m, d)
    (tmp_path / f"s{d}.toml").write_text(f'[packing]\nfile = "p{d}.h5"\n[contact]\n'
                                         f'kt_over_kn = [{kt}]\n[analysis]\n'
                                         'methods = ["global"]\n')
    return scenes.load(tmp_path / f"s{d}.toml")


def measured_3d_global():
    """The one-rank 3D global solves of scripts/bench_3d.py (default solver)."""
    path = ROOT / "scripts" / "results" / "bench_3d_global.jsonl"
    rows = [json.loads(s) for s in path.read_text().splitlines() if s.strip()]
    return [r for r in rows if r.get("status") == "ok" and r["ranks"] == 1
            and r["method"] == "global" and "solver" not in r and r["source"] == "fcc"]


def test_the_3d_estimate_matches_the_3d_global_runs():
    """GLOBAL_FILL reproduces the peak memory of the measured 3D global solves (kt = 0 and
    kt/kn = 0.5, 2,000-23,000 spheres) to 20 %: the 2D per-row cost is 2-8x low there."""
    rows = measured_3d_global()
    assert len(rows) >= 6 and {r["kt_over_kn"] for r in rows} == {0.0, 0.5}
    for row in rows:
        rotations = row["kt_over_kn"] > 0
        kwargs = dict(dofs_per_node=resources.max_dofs_per_node(3), dim=3,
                      global_dofs_per_node=row["dofs"] // row["particles"])
        assert kwargs["global_dofs_per_node"] == (6 if rotations else 3)
        need = memory.estimate(row["particles"], row["contacts"], ["global"], **kwargs).total
        measured = row["peak_rss_mb"] * 2**20
        assert abs(need / measured - 1) < 0.20, (row["packing"], row["kt_over_kn"],
                                                 need / 1e6, measured / 1e6)


def test_a_3d_global_solve_beyond_the_machine_is_refused_in_one_line(tmp_path, machine_24gb):
    """300,000 spheres with rotations (1.8 million DOFs) need far more than 24 GB in 3D and
    are refused from the header; the same sizes as disks (linear fill) fit."""
    n, m = 300_000, 1_300_000
    with pytest.raises(InputError) as info:
        quickly(resources.check_scene, global_scene(tmp_path, n, m, 3, 0.5))
    message = str(info.value)
    assert info.value.field == "packing.file" and "\n" not in message
    assert "300,000 particles" in message and "global solve" in message
    assert "GB per rank" in message and "the machine has 25.8 GB" in message
    need_2d = quickly(resources.check_scene, global_scene(tmp_path, n, m, 2, 0.5))
    assert need_2d.total < GB24


def test_a_3d_scene_without_rotations_counts_three_dofs_per_sphere(tmp_path, machine_24gb):
    """kt = 0 leaves the rotations out of the global system: 3 DOFs per sphere and the
    3-DOF law, against 6 and the 6-DOF law with rotations; disks keep the per-row cost."""
    n, m = 20_000, 84_000
    for kt, dofs in ((0.5, 6), (0.0, 3)):
        need = resources.check_scene(global_scene(tmp_path, n, m, 3, kt))
        coeff, exponent = memory.GLOBAL_FILL[3, dofs]
        assert need.parts["global solve"] == pytest.approx(coeff * (n * dofs) ** exponent,
                                                           rel=1e-12)
    need_2d = resources.check_scene(global_scene(tmp_path, n, m, 2, 0.5))
    assert need_2d.parts["global solve"] == pytest.approx(
        memory.GLOBAL_BYTES_PER_ROW * (n + m), rel=1e-12)
