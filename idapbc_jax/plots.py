"""Figures of simulated runs, as matplotlib ``Figure`` objects (``ax=``/``fig=`` to draw into yours)."""

from ._plots import CASE_STYLES as CASE_STYLES
from ._plots import PAGE_DPI as PAGE_DPI
from ._plots import REPRODUCTION_FIGURES as REPRODUCTION_FIGURES
from ._plots import fmt as fmt
from ._plots import moving_average as moving_average
from ._plots import new_axes as new_axes
from ._plots import new_figure as new_figure
from ._plots import plot_joint as plot_joint
from ._plots import plot_overview as plot_overview
from ._plots import plot_reproduction as plot_reproduction
from ._plots import plot_torque as plot_torque
from ._plots import plot_trajectory as plot_trajectory
from ._plots import summary_page as summary_page
from ._plots import wrap_text as wrap_text
