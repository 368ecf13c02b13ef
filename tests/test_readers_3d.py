"""Readers of other codes' 3D packings: LAMMPS/LIGGGHTS ``dump custom`` (id type x y z
radius) with ``dump local`` contacts, and Yade's ``x y z r`` text export, on five spheres in a
periodic cube whose contacts are known by hand (two of them across the periodic boundary);
one code path with 2D (the dimension read from the file); bad files name file and field."""

import numpy as np
import pytest

from granfem.errors import InputError
from granfem.packing.readers import detect_contacts, read_any, read_lammps_dump, read_xyr

pytestmark = pytest.mark.serial  # numpy only: the one-rank pass

L = 6.0
BOX = np.array([L, L, L])
LO = np.array([-3.0, 2.0, 1.0])  # the dump's box origin: positions are read relative to it
# A, B, C, D, E (packing indices 0..4 after sorting by id); D touches nobody
X = np.array([[0.3, 1.0, 0.3],     # A
              [1.29, 1.0, 0.3],    # B: touches A along +x, overlap 0.01
              [0.3, 1.0, 5.31],    # C: touches A across the z boundary (image z - 6)
              [3.0, 4.0, 3.0],     # D: alone
              [5.31, 1.0, 0.3]])   # E: touches A across the x boundary (image x - 6)
R = np.array([0.5, 0.5, 0.5, 0.7, 0.5])
# the contacts by hand: (p, q), shift, branch l = x_q + shift L - x_p
CONTACTS = [((0, 1), (0, 0, 0), (0.99, 0.0, 0.0)),
            ((0, 2), (0, 0, -1), (0.0, 0.0, -0.99)),
            ((0, 4), (-1, 0, 0), (-0.99, 0.0, 0.0))]
ATOL = 1e-12  # the branch vectors' rounding (positions written with 17 digits, lo shifted)


def write_dump(path, x=X, r=R, ids=(5, 3, 1, 4, 2), cols=("id", "type", "x", "y", "z", "radius"),
               flags="pp pp pp", z_bounds=None, step=100):
    """A LAMMPS dump custom of the spheres, atoms in the order of ``ids`` (shuffled)."""
    ids = np.asarray(ids)
    rows = []
    lines = [f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(r)}\n",
             f"ITEM: BOX BOUNDS {flags}\n"]
    lo = LO
    lines.append(f"{lo[0]!r} {lo[0] + L!r}\n{lo[1]!r} {lo[1] + L!r}\n")
    lines.append(z_bounds if z_bounds is not None else f"{lo[2]!r} {lo[2] + L!r}\n")
    lines.append("ITEM: ATOMS " + " ".join(cols) + "\n")
    rank = np.argsort(np.argsort(ids))  # row k holds sphere rank[k]: the smallest id is A
    for k in range(len(r)):
        s = rank[k]
        vals = {"id": str(int(ids[k])), "type": "1", "radius": repr(float(r[s])),
                "x": repr(float(x[s, 0] + lo[0])), "y": repr(float(x[s, 1] + lo[1])),
                "z": repr(float(x[s, 2] + lo[2])), "vx": "0.0",
                **{f"{a}s": repr(float(x[s, k] / L)) for k, a in enumerate("xyz")}}
        rows.append(" ".join(vals[c] for c in cols) + "\n")
    path.write_text("".join(lines + rows))
    return path


def write_local(path, rows, cols, step=100):
    """A LAMMPS dump local: ``rows`` of values under ``ITEM: ENTRIES cols``."""
    text = [f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ENTRIES\n{len(rows)}\n",
            "ITEM: BOX BOUNDS pp pp pp\n", f"{LO[0]} {LO[0] + L}\n{LO[1]} {LO[1] + L}\n",
            f"{LO[2]} {LO[2] + L}\n", "ITEM: ENTRIES " + " ".join(cols) + "\n"]
    text += [" ".join(repr(v) if isinstance(v, float) else str(v) for v in row) + "\n"
             for row in rows]
    path.write_text("".join(text))
    return path


def assert_contacts(packing, expected=CONTACTS):
    """The contacts, their shifts and branch vectors are the hand-made ones."""
    assert packing.dim == 3 and packing.n_particles == len(R)
    np.testing.assert_allclose(packing.box, BOX, rtol=0, atol=ATOL)
    got = {tuple(c): (tuple(s), l) for c, s, l in
           zip(packing.contacts.tolist(), packing.shift.tolist(), packing.branch())}
    assert sorted(got) == sorted(c for c, _, _ in expected)
    for pair, shift, branch in expected:
        assert got[pair][0] == shift
        np.testing.assert_allclose(got[pair][1], branch, rtol=0, atol=ATOL)


