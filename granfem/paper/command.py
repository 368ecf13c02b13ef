"""``python -m granfem paper [--quick] [--out DIR] [--fresh] [PETSc options]``: run the scenes
of ``inputs/paper/`` and write the paper's figures and tables under DIR.

Collective over MPI.COMM_WORLD (``mpiexec -n 2 python -m granfem paper``): every scene runs
on all ranks; rank 0 then reads the results and draws. Each scene's output folder is
``DIR/runs/<scene>``: a finished run is reused (the runner's resume), so a second call only
redraws. ``--quick``: the 2,000-disk packings (granfem.paper.scenes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m granfem paper",
        description="Reproduce the figures and tables of Kruyt, Agnolin, Luding & Rothenburg "
                    "(JMPS) from the scenes in inputs/paper/ (Figs. 3, 5-10, Sections 4-5).")
    p.add_argument("--quick", action="store_true",
                   help="the 2,000-disk packings (about a minute on 2 ranks) instead of the "
                        "50,000-disk ones")
    p.add_argument("--out", help="output folder (default: results/paper, or "
                                 "results/paper_quick with --quick)")
    p.add_argument("--fresh", action="store_true", help="recompute every scene")
    p.add_argument("--scenes", default=None,
                   help="folder of the scenes (default: inputs/paper)")
    p.add_argument("--draw-only", action="store_true",
                   help="only redraw from the runs already in DIR/runs")
    return p


def run_scenes(found, out: Path, comm, fresh: bool, log) -> list[dict]:
    """Run every scene (collective); returns each scene's wall seconds."""
    from granfem.study import run

    saved = out / "timings.json"  # the time each scene took when it was computed
    earlier = read_timings(saved)
    timings = []
    for item in found:
        scene = item.load()
        folder = out / "runs" / item.name
        scene["output"]["dir"] = str(folder)
        renew = fresh or changed(scene, folder, comm)
        done = not renew and finished(folder, scene)
        log(f"== {item.name} ({item.particles} particles)"
            + (": the scene changed, recomputed (the old results moved aside)"
               if renew and not fresh else ": done before, reused" if done else ""))
        comm.Barrier()
        t0 = time.perf_counter()
        run(scene, comm=comm, fresh=renew)
        comm.Barrier()
        seconds = time.perf_counter() - t0
        if done and item.name in earlier:
            entry = {**earlier[item.name], "state": f"computed earlier ({seconds:.1f} s now)"}
        else:
            entry = {"seconds": seconds, "state": "computed" if not done else "reused",
                     "ranks": comm.Get_size(), "when": time.strftime("%Y-%m-%d %H:%M")}
        earlier[item.name] = entry
        timings.append({"scene": item.name, **entry})
    if comm.Get_rank() == 0:
        saved.write_text(json.dumps(earlier, indent=1))
    return timings


def read_timings(path: Path) -> dict:
    """The saved timings (scene -> entry); a file that is not granfem's is an InputError
    naming it (never overwritten)."""
    from granfem.errors import InputError

    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InputError(path, "file", f"the scenes' timings as JSON ({type(exc).__name__}: "
                         f"{str(exc)[:120]}); move it away") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise InputError(path, "file", "a table of the scenes' timings (scene -> {seconds, "
                         "state, ...}); move it away")
    return data


# What each study's figures and tables read (granfem.paper.figures, .analysis, .tables):
# a scene of the study must compute at least these, or the drawing has nothing to draw.
STUDY_NEEDS = {
    "moduli": {"methods": ["global", "mean_field", "mean_field_exact", "subassembly"],
               "orders": [1, 2, 3, 4], "predictors": ["stress"], "stiffness": ["local"]},
    "moduliprestress": {"methods": ["global", "mean_field", "mean_field_exact",
                                    "subassembly"], "orders": [1, 2, 3, 4],
                        "predictors": ["stress"], "stiffness": ["local"]},
    "orders": {"methods": ["global", "mean_field", "mean_field_exact", "subassembly"],
               "kt_over_kn": [0.5], "predictors": ["stress", "energy"],
               "stiffness": ["local"]},
    "stiffness": {"methods": ["global", "mean_field"]},
    "prestress": {"methods": ["global", "mean_field"]},
    "pinv": {"methods": ["global", "subassembly"], "orders": [1, 2, 3, 4],
             "predictors": ["stress", "energy"]},
}


