"""The integrators (expert tier): the ETDRK4 step with the Dahl decay and its coupling treated
exactly, its φ functions, the cheaper semi-implicit plant step (the bristle exact), and the
continuous-time closed-loop step and rollout.
"""

from ._integrate import DEFAULT_DT as DEFAULT_DT
from ._integrate import DEFAULT_OUTPUT_DT as DEFAULT_OUTPUT_DT
from ._integrate import ETDRK4 as ETDRK4
from ._integrate import ContinuousRollout as ContinuousRollout
from ._integrate import Midpoint as Midpoint
from ._integrate import PlantStep as PlantStep
from ._integrate import SemiImplicit as SemiImplicit
from ._integrate import closed_loop_step as closed_loop_step
from ._integrate import etdrk4_step as etdrk4_step
from ._integrate import friction_coupling as friction_coupling
from ._integrate import midpoint_plant_step as midpoint_plant_step
from ._integrate import phi_doubling as phi_doubling
from ._integrate import phi_functions as phi_functions
from ._integrate import rollout_continuous as rollout_continuous
from ._integrate import semi_implicit_plant_step as semi_implicit_plant_step
from ._methods import INTEGRATORS as INTEGRATORS
