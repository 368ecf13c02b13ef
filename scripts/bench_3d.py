#!/usr/bin/env python
"""Performance in 3D, measured as a user meets it: whole processes, start to exit (issue 21).

Every measurement runs ``python -m granfem SCENE --fresh`` (under ``mpiexec -n R`` for
R > 1) on a scene that asks for one method only, under ``/usr/bin/time -v`` on every rank:
the process's wall time, start to exit, and each rank's peak resident memory. Each row also
holds the machine's load (``/proc/loadavg``) before and after, the DOFs, the phases the
run reports and, for the global solve, what MUMPS says it did (``ICNTL(4) = 2`` on standard
output: the ordering effectively used, INFOG(7), factor entries INFOG(29), flops RINFOG(3)).

Packings (``--source``):

- ``fcc``: perturbed FCC lattices (granfem.packing.lattice.perturbed_cubic_lattice), n
  cells a side (4 n^3 spheres), centres jittered, radii spread, a fraction ``--keep`` of the
  nearest-neighbour contacts kept (0.7: a disordered network of mean coordination about
  8.4; a sphere left with fewer than 4 gets its own back, so that no sphere is a local
  mechanism); a size is n; each n is its own random network (written once into ``--cache``);
- ``jammed``: ``inputs/packing_spheres_N2000.h5`` (an energy-minimised frictionless packing)
  tiled k x k x k; a size is k; tiling keeps the exact moduli, so the errors of one size hold
  at every size;
- ``g408``: the 2D comparison, ``inputs/packing_G408_N50000.h5`` tiled k x k.

Commands:

    # (a) the global solve's whole process and peak memory per rank against the size
    python scripts/bench_3d.py global --source fcc --sizes 14 18 22 --kt 0 0.5 --ranks 1 \\
        --json scripts/results/bench_3d_global.jsonl
    # (b) solvers and orderings on one matrix (MUMPS ICNTL(7), CHOLMOD, CG + GAMG, hypre)
    python scripts/bench_3d.py solvers --source fcc --sizes 14 --kt 0.5 \\
        --json scripts/results/bench_3d_solvers.jsonl
    # (c) the sub-assembly m = 1..4 (errors against the global rows of the same packing,
    # from --exact here, or joined by ``table``)
    python scripts/bench_3d.py sub --source fcc --sizes 14 18 --orders 1 2 3 4 --kt 0.5 \\
        --exact scripts/results/bench_3d_global.jsonl --json scripts/results/bench_3d_sub.jsonl
    # a paired ratio: the sub-assembly scene against the global scene (shared/tools/pairtime.py)
    python scripts/bench_3d.py pair --source fcc --sizes 18 --order 2 --kt 0.5 -n 3
    # (a, d, e) the tables: growth exponents, crossover N, the cheapest method per target
    python scripts/bench_3d.py table scripts/results/bench_3d_*.jsonl
    # the tiny run the test suite makes (a 32-sphere lattice, seconds)
    python scripts/bench_3d.py tiny

The machine is shared: compare peak memory (robust) and ratios paired within one sitting
rather than absolute seconds, and say what else ran (``--note``, in every row).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PYTHON = str(ROOT / ".venv" / "bin" / "python")
PAIRTIME = Path("/work/shared/tools/pairtime.py")
JAMMED = ROOT / "inputs" / "packing_spheres_N2000.h5"
G408 = ROOT / "inputs" / "packing_G408_N50000.h5"  # 2D, for the comparison at equal DOFs
ENV = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
       "OMPI_MCA_btl_vader_single_copy_mechanism": "none",
       "OMPI_MCA_rmaps_base_oversubscribe": "1"}
MUMPS_VERBOSE = {"mat_mumps_icntl_4": 2, "mat_mumps_icntl_3": 6}  # statistics on stdout
TIGHT = 1e-10  # relative tolerance of the iterative solvers
ITERATIVE = {"ksp_rtol": TIGHT, "ksp_atol": 0.0, "ksp_max_it": 50000}
SOLVERS = {  # name -> PETSc options of the global KSP (without its prefix)
    "mumps-amd": {"mat_mumps_icntl_7": 0},
    "mumps-amf": {"mat_mumps_icntl_7": 2},
    "mumps-scotch": {"mat_mumps_icntl_7": 3},
    "mumps-pord": {"mat_mumps_icntl_7": 4},
    "mumps-metis": {"mat_mumps_icntl_7": 5},
    "mumps-qamd": {"mat_mumps_icntl_7": 6},
    "mumps-auto": {"mat_mumps_icntl_7": 7},
    "cholmod": {"pc_type": "cholesky", "pc_factor_mat_solver_type": "cholmod"},
    "cg-gamg": {"ksp_type": "cg", "pc_type": "gamg", "pc_gamg_agg_nsmooths": 1,
                "pc_gamg_threshold": 0.02, "mg_levels_ksp_type": "chebyshev",
                "mg_levels_pc_type": "jacobi", **ITERATIVE},
    "cg-hypre": {"ksp_type": "cg", "pc_type": "hypre", "pc_hypre_type": "boomeramg",
                 "pc_hypre_boomeramg_strong_threshold": 0.5, **ITERATIVE},
}
TARGETS = (0.01, 0.02, 0.05)


# -- packings ------------------------------------------------------------------------------

def packing_of(args, size: int) -> tuple[Path, tuple[int, int, int], str]:
    """(file, tiling, label) of one size of the source."""
    if args.source == "g408":  # the 2D comparison
        return G408, (size, size), f"G408_N50000_t{size}"
    if args.source == "jammed":
        if not JAMMED.is_file():
            raise SystemExit(f"{JAMMED} is not there (the io3d work ships it)")
        return JAMMED, (size, size, size), f"jammed2000_t{size}"
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    name = f"fcc_n{size}_keep{args.keep:g}_seed{args.seed}"
    path = cache / f"{name}.h5"
    if not path.is_file():
        from granfem.packing.io import write_packing

        t0 = time.perf_counter()
        packing = connected_lattice(size, args.seed, args.keep)
        write_packing(path.with_suffix(".tmp.h5"), packing)
        path.with_suffix(".tmp.h5").rename(path)
        print(f"# made {path} ({packing.n_particles:,} spheres, {packing.n_contacts:,} "
              f"contacts) in {time.perf_counter() - t0:.0f} s", flush=True)
    return path, (1, 1, 1), name


MIN_CONTACTS = 4  # per sphere: fewer leave it a mechanism (a free rotation with kt > 0)


def connected_lattice(n: int, seed: int, keep: float):
    """The perturbed FCC lattice (n cells a side) with a random fraction ``keep`` of its
    contacts, and the dropped contacts of any sphere left with fewer than MIN_CONTACTS put
    back: a disordered network without local mechanisms (a mechanism in 3D stops the global
    solve today: floppy_modes_exact has no 3D count)."""
    from granfem.packing.io import Packing
    from granfem.packing.lattice import perturbed_cubic_lattice

    full = perturbed_cubic_lattice("face-centred cubic", n, seed=seed)
    kept = np.random.default_rng(seed + 1).random(full.n_contacts) < keep
    for _ in range(8):  # each pass puts back every dropped contact of a short sphere
        degree = np.bincount(full.contacts[kept].ravel(), minlength=full.n_particles)
        short = degree < MIN_CONTACTS
        back = ~kept & (short[full.contacts[:, 0]] | short[full.contacts[:, 1]])
        if not back.any():
            break
        kept |= back
    return Packing(box=full.box, x=full.x, r=full.r, contacts=full.contacts[kept],
                   shift=full.shift[kept], attrs={**full.attrs, "keep_fraction": keep,
                                                  "min_contacts": MIN_CONTACTS}).validate()


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def scene_text(packing, tile, kt, method, order=None, options=None,
               quantities=("K", "G")) -> str:
    """A scene asking for one method: ``global``, ``mean_field`` or ``subassembly``."""
    if method == "subassembly":
        analysis = (f'methods = ["subassembly"]\norders = [{order}]\n'
                    'predictors = ["stress", "energy"]')
    else:
        analysis = f"methods = [{toml_value(method)}]"
    text = f'[packing]\nfile = "{Path(packing).resolve()}"\n'
    if any(k != 1 for k in tile):
        text += f"tile = {toml_value(list(tile))}\n"
    text += (f"[contact]\nkt_over_kn = [{kt!r}]\n[analysis]\n{analysis}\n"
             f"quantities = {toml_value(list(quantities))}\n"
             '[output]\ndir = "out"\nxdmf = false\n')
    if options:
        text += f"[solver]\noptions = {toml_value(options)}\n"
    return text


# -- one whole process ---------------------------------------------------------------------

def load() -> float:
    """The machine's 1-minute load average."""
    return float(Path("/proc/loadavg").read_text().split()[0])


