"""Scenes: a TOML file that says what to model and what to compute.

The schema below, with the keys each method registers (granfem.methods.registry), is the
single source of truth: defaults, types, allowed values and the documentation printed by
``python -m granfem --help`` (:func:`schema`). An unknown key or a value of the
wrong type is an InputError naming the key. Relative paths are relative to the scene file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tomllib
from pathlib import Path

from granfem.dimension import QUANTITIES, SUPPORTED
from granfem.errors import InputError
from granfem.keys import Key
from granfem.methods import registry
from granfem.model.element import LEVER_ARMS

SCHEMA: dict[str, dict[str, Key]] = {
    "packing": {
        "file": Key("path", None, "packing file: granfem's .h5/.npz (README 'Packing files'), "
                    "a LAMMPS dump (.dump, .lammpstrj) or an 'x y r' text file (.txt, .csv, "
                    ".dat, .xyr); give either file or [packing.generate]"),
        "generate": Key("table", None, "[packing.generate] table: make the packing with "
                        "granfem's DEM (keys of granfem.generator.generate, e.g. preset = "
                        "'G353', n = 2000, seed = 1); cached in cache_dir by its parameters"),
        "cache_dir": Key("path", "packings", "where generated packings are cached (relative "
                         "to the scene; outside the output folder, so that scenes share them; "
                         "the log names the file)"),
        "contact_tol": Key("float", 1e-6, "LAMMPS/text files: contacts are pairs with "
                           "|l| <= (r_p + r_q)(1 + contact_tol)"),
        "contacts_file": Key("path", None, "LAMMPS dump custom: a 'dump local' file of the "
                             "same timestep holding the contacts as LAMMPS saw them (atom "
                             "ids, forces), used instead of detecting them by overlap"),
        "box": Key("list[float]", [], "text files: (Lx, Ly) of the periodic box, or (Lx, "
                   "Ly, Lz) for 'x y z r' spheres (Yade's export), if the file does not "
                   "give it"),
        "filter": Key("bool", True, "apply the Section 4 filtering of unstable contacts"),
        "tile": Key("list[int]", [1, 1], "tile the periodic packing kx x ky (x kz in 3D) "
                    "times: one count per axis of the packing"),
    },
    "contact": {
        "kn": Key("float", 1.0, "normal contact stiffness k_n (moduli are reported / k_n)"),
        "kt_over_kn": Key("list[float]", [0.5], "stiffness ratios k_t/k_n to compute, each >= 0"),
        "lever_arm": Key("str", "radius", "lever arm of the tangential force: 'radius' (Eq. 14, "
                         "the paper) or 'contact_point' (R^p |l|/(R^p+R^q))",
                         choices=LEVER_ARMS),
        "prestress": Key("bool", False, "add the geometric stiffness of the initial contact "
                         "forces (the file's fn, ft, else fn = kn x overlap) to the matrix, the "
                         "patches and the affine terms (docs/prestress.md); false: the paper's "
                         "model"),
    },
    "analysis": {  # and the keys of each method (granfem.methods.registry, see schema())
        "methods": Key("list[str]", ["global", "mean_field", "mean_field_exact"],
                       "what to compute (the registered methods)"),
        "quantities": Key("list[str]", ["K", "G"], "what to compute: K (bulk modulus, one "
                          "loading), G (shear modulus: the paper's one pure shear in 2D, five "
                          "deviatoric loadings in 3D for the isotropic G), both, or tensor "
                          "(the full stiffness tensor and its anisotropy: 3 loadings in 2D, "
                          "6 in 3D; docs/three_d.md)",
                          choices=QUANTITIES),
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


def schema() -> dict[str, dict[str, Key]]:
    """The whole schema: SCHEMA with ``analysis.methods`` choosing among the registered
    methods and every method's own ``[analysis]`` keys."""
    methods = registry.registered()
    doc = "what to compute: " + "; ".join(f"{m.name}, {m.doc}" for m in methods)
    analysis = {**SCHEMA["analysis"],
                "methods": Key("list[str]", SCHEMA["analysis"]["methods"].default, doc,
                               choices=registry.names()),
                **registry.scene_keys()}
    return {**SCHEMA, "analysis": analysis}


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
    scene, full = {}, schema()
    for section, value in raw.items():
        if section not in full:
            raise InputError(source, section, f"a known section {sorted(full)}")
        if not isinstance(value, dict):
            raise InputError(source, section, "a table")
        for name in value:
            if name not in full[section]:
                raise InputError(source, f"{section}.{name}",
                                 f"a known key of [{section}]: {sorted(full[section])}")
    for section, keys in full.items():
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
        from granfem.generator.params import resolve_params  # no numba
        try:
            pk["generate"] = resolve_params(pk["generate"])
        except ValueError as exc:
            raise InputError(src, "packing.generate", str(exc)) from None
    if pk["contacts_file"] is not None and pk["file"] is not None and not any(
            pk["file"].lower().endswith(e) for e in (".dump", ".lammpstrj", ".lammps")) \
            and not Path(pk["file"]).name.startswith("dump."):
        raise InputError(src, "packing.contacts_file", "a LAMMPS packing.file (a dump "
                         "custom: .dump, .lammpstrj, .lammps or dump.*) beside it")
    if pk["box"] and (len(pk["box"]) not in SUPPORTED or min(pk["box"]) <= 0):
        raise InputError(src, "packing.box", f"one length > 0 per axis "
                         f"({' or '.join(map(str, SUPPORTED))} of them), got {pk['box']}")
    if not 0.0 <= pk["contact_tol"] < 1.0:
        raise InputError(src, "packing.contact_tol", f"in [0, 1), got {pk['contact_tol']}")
    tile = pk["tile"]
    if len(tile) not in SUPPORTED or min(tile) < 1 or max(tile) > MAX_TILE:
        raise InputError(src, "packing.tile", f"one integer in [1, {MAX_TILE}] per axis "
                         f"({' or '.join(map(str, SUPPORTED))} of them), got {tile}")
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
        raise InputError(src, "analysis.methods", f"at least one of {list(registry.names())}")
    if not an["quantities"]:
        raise InputError(src, "analysis.quantities", f"at least one of {', '.join(QUANTITIES)}")
    lists = [("contact", "kt_over_kn")] + [  # every list of [analysis]: methods, orders, ...
        ("analysis", name) for name, key in schema()["analysis"].items()
        if key.kind.startswith("list[")]
    for section, name in lists:
        values = scene[section][name]
        repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
        if repeated:
            raise InputError(src, f"{section}.{name}", f"each value once, got {repeated} "
                             f"more than once in {values}")
    for method in registry.registered():  # each method checks its keys' values
        if method.check is not None:
            method.check(src, an)
    scene["solver"]["options"] = solver_options(src, scene["solver"]["options"],
                                                Path(scene["output"]["dir"]))


