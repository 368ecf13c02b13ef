"""Macroscopic stress, energy and elastic moduli from a particle field (Section 2, Eqs. 2-21).

The loadings are those of Eq. 18 (granfem.model.loadings). Stress-based moduli use Eq. 2
with Eq. 19; energy-based ones the energy density of Eq. 5 with Pi = M eps_ij eps_ij
(Eq. 9; eps_ij eps_ij = 2 for both Eq. 18 loadings). A field may carry any subset of the
loadings: K alone gives the bulk modulus, G alone the shear modulus, K, G and S the full
stiffness tensor. Fields are numpy arrays of a rank's owned DOFs (granfem.solvers.system).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from mpi4py import MPI

from granfem.model.element import contact_forces
from granfem.model.loadings import LOADINGS


@dataclass(frozen=True)
class Moduli:
    """Bulk and shear moduli and the Young's modulus and Poisson ratio of Eq. 20 (None
    where the loading was not solved: Y and nu need both)."""

    K: float | None
    G: float | None

    @property
    def nu(self) -> float | None:
        if self.K is None or self.G is None:
            return None
        return (self.K - self.G) / (self.K + self.G) if self.K + self.G != 0 else float("nan")

    @property
    def Y(self) -> float | None:
        if self.K is None or self.G is None:
            return None
        return 4 * self.K * self.G / (self.K + self.G) if self.K + self.G != 0 else 0.0

    def scaled(self, factor: float) -> Moduli:
        """The moduli divided by ``factor`` (e.g. kn, for moduli in units of kn)."""
        return Moduli(K=None if self.K is None else self.K / factor,
                      G=None if self.G is None else self.G / factor)

    def as_dict(self) -> dict:
        return {**asdict(self), "nu": self.nu, "Y": self.Y}


def stress(system, delta: np.ndarray) -> np.ndarray:
    """sigma_ij = (1/A) sum_c f_i^c l_j^c (Eq. 2) over all contacts, summed over ranks."""
    nw = system.network
    c = system.owned
    f_local = contact_forces(system.springs, delta)
    force = f_local[:, :1] * nw.normal[c]
    if f_local.shape[1] > 1:
        force = force + f_local[:, 1:2] * nw.tangent[c]
    local = np.einsum("mi,mj->ij", force, nw.branch[c])
    return system.comm.allreduce(local, op=MPI.SUM) / nw.area


def energy_density(system, delta: np.ndarray) -> float:
    """Pi = (1/2A) sum_c f_i^c Delta_i^c (Eq. 5), summed over ranks."""
    local = 0.5 * float(np.sum(system.springs * delta**2))
    return system.comm.allreduce(local, op=MPI.SUM) / system.network.area


def bulk_shear_from_stress(sigma: dict) -> Moduli:
    """Eq. 19 for the loadings of Eq. 18 with alpha_mag = 1 (those of ``sigma``)."""
    k = (sigma["K"][0, 0] + sigma["K"][1, 1]) / 4.0 if "K" in sigma else None
    g = (sigma["G"][0, 0] - sigma["G"][1, 1]) / -4.0 if "G" in sigma else None
    return Moduli(K=None if k is None else float(k), G=None if g is None else float(g))


def bulk_shear_from_energy(energy: dict) -> Moduli:
    """Eq. 9: Pi = M eps_ij eps_ij, eps_ij eps_ij = 2 for both loadings of Eq. 18."""
    return Moduli(K=energy["K"] / 2.0 if "K" in energy else None,
                  G=energy["G"] / 2.0 if "G" in energy else None)


def stiffness_tensor(sigma: dict) -> np.ndarray:
    """The 2D stiffness in Voigt form, sigma_v = C eps_v with eps_v = (e11, e22, 2 e12).

    Columns from the loadings: e11 = (K - G)/2, e22 = (K + G)/2, gamma_12 = S."""
    def voigt(s):
        return np.array([s[0, 0], s[1, 1], 0.5 * (s[0, 1] + s[1, 0])])

    e11 = 0.5 * (voigt(sigma["K"]) - voigt(sigma["G"]))
    e22 = 0.5 * (voigt(sigma["K"]) + voigt(sigma["G"]))
    return np.column_stack([e11, e22, voigt(sigma["S"])])


def isotropic_projection(c_voigt: np.ndarray):
    """Nearest isotropic tensor (K, G) and the relative distance to it, in Mandel form.

    In Mandel form (eps_m = (e11, e22, sqrt2 e12)) the Frobenius norm is invariant under
    rotation; C_iso = 2K J + 2G (I - J) with J the volumetric projector. The anisotropy
    index ||C - C_iso|| / ||C|| is 0 for an isotropic assembly."""
    scale = np.array([1.0, 1.0, np.sqrt(2.0)])
    # c_voigt maps (e11, e22, 2e12) to (s11, s22, s12); Mandel maps (e11, e22, sqrt2 e12) to
    # (s11, s22, sqrt2 s12): C_m = D C_v D with D = diag(1, 1, sqrt2).
    c = np.diag(scale) @ c_voigt @ np.diag(scale)
    j = np.zeros((3, 3))
    j[:2, :2] = 0.5
    two_k = float(np.sum(c * j))
    two_g = float(np.sum(c * (np.eye(3) - j))) / 2.0
    c_iso = two_k * j + two_g * (np.eye(3) - j)
    norm = np.linalg.norm(c)
    anisotropy = float(np.linalg.norm(c - c_iso) / norm) if norm > 0 else 0.0
    return Moduli(K=two_k / 2.0, G=two_g / 2.0), anisotropy


def uniform_strain_isotropic(network, kn: float, kt: float) -> Moduli:
    """Eq. 21: K/kn = c_A <l^2>/4, G/kn = c_A (1 + kt/kn) <l^2>/8, c_A = contacts per area."""
    c_a = network.n_contacts / network.area
    mean_l2 = float(np.mean(network.length**2)) if network.n_contacts else 0.0
    return Moduli(K=kn * c_a * mean_l2 / 4.0, G=kn * c_a * (1.0 + kt / kn) * mean_l2 / 8.0)


@dataclass
class FieldResponse:
    """Everything Section 2.2 derives from one field {U*, Omega*} for every loading."""

    sigma: dict            # loading -> 2x2 stress (Eq. 2)
    energy: dict           # loading -> Pi (Eq. 5)
    stress_based: Moduli   # Eq. 19
    energy_based: Moduli   # Eq. 9
    tensor: np.ndarray | None  # 3x3 Voigt stiffness (needs the loadings K, G and S)
    anisotropy: float | None


def evaluate(system, fields: dict) -> FieldResponse:
    """Stress, energy and moduli of a field: ``fields`` maps loading name -> fluctuation
    (owned-DOF array, None for the mean field). K and/or G give those moduli; K, G and S
    add the full tensor."""
    sigma, energy = {}, {}
    for name, field in fields.items():
        delta = system.relative_displacement(LOADINGS[name], field)
        sigma[name], energy[name] = stress(system, delta), energy_density(system, delta)
        if getattr(system, "prestress", None) is not None:  # contact.prestress: the turning
            extra_sigma, extra_energy = system.prestress_terms(LOADINGS[name], field)
            sigma[name] = sigma[name] + extra_sigma  # of the initial forces (model/prestress)
            energy[name] += extra_energy
    full = all(name in sigma for name in LOADINGS)
    tensor = stiffness_tensor(sigma) if full else None
    anisotropy = isotropic_projection(tensor)[1] if full else None
    return FieldResponse(sigma=sigma, energy=energy, stress_based=bulk_shear_from_stress(sigma),
                         energy_based=bulk_shear_from_energy(energy), tensor=tensor,
                         anisotropy=anisotropy)
