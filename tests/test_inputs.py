"""Every scene shipped in inputs/ runs (demos are tests); paper-scale ones under -m paper."""

from pathlib import Path

import pytest

from granfem import scene as scenes
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "inputs").glob("*.toml"))


def marks(path):
    return [pytest.mark.paper] if "N50000" in path.read_text() else []


@pytest.mark.parametrize("path", [pytest.param(p, marks=marks(p), id=p.stem) for p in SCENES])
def test_shipped_scene_runs(shared_tmp, path):
    scene = scenes.load(path)
    scene["output"]["dir"] = str(shared_tmp / path.stem)
    records = run(scene, fresh=True)
    assert records
    for rec in records:
        if rec["method"] == "global":
            assert rec["K"] >= 0 and rec["G"] >= 0
    assert (shared_tmp / path.stem / "results.csv").exists()
