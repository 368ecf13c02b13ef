"""Packing files: round trips and every validation error (naming file and field):
malformed arrays, coincident or oversized disks, many bad indices listed briefly, corrupt
files, a network left without contacts, and a symlinked packing judged by its own name."""

import os

import h5py
import numpy as np
import pytest
from helpers import QUICK_SCENE, write_quick_scene
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.packing.io import Packing, read_packing, write_packing
from granfem.packing.lattice import perturbed_lattice, triangular_lattice
from granfem.study import run

serial = pytest.mark.serial  # no collective code: runs in the one-rank pass


def arrays(**change):
    """A valid 3-disk packing as a dict of arrays, with ``change`` applied."""
    a = {"box": np.array([10.0, 10.0]), "x": np.array([[1.0, 1.0], [2.0, 1.0], [9.5, 1.0]]),
         "r": np.array([0.5, 0.5, 0.5]), "contacts": np.array([[0, 1], [0, 2]]),
         "shift": np.array([[0, 0], [-1, 0]])}
    a.update(change)
    return {k: v for k, v in a.items() if v is not None}


def save_npz(path, **change):
    np.savez(path, **arrays(**change))
    return path


@serial
def test_round_trip_hdf5_and_npz(tmp_path):
    pk = triangular_lattice(4, 4)
    pk.extra["fn"] = np.linspace(1, 2, pk.n_contacts)
    pk.attrs.update({"pressure": 1e-4, "protocol": {"steps": [1, 2]}})
    back = read_packing(write_packing(tmp_path / "p.h5", pk))
    for name in ("box", "x", "r", "contacts", "shift"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pk, name))
    np.testing.assert_array_equal(back.extra["fn"], pk.extra["fn"])
    assert back.attrs["protocol"] == {"steps": [1, 2]} and back.attrs["pressure"] == 1e-4
    np.savez(tmp_path / "p.npz", box=pk.box, x=pk.x, r=pk.r, contacts=pk.contacts, shift=pk.shift)
    assert read_packing(tmp_path / "p.npz").n_contacts == pk.n_contacts


@serial
def test_branch_vector_uses_the_periodic_image(tmp_path):
    pk = read_packing(save_npz(tmp_path / "p.npz"))
    np.testing.assert_allclose(pk.branch(), [[1.0, 0.0], [-1.5, 0.0]])


@serial
@pytest.mark.parametrize("change, field, words", [
    ({"x": None}, "x", "required array"),
    ({"x": np.ones(3)}, "x", "shape (N, d)"),
    ({"x": np.ones((3, 3))}, "box", "d = x.shape[1]"),  # d = 3 centres in a 2D box
    ({"r": np.ones(2)}, "r", "shape"),
    ({"box": np.array([1.0, 2.0, 3.0])}, "box", "shape"),
    ({"shift": np.zeros((1, 2), int)}, "shift", "shape"),
    ({"contacts": np.array([[0, 1, 2], [0, 2, 1]])}, "contacts", "shape"),
    ({"x": np.array([[1.0, np.nan], [2, 1], [9.5, 1]])}, "x", "finite"),
    ({"r": np.array([0.5, 0.0, 0.5])}, "r", "> 0"),
    ({"r": np.array([0.5, -1.0, 0.5])}, "r", "> 0"),
    ({"box": np.array([10.0, 0.0])}, "box", "> 0"),
    ({"box": np.array([10.0, np.inf])}, "box", "finite"),
    ({"contacts": np.array([[0, 1], [0, 3]])}, "contacts", "indices in [0, 3)"),
    ({"contacts": np.array([[0, 1], [-1, 2]])}, "contacts", "indices"),
    ({"contacts": np.array([[0, 1], [2, 2]])}, "contacts", "self-contacts"),
    ({"contacts": np.array([[0, 1], [0, 1]]), "shift": np.zeros((2, 2), int)}, "contacts",
     "each contact once"),
    ({"contacts": np.array([[0, 2], [2, 0]]), "shift": np.array([[-1, 0], [1, 0]])}, "contacts",
     "each contact once"),
    ({"contacts": np.array([[0, 1], [0, 2]]), "shift": np.array([[0, 0], [0, 0]])}, "shift",
     "no longer than 1.5"),
    ({"x": np.array([[1.0, 1.0], [1.0, 1.0], [9.5, 1.0]])}, "x", "distinct disk centres"),
    ({"contacts": np.array([[0.5, 1], [0, 2]])}, "contacts", "integer"),
    ({"fn": np.ones(3)}, "fn", "shape"),
    ({"ft": np.array([1.0, np.nan])}, "ft", "finite"),
])
def test_bad_arrays_are_named(tmp_path, change, field, words):
    path = save_npz(tmp_path / "bad.npz", **change)
    with pytest.raises(InputError) as info:
        read_packing(path)
    assert info.value.field == field and words in info.value.expected
    assert str(path) in str(info.value)


