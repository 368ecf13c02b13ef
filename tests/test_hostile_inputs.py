"""Hostile inputs end in one line naming the file and the field, with exit status 1, never a
traceback (issue 25, kind 10), for the scene runner, the generator and the paper command;
and the smaller ones of kind 11 (a byte-order mark, a dump with more rows than it
announces, float atom ids, where generated packings go).

Each case builds its input in a temporary folder and runs the command line as a new
process (serial: the cases spawn their own processes; the two-rank case under mpiexec).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import child_environment
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.packing.io import read_packing, write_packing
from granfem.packing.lattice import perturbed_lattice
from granfem.packing.readers import read_lammps_dump

ROOT = Path(__file__).resolve().parents[1]

MEAN_FIELD = """
[packing]
file = "{file}"
{packing}
[analysis]
methods = {methods}
{analysis}
[solver]
options = {options}
[output]
dir = "out"
"""

GENERATE_SCENE = """
[packing.generate]
n = 30
max_iterations = 1
max_relax_steps = 10
[packing]
cache_dir = "cache"
[analysis]
methods = ["mean_field"]
[output]
dir = "out"
"""


def scene_text(file="packing.h5", packing="", methods='["mean_field"]', analysis="",
               options="{}"):
    return MEAN_FIELD.format(file=file, packing=packing, methods=methods, analysis=analysis,
                             options=options)


def lattice():
    return perturbed_lattice(6, 6, seed=2)


def packing_arrays(packing):
    return {"box": packing.box, "x": packing.x, "r": packing.r,
            "contacts": packing.contacts, "shift": packing.shift}


# -- the cases: each makes its files in ``d`` and returns (command arguments, expected words)

def case_deep_toml(d):
    (d / "s.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    return ["s.toml"], ["s.toml", "'file'", "nested"]


def case_scene_is_a_character_device(d):
    return ["/dev/zero"], ["/dev/zero", "'file'", "regular"]


def case_scene_is_a_fifo(d):
    os.mkfifo(d / "s.toml")
    return ["s.toml"], ["s.toml", "'file'", "regular"]


def case_packing_is_a_character_device(d):
    (d / "zero.h5").symlink_to("/dev/zero")
    (d / "s.toml").write_text(scene_text(file="zero.h5"))
    return ["s.toml"], ["zero.h5", "'file'", "regular"]


def case_dump_is_a_character_device(d):
    (d / "zero.dump").symlink_to("/dev/zero")
    (d / "s.toml").write_text(scene_text(file="zero.dump"))
    return ["s.toml"], ["zero.dump", "'file'"]


def case_attrs_json_not_an_object_with_tile(d):
    np.savez(d / "p.npz", attrs_json=np.array("[1, 2]"), **packing_arrays(lattice()))
    (d / "s.toml").write_text(scene_text(file="p.npz", packing="tile = [2, 1]"))
    return ["s.toml"], ["p.npz", "'attrs_json'", "JSON object"]


def case_pc_type_shell(d):
    write_packing(d / "packing.h5", lattice())
    (d / "s.toml").write_text(scene_text(methods='["global"]', options='{ pc_type = "shell" }'))
    return ["s.toml"], ["pc_type", "shell", "Shell PC"]


def case_packing_scaled_by_1e300(d):
    p = lattice()
    p.x, p.r, p.box = p.x * 1e300, p.r * 1e300, p.box * 1e300
    write_packing(d / "packing.h5", p)
    (d / "s.toml").write_text(scene_text())
    return ["s.toml"], ["packing.h5", "'box'", "lengths within"]


def _tampered(d, edit):
    """A finished run's results.json, edited: the run is made in this process (what is
    tested is the second run, on the command line)."""
    from granfem.study import run

    write_packing(d / "packing.h5", lattice())
    (d / "s.toml").write_text(scene_text())
    run(scenes.load(d / "s.toml"))
    path = d / "out" / "results.json"
    data = json.loads(path.read_text())
    edit(data["records"])
    path.write_text(json.dumps(data))
    return ["s.toml"]


def case_results_record_with_a_text_ratio(d):
    def edit(records):
        records[0]["kt_over_kn"] = "abc"
    return _tampered(d, edit), ["results.json", "'records[0].kt_over_kn'"]


def case_results_record_not_a_table(d):
    def edit(records):
        records[0] = 5
    return _tampered(d, edit), ["results.json", "'records[0]'"]


def case_results_record_without_ratio(d):
    def edit(records):
        del records[0]["kt_over_kn"]
    return _tampered(d, edit), ["results.json", "'records[0].kt_over_kn'"]


GENERATE = ["-m", "granfem.generator.generate"]
NO_STATIC = ["--n", "30", "--params", '{"max_iterations": 1, "max_relax_steps": 10}']


def case_generate_no_static_state(d):
    return GENERATE + NO_STATIC + ["-o", "p.h5"], ["'max_iterations'", "static state"]


def case_generate_params_not_an_object(d):
    return GENERATE + ["--n", "30", "--params", "[1,2]", "-o", "p.h5"], ["--params",
                                                                        "JSON object"]


def case_generate_output_is_a_folder(d):
    (d / "p.h5").mkdir()
    return GENERATE + NO_STATIC + ["-o", "p.h5"], ["p.h5", "'-o'", "folder"]


def case_generate_corrupt_checkpoint(d):
    (d / "c.npz").write_bytes(b"not a checkpoint")
    return GENERATE + ["--n", "30", "--checkpoint", "c.npz", "-o", "p.h5"], [
        "c.npz", "'checkpoint'"]


def case_generate_pickled_checkpoint(d):
    np.save(d / "c.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    os.replace(d / "c.npy", d / "c.npz")
    return GENERATE + ["--n", "30", "--checkpoint", "c.npz", "-o", "p.h5"], [
        "c.npz", "'checkpoint'"]


def case_generate_a_billion_disks(d):
    return GENERATE + ["--n", str(10**9), "-o", "p.h5"], ["'n'", "fits in memory", "GB"]


PAPER = ["-m", "granfem", "paper", "--quick"]


def paper_scene(d, name="moduli_L100.toml", file="packing.h5", body=None):
    (d / "scenes").mkdir(exist_ok=True)
    write_packing(d / "packing.h5", perturbed_lattice(10, 10, seed=2))  # orders 1-4 reach
    text = body or scene_text(file=f"../{file}", methods='["global", "mean_field", '
                              '"mean_field_exact", "subassembly"]',
                              analysis="orders = [1, 2, 3, 4]")
    (d / "scenes" / name).write_text(text)
    return d / "scenes" / name


def case_paper_out_is_a_file(d):
    (d / "outfile").write_text("mine")
    paper_scene(d)
    return PAPER + ["--scenes", "scenes", "--out", "outfile"], ["outfile", "'--out'"]


def case_paper_generate_scene(d):
    paper_scene(d, body=GENERATE_SCENE)
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["moduli_L100.toml", "'packing.file'"]


def case_paper_missing_packing(d):
    paper_scene(d, file="absent.h5")
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["moduli_L100.toml", "'packing.file'",
                                                          "absent.h5"]


def case_paper_other_orders(d):
    paper_scene(d, body=scene_text(file="../packing.h5", methods='["global", "mean_field", '
                                   '"mean_field_exact", "subassembly"]',
                                   analysis="orders = [5, 6]"))
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["moduli_L100.toml",
                                                          "'analysis.orders'"]


def case_paper_other_methods(d):
    paper_scene(d, body=scene_text(file="../packing.h5"))
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["moduli_L100.toml",
                                                          "'analysis.methods'"]


def case_paper_garbage_timings(d):
    paper_scene(d)
    (d / "o").mkdir()
    (d / "o" / "timings.json").write_text("garbage{")
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["timings.json", "'file'"]


def case_paper_tampered_results(d):
    paper_scene(d)
    run_dir = d / "o" / "runs" / "moduli_L100"
    run_dir.mkdir(parents=True)
    (run_dir / "results.json").write_text(json.dumps({"metadata": {"scene_fingerprint": "x"},
                                                      "records": [{"kt_over_kn": [1]}]}))
    return PAPER + ["--scenes", "scenes", "--out", "o"], ["results.json",
                                                          "'records[0].kt_over_kn'"]


def case_paper_scenes_not_a_folder(d):
    return PAPER + ["--scenes", "nowhere", "--out", "o"], ["nowhere", "'--scenes'"]


CASES = {name[len("case_"):]: f for name, f in dict(globals()).items()
         if name.startswith("case_")}


def error_lines(text: str) -> list[str]:
    """The lines of stderr that are not the generator's progress lines."""
    return [line for line in text.splitlines() if line.strip()
            and not line.startswith("[generate")]


