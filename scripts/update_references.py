#!/usr/bin/env python
"""Regenerate the stored reference moduli of the scenes shipped in inputs/.

    .venv/bin/python scripts/update_references.py            # the small scenes
    .venv/bin/python scripts/update_references.py --paper    # and the 50,000-disk ones

tests/test_inputs.py runs every scene and compares each record's K and G with these
values. Run this only after a deliberate change of a packing or of the model, and say why
in the commit message: the references are regression data.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import petsc4py

petsc4py.init(sys.argv[:1])

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granfem import scene as scenes  # noqa: E402
from granfem.study import run  # noqa: E402

REFERENCE = ROOT / "tests" / "data" / "scenes_reference.json"
KEY = ("kt_over_kn", "method", "order", "predictor", "stiffness")


def is_paper(path: Path) -> bool:
    return "N50000" in path.read_text()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paper", action="store_true", help="also the 50,000-disk scenes")
    args = ap.parse_args(argv)
    stored = json.loads(REFERENCE.read_text()) if REFERENCE.exists() else {}
    for path in sorted((ROOT / "inputs").glob("*.toml")):
        if is_paper(path) and not args.paper:
            continue
        scene = scenes.load(path)
        with tempfile.TemporaryDirectory() as tmp:
            scene["output"]["dir"] = tmp
            records = run(scene, fresh=True)
        stored[path.stem] = [{**{k: r[k] for k in KEY}, "K": r["K"], "G": r["G"]}
                             for r in records]
        print(f"{path.stem}: {len(records)} records")
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE}")


if __name__ == "__main__":
    main()