def check_study(path: Path, study: str, scene: dict) -> None:
    """A paper scene computes what its study's figures read (:data:`STUDY_NEEDS`), from a
    packing file (the figures read the packing too); an InputError naming the key."""
    from granfem.errors import InputError

    if scene["packing"]["file"] is None:
        raise InputError(path, "packing.file", "a packing file (the paper's figures read the "
                         "packing itself; a [packing.generate] scene is not a paper scene)")
    for key, needed in STUDY_NEEDS.get(study, {}).items():
        section = "contact" if key == "kt_over_kn" else "analysis"
        have = scene[section][key]
        missing = [v for v in needed if v not in have]
        if missing:
            raise InputError(path, f"{section}.{key}", f"the values the '{study}' study's "
                             f"figures read, {needed}; missing {missing} (got {have})")


def finished(folder: Path, scene: dict) -> bool:
    """Whether the folder's results already hold every row the scene asks for (each ratio,
    method, order, predictor and stiffness variant: granfem.study.wanted_keys)."""
    from granfem.errors import InputError
    from granfem.methods import registry
    from granfem.output.results import check_records, record_key
    from granfem.study import wanted_keys

    path = Path(folder) / "results.json"
    if not path.exists():
        return False

    try:
        records = check_records(path, json.loads(path.read_text())["records"])
        have = {record_key(r, registry.key_columns()) for r in records}
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError, InputError):
        return False  # unreadable or tampered: the runner refuses it and says so
    return wanted_keys(scene) <= have


def changed(scene: dict, folder: Path, comm) -> bool:
    """Whether ``folder`` holds results of another version of the scene (its settings or
    its packing changed): those are moved aside and the scene recomputed (collective)."""
    from granfem.study import fingerprints, load_packing

    path = Path(folder) / "results.json"
    if not path.exists():
        return False
    try:
        old = json.loads(path.read_text())["metadata"]["scene_fingerprint"]
    except (ValueError, KeyError, TypeError, RecursionError):
        return False  # unreadable: the runner refuses it and says so
    return old not in fingerprints(scene, load_packing(scene, comm))


def draw(found, out: Path, timings: list[dict], quick: bool) -> dict:
    """Figures, CSV tables and tables.md from the runs in ``out/runs`` (one process)."""
    from granfem.paper import figures, packings, tables
    from granfem.paper.collect import by_study, read_run

    runs = [r for r in (read_run(s, out / "runs" / s.name) for s in found) if r is not None]
    grouped = by_study(runs)
    files = {}
    for s in found:  # the packings of the filtered scenes (not the unfiltered pinv ones)
        if s.study != "pinv":
            files.setdefault(s.packing, str(s.packing_file))
    stats = {name: packings.statistics(path) for name, path in files.items()}
    structure = {name: packings.structure(path) for name, path in files.items()}
    sizes = {name: packings.subassembly_sizes(path) for name, path in files.items()}
    bounds = {name: packings.force_bound(path) for name, path in files.items()}
    fits = {name: packings.quadratic_fit(v) for name, v in sizes.items()}
    coordinations = {name: s["coordination"] for name, s in stats.items()}
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    drawn = [figures.fig3({n: packings.contact_distribution(p) for n, p in files.items()},
                          stats, figs),
             figures.fig5(sizes, fits, coordinations, figs)]
    if grouped.get("orders"):
        drawn += [figures.fig6(grouped["orders"], coordinations, figs),
                  figures.fig8(grouped["orders"], coordinations, figs)]
    if grouped.get("moduli"):
        drawn.append(figures.fig7(grouped["moduli"], coordinations, figs))
    if grouped.get("stiffness"):
        drawn += [figures.fig9(grouped["stiffness"], coordinations, figs, bounds),
                  figures.fig10(grouped["stiffness"], coordinations, figs)]
    from granfem.paper import prestressed

    drawn += prestressed.draw(grouped, coordinations, figs)
    summary = tables.summary(grouped, stats, structure, sizes, fits, bounds)
    summary["prestress"] = prestressed.summary(grouped)
    csv_dir = out / "tables"
    csv_dir.mkdir(parents=True, exist_ok=True)
    tables.write_csv(summary, grouped, csv_dir)
    (out / "tables.md").write_text(tables.markdown(summary, timings, quick))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_plain))
    return {"figures": [str(p) for p in drawn], "summary": summary}


