"""Argument types of every ``idapbc`` subcommand: one definition of each check and its message.

Each is an argparse ``type=`` callable: it returns the parsed value or raises
``argparse.ArgumentTypeError`` with one line naming what is wrong, which the parser turns into
``idapbc: error: argument --x: ...`` and exit status 2, before any work is done.

Angles: radians on the whole command line, or a number with the suffix ``deg`` (``170deg``);
``2.97rad`` is accepted too. A bare value that looks like degrees gets a warning.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Collection
from pathlib import Path
from typing import TypeVar

from idapbc_jax import MODES, Loop, ParameterError
from idapbc_jax.io import parse_angle_text
from idapbc_jax.twin import check_mode

__all__ = [
    "finite_float",
    "positive_float",
    "nonneg_float",
    "fraction",
    "positive_int",
    "nonneg_int",
    "encoder_counts",
    "loop",
    "objective",
    "float_list",
    "ANGLE_UNIT",
    "warn",
    "warn_after_parsing",
    "take_pending_warnings",
    "angle",
    "component_value",
    "parse_angle",
    "names_list",
    "name_value",
    "name_values",
    "named_range",
    "input_file",
    "output_dir",
    "output_file",
]

T = TypeVar("T")
Bad = argparse.ArgumentTypeError


def finite_float(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise Bad(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise Bad(f"expected a finite number, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = finite_float(text)
    if v <= 0:
        raise Bad(f"expected a positive number, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    v = finite_float(text)
    if v < 0:
        raise Bad(f"expected a non-negative number, got {text!r}")
    return v


def fraction(text: str) -> float:
    """A finite number in [0, 1)."""
    v = nonneg_float(text)
    if v >= 1:
        raise Bad(f"expected a fraction in [0, 1), got {text!r}")
    return v


def _whole(text: str, least: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise Bad(f"expected a whole number, got {text!r}") from None
    if v < least:
        raise Bad(f"expected a whole number >= {least}, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    return _whole(text, 1)


def nonneg_int(text: str) -> int:
    """A whole number >= 0."""
    return _whole(text, 0)


def encoder_counts(text: str) -> int:
    """Encoder counts per revolution: 0 (an ideal sensor) or a whole number >= 2."""
    v = _whole(text, 0)
    if v == 1:
        raise Bad(f"expected 0 (ideal) or a whole number >= 2, got {text!r}")
    return v


def loop(text: str) -> Loop:
    """``--mode``: the closed loop by its name (``sampled`` or ``continuous``), as a
    :class:`idapbc_jax.Loop`."""
    try:
        return check_mode(text)
    except ParameterError:
        raise Bad(f"expected one of {', '.join(MODES)}, got {text!r}") from None


def objective(text: str):
    """``--objective``: what a fit minimises, by its name (``windows``, ``simulation``, ``both``),
    as an :class:`identification.Objective`."""
    from identification import OBJECTIVES, objective_of

    try:
        return objective_of(text)
    except ParameterError:
        raise Bad(f"expected one of {', '.join(OBJECTIVES)}, got {text!r}") from None


def float_list(n: int | None = None, names: str = "", angles: int = 0) -> Callable[[str], list[float]]:
    """Comma-separated finite numbers, exactly ``n`` of them when given (``names`` says which);
    the first ``angles`` of them are angles (rad unless suffixed ``deg``)."""

    def parse(text: str) -> list[float]:
        parts = [p.strip() for p in text.split(",")]
        try:
            vals = [parse_angle(p) if i < angles else finite_float(p) for i, p in enumerate(parts)]
        except Bad:
            raise Bad(f"expected comma-separated finite numbers, got {text!r}") from None
        if n is not None and len(vals) != n:
            raise Bad(f"expected {n} values {names}, got {len(vals)} in {text!r}")
        return vals

    return parse


def warn(msg: str) -> None:
    """A warning line on stderr: the run goes on."""
    print(f"idapbc: warning: {msg}", file=sys.stderr)


_PENDING: list[str] = []


def warn_after_parsing(msg: str) -> None:
    """A warning found while parsing: printed once the whole command line parsed (an error wins)."""
    _PENDING.append(msg)


def take_pending_warnings() -> list[str]:
    """The warnings of :func:`warn_after_parsing` so far, cleared."""
    out = list(_PENDING)
    _PENDING.clear()
    return out


ANGLE_UNIT = "rad"
"""The unit of an angle written without a suffix, on the whole command line."""


def parse_angle(text: str, unit: str = ANGLE_UNIT, limit: float = 2 * math.pi, what: str = "angle") -> float:
    """An angle in radians from ``text``: a finite number, in ``unit`` ("deg" or "rad") unless it
    ends in an explicit ``deg`` or ``rad`` (:func:`idapbc_jax.io.parse_angle_text`). A value
    without a suffix whose size exceeds ``limit`` [rad] looks like degrees: it is read as radians,
    with a warning."""
    suffixed = text.strip().lower().endswith(("deg", "rad"))
    try:
        v = parse_angle_text(text)  # a bare number in rad
    except ValueError as e:
        raise Bad(str(e)) from None
    if not suffixed and unit == "deg":
        return math.radians(v)
    if not suffixed and abs(v) > limit:
        warn_after_parsing(f"{what} {text} is read as {v:g} rad, which looks like degrees: write {text}deg for degrees")
    return v


def angle(limit: float = 2 * math.pi, what: str = "angle") -> Callable[[str], float]:
    """An angle (rad unless suffixed ``deg``), returned in radians; see :func:`parse_angle`."""
    return lambda text: parse_angle(text, ANGLE_UNIT, limit, what)


def component_value(limit: float, angles: Collection[str] = ("q1", "q2")) -> Callable[[str, str], float]:
    """value(name, text) for NAME=VALUE and range types: the components named in ``angles`` are
    angles (rad unless suffixed ``deg``, a bare value above ``limit`` warned of), the others
    finite numbers."""
    return lambda name, text: parse_angle(text, ANGLE_UNIT, limit, name) if name in angles else finite_float(text)


def names_list(choices: Collection[str], what: str) -> Callable[[str], tuple[str, ...]]:
    """Comma-separated names from ``choices``, each once, at least one."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(s.strip() for s in text.split(",") if s.strip())
        for n in names:
            if n not in choices:
                raise Bad(f"unknown {what} {n!r}; choose from {', '.join(choices)}")
        if not names or len(set(names)) != len(names):
            raise Bad(f"name each {what} once, got {text!r}")
        return names

    return parse


