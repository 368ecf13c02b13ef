"""Scenes built on a base scene (``base = "other.toml"``): the merge, paths relative to the
file that gives them, chains, and the refusals (cycles, missing or broken bases)."""

import os

import pytest

from granfem import scene as scenes
from granfem.errors import InputError

pytestmark = pytest.mark.serial  # scenes read, no collective code: the one-rank pass


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_the_scene_wins_key_by_key_and_tables_merge_recursively(tmp_path):
    write(tmp_path / "bases" / "study.toml", """
[packing]
file = "../packing.h5"
filter = false
[contact]
kt_over_kn = [0.1, 0.5, 1.0]
lever_arm = "contact_point"
[analysis]
methods = ["global", "subassembly"]
orders = [1, 2]
[solver]
options = { ksp_type = "cg", pc_type = "gamg" }
""")
    leaf = write(tmp_path / "scenes" / "leaf.toml", """
base = "../bases/study.toml"
[contact]
kt_over_kn = [0.5]
[solver]
options = { pc_type = "jacobi" }
[output]
dir = "out"
""")
    got = scenes.load(leaf)
    # the base's path is relative to the base, the scene's to the scene
    assert got["packing"]["file"] == os.path.abspath(tmp_path / "packing.h5")
    assert got["output"]["dir"] == os.path.abspath(tmp_path / "scenes" / "out")
    assert got["packing"]["filter"] is False and got["contact"]["lever_arm"] == "contact_point"
    assert got["contact"]["kt_over_kn"] == [0.5]  # a list is replaced whole
    assert got["analysis"]["orders"] == [1, 2]
    assert got["solver"]["options"] == {"ksp_type": "cg", "pc_type": "jacobi"}
    explicit = write(tmp_path / "scenes" / "explicit.toml", """
[packing]
file = "../packing.h5"
filter = false
[contact]
kt_over_kn = [0.5]
lever_arm = "contact_point"
[analysis]
methods = ["global", "subassembly"]
orders = [1, 2]
[solver]
options = { ksp_type = "cg", pc_type = "jacobi" }
[output]
dir = "out"
""")
    assert got == scenes.load(explicit)
    # the resolved scene has no base key and runs again as is, from anywhere
    resolved = write(tmp_path / "elsewhere" / "scene.resolved.toml", scenes.to_toml(got))
    assert "base" not in resolved.read_text()
    assert scenes.load(resolved) == got


def test_a_chain_of_bases_and_a_generate_table_merged_under_the_scene(tmp_path):
    write(tmp_path / "a" / "b" / "root.toml", """
[packing]
cache_dir = "cache"
[packing.generate]
preset = "G353"
n = 200
seed = 4
""")
    write(tmp_path / "a" / "middle.toml", 'base = "b/root.toml"\n[packing.generate]\nn = 300\n')
    leaf = write(tmp_path / "leaf.toml", 'base = "a/middle.toml"\n[packing.generate]\nseed = 5\n')
    got = scenes.load(leaf)
    assert got["packing"]["cache_dir"] == os.path.abspath(tmp_path / "a" / "b" / "cache")
    explicit = write(tmp_path / "explicit.toml", '[packing.generate]\npreset = "G353"\n'
                     'n = 300\nseed = 5\n')
    assert got["packing"]["generate"] == scenes.load(explicit)["packing"]["generate"]
    assert got["packing"]["generate"]["n"] == 300 and got["packing"]["generate"]["seed"] == 5


@pytest.mark.parametrize("files, start, cycle", [
    ({"a.toml": 'base = "a.toml"\n'}, "a.toml", ["a.toml", "a.toml"]),
    ({"a.toml": 'base = "b.toml"\n', "b.toml": 'base = "sub/c.toml"\n',
      "sub/c.toml": 'base = "../b.toml"\n'}, "a.toml", ["b.toml", "sub/c.toml", "b.toml"]),
])
def test_a_cycle_of_bases_is_refused_naming_the_files(tmp_path, files, start, cycle):
    for name, text in files.items():
        write(tmp_path / name, text)
    with pytest.raises(InputError, match="without a cycle") as info:
        scenes.load(tmp_path / start)
    assert info.value.field == "base"
    assert " -> ".join(str(tmp_path / name) for name in cycle) in str(info.value)


def test_a_missing_base_is_refused_naming_the_scene_and_the_base(tmp_path):
    leaf = write(tmp_path / "leaf.toml", 'base = "bases/nowhere.toml"\n')
    with pytest.raises(InputError) as info:
        scenes.load(leaf)
    assert info.value.source == str(leaf) and info.value.field == "base"
    assert str(tmp_path / "bases" / "nowhere.toml") in info.value.expected
    assert "does not exist" in info.value.expected


def test_a_broken_base_is_refused_naming_the_base(tmp_path):
    base = write(tmp_path / "base.toml", "[contact\nkn = 1\n")
    leaf = write(tmp_path / "leaf.toml", 'base = "base.toml"\n')
    with pytest.raises(InputError, match="valid TOML") as info:
        scenes.load(leaf)
    assert info.value.source == str(base)


@pytest.mark.parametrize("value", ['""', "3", '["a.toml"]'])
def test_a_base_that_is_not_a_file_name_is_refused(tmp_path, value):
    leaf = write(tmp_path / "leaf.toml", f"base = {value}\n")
    with pytest.raises(InputError, match="file name of a base scene") as info:
        scenes.load(leaf)
    assert info.value.field == "base"


def test_an_unknown_key_from_a_base_is_still_refused(tmp_path):
    write(tmp_path / "base.toml", "[contact]\nkn_typo = 1.0\n")
    leaf = write(tmp_path / "leaf.toml", 'base = "base.toml"\n')
    with pytest.raises(InputError, match="kn_typo"):
        scenes.load(leaf)
