"""Geometric stiffness of the initial contact forces (``contact.prestress``; docs/prestress.md).

The paper's contact law (Eqs. 4, 14) ignores that a contact already carrying the forces
fn (repulsive, along -n on p) and ft (along t on p) turns them when its branch vector turns.
With the contact energy (docs/prestress.md)

    E_c = kn/2 (R^p + R^q - |l|)^2 + kt/2 xi^2,
    xi  = ft/kt + |l0| (phi - phi0) - a^p (theta^p - theta0^p) - a^q (theta^q - theta0^q),

(phi the angle of l; its first variation is the paper's element, Eq. 14, exactly) the second
variation at the initial state adds to the element, on the relative translation
dl = u^q - u^p only (rotations get no geometric term),

    K_g = - fn/|l| t t^T - ft/|l| (n t^T + t n^T),

i.e. in the contact frame, on (dl_n, dl_t) = (n . dl, t . dl), the symmetric matrix

    S_g = [[0, -ft/|l|], [-ft/|l|, -fn/|l|]].

granfem assembles stiffness as sum_c B^T diag(w) B (granfem.solvers.assembly): S_g is written
the same way, as two rows Q^T [r_n; r_t] (r_n = [-n, 0, n, 0], r_t = [-t, 0, t, 0] on the
element DOFs) with weights the eigenvalues of S_g (one of them 0 when ft = 0). The affine
terms of Eqs. 16-17 get the same rows applied to the mean field: (n . alpha l, t . alpha l).

Energy-based moduli are then the second derivative of the total contact energy under the
imposed strain with the fluctuations relaxed (tested against a finite-difference Hessian in
tests/test_prestress.py). Stress-based moduli use the increment of Eq. 2 over the reference
branch vectors, sum_c df^c (x) l0^c / A, with df the whole force increment (the linear
springs' and the turning of the initial forces): for the exact field they equal the
energy-based ones, as without prestress. (The increment of the Cauchy stress over deformed
branch vectors and area differs from it by sum f0 (x) dl / A - sigma0 tr(alpha), of order P.)

Initial forces: the packing file's ``fn``, ``ft`` (granfem's DEM convention), else fn = kn x
overlap and ft = 0. With kt = 0 the model has no tangential springs: ft is left out (a
frictional packing is then not in equilibrium under its own normal forces; said in the run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from granfem.errors import InputError


def initial_forces(network, kn: float, rotations: bool) -> tuple[np.ndarray, np.ndarray, str]:
    """(fn, ft, source) for every contact of ``network``: the file's forces if it has them,
    else fn = kn (R^p + R^q - |l|) and ft = 0; ft (M, d - 1) in frame components
    (granfem.dimension.Dimension.tangential_components), 0 without rotations."""
    extra = network.packing.extra
    if "fn" in extra:
        fn = np.asarray(extra["fn"], dtype=float)[network.contact_id]
        ft = (network.dim.tangential_components(np.asarray(extra["ft"])[network.contact_id],
                                                 network.tangent)
              if "ft" in extra else np.zeros((len(fn), network.dim.d - 1)))
        source = "file"
    else:
        p, q = network.contacts.T
        fn = kn * (network.radius[p] + network.radius[q] - network.length)
        ft = np.zeros((len(fn), network.dim.d - 1))
        source = "kn x overlap"
    if not rotations and np.any(ft != 0):
        source += " (ft left out: kt = 0)"
        ft = np.zeros_like(ft)
    if not network.dim.tangential_prestress and np.any(ft != 0):
        raise InputError(network.packing.source, "ft", "tangential initial forces of zero "
                         "with contact.prestress and kt > 0 in 3D: how a tangential force "
                         "turns with its contact is a model choice not yet made "
                         "(docs/three_d.md); use kt = 0 or contact.prestress = false")
    return fn, ft, source


def frame_matrix(fn, ft, length) -> np.ndarray:
    """S_g on the frame components (dl_n, dl_t...) per contact, shape (M, d, d):
    [[0, -ft^T/|l|], [-ft/|l|, -fn/|l| I]] with ``ft`` (M,) (2D) or (M, d - 1)."""
    ft = np.asarray(ft, dtype=float)
    ft = ft[:, None] if ft.ndim == 1 else ft  # (M, d - 1)
    size = ft.shape[1] + 1
    s = np.zeros((len(fn), size, size))
    s[:, 0, 1:] = -ft / length[:, None]
    s[:, 1:, 0] = s[:, 0, 1:]
    tangential = np.arange(1, size)
    s[:, tangential, tangential] = (-fn / length)[:, None]
    return s


def geometric_rows(dim, normal, tangent, fn, ft, length, rotations: bool):
    """Rows G (M, d, 2 ends x dofs) and weights w (M, d) with K_g = sum_r w_r G_r^T G_r on
    the element DOFs [u^p, (w^p), u^q, (w^q)] of the dimension ``dim``
    (granfem.dimension), and Q (M, d, d): the rows are Q^T [r_n; r_t...]."""
    weights, q = np.linalg.eigh(frame_matrix(fn, ft, length))
    width, u = dim.dofs_per_node(rotations), dim.translation
    frame = dim.frame(normal, tangent)
    base = np.zeros((len(fn), frame.shape[1], 2 * width))
    base[:, :, u], base[:, :, width:][:, :, u] = -frame, frame
    rows = np.einsum("mab,mai->mbi", q, base)  # Q^T [r_n; r_t]
    return rows, weights, q


def affine_frame_displacement(alpha, branch, frame) -> np.ndarray:
    """(n . alpha l, t . alpha l...) per contact (``frame`` of Dimension.frame): the mean
    field's relative translation."""
    al = branch @ np.asarray(alpha, dtype=float).T
    return np.einsum("mri,mi->mr", frame, al)


