"""Readers of other codes' packings: LAMMPS dump custom and plain x y r text."""

import json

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


@pytest.mark.serial
def test_detect_contacts_lattice():
    x, r, box = square_lattice()
    c, shift, gap = detect_contacts(x, r, box, tol=0)
    assert len(c) == 2 * len(r)  # a periodic square lattice: 4 contacts per disk
    l = x[c[:, 1]] + shift * box - x[c[:, 0]]
    assert np.allclose(np.linalg.norm(l, axis=1), 1 - 1e-3)
    assert np.all(gap < 0)


@pytest.mark.serial
def test_detect_contacts_tolerance():
    x = np.array([[1.0, 1.0], [2.0 + 1e-4, 1.0]])
    r = np.array([0.5, 0.5])
    box = np.array([10.0, 10.0])
    assert len(detect_contacts(x, r, box, tol=0)[0]) == 0
    assert len(detect_contacts(x, r, box, tol=1e-3)[0]) == 1


@pytest.mark.serial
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


@pytest.mark.serial
def test_lammps_diameter_column(tmp_path):
    x, r, box = square_lattice()
    path = tmp_path / "a.dump"
    write_dump(path, x, 2 * r, box, cols=("id", "x", "y", "diameter"))
    assert np.allclose(read_lammps_dump(path).r, r)


@pytest.mark.serial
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


@pytest.mark.serial
def test_lammps_bad_number(tmp_path):
    x, r, box = square_lattice()
    path = tmp_path / "bad.dump"
    write_dump(path, x, r, box)
    lines = path.read_text().splitlines()
    lines[12] = lines[12].replace(lines[12].split()[2], "abc", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="line 13"):
        read_lammps_dump(path)


@pytest.mark.serial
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


@pytest.mark.serial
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


@pytest.mark.serial
@pytest.mark.parametrize("count", ["0", "-5"])
def test_lammps_zero_or_negative_atom_count(tmp_path, count):
    x, r, box = square_lattice()
    path = tmp_path / "bad.dump"
    write_dump(path, x, r, box)
    path.write_text(path.read_text().replace("NUMBER OF ATOMS\n36", f"NUMBER OF ATOMS\n{count}"))
    with pytest.raises(InputError, match="positive atom count") as err:
        read_lammps_dump(path)
    assert err.value.field == "line 4"


@pytest.mark.serial
def test_lammps_binary_dump_is_refused(tmp_path):
    path = tmp_path / "dump.bin.lammpstrj"
    path.write_bytes(np.arange(64, dtype=np.int64).tobytes())
    with pytest.raises(InputError, match="binary"):
        read_any(path)
    path.write_bytes(b"ITEM: TIMESTEP\n\xff\xfe\n")
    with pytest.raises(InputError, match="UTF-8"):
        read_lammps_dump(path)


def write_local(path, pairs, force=None, step=100, box=(6.0, 6.0), lo=(-3.0, 2.0),
                cols=("index", "c_cl[1]", "c_cl[2]")):
    """A LAMMPS 'dump local' (compute property/local patom1 patom2, pair/local fx fy fz)."""
    cols = list(cols) + (["c_pf[1]", "c_pf[2]", "c_pf[3]"] if force is not None else [])
    with open(path, "w") as f:
        f.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ENTRIES\n{len(pairs)}\n")
        f.write("ITEM: BOX BOUNDS pp pp pp\n")
        f.write(f"{lo[0]} {lo[0] + box[0]}\n{lo[1]} {lo[1] + box[1]}\n-0.5 0.5\n")
        f.write("ITEM: ENTRIES " + " ".join(cols) + "\n")
        for k, (a, b) in enumerate(pairs):
            row = [str(k + 1), str(a), str(b)]
            if force is not None:
                row += [f"{force[k, 0]:.17g}", f"{force[k, 1]:.17g}", "0"]
            f.write(" ".join(row) + "\n")


