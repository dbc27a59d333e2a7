"""The IDA-PBC design in detail (expert tier): the generic law and its matching residuals,
the Furuta design constants r1..r4, γ1..γ4, ψ, J2, and the Md ≻ 0 checks.
"""

from ._furuta_design import DesignConstants as DesignConstants
from ._furuta_design import design_constants as design_constants
from ._furuta_design import desired_inertia_determinant as desired_inertia_determinant
from ._furuta_design import interconnection_j2 as interconnection_j2
from ._furuta_design import k3_bound_at as k3_bound_at
from ._furuta_design import k3_bound_on as k3_bound_on
from ._furuta_design import md_positive_on as md_positive_on
from ._furuta_design import md_rows_of_md_minv as md_rows_of_md_minv
from ._furuta_design import psi as psi
from ._ida_pbc import IdaPbcDesign as IdaPbcDesign
from ._ida_pbc import annihilator as annihilator
from ._ida_pbc import damping_injection as damping_injection
from ._ida_pbc import energy_shaping as energy_shaping
from ._ida_pbc import ida_pbc_law as ida_pbc_law
from ._ida_pbc import matching_residuals as matching_residuals
from ._info import PRINTED_PAPER as PRINTED_PAPER