def command(scene: Path, ranks: int, timed: Path | None = None) -> list[str]:
    """``[mpiexec -n R] python -m granfem SCENE --fresh``, each rank under /usr/bin/time -v
    writing ``timed.<rank>`` where ``timed`` is given."""
    run = f"{shlex.quote(PYTHON)} -m granfem {shlex.quote(str(scene))} --fresh"
    if timed is not None:
        rank = "${OMPI_COMM_WORLD_RANK:-0}"
        run = f'exec /usr/bin/time -v -o "{timed}.{rank}" {run}'
    if ranks == 1:
        return ["sh", "-c", run]
    return ["mpiexec", "-n", str(ranks), "sh", "-c", run]


def time_v(path: Path) -> dict:
    """Peak RSS (MB) and wall seconds of one rank from /usr/bin/time -v's report."""
    text = path.read_text()
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    cpu = sum(float(x) for x in re.findall(r"(?:User|System) time \(seconds\): ([\d.]+)", text))
    return {"peak_rss_mb": int(rss.group(1)) / 1024.0 if rss else None, "cpu_s": cpu}


MUMPS_FIELDS = {  # name -> pattern on MUMPS's ICNTL(4) = 2 statistics
    "ordering_used": r"\(7\) Ordering option effectively used\s*=\s*(\d+)",
    "ordering_name": r"Ordering based on (\w+)",
    "factor_entries": r"INFOG\(29\)\s+Number of entries in factors\s*=\s*(\d+)",
    "factor_flops": r"\(3\)\s+Operations in node elimination\s*=\s*([\d.D+E-]+)",
    "mumps_analysis_s": r"Elapsed time in analysis driver\s*=\s*([\d.]+)",
    "mumps_factor_s": r"Elapsed time for factorization\s*=\s*([\d.]+)",
    "mumps_memory_mb": r"\(INFOG\(19\)\):\s*(\d+)",
    "metis_missing": r"(METIS not available)",
    "scotch_missing": r"(SCOTCH not available)",
}


