"""The dimension as data: the one place that says what d means (Eqs. 10-21 in d dimensions).

The dimension of a packing is the number of columns of its centres, ``d = x.shape[1]``
(granfem.packing.io.Packing.dim); the network and everything built on it ask the
:class:`Dimension` of that d, and no other module spells 2 or 3 for it. A Dimension says

- **what a node's DOFs are** (Eq. 12): ``d`` translations u_1..u_d, then, where a tangential
  spring can turn the particles (k_t > 0), ``d (d - 1) / 2`` rotations (1 in 2D, 3 in 3D),
  numbered dof = dofs_per_node * node + k;
- **what the loadings are** (Eq. 18): displacement gradients alpha (alpha_mag = 1) that span
  the ``d (d + 1) / 2`` strain components: ``K`` (alpha = I), ``G`` (a deviatoric one) and the
  rest of a basis, and from their stresses and energies the moduli: K and G of Eq. 19 and
  Eq. 9 (in 2D exactly the paper's), the full stiffness in Voigt form from all of them and
  its isotropic projection (whose K is Eq. 19's in every d; its G averages every shear
  direction, where Eq. 19's is that of the ``G`` loading: equal for an isotropic packing);
- **how an element maps node DOFs to contact displacements** (Eqs. 12-15): the contact frame
  (normal n and tangents), the kinematic rows B of Delta_local = B W, the springs, the mean
  field's relative displacement (Eqs. 16-17) and the orientation-averaged element (Eq. 22);
- the counts the rigidity and Maxwell counts need (rigid translations, constraints per
  contact) and the measure of a particle (the disk's area).

The tables hold d = 2 (the paper) and d = 3 (6 DOFs per sphere, 6 strain components); the
element maps are written for d = 2 only. :func:`of_packing` refuses any other dimension and a
3D packing with a one-line InputError ("3D not yet supported") rather than wrong numbers.

Moduli in d dimensions (isotropic: sigma = K tr(eps) I + 2 G dev(eps)):

- stress-based (Eq. 19): K = tr(sigma^K) / (d tr(eps^K)), G = sigma^G : eps^G / (2 eps^G : eps^G);
  with the loadings of Eq. 18 in 2D these are (s11 + s22)/4 and (s11 - s22)/-4;
- energy-based (Eq. 9): Pi^K = K tr(eps^K)^2 / 2 and Pi^G = G eps^G : eps^G, i.e. Pi = M
  eps_ij eps_ij with eps_ij eps_ij = 2 for both loadings in 2D;
- isotropic projection (Mandel form, n = d (d + 1) / 2, J the volumetric projector):
  K = <C, J> / d, G = <C, I - J> / (2 (n - 1));
- uniform strain (Voigt, Eq. 21 in 2D): K = c k_n <l^2> / d^2,
  G = c k_n (1 + (d / 2) k_t/k_n) <l^2> / (d (d + 2)), c the contacts per volume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from granfem.errors import InputError

SUPPORTED = (2, 3)        # dimensions whose element maps are written
SPACE = 3                 # spheres
PLANE = 2                 # disks: the dimension of the formats that carry no array shapes
                          # ('x y r' text, LAMMPS dumps as read today, [packing.generate])
QUANTITIES = ("K", "G", "tensor")
# d -> the loadings of Eq. 18 (alpha_mag = 1), in the order they are solved: K, G, then the
# rest of a basis of the d (d + 1) / 2 strain components (the full tensor needs all of them)
_LOADINGS = {
    2: {"K": [[1.0, 0.0], [0.0, 1.0]],        # isotropic compression, tr eps = 2
        "G": [[-1.0, 0.0], [0.0, 1.0]],       # pure shear, eps_11 - eps_22 = -2
        "S": [[0.0, 0.5], [0.5, 0.0]]},       # eps_12 = 1/2 (engineering shear gamma_12 = 1)
    3: {"K": np.eye(3).tolist(),
        "G": [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]],
        # orthogonal to G and of the same norm (eps:eps = 2): the five deviatoric
        # loadings G, G2, S23, S13, S12 are an orthogonal basis of the deviatoric strains
        "G2": (np.diag([1.0, 1.0, -2.0]) / np.sqrt(3.0)).tolist(),
        "S23": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.5, 0.0]],
        "S13": [[0.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]],
        "S12": [[0.0, 0.5, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]]},
}
# d -> the deviatoric loadings whose Eq. 19 moduli are averaged into G: the paper's one pure
# shear in 2D; in 3D an orthogonal basis of the five deviatoric strains, whose average is the
# G of the isotropic projection (the trace of C over the deviatoric subspace needs one
# diagonal term per basis strain, hence one solve each: docs/three_d.md)
_SHEAR = {2: ("G",), 3: ("G", "G2", "S23", "S13", "S12")}
# d -> <sum_k (n x t_k)(n x t_k)^T> over contact orientations, on a rotation component: the
# rotational stiffness factor of the averaged element (Eq. 22). In 2D the one rotation axis is
# normal to the plane, n x t = e_3 for every contact: 1; in 3D sum_k (n x t_k)(n x t_k)^T =
# I - n n^T, whose orientation average is (1 - 1/3) I.
_TURN_AVERAGE = {2: 1.0, 3: 2.0 / 3.0}
_PEBBLE_GAME = (2,)
# dimensions where the turning of a tangential initial force is derived (docs/prestress.md:
# in the plane a tangential force has one direction; in 3D how it turns with its contact is
# a model choice not yet made, docs/three_d.md)
_TANGENTIAL_PRESTRESS = (2,)  # dimensions whose generic rigidity a (k, l) pebble game counts
_UNIT_BALL = {2: math.pi, 3: 4.0 * math.pi / 3.0}  # measure of the unit disk / sphere
_PARTICLE = {2: "disk", 3: "sphere"}


@dataclass(frozen=True)
class Dimension:
    """What the dimension ``d`` means for nodes, loadings, elements and moduli."""

    d: int

    def __post_init__(self):
        if self.d not in _LOADINGS:
            raise ValueError(f"no tables for dimension {self.d}; known: {tuple(_LOADINGS)}")

    # -- nodes (Eq. 12) --------------------------------------------------------------------
    @property
    def translations(self) -> int:
        """Translation DOFs of a node; also the rigid translations of a periodic assembly."""
        return self.d

    @property
    def n_rotations(self) -> int:
        """Rotation DOFs of a node with tangential springs: d (d - 1) / 2."""
        return self.d * (self.d - 1) // 2

    def dofs_per_node(self, rotations: bool) -> int:
        """u_1..u_d, and the rotations where k_t > 0 can turn a particle."""
        return self.d + (self.n_rotations if rotations else 0)

    @property
    def translation(self) -> slice:
        """The translation DOFs within a node's DOFs."""
        return slice(0, self.d)

    @property
    def rotation(self) -> slice:
        """The rotation DOFs within a node's DOFs (empty without rotations)."""
        return slice(self.d, self.d + self.n_rotations)

    @property
    def rigid_motions(self) -> int:
        """Rigid motions of a finite body: d translations and d (d - 1) / 2 rotations."""
        return self.d + self.n_rotations

    @property
    def pebble_game(self) -> bool:
        """Whether the periodic pebble game (granfem.model.rigidity) decides the generic
        rigidity: in the plane for bars (Laman, Ross) and pinned bodies (Tay); in 3D bar
        frameworks have no such count."""
        return self.d in _PEBBLE_GAME

    @property
    def tangential_prestress(self) -> bool:
        """Whether contact.prestress can carry tangential initial forces (module table)."""
        return self.d in _TANGENTIAL_PRESTRESS

    def constraints_per_contact(self, rotations: bool) -> int:
        """Rows of B per contact: the normal, and the d - 1 tangential directions if k_t > 0."""
        return 1 + (self.d - 1 if rotations else 0)

    @property
    def holding_contacts(self) -> int:
        """The fewest contacts that hold a particle whose neighbours are fixed: d, with or
        without k_t (d normals span the translations; d contact points fix a rigid body,
        fewer leave it turning about their span: docs/filtering_3d.md). Section 4's filter."""
        return self.d

    @property
    def particle(self) -> str:
        """What a particle is called: a disk in 2D, a sphere in 3D."""
        return _PARTICLE[self.d]

    @property
    def particles(self) -> str:
        return self.particle + "s"

    def tangential_force_shape(self, m: int) -> tuple:
        """The shape of a packing's ``ft`` for M contacts: one tangent direction in the
        plane (a scalar along t, (M,)), a Cartesian vector (M, d) in space."""
        return (m,) if self.d - 1 == 1 else (m, self.d)

    def ball_measure(self, radius) -> np.ndarray:
        """Area of a disk (d = 2) or volume of a sphere (d = 3) of each radius."""
        return _UNIT_BALL[self.d] * np.asarray(radius, dtype=float) ** self.d

    # -- loadings (Eq. 18) and moduli (Eqs. 9, 19, 21) -------------------------------------------
    @property
    def n_strains(self) -> int:
        """Independent strain components, d (d + 1) / 2."""
        return self.d * (self.d + 1) // 2

    @property
    def loadings(self) -> dict:
        """Loading name -> displacement gradient alpha (d x d)."""
        return {name: np.array(alpha) for name, alpha in _LOADINGS[self.d].items()}

    @property
    def shear_loadings(self) -> tuple[str, ...]:
        """The deviatoric loadings whose Eq. 19 shear moduli average into G: the paper's
        pure shear in 2D, the five orthogonal deviatoric strains in 3D (module docstring)."""
        return _SHEAR[self.d]

    def loadings_for(self, quantities) -> tuple[str, ...]:
        """The loadings to solve for the requested quantities: ``K`` alone needs one
        right-hand side; ``G`` the shear loadings (one in 2D, the paper's; five in 3D, for
        the isotropic G); ``tensor`` all d (d + 1) / 2."""
        quantities = set(quantities)
        if "tensor" in quantities:
            return tuple(_LOADINGS[self.d])
        wanted = (("K",) if "K" in quantities else ()) + (
            self.shear_loadings if "G" in quantities else ())
        return tuple(name for name in _LOADINGS[self.d] if name in wanted)

    def strain(self, name: str) -> np.ndarray:
        """eps = sym(alpha) of a loading."""
        alpha = self.loadings[name]
        return 0.5 * (alpha + alpha.T)

    @property
    def voigt_pairs(self) -> tuple[tuple[int, int], ...]:
        """Voigt order: the normal components (i, i), then the shear pairs (i < j)."""
        normal = [(i, i) for i in range(self.d)]
        shear = [(i, j) for i in range(self.d) for j in range(i + 1, self.d)]
        if self.d == 3:  # the customary (23, 13, 12) order
            shear = shear[::-1]
        return tuple(normal + shear)

    def voigt_stress(self, sigma: np.ndarray) -> np.ndarray:
        """(s_ii..., sym s_ij...) of a d x d stress."""
        return np.array([sigma[i, j] if i == j else 0.5 * (sigma[i, j] + sigma[j, i])
                         for i, j in self.voigt_pairs])

    def voigt_strain(self, eps: np.ndarray) -> np.ndarray:
        """(e_ii..., 2 e_ij...) of a d x d strain (engineering shears)."""
        return np.array([eps[i, j] if i == j else eps[i, j] + eps[j, i]
                         for i, j in self.voigt_pairs])

    def bulk_from_stress(self, sigma: np.ndarray) -> float:
        """Eq. 19: K = tr(sigma^K) / (d tr(eps^K)) under the ``K`` loading."""
        return float(np.trace(sigma) / (self.d * np.trace(self.strain("K"))))

    def shear_from_stress(self, sigma: np.ndarray, loading: str = "G") -> float:
        """Eq. 19: G = sigma^L : eps^L / (2 eps^L : eps^L) under the deviatoric ``loading``."""
        eps = self.strain(loading)
        return float(np.sum(sigma * eps) / (2.0 * np.sum(eps * eps)))

    def bulk_from_energy(self, energy: float) -> float:
        """Eq. 9: Pi^K = K tr(eps^K)^2 / 2."""
        return energy / (0.5 * np.trace(self.strain("K")) ** 2)

    def shear_from_energy(self, energy: float, loading: str = "G") -> float:
        """Eq. 9: Pi^L = G eps^L : eps^L under the deviatoric ``loading``."""
        eps = self.strain(loading)
        return energy / float(np.sum(eps * eps))

    def shear_modulus(self, sigma: dict | None = None, energy: dict | None = None) -> float:
        """G: the mean over the shear loadings of Eq. 19 (from their stresses ``sigma``) or
        of Eq. 9 (from their energies ``energy``). In 2D the paper's G of its pure shear; in
        3D the G of the isotropic projection <C, I - J> / 10 (the five loadings are an
        orthogonal basis of the deviatoric strains: module docstring)."""
        if sigma is not None:
            values = [self.shear_from_stress(sigma[n], n) for n in self.shear_loadings]
        else:
            values = [self.shear_from_energy(energy[n], n) for n in self.shear_loadings]
        return float(sum(values) / len(values))

    def stiffness_tensor(self, sigma: dict) -> np.ndarray:
        """The stiffness in Voigt form, sigma_v = C eps_v, from the stresses of every loading:
        C = [sigma_v^L] [eps_v^L]^-1 over the loadings L."""
        names = list(_LOADINGS[self.d])
        strains = np.column_stack([self.voigt_strain(self.strain(n)) for n in names])
        stresses = np.column_stack([self.voigt_stress(sigma[n]) for n in names])
        return stresses @ np.linalg.inv(strains)

    def isotropic_projection(self, c_voigt: np.ndarray):
        """Nearest isotropic tensor (K, G) in Mandel form and the relative distance to it.

        In Mandel form (eps_m = (e_ii, sqrt2 e_ij)) the Frobenius norm is invariant under
        rotation; C_iso = d K J + 2 G (I - J) with J the volumetric projector. The
        anisotropy index ||C - C_iso|| / ||C|| is 0 for an isotropic assembly.
        Returns (K, G, anisotropy)."""
        n, d = self.n_strains, self.d
        scale = np.ones(n)
        scale[d:] = np.sqrt(2.0)
        c = np.diag(scale) @ c_voigt @ np.diag(scale)
        j = np.zeros((n, n))
        j[:d, :d] = 1.0 / d
        d_k = float(np.sum(c * j))
        two_g = float(np.sum(c * (np.eye(n) - j))) / (n - 1)
        c_iso = d_k * j + two_g * (np.eye(n) - j)
        norm = np.linalg.norm(c)
        anisotropy = float(np.linalg.norm(c - c_iso) / norm) if norm > 0 else 0.0
        return d_k / d, two_g / 2.0, anisotropy

    def poisson_ratio(self, bulk: float, shear: float) -> float:
        """nu = (d K - 2 G) / ((d - 1) d K + 2 G): Eq. 20's (K - G)/(K + G) in 2D."""
        d = self.d
        below = (d - 1) * d * bulk + 2.0 * shear
        return (d * bulk - 2.0 * shear) / below if below != 0 else float("nan")

    @property
    def poisson_range(self) -> tuple[float, float]:
        """The nu of K >= 0, G >= 0: from -1 (K = 0) to 1 / (d - 1) (G = 0); [-1, 1] in 2D,
        [-1, 1/2] in 3D."""
        return -1.0, 1.0 / (self.d - 1)

    def young_modulus(self, bulk: float, shear: float) -> float:
        """Y = 2 G (1 + nu) = 2 d^2 K G / ((d - 1) d K + 2 G): Eq. 20's 4KG/(K + G) in 2D."""
        d = self.d
        below = (d - 1) * d * bulk + 2.0 * shear
        return (2.0 * d * d) * bulk * shear / below if below != 0 else 0.0

    def uniform_strain(self, contacts_per_volume: float, mean_l2: float, kn: float,
                       kt: float) -> tuple[float, float]:
        """The uniform-strain (Voigt) K and G: Eq. 21 in 2D (module docstring)."""
        d = self.d
        bulk = kn * contacts_per_volume * mean_l2 / (d * d)
        shear = (kn * contacts_per_volume * (1.0 + d / 2 * kt / kn)
                 * mean_l2 / (d * (d + 2)))
        return bulk, shear

    # -- the element (Eqs. 12-17, 22; its 3D form derived in docs/three_d.md) ---------------
    def _element(self):
        if self.d not in SUPPORTED:
            raise NotImplementedError(f"the contact element is written for d in {SUPPORTED}")

    def turn(self, normal: np.ndarray, tangent: np.ndarray) -> np.ndarray:
        """n x t_k per contact and tangent, as rotation components (M, d - 1, rotations):
        a rotation w of a particle moves its contact point at arm a along t_k by
        -a w . (n x t_k). In 2D n x t = e_3 exactly, by the choice of t: ones."""
        if self.d == 2:
            return np.ones((len(normal), 1, 1))
        return np.cross(normal[:, None, :], tangent)

    def contact_frames(self, branch: np.ndarray):
        """Unit normal n = l/|l|, tangents t_k (M, d - 1, d) and length |l| of each branch.

        2D: t = (-n_2, n_1), so that n x t = e_3. 3D: t_1 = n x e / |n x e| with e the axis
        of the smallest |n_i| (never parallel to n), t_2 = n x t_1: (n, t_1, t_2) is a
        right-handed orthonormal frame. The springs are isotropic in the tangent plane, so
        the element does not depend on this choice of t_1 (docs/three_d.md)."""
        self._element()
        length = np.linalg.norm(branch, axis=1)
        normal = branch / length[:, None]
        if self.d == 2:
            return normal, np.column_stack([-normal[:, 1], normal[:, 0]])[:, None, :], length
        axis = np.zeros_like(normal)
        axis[np.arange(len(normal)), np.argmin(np.abs(normal), axis=1)] = 1.0
        first = np.cross(normal, axis)
        first /= np.linalg.norm(first, axis=1)[:, None]
        return normal, np.stack([first, np.cross(normal, first)], axis=1), length

    def frame(self, normal, tangent) -> np.ndarray:
        """The contact frame as rows [n; t_1...] per contact, shape (M, d, d)."""
        self._element()
        return np.concatenate([normal[:, None, :], tangent], axis=1)

    def springs(self, kn: float, kt: float, rotations: bool) -> np.ndarray:
        """diag(k_n, k_t...) of Eq. 4 in contact coordinates (only k_n without rotations)."""
        return np.array([kn] + [kt] * (self.constraints_per_contact(rotations) - 1))

    def kinematic_matrix(self, normal, tangent, arm, rotations: bool = True) -> np.ndarray:
        """B of Delta_local = B W (Eqs. 12-14): shape (M, rows, 2 dofs_per_node).

        The relative displacement of q's contact point with respect to p's is
        Delta = u^q - u^p - (a^p w^p + a^q w^q) x n, so with W = [u^p, w^p, u^q, w^q] the
        rows are [-n, 0, n, 0] (normal) and, for every tangent t_k,
        [-t_k, -a^p (n x t_k), t_k, -a^q (n x t_k)] (t_k . (w x n) = w . (n x t_k)). In 2D
        n x t = e_3 and the tangential row is the paper's [-t, -a^p, t, -a^q]. Without
        rotations only B = [-n, n]."""
        self._element()
        m, d = len(normal), self.d
        width = self.dofs_per_node(rotations)
        b = np.zeros((m, self.constraints_per_contact(rotations), 2 * width))
        b[:, 0, 0:d], b[:, 0, width:width + d] = -normal, normal
        if rotations:
            turn = self.turn(normal, tangent)
            rot = self.rotation
            b[:, 1:, 0:d], b[:, 1:, width:width + d] = -tangent, tangent
            b[:, 1:, rot] = -arm[:, 0, None, None] * turn
            b[:, 1:, width + rot.start:width + rot.stop] = -arm[:, 1, None, None] * turn
        return b

    def to_cartesian(self, local: np.ndarray, normal, tangent) -> np.ndarray:
        """Cartesian vectors of contact-frame components (M, rows): Delta_n n + sum_k
        Delta_tk t_k."""
        self._element()
        out = local[:, :1] * normal
        if local.shape[1] > 1:
            out = out + np.einsum("mk,mki->mi", local[:, 1:], tangent)
        return out

    def tangential_components(self, ft: np.ndarray, tangent) -> np.ndarray:
        """A packing's tangential forces as frame components (M, d - 1): the file holds
        ``ft`` (M,) along t in 2D and (M, d) Cartesian vectors in 3D (granfem.packing.io)."""
        ft = np.asarray(ft, dtype=float)
        if ft.ndim == 1:
            return ft[:, None]
        return np.einsum("mki,mi->mk", tangent, ft)

    def spin(self, alpha) -> np.ndarray:
        """The mean field's rotation Omega-bar (Eq. 10), the axial vector of the skew part
        of alpha: (alpha_21 - alpha_12) / 2 in 2D; in 3D ((alpha_32 - alpha_23),
        (alpha_13 - alpha_31), (alpha_21 - alpha_12)) / 2."""
        self._element()
        a = np.asarray(alpha, dtype=float)
        if self.d == 2:
            return np.array([0.5 * (a[1, 0] - a[0, 1])])
        return 0.5 * np.array([a[2, 1] - a[1, 2], a[0, 2] - a[2, 0], a[1, 0] - a[0, 1]])

    def affine_relative_displacement(self, alpha, branch, normal, tangent, arm,
                                     rotations: bool = True) -> np.ndarray:
        """Delta^alpha in contact coordinates, (M, rows): B U^{alpha,c} of Eqs. 16-17.

        The mean field moves particle centres by alpha X and rotates every particle by
        Omega-bar (Eq. 10). With X^q = X^p + l (wrap-around, Eq. 17) the result depends only
        on the branch vector: Delta_n = n . (alpha l) and
        Delta_tk = t_k . (alpha l) - (a^p + a^q) Omega-bar . (n x t_k)."""
        self._element()
        alpha = np.asarray(alpha, dtype=float)
        al = branch @ alpha.T
        dn = np.einsum("mi,mi->m", normal, al)
        if not rotations:
            return dn[:, None]
        turn = self.turn(normal, tangent)
        dt = (np.einsum("mki,mi->mk", tangent, al)
              - arm.sum(axis=1)[:, None] * (turn @ self.spin(alpha)))
        return np.column_stack([dn, dt])

    def average_kinematics(self, m: int, kn: float, kt: float, mean_radius: float,
                           rotations: bool):
        """(B-bar, S-bar) with B-bar^T S-bar B-bar = K-bar of Eq. 22 for each of ``m``
        contacts: the element of Eq. 14 with a^p = a^q = R-bar averaged over uniformly
        distributed normals (docs/three_d.md). Rows u^q - u^p (each component, stiffness
        (k_n + (d - 1) k_t) / d: <n n^T> = I / d) and, with rotations, w^p + w^q (each
        rotation component, stiffness R-bar^2 k_t <sum_k (n x t_k)(n x t_k)^T>: 1 in 2D,
        2/3 in 3D); the translation-rotation coupling averages to zero (odd in n). In 2D
        (k_n + k_t)/2 and R-bar^2 k_t, the paper's."""
        self._element()
        d, width = self.d, self.dofs_per_node(rotations)
        b = np.zeros((m, width, 2 * width))
        for i in range(d):
            b[:, i, i], b[:, i, width + i] = -1.0, 1.0
        springs = [(kn + (d - 1) * kt) / d] * d
        if rotations:
            for j in range(self.rotation.start, self.rotation.stop):
                b[:, j, j] = b[:, j, width + j] = 1.0
            springs += [mean_radius**2 * kt * _TURN_AVERAGE[d]] * self.n_rotations
        return b, np.array(springs)

    def average_element_matrix(self, kn: float, kt: float, mean_radius: float) -> np.ndarray:
        """The orientation-averaged element matrix K-bar of Eq. 22 (with rotations)."""
        b, springs = self.average_kinematics(1, kn, kt, mean_radius, True)
        return np.einsum("ki,k,kj->ij", b[0], springs, b[0])


def dimension(d: int) -> Dimension:
    """The Dimension of ``d`` (cached: one object per d)."""
    if d not in _CACHE:
        _CACHE[d] = Dimension(int(d))
    return _CACHE[d]


_CACHE: dict = {}


def of_packing(packing) -> Dimension:
    """The packing's dimension, d = x.shape[1], if the model is written for it; otherwise a
    one-line InputError naming the file and the field."""
    d = packing.dim
    if d not in SUPPORTED:
        raise InputError(packing.source, "x", f"centres of shape (N, d) with d in "
                         f"{SUPPORTED}, got d = {d}")
    return dimension(d)
