"""The numerical methods of the twin, by the names that configuration files and provenance use.

Four kinds, each a small immutable object held by :class:`~idapbc_jax.Experiment` (a static
setting, so changing one recompiles and changing a physical leaf does not):

- ``integrator``: the plant step, a :class:`~idapbc_jax.integrate.PlantStep`;
- ``velocity_estimator``: a :class:`~idapbc_jax.twin.VelocityEstimator`;
- ``observer``: the observer's update over a sample, an :class:`~idapbc_jax.twin.ObserverStep`;
- ``quantization``: the encoders, a :class:`~idapbc_jax.twin.Quantiser`.

Names are resolved here, once, where a value enters (a configuration, a flag, or a name given to
``Experiment``); the code that runs calls the objects and never compares names.

A method of one's own joins the registry with :func:`register`; from then on configurations,
flags and provenance name it like the built-in ones. An installed package can register its
methods for the command line too, through an entry point of the group :data:`ENTRY_POINTS`
(``[project.entry-points."idapbc_jax.methods"]`` ``halved = "mypackage:Halved"``: a subclass of a
kind's base class, or an instance of one), loaded the first time a name is looked up.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from ._integrate import ETDRK4, Midpoint, PlantStep, SemiImplicit
from ._observer import EulerObserver, ExactObserver, ObserverStep
from ._params import ParameterError
from ._twin import BackwardDifference, Dither, ExactVelocity, FilteredDifference, Quantiser, Rounding, VelocityEstimator

__all__ = ["METHODS", "METHOD_KINDS", "ENTRY_POINTS", "method", "method_names", "register", "INTEGRATORS"]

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


ENTRY_POINTS = "idapbc_jax.methods"
"""The entry-point group through which installed packages register methods (:func:`register`)."""

_LOADED: list[bool] = []


def _kind_of(value: Any) -> str:
    for kind, base in METHOD_KINDS.items():
        if isinstance(value, base):
            return kind
    raise ParameterError(
        f"{value!r} is not a method: register an instance of one of "
        + ", ".join(b.__name__ for b in METHOD_KINDS.values())
    )


def register(value: Any) -> Any:
    """Add the method ``value`` (an instance of a kind's base class, or such a class, which is
    instantiated with no arguments) to :data:`METHODS` under its ``name``, and return it.

    **Raises:** :class:`~idapbc_jax.ParameterError` when ``value`` is not a method, has no name, or
    its name is taken by a different method of its kind. Registering an equal method again does
    nothing.
    """
    if isinstance(value, type):
        value = value()
    kind = _kind_of(value)
    name = getattr(value, "name", None)
    if not isinstance(name, str) or not name:
        raise ParameterError(f"{type(value).__name__} needs a class attribute name (the name configurations use)")
    known = METHODS[kind].get(name)
    if known is not None and known != value:
        raise ParameterError(f"the {kind} name {name!r} is taken by {type(known).__name__}: choose another name")
    METHODS[kind][name] = value
    return value


def _load_entry_points() -> None:
    """Register the methods of installed packages (:data:`ENTRY_POINTS`), once per process."""
    if _LOADED:
        return
    _LOADED.append(True)
    for ep in metadata.entry_points(group=ENTRY_POINTS):
        try:
            register(ep.load())
        except (ImportError, AttributeError, ParameterError) as e:
            raise ParameterError(f"the entry point {ep.name} = {ep.value!r} of {ENTRY_POINTS}: {e}") from None


def method_names(kind: str) -> tuple[str, ...]:
    """The names of the methods of ``kind`` (one of :data:`METHOD_KINDS`), in the registry's order
    (the built-in ones first, then those registered)."""
    _load_entry_points()
    return tuple(METHODS[kind])


INTEGRATORS = tuple(METHODS["integrator"])
"""The names of the plant integrators of :class:`~idapbc_jax.Experiment`."""


def method(kind: str, value: Any) -> Any:
    """The method of ``kind`` that ``value`` names, or ``value`` itself if it is one.

    **Raises:** :class:`~idapbc_jax.ParameterError` naming the kind and the known names when
    ``value`` is neither a known name nor an instance of the kind's base class.
    """
    if isinstance(value, METHOD_KINDS[kind]):
        return value
    if isinstance(value, str) and value not in METHODS[kind]:
        _load_entry_points()
    if isinstance(value, str) and value in METHODS[kind]:
        return METHODS[kind][value]
    known = ", ".join(repr(n) for n in METHODS[kind])
    raise ParameterError(
        f"Experiment.{kind} must be one of {known} (or a {METHOD_KINDS[kind].__name__}), got {value!r}"
    )