def mumps_statistics(stdout: str) -> dict:
    out = {}
    for name, pattern in MUMPS_FIELDS.items():
        found = re.search(pattern, stdout)
        if found:
            value = found.group(1)
            try:
                out[name] = (float(value.replace("D", "E")) if name == "factor_flops" or
                             name.endswith("_s") else int(value))
            except ValueError:
                out[name] = value
    return out


def run_scene(text: str, ranks: int, timeout: float) -> dict:
    """One whole process: wall seconds, every rank's peak RSS, the load, the records."""
    with tempfile.TemporaryDirectory(prefix="granfem-bench3d-") as tmp:
        tmp = Path(tmp)
        scene = tmp / "scene.toml"
        scene.write_text(text)
        before = load()
        t0 = time.perf_counter()
        # its own session, so that a timeout ends the whole job (time's child, mpiexec's)
        with subprocess.Popen(command(scene, ranks, tmp / "time"), cwd=tmp, env=ENV,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) as job:
            try:
                stdout, stderr = job.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(job.pid, signal.SIGKILL)
                job.communicate()
                return {"wall_s": timeout, "status": "timeout", "load_before": before}
        out = subprocess.CompletedProcess(job.args, job.returncode, stdout, stderr)
        wall = time.perf_counter() - t0
        per_rank = [time_v(p) for p in sorted(tmp.glob("time.*"))]
        ranks_rss = [r["peak_rss_mb"] for r in per_rank]
        result = {"wall_s": wall, "cpu_s": sum(r["cpu_s"] for r in per_rank),
                  "peak_rss_mb_per_rank": ranks_rss,
                  "peak_rss_mb": max((r for r in ranks_rss if r), default=None),
                  "load_before": before, "load_after": load(),
                  "status": "ok" if out.returncode == 0 else f"exit {out.returncode}",
                  **mumps_statistics(out.stdout)}
        if out.returncode != 0:
            result["stderr"] = out.stderr[-1500:]
            return result
        data = json.loads((tmp / "out" / "results.json").read_text())
        meta = data["metadata"]
        result["records"] = data["records"]
        result["phases_s"] = meta["timing"]["phases_s"]
        result["particles"] = meta["packing"]["particles"]
        result["contacts"] = meta["packing"].get("contacts")
        return result


