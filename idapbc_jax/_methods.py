"""The numerical methods of the twin, by the names that configuration files and provenance use.

Four kinds, each a small immutable object held by :class:`~idapbc_jax.Experiment` (a static
setting, so changing one recompiles and changing a physical leaf does not):

- ``integrator``: the plant step, a :class:`~idapbc_jax.integrate.PlantStep`;
- ``velocity_estimator``: a :class:`~idapbc_jax.twin.VelocityEstimator`;
- ``observer``: the observer's update over a sample, an :class:`~idapbc_jax.twin.ObserverStep`;
- ``quantization``: the encoders, a :class:`~idapbc_jax.twin.Quantiser`.

Names are resolved here, once, where a value enters (a configuration, a flag, or a name given to
``Experiment``); the code that runs calls the objects and never compares names.
"""

from __future__ import annotations

from typing import Any

from ._integrate import ETDRK4, Midpoint, PlantStep, SemiImplicit
from ._observer import EulerObserver, ExactObserver, ObserverStep
from ._params import ParameterError
from ._twin import BackwardDifference, Dither, ExactVelocity, FilteredDifference, Quantiser, Rounding, VelocityEstimator

__all__ = ["METHODS", "METHOD_KINDS", "method", "method_names", "INTEGRATORS"]

METHOD_KINDS: dict[str, type] = {
    "integrator": PlantStep,
    "velocity_estimator": VelocityEstimator,
    "observer": ObserverStep,
    "quantization": Quantiser,
}
"""The field of :class:`~idapbc_jax.Experiment` of each kind of method, and the kind's base class."""

_ALL: dict[str, tuple[Any, ...]] = {
    "integrator": (ETDRK4(), Midpoint(), SemiImplicit()),
    "velocity_estimator": (BackwardDifference(), FilteredDifference(), ExactVelocity()),
    "observer": (ExactObserver(), EulerObserver()),
    "quantization": (Rounding(), Dither()),
}
METHODS: dict[str, dict[str, Any]] = {kind: {m.name: m for m in ms} for kind, ms in _ALL.items()}
"""The registry: for each kind, its methods by name (the one place where names map to methods)."""


def method_names(kind: str) -> tuple[str, ...]:
    """The names of the methods of ``kind`` (one of :data:`METHOD_KINDS`), in the registry's order."""
    return tuple(METHODS[kind])


INTEGRATORS = method_names("integrator")
"""The names of the plant integrators of :class:`~idapbc_jax.Experiment`."""


def method(kind: str, value: Any) -> Any:
    """The method of ``kind`` that ``value`` names, or ``value`` itself if it is one.

    **Raises:** :class:`~idapbc_jax.ParameterError` naming the kind and the known names when
    ``value`` is neither a known name nor an instance of the kind's base class.
    """
    if isinstance(value, METHOD_KINDS[kind]):
        return value
    if isinstance(value, str) and value in METHODS[kind]:
        return METHODS[kind][value]
    known = ", ".join(repr(n) for n in METHODS[kind])
    raise ParameterError(
        f"Experiment.{kind} must be one of {known} (or a {METHOD_KINDS[kind].__name__}), got {value!r}"
    )
