"""Peak memory (max RSS, /usr/bin/time -v) of the real code paths at two sizes: the
calibration of granfem.resources.

Runs, on one rank, the 2,000-disk G408 packing tiled 1x1, 2x2 and 4x4 (2,000, 8,000 and
32,000 disks; the tiles on the command line, default 1 2 4)
with: only the uniform strain (read, tile, filter, network: the per-particle floor), the
global solve (K and G), and the sub-assembly method at orders 2, 4 and 8 (stress, local).
Prints one JSON line per run: {"case", "tile", "particles", "contacts", "max_rss_kb"}.

    .venv/bin/python scripts/measure_memory.py > scripts/results/memory_calibration.jsonl
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKING = ROOT / "inputs" / "packing_G408_N2000.h5"
CASES = {
    "floor": {"methods": ["mean_field"]},
    "global": {"methods": ["global"]},
    "sub_m2": {"methods": ["subassembly"], "orders": [2]},
    "sub_m4": {"methods": ["subassembly"], "orders": [4]},
    "sub_m8": {"methods": ["subassembly"], "orders": [8]},
}


def scene_text(case: dict, tile: int, out: Path) -> str:
    analysis = {"methods": case["methods"], "quantities": ["K", "G"]}
    if "orders" in case:
        analysis.update(orders=case["orders"], predictors=["stress"], stiffness=["local"])
    lines = ["[packing]", f"file = {json.dumps(str(PACKING))}", f"tile = [{tile}, {tile}]",
             "[contact]", "kt_over_kn = [0.5]", "[analysis]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in analysis.items()]
    lines += ["[output]", f"dir = {json.dumps(str(out))}"]
    return "\n".join(lines) + "\n"


def main() -> int:
    import h5py

    with h5py.File(PACKING, "r") as f:
        n, m = int(f["r"].shape[0]), int(f["contacts"].shape[0])
    for tile in [int(t) for t in sys.argv[1:]] or (1, 2, 4):
        for name, case in CASES.items():
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "scene.toml"
                path.write_text(scene_text(case, tile, Path(tmp) / "out"))
                run = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "granfem",
                                      str(path)], capture_output=True, text=True)
            found = re.search(r"Maximum resident set size \(kbytes\): (\d+)", run.stderr)
            print(json.dumps({"case": name, "tile": tile, "particles": n * tile * tile,
                              "contacts": m * tile * tile, "status": run.returncode,
                              "max_rss_kb": int(found[1]) if found else None}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
