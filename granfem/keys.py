"""A scene key's declaration: its kind, default, documentation and allowed values.

The unit of the scene schema (granfem.scene) and of the keys a method registers
(granfem.methods.registry); it imports nothing, so both can use it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Key:
    kind: str  # "float", "int", "bool", "str", "path", "list[float]", ..., "options", "table"
    default: object
    doc: str
    choices: tuple = ()
    required: bool = False