def stress_moduli(result) -> tuple[float | None, float | None]:
    for rec in result.get("records", []):
        if rec["predictor"] in ("stress", None):
            return rec["K"], rec["G"]
    return None, None


def dofs(particles: int, kt: float, d: int) -> int:
    from granfem.dimension import dimension

    return particles * dimension(d).dofs_per_node(rotations=kt > 0)


def emit(path, row: dict):
    print(json.dumps({k: v for k, v in row.items() if k not in ("records", "phases_s")}),
          flush=True)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:
            f.write(json.dumps({k: v for k, v in row.items() if k != "records"}) + "\n")


def base_row(args, label, tile, size, kt, ranks, method, result) -> dict:
    row = {"source": args.source, "packing": label, "size": size, "tile": list(tile),
           "kt_over_kn": kt, "ranks": ranks, "method": method, "note": args.note, **result}
    if result.get("particles"):
        row["dofs"] = dofs(result["particles"], kt, len(tile))
    k, g = stress_moduli(result)
    if k is not None:
        row["K"], row["G"] = k, g
    for rec in result.get("records", []):
        if rec.get("predictor") == "energy":
            row["K_energy"], row["G_energy"] = rec["K"], rec["G"]
    return row


# -- commands ------------------------------------------------------------------------------

def cmd_global(args):
    for size in args.sizes:
        path, tile, label = packing_of(args, size)
        for kt in args.kt:
            for ranks in args.ranks:
                text = scene_text(path, tile, kt, "global", options=MUMPS_VERBOSE)
                result = run_scene(text, ranks, args.timeout)
                emit(args.json, base_row(args, label, tile, size, kt, ranks, "global", result))


def cmd_solvers(args):
    for size in args.sizes:
        path, tile, label = packing_of(args, size)
        for kt in args.kt:
            for ranks in args.ranks:
                reference = None
                for name, options in SOLVERS.items():
                    if args.only and name not in args.only:
                        continue
                    result = run_scene(scene_text(path, tile, kt, "global",
                                                  options={**options, **MUMPS_VERBOSE}),
                                       ranks, args.timeout)
                    row = base_row(args, label, tile, size, kt, ranks, "global", result)
                    row.update(solver=name, options=options)
                    recs = [r for r in result.get("records", []) if r["predictor"] == "stress"]
                    if recs:
                        row["iterations"] = recs[0].get("iterations")
                        row["residual_force"] = recs[0].get("residual_force")
                        if reference is None:
                            reference = (row["K"], row["G"])
                        row["dev_K"] = (row["K"] - reference[0]) / reference[0]
                        row["dev_G"] = (row["G"] - reference[1]) / reference[1]
                    emit(args.json, row)