@dataclass
class Prestress:
    """The geometric stiffness of a system's contacts (built by the Assembly when
    ``law.prestress``): rows, weights and frame of every contact of the network, and its
    initial forces."""

    fn: np.ndarray          # (M,) initial normal force of every contact of the network
    ft: np.ndarray          # (M, d - 1) initial tangential force, frame components
    source: str
    rows: np.ndarray        # (M, d, 2 ends x dofs per node) geometric rows
    weights: np.ndarray     # (M, d)
    q: np.ndarray           # (M, d, d) eigenvectors of S_g

    @classmethod
    def build(cls, network, kn: float, rotations: bool) -> Prestress:
        fn, ft, source = initial_forces(network, kn, rotations)
        rows, weights, q = geometric_rows(network.dim, network.normal, network.tangent, fn,
                                          ft, network.length, rotations)
        return cls(fn=fn, ft=ft, source=source, rows=rows, weights=weights, q=q)

    def frame_displacement(self, network, alpha, contacts, translations=None) -> np.ndarray:
        """(dl_n, dl_t...) of ``contacts``: the mean field's plus the fluctuations' relative
        translation ``translations`` (len(contacts), d) if given."""
        frame = network.dim.frame(network.normal[contacts], network.tangent[contacts])
        g = affine_frame_displacement(alpha, network.branch[contacts], frame)
        if translations is not None:
            g = g + np.einsum("mri,mi->mr", frame, translations)
        return g

    def affine_rows(self, network, alpha, contacts) -> np.ndarray:
        """The mean field on the geometric rows of ``contacts``: Q^T (dl_n, dl_t)."""
        g = self.frame_displacement(network, alpha, contacts)
        return np.einsum("mab,ma->mb", self.q[contacts], g)

    def stress_energy(self, network, contacts, g) -> tuple[np.ndarray, float]:
        """The geometric part of Eq. 2 (sum df_g (x) l0, not yet over A) and of the energy
        (1/2 sum g^T S_g g) of ``contacts`` with frame displacements ``g`` (M, d)."""
        s = frame_matrix(self.fn[contacts], self.ft[contacts], network.length[contacts])
        df = np.einsum("mab,mb->ma", s, g)  # frame components of the force increment on p
        force = network.dim.to_cartesian(df, network.normal[contacts], network.tangent[contacts])
        sigma = np.einsum("mi,mj->ij", force, network.branch[contacts])
        return sigma, 0.5 * float(np.sum(g * df))
