"""Resume: a finished row (ratio, method, order, predictor, stiffness) is reused, only the
rows a scene adds are computed, and they equal a clean run's; settings that change the
finished numbers make another scene, and so does a regenerated packing (same path, new
content). A ratio dropped from the scene is moved aside, not lost; a corrupt results file is
refused, not overwritten. Ratios are keyed and named by their exact value."""

import json

import numpy as np
import pytest
from helpers import QUICK_SCENE, write_quick_scene, write_scene
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.output import manifest
from granfem.output.folder import field_file, field_stem, ratio_label
from granfem.packing.lattice import perturbed_lattice
from granfem.study import run

SCENE = """
[packing]
file = "packing.h5"
[contact]
kt_over_kn = {ratios}
[analysis]
methods = ["global", "subassembly"]
orders = {orders}
predictors = {predictors}
stiffness = {stiffness}
[output]
dir = "{out}"
xdmf = {xdmf}
"""


def scene_text(ratios="[0.5]", orders="[1]", predictors='["stress"]', stiffness='["local"]',
               out="out", xdmf="false"):
    return SCENE.format(ratios=ratios, orders=orders, predictors=predictors,
                        stiffness=stiffness, out=out, xdmf=xdmf)


SAME = ("K", "G", "wall_s", "residual_force")


def key(r):
    return (r["kt_over_kn"], r["method"], r["order"], r["predictor"], r["stiffness"])


def test_adding_orders_predictors_and_variants_computes_only_them(shared_tmp):
    first = run(scenes.load(write_scene(shared_tmp, scene_text())), fresh=True)
    steps = [dict(orders="[1, 2]"), dict(orders="[1, 2]", predictors='["stress", "energy"]'),
             dict(orders="[1, 2]", predictors='["stress", "energy"]',
                  stiffness='["local", "average"]')]
    previous = {key(r): r for r in first}
    for step in steps:
        records = run(scenes.load(write_scene(shared_tmp, scene_text(**step))))
        for r in records:  # every finished row comes back untouched (its time too)
            if key(r) in previous:
                assert [r.get(k) for k in SAME] == [previous[key(r)].get(k) for k in SAME]
        new = [r for r in records if key(r) not in previous]
        assert new and all(r["method"] == "subassembly" for r in new)
        previous = {key(r): r for r in records}
    # the resumed folder holds what a clean run of the last scene gives
    clean = run(scenes.load(write_scene(shared_tmp, scene_text(**steps[-1], out="clean"))),
                fresh=True)
    assert sorted(map(key, clean)) == sorted(previous)
    for r in clean:
        for name in ("K", "G", "error_K", "error_G"):
            want = None if r.get(name) is None else pytest.approx(r[name], rel=1e-12)
            assert previous[key(r)].get(name) == want, (key(r), name)
    assert len(clean) == 2 + 2 * 2 * 2  # global x2; m x predictor x stiffness


@pytest.mark.parametrize("line, changed", [
    ("singular = \"pinv\"", "analysis"), ("lever_arm = \"contact_point\"", "contact"),
    ("filter = false", "packing"), ("compare_exact = true\nmethods = [\"subassembly\"]", None),
])
def test_settings_that_change_finished_rows_are_another_scene(shared_tmp, line, changed):
    text = scene_text()
    run(scenes.load(write_scene(shared_tmp, text)), fresh=True)
    section = changed or "analysis"
    text = text.replace(f"[{section}]\n", f"[{section}]\n{line}\n")
    if changed is None:  # the exact field is still computed: the same scene, fewer rows
        text = text.replace('methods = ["global", "subassembly"]\n', "")
        again = run(scenes.load(write_scene(shared_tmp, text)))
        assert {r["method"] for r in again} == {"subassembly"}
        return
    with pytest.raises(InputError) as info:
        run(scenes.load(write_scene(shared_tmp, text)))
    assert info.value.field == "output.dir" and "another scene" in info.value.expected