def cmd_sub(args):
    exact = [r for r in load_rows(args.exact or []) if r.get("status") == "ok"]
    for size in args.sizes:
        path, tile, label = packing_of(args, size)
        for kt in args.kt:
            for ranks in args.ranks:
                methods = [("mean_field", None)] if args.mean_field else []
                methods += [("subassembly", m) for m in args.orders]
                for method, order in methods:
                    result = run_scene(scene_text(path, tile, kt, method, order), ranks,
                                       args.timeout)
                    name = f"m{order}" if order else method
                    row = base_row(args, label, tile, size, kt, ranks, name, result)
                    emit(args.json, with_errors(exact + [row])[-1])


def cmd_pair(args):
    """The sub-assembly scene (A) against the global scene (B), A B A B, by pairtime.py."""
    size, kt = args.sizes[0], args.kt[0]
    path, tile, label = packing_of(args, size)
    with tempfile.TemporaryDirectory(prefix="granfem-bench3d-pair-") as tmp:
        tmp = Path(tmp)
        commands = []
        for name, text in (("a", scene_text(path, tile, kt, "subassembly", args.order)),
                           ("b", scene_text(path, tile, kt, "global"))):
            folder = tmp / name
            folder.mkdir()
            (folder / "scene.toml").write_text(text)
            commands.append(f"cd {folder} && " + " ".join(
                shlex.quote(c) for c in command(folder / "scene.toml", args.ranks[0])))
        before = load()
        out = subprocess.run([sys.executable, str(PAIRTIME), "-n", str(args.n), "--",
                              *commands], env=ENV, capture_output=True, text=True, check=True)
        ratio = re.search(r"A/B wall\s+min ([\d.]+)\s+median ([\d.]+)\s+max ([\d.]+)",
                          out.stdout)
        walls = re.findall(r"([AB]) wall s\s+min ([\d.]+)\s+median ([\d.]+)", out.stdout)
        row = {"pair": f"m={args.order} vs global", "source": args.source, "packing": label,
               "size": size, "tile": list(tile), "kt_over_kn": kt, "ranks": args.ranks[0],
               "ratio_min": float(ratio.group(1)), "ratio_median": float(ratio.group(2)),
               "ratio_max": float(ratio.group(3)), "pairs": args.n,
               "median_wall_s": {w[0]: float(w[2]) for w in walls},
               "load_before": before, "load_after": load(), "pairtime": out.stdout.strip(),
               "note": args.note}
        emit(args.json, row)


def cmd_tiny(args):
    """A 32-sphere perturbed FCC lattice (2 cells a side): the global solve and m = 1 in
    whole processes, on one rank; prints the moduli (the test suite checks them)."""
    args.source, args.keep, args.seed, args.note = "fcc", 1.0, 1, "tiny"
    with tempfile.TemporaryDirectory(prefix="granfem-bench3d-tiny-") as tmp:
        args.cache = tmp
        path, tile, label = packing_of(args, 2)
        rows = []
        for method, order in (("global", None), ("subassembly", 1)):
            text = scene_text(path, tile, 0.5, method, order,
                              options=MUMPS_VERBOSE if method == "global" else None)
            result = run_scene(text, 1, args.timeout)
            row = base_row(args, label, tile, 2, 0.5, 1, f"m{order}" if order else method,
                           result)
            emit(args.json, row)
            rows.append(row)
        print(f"tiny: global K, G = {rows[0]['K']:.6f}, {rows[0]['G']:.6f}; m = 1 K, G = "
              f"{rows[1]['K']:.6f}, {rows[1]['G']:.6f}; dofs {rows[0]['dofs']}; ordering "
              f"used {rows[0].get('ordering_used')}")


# -- tables --------------------------------------------------------------------------------

def load_rows(paths) -> list[dict]:
    rows = []
    for path in paths:
        for line in Path(path).read_text().splitlines():
            if line.strip():
                rows.append(json.loads(line))
    return rows