def test_detect_contacts_in_3d_by_hand():
    contacts, shift, gap = detect_contacts(X, R, BOX, tol=0)
    assert contacts.tolist() == [[0, 1], [0, 2], [0, 4]]
    assert shift.tolist() == [[0, 0, 0], [0, 0, -1], [-1, 0, 0]]
    np.testing.assert_allclose(gap, [-0.01, -0.01, -0.01], rtol=0, atol=ATOL)


def test_lammps_3d_dump_custom_contacts_by_overlap(tmp_path):
    packing = read_any(write_dump(tmp_path / "dump.spheres"), tol=0)
    assert_contacts(packing)
    np.testing.assert_allclose(packing.x, X, rtol=0, atol=ATOL)  # sorted by id, lo removed
    np.testing.assert_array_equal(packing.r, R)


def test_lammps_3d_scaled_columns(tmp_path):
    """xs ys zs (fractions of the box, from its lo corner) and a column granfem ignores."""
    path = write_dump(tmp_path / "dump.scaled", cols=("id", "type", "xs", "ys", "zs", "vx",
                                                      "radius"))
    assert_contacts(read_lammps_dump(path, tol=0))


def test_lammps_3d_dump_local_forces(tmp_path):
    """LAMMPS: property/local patom1 patom2 beside pair/local fx fy fz; a neighbour without a
    force is not a contact; fn and the tangential vector ft from the force on id1 by id2."""
    atoms = write_dump(tmp_path / "dump.atoms")
    # ids: A = 1, B = 2, C = 3, D = 4, E = 5. Force on A by B: repulsion -0.01 x and a
    # tangential 0.002 y; on A by C (n = -z): 0.01 z and -0.003 x; on A by E (n = -x): +0.01 x
    rows = [(1, 2, -0.01, 0.002, 0.0), (3, 1, 0.0, 0.0, 0.0),  # (C, A): a neighbour, no force
            (1, 3, -0.003, 0.0, 0.01), (5, 1, -0.01, 0.0, 0.004)]
    local = write_local(tmp_path / "dump.local", rows, ["c_c[1]", "c_c[2]", "c_f[1]",
                                                        "c_f[2]", "c_f[3]"])
    packing = read_lammps_dump(atoms, contacts=local, tol=0, contact_columns={
        "fx": "c_f[1]", "fy": "c_f[2]", "fz": "c_f[3]"})
    # (5, 1) is the pair (E, A): p = E, q = A, l = A + (1, 0, 0) L - E = (0.99, 0, 0)
    expected = [((0, 1), (0, 0, 0), (0.99, 0.0, 0.0)), ((0, 2), (0, 0, -1), (0.0, 0.0, -0.99)),
                ((4, 0), (1, 0, 0), (0.99, 0.0, 0.0))]
    assert_contacts(packing, expected)
    np.testing.assert_allclose(packing.extra["fn"], [0.01, 0.01, 0.01], rtol=0, atol=1e-15)
    np.testing.assert_allclose(packing.extra["ft"], [[0.0, 0.002, 0.0], [-0.003, 0.0, 0.0],
                                                     [0.0, 0.0, 0.004]], rtol=0, atol=1e-15)
    comparison = packing.attrs["contact_comparison"]
    assert comparison["given"] == comparison["detected"] == comparison["common"] == 3


