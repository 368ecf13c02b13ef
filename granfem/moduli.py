"""Macroscopic stress, energy and elastic moduli from a particle field (Section 2, Eqs. 2-21).

The loadings are those of Eq. 18 and the relations between stress, energy and moduli
those of the network's dimension (granfem.dimension). Stress-based moduli use Eq. 2
with Eq. 19; energy-based ones the energy density of Eq. 5 with Pi = M eps_ij eps_ij
(Eq. 9; eps_ij eps_ij = 2 for both Eq. 18 loadings in 2D). A field may carry any subset of
the loadings: K alone gives the bulk modulus, G alone the shear modulus, all of them (K, G
and S in 2D) the full stiffness tensor. Fields are numpy arrays of a rank's owned DOFs
(granfem.solvers.assembly).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace

import numpy as np
from mpi4py import MPI

from granfem.dimension import Dimension
from granfem.model.element import contact_forces


@dataclass(frozen=True)
class Moduli:
    """Bulk and shear moduli and the Young's modulus and Poisson ratio of Eq. 20 in the
    dimension ``dim`` (granfem.dimension; None where the loading was not solved: Y
    and nu need both, and the dimension)."""

    K: float | None
    G: float | None
    dim: Dimension | None = dataclasses.field(default=None, compare=False)

    @property
    def nu(self) -> float | None:
        if self.K is None or self.G is None or self.dim is None:
            return None
        return self.dim.poisson_ratio(self.K, self.G)

    @property
    def Y(self) -> float | None:
        if self.K is None or self.G is None or self.dim is None:
            return None
        return self.dim.young_modulus(self.K, self.G)

    def scaled(self, factor: float) -> Moduli:
        """The moduli divided by ``factor`` (e.g. kn, for moduli in units of kn)."""
        return replace(self, K=None if self.K is None else self.K / factor,
                       G=None if self.G is None else self.G / factor)

    def as_dict(self) -> dict:
        return {"K": self.K, "G": self.G, "nu": self.nu, "Y": self.Y}


def stress(system, delta: np.ndarray) -> np.ndarray:
    """sigma_ij = (1/A) sum_c f_i^c l_j^c (Eq. 2) over all contacts, summed over ranks."""
    nw = system.network
    c = system.owned
    force = nw.dim.to_cartesian(contact_forces(system.springs, delta), nw.normal[c],
                                nw.tangent[c])
    local = np.einsum("mi,mj->ij", force, nw.branch[c])
    return system.comm.allreduce(local, op=MPI.SUM) / nw.area


def energy_density(system, delta: np.ndarray) -> float:
    """Pi = (1/2A) sum_c f_i^c Delta_i^c (Eq. 5), summed over ranks."""
    local = 0.5 * float(np.sum(system.springs * delta**2))
    return system.comm.allreduce(local, op=MPI.SUM) / system.network.area


def bulk_shear_from_stress(sigma: dict, dim) -> Moduli:
    """Eq. 19 for the loadings of Eq. 18 with alpha_mag = 1 (those of ``sigma``); G the mean
    over the dimension's shear loadings (granfem.dimension.Dimension.shear_modulus)."""
    shear = all(name in sigma for name in dim.shear_loadings)
    return Moduli(K=dim.bulk_from_stress(sigma["K"]) if "K" in sigma else None,
                  G=dim.shear_modulus(sigma=sigma) if shear else None, dim=dim)


def bulk_shear_from_energy(energy: dict, dim) -> Moduli:
    """Eq. 9: Pi = M eps_ij eps_ij (in 2D eps_ij eps_ij = 2 for both loadings of Eq. 18)."""
    shear = all(name in energy for name in dim.shear_loadings)
    return Moduli(K=dim.bulk_from_energy(energy["K"]) if "K" in energy else None,
                  G=dim.shear_modulus(energy=energy) if shear else None, dim=dim)


def isotropic_projection(c_voigt: np.ndarray, dim):
    """Nearest isotropic tensor (K, G) and the relative distance to it (Mandel form,
    granfem.dimension.Dimension.isotropic_projection)."""
    bulk, shear, anisotropy = dim.isotropic_projection(c_voigt)
    return Moduli(K=bulk, G=shear, dim=dim), anisotropy


def uniform_strain_isotropic(network, kn: float, kt: float) -> Moduli:
    """Eq. 21: K/kn = c_A <l^2>/4, G/kn = c_A (1 + kt/kn) <l^2>/8, c_A = contacts per area
    (its d-dimensional Voigt form: granfem.dimension)."""
    c_a = network.n_contacts / network.area
    mean_l2 = float(np.mean(network.length**2)) if network.n_contacts else 0.0
    bulk, shear = network.dim.uniform_strain(c_a, mean_l2, kn, kt)
    return Moduli(K=bulk, G=shear, dim=network.dim)


@dataclass
class FieldResponse:
    """Everything Section 2.2 derives from one field {U*, Omega*} for every loading."""

    sigma: dict            # loading -> d x d stress (Eq. 2)
    energy: dict           # loading -> Pi (Eq. 5)
    stress_based: Moduli   # Eq. 19
    energy_based: Moduli   # Eq. 9
    tensor: np.ndarray | None  # Voigt stiffness (needs every loading of the dimension)
    anisotropy: float | None


def evaluate(system, fields: dict) -> FieldResponse:
    """Stress, energy and moduli of a field: ``fields`` maps loading name -> fluctuation
    (owned-DOF array, None for the mean field). K and/or G give those moduli; all the
    dimension's loadings add the full tensor."""
    dim = system.network.dim
    loadings = dim.loadings
    sigma, energy = {}, {}
    for name, field in fields.items():
        delta = system.relative_displacement(loadings[name], field)
        sigma[name], energy[name] = stress(system, delta), energy_density(system, delta)
        if getattr(system, "prestress", None) is not None:  # contact.prestress: the turning
            extra_sigma, extra_energy = system.prestress_terms(loadings[name], field)
            sigma[name] = sigma[name] + extra_sigma  # of the initial forces (model/prestress)
            energy[name] += extra_energy
    full = all(name in sigma for name in loadings)
    tensor = dim.stiffness_tensor(sigma) if full else None
    anisotropy = isotropic_projection(tensor, dim)[1] if full else None
    return FieldResponse(sigma=sigma, energy=energy,
                         stress_based=bulk_shear_from_stress(sigma, dim),
                         energy_based=bulk_shear_from_energy(energy, dim), tensor=tensor,
                         anisotropy=anisotropy)