def exponent(x, y) -> float:
    """Slope of log y against log x (nan with fewer than two points)."""
    if len(x) < 2:
        return float("nan")
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def with_errors(rows: list[dict]) -> list[dict]:
    """Each sub-assembly and mean-field row with its errors against the global solve of the
    same packing and kt in ``rows`` (a tiled jammed packing: any tiling's), where missing."""
    exact = {}
    for row in rows:
        if row.get("method") == "global" and "K" in row and row.get("solver") in (
                None, "mumps-amd", "mumps-amf"):
            exact[(row["packing"], row["kt_over_kn"])] = (row["K"], row["G"])
            if row["source"] == "jammed":
                exact[("jammed", row["kt_over_kn"])] = (row["K"], row["G"])
    for row in rows:
        if row.get("method") in (None, "global") or "K" not in row or "err_K_stress" in row:
            continue
        ref = exact.get((row["packing"], row["kt_over_kn"])) or exact.get(
            (row["source"], row["kt_over_kn"]))
        if ref is None:
            continue
        for suffix, (k, g) in (("stress", (row["K"], row["G"])),
                               ("energy", (row.get("K_energy"), row.get("G_energy")))):
            if k is not None:
                row[f"err_K_{suffix}"] = (k - ref[0]) / ref[0]
                row[f"err_G_{suffix}"] = (g - ref[1]) / ref[1]
    return rows


def cmd_table(args):
    rows = with_errors([r for r in load_rows(args.files)
                        if r.get("status") == "ok" and "pair" not in r])
    plain = [r for r in rows if "solver" not in r]
    out = []
    glob = [r for r in plain if r["method"] == "global"]
    for source in sorted({r["source"] for r in glob}):
        dim_rows = [r for r in glob if r["source"] == source]
        title = f"global solve (MUMPS, default ordering), {source}"
        for kt in sorted({r["kt_over_kn"] for r in dim_rows}):
            for ranks in sorted({r["ranks"] for r in dim_rows}):
                sel = sorted((r for r in dim_rows if r["kt_over_kn"] == kt and
                              r["ranks"] == ranks), key=lambda r: r["dofs"])
                if not sel:
                    continue
                out += [f"\n**{title}, kt/kn = {kt:g}, {ranks} rank(s)**\n",
                        "| packing | spheres | DOFs | whole process s | CPU s | peak MB per "
                        "rank | factor entries | ordering used | load |", "|" + "---|" * 9]
                for r in sel:
                    out.append(f"| {r['packing']} | {r['particles']:,} | {r['dofs']:,} | "
                               f"{r['wall_s']:.1f} | {r.get('cpu_s', 0):.1f} | "
                               f"{r['peak_rss_mb']:.0f} | "
                               f"{r.get('factor_entries', 0):.3g} | "
                               f"{r.get('ordering_name', '')} | {r['load_before']:.1f} |")
                d = [r["dofs"] for r in sel]
                slopes = {name: exponent(d, [r.get(key) or 1 for r in sel]) for name, key in
                          (("time", "wall_s"), ("CPU time", "cpu_s"),
                           ("peak memory", "peak_rss_mb"), ("factor entries", "factor_entries"))}
                out.append("\nexponents against DOFs: " + ", ".join(
                    f"{name} {value:.2f}" for name, value in slopes.items()))
    solvers = [r for r in rows if "solver" in r]
    if solvers:
        out += ["\n**solvers on one matrix** (iterations: the most over the loadings)\n",
                "| packing | kt/kn | ranks | solver | ordering used | whole process s | CPU s | "
                "peak MB per rank | factor entries | iterations | dev G | load |",
                "|" + "---|" * 12]
        for r in solvers:
            its = r.get("iterations") or {}
            out.append(f"| {r['packing']} | {r['kt_over_kn']:g} | {r['ranks']} | {r['solver']} | "
                       f"{r.get('ordering_name', '')} | {r['wall_s']:.1f} | "
                       f"{r.get('cpu_s', 0):.1f} | {r.get('peak_rss_mb') or 0:.0f} | "
                       f"{r.get('factor_entries', 0):.3g} | {max(its.values(), default='')} | "
                       f"{r.get('dev_G', float('nan')):.1e} | {r['load_before']:.1f} |")
    sub = [r for r in plain if r["method"] != "global"]
    if sub:
        out += ["\n**sub-assembly and mean field** (errors against the global solve of the "
                "same packing, stress-based; energy-based in brackets)\n",
                "| packing | spheres | kt/kn | ranks | method | whole process s | CPU s | "
                "peak MB per rank | err K | err G | load |", "|" + "---|" * 11]

        def err(r, name):
            s, e = r.get(f"err_{name}_stress"), r.get(f"err_{name}_energy")
            if s is None:
                return ""
            return f"{100 * s:+.2f} % ({100 * e:+.2f} %)" if e is not None else \
                f"{100 * s:+.2f} %"

        for r in sorted(sub, key=lambda r: (r["kt_over_kn"], r["particles"], r["method"])):
            out.append(f"| {r['packing']} | {r['particles']:,} | {r['kt_over_kn']:g} | "
                       f"{r['ranks']} | {r['method']} | {r['wall_s']:.1f} | "
                       f"{r.get('cpu_s', 0):.1f} | {r['peak_rss_mb']:.0f} | {err(r, 'K')} | "
                       f"{err(r, 'G')} | {r['load_before']:.1f} |")
    out += crossover_tables(plain, args.clock, args.fit_from)
    print("\n".join(out))