def test_liggghts_pair_gran_local(tmp_path):
    """LIGGGHTS: compute pair/gran/local id force writes id1 id2 periodic-flag fx fy fz."""
    atoms = write_dump(tmp_path / "dump.atoms", cols=("id", "type", "x", "y", "z", "vx", "radius"))
    rows = [(1, 2, 0, -0.01, 0.0, 0.0), (1, 3, 1, 0.0, 0.0, 0.01), (1, 5, 1, 0.01, 0.0, 0.0)]
    cols = [f"c_cpgl[{k}]" for k in range(1, 7)]
    packing = read_lammps_dump(atoms, contacts=write_local(tmp_path / "local", rows, cols), tol=0,
                               contact_columns={"fx": cols[3], "fy": cols[4], "fz": cols[5]})
    assert_contacts(packing)
    np.testing.assert_allclose(packing.extra["fn"], [0.01] * 3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(packing.extra["ft"], np.zeros((3, 3)), rtol=0, atol=1e-15)


def test_yade_text_export(tmp_path):
    """Yade's export.text: a '#format x_y_z_r' line, tab-separated %g values, no box (the
    user gives it); the same contacts with a tolerance above the six digits' rounding."""
    path = tmp_path / "yade.txt"
    path.write_text("#format x_y_z_r\n" + "".join(
        "\t".join(f"{v:g}" for v in (*(X[k] + np.array([L, 0.0, -L])), R[k])) + "\n"
        for k in range(len(R))))
    packing = read_any(path, box=(L, L, L), tol=1e-4)  # positions outside the box: wrapped
    assert_contacts(packing)
    assert packing.attrs["source_format"] == "x y z r text"


def test_yade_format_with_ids_and_a_box_line(tmp_path):
    """Yade's 'id_x_y_z_r_matId' format, and a '# box Lx Ly Lz' line instead of box=."""
    path = tmp_path / "spheres.txt"
    path.write_text(f"#format id_x_y_z_r_matId\n# box {L} {L} {L}\n" + "".join(
        f"{k}\t{X[k, 0]!r}\t{X[k, 1]!r}\t{X[k, 2]!r}\t{R[k]!r}\t7\n" for k in range(len(R))))
    assert_contacts(read_xyr(path, tol=0))


def test_a_2d_dump_with_a_z_column_of_zeros_stays_2d(tmp_path):
    """LAMMPS's dimension 2 writes z = 0 for every atom: the dump is read as disks."""
    x2 = np.array([[0.3, 1.0], [1.29, 1.0], [5.31, 1.0], [3.0, 4.0]])
    path = tmp_path / "dump.disks"
    x3 = np.column_stack([x2, np.zeros(len(x2))]) - np.array([0.0, 0.0, LO[2]])
    write_dump(path, x=x3, r=R[:4], ids=(1, 2, 3, 4), z_bounds="-0.5 0.5\n")
    packing = read_any(path, tol=0)
    assert packing.dim == 2 and packing.box.tolist() == [L, L]
    assert packing.contacts.tolist() == [[0, 1], [0, 2]]
    assert packing.shift.tolist() == [[0, 0], [-1, 0]]


@pytest.mark.parametrize("name, make, field, words", [
    ("z not periodic", lambda p: write_dump(p, flags="pp pp ff"), "line 5", "'pp pp pp'"),
    ("z bounds missing", lambda p: write_dump(p, z_bounds="oops\n"), "line 8", "'zlo zhi'"),
    ("x y z r with a 2-length box", None, "box", "3 lengths"),
    ("a short x y z r row", None, "line 3", "at least 4 columns"),
    ("fz not named", None, "contact_columns", "fx, fy, fz"),
])
def test_bad_3d_files_name_file_and_field(tmp_path, name, make, field, words):
    path = tmp_path / "dump.bad"
    if name.startswith("x y z r"):
        path = tmp_path / "bad.txt"
        path.write_text("x y z r\n0.3 1 0.3 0.5\n1.29 1 0.3 0.5\n")
        call = lambda: read_any(path, box=(L, L))  # noqa: E731
    elif name.startswith("a short"):
        path = tmp_path / "bad.txt"
        path.write_text("#format x_y_z_r\n0.3 1 0.3 0.5\n1.29 1 0.3\n")
        call = lambda: read_any(path, box=(L, L, L))  # noqa: E731
    elif name.startswith("fz"):
        write_dump(path)
        local = write_local(tmp_path / "local", [(1, 2, -0.01, 0.0)], ["a", "b", "fx", "fy"])
        call = lambda: read_lammps_dump(path, contacts=local,  # noqa: E731
                                        contact_columns={"fx": "fx", "fy": "fy"})
    else:
        make(path)
        call = lambda: read_any(path)  # noqa: E731
    with pytest.raises(InputError) as info:
        call()
    assert info.value.field == field and words in info.value.expected, info.value
    assert str(info.value.source).endswith(path.name if not name.startswith("fz") else "local")


def test_lammps_dump_of_the_shipped_packing_gives_its_contacts(tmp_path):
    """The shipped 2,000-sphere packing written as a LAMMPS dump (box origin moved): the
    contacts detected by overlap are the file's, with the same images and branch vectors."""
    from pathlib import Path

    from granfem.packing.io import read_packing

    shipped = Path(__file__).resolve().parents[1] / "inputs" / "packing_spheres_N2000.h5"
    pk = read_packing(shipped)
    x = pk.x + LO
    lines = [f"ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{pk.n_particles}\n"
             "ITEM: BOX BOUNDS pp pp pp\n"]
    lines += [f"{LO[a]!r} {LO[a] + pk.box[a]!r}\n" for a in range(3)]
    lines.append("ITEM: ATOMS id type x y z radius\n")
    lines += [f"{i + 1} 1 {x[i, 0]!r} {x[i, 1]!r} {x[i, 2]!r} {pk.r[i]!r}\n"
              for i in range(pk.n_particles)]
    (tmp_path / "spheres.dump").write_text("".join(lines))
    dump = read_any(tmp_path / "spheres.dump", tol=0)
    assert dump.dim == 3 and dump.contacts.tolist() == pk.contacts.tolist()
    assert dump.shift.tolist() == pk.shift.tolist()
    np.testing.assert_allclose(dump.branch(), pk.branch(), rtol=0, atol=ATOL)
    np.testing.assert_allclose(-dump.extra["gap"], pk.extra["fn"], rtol=0, atol=ATOL)  # kn = 1