@pytest.mark.serial
@pytest.mark.parametrize("case", sorted(CASES))
def test_one_line_error_and_status_1(tmp_path, case):
    args, words = CASES[case](tmp_path)
    if args[0] != "-m":
        args = ["-m", "granfem"] + args
    run = subprocess.run([sys.executable, *args], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert "Traceback" not in run.stderr + run.stdout, run.stderr
    expected_status = 2 if case == "generate_params_not_an_object" else 1  # a usage error
    assert run.returncode == expected_status, run.stderr
    lines = error_lines(run.stderr)
    assert len(lines) == 1, run.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.mark.serial
def test_generate_checks_its_output_before_the_work(tmp_path):
    """-o a folder is refused before a DEM step is taken (no progress line at all)."""
    args, _ = case_generate_output_is_a_folder(tmp_path)
    run = subprocess.run([sys.executable, *args], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 1 and "[generate" not in run.stderr, run.stderr


def two_ranks(directory, text):
    (directory / "s.toml").write_text(text)
    return subprocess.run(["mpiexec", "-n", "2", sys.executable, "-m", "granfem", "s.toml"],
                          cwd=directory, env=child_environment(), capture_output=True,
                          text=True, timeout=300)


@pytest.mark.serial
@pytest.mark.parametrize("case", ["no_static_state", "huge_tile"])
def test_two_ranks_agree_on_the_error(tmp_path, case):
    """Under mpiexec -n 2 (a timeout fails a hang): a generation without a static state, and
    a tile that cannot fit, end in one line met by every rank (no MPI_Abort)."""
    if case == "huge_tile":
        write_packing(tmp_path / "packing.h5", lattice())
        text, word = scene_text(packing="tile = [1000, 1000]"), "packing.tile"
    else:
        text, word = GENERATE_SCENE, "max_iterations"
    run = two_ranks(tmp_path, text)
    assert "Traceback" not in run.stderr + run.stdout, run.stderr
    assert run.returncode == 1, run.stderr
    lines = [s for s in error_lines(run.stderr) if "granfem" in s]
    assert len(lines) == 1 and word in lines[0], run.stderr
    assert "MPI_ABORT" not in run.stderr  # met by every rank, not an abort


# -- kind 11: the smaller ones -------------------------------------------------------------

def test_scene_with_a_byte_order_mark_is_read(tmp_path):
    text = scene_text()
    (tmp_path / "plain.toml").write_text(text)
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert scenes.load(tmp_path / "bom.toml") == scenes.load(tmp_path / "plain.toml")


def write_dump(path, packing, count=None, ids=None, bom=False):
    n = packing.n_particles
    ids = [str(i + 1) for i in range(n)] if ids is None else ids
    lines = ["ITEM: TIMESTEP", "100", "ITEM: NUMBER OF ATOMS", str(n if count is None else count),
             "ITEM: BOX BOUNDS pp pp pp", f"0 {packing.box[0]!r}", f"0 {packing.box[1]!r}",
             "-0.5 0.5", "ITEM: ATOMS id x y radius"]
    lines += [f"{ids[k]} {packing.x[k, 0]!r} {packing.x[k, 1]!r} {packing.r[k]!r}"
              for k in range(n)]
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + ("\n".join(lines) + "\n").encode())
    return path


def square():
    """4 x 4 touching disks of diameter 1 in a periodic box (a contact network)."""
    g = np.arange(4) * 0.999
    x = np.array([(a, b) for b in g for a in g]) + 0.25
    from granfem.packing.io import Packing

    return Packing(np.array([3.996, 3.996]), x, np.full(16, 0.5), np.zeros((0, 2), int),
                   np.zeros((0, 2), int))


def test_lammps_dump_with_a_byte_order_mark_is_read(tmp_path):
    plain = read_lammps_dump(write_dump(tmp_path / "a.dump", square()))
    bom = read_lammps_dump(write_dump(tmp_path / "b.dump", square(), bom=True))
    np.testing.assert_array_equal(bom.x, plain.x)
    np.testing.assert_array_equal(bom.contacts, plain.contacts)


def test_lammps_dump_with_more_rows_than_announced_is_refused(tmp_path):
    path = write_dump(tmp_path / "a.dump", square(), count=10)
    with pytest.raises(InputError) as info:
        read_lammps_dump(path)
    assert "10 rows" in info.value.expected and "16" in info.value.expected


def test_lammps_float_atom_ids_are_refused(tmp_path):
    ids = [str(i + 1) for i in range(16)]
    ids[3] = "3.5"
    with pytest.raises(InputError) as info:
        read_lammps_dump(write_dump(tmp_path / "a.dump", square(), ids=ids))
    assert info.value.field == "id" and "3.5" in info.value.expected


@pytest.mark.serial
def test_the_log_names_the_generated_packings_cache_file(tmp_path, capsys):
    """A generated packing is written outside the output folder (packing.cache_dir): the log
    says where. The cache is filled beforehand (a lattice under the cache's name), so that
    no DEM runs."""
    from granfem.generator.cache import params_key
    from granfem.generator.params import resolve_params
    from granfem.study import run

    (tmp_path / "s.toml").write_text(GENERATE_SCENE)
    scene = scenes.load(tmp_path / "s.toml")
    p = resolve_params(scene["packing"]["generate"])
    cached = tmp_path / "cache" / f"packing_{p['protocol']}_N{p['n']}_{params_key(p)}.h5"
    write_packing(cached, lattice())
    run(scene)
    out = capsys.readouterr().out
    assert f"generated packing cached in {cached}" in out
    assert read_packing(cached).n_particles == lattice().n_particles


def test_h5_attributes_of_every_kind_reach_results_json(shared_tmp):
    """Kind 7: root attributes holding bytes arrays, a complex number, an empty attribute or
    a 0-d bytes array never cost the results: the run writes results.json with them."""
    from granfem.study import run

    comm = MPI.COMM_WORLD
    if comm.Get_rank() == 0:
        write_packing(shared_tmp / "packing.h5", lattice())
        with h5py.File(shared_tmp / "packing.h5", "a") as f:
            f.attrs["bytes_array"] = np.array([b"a", b"\xff"])
            f.attrs["complex"] = 1 + 2j
            f.attrs["empty"] = h5py.Empty("f8")
            f.attrs["bytes"] = np.bytes_(b"raw")
            f.attrs["complex_array"] = np.array([1j, 2.0])
        (shared_tmp / "s.toml").write_text(scene_text())
    comm.Barrier()
    run(scenes.load(shared_tmp / "s.toml"), comm=comm)
    attrs = json.loads((shared_tmp / "out" / "results.json").read_text())[
        "metadata"]["packing"]["attrs"]
    assert attrs["bytes_array"] == ["a", "\ufffd"]
    assert attrs["complex"] == [1.0, 2.0]
    assert attrs["empty"] is None
    assert attrs["bytes"] == "raw"
    assert attrs["complex_array"] == [[0.0, 1.0], [2.0, 0.0]]


def test_results_json_writes_any_metadata(tmp_path):
    """Kind 7, the writer's side: what JSON cannot hold is written as text, never a crash."""
    from granfem.output.results import write_results

    class Odd:
        def __str__(self):
            return "odd object"

    meta = {"bytes": b"\x00b", "complex": 1 + 1j, "set": {2, 1}, "object": Odd(),
            "numpy": np.complex128(1j), "array": np.array([b"x"])}
    write_results(tmp_path, [], meta, columns=("kt_over_kn",))
    saved = json.loads((tmp_path / "results.json").read_text())["metadata"]
    assert saved == {"bytes": "\x00b", "complex": "(1+1j)", "set": [1, 2],
                     "object": "odd object", "numpy": "1j", "array": ["x"]}
