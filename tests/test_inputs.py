"""Every scene shipped in inputs/ runs (demos are tests) and gives its stored reference
moduli (tests/data/scenes_reference.json, written by scripts/update_references.py); the
50,000-disk scenes run under -m paper."""

import json
from pathlib import Path

import pytest

from granfem import scene as scenes
from granfem.study import run

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted((ROOT / "inputs").glob("*.toml"))
REFERENCE = json.loads((ROOT / "tests" / "data" / "scenes_reference.json").read_text())
KEY = ("kt_over_kn", "method", "order", "predictor", "stiffness")
# Same model, same packing: the numbers agree to round-off (1 rank against 2: ~1e-14);
# mechanisms' zero moduli are exactly zero on both sides.
RTOL = 1e-9


def marks(path):
    return [pytest.mark.paper] if "N50000" in path.read_text() else []


@pytest.mark.parametrize("path", [pytest.param(p, marks=marks(p), id=p.stem) for p in SCENES])
def test_shipped_scene_gives_its_reference_moduli(shared_tmp, path):
    assert path.stem in REFERENCE, f"no reference for {path.name}: scripts/update_references.py"
    scene = scenes.load(path)
    scene["output"]["dir"] = str(shared_tmp / path.stem)
    records = run(scene, fresh=True)
    reference = {tuple(r[k] for k in KEY): r for r in REFERENCE[path.stem]}
    assert len(records) == len(reference)
    for rec in records:
        ref = reference[tuple(rec[k] for k in KEY)]
        for name in ("K", "G"):
            assert rec[name] == pytest.approx(ref[name], rel=RTOL, abs=1e-300), (
                path.stem, tuple(rec[k] for k in KEY), name)
    assert (shared_tmp / path.stem / "results.csv").exists()
