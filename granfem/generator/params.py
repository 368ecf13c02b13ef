"""Parameters of the packing generator: defaults, presets, validation, the protocol's version.

Every key is checked here, before a DEM step is taken: a bad value is a
:class:`GenerationParamError` (a ``ValueError``) whose message starts with the key.

Protocol keys (units: mean diameter 1, kn 1, density 1):

``stages``
    compressions run before the final one, in order: a list of tables
    ``{mu, edot, eta}`` (compress with friction ``mu`` at the rate ``edot`` until the packing
    fraction reaches ``eta``) or ``{mu, edot, pressure}`` (until the dynamic pressure reaches
    ``pressure``; above the target it is an overshoot that the search then unloads), each
    optionally with its own ``kt_ratio`` and ``alpha`` (local damping); ``mu = 0`` is
    frictionless (kt = 0).
``mu``, ``kt_ratio``, ``edot``, ``alpha``
    friction, tangential stiffness (kt / kn), strain rate and local damping of the final
    compression to ``pressure``; ``mu`` and ``kt_ratio`` also hold in the relaxation to
    static equilibrium (``protocol = "frictionless"``: mu = kt = 0).
``threads``
    threads of the numba DEM's step (:mod:`granfem.generator.dem_parallel`; 1: the serial
    kernels). The physics is the same; the order of the force sums, hence the chaotic
    trajectory, depends on it, so a packing is reproduced bit for bit with the same value.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers

from granfem.errors import InputError

# Bump when a change to the generator (DEM, protocol, search, stopping rule) changes what a
# set of parameters makes: the cache key includes it, so an old cached packing is not reused.
PROTOCOL_VERSION = 2

PSDS = ("lognormal", "uniform")
PROTOCOLS = ("frictionless", "frictional")
ENGINES = ("numba", "lammps")

# The paper's assemblies (Section 4), calibrated on 2,000-disk runs over three seeds
# (docs/packings.md). G353: friction mu = 0.5 during a fast compression to its pressure (the
# paper's Gamma, rattlers and filtered fraction; eta of the disks with contacts 0.76, of all
# disks 0.80). G408, G429: frictionless compressions to two pressures. G408f: G408's Gamma
# with friction (mu = 0.1) during the compression, a frictional history at the same Gamma.
PRESETS = {
    "G353": {"protocol": "frictional", "pressure": 5e-3, "mu": 0.5, "kt_ratio": 0.5,
             "edot": 2e-3, "compress_check_steps": 20, "p_tol": 0.02},
    "G408": {"protocol": "frictionless", "pressure": 3e-4, "mu": 0.0, "kt_ratio": 0.0,
             "edot": 2e-4},
    "G408f": {"protocol": "frictional", "pressure": 6.5e-3, "mu": 0.1, "kt_ratio": 0.5,
              "edot": 2e-3, "compress_check_steps": 20, "p_tol": 0.02},
    "G429": {"protocol": "frictionless", "pressure": 3.6e-3, "mu": 0.0, "kt_ratio": 0.0,
             "edot": 2e-4},
}

DEFAULTS = {
    "n": 2000, "psd": "lognormal", "cv": 0.25, "d_max": 0.0, "mean_diameter": 1.0, "seed": 1,
    "protocol": "frictionless", "engine": "numba", "stages": [],
    "pressure": 1e-4, "mu": 0.0, "kt_ratio": 0.0, "kn": 1.0, "edot": 1e-3, "eta0": 0.4,
    "alpha": 0.7, "compress_check_steps": 500, "tol": 1e-6, "p_tol": 0.05, "dt_frac": 0.15,
    "fire_dt_max": 3.0, "max_relax_steps": 400000, "max_iterations": 40, "coarse_tol": 1e-3,
    "jam_check_steps": 10000, "jam_overshoot": 3.0, "jam_bump": 0.01, "threads": 1,
}

# (lower bound, lower inclusive, upper bound, upper inclusive) of every number
_RANGES = {
    "n": (3, True, math.inf, False),
    "seed": (0, True, 2 ** 32 - 1, True),
    "cv": (0.0, True, 0.5, False),
    "d_max": (0.0, True, math.inf, False),
    "mean_diameter": (0.0, False, math.inf, False),
    "pressure": (0.0, False, math.inf, False),
    "mu": (0.0, True, math.inf, False),
    "kt_ratio": (0.0, True, math.inf, False),
    "kn": (0.0, False, math.inf, False),
    "edot": (0.0, False, 0.1, True),
    "eta0": (0.0, False, 0.7, True),
    "alpha": (0.0, True, 1.0, False),
    "compress_check_steps": (1, True, math.inf, False),
    "tol": (0.0, False, 1.0, True),
    "p_tol": (0.0, False, 1.0, False),
    "dt_frac": (0.0, False, 0.5, True),
    "fire_dt_max": (0.0, False, 20.0, True),
    "max_relax_steps": (1, True, math.inf, False),
    "max_iterations": (1, True, math.inf, False),
    "coarse_tol": (0.0, False, 1.0, True),
    "jam_check_steps": (1, True, math.inf, False),
    "jam_overshoot": (1.0, True, math.inf, False),
    "jam_bump": (0.0, True, 0.1, True),
    "threads": (1, True, 256, True),
}
_INTEGERS = {"n", "seed", "compress_check_steps", "max_relax_steps", "max_iterations",
             "jam_check_steps", "threads"}
_STAGE_KEYS = {"mu", "edot", "eta", "pressure", "kt_ratio", "alpha"}


class GenerationParamError(ValueError):
    """A bad generation parameter; ``key`` names it, the message starts with it."""

    def __init__(self, key, expected, got):
        self.key = key
        super().__init__(f"{key}: {expected}, got {got!r}")


class GenerationError(InputError, RuntimeError):
    """A generation that cannot end as its parameters ask (no static state found, a gas that
    cannot be placed): ``GenerationError(source, key, expected)``, a one-line error naming
    the parameter to change (a RuntimeError too, for callers that catch those)."""


def params_digest(params: dict) -> str:
    """A short hash of the fully resolved parameters and of :data:`PROTOCOL_VERSION`: what
    a generated packing, its cache file and its checkpoint belong to."""
    text = json.dumps({"protocol_version": PROTOCOL_VERSION, "params": resolve_params(params)},
                      sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _number(key, value, integer=False, bounds=None):
    kind = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise GenerationParamError(key, kind, value)
    value = float(value)
    if not math.isfinite(value):
        raise GenerationParamError(key, f"a finite {kind[2:] if integer else 'number'}", value)
    if integer:
        if value != int(value):
            raise GenerationParamError(key, "an integer", value)
        value = int(value)
    if bounds is not None:
        lo, lo_in, hi, hi_in = bounds
        if not ((value >= lo if lo_in else value > lo) and (value <= hi if hi_in else value < hi)):
            interval = (("[" if lo_in else "(") + f"{lo:g}, {hi:g}" + ("]" if hi_in else ")"))
            raise GenerationParamError(key, f"{kind} in {interval}", value)
    return value


def _stage(i, stage, protocol):
    key = f"stages[{i}]"
    if not isinstance(stage, dict):
        raise GenerationParamError(key, "a table {mu, edot, eta} or {mu, edot, pressure}", stage)
    unknown = set(stage) - _STAGE_KEYS
    if unknown:
        raise GenerationParamError(f"{key}.{sorted(unknown)[0]}",
                                   f"one of {sorted(_STAGE_KEYS)}", sorted(unknown)[0])
    if ("eta" in stage) == ("pressure" in stage):
        raise GenerationParamError(key, "exactly one end, eta or pressure", stage)
    out = {}
    for name in ("mu", "edot"):
        if name not in stage:
            raise GenerationParamError(f"{key}.{name}", "a value (the stage's own)", None)
    for name, value in stage.items():
        bounds = (0.0, False, 0.95, False) if name == "eta" else _RANGES[name]
        out[name] = _number(f"{key}.{name}", value, bounds=bounds)
    if protocol == "frictionless" and out["mu"] > 0:
        raise GenerationParamError(f"{key}.mu", "0 with protocol = 'frictionless'", out["mu"])
    return out


def resolve_params(params: dict | None = None) -> dict:
    """Defaults, then the preset named by ``params['preset']`` (if any), then ``params``;
    every value checked (:class:`GenerationParamError` naming the key)."""
    if params is not None and not isinstance(params, dict):
        raise GenerationParamError("params", "a table (JSON object) of parameters", params)
    params = dict(params or {})
    out = {k: (list(v) if isinstance(v, list) else v) for k, v in DEFAULTS.items()}
    preset = params.get("preset")
    if preset is not None:
        if preset not in PRESETS:
            raise GenerationParamError("preset", f"one of {sorted(PRESETS)}", preset)
        out.update(PRESETS[preset])
    unknown = set(params) - set(DEFAULTS) - {"preset"}
    if unknown:
        raise GenerationParamError(sorted(unknown)[0], f"a known key (unknown generation "
                                   f"parameters {sorted(unknown)}; known: {sorted(DEFAULTS)} "
                                   f"and 'preset')", sorted(unknown)[0])
    explicit = {k: v for k, v in params.items() if k != "preset"}
    out.update(explicit)
    for key, choices in (("protocol", PROTOCOLS), ("psd", PSDS), ("engine", ENGINES)):
        if out[key] not in choices:
            raise GenerationParamError(key, f"one of {list(choices)}", out[key])
    for key, bounds in _RANGES.items():
        out[key] = _number(key, out[key], integer=key in _INTEGERS, bounds=bounds)
    if out["protocol"] == "frictionless":
        for key in ("mu", "kt_ratio"):
            if key in explicit and out[key] != 0.0:
                raise GenerationParamError(key, "0 with protocol = 'frictionless' (friction "
                                           "needs protocol = 'frictional')", out[key])
        out["mu"], out["kt_ratio"] = 0.0, 0.0
    if not isinstance(out["stages"], (list, tuple)):
        raise GenerationParamError("stages", "a list of tables", out["stages"])
    out["stages"] = [_stage(i, s, out["protocol"]) for i, s in enumerate(out["stages"])]
    return out
