"""Batch tuning of the IDA-PBC gains k1, k2, k3, kp, kv inside the admissible set.

objective -> constraint parametrisation -> optimise (optax)
"""

from ._constraints import GAIN_NAMES as GAIN_NAMES
from ._constraints import GainConstraints as GainConstraints
from ._constraints import GainMap as GainMap
from ._constraints import constraint_margins as constraint_margins
from ._constraints import satisfies as satisfies
from ._objective import Box as Box
from ._objective import CostWeights as CostWeights
from ._objective import batch_cost as batch_cost
from ._objective import cost_report as cost_report
from ._objective import friction_draws as friction_draws
from ._objective import grid_starts as grid_starts
from ._objective import rollout_costs as rollout_costs
from ._objective import sample_starts as sample_starts
from ._optimise import TuneResult as TuneResult
from ._optimise import TuneSettings as TuneSettings
from ._optimise import tune as tune
