"""Packings as data: periodic 2D assemblies of disks and their contact networks (Section 4):
the file format, readers of LAMMPS and text files, the Section 4 filtering, tiling and
lattices. Packings are made by :mod:`granfem.generator`, a layer above."""

from granfem.packing.io import Packing, read_packing, write_packing

__all__ = ["Packing", "read_packing", "write_packing"]
