"""Packings: periodic 2D assemblies of disks and their contact networks (Section 4)."""

from granfem.packing.io import Packing, read_packing, write_packing

__all__ = ["Packing", "read_packing", "write_packing"]