# -- what a scene may ask of PETSc ---------------------------------------------------------
# A scene is data: it never loads code and never reaches a file outside its output folder.
# Its [solver] options go to the global KSP under the prefix granfem_global_ (the command
# line stays the user's own and is not checked).
OPTION_FAMILIES = ("ksp_", "pc_", "mat_")
# the inner solvers' prefixes (block Jacobi's blocks, multigrid's levels and coarse grid),
# each followed by an option of the families above: sub_pc_type, mg_levels_ksp_type
INNER_PREFIXES = ("sub_", "mg_levels_", "mg_coarse_")
FORBIDDEN_WORDS = ("python", "dll", "options_file", "debugger", "saws", "draw", "socket",
                   "matlab", "glvis", "yaml", "prefix_push", "prefix_pop", "help")
VIEWER_WORDS = ("view", "monitor", "converged_reason", "converged_rate", "log")
VIEWER_TYPES = ("ascii", "binary", "hdf5", "vtk")
# options of PETSc 3.18 (the names in its library, read for this list) that write files of
# their own choosing, in the working or the system's temporary folder, whatever their value:
# MUMPS's out-of-core folder, the matrix dumped when a factorisation fails
# (matrix_factor_error.N), PCMG's binaryoutput, PCASM/PCGASM's subdomains written to a file
# named by the value, PCNN's coarse matrix
FILE_OPTIONS = ("mat_mumps_ooc_tmpdir", "mat_factor_dump_on_error", "pc_mg_dump_binary",
                "pc_asm_print_subdomains", "pc_gasm_print_subdomains",
                "pc_nn_save_coarse_matrix")
