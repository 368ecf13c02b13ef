"""``mean_field_exact``: the affine field over the actual contacts (the system's kinematics,
no matrix). Its energy is the uniform-strain (Voigt) upper bound of the exact moduli: the
exact field minimises the energy (Eq. 9)."""

from __future__ import annotations

from granfem.methods.registry import PREDICTORS, Axis, Bound, Method, predicted, register


def compute(study, rows):
    response = study.evaluate({name: None for name in study.loadings})
    tensor = None if response.tensor is None else response.tensor / study.kn
    yield [study.record("mean_field_exact", row, predicted(response, row["predictor"])
                        .scaled(study.kn), anisotropy=response.anisotropy, tensor=tensor)
           for row in rows]


METHOD = register(Method(
    name="mean_field_exact", doc="the affine field over the actual contacts",
    compute=compute, axes=(Axis("predictor", values=PREDICTORS, show=None, file=None),),
    needs=("system",), columns=("anisotropy",),
    bounds={"energy": Bound("upper", "Eq. 9")},
))