FIT_FROM = 10_000  # particles: the fits use the sizes from here (start-up dominates below)


def fit(points, fit_from: int = FIT_FROM):
    """(b, log a) of t = a N^b over the points with N >= fit_from (the two largest if fewer
    than two are), or None."""
    pts = sorted(points)
    big = [p for p in pts if p[0] >= fit_from]
    big = big if len(big) >= 2 else pts[-2:]
    if len(big) < 2:
        return None
    n, t = np.array(big, dtype=float).T
    return tuple(np.polyfit(np.log(n), np.log(t), 1))


def crossover(points: dict, glob: dict, fits: dict, method: str) -> str:
    """The N from which ``method`` is cheaper than the global solve: at the sizes where both
    were measured, else where the two fits cross (extrapolated)."""
    common = sorted(set(points) & set(glob))
    cheaper = [points[n] < glob[n] for n in common]
    if common and all(cheaper):
        return f"at every N measured (from {common[0]:,})"
    if common and cheaper[-1]:
        k = max(i for i, c in enumerate(cheaper) if not c) + 1
        return f"{common[k]:,} (measured)"
    (s, i), (gs, gi) = fits[method], fits["global"]
    if s >= gs:
        return "never (grows as fast)"
    return f"{float(np.exp((i - gi) / (gs - s))):,.0f} (fits crossed)"


