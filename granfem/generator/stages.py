"""The protocol's stages that every engine runs (granfem's DEM, :mod:`granfem.generator.dem`,
and LAMMPS, :mod:`granfem.generator.lammps`): the compressions (the ``stages`` of
:mod:`granfem.generator.params`, then to the target pressure) and the final state as a packing
file with its forces, filter mask, parameters, the generator's versions and statistics
(:mod:`granfem.generator.statistics`). The run itself is
:func:`granfem.generator.protocol.generate`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import llvmlite
import numba
import numpy as np

from granfem.dimension import dimension
from granfem.generator.params import PROTOCOL_VERSION, GenerationError
from granfem.generator.statistics import packing_statistics
from granfem.packing.filtering import filter_contacts
from granfem.packing.io import Packing
from granfem.solvers.threads import threading_metadata

if TYPE_CHECKING:  # the engines: granfem's DEM, or LAMMPS's LammpsDEM with the same methods
    from granfem.generator.dem import DEM


def set_friction(dem: DEM, mu: float, kt: float):
    """Friction of the next stage; the tangential springs start from zero when it changes."""
    if (dem.mu, dem.kt) != (mu, kt):
        dem.set_friction(mu, kt)


def _compress_stage(dem: DEM, p, progress, label, edot, alpha, eta_end=None, p_end=None):
    """Compress at the rate ``edot`` until the packing fraction reaches ``eta_end`` or the
    dynamic pressure ``p_end`` (tested every ``compress_check_steps``)."""
    chunk = p["compress_check_steps"]
    while True:
        steps = chunk
        if eta_end is not None:  # the steps to eta_end exactly, eta ~ (1 - edot dt)^(-2 k)
            need = math.log(eta_end / dem.packing_fraction()) / (-2.0 * math.log1p(-edot * dem.dt))
            steps = max(1, min(chunk, math.ceil(need - 1e-9)))
        dem.run(steps, damping="local", alpha=alpha, servo="rate", edot=[-edot, -edot])
        eta = dem.packing_fraction()
        progress(f"compress{label}: steps {dem.steps} eta {eta:.4f} mu {dem.mu:g} "
                 f"P {dem.pressure:.3e}")
        if p_end is not None and dem.pressure >= p_end:
            return
        if eta_end is not None and eta >= eta_end * (1 - 1e-12):
            return
        if eta > 0.95:
            raise GenerationError("generate", "pressure", f"an end the compression{label} "
                                  f"reaches below eta 0.95 (pressure {p_end}, eta {eta_end})")


def compress(dem: DEM, p, progress):
    """The stages, then the final compression to the target pressure (skipped when a stage
    has already overshot it)."""
    dem.set_masses(uniform=False)
    for i, st in enumerate(p["stages"]):
        kt = st.get("kt_ratio", p["kt_ratio"] if p["kt_ratio"] > 0 else 0.5) if st["mu"] > 0 else 0
        set_friction(dem, st["mu"], kt * p["kn"])
        _compress_stage(dem, p, progress, f" stage {i}", st["edot"], st.get("alpha", p["alpha"]),
                        eta_end=st.get("eta"), p_end=st.get("pressure"))
    set_friction(dem, p["mu"], p["kt_ratio"] * p["kn"])
    if dem.pressure < p["pressure"]:
        _compress_stage(dem, p, progress, "", p["edot"], p["alpha"], p_end=p["pressure"])


def generator_versions() -> dict:
    """What made a file: the protocol's version and the compiler that ran the DEM (the
    trajectories are reproducible bit for bit only with the same numba and LLVM)."""
    return {"protocol": PROTOCOL_VERSION, "numba": numba.__version__,
            "llvmlite": llvmlite.__version__, "numpy": np.__version__}


def to_packing(dem: DEM, p: dict, elapsed=0.0, history=(), generator="granfem.generator.generate",
               extra_attrs=None) -> Packing:
    """The final state as a packing file: every geometric contact with its forces, the
    filter's mask, the parameters, the generator's versions and the statistics."""
    contacts, shift, fn, ft = dem.contacts()
    attrs = {"generator": generator, "params": p, "generator_versions": generator_versions(),
             "threading": threading_metadata(),
             "relaxations": list(history), "steps": int(dem.steps),
             "time_s": float(elapsed), "force_convention":
                 "fn > 0 repulsive normal force; ft = f.t with f the force on p by q, "
                 "t = (-n_2, n_1), n = l/|l|, l = x[q] + shift*box - x[p]; moment on p = r_p ft"}
    attrs.update(extra_attrs or {})
    packing = Packing(dem.box.copy(), dem.x.copy(), dem.r.copy(), contacts, shift,
                      extra={"fn": fn, "ft": ft}, attrs=attrs, source="<generate>")
    packing.validate()
    packing.extra["filter_keep"] = filter_contacts(len(dem.r), contacts,
                                                   dimension(packing.dim)).keep
    for k, v in packing_statistics(packing).items():
        attrs[f"stat_{k}"] = v
    return packing
