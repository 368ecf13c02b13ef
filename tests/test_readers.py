"""Readers of other codes' packings: LAMMPS dump custom and plain x y r text."""

import numpy as np
import pytest

from granfem.errors import InputError
from granfem.packing.readers import detect_contacts, read_any, read_lammps_dump, read_xyr


def square_lattice(n=6, d=1.0, squeeze=1e-3):
    """n x n touching disks of diameter d (slightly overlapping by ``squeeze``)."""
    g = np.arange(n) * d * (1 - squeeze)
    x = np.array([(a, b) for b in g for a in g]) + 0.25
    r = np.full(n * n, d / 2)
    box = np.array([n * d * (1 - squeeze)] * 2)
    return x, r, box


def write_dump(path, x, r, box, lo=(-3.0, 2.0), cols=("id", "type", "x", "y", "z", "radius"),
               ids=None):
    ids = np.arange(1, len(r) + 1) if ids is None else ids
    with open(path, "w") as f:
        f.write(f"ITEM: TIMESTEP\n100\nITEM: NUMBER OF ATOMS\n{len(r)}\n")
        f.write("ITEM: BOX BOUNDS pp pp pp\n")
        f.write(f"{lo[0]} {lo[0] + box[0]}\n{lo[1]} {lo[1] + box[1]}\n-0.5 0.5\n")
        f.write("ITEM: ATOMS " + " ".join(cols) + "\n")
        for k in range(len(r)):
            vals = {"id": ids[k], "type": 1, "x": x[k, 0] + lo[0], "y": x[k, 1] + lo[1], "z": 0.0,
                    "radius": r[k], "diameter": r[k]}
            f.write(" ".join(f"{vals[c]:.17g}" if c != "id" else str(int(vals[c]))
                             for c in cols) + "\n")


def test_detect_contacts_lattice():
    x, r, box = square_lattice()
    c, shift, gap = detect_contacts(x, r, box, tol=0)
    assert len(c) == 2 * len(r)  # a periodic square lattice: 4 contacts per disk
    l = x[c[:, 1]] + shift * box - x[c[:, 0]]
    assert np.allclose(np.linalg.norm(l, axis=1), 1 - 1e-3)
    assert np.all(gap < 0)


def test_detect_contacts_tolerance():
    x = np.array([[1.0, 1.0], [2.0 + 1e-4, 1.0]])
    r = np.array([0.5, 0.5])
    box = np.array([10.0, 10.0])
    assert len(detect_contacts(x, r, box, tol=0)[0]) == 0
    assert len(detect_contacts(x, r, box, tol=1e-3)[0]) == 1


def test_lammps_dump_roundtrip(tmp_path):
    x, r, box = square_lattice()
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(r))
    path = tmp_path / "dump.lammpstrj"
    # columns in a shuffled order, atoms in a shuffled order
    write_dump(path, x[perm], r[perm], box, cols=("radius", "y", "id", "x", "type"),
               ids=perm + 1)
    packing = read_any(path, tol=0)
    assert packing.n_particles == len(r)
    assert np.allclose(packing.box, box)
    assert np.allclose(packing.x, x)
    assert np.allclose(packing.r, r)
    assert packing.n_contacts == 2 * len(r)
    packing.validate()


def test_lammps_diameter_column(tmp_path):
    x, r, box = square_lattice()
    path = tmp_path / "a.dump"
    write_dump(path, x, 2 * r, box, cols=("id", "x", "y", "diameter"))
    assert np.allclose(read_lammps_dump(path).r, r)


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("radius", "mass"), "line 9"),
    (lambda s: s.replace("ITEM: BOX BOUNDS pp pp pp", "ITEM: BOX BOUNDS ff pp pp"), "line 5"),
    (lambda s: s.replace("NUMBER OF ATOMS\n36", "NUMBER OF ATOMS\n40"), "line"),
    (lambda s: s.replace("ITEM: NUMBER OF ATOMS\n36", "ITEM: NUMBER OF ATOMS\nmany"), "line 4"),
    (lambda s: "garbage\n" + s[s.index("ITEM: NUMBER"):], "line 1"),
])
def test_lammps_malformed(tmp_path, edit, field):
    x, r, box = square_lattice()
    path = tmp_path / "bad.dump"
    write_dump(path, x, r, box)
    path.write_text(edit(path.read_text()))
    with pytest.raises(InputError) as err:
        read_lammps_dump(path)
    assert str(path) in str(err.value) and field in err.value.field


def test_lammps_bad_number(tmp_path):
    x, r, box = square_lattice()
    path = tmp_path / "bad.dump"
    write_dump(path, x, r, box)
    lines = path.read_text().splitlines()
    lines[12] = lines[12].replace(lines[12].split()[2], "abc", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="line 13"):
        read_lammps_dump(path)


def test_xyr_text_and_csv(tmp_path):
    x, r, box = square_lattice()
    txt = tmp_path / "p.txt"
    np.savetxt(txt, np.column_stack([x, r]), header=f"box {box[0]} {box[1]}")
    a = read_any(txt, tol=0)
    csv = tmp_path / "p.csv"
    with open(csv, "w") as f:
        f.write("r,x,y\n")
        for k in range(len(r)):
            f.write(f"{r[k]!r},{x[k, 0]!r},{x[k, 1]!r}\n")
    b = read_any(csv, box=box, tol=0)
    for p in (a, b):
        assert p.n_contacts == 2 * len(r)
        assert np.allclose(p.x, x) and np.allclose(p.r, r)


def test_xyr_errors(tmp_path):
    path = tmp_path / "p.txt"
    path.write_text("1 1 0.5\n2 2\n")
    with pytest.raises(InputError, match="line 2"):
        read_xyr(path, box=(10, 10))
    path.write_text("1 1 0.5\n")
    with pytest.raises(InputError, match="box"):
        read_xyr(path)
    path.write_text("1 1 -0.5\n")
    with pytest.raises(InputError, match="radius"):
        read_xyr(path, box=(10, 10))
    with pytest.raises(InputError, match="extension"):
        read_any(tmp_path / "p.xyz")
