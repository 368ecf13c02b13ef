#!/usr/bin/env python
"""Measure what the generation protocol's parameters do to a packing (not a test).

    NUMBA_NUM_THREADS=1 .venv/bin/python scripts/experiments/protocol_map.py \
        CONFIGS.json OUT.jsonl \
        [--n 8000] [--seeds 1 2 3]

CONFIGS.json is a list of generation parameter sets (``granfem.generator.params``; each may carry
a ``"label"``); every set is generated for every seed, one after the other on one core, and
one JSON line per run is appended to OUT.jsonl: the parameters, the statistics (coordination
after rattlers and filtering, packing fractions, rattlers, filtered fraction, pressure,
residual, sliding contacts), DEM steps and wall time, or the error. Runs already in OUT.jsonl
(same parameters and seed) are skipped, so an interrupted map resumes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from granfem.generator.protocol import generate  # noqa: E402

KEYS = ("coordination", "packing_fraction", "packing_fraction_nonrattlers",
        "rattlers_no_contact", "rattlers_after_filtering", "filter_removed_percent", "pressure",
        "residual", "sliding_contacts", "sliding_fraction", "fabric_anisotropy",
        "stress_deviator_over_p")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("configs")
    ap.add_argument("out")
    ap.add_argument("--n", type=int)
    ap.add_argument("--seeds", type=int, nargs="+")
    a = ap.parse_args(argv)
    configs = json.loads(Path(a.configs).read_text())
    done = set()
    out = Path(a.out)
    if out.exists():
        for line in out.read_text().splitlines():
            rec = json.loads(line)
            done.add(json.dumps(rec["params"], sort_keys=True))
    generate({"preset": "G429", "n": 200}, progress=False)  # warm numba's cache
    with out.open("a") as f:
        for cfg in configs:
            for seed in a.seeds or [cfg.get("seed", 1)]:
                params = {k: v for k, v in cfg.items() if k != "label"}
                params["seed"] = seed
                if a.n:
                    params["n"] = a.n
                key = json.dumps(params, sort_keys=True)
                if key in done:
                    continue
                rec = {"label": cfg.get("label", ""), "params": params}
                t = time.perf_counter()
                try:
                    at = generate(params, progress=False).attrs
                    rec.update({k: at[f"stat_{k}"] for k in KEYS})
                    rec["steps"] = at["steps"]
                except Exception as exc:  # a protocol that fails is a result of the map
                    rec["error"] = str(exc)[:300]
                rec["wall_s"] = time.perf_counter() - t
                f.write(json.dumps(rec) + "\n")
                f.flush()
                print(json.dumps({k: rec.get(k) for k in ("label", "coordination",
                                  "packing_fraction", "rattlers_no_contact", "steps",
                                  "wall_s", "error")}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