# MUMPS's Fortran output units ICNTL(1) errors, (2) diagnostics, (3) global information: a
# unit <= 0 prints nothing and 6 is standard output; any other unit is a file fort.N in the
# working folder. ICNTL(22) = 1 is out-of-core: factors written to the temporary folder.
MUMPS_UNITS = (1, 2, 3)
MUMPS_STDOUT_UNIT = 6
MUMPS_OUT_OF_CORE = 22
_NAME = re.compile(r"[a-z][a-z0-9_]*")
_INNER = re.compile("^(?:" + "|".join(INNER_PREFIXES) + ")+")
_TOKEN = re.compile(r"[A-Za-z0-9_.+\-]*")
_FILE_PART = re.compile(r"[A-Za-z0-9_+][A-Za-z0-9_.+\-]*")  # no hidden name, no leading '-'
# anywhere an inner solver's prefix puts it: pc_bddc_dirichlet_mat_mumps_icntl_2 too
_MUMPS_ICNTL = re.compile(r"(?:^|_)mat_mumps_icntl_(\d+)$")


def solver_options(src, options: dict, out_dir: Path) -> dict:
    """The scene's PETSc options, checked as data.

    Allowed: option names (without the prefix) of the families ksp_*, pc_*, mat_*, also
    behind the inner solvers' prefixes sub_, mg_levels_, mg_coarse_, whose
    values are numbers, booleans or plain words (``cg``, ``gamg``, ``1e-10``). Refused: any
    name or value that loads code or reaches outside (``*python*``, ``*dll*``,
    ``options_file``, debuggers, draw/socket/SAWs/Matlab/GLVis viewers), the options that
    write files of their own (``FILE_OPTIONS``), MUMPS output units other than none
    (<= 0) or standard output (6) and MUMPS out-of-core. A viewer (an option whose name has
    ``view``, ``monitor``, ``converged_reason``, ``converged_rate``, ``log``, or any value
    ``TYPE[:...]`` with TYPE a viewer type) prints to standard output (value "" or true) or
    writes a file of the output folder: ``ascii:NAME``, ``binary:NAME``, ``hdf5:NAME``,
    ``vtk:NAME`` with NAME relative (sub-folders allowed, made at run time), never hidden,
    never one of granfem's own files, and inside the folder with symlinks followed. The
    checked options keep NAME as given (relative, so a resolved scene runs again);
    :func:`petsc_options` makes the paths for PETSc."""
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
        _check_file_routes(src, field, _inner(key), value)
        if isinstance(value, bool):
            checked[key] = ("" if value else "false") if _is_viewer(key) else value
        elif isinstance(value, (int, float)):
            checked[key] = value
        elif _is_viewer(key) or value.split(":")[0].lower() in VIEWER_TYPES:
            checked[key] = _viewer_value(src, field, value, Path(out_dir))
        elif _TOKEN.fullmatch(value):
            checked[key] = value
        else:
            raise InputError(src, field, f"a number, true/false or a plain word (letters, "
                             f"digits, _ . + -), got {value!r}")
    return checked


