"""XDMF (+HDF5) files of particle fields for ParaView, via meshio, in 2D and 3D.

Each field set is two files, ``NAME_particles.xdmf`` and ``NAME_contacts.xdmf`` (meshio
cannot read back a mixed vertex + line topology, so each file has one cell type):

- particles: points (``vertex`` cells, (N, 3): a disk's z is 0) with ``radius``, packing
  index ``particle`` and, per loading L, the fluctuation displacement ``u_L`` (3 components,
  those beyond d zero, so ParaView can glyph it) and rotation ``omega_L`` (a scalar in 2D,
  the rotation vector (N, 3) in 3D), plus any extra node arrays;
- contacts: ``line`` cells, one per contact, with the normal force ``fn_L`` and the
  tangential force ``ft_L`` (as the packing format stores it, granfem.packing.io: in 2D the
  component along t = (-n_2, n_1), in 3D the Cartesian vector (M, 3)), on the same points
  plus, for each contact that crosses the periodic boundary, the head's image at X^p + l
  (flagged ``image = 1``, repeating the head's point data), so that such a contact is drawn
  to the neighbour's image, not across the box.

In ParaView, open ``NAME_particles.xdmf`` with the Xdmf3 reader and apply Glyph (type
Sphere, Scale Array ``radius``, Scale Factor 2: the sphere glyph's own radius is 0.5) to see
the particles as disks or spheres; ``NAME_contacts.xdmf`` is the force network (Tube or
colour by ``fn_L``).

Under MPI the data are gathered on rank 0 (the explicit owner of the file, with mpi4py:
a field is an array of each rank's owned DOFs), which writes the HDF5 file and the XML
sidecar into a temporary folder and renames them into place.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from granfem.errors import agreed

SPACE = 3  # ParaView's points and vectors have three components, whatever the packing's d


def gather_rows(comm, local: np.ndarray, index: np.ndarray, total: int) -> np.ndarray | None:
    """Rows ``local`` at global positions ``index`` from every rank, assembled on rank 0."""
    parts = comm.gather((np.asarray(index), np.asarray(local)), root=0)
    if comm.Get_rank() != 0:
        return None
    out = np.zeros((total,) + np.asarray(local).shape[1:])
    for idx, values in parts:
        out[idx] = values
    return out


def write_fields(path, system, fields: dict, contact_forces: dict | None = None,
                 node_arrays: dict | None = None) -> list[Path]:
    """Write ``<path stem>_particles.xdmf`` and ``<path stem>_contacts.xdmf`` (+ .h5).

    fields: loading -> fluctuation (owned-DOF array); contact_forces: loading ->
    (n_owned_contacts, k)
    contact-frame forces (f_n, f_t) of ``system.owned``; node_arrays: name -> array over
    this rank's owned nodes (layout.node_start:node_end)."""

    comm, lay, nw = system.comm, system.layout, system.network
    dim = nw.dim
    path = Path(path)
    paths = [path.with_name(f"{path.stem}_{part}.xdmf") for part in ("particles", "contacts")]
    point_data = {}
    owned_nodes = np.arange(lay.node_start, lay.node_end)
    for name, field in fields.items():
        full = gather_rows(comm, np.asarray(field).reshape(-1, lay.d), owned_nodes, nw.n_nodes)
        if full is not None:
            u = np.zeros((nw.n_nodes, SPACE))
            u[:, : dim.translations] = full[:, dim.translation]
            point_data[f"u_{name}"] = u
            rotation = (full[:, dim.rotation] if lay.d > dim.translations else
                        np.zeros((nw.n_nodes, dim.n_rotations)))
            point_data[f"omega_{name}"] = rotation[:, 0] if dim.n_rotations == 1 else rotation
    for name, values in (node_arrays or {}).items():
        full = gather_rows(comm, values, owned_nodes, nw.n_nodes)
        if full is not None:
            point_data[name] = full
    forces = {}
    for name, f in (contact_forces or {}).items():
        full = gather_rows(comm, f, system.owned, nw.n_contacts)
        if full is not None:
            forces[name] = full
    agreed(comm, _write_meshes, paths, nw, point_data, forces, root=0)
    return paths


def _write_meshes(paths, nw, point_data, forces) -> None:
    """Rank 0: the particle and contact meshes (periodic images for wrapped contacts)."""
    import meshio

    cell_data = {}
    tail, head = nw.contacts.T
    head_point = nw.position[tail] + nw.branch
    crosses = np.any(np.abs(head_point - nw.position[head]) > 1e-9 * nw.packing.box, axis=1)
    image_of = head[crosses]
    d = nw.position.shape[1]
    points = np.zeros((nw.n_nodes + len(image_of), SPACE))
    points[: nw.n_nodes, :d] = nw.position
    points[nw.n_nodes:, :d] = head_point[crosses]
    line_head = head.copy()
    line_head[crosses] = nw.n_nodes + np.arange(len(image_of))
    source = np.concatenate([np.arange(nw.n_nodes), image_of])
    point_data = {k: v[source] for k, v in point_data.items()}
    point_data["radius"] = nw.radius[source]
    point_data["particle"] = nw.particle[source].astype(np.float64)
    point_data["image"] = (np.arange(len(source)) >= nw.n_nodes).astype(np.float64)
    for name, f in forces.items():
        cell_data[f"fn_{name}"] = [f[:, 0]]
        cell_data[f"ft_{name}"] = [tangential_force(nw, f)]
    real = {k: v[: nw.n_nodes] for k, v in point_data.items()}
    _write_atomic(paths[0], meshio.Mesh(points[: nw.n_nodes],
                                        [("vertex", np.arange(nw.n_nodes)[:, None])],
                                        point_data=real))
    _write_atomic(paths[1], meshio.Mesh(points, [("line", np.column_stack([tail, line_head]))],
                                        point_data=point_data, cell_data=cell_data))


def tangential_force(nw, f: np.ndarray) -> np.ndarray:
    """The tangential part of contact-frame forces (M, k) = (f_n, f_t1...) as the packing
    format stores ``ft`` (granfem.packing.io): in the plane its one component along t,
    (M,); in 3D the Cartesian vector sum_k f_tk t_k, (M, 3) (zero without tangential
    springs: k = 1)."""
    tangents = nw.dim.constraints_per_contact(True) - 1  # tangent directions: d - 1
    if f.shape[1] == 1:  # no tangential springs
        return np.zeros(len(f)) if tangents == 1 else np.zeros((len(f), SPACE))
    if tangents == 1:
        return f[:, 1]
    along = np.column_stack([np.zeros(len(f)), f[:, 1:]])  # the normal part left out
    out = np.zeros((len(f), SPACE))
    out[:, : nw.dim.d] = nw.dim.to_cartesian(along, nw.normal, nw.tangent)
    return out


def _write_atomic(path: Path, mesh) -> None:
    """meshio writes NAME.xdmf and NAME.h5 into a temporary folder; both are renamed in."""
    import meshio

    from granfem.output.manifest import claim, temporary_gone, temporary_made

    path.parent.mkdir(parents=True, exist_ok=True)
    claim(path.parent, [path.name, path.with_suffix(".h5").name])  # the run's (manifest)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=".xdmf-"))
    try:
        temporary_made(tmp)
        meshio.write(tmp / path.name, mesh, file_format="xdmf")
        os.replace(tmp / path.with_suffix(".h5").name, path.with_suffix(".h5"))
        os.replace(tmp / path.name, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        temporary_gone(tmp)
