"""The scenes of ``inputs/paper/``: one per study and packing, named ``<study>_<packing>.toml``.

The study is the file name's first word (what the figures and tables read from it):

- ``moduli``: Fig. 7, the Section 5.2 deviation tables (kt/kn in Fig. 7's range, m = 1-4);
- ``stiffness``: Figs. 9 and 10 (the global solve from kt = 0 and 1e-6 to 1);
- ``orders``: Figs. 5, 6 and 8 (kt/kn = 0.5, m = 1-8 or 1-6, local and average stiffness);
- ``pinv``: Section 5.4 (unfiltered network, pseudo-inverse patches);
- ``prestress``, ``moduliprestress``: beyond the paper, the stiffness scenes and three ratios
  of the moduli scenes with contact.prestress (granfem.paper.prestressed).

The packing is the scene's own ``packing.file``: a new packing is picked up by adding
scenes for it. ``--quick`` runs the scenes whose packing has at most
:data:`QUICK_MAX_PARTICLES` particles (the 2,000-disk files), the paper-scale run the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from granfem import scene as scenes

STUDIES = ("moduli", "stiffness", "orders", "pinv", "prestress", "moduliprestress")
QUICK_MAX_PARTICLES = 10_000
FOLDER = Path(__file__).resolve().parents[2] / "inputs" / "paper"


@dataclass(frozen=True)
class PaperScene:
    """One scene of the paper's studies."""

    path: Path
    study: str
    packing_file: Path
    particles: int

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def packing(self) -> str:
        """The packing's label: its file name without 'packing_' and the suffix."""
        stem = self.packing_file.stem
        return stem[len("packing_"):] if stem.startswith("packing_") else stem

    @property
    def family(self) -> str:
        """The packing's label without its size (G408_N2000 -> G408): the paper's assembly."""
        return self.packing.split("_N")[0]

    def load(self) -> dict:
        return scenes.load(self.path)


def particle_count(path: Path) -> int:
    """Number of particles of a packing file, without reading it all (HDF5: the shape of r)."""
    if path.suffix == ".h5":
        import h5py

        with h5py.File(path, "r") as f:
            return int(f["r"].shape[0])
    from granfem.packing.readers import read_any

    return read_any(str(path)).n_particles


def discover(folder: Path = FOLDER, quick: bool = False, studies=STUDIES) -> list[PaperScene]:
    """The scenes of ``folder`` for the quick or the paper-scale run, in study order."""
    found = []
    for path in sorted(Path(folder).glob("*.toml")):
        study = path.stem.split("_")[0]
        if study not in studies:
            continue
        scene = scenes.load(path)
        packing_file = Path(scene["packing"]["file"])
        n = particle_count(packing_file)
        if (n <= QUICK_MAX_PARTICLES) == quick:
            found.append(PaperScene(path=path, study=study, packing_file=packing_file,
                                    particles=n))
    return sorted(found, key=lambda s: (STUDIES.index(s.study), s.name))