@pytest.mark.serial
def test_ratio_labels_are_exact_and_distinct():
    assert [ratio_label(r) for r in (0.5, 1.0, 1e-4, 0.0)] == ["0.5", "1", "0.0001", "0"]
    values = [0.5, 0.5000001, 0.1, 0.10000004, 0.1 + 1e-17, np.nextafter(0.5, 1.0), 1e-5]
    labels = [ratio_label(v) for v in values]
    assert len(set(labels)) == len(set(values))
    assert all(float(label) == v for label, v in zip(labels, values))
    stem = field_stem(0.5000001, "subassembly", ["m2", "local"])
    assert stem == "subassembly_m2_local_kt0.5000001"
    assert field_file(stem + "_contacts.h5") == {"stem": stem, "ratio": "0.5000001"}
    assert field_file("packing_kt1.h5") is None


def test_close_ratios_are_two_ratios(shared_tmp):
    """[0.1] then [0.10000004]: the second is computed, not 'already in results.json'."""
    text = scene_text(ratios="[0.1]").replace('"subassembly"', '"mean_field"')
    run(scenes.load(write_scene(shared_tmp, text)), fresh=True)
    records = run(scenes.load(write_scene(shared_tmp, text.replace("[0.1]", "[0.10000004]"))))
    assert {r["kt_over_kn"] for r in records} == {0.10000004}
    k_close = [r["K"] for r in records if r["method"] == "global"]
    both = run(scenes.load(write_scene(shared_tmp, text.replace("[0.1]", "[0.1, 0.10000004]"))))
    assert sorted({r["kt_over_kn"] for r in both}) == [0.1, 0.10000004]
    assert [r["K"] for r in both if r["method"] == "global" and r["kt_over_kn"] != 0.1] \
        == k_close


def test_close_ratios_write_their_own_fields(shared_tmp):
    """[0.5, 0.5000001] with XDMF: each ratio's fields in its own files, each its own."""
    import meshio

    text = scene_text(ratios="[0.5, 0.5000001]", xdmf="true")
    records = run(scenes.load(write_scene(shared_tmp, text)), fresh=True)
    out = shared_tmp / "out"
    for ratio in (0.5, 0.5000001):
        stems = {r["fields"] for r in records if r["kt_over_kn"] == ratio}
        assert stems == {field_stem(ratio, "global"),
                         field_stem(ratio, "subassembly", ["m1", "local"])}
    # the subassembly fluctuation depends on kt: the two files differ
    a = meshio.read(out / "subassembly_m1_local_kt0.5_particles.xdmf").point_data["u_K"]
    b = meshio.read(out / "subassembly_m1_local_kt0.5000001_particles.xdmf").point_data["u_K"]
    assert not np.array_equal(a, b)


def test_fields_of_an_unfinished_row_are_removed_and_finished_ones_kept(shared_tmp):
    path = write_scene(shared_tmp, scene_text(xdmf="true"))
    run(scenes.load(path), fresh=True)
    out = shared_tmp / "out"
    # an order that never finished: its field was claimed (listed in the run's manifest)
    # and written, and the run stopped before its rows
    stray = out / "subassembly_m2_local_kt0.5_particles.xdmf"
    if MPI.COMM_WORLD.Get_rank() == 0:
        manifest.lock(out)
        manifest.claim(out, [stray.name])
        stray.write_text("partial")
        manifest.release(out)
    MPI.COMM_WORLD.Barrier()
    run(scenes.load(path))
    assert not stray.exists()
    assert (out / "subassembly_m1_local_kt0.5_particles.xdmf").exists()
    assert (out / "global_kt0.5_contacts.h5").exists()