def crossover_tables(rows, clock: str = "cpu_s", fit_from: int = FIT_FROM) -> list[str]:
    """Per kt and rank count: each method's whole-process time (``clock``: ``cpu_s``, the
    CPU seconds of all ranks, robust on a shared machine, or ``wall_s``) against N (a power
    law fitted over N >= fit_from), the N from which each method is cheaper than the global
    solve, and the cheapest method within each target error at N = 10^4, 10^5, 10^6 (the
    largest stress-based error over the sizes where the exact value was known; times from
    the fits, extrapolated beyond the sizes measured)."""
    out = []
    for source, kt, ranks in sorted({(r["source"], r["kt_over_kn"], r["ranks"])
                                     for r in rows}):
        sel = [r for r in rows if (r["source"], r["kt_over_kn"], r["ranks"]) ==
               (source, kt, ranks)]
        points = {}
        for r in sel:
            if r.get(clock):
                points.setdefault(r["method"], {})[r["particles"]] = r[clock]
        fits = {m: f for m, pts in points.items() if (f := fit(pts.items(), fit_from))}
        if "global" not in fits:
            continue
        out += [f"\n**{source}, kt/kn = {kt:g}, {ranks} rank(s): whole-process {clock} ~ "
                f"a N^b (fitted from N = {fit_from:,}), crossover with the global solve**\n",
                "| method | b | N measured | cheaper than the global solve from N |",
                "|---|---|---|---|"]
        for method in sorted(fits, key=lambda m: (m != "global", m)):
            cross = "" if method == "global" else crossover(
                points[method], points["global"], fits, method)
            sizes = sorted(points[method])
            out.append(f"| {method} | {fits[method][0]:.2f} | {sizes[0]:,}-{sizes[-1]:,} "
                       f"| {cross} |")
        errors = {}
        for r in sel:
            if r.get("err_G_stress") is not None:
                errors.setdefault(r["method"], []).append(
                    (abs(r["err_K_stress"]), abs(r["err_G_stress"])))
        if not errors:
            continue
        worst = {m: tuple(max(e[k] for e in v) for k in (0, 1)) for m, v in errors.items()}
        worst["global"] = (0.0, 0.0)
        out += [f"\n**{source}, kt/kn = {kt:g}, {ranks} rank(s): cheapest method within a "
                f"target error ({clock} from the fits; * beyond the sizes measured)**\n",
                "| N | target | K | G |", "|---|---|---|---|"]
        for n in (1e4, 1e5, 1e6):
            for target in TARGETS:
                cells = []
                for q in (0, 1):
                    ok = [(float(np.exp(fits[m][1]) * n ** fits[m][0]), m)
                          for m in fits if m in worst and worst[m][q] <= target]
                    best = min(ok) if ok else None
                    if best is None:
                        cells.append("")
                        continue
                    beyond = "*" if n > max(points[best[1]]) else ""
                    cells.append(f"{best[1]} ({best[0]:.3g} s{beyond})")
                out.append(f"| {n:,.0f} | {100 * target:.0f} % | {cells[0]} | {cells[1]} |")
    return out


# -- the command line ----------------------------------------------------------------------

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    table = sub.add_parser("table", help="the tables from JSON lines")
    table.add_argument("files", nargs="+")
    table.add_argument("--clock", choices=("cpu_s", "wall_s"), default="cpu_s",
                       help="the time the fits use (default: CPU seconds of all ranks)")
    table.add_argument("--fit-from", type=int, default=FIT_FROM,
                       help="fit the growth over N from this many particles")
    for name in ("global", "solvers", "sub", "pair", "tiny"):
        p = sub.add_parser(name)
        p.add_argument("--json", help="append JSON lines here")
        p.add_argument("--note", default="", help="what else ran on the machine")
        p.add_argument("--timeout", type=float, default=900.0, help="seconds per process")
        if name == "tiny":
            continue
        p.add_argument("--source", choices=("fcc", "jammed", "g408"), default="fcc")
        p.add_argument("--sizes", type=int, nargs="+", required=True,
                       help="fcc: n cells a side (4 n^3 spheres); jammed: k (k^3 copies); "
                       "g408: k (k^2 copies)")
        p.add_argument("--kt", type=float, nargs="+", default=[0.5], help="kt/kn values")
        p.add_argument("--ranks", type=int, nargs="+", default=[1])
        p.add_argument("--keep", type=float, default=0.7, help="fcc: contacts kept")
        p.add_argument("--seed", type=int, default=1)
        p.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "granfem-bench3d"),
                       help="fcc: where the lattices are written once")
    sub.choices["solvers"].add_argument("--only", nargs="*", help="solver names")
    sub.choices["sub"].add_argument("--orders", type=int, nargs="+", default=[1, 2, 3, 4])
    sub.choices["sub"].add_argument("--mean-field", action="store_true")
    sub.choices["sub"].add_argument("--exact", nargs="*", help="JSON lines with global rows")
    sub.choices["pair"].add_argument("--order", type=int, default=2)
    sub.choices["pair"].add_argument("-n", type=int, default=3, help="pairs")
    args = ap.parse_args(argv)
    {"global": cmd_global, "solvers": cmd_solvers, "sub": cmd_sub, "pair": cmd_pair,
     "tiny": cmd_tiny, "table": cmd_table}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