@serial
def test_same_pair_through_two_images_is_two_contacts(tmp_path):
    """In a small periodic box a pair may touch through two images: both are kept."""
    path = save_npz(tmp_path / "p.npz", box=np.array([2.0, 10.0]),
                    x=np.array([[0.5, 1.0], [1.5, 1.0], [0.5, 3.0]]),
                    contacts=np.array([[0, 1], [0, 1]]), shift=np.array([[0, 0], [-1, 0]]))
    assert read_packing(path).n_contacts == 2


@serial
@pytest.mark.parametrize("content", [b"not a packing at all", b"", b"PK\x03\x04broken zip"])
def test_not_hdf5_or_npz(tmp_path, content):
    path = tmp_path / "p.h5"
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        read_packing(path)
    assert info.value.field == "file" and str(path) in str(info.value)


@serial
def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="existing"):
        read_packing(tmp_path / "nothing.h5")


@serial
def test_write_is_atomic(tmp_path, monkeypatch):
    """A failure while writing leaves the previous file intact and no temporary behind."""
    path = write_packing(tmp_path / "p.h5", triangular_lattice(4, 4))
    before = path.read_bytes()
    bad = Packing(box=np.ones(2), x=np.zeros((1, 2)), r=np.ones(1), contacts=np.zeros((0, 2), int),
                  shift=np.zeros((0, 2), int), attrs={"unstorable": object()})
    with pytest.raises(TypeError):
        write_packing(path, bad)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.h5"]


@serial
def test_coincident_and_oversized_disks_are_refused(tmp_path):
    pk = perturbed_lattice(4, 4, seed=1)
    x = pk.x.copy()
    x[5] = x[9]
    pk.x = x
    with pytest.raises(InputError) as info:
        pk.validate()
    assert info.value.field == "x" and "coincide" in info.value.expected
    pk = perturbed_lattice(4, 4, seed=1)
    r = pk.r.copy()
    r[3] = 1e6 * r[3]
    pk.r = r
    with pytest.raises(InputError) as info:
        pk.validate()
    assert info.value.field == "r" and "narrower than the box" in info.value.expected


@serial
def test_many_bad_indices_are_listed_briefly(tmp_path):
    pk = perturbed_lattice(4, 4, seed=1)
    contacts = np.repeat(pk.contacts[:1], 100_000, axis=0)
    shift = np.repeat(pk.shift[:1], 100_000, axis=0)
    bad = dict(box=pk.box, x=pk.x, r=pk.r, contacts=contacts, shift=shift)
    np.savez(tmp_path / "dup.npz", **bad)
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "dup.npz")
    assert "100000 in all" in str(info.value) and len(str(info.value)) < 400


@serial
def test_corrupt_files_give_one_line_errors(tmp_path):
    good = tmp_path / "good.h5"
    write_packing(good, perturbed_lattice(4, 4, seed=1))
    data = good.read_bytes()
    (tmp_path / "truncated.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as info:
        read_packing(tmp_path / "truncated.h5")
    assert info.value.field == "file" and "HDF5" in info.value.expected
    with h5py.File(good, "a") as h5:
        h5.attrs["params.json"] = "{not json"
    with pytest.raises(InputError) as info:
        read_packing(good)
    assert info.value.field == "params.json"
    folder = tmp_path / "scene_dir.toml"
    folder.mkdir()
    with pytest.raises(InputError, match="directory"):
        scenes.load(folder)
    latin = tmp_path / "latin.toml"
    latin.write_bytes("[packing]\nfile = 'caf\xe9.h5'\n".encode("latin-1"))
    with pytest.raises(InputError, match="UTF-8"):
        scenes.load(latin)

# -- whole runs (collective code: run on 1 and 2 ranks) -------------------------------------
def test_a_network_without_contacts_is_an_input_error(shared_tmp):
    pk = perturbed_lattice(4, 4, seed=1)
    pk.contacts, pk.shift = pk.contacts[:1], pk.shift[:1]  # one contact: filtered away
    path = write_quick_scene(shared_tmp, packing=pk)
    with pytest.raises(InputError) as info:
        run(scenes.load(path), fresh=True)
    assert info.value.field == "contacts" and "none left" in info.value.expected


def test_a_symlinked_packing_is_judged_by_its_own_name(shared_tmp):
    path = write_quick_scene(shared_tmp, QUICK_SCENE.replace("packing.h5", "link.h5"))
    if MPI.COMM_WORLD.Get_rank() == 0:
        os.replace(shared_tmp / "packing.h5", shared_tmp / "data.bin")
        os.symlink(shared_tmp / "data.bin", shared_tmp / "link.h5")
    MPI.COMM_WORLD.Barrier()
    scene = scenes.load(path)
    assert scene["packing"]["file"].endswith("link.h5")
    assert run(scene, fresh=True)
