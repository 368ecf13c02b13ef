"""Open granfem's XDMF output with ParaView's own reader (a manual check, not CI).

    apt-get install paraview python3-paraview      # ~440 MB, once
    pvbatch --force-offscreen-rendering scripts/check_paraview.py results/default/global_kt0.5

Prints the number of points and cells and the range of every array ParaView's Xdmf3
reader sees in the particle and contact files (vector ranges are magnitudes). Rendering a
screenshot needs an OpenGL-capable display, which this machine's Xvfb did not provide.
"""

import sys

from paraview import simple as pv

stem = sys.argv[1]
for part in ("particles", "contacts"):
    reader = pv.Xdmf3ReaderS(FileName=[f"{stem}_{part}.xdmf"])
    reader.UpdatePipeline()
    info = reader.GetDataInformation()
    print(f"{part}: {info.GetNumberOfPoints()} points, {info.GetNumberOfCells()} cells")
    for kind, arrays in (("point", reader.PointData), ("cell", reader.CellData)):
        for name in arrays.keys():
            print(f"  {kind} {name}: range {arrays[name].GetRange(-1)}")
