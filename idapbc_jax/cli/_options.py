"""A command's own options from a configuration file, and the record of the options a run was given.

A TOML configuration may hold, beside its physical tables, one table per command with that
command's options under their long names (``[simulate] duration = 20``, ``[doa] samples = 4000``,
``[tune] steps = 30``; dashes or underscores). A result file of idapbc records its run's options the
same way, under its command's name in ``"config"``, so ``--config result.json`` given to the command
that wrote it runs that run again. Precedence, last wins: the option's default, the file's table,
the command line.

A value is checked by the same argument type as the flag (:mod:`._types`), and a bad one is one line
naming the file, the table and the key. Physical settings have their own tables (``[experiment]``
...), and outputs (``--out``, ``--plot``) are given on the command line; a command table that names
them is refused, so every value has one place.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from idapbc_jax.io import ConfigError, ConfigFile

__all__ = ["OUTPUT_DESTS", "physical_flags", "given_options", "recorded_options", "table_tokens", "config_path_in"]

OUTPUT_DESTS = ("out", "plot")
"""Options that name outputs: given on the command line, never taken from a file."""
_NOT_OPTIONS = ("help", "config", "gains", "friction", "model_friction")


def _long_name(action: argparse.Action) -> str:
    longs = [s for s in action.option_strings if s.startswith("--") and not s.startswith("--no-")]
    return (longs or action.option_strings or [action.dest])[0].lstrip("-")


def physical_flags(sub: argparse.ArgumentParser) -> dict[str, tuple[str, str, Any, str]]:
    """{dest: (table, key, value, flag)} of the subcommand's flags that set a configuration key."""
    out = {}
    for a in sub._actions:
        mark = getattr(a, "physical", None)
        if mark is not None:
            table, key, value = mark
            out[a.dest] = (table, key, value, "/".join(a.option_strings))
    return out