def _split_name(text: str, choices: Collection[str], form: str, what: str) -> tuple[str, str]:
    if "=" not in text:
        raise Bad(f"{what} entries are {form}, got {text!r}")
    name, value = (s.strip() for s in text.split("=", 1))
    if name not in choices:
        raise Bad(f"unknown {what} {name!r} in {text!r}; choose from {', '.join(choices)}")
    if not value:
        raise Bad(f"{what} entry {text!r} has no value")
    return name, value


def name_value(
    choices: Collection[str], what: str, value: Callable[[str, str], float] | None = None
) -> Callable[[str], tuple[str, float]]:
    """One NAME=VALUE, NAME from ``choices``; ``value(name, text)`` parses the value (default a
    finite number)."""

    def parse(text: str) -> tuple[str, float]:
        name, v = _split_name(text, choices, "NAME=VALUE", what)
        try:
            return name, value(name, v) if value is not None else finite_float(v)
        except Bad as e:
            raise Bad(f"{what} {text!r}: {e}") from None

    return parse


def name_values(choices: Collection[str], what: str) -> Callable[[str], dict[str, float]]:
    """Comma-separated NAME=VALUE pairs as a dict; each name once."""
    one = name_value(choices, what)

    def parse(text: str) -> dict[str, float]:
        out: dict[str, float] = {}
        for part in (s for s in text.split(",") if s.strip()):
            name, v = one(part)
            if name in out:
                raise Bad(f"{what} names {name} twice")
            out[name] = v
        return out

    return parse


def named_range(
    choices: Collection[str], what: str, points: bool, value: Callable[[str, str], float] | None = None
) -> Callable[[str], tuple[str, tuple]]:
    """NAME=LO:HI (``points=False``) or NAME=LO:HI:N, finite with LO <= HI and N >= 1.

    ``value(name, text)`` parses LO and HI (default a finite number; angles use their unit).
    """
    form = "NAME=LO:HI:N" if points else "NAME=LO:HI"
    n_fields = 3 if points else 2

    def parse(text: str) -> tuple[str, tuple]:
        name, spec = _split_name(text, choices, form, what)
        parts = spec.split(":")
        if len(parts) != n_fields:
            raise Bad(f"{what} entry {text!r} needs {n_fields} values separated by ':'")
        try:
            lo, hi = (value(name, p) if value is not None else finite_float(p) for p in parts[:2])
        except Bad:
            raise Bad(f"{what} entry {text!r}: LO and HI must be finite numbers") from None
        if lo > hi:
            raise Bad(f"{what} entry {text!r}: LO and HI must be finite with LO <= HI")
        if not points:
            return name, (lo, hi)
        try:
            n = positive_int(parts[2])
        except Bad:
            raise Bad(f"{what} entry {text!r}: N must be a whole number >= 1") from None
        return name, (lo, hi, n)

    return parse


def input_file(*suffixes: str) -> Callable[[str], Path]:
    """An existing, readable file, with one of ``suffixes`` (lower case, with the dot) if given."""

    def parse(text: str) -> Path:
        p = Path(text)
        if suffixes and p.suffix.lower() not in suffixes:
            raise Bad(f"{text}: expected a {' or '.join(suffixes)} file")
        if not p.is_file():
            raise Bad(f"{text}: no such file")
        if not os.access(p, os.R_OK):
            raise Bad(f"{text}: not readable")
        return p

    return parse


def _check_folder(folder: Path, text: str) -> None:
    """Check that ``folder`` could be written: it is a writable folder, or the nearest folder
    above it that exists is. Nothing is created: the command creates its outputs once its
    checks have passed, so a refused run leaves nothing behind."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise Bad(f"cannot write into {folder} for {text}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise Bad(f"cannot write into {folder} for {text}: {probe} is not writable")


def output_dir(text: str) -> Path:
    """A folder to write into: an existing writable folder, or one that can be created (it is
    created only when the command writes its first file)."""
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise Bad(f"{text} exists and is not a directory")
    _check_folder(p, text)
    return p


def output_file(suffix: str) -> Callable[[str], Path]:
    """A file to write, ending in ``suffix``, in a folder that is writable or can be created."""

    def parse(text: str) -> Path:
        p = Path(text)
        if p.suffix.lower() != suffix:
            raise Bad(f"must name a {suffix} file, got {text!r}")
        if p.is_dir():
            raise Bad(f"{text} is a directory")
        _check_folder(p.parent, text)
        return p

    return parse
