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
- :mod:`~granfem.paper.packings`: packing statistics and E(theta) (Section 4, Fig. 3), the
  sub-assembly sizes N_avg(m) (Fig. 5) and structure measures, from the packing files;
- :mod:`~granfem.paper.bounds`: the lower bound on K from the packing's own contact forces;
- :mod:`~granfem.paper.analysis`: the derived numbers (deviations, slopes, ratios, fits);
- :mod:`~granfem.paper.figures` (matplotlib, Agg), :mod:`~granfem.paper.tables` (CSV) and
  :mod:`~granfem.paper.markdown` (tables.md);
- :mod:`~granfem.paper.prestressed`: Figs. 7, 9, 10 with contact.prestress;
- :mod:`~granfem.paper.command`: the command line.

Separate experiments (their own command lines, results in scripts/results/paper/):
scripts/experiments/stability.py (the numerical extremes) and scripts/experiments/isostatic.py
(what sets K(1)/K(kt -> 0) at equal coordination).
"""
