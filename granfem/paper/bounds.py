"""A lower bound on K from the packing's own contact forces (minimum complementary energy).

The forces a static packing carries, {fn^c, ft^c} (the file's, from the DEM), balance every
particle (Eq. 1) and produce the stress sigma^s = (1/A) sum f l (Eq. 2), nearly isotropic with
pressure p_s = (1/2A) sum_c fn^c |l^c|. Scaled by lambda they are a statically admissible
field for the isotropic stress lambda p_s I of the linear model with the same contacts, whose
complementary energy density is

    Pi* = (lambda^2 / 2A) sum_c ( fn^c^2 / kn + ft^c^2 / kt ).

The true response to that stress has complementary energy p^2 / (2K) (Eqs. 18-19: tr sigma =
2K tr eps), and the true field minimises it among admissible ones (Kruyt & Rothenburg 2002),
so for every kt/kn

    K  >=  K_s(kt)  =  ( sum_c fn^c |l^c| )^2 / ( 4 A sum_c ( fn^c^2 / kn + ft^c^2 / kt ) ),

(the deviatoric part of sigma^s only adds to the true energy: the bound stands). With K(kt)
<= K_affine (the uniform strain over the actual contacts, Eq. 9), K(1)/K(kt -> 0) <=
K_affine / K_s(0). For a frictionless packing (ft = 0) K_s does not depend on kt: K(0) is held
up by the contact forces, and K_s / K_affine = <fn |l|>^2 / (<fn^2> <l^2>) (about 2/3 for our
packings). For a frictional one the normal forces alone do not balance: K_s(kt) falls like
kt as kt -> 0, from kt/kn ~ <ft^2>/<fn^2> down, and nothing holds K(0) up. The bound needs the
forces in equilibrium on the modelled network: ``imbalance`` says how far they are from it
(Section 4's measure of the normal and tangential forces together, on the network after
filtering; the filter's removed contacts carried force): above BALANCE_TOL the forces are
no admissible field of the modelled network and no bound is given.
"""

from __future__ import annotations

import numpy as np

BALANCE_TOL = 1e-3  # Section 4's criterion of a static packing: resultants below 0.1 % of <fn>


def stored_forces(network):
    """(fn, ft) of the network's contacts from the packing file, or None."""
    extra = network.packing.extra
    if "fn" not in extra or "ft" not in extra:
        return None
    return extra["fn"][network.contact_id], extra["ft"][network.contact_id]


def imbalance(network, normal_only: bool = False) -> float:
    """Largest resultant force of the stored forces on a modelled particle over the mean
    |fn| (the tangential part left out with ``normal_only``)."""
    fn, ft = stored_forces(network)
    dim = network.dim
    f = -fn[:, None] * network.normal
    if not normal_only:
        f = f + dim.to_cartesian(np.column_stack(
            [np.zeros_like(fn), dim.tangential_components(ft, network.tangent)]),
            network.normal, network.tangent)
    resultant = np.zeros((network.n_nodes, dim.d))
    np.add.at(resultant, network.contacts[:, 0], f)
    np.add.at(resultant, network.contacts[:, 1], -f)
    return float(np.linalg.norm(resultant, axis=1).max() / np.mean(np.abs(fn)))


def bulk_lower_bound(network, kt_over_kn, kn: float = 1.0) -> np.ndarray:
    """K_s(kt)/kn of the module docstring for each kt/kn (kt = 0: the normal forces only,
    a bound only if they balance alone, i.e. ft = 0)."""
    fn, ft = stored_forces(network)
    kt = np.asarray(kt_over_kn, dtype=float) * kn
    load = np.sum(fn * network.length) ** 2 / (4.0 * network.area)
    with np.errstate(divide="ignore"):
        tangential = np.where(kt > 0, np.sum(ft**2) / np.where(kt > 0, kt, 1.0),
                              np.where(np.any(ft != 0), np.inf, 0.0))
    return load / (np.sum(fn**2) / kn + tangential) / kn


def summary(network, kt_over_kn=(0.0, 1e-4, 1e-2, 1.0)) -> dict | None:
    """The bound at a few ratios, the balance of the forces, and K_affine/K_s(0)."""
    if stored_forces(network) is None:
        return None
    from granfem.moduli import uniform_strain_isotropic

    fn, ft = stored_forces(network)
    balanced = imbalance(network) <= BALANCE_TOL
    bound = bulk_lower_bound(network, kt_over_kn)
    affine = uniform_strain_isotropic(network, 1.0, 0.0).K
    return {"kt_over_kn": list(kt_over_kn), "balanced": balanced,
            "K_lower": bound.tolist() if balanced else None,
            "K_eq21": affine, "imbalance": imbalance(network),
            "imbalance_normal_only": imbalance(network, normal_only=True),
            "ft2_over_fn2": float(np.mean(ft**2) / np.mean(fn**2)),
            "ratio_limit": affine / bound[0] if balanced and bound[0] > 0 else None}
