"""The registry of methods: each method is one :class:`Method`, registered by its module.

A method says, in one place, everything the rest of granfem needs to know of it (as a
PETSc KSP type is one implementation plus one ``KSPRegister`` call):

- its ``name`` (a value of ``analysis.methods``) and one line of documentation;
- its scene keys (``keys``: entries of the ``[analysis]`` schema, with their defaults,
  kinds, allowed values and documentation; granfem.scene and ``--help`` follow from them)
  and ``check``, the checks of their values that a kind cannot say;
- the rows it reports (``axes``): each axis is a record column and the values it takes,
  from a scene key (``orders`` -> ``order``) or fixed (both predictors of a field); the
  rows are the product of the axes, and a finished row is reused on resume;
- what it ``needs`` from the per-ratio context (granfem.methods.ratio.RatioStudy), set up
  before it runs and charged to its rows' time: ``system`` (the contacts' kinematics),
  ``matrix`` (the assembled global matrix), ``kernels`` (the native patch kernels, once
  per process), ``exact`` (the exact field: the global solve); and what it ``uses`` when
  the scene computes it anyway (``exact``: deviations from the exact field), uncharged;
- what it reports beyond the moduli (``columns``: its CSV columns, in order);
- whether its value bounds the exact one, and which way (``bounds``: predictor ->
  :class:`Bound`); a row that violates its bound is flagged, whatever the method;
- ``compute(study, rows)``: a generator that yields the records of the requested rows,
  batch by batch; each batch's wall time (and the set-up it needs) becomes its rows'
  ``wall_s``. A method that provides the exact field has ``exact(study)`` too.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

from granfem.keys import Key

PREDICTORS = ("stress", "energy")  # Eq. 19 (the stress of the field) and Eqs. 5, 9 (its energy)
NEEDS = ("system", "matrix", "kernels", "exact")  # what a method may ask the RatioStudy for
HEAD = ("kt_over_kn", "method")  # every record's identity starts with these
MODULI = ("K", "G", "nu", "Y", "error_K", "error_G", "wall_s")  # every record's values
TAIL = ("flags",)  # what is suspicious about a row (its bounds, the method's own checks)


def predicted(response, predictor: str):
    """The moduli of a field response (granfem.moduli.FieldResponse) by ``predictor``."""
    return {"stress": response.stress_based, "energy": response.energy_based}[predictor]


@dataclass(frozen=True)
class Axis:
    """One dimension of a method's rows: a record column and the values it takes, listed by
    the ``[analysis]`` key ``key`` or fixed (``values``). ``show`` formats a value for the
    log (None: not shown in the row's label), ``file`` for field-file names (None: the
    fields do not depend on it)."""

    column: str
    key: str | None = None
    values: tuple = ()
    show: str | None = "{}"
    file: str | None = "{}"

    def of(self, scene) -> list:
        return list(scene["analysis"][self.key]) if self.key else list(self.values)


@dataclass(frozen=True)
class Bound:
    """The value bounds the exact one from ``side`` ("upper" or "lower"), by ``source``."""

    side: str
    source: str

    def violated(self, value: float, exact: float, scale: float) -> bool:
        """Beyond the exact value by more than round-off (relative 1e-9, and 1e-12 of a
        reference ``scale`` for a zero exact value)."""
        slack = abs(exact) * 1e-9 + 1e-12 * abs(scale)
        return value < exact - slack if self.side == "upper" else value > exact + slack


@dataclass(frozen=True)
class Method:
    name: str
    doc: str
    compute: Callable  # compute(study, rows) -> iterator of lists of records
    keys: dict[str, Key] = field(default_factory=dict)
    check: Callable | None = None  # check(source, analysis) raises InputError
    axes: tuple[Axis, ...] = ()
    needs: tuple[str, ...] = ()
    uses: tuple[str, ...] = ()
    columns: tuple[str, ...] = ()
    bounds: dict[str, Bound] = field(default_factory=dict)
    exact: Callable | None = None  # exact(study) -> the exact solution (granfem.methods.exact)
    modelled: Callable | None = None  # modelled(scene) -> {what: how} for the log and metadata

    def rows(self, scene) -> list[dict]:
        """The rows a scene asks of this method: one per combination of its axes' values."""
        axes = self.axes
        return [dict(zip((a.column for a in axes), values))
                for values in itertools.product(*(a.of(scene) for a in axes))]

    def label(self, record) -> str:
        """The row's name in the log: the method and its shown axes (``subassembly m=2
        local``)."""
        parts = [a.show.format(record[a.column]) for a in self.axes if a.show is not None]
        return " ".join([self.name, *parts])

    def file_parts(self, row) -> list[str]:
        """The row's part of its field-file names (granfem.output.folder.field_stem)."""
        return [a.file.format(row[a.column]) for a in self.axes if a.file is not None]


_METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add ``method``; its name, scene keys and record columns must not clash."""
    if method.name in _METHODS:
        raise ValueError(f"method {method.name!r} is registered already")
    unknown = set(method.needs + method.uses) - set(NEEDS)
    if unknown:
        raise ValueError(f"method {method.name!r}: unknown needs {sorted(unknown)}; one of "
                         f"{NEEDS}")
    for other in _METHODS.values():
        for key in set(method.keys) & set(other.keys):
            if method.keys[key] != other.keys[key]:
                raise ValueError(f"method {method.name!r}: analysis.{key} is {other.name}'s")
    if method.exact is not None and exact_method() is not None:
        raise ValueError(f"method {method.name!r}: {exact_method().name} gives the exact field")
    _METHODS[method.name] = method
    return method


def unregister(name: str) -> None:
    del _METHODS[name]


def lookup(name: str) -> Method:
    return _METHODS[name]


def registered() -> list[Method]:
    """Every method, in the order of registration (the order they run in)."""
    return list(_METHODS.values())


def names() -> tuple[str, ...]:
    return tuple(_METHODS)


def exact_method() -> Method | None:
    """The method that gives the exact field (the global solve), if one is registered."""
    return next((m for m in _METHODS.values() if m.exact is not None), None)


def scene_keys() -> dict[str, Key]:
    """The ``[analysis]`` keys of every method (a key two methods share is listed once)."""
    keys = {}
    for method in _METHODS.values():
        keys.update(method.keys)
    return keys


def row_keys() -> set[str]:
    """The ``[analysis]`` keys that list rows (adding a value adds rows: resume computes
    only those), as opposed to settings that change every row."""
    return {a.key for m in _METHODS.values() for a in m.axes if a.key}


def merged(sequences) -> tuple:
    """The union of ``sequences`` keeping each one's order (a topological merge; ties in
    the order of first appearance)."""
    nodes = list(dict.fromkeys(x for s in sequences for x in s))
    after = {x: set() for x in nodes}
    for s in sequences:
        for a, b in zip(s, s[1:]):
            after[b].add(a)
    out = []
    while nodes:
        ready = next((x for x in nodes if not after[x] - set(out)), nodes[0])
        out.append(ready)
        nodes.remove(ready)
    return tuple(out)


def key_columns() -> tuple[str, ...]:
    """A record's identity: kt_over_kn, method and every method's axes."""
    return HEAD + merged([tuple(a.column for a in m.axes) for m in _METHODS.values()])


def columns() -> tuple[str, ...]:
    """The results.csv columns: the identity, the moduli, what each method reports, flags."""
    own = merged([m.columns for m in _METHODS.values()])
    return key_columns() + MODULI + tuple(c for c in own if c not in MODULI + TAIL) + TAIL


def row(name: str, **values) -> dict:
    """A selector of ``name``'s records (``row("subassembly", order=2)``), checked against
    the registry: the method exists and each value is one of its axes."""
    method = lookup(name)
    columns = {a.column for a in method.axes}
    unknown = set(values) - columns
    if unknown:
        raise KeyError(f"{name} rows have no {sorted(unknown)}; their axes are "
                       f"{sorted(columns)}")
    return {"method": name, **values}
