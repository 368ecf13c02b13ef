"""Small random frictionless packings by energy minimisation, in d dimensions (3D spheres
are what it is for: packings to work with while the 3D DEM generator is built).

The model (O'Hern, Silbert, Liu & Nagel, PRE 68, 011306, 2003): N soft spheres with
lognormal radii (std/mean 0.25 as the 2D packings, :func:`granfem.generator.gas.lognormal_radii`)
in a periodic cube, a harmonic repulsion on overlapping pairs,

    E = sum_c k_n delta_c^2 / 2,   delta_c = r_p + r_q - |l| > 0,   f_n = k_n delta_c,

with k_n = 1, and no friction. Energy minima are found with FIRE (the one controller of
:mod:`granfem.generator.fire`; unit masses, numpy forces on a Verlet list from scipy's
cKDTree, :func:`granfem.packing.neighbours.periodic_pairs`).

The protocol finds the solid fraction phi whose energy minimum has the target pressure,
near jamming: from a random (overlapping) gas at ``start_fraction`` the box is compressed
affinely in steps of ``fraction_step``, each state minimised from the last, until the
minimum carries a pressure; then phi is bisected (while the lower bracket is unjammed) or
found by the secant of P(phi) (P grows linearly above jamming for harmonic spheres) between
the brackets, until |P / P_target - 1| <= ``pressure_rtol``. A minimum is converged when
Section 4's force residual (:func:`granfem.model.equilibrium.residual`: max_p |F^p| over the
mean normal force) is at most ``residual_tol``, and counts as unjammed when its pressure is
below ``UNJAMMED`` x the target.

The packing: contacts are the overlapping pairs (p < q) with their periodic image, ``fn``
the overlap (k_n = 1), ``ft`` zero (frictionless; (M,) in 2D, (M, d) in 3D). Rattlers are
left in (the model removes them). ``attrs`` record the parameters and the statistics:
solid fraction, pressure P = sum_c f_n |l| / (d V), Section 4's residual, the coordination
2 M / N over the non-rattlers (particles left after removing, to a fixed point, those with
fewer than d + 1 contacts: the frictionless count), the rattler fraction, FIRE's steps.

    .venv/bin/python -m granfem.generator.minimise --n 2000 --dim 3 --seed 1 -o FILE.h5
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from granfem.dimension import dimension
from granfem.generator.fire import FireAction, FireParams, fire_state, fire_update
from granfem.generator.gas import lognormal_radii
from granfem.model.equilibrium import residual
from granfem.packing.io import Packing, tangential_force_shape, write_packing
from granfem.packing.neighbours import periodic_pairs

KN = 1.0  # the harmonic stiffness: forces and pressures are in units of k_n
UNJAMMED = 1e-4  # a minimum whose pressure is below this x the target is unjammed
FIRE = FireParams(dt_max=0.4, dt_min=1e-3)  # unit masses, k_n = 1, mean diameter 1
DT_START = 0.1  # FIRE's first step (JAX-MD's soft-sphere defaults: 0.1 and 0.4)
SKIN = 0.3  # Verlet skin, in mean radii: the list is rebuilt when a particle moves half of it
CHECK_EVERY = 25  # FIRE steps between two residual checks


@dataclass(frozen=True)
class MinimiseParams:
    """What a packing is made from (all in the packing's attrs)."""

    n: int = 2000                  # particles
    dim: int = 3                   # dimension d
    seed: int = 1                  # radii and initial positions
    radius_cv: float = 0.25        # std/mean of the lognormal radii (as the 2D packings)
    mean_diameter: float = 1.0
    pressure: float = 1e-4         # target P / k_n (k_n per length^(d - 2))
    pressure_rtol: float = 0.05    # |P / target - 1| accepted
    residual_tol: float = 1e-9     # Section 4's force residual of a converged minimum
    start_fraction: float = 0.45   # solid fraction of the initial gas (below jamming)
    fraction_step: float = 0.02    # compression step until the minimum carries a pressure
    max_steps: int = 2_000_000     # FIRE steps per minimisation
    max_minimisations: int = 80


class MinimisationError(RuntimeError):
    """The protocol did not reach its target within its limits."""


@dataclass
class State:
    """Positions (N, d) in a periodic cube of side ``length``; radii fixed."""

    x: np.ndarray
    r: np.ndarray
    length: float

    @property
    def box(self) -> np.ndarray:
        return np.full(self.x.shape[1], self.length)

    def fraction(self) -> float:
        d = self.x.shape[1]
        return float(np.sum(dimension(d).ball_measure(self.r)) / self.length**d)

    def rescale(self, fraction: float) -> None:
        """Affine compression (or dilation) of the centres and the box to ``fraction``."""
        d = self.x.shape[1]
        factor = (self.fraction() / fraction) ** (1.0 / d)
        self.x *= factor
        self.length *= factor


def overlaps(x, r, box, pi, pj):
    """For candidate pairs (pi, pj): the nearest-image branch vectors l = x_j - x_i, their
    lengths and overlaps delta = r_i + r_j - |l| (negative: apart)."""
    l = x[pj] - x[pi]
    l -= box * np.rint(l / box)
    length = np.sqrt(np.einsum("mi,mi->m", l, l))
    return l, length, r[pi] + r[pj] - length


def forces(x, r, box, pi, pj):
    """Resultant forces (N, d) of the harmonic repulsion, the overlapping pairs' mask, their
    normal forces f_n = k_n delta and branch lengths, and the energy."""
    n, d = x.shape
    l, length, delta = overlaps(x, r, box, pi, pj)
    on = delta > 0.0
    fn = KN * delta[on]
    push = (fn / length[on])[:, None] * l[on]  # force on j by i (along +l), -push on i
    i, j = pi[on], pj[on]
    f = np.empty((n, d))
    for a in range(d):
        f[:, a] = (np.bincount(j, push[:, a], minlength=n)
                   - np.bincount(i, push[:, a], minlength=n))
    return f, on, fn, length[on], 0.5 * KN * float(np.sum(delta[on] ** 2))


def pressure(fn, length, volume, d) -> float:
    """P = -tr(sigma) / d with sigma = (1/V) sum f l (tension positive): sum f_n |l| / (d V)."""
    return float(np.sum(fn * length) / (d * volume))


def minimise(state: State, params: MinimiseParams) -> dict:
    """FIRE to an energy minimum at fixed box: until Section 4's force residual is at most
    ``residual_tol`` or the pressure shows the state unjammed. Returns its measures."""
    x, r = state.x, state.r
    n, d = x.shape
    box = state.box
    volume = state.length**d
    mean_r = float(r.mean())
    skin = SKIN * mean_r
    v = np.zeros_like(x)
    fire = fire_state(DT_START, FIRE)
    pi, pj, _ = periodic_pairs(x, r, box, skin)
    since = np.zeros_like(x)  # displacement since the list was built
    f, on, fn, length, energy = forces(x, r, box, pi, pj)
    ratio, p = np.inf, 0.0
    for step in range(1, params.max_steps + 1):
        dt = fire[0]["dt"]
        power = float(np.sum(f * v))
        v += dt * f
        action, alpha = fire_update(fire, FIRE, power)
        if action == FireAction.MIX:
            vv, ff = float(np.sum(v * v)), float(np.sum(f * f))
            if ff > 0.0:
                v *= 1.0 - alpha
                v += alpha * math.sqrt(vv / ff) * f
        elif action == FireAction.STOP:
            v[:] = 0.0
        dt = fire[0]["dt"]
        x += dt * v
        since += dt * v
        if np.max(np.einsum("ni,ni->n", since, since)) > (0.5 * skin) ** 2:
            x %= box
            pi, pj, _ = periodic_pairs(x, r, box, skin)
            since[:] = 0.0
        f, on, fn, length, energy = forces(x, r, box, pi, pj)
        if step % CHECK_EVERY == 0:
            p = pressure(fn, length, volume, d)
            if p < UNJAMMED * params.pressure:
                break
            ratio = residual(f, None, fn, mean_r)[0]
            if ratio <= params.residual_tol:
                break
    else:
        raise MinimisationError(f"FIRE did not converge in {params.max_steps} steps: force "
                                f"residual {ratio:.3g} > {params.residual_tol:g} at pressure "
                                f"{p:.3g}")
    x %= box
    p = pressure(fn, length, volume, d)
    return {"steps": step, "pressure": p, "energy": energy,
            "residual": residual(f, None, fn, mean_r)[0] if len(fn) else 0.0,
            "jammed": p >= UNJAMMED * params.pressure}


def non_rattlers(n: int, contacts: np.ndarray, d: int) -> np.ndarray:
    """Particles left after removing, to a fixed point, those with fewer than d + 1 contacts
    (a frictionless particle needs d + 1 to be held)."""
    keep = np.ones(n, dtype=bool)
    while True:
        live = keep[contacts[:, 0]] & keep[contacts[:, 1]]
        count = np.bincount(contacts[live].ravel(), minlength=n)
        drop = keep & (count < d + 1)
        if not drop.any():
            return keep
        keep &= ~drop


def to_packing(state: State, params: MinimiseParams, record: dict) -> Packing:
    """The minimum as a packing: overlapping pairs with their images, f_n the overlap."""
    x, r, box = state.x, state.r, state.box
    n, d = x.shape
    pi, pj, _ = periodic_pairs(x, r, box, 0.0)
    l, length, delta = overlaps(x, r, box, pi, pj)
    on = delta > 0.0
    pi, pj, l = pi[on], pj[on], l[on]
    shift = np.rint((x[pi] + l - x[pj]) / box).astype(np.int64)  # l = x_j + shift box - x_i
    contacts = np.column_stack([pi, pj]).astype(np.int64)
    fn = KN * delta[on]
    keep = non_rattlers(n, contacts, d)
    held = keep[contacts[:, 0]] & keep[contacts[:, 1]]
    attrs = {"generator": "granfem.generator.minimise", "params": asdict(params), "kn": KN,
             "solid_fraction": state.fraction(), "pressure": record["pressure"],
             "pressure_target": params.pressure, "residual_force": record["residual"],
             "coordination_non_rattlers": float(2.0 * held.sum() / max(keep.sum(), 1)),
             "rattler_fraction": float(1.0 - keep.mean()), "contacts": int(len(contacts)),
             "energy": record["energy"], "fire_steps": record["steps"],
             "minimisations": record["minimisations"], "wall_s": record["wall_s"]}
    return Packing(box=box.copy(), x=x.copy(), r=r.copy(), contacts=contacts, shift=shift,
                   extra={"fn": fn, "ft": np.zeros(tangential_force_shape(len(fn), d))},
                   attrs=attrs, source=f"granfem.generator.minimise seed {params.seed}"
                   ).validate()


def make_packing(params: MinimiseParams = MinimiseParams(), log=None) -> Packing:
    """A random frictionless packing at the target pressure (module docstring)."""
    start = time.perf_counter()
    rng = np.random.default_rng(params.seed)
    r = lognormal_radii(params.n, params.mean_diameter, params.radius_cv, params.seed)
    state = State(x=np.zeros((params.n, params.dim)), r=r, length=1.0)
    state.length = (np.sum(dimension(params.dim).ball_measure(r))
                    / params.start_fraction) ** (1.0 / params.dim)
    state.x = rng.uniform(0.0, state.length, (params.n, params.dim))
    target, steps = params.pressure, 0
    low, high = (state.fraction(), 0.0), None  # brackets (phi, P) below and above the target
    for count in range(1, params.max_minimisations + 1):
        record = minimise(state, params)
        steps += record["steps"]
        phi, p = state.fraction(), record["pressure"]
        if log:
            log(f"minimisation {count}: phi {phi:.6f} P {p:.4g} residual "
                f"{record['residual']:.2g} steps {record['steps']}")
        if abs(p / target - 1.0) <= params.pressure_rtol and record["jammed"]:
            record.update(steps=steps, minimisations=count,
                          wall_s=time.perf_counter() - start)
            return to_packing(state, params, record)
        if p < target:
            low = (phi, p)
        else:
            high = (phi, p)
        if high is None:
            nxt = phi + params.fraction_step
        elif low[1] <= UNJAMMED * target:  # the lower bracket is unjammed: bisect
            nxt = 0.5 * (low[0] + high[0])
        else:  # P(phi) is linear above jamming: the secant between the brackets
            nxt = low[0] + (target - low[1]) * (high[0] - low[0]) / (high[1] - low[1])
            nxt = min(max(nxt, low[0] + 0.01 * (high[0] - low[0])),
                      high[0] - 0.01 * (high[0] - low[0]))
        state.rescale(nxt)
    raise MinimisationError(f"no minimum within {params.pressure_rtol:g} of the pressure "
                            f"{target:g} in {params.max_minimisations} minimisations")


def main(argv=None, defaults: MinimiseParams = MinimiseParams(), output: str | None = None):
    """The command line: make a packing and write it (``-o``)."""
    parser = argparse.ArgumentParser(
        description="A random frictionless packing of soft spheres (or disks, --dim 2) by "
                    "FIRE energy minimisation to a target pressure near jamming "
                    "(granfem.generator.minimise).")
    for name, value in asdict(defaults).items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value,
                            help=f"(default {value})")
    parser.add_argument("-o", "--output", default=output, required=output is None,
                        help="the packing file to write (.h5)" +
                             (f" (default {output})" if output else ""))
    args = parser.parse_args(argv)
    params = MinimiseParams(**{k: getattr(args, k) for k in asdict(defaults)})
    packing = make_packing(params, log=print)
    path = write_packing(args.output, packing)
    a = packing.attrs
    print(f"{path}: {packing.n_particles} particles, {packing.n_contacts} contacts, phi "
          f"{a['solid_fraction']:.4f}, P {a['pressure']:.4g}, z (non-rattlers) "
          f"{a['coordination_non_rattlers']:.3f}, rattlers {a['rattler_fraction']:.3f}, "
          f"residual {a['residual_force']:.2g}, {a['fire_steps']} FIRE steps, "
          f"{a['wall_s']:.1f} s")
    return path


if __name__ == "__main__":
    main()
