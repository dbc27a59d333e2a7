"""The stability certificate and the Lyapunov estimate of the domain of attraction (expert tier)."""

from ._certificate import hd_total as hd_total
from ._certificate import hd_total_rate as hd_total_rate
from ._certificate import hd_total_rate_closed_form as hd_total_rate_closed_form
from ._lyapunov import CertifiedReach as CertifiedReach
from ._lyapunov import LyapunovEstimate as LyapunovEstimate
from ._lyapunov import certified_reach as certified_reach
from ._lyapunov import in_lyapunov_estimate as in_lyapunov_estimate
from ._lyapunov import lyapunov_estimate as lyapunov_estimate
from ._lyapunov import min_potential_over_arm as min_potential_over_arm
from ._lyapunov import starts_in_lyapunov_estimate as starts_in_lyapunov_estimate
