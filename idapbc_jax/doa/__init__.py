"""The domain of attraction by massive rollouts: starts -> sweep -> report -> plots.

An application on the core (:mod:`idapbc_jax`): every start is classified as converged or failed
by a statistics-only rollout of the closed loop, compared with the Lyapunov estimate L_V(c*).
"""

from ._certify import Certify as Certify
from ._certify import boundary_mask as boundary_mask
from ._certify import uncertain_starts as uncertain_starts
from ._certify import wilson_interval as wilson_interval
from ._plots import AXIS_LABELS as AXIS_LABELS
from ._plots import axis_values as axis_values
from ._plots import plot_doa_line as plot_doa_line
from ._plots import plot_doa_scatter as plot_doa_scatter
from ._plots import plot_doa_slice as plot_doa_slice
from ._refine import MAX_REFINED_POINTS as MAX_REFINED_POINTS
from ._refine import refine_grid as refine_grid
from ._refine import refined_lattice as refined_lattice
from ._report import RESULT_KIND as RESULT_KIND
from ._report import DoaReport as DoaReport
from ._report import DoaSlice as DoaSlice
from ._report import DoaStudy as DoaStudy
from ._report import doa_summary as doa_summary
from ._report import domain_of_attraction as domain_of_attraction
from ._report import fraction_text as fraction_text
from ._report import write_study as write_study
from ._starts import START_NAMES as START_NAMES
from ._starts import GridStarts as GridStarts
from ._starts import RandomStarts as RandomStarts
from ._starts import equilibrium_start as equilibrium_start
from ._starts import initial_states as initial_states
from ._sweep import CONVERGED as CONVERGED
from ._sweep import FAILED as FAILED
from ._sweep import UNDECIDED as UNDECIDED
from ._sweep import DoaResult as DoaResult
from ._sweep import SweepFidelity as SweepFidelity
from ._sweep import Tolerance as Tolerance
from ._sweep import cast_parameters as cast_parameters
from ._sweep import classify_start as classify_start
from ._sweep import sweep as sweep