def _own_actions(sub: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The subcommand's own options by dest: neither physical, nor a file of physical settings, nor help."""
    return {
        a.dest: a
        for a in sub._actions
        if a.dest not in _NOT_OPTIONS and getattr(a, "physical", None) is None and a.dest != argparse.SUPPRESS
    }


def given_options(sub: argparse.ArgumentParser, argv: Sequence[str]) -> dict[str, Any]:
    """The options of ``argv`` (after the command's name) that were given, as given: {dest: the
    text (a list of texts for several values, a bool for a switch)}. Defaults are left out."""
    raw = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    for a in sub._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        kw: dict[str, Any] = {"dest": a.dest, "default": argparse.SUPPRESS}
        if a.nargs == 0 or isinstance(a, argparse.BooleanOptionalAction):
            if isinstance(a, argparse.BooleanOptionalAction):
                kw["action"] = argparse.BooleanOptionalAction
            else:
                kw["action"] = "store_const"
                kw["const"] = a.const
        else:
            kw["nargs"] = a.nargs
            if isinstance(a, argparse._AppendAction):
                kw["action"] = "append"
        if not a.option_strings:  # a positional
            kw.pop("dest")
            kw["nargs"] = "?" if a.nargs is None else "*" if a.nargs in ("+", "*") else a.nargs
            raw.add_argument(a.dest, **kw)
        else:
            raw.add_argument(*a.option_strings, **kw)
    ns, _ = raw.parse_known_args(list(argv))
    return {k: v for k, v in vars(ns).items() if v is not argparse.SUPPRESS and k not in ("help",)}


def recorded_options(sub: argparse.ArgumentParser, argv: Sequence[str]) -> dict[str, Any]:
    """The run's own options as given (file and command line), to record in its result under the
    command's name by their flags' long names: every option but the physical ones, their files and
    the outputs."""
    own = _own_actions(sub)
    given = given_options(sub, argv)
    return {_long_name(own[k]): v for k, v in given.items() if k in own and k not in OUTPUT_DESTS}


def config_path_in(argv: Sequence[str]) -> Path | None:
    """The ``--config FILE`` of a subcommand's arguments (the last one given), or None."""
    path = None
    for i, tok in enumerate(argv):
        if tok == "--":
            break
        if tok == "--config" and i + 1 < len(argv):
            path = argv[i + 1]
        elif tok.startswith("--config="):
            path = tok.split("=", 1)[1]
    return None if path is None else Path(path)


def _texts(value: Any, where: str) -> list[str]:
    if isinstance(value, list | tuple):
        out = [_texts(v, where)[0] for v in value]
        if not out:
            raise ConfigError(f"{where} is an empty list")
        return out
    if isinstance(value, bool):
        raise ConfigError(f"{where} takes a value, got {value!r}")
    if isinstance(value, int | float | str):
        return [value if isinstance(value, str) else repr(value) if isinstance(value, float) else str(value)]
    raise ConfigError(f"{where} must be a number, a string or a list of them, got {value!r}")


def table_tokens(
    sub: argparse.ArgumentParser, command: str, conf: ConfigFile, skip: set[str]
) -> tuple[list[str], list[str]]:
    """Command-line tokens (positionals, options) for the options of ``conf``'s ``[command]``
    table, each checked as its flag is; the dests in ``skip`` (given on the command line) are
    left to the command line. Positionals go before the command line's tokens, options after.

    **Raises:** :class:`ConfigError` naming the file, the table and the key of a bad entry."""
    table = conf.commands.get(command) or {}
    own = _own_actions(sub)
    by_name = {d.replace("_", "-"): d for d in own}
    by_name.update({_long_name(a): d for d, a in own.items()})  # the flag's name wins over its dest
    tokens: list[str] = []
    positionals: list[str] = []
    for key, value in table.items():
        where = f"{conf.path}: [{command}] {key}"
        dest = by_name.get(str(key).replace("_", "-"))
        if dest is None:
            phys = {a.dest.replace("_", "-"): a for a in sub._actions if getattr(a, "physical", None) is not None}
            a = phys.get(str(key).replace("_", "-"))
            if a is not None:
                t, k, _ = a.physical  # type: ignore[attr-defined]
                raise ConfigError(f"{where}: a setting of the rig or the twin; write it as [{t}] {k}")
            if str(key).replace("_", "-") in OUTPUT_DESTS or key in _NOT_OPTIONS:
                raise ConfigError(f"{where}: files and outputs are given on the command line")
            known = ", ".join(sorted(_long_name(a) for d, a in own.items() if d not in OUTPUT_DESTS))
            raise ConfigError(f"{where}: unknown option of idapbc {command}; known: {known}")
        if dest in OUTPUT_DESTS:
            raise ConfigError(f"{where}: outputs are given on the command line")
        a = own[dest]
        flag = next((s for s in a.option_strings if s.startswith("--")), None)
        if a.nargs == 0 or isinstance(a, argparse.BooleanOptionalAction):
            if not isinstance(value, bool):
                raise ConfigError(f"{where} must be true or false, got {value!r}")
            if dest in skip:
                continue
            assert flag is not None  # a switch is an option
            if isinstance(a, argparse.BooleanOptionalAction):
                tokens.append(flag if value else f"--no-{flag.removeprefix('--')}")
            elif value:
                tokens.append(flag)
            continue
        texts = _texts(value, where)
        if a.nargs in (None, "?") and not isinstance(a, argparse._AppendAction):
            texts = [
                ",".join(texts)
            ]  # a list of one option's values: its comma-separated form (x0 = [0, "170deg", 0, 0])
        for text in texts:
            try:
                parsed = a.type(text) if callable(a.type) else text
            except (argparse.ArgumentTypeError, ValueError, TypeError) as e:
                raise ConfigError(f"{where}: {e}") from None
            if a.choices is not None and parsed not in a.choices:
                raise ConfigError(f"{where} must be one of {', '.join(map(str, a.choices))}, got {text!r}")
        if dest in skip:  # checked all the same: a bad file is refused even where a flag wins
            continue
        if flag is None:  # a positional
            positionals += texts
        elif isinstance(a, argparse._AppendAction) or a.nargs in (None, "?"):
            for text in texts:
                tokens.append(f"{flag}={text}")
        else:
            tokens += [flag, *texts]
    return positionals, tokens
