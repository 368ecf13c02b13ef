"""The paper's results by one command: ``python -m granfem paper [--quick] [--out DIR]``.

Kruyt, Agnolin, Luding & Rothenburg, *Micromechanical study of elastic moduli of loose
granular materials* (JMPS). The scenes in ``inputs/paper/`` (one per packing and study) are
run with granfem's runner (its resume: a second run only redraws), then the figures named
after the paper's (Figs. 3, 5-10), the tables as CSV and ``tables.md``, which sets each of
our numbers beside the paper's, are written under DIR.

Modules, one idea each:

- :mod:`~granfem.paper.scenes`: which scenes there are (study, packing, scale);
- :mod:`~granfem.paper.reference`: the paper's own numbers, with where they are stated;
- :mod:`~granfem.paper.collect`: the runs' records, by method, order, predictor and kt/kn;
- :mod:`~granfem.paper.packings`: packing statistics and E(theta) (Section 4, Fig. 3) and the
  sub-assembly sizes N_avg(m) (Fig. 5), from the packing files;
- :mod:`~granfem.paper.analysis`: the derived numbers (deviations, slopes, ratios, fits);
- :mod:`~granfem.paper.figures` (matplotlib, Agg) and :mod:`~granfem.paper.tables`;
- :mod:`~granfem.paper.command`: the command line.
"""
