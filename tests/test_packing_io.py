"""Packing files: round trips and every validation error (naming file and field)."""

import numpy as np
import pytest

from granfem.errors import InputError
from granfem.packing.io import Packing, read_packing, write_packing
from granfem.packing.lattice import triangular_lattice

pytestmark = pytest.mark.serial  # no collective code: runs in the one-rank pass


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


def test_branch_vector_uses_the_periodic_image(tmp_path):
    pk = read_packing(save_npz(tmp_path / "p.npz"))
    np.testing.assert_allclose(pk.branch(), [[1.0, 0.0], [-1.5, 0.0]])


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


def test_same_pair_through_two_images_is_two_contacts(tmp_path):
    """In a small periodic box a pair may touch through two images: both are kept."""
    path = save_npz(tmp_path / "p.npz", box=np.array([2.0, 10.0]),
                    x=np.array([[0.5, 1.0], [1.5, 1.0], [0.5, 3.0]]),
                    contacts=np.array([[0, 1], [0, 1]]), shift=np.array([[0, 0], [-1, 0]]))
    assert read_packing(path).n_contacts == 2


@pytest.mark.parametrize("content", [b"not a packing at all", b"", b"PK\x03\x04broken zip"])
def test_not_hdf5_or_npz(tmp_path, content):
    path = tmp_path / "p.h5"
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        read_packing(path)
    assert info.value.field == "file" and str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="existing"):
        read_packing(tmp_path / "nothing.h5")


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