def _plain(value):
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value))


def find_scenes(folder: Path, quick: bool):
    """The paper's scenes of ``folder`` (granfem.paper.scenes.discover), each checked against
    its study's needs; a scene or packing that cannot be read is an InputError naming it."""
    from granfem import scene as scenes
    from granfem.errors import InputError
    from granfem.packing.io import read_header
    from granfem.packing.readers import read_any
    from granfem.paper.scenes import STUDIES, discover

    if not folder.is_dir():
        raise InputError(folder, "--scenes", "a folder of scenes")
    for path in sorted(folder.glob("*.toml")):  # each scene and its packing, before discover
        study = path.stem.split("_")[0]
        if study not in STUDIES:
            continue
        scene = scenes.load(path)
        check_study(path, study, scene)
        packing = Path(scene["packing"]["file"])
        if not packing.is_file():
            raise InputError(path, "packing.file", f"an existing packing file, got {packing}")
        if packing.suffix.lower() in (".h5", ".hdf5", ".npz"):
            read_header(packing)  # shapes only: discover reads the particle count
        else:
            read_any(str(packing))
    return discover(folder, quick=quick)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args, petsc_args = parser().parse_known_args(argv)
    unknown = [a for a in petsc_args if a.startswith("--")]
    if unknown:
        parser().error(f"unrecognized arguments: {' '.join(unknown)}")
    import petsc4py

    petsc4py.init([sys.argv[0]] + petsc_args)
    from mpi4py import MPI

    from granfem.errors import GranfemError, InputError
    from granfem.paper.scenes import FOLDER

    comm = MPI.COMM_WORLD
    rank = comm.Get_rank()

    def log(message):
        if rank == 0:
            print(message, flush=True)

    out = Path(args.out or ROOT / "results" / ("paper_quick" if args.quick else "paper"))
    try:
        if out.exists() and not out.is_dir():
            raise InputError(out, "--out", "an output folder, got an existing file")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(out, "--out", f"a folder that can be made ({exc.strerror or exc})"
                             ) from None
        found = find_scenes(Path(args.scenes) if args.scenes else FOLDER, args.quick)
        if not found:
            log("granfem paper: no scenes found")
            return 1
        t0 = time.perf_counter()
        timings = [] if args.draw_only else run_scenes(found, out, comm, args.fresh, log)
        log(f"scenes done in {time.perf_counter() - t0:.1f} s; drawing")
    except GranfemError as exc:
        if rank == 0:
            print(f"granfem paper: error: {exc}", file=sys.stderr)
        return 1
    status = 0
    if rank == 0:  # the other ranks wait for the status, never for a rank that failed
        try:
            t1 = time.perf_counter()
            result = draw(found, out, timings, args.quick)
            log(f"drew {len(result['figures'])} figures in {time.perf_counter() - t1:.1f} s: "
                f"{out / 'figures'}, tables in {out / 'tables.md'}")
        except Exception:  # a bug in the drawing: its traceback, status 1 on every rank
            import traceback

            traceback.print_exc()
            status = 1
    return comm.bcast(status, root=0)