def _check_file_routes(src, field, option: str, value) -> None:
    """Refuse the options that name a file, a Fortran unit or an out-of-core folder."""
    if any(option == name or option.endswith("_" + name) for name in FILE_OPTIONS):
        raise InputError(src, field, "an option that writes no file of its own (PETSc "
                         "or the solver would write outside the output folder)")
    icntl = _MUMPS_ICNTL.search(option)
    if not icntl or int(icntl[1]) not in MUMPS_UNITS + (MUMPS_OUT_OF_CORE,):
        return
    number = value if isinstance(value, int) and not isinstance(value, bool) else None
    if isinstance(value, str) and re.fullmatch(r"[+-]?\d+", value.strip()):
        number = int(value)
    if int(icntl[1]) == MUMPS_OUT_OF_CORE:
        if number != 0:
            raise InputError(src, field, f"0: MUMPS out-of-core (ICNTL({MUMPS_OUT_OF_CORE})"
                             f" = 1) writes its factors outside the output folder, got "
                             f"{value!r}")
    elif number is None or not (number <= 0 or number == MUMPS_STDOUT_UNIT):
        raise InputError(src, field, f"a MUMPS output unit that is no file: <= 0 (none) or "
                         f"{MUMPS_STDOUT_UNIT} (standard output); unit N writes fort.N in "
                         f"the working folder, got {value!r}")


def _inner(key: str) -> str:
    """The option with its inner solvers' prefixes taken off (mg_levels_sub_pc_type ->
    pc_type)."""
    return _INNER.sub("", key)


def _is_viewer(key: str) -> bool:
    return any(w in key for w in VIEWER_WORDS)


def _viewer_value(src, field, value: str, out_dir: Path) -> str:
    """'' / 'stdout' / 'ascii' / 'ascii::FORMAT' print; 'TYPE:NAME[:FORMAT...]' writes NAME
    in the output folder (kept relative; an absolute NAME inside the folder, as older
    resolved scenes hold, becomes relative)."""
    if value in ("", "stdout"):
        return value
    parts = value.split(":")
    vtype, name, rest = parts[0], (parts[1] if len(parts) > 1 else ""), parts[2:]
    if vtype not in ("",) + VIEWER_TYPES or not all(_TOKEN.fullmatch(p) for p in rest):
        raise InputError(src, field, f"a viewer of type {'/'.join(VIEWER_TYPES)} "
                         f"('TYPE:FILE[:FORMAT]'), got {value!r}")
    if not name:
        if vtype in ("", "ascii"):
            return value  # standard output
        raise InputError(src, field, f"'{vtype}:FILE' with a file name: without one PETSc "
                         f"writes its default file in the working folder, got {value!r}")
    relative = _relative_name(src, field, name, out_dir)
    _inside(src, field, relative, out_dir, vtype)
    return ":".join([vtype, relative, *rest])


def _relative_name(src, field, name: str, out_dir: Path) -> str:
    path = Path(name)
    if path.is_absolute():  # a resolved scene of an older granfem
        try:
            path = Path(os.path.normpath(path)).relative_to(os.path.normpath(
                os.path.abspath(out_dir)))
        except ValueError:
            raise InputError(src, field, f"a file name inside the output folder "
                             f"{out_dir}, got {name!r}") from None
    from granfem.output.folder import OWN_FILES

    parts = path.parts
    if not parts or not all(_FILE_PART.fullmatch(p) for p in parts):
        raise InputError(src, field, f"a file name inside the output folder (relative, "
                         f"parts of letters, digits, _ . + - not starting with '.' or '-'), "
                         f"got {name!r}")
    if parts[0] in OWN_FILES:
        raise InputError(src, field, f"a file that is not one of granfem's own "
                         f"({', '.join(OWN_FILES)}), got {name!r}")
    return "/".join(parts)


def _viewer_files(vtype: str, relative: str) -> list[str]:
    """The files a viewer writes: a binary viewer also writes NAME.info."""
    return [relative, relative + ".info"] if vtype == "binary" else [relative]