def test_a_deleted_results_csv_is_rebuilt_on_resume(shared_tmp):
    path = write_scene(shared_tmp, scene_text())
    run(scenes.load(path), fresh=True)
    csv = shared_tmp / "out" / "results.csv"
    text = csv.read_text()
    MPI.COMM_WORLD.Barrier()
    if MPI.COMM_WORLD.Get_rank() == 0:
        csv.unlink()
    MPI.COMM_WORLD.Barrier()
    run(scenes.load(path))  # nothing to compute
    assert csv.read_text() == text


def test_results_of_before_rows_were_keyed_resume(shared_tmp):
    """A results.json with the earlier fingerprint (the whole analysis section) and no
    ``fields`` keys resumes the same scene without recomputing."""
    from granfem.study import fingerprints, load_packing

    path = write_scene(shared_tmp, scene_text())
    first = run(scenes.load(path), fresh=True)
    scene = scenes.load(path)
    _, legacy = fingerprints(scene, load_packing(scene))
    results = shared_tmp / "out" / "results.json"
    MPI.COMM_WORLD.Barrier()
    if MPI.COMM_WORLD.Get_rank() == 0:
        data = json.loads(results.read_text())
        data["metadata"]["scene_fingerprint"] = legacy
        for r in data["records"]:
            r.pop("fields", None)
        results.write_text(json.dumps(data))
    MPI.COMM_WORLD.Barrier()
    again = run(scenes.load(path))
    assert [r["wall_s"] for r in again] == [r["wall_s"] for r in first]


def test_the_paper_command_sees_a_scene_with_a_new_order_as_unfinished(shared_tmp):
    from granfem.paper.command import finished

    path = write_scene(shared_tmp, scene_text())
    scene = scenes.load(path)
    run(scene, fresh=True)
    assert finished(shared_tmp / "out", scene)
    assert not finished(shared_tmp / "out",
                        scenes.load(write_scene(shared_tmp, scene_text(orders="[1, 2]"))))
    assert not finished(shared_tmp / "out",
                        scenes.load(write_scene(shared_tmp, scene_text(ratios="[0.5, 0.50001]"))))


# -- resume keyed on content; nothing lost -----------------------------------------------------
def test_a_regenerated_packing_does_not_resume_old_records(shared_tmp):
    path = write_quick_scene(shared_tmp)
    first = run(scenes.load(path), fresh=True)
    new = perturbed_lattice(6, 6, seed=7)
    write_quick_scene(shared_tmp, packing=new)  # same path, new content
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert info.value.field == "output.dir" and "another scene" in info.value.expected
    again = run(scenes.load(path), fresh=True)  # --fresh: the old results are moved aside
    assert again[0]["K"] != first[0]["K"]
    aside = list(shared_tmp.joinpath("out").glob("previous-*/results.json"))
    assert len(aside) == 1
    assert json.loads(aside[0].read_text())["records"][0]["K"] == first[0]["K"]


def test_resume_reuses_finished_ratios_and_keeps_dropped_ones(shared_tmp):
    path = write_quick_scene(shared_tmp, QUICK_SCENE.replace("[0.5]", "[0.5, 1.0]"))
    both = run(scenes.load(path), fresh=True)
    write_quick_scene(shared_tmp)  # the list shrinks to [0.5]: reused, 1.0 copied aside
    one = run(scenes.load(path))
    assert [r["wall_s"] for r in one] == [r["wall_s"] for r in both if r["kt_over_kn"] == 0.5]
    assert list(shared_tmp.joinpath("out").glob("previous-*/results.json"))


def test_a_corrupt_results_file_is_not_overwritten(shared_tmp):
    path = write_quick_scene(shared_tmp)
    out = shared_tmp / "out"
    if MPI.COMM_WORLD.Get_rank() == 0:
        out.mkdir(exist_ok=True)
        (out / "results.json").write_text('{"records": [')
    MPI.COMM_WORLD.Barrier()
    with pytest.raises(InputError) as info:
        run(scenes.load(path))
    assert info.value.field == "file" and "JSON" in info.value.expected
    assert (out / "results.json").read_text() == '{"records": ['
