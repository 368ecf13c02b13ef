"""FIRE, the Fast Inertial Relaxation Engine (Bitzek et al., PRL 97, 170201, 2006): one
controller for every caller (the DEM relaxation of :mod:`granfem.generator.dem`, serial
and threaded, :mod:`granfem.generator.dem_parallel`).

FIRE is damped dynamics whose velocities are mixed towards the force direction,
``v <- (1 - alpha) v + alpha |v| F / |F|``, while the power ``P = F . v`` stays positive; after
``n_min`` positive steps in a row the time step grows by ``f_inc`` (up to ``dt_max``) and
``alpha`` shrinks by ``f_alpha``; on a negative power the velocities are zeroed, the step
shrinks by ``f_dec`` (down to ``dt_min``) and ``alpha`` restarts at ``alpha_start``.

The constants are a :class:`FireParams` (immutable, the published defaults except ``dt_max``
and ``dt_min``, which are in the caller's time unit) and the state a one-element structured
array of :data:`FIRE_STATE` (``dt``, ``alpha``, ``n_positive``) that numba kernels update in
place, as JAX-MD's ``FireDescentState``. The velocity update itself depends on the caller's
degrees of freedom and masses; :func:`fire_update` tells it what to do.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numba import njit


class FireParams(NamedTuple):
    """FIRE's constants (Bitzek et al. 2006: f_inc 1.1, f_dec 0.5, alpha_start 0.1,
    f_alpha 0.99, n_min 5)."""

    dt_max: float
    dt_min: float
    alpha_start: float = 0.1
    f_inc: float = 1.1
    f_dec: float = 0.5
    f_alpha: float = 0.99
    n_min: int = 5


FIRE_STATE = np.dtype([("dt", np.float64), ("alpha", np.float64), ("n_positive", np.int64)])


class FireAction(IntEnum):
    """What :func:`fire_update` asks the caller to do with its velocities."""

    KEEP = 0  # zero power: leave them
    MIX = 1  # mix them towards the force with the returned alpha
    STOP = 2  # set them to zero


def fire_state(dt: float, params: FireParams) -> np.ndarray:
    """A fresh state: step ``dt``, alpha = alpha_start, no positive step yet."""
    state = np.zeros(1, dtype=FIRE_STATE)
    state[0]["dt"] = dt
    state[0]["alpha"] = params.alpha_start
    return state


@njit(cache=True)
def fire_update(state, params, power):
    """Advance FIRE's controller after a step whose power is ``power``.

    Returns ``(action, alpha)``: on a positive power :data:`FireAction.MIX` with the alpha to
    mix with (the one before this update), on a negative one :data:`FireAction.STOP`.
    ``state[0].dt`` is the step to use from now on."""
    s = state[0]
    if power > 0.0:
        alpha = s.alpha
        s.n_positive += 1
        if s.n_positive > params.n_min:
            s.dt = min(s.dt * params.f_inc, params.dt_max)
            s.alpha *= params.f_alpha
        return FireAction.MIX, alpha
    if power < 0.0:
        s.dt = max(s.dt * params.f_dec, params.dt_min)
        s.alpha = params.alpha_start
        s.n_positive = 0
        return FireAction.STOP, 0.0
    return FireAction.KEEP, 0.0


@njit(cache=True, inline="always")
def fire_mixing(alpha, vv, ff):
    """The factor of F in ``v <- (1 - alpha) v + factor F``: alpha |v| / |F| (0 without
    force), from the squared norms ``vv`` and ``ff`` in the caller's metric."""
    if ff > 0.0:
        return alpha * np.sqrt(vv) / np.sqrt(ff)
    return 0.0


@njit(cache=True, inline="always")
def fire_velocities(v, w, r, F, T, action, a, sc, rotations, lo, hi):
    """FIRE's velocity update of particles lo..hi-1 after :func:`fire_update`: on
    :data:`FireAction.MIX` ``v <- (1 - a) v + sc F`` (and the spins, in the metric of the
    kick, when ``rotations``), on :data:`FireAction.STOP` all at rest."""
    if action == FireAction.MIX:
        for i in range(lo, hi):
            v[i, 0] = (1.0 - a) * v[i, 0] + sc * F[i, 0]
            v[i, 1] = (1.0 - a) * v[i, 1] + sc * F[i, 1]
            if rotations:
                w[i] = (1.0 - a) * w[i] + sc * T[i] / (r[i] * r[i])
    elif action == FireAction.STOP:
        for i in range(lo, hi):
            v[i, 0] = 0.0
            v[i, 1] = 0.0
            w[i] = 0.0