def _inside(src, field, relative: str, out_dir: Path, vtype: str) -> None:
    """Every file of the viewer lies inside the output folder once symlinks are followed."""
    if ":" in os.path.abspath(out_dir):
        raise InputError(src, field, f"an output folder whose path has no ':' for a viewer "
                         f"file (PETSc splits the value at ':'), got {out_dir}")
    top = os.path.realpath(out_dir)
    for name in _viewer_files(vtype, relative):
        target = os.path.realpath(os.path.join(out_dir, name))
        if os.path.commonpath([top, target]) != top or target == top:
            raise InputError(src, field, f"a file inside the output folder {out_dir}; "
                             f"{name!r} leads to {target} (a symlink)")
        if os.path.isfile(target) and os.stat(target).st_nlink > 1:
            raise InputError(src, field, f"a file of the output folder alone; {name!r} has "
                             f"other names (a hard link: writing it writes them)")


def petsc_options(scene: dict) -> dict:
    """The scene's [solver] options as PETSc reads them, viewer files ready to be opened.

    Run on rank 0 before PETSc sees the options (through ``granfem.errors.agreed``, so a
    failure is every rank's error): each viewer file's folder is made inside the output
    folder, the path is checked again with symlinks followed (one planted since the scene
    was read is refused), and the file is opened for appending, so that PETSc, which
    opens it on rank 0 only, cannot fail there alone. Returns the options with each viewer
    file an absolute path."""
    out_dir = Path(scene["output"]["dir"])
    src = "scene"
    options = {}
    for key, value in scene["solver"]["options"].items():
        field = f"solver.options.{key}"
        parts = value.split(":") if isinstance(value, str) else []
        if len(parts) < 2 or not parts[1] or parts[0] not in ("",) + VIEWER_TYPES:
            options[key] = value
            continue
        relative = _relative_name(src, field, parts[1], out_dir)
        for name in _viewer_files(parts[0], relative):
            path = out_dir / name
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                _inside(src, field, name, out_dir, "ascii")
                if path.exists() and not path.is_file():
                    raise InputError(src, field, f"a file name, but {path} is a folder")
                os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644))
            except OSError as exc:
                raise InputError(src, field, f"a viewer file that can be written: {path} "
                                 f"({exc.strerror or exc})") from None
        options[key] = ":".join([parts[0], str(out_dir / relative), *parts[2:]])
    return options


def load(path) -> dict:
    """Read, validate and resolve a scene file (UTF-8, a byte-order mark allowed)."""
    path = Path(path)
    return resolve(with_base(path, _read_scene(path)), source=path, base_dir=path.parent)


def _read_scene(path: Path) -> dict:
    """The parsed TOML of a scene (or base) file; an InputError naming it otherwise."""
    try:
        if not path.is_file():  # a device (/dev/zero) or a pipe would be read forever
            what = ("an existing scene file (TOML)" if not path.exists() else
                    "a scene file (TOML), got a directory" if path.is_dir() else
                    "a regular scene file (TOML), got a device, pipe or socket")
            raise InputError(path, "file", what)
        raw = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except PermissionError:
        raise InputError(path, "file", "a readable scene file (permission denied)") from None
    except OSError as exc:
        raise InputError(path, "file", f"a readable scene file ({exc.strerror or exc})") \
            from None
    except UnicodeDecodeError as exc:
        raise InputError(path, "file", f"UTF-8 text (TOML), got bytes that are not UTF-8 "
                         f"at offset {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, "file", f"valid TOML ({exc})") from None
    except RecursionError:
        raise InputError(path, "file", "valid TOML nested to a sane depth (tables or arrays "
                         "nested too deeply to parse)") from None
    return raw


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
    if not base_path.exists():
        raise InputError(path, "base", f"an existing scene file, {base_path} does not exist")
    return _read_scene(base_path)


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
    """The scene format, for --help (a method's keys say whose they are)."""
    owner = {name: m.name for m in registry.registered() for name in m.keys}
    out = []
    for section, keys in schema().items():
        out.append(f"  [{section}]")
        for name, key in keys.items():
            default = "(none)" if key.default is None else json.dumps(key.default)
            whose = f" (method {owner[name]})" if section == "analysis" and name in owner else ""
            out.append(f"    {name} = {default}\n        {key.kind}{whose}: {key.doc}")
    return "\n".join(out)
