"""Plots of packings: the contact distribution E(theta) as the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granfem.generator.statistics import contact_distribution
from granfem.packing.io import Packing


def plot_contact_distribution(packing: Packing, path, title=None):
    """Polar plot of E(theta) (1 degree bins, blue) against 1/(2 pi) (red), as in Fig. 3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    th, E = contact_distribution(packing)
    fig = plt.figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(projection="polar")
    ax.plot(np.append(th, th[0]), np.append(E, E[0]), "b-", lw=0.8, label="E(θ), 1° bins")
    ax.plot(np.linspace(0, 2 * np.pi, 361), np.full(361, 1 / (2 * np.pi)), "r-", lw=1.0,
            label="1/(2π)")
    ax.set_rmax(max(0.3, 1.1 * E.max()))
    g = packing.attrs.get("stat_coordination", packing.attrs.get("stat_gamma"))
    ax.set_title(title or (f"Γ = {g:.2f}" if g is not None else "E(θ)"))
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
