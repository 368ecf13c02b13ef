"""granfem: elastic moduli of granular packings (disks, spheres) from their contact networks.

Implements Kruyt, Agnolin, Luding & Rothenburg, "Micromechanical study of elastic moduli of
loose granular materials" (JMPS). The layout follows the computation:

    scene -> packing -> model (elements, affine load) -> solvers (PETSc) -> moduli -> output

and its packages are layers, lowest first; a module imports only from its own layer or lower
ones, and no modules import each other round a cycle (tests/test_layout.py checks both and
lists the breaches still to fix):

    errors, keys, timing,      errors naming the input, a scene key's declaration, phases of
    native, dimension          a run, the C kernels, the dimension as data (what d means for
                               nodes, loadings, elements and moduli: every layer asks it)
    packing                    packings as data: files, readers, filtering, tiling, lattices
    model                      elements, the network, loadings, Section 4's residual
    solvers                    the global solve (PETSc), the sub-assemblies, thread counts
    generator                  makes packings (granfem's DEM, LAMMPS): writes packings, measures
                               them with the model's residual, sets numba's threads by solvers'
    moduli                     stress, energy, K, G, the tensor
    output                     result files, the output folder, XDMF fields
    scene, resources,          a run: the scene (it checks [packing.generate] with the
    methods, study             generator's parameters, hence its place), its memory estimate,
                               the methods, the runner
    paper, cli, __main__       the commands
"""

__version__ = "0.1.0"
