"""Batch tuning of the IDA-PBC gains k1, k2, k3, kp, kv inside the admissible set.

objective -> constraint parametrisation -> optimise (optax) -> report
"""

from ._constraints import GainConstraints as GainConstraints
from ._constraints import GainMap as GainMap
from ._constraints import constraint_margins as constraint_margins
from ._constraints import k3_bound as k3_bound
from ._constraints import satisfies as satisfies
from ._design import PAPER_SCALED as PAPER_SCALED
from ._design import DesignSettings as DesignSettings
from ._design import GainDesign as GainDesign
from ._design import NaturalUnits as NaturalUnits
from ._design import design_gains as design_gains
from ._design import natural_units as natural_units
from ._objective import AGGREGATES as AGGREGATES
from ._objective import REACH_RANGES as REACH_RANGES
from ._objective import RIG_DRAWN as RIG_DRAWN
from ._objective import TRAINING_RANGES as TRAINING_RANGES
from ._objective import CostWeights as CostWeights
from ._objective import ReachTolerance as ReachTolerance
from ._objective import SensorDraws as SensorDraws
from ._objective import batch_cost as batch_cost
from ._objective import cost_report as cost_report
from ._objective import friction_draws as friction_draws
from ._objective import rig_draws as rig_draws
from ._objective import rollout_costs as rollout_costs
from ._objective import sampled_reach as sampled_reach
from ._objective import sensor_draws as sensor_draws
from ._optimise import CUTOFF_RANGE as CUTOFF_RANGE
from ._optimise import TuneResult as TuneResult
from ._optimise import TuneSettings as TuneSettings
from ._optimise import tune as tune
from ._pareto import PARETO_OBJECTIVES as PARETO_OBJECTIVES
from ._pareto import ParetoFront as ParetoFront
from ._pareto import ParetoSettings as ParetoSettings
from ._pareto import pareto_tune as pareto_tune
from ._pareto import pareto_weights as pareto_weights
from ._report import plot_cost_distribution as plot_cost_distribution
from ._report import plot_cost_history as plot_cost_history
from ._report import plot_pareto_front as plot_pareto_front
from ._report import plot_responses as plot_responses
from ._report import write_history_csv as write_history_csv