@pytest.mark.serial
def test_lammps_dump_local_contacts_as_lammps_saw_them(tmp_path):
    """Contacts and forces from a dump local, by atom id, beside the per-atom dump: a square
    lattice squeezed by 1e-3 (every neighbour pair overlaps), with one pair left out of the
    local dump, one listed neighbour pair carrying no force (pair/local lists neighbours
    that do not touch: dropped) and the forces kn * overlap along the branch."""
    x, r, box = square_lattice()
    rng = np.random.default_rng(2)
    ids = rng.permutation(len(r)) + 10  # ids are not 1..N and not in order
    atoms = tmp_path / "dump.atoms"
    write_dump(atoms, x, r, box, ids=ids)
    geo, shift, gap = detect_contacts(x, r, box, tol=0)
    l = x[geo[:, 1]] + shift * box - x[geo[:, 0]]
    n = l / np.linalg.norm(l, axis=1)[:, None]
    force = (gap[:, None] * n)  # on p by q: kn * overlap, repulsive (gap < 0)
    keep = np.ones(len(geo), bool)
    keep[3] = False  # LAMMPS did not see this one
    pairs = [(ids[p], ids[q]) for p, q in geo[keep]]
    f = force[keep].copy()
    pairs.append((ids[0], ids[7]))  # a neighbour pair without force
    f = np.vstack([f, [0.0, 0.0]])
    local = tmp_path / "dump.local"
    write_local(local, pairs, f, box=box)
    packing = read_any(atoms, contacts=local, contact_columns={
        "id1": "c_cl[1]", "id2": "c_cl[2]", "fx": "c_pf[1]", "fy": "c_pf[2]"})
    assert packing.n_contacts == len(geo) - 1
    assert np.allclose(packing.extra["fn"], -gap[keep], rtol=1e-12)
    assert np.allclose(packing.extra["ft"], 0.0, atol=1e-15)
    cmp = packing.attrs["contact_comparison"]
    assert cmp["given"] == len(geo) - 1 and cmp["detected"] == len(geo)
    assert cmp["only_given"] == 0 and cmp["only_detected"] == 1
    assert cmp["gap_range_only_detected"][1] < 0  # the missing one overlaps
    # default columns: the first two after 'index' are the ids; all listed pairs are kept
    write_local(local, pairs, None, box=box)
    packing = read_lammps_dump(atoms, contacts=local)
    assert packing.n_contacts == len(geo)  # the forceless neighbour pair is a contact now
    assert packing.attrs["contact_comparison"]["only_given"] == 1
    assert packing.attrs["contact_comparison"]["gap_range_only_given"][0] > 0


@pytest.mark.serial
def test_lammps_dump_local_errors(tmp_path):
    x, r, box = square_lattice()
    atoms = tmp_path / "dump.atoms"
    write_dump(atoms, x, r, box)
    local = tmp_path / "dump.local"
    write_local(local, [(1, 2), (1, 99)], box=box)
    with pytest.raises(InputError, match="atom ids of the per-atom dump"):
        read_lammps_dump(atoms, contacts=local)
    write_local(local, [(1, 2)], box=box, step=7)
    with pytest.raises(InputError, match="timestep"):
        read_lammps_dump(atoms, contacts=local)
    write_local(local, [(1, 2)], box=box)
    with pytest.raises(InputError, match="column 'c_x'"):
        read_lammps_dump(atoms, contacts=local, contact_columns={"id1": "c_x", "id2": "c_cl[2]"})
    with pytest.raises(InputError, match="both fx and fy"):
        read_lammps_dump(atoms, contacts=local, contact_columns={"fx": "c_cl[1]"})


def test_scene_reads_contacts_from_a_dump_local(shared_tmp):
    """packing.contacts_file: the run models the contacts LAMMPS saw (one left out here),
    not those detected by overlap."""
    from mpi4py import MPI

    from granfem import scene as scenes
    from granfem.study import run

    x, r, box = square_lattice()
    geo, _, _ = detect_contacts(x, r, box, tol=0)
    if MPI.COMM_WORLD.Get_rank() == 0:
        write_dump(shared_tmp / "dump.atoms", x, r, box)
        write_local(shared_tmp / "dump.local", [(p + 1, q + 1) for p, q in geo[1:]], box=box)
        (shared_tmp / "scene.toml").write_text(
            '[packing]\nfile = "dump.atoms"\ncontacts_file = "dump.local"\nfilter = false\n'
            '[analysis]\nmethods = ["mean_field"]\n[output]\ndir = "out"\n')
    MPI.COMM_WORLD.Barrier()
    run(scenes.load(shared_tmp / "scene.toml"), fresh=True)
    meta = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"]
    assert meta["packing"]["contacts_in_file"] == len(geo) - 1
