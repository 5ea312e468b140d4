"""Models: the class of nonholonomic systems and the WMR instance."""

from .wmr import (
                  WMRParameters,
                  linearizing_torque,
                  nf_rhs,
                  nf_terms,
                  normal_form,
                  normal_form_inverse,
                  plant_rhs,
)

__all__ = ["WMRParameters", "linearizing_torque", "nf_rhs", "nf_terms", "normal_form",
           "normal_form_inverse", "plant_rhs"]
