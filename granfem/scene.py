"""Scenes: a TOML file that says what to model and what to compute.

The schema below is the single source of truth: defaults, types, allowed values and the
documentation printed by ``python -m granfem --help``. An unknown key or a value of the
wrong type is an InputError naming the key. Relative paths are relative to the scene file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from granfem.errors import InputError

METHODS = ("global", "mean_field", "mean_field_exact", "subassembly")


@dataclass(frozen=True)
class Key:
    kind: str  # "float", "int", "bool", "str", "path", "list[float]", ..., "options", "table"
    default: object
    doc: str
    choices: tuple = ()
    required: bool = False


SCHEMA: dict[str, dict[str, Key]] = {
    "packing": {
        "file": Key("path", None, "packing file: granfem's .h5/.npz (README 'Packing files'), "
                    "a LAMMPS dump (.dump, .lammpstrj) or an 'x y r' text file (.txt, .csv, "
                    ".dat, .xyr); give either file or [packing.generate]"),
        "generate": Key("table", None, "[packing.generate] table: make the packing with "
                        "granfem's DEM (keys of granfem.packing.generate, e.g. preset = "
                        "'G353', n = 2000, seed = 1); cached in cache_dir by its parameters"),
        "cache_dir": Key("path", "packings", "where generated packings are cached"),
        "contact_tol": Key("float", 1e-6, "LAMMPS/text files: contacts are pairs with "
                           "|l| <= (r_p + r_q)(1 + contact_tol)"),
        "contacts_file": Key("path", None, "LAMMPS dump custom: a 'dump local' file of the "
                             "same timestep holding the contacts as LAMMPS saw them (atom "
                             "ids, forces), used instead of detecting them by overlap"),
        "box": Key("list[float]", [], "text files: (Lx, Ly) of the periodic box, if the "
                   "file does not give it"),
        "filter": Key("bool", True, "apply the Section 4 filtering of unstable contacts"),
        "tile": Key("list[int]", [1, 1], "tile the periodic packing kx x ky times"),
    },
    "contact": {
        "kn": Key("float", 1.0, "normal contact stiffness k_n (moduli are reported / k_n)"),
        "kt_over_kn": Key("list[float]", [0.5], "stiffness ratios k_t/k_n to compute, each >= 0"),
        "lever_arm": Key("str", "radius", "lever arm of the tangential force: 'radius' (Eq. 14, "
                         "the paper) or 'contact_point' (R^p |l|/(R^p+R^q))",
                         choices=("radius", "contact_point")),
        "prestress": Key("bool", False, "add the geometric stiffness of the initial contact "
                         "forces (the file's fn, ft, else fn = kn x overlap) to the matrix, the "
                         "patches and the affine terms (docs/prestress.md); false: the paper's "
                         "model"),
    },
    "analysis": {
        "methods": Key("list[str]", ["global", "mean_field", "mean_field_exact"],
                       "what to compute: global (exact), mean_field (Eq. 21), "
                       "mean_field_exact (affine field over the actual contacts), "
                       "subassembly (Section 3)", choices=METHODS),
        "orders": Key("list[int]", [1, 2, 3, 4], "sub-assembly orders m (each >= 1)"),
        "predictors": Key("list[str]", ["stress", "energy"], "sub-assembly predictors: "
                          "stress (Eq. 2/19) and/or energy (Eqs. 5, 9)",
                          choices=("stress", "energy")),
        "stiffness": Key("list[str]", ["local"], "sub-assembly left-hand side: local (Eq. 16) "
                         "and/or average (Eqs. 22-24)", choices=("local", "average")),
        "singular": Key("str", "filter", "near-singular sub-assemblies: 'filter' (plain solve "
                        "on the filtered network) or 'pinv' (Moore-Penrose, Section 5.4)",
                        choices=("filter", "pinv")),
        "pinv_rcond": Key("float", 1e-10, "pseudo-inverse cut-off relative to the largest "
                          "singular value of each sub-assembly matrix"),
        "pin_particle": Key("int", -1, "packing index of the particle whose translations are "
                            "pinned in the global solve (-1: the first modelled particle)"),
        "residual_tol": Key("float", 1e-8, "largest acceptable equilibrium residual (Section 4 "
                            "measure) of the global solve; larger is reported with its cause"),
        "quantities": Key("list[str]", ["K", "G"], "what to compute: K (bulk modulus, one "
                          "loading), G (shear modulus, one loading), both, or tensor (the full "
                          "stiffness tensor and its anisotropy: three loadings)",
                          choices=("K", "G", "tensor")),
        "compare_exact": Key("bool", False, "also run the global solve when it is not among "
                             "the methods, to compare the predictions with the exact field "
                             "(error columns, sub-assembly deviation statistics); its rows "
                             "are not reported unless 'global' is a method"),
        "diagnostics": Key("bool", False, "sub-assembly: the condition number of every patch "
                           "and the eigenmode of the worst one (one eigenvalue pass over all "
                           "patches; counted in the row's time); global: the exact floppy-mode "
                           "count (floppy_modes_exact) also where no mechanism shows"),
    },
    "solver": {
        "options": Key("options", {}, "PETSc options for the global KSP, without the "
                       "'granfem_global_' prefix, e.g. {ksp_type = 'cg', pc_type = 'gamg'}; "
                       "the command line overrides them"),
    },
    "output": {
        "dir": Key("path", "results", "output directory"),
        "xdmf": Key("bool", False, "write XDMF + HDF5 fields (for ParaView) of every global "
                    "solve and sub-assembly order"),
    },
}


def _check(src, name: str, key: Key, value):
    kind = key.kind
    if kind.startswith("list["):
        if not isinstance(value, list):
            raise InputError(src, name, f"a list of {kind[5:-1]}, got {value!r}")
        inner = Key(kind[5:-1], None, key.doc, key.choices)
        return [_check(src, f"{name}[{i}]", inner, v) for i, v in enumerate(value)]
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(src, name, f"a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(src, name, f"a finite number, got {value!r}")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(src, name, f"an integer, got {value!r}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise InputError(src, name, f"true or false, got {value!r}")
    elif kind in ("str", "path"):
        if not isinstance(value, str):
            raise InputError(src, name, f"a string, got {value!r}")
    elif kind in ("options", "table"):
        if not isinstance(value, dict):
            what = "a table of PETSc options" if kind == "options" else "a table"
            raise InputError(src, name, f"{what}, got {value!r}")
        for k, v in value.items():
            if not isinstance(v, (str, int, float, bool)):
                raise InputError(src, f"{name}.{k}", f"a string or number, got {v!r}")
        return dict(value)
    if key.choices and value not in key.choices:
        raise InputError(src, name, f"one of {list(key.choices)}, got {value!r}")
    return value


def resolve(raw: dict, source="<scene>", base_dir: Path | None = None) -> dict:
    """Validate a parsed scene and fill in every default; paths become absolute."""
    base_dir = Path(os.path.abspath(base_dir or "."))
    scene = {}
    for section, value in raw.items():
        if section not in SCHEMA:
            raise InputError(source, section, f"a known section {sorted(SCHEMA)}")
        if not isinstance(value, dict):
            raise InputError(source, section, "a table")
        for name in value:
            if name not in SCHEMA[section]:
                raise InputError(source, f"{section}.{name}",
                                 f"a known key of [{section}]: {sorted(SCHEMA[section])}")
    for section, keys in SCHEMA.items():
        given = raw.get(section, {})
        scene[section] = {}
        for name, key in keys.items():
            value = given[name] if name in given else key.default
            if value is not None:
                value = _check(source, f"{section}.{name}", key, value)
                if key.kind == "path":
                    value = os.path.abspath(base_dir / value)  # a symlink keeps its name
            scene[section][name] = value
    _check_values(source, scene)
    return scene


STIFFNESS_LIMIT = 1e150  # products of two stiffnesses (element matrices) stay finite
MAX_TILE = 1024


def _check_values(src, scene):
    pk = scene["packing"]
    if (pk["file"] is None) == (pk["generate"] is None):
        raise InputError(src, "packing.file", "either a packing file or a [packing.generate] "
                         "table, not both or neither")
    if pk["generate"] is not None:
        from granfem.packing.params import resolve_params  # no numba
        try:
            pk["generate"] = resolve_params(pk["generate"])
        except ValueError as exc:
            raise InputError(src, "packing.generate", str(exc)) from None
    if pk["contacts_file"] is not None and pk["file"] is not None and not any(
            pk["file"].lower().endswith(e) for e in (".dump", ".lammpstrj", ".lammps")) \
            and not Path(pk["file"]).name.startswith("dump."):
        raise InputError(src, "packing.contacts_file", "a LAMMPS packing.file (a dump "
                         "custom: .dump, .lammpstrj, .lammps or dump.*) beside it")
    if pk["box"] and (len(pk["box"]) != 2 or min(pk["box"]) <= 0):
        raise InputError(src, "packing.box", f"two lengths > 0, got {pk['box']}")
    if not 0.0 <= pk["contact_tol"] < 1.0:
        raise InputError(src, "packing.contact_tol", f"in [0, 1), got {pk['contact_tol']}")
    tile = pk["tile"]
    if len(tile) != 2 or min(tile) < 1 or max(tile) > MAX_TILE:
        raise InputError(src, "packing.tile", f"two integers in [1, {MAX_TILE}], got {tile}")
    kn = scene["contact"]["kn"]
    if not 1.0 / STIFFNESS_LIMIT <= kn <= STIFFNESS_LIMIT:
        raise InputError(src, "contact.kn", f"> 0 and within [1e-150, 1e150], got {kn}")
    ratios = scene["contact"]["kt_over_kn"]
    if not ratios or min(ratios) < 0:
        raise InputError(src, "contact.kt_over_kn",
                         f"a non-empty list of ratios >= 0, got {ratios}")
    if max(ratios) * kn > STIFFNESS_LIMIT:
        raise InputError(src, "contact.kt_over_kn", f"kt = kt_over_kn * kn at most "
                         f"{STIFFNESS_LIMIT:g}, got {max(ratios) * kn:g}")
    an = scene["analysis"]
    if not an["methods"]:
        raise InputError(src, "analysis.methods", f"at least one of {list(METHODS)}")
    if not an["quantities"]:
        raise InputError(src, "analysis.quantities", "at least one of K, G, tensor")
    lists = [("contact", "kt_over_kn"), ("analysis", "methods"), ("analysis", "orders"),
             ("analysis", "predictors"), ("analysis", "stiffness"), ("analysis", "quantities")]
    for section, name in lists:
        values = scene[section][name]
        repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
        if repeated:
            raise InputError(src, f"{section}.{name}", f"each value once, got {repeated} "
                             f"more than once in {values}")
    if "subassembly" in an["methods"]:
        for name in ("orders", "predictors", "stiffness"):
            if not an[name]:
                raise InputError(src, f"analysis.{name}", "a non-empty list")
        if min(an["orders"]) < 1:
            raise InputError(src, "analysis.orders", f"orders >= 1, got {an['orders']}")
    if not 0 < an["pinv_rcond"] < 1:
        raise InputError(src, "analysis.pinv_rcond", f"in (0, 1), got {an['pinv_rcond']}")
    if an["residual_tol"] <= 0:
        raise InputError(src, "analysis.residual_tol", f"> 0, got {an['residual_tol']}")
    if an["pin_particle"] < -1:
        raise InputError(src, "analysis.pin_particle", f"-1 or a particle index >= 0, got "
                         f"{an['pin_particle']}")
    scene["solver"]["options"] = solver_options(src, scene["solver"]["options"],
                                                Path(scene["output"]["dir"]))


# -- what a scene may ask of PETSc ---------------------------------------------------------
# A scene is data: it never loads code and never writes outside its output folder. Its
# [solver] options go to the global KSP under the prefix granfem_global_ (the command line
# stays the user's own and is not checked).
OPTION_FAMILIES = ("ksp_", "pc_", "mat_")
# the inner solvers' prefixes (block Jacobi's blocks, multigrid's levels and coarse grid),
# each followed by an option of the families above: sub_pc_type, mg_levels_ksp_type
INNER_PREFIXES = ("sub_", "mg_levels_", "mg_coarse_")
FORBIDDEN_WORDS = ("python", "dll", "options_file", "debugger", "saws", "draw", "socket",
                   "matlab", "glvis", "yaml", "prefix_push", "prefix_pop", "help")
VIEWER_WORDS = ("view", "monitor", "converged_reason", "log")
VIEWER_TYPES = ("ascii", "binary", "hdf5", "vtk")
_NAME = re.compile(r"[a-z][a-z0-9_]*")
_INNER = re.compile("^(?:" + "|".join(INNER_PREFIXES) + ")+")
_TOKEN = re.compile(r"[A-Za-z0-9_.+\-]*")


def solver_options(src, options: dict, out_dir: Path) -> dict:
    """The scene's PETSc options, checked as data.

    Allowed: option names (without the prefix) of the families ksp_*, pc_*, mat_*, also
    behind the inner solvers' prefixes sub_, mg_levels_, mg_coarse_, whose
    values are numbers, booleans or plain words (``cg``, ``gamg``, ``1e-10``). Refused: any
    name or value that loads code or reaches outside (``*python*``, ``*dll*``,
    ``options_file``, debuggers, draw/socket/SAWs/Matlab/GLVis viewers). Viewer and
    monitor options (names with ``view``, ``monitor``, ``converged_reason``, ``log``) may
    print to standard output (value "" or true) or write a file of the output folder
    (``ascii:NAME``, ``binary:NAME``, ``hdf5:NAME``, ``vtk:NAME`` with NAME a relative path
    inside it), which is rewritten to that folder."""
    checked = {}
    for key, value in options.items():
        field = f"solver.options.{key}"
        if not _NAME.fullmatch(key) or not _inner(key).startswith(OPTION_FAMILIES):
            raise InputError(src, field, f"a PETSc option name of the families "
                             f"{', '.join(f + '*' for f in OPTION_FAMILIES)}, optionally "
                             f"after an inner solver's {', '.join(INNER_PREFIXES)} (lower "
                             f"case, without the leading '-' and the prefix)")
        text = str(value).lower() if not isinstance(value, bool) else ""
        bad = [w for w in FORBIDDEN_WORDS if w in key or w in text]
        if bad:
            raise InputError(src, field, f"an option that neither loads code nor reaches "
                             f"outside the run (a scene is data; '{bad[0]}' is refused; the "
                             f"command line may set it)")
        if isinstance(value, bool):
            checked[key] = ("" if value else "false") if _is_viewer(key) else value
        elif isinstance(value, (int, float)):
            checked[key] = value
        elif _is_viewer(key):
            checked[key] = _viewer_value(src, field, value, out_dir)
        elif _TOKEN.fullmatch(value):
            checked[key] = value
        else:
            raise InputError(src, field, f"a number, true/false or a plain word (letters, "
                             f"digits, _ . + -), got {value!r}")
    return checked


def _inner(key: str) -> str:
    """The option with its inner solvers' prefixes taken off (mg_levels_sub_pc_type ->
    pc_type)."""
    return _INNER.sub("", key)


def _is_viewer(key: str) -> bool:
    return any(w in key for w in VIEWER_WORDS)


def _viewer_value(src, field, value: str, out_dir: Path) -> str:
    """'' / 'stdout' / 'ascii' print; 'TYPE:NAME[:FORMAT]' writes NAME in the output folder."""
    if value in ("", "stdout", "ascii"):
        return value
    parts = value.split(":")
    vtype, name, rest = parts[0], (parts[1] if len(parts) > 1 else ""), parts[2:]
    if vtype not in ("",) + VIEWER_TYPES or not all(_TOKEN.fullmatch(p) for p in rest):
        raise InputError(src, field, f"a viewer of type {'/'.join(VIEWER_TYPES)} "
                         f"('TYPE:FILE[:FORMAT]'), got {value!r}")
    if not name:
        return value
    relative = Path(name)
    if relative.is_absolute() or ".." in relative.parts or not _TOKEN.fullmatch(
            name.replace("/", "")):
        raise InputError(src, field, f"a file name inside the output folder (relative, no "
                         f"'..'), got {name!r}")
    return ":".join([vtype, str(out_dir / relative), *rest])


def load(path) -> dict:
    """Read, validate and resolve a scene file."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "file", "an existing scene file (TOML)") from None
    except IsADirectoryError:
        raise InputError(path, "file", "a scene file (TOML), got a directory") from None
    except PermissionError:
        raise InputError(path, "file", "a readable scene file (permission denied)") from None
    except UnicodeDecodeError as exc:
        raise InputError(path, "file", f"UTF-8 text (TOML), got bytes that are not UTF-8 "
                         f"at offset {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, "file", f"valid TOML ({exc})") from None
    return resolve(with_base(path, raw), source=path, base_dir=path.parent)


# -- base scenes ---------------------------------------------------------------------------
# A scene may start from another: ``base = "other.toml"`` (a top-level key, relative to the
# scene). The base's tables are merged under the scene's: the scene wins key by key, tables
# (also [packing.generate] and [solver] options) merge recursively, any other value (a list
# included) is replaced whole. A base may have its own base; its relative paths are relative
# to the base file. The merged scene has no base key: scene.resolved.toml runs again as is.

def with_base(path, raw: dict, _chain: tuple = ()) -> dict:
    """The parsed scene ``raw`` of the file ``path`` merged over its chain of bases.

    A base that is missing, unreadable, not TOML or leads back to a scene of the chain is an
    InputError naming the file; a base's relative paths become absolute (relative to it)."""
    path = Path(os.path.abspath(path))
    if "base" not in raw:
        return raw
    name = raw["base"]
    if not isinstance(name, str) or not name:
        raise InputError(path, "base", f"the file name of a base scene (a string), got "
                         f"{name!r}")
    base_path = Path(os.path.abspath(path.parent / name))
    chain = (*_chain, path)
    if base_path in chain:
        cycle = " -> ".join(str(p) for p in (*chain[chain.index(base_path):], base_path))
        raise InputError(path, "base", f"a chain of base scenes without a cycle, got {cycle}")
    base = with_base(base_path, _read_base(path, base_path), chain)
    for section, keys in SCHEMA.items():  # the base's relative paths are relative to it
        table = base.get(section)
        for key_name, key in keys.items():
            if key.kind == "path" and isinstance(table, dict) \
                    and isinstance(table.get(key_name), str):
                table[key_name] = os.path.abspath(base_path.parent / table[key_name])
    return _merged(base, {k: v for k, v in raw.items() if k != "base"})


def _read_base(path: Path, base_path: Path) -> dict:
    """The parsed base scene ``base_path`` named by the scene ``path``."""
    try:
        return tomllib.loads(base_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "base", f"an existing scene file, {base_path} does not "
                         f"exist") from None
    except IsADirectoryError:
        raise InputError(path, "base", f"a scene file, {base_path} is a directory") from None
    except PermissionError:
        raise InputError(base_path, "file", "a readable scene file (permission denied)") \
            from None
    except UnicodeDecodeError as exc:
        raise InputError(base_path, "file", f"UTF-8 text (TOML), got bytes that are not "
                         f"UTF-8 at offset {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(base_path, "file", f"valid TOML ({exc})") from None


def _merged(base: dict, over: dict) -> dict:
    """``over`` merged over ``base``: tables recursively, ``over`` winning key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def fingerprint(scene: dict, content: str = "") -> str:
    """Hash of what determines each stiffness ratio's results: the scene without its
    output settings and its list of ratios (a finished ratio is reused when the list
    grows), and ``content``, a digest of the packing (the path alone would let a
    regenerated packing resume with old records)."""
    relevant = {k: v for k, v in scene.items() if k != "output"}
    relevant["contact"] = {k: v for k, v in relevant["contact"].items() if k != "kt_over_kn"}
    relevant["packing"] = {k: v for k, v in relevant["packing"].items()
                           if k not in ("file", "cache_dir")}
    text = json.dumps({"scene": relevant, "packing_content": content}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def to_toml(scene: dict) -> str:
    """The resolved scene as TOML (re-runnable)."""
    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {fmt(x)}" for k, x in v.items()) + "}"
        raise TypeError(v)

    lines = ["# resolved scene: every key with the value used (defaults filled in)"]
    for section, keys in scene.items():
        lines.append(f"\n[{section}]")
        lines += [f"{name} = {fmt(value)}" for name, value in keys.items() if value is not None]
    return "\n".join(lines) + "\n"


def describe() -> str:
    """The scene format, for --help."""
    out = []
    for section, keys in SCHEMA.items():
        out.append(f"  [{section}]")
        for name, key in keys.items():
            default = "(none)" if key.default is None else json.dumps(key.default)
            out.append(f"    {name} = {default}\n        {key.kind}: {key.doc}")
    return "\n".join(out)
