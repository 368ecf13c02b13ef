"""The paper's own numbers (Kruyt, Agnolin, Luding & Rothenburg, JMPS), with where each is
stated. Keys are the paper's assemblies by coordination number: ``G353``, ``G408``, ``G429``.
Values the paper gives only as a figure are not here (we do not read numbers off plots)."""

from __future__ import annotations

# Section 4: the two 50,000-disk assemblies (Γ after rattlers and filtering).
PACKINGS = {
    "G353": {"N": 50000, "coordination": 3.53, "packing_fraction": 0.756,
             "rattlers_no_contact": 0.08, "filter_removed_percent": 1.5,
             "history": "a succession of frictionless and frictional isotropic compressions"},
    "G408": {"N": 50000, "coordination": 4.08, "packing_fraction": 0.829,
             "rattlers_no_contact": 0.02, "filter_removed_percent": 0.3,
             "history": "isotropic compression of a frictionless gas"},
    "G429": {"coordination": 4.29, "history": "not stated (Section 5.5: 'a denser assembly')"},
}

# Section 5.2: average relative deviation of the stress-based predictions from the exact
# (DEM) value over the paper's kt/kn range, in per cent, for m = 2, 3, 4.
DEVIATION = {
    ("G353", "K"): {2: 8.0, 3: 4.0, 4: 2.0},
    ("G408", "K"): {2: 4.0, 3: 3.0, 4: 2.0},
    ("G353", "G"): {2: 38.0, 3: 16.0, 4: 2.0},
    ("G408", "G"): {2: 13.0, 3: 6.0, 4: 2.0},
}

# Section 5.2: "the average relative deviation is 140 %" (uniform strain, G, Γ 3.53);
# Section 6: uniform strain "can be off by a factor 2-3" at Γ 3.53.
UNIFORM_STRAIN_G_DEVIATION = {"G353": 140.0}

# Section 5.5, Fig. 9: K/kn scales linearly with kt/kn for small kt/kn at Γ 3.53 (slope 1);
# K(kt/kn = 1) / K(kt/kn -> 0) is about 40 at Γ 4.08 and about 2.5 at Γ 4.29.
SMALL_KT_SLOPE = {"G353": 1.0}
K_RATIO = {"G408": 40.0, "G429": 2.5}

# Section 5.5, Fig. 10: "For small stiffness ratio k_t/k_n, G/K becomes constant."
# Section 5.4: pseudo-inverse against filtering, "relative differences ... smaller than 0.1 %".
PINV_DIFFERENCE_PERCENT = 0.1

# Section 5.1 / Fig. 6 (Γ 4.08, kt/kn 0.5): every prediction lies above the exact value and
# the stress-based ones are closer to it. Section 5.3 / Fig. 8: the average stiffness is worse
# except for m = 1, and hardly improves for m >= 2.
# Section 4 / Fig. 4: a near-singular sub-assembly of order m = 2 with condition number
# (largest over smallest eigenvalue of Eq. 16's matrix) 1300; kt/kn is not stated (ours: 0.5,
# the ratio every pinv scene runs).
FIG4_CONDITION = 1300.0
FIG4_ORDER = 2
FIG4_KT = 0.5
FIG6_KT = 0.5
FIG8_KT = 0.5


def family(packing: str) -> str:
    """The paper's assembly a packing label stands for ('G408_N2000' -> 'G408'; the history
    variant 'G408f' -> 'G408', the paper's Γ)."""
    name = packing.split("_N")[0]
    return name[:4] if name[:4] in PACKINGS else name
