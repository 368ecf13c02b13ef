"""Peak memory (max RSS, /usr/bin/time -v) of the real code paths at two sizes: the
calibration of granfem.resources.

Runs, on one rank, the 2,000-disk G408 packing tiled 1x1, 2x2 and 4x4 (2,000, 8,000 and
32,000 disks; the tiles on the command line, default 1 2 4)
with: only the uniform strain (read, tile, filter, network: the per-particle floor), the
global solve (K and G), and the sub-assembly method at orders 2, 4 and 8 (stress, local).
Prints one JSON line per run: {"case", "tile", "particles", "contacts", "max_rss_kb"}.

    .venv/bin/python scripts/measure_memory.py > scripts/results/memory_calibration.jsonl

``dem N1 N2``: the numba DEM compressing a gas of N disks for 2,000 steps (initial_gas,
make_dem, the protocol's compression); ``text N1 N2``: reading a LAMMPS dump of N disks
(the 2,000-disk G408 tiled, written as 'id x y radius' rows) with contact detection.

    .venv/bin/python scripts/measure_memory.py dem 20000 200000 > scripts/results/memory_dem.jsonl
    .venv/bin/python scripts/measure_memory.py text 8000 200000 > scripts/results/memory_text.jsonl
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


DEM = """
import sys
from granfem.generator.params import resolve_params
from granfem.generator.protocol import make_dem
from granfem.generator.gas import initial_gas
p = resolve_params({"n": int(sys.argv[1])})
dem = make_dem(p, *initial_gas(p))
dem.set_masses(uniform=False)
dem.run(2000, damping="local", alpha=p["alpha"], servo="rate", edot=[-1e-3, -1e-3])
"""
TEXT = """
import sys
from granfem.packing.readers import read_lammps_dump
read_lammps_dump(sys.argv[1])
"""


def max_rss(args) -> tuple[int | None, int]:
    run = subprocess.run(["/usr/bin/time", "-v", sys.executable, *args], capture_output=True,
                         text=True)
    found = re.search(r"Maximum resident set size \(kbytes\): (\d+)", run.stderr)
    return (int(found[1]) if found else None), run.returncode


def write_dump(path: Path, n: int) -> int:
    """A dump of the G408 packing tiled up to at least ``n`` disks; returns its disk count."""
    import math

    from granfem.packing.io import read_packing
    from granfem.packing.tiling import tile

    base = read_packing(PACKING)
    k = max(1, math.ceil(math.sqrt(n / base.n_particles)))
    packing = tile(base, k, k) if k > 1 else base
    lines = ["ITEM: TIMESTEP", "0", "ITEM: NUMBER OF ATOMS", str(packing.n_particles),
             "ITEM: BOX BOUNDS pp pp pp", f"0 {packing.box[0]!r}", f"0 {packing.box[1]!r}",
             "-0.5 0.5", "ITEM: ATOMS id x y radius"]
    x = packing.x % packing.box
    lines += [f"{i + 1} {x[i, 0]!r} {x[i, 1]!r} {packing.r[i]!r}"
              for i in range(packing.n_particles)]
    path.write_text("\n".join(lines) + "\n")
    return packing.n_particles


def main() -> int:
    import h5py

    if sys.argv[1:2] == ["dem"]:
        for n in [int(v) for v in sys.argv[2:]]:
            kb, status = max_rss(["-c", DEM, str(n)])
            print(json.dumps({"case": "dem", "particles": n, "status": status,
                              "max_rss_kb": kb}), flush=True)
        return 0
    if sys.argv[1:2] == ["text"]:
        for n in [int(v) for v in sys.argv[2:]]:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "packing.dump"
                count = write_dump(path, n)
                kb, status = max_rss(["-c", TEXT, str(path)])
                print(json.dumps({"case": "text", "particles": count, "status": status,
                                  "file_bytes": path.stat().st_size, "max_rss_kb": kb}),
                      flush=True)
        return 0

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
