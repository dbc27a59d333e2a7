"""The ``idapbc`` command: one fixed table of subcommands over the core and the applications.

It parses, resolves the configuration once, calls the library and writes files; it holds no
physics. Bad input (a flag, a configuration, a log, a parameter out of its range) is one line on
stderr (``idapbc: error: ...``) and exit status 2, before any work and before any output is
created. Anything else is a failure that is not the user's: exit status 1, one line with the
error's type, and the traceback with ``--traceback`` or ``IDAPBC_DEBUG=1``. Warnings are lines
starting with ``idapbc: warning:``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path

from idapbc_jax import ParameterError, __version__
from idapbc_jax.io import read_config
from identification import LogError

from ._common import CliError, Command, warn
from ._design import DESIGN
from ._doa import DOA
from ._identify import EXCITE, IDENTIFY
from ._options import config_path_in, given_options, physical_flags, recorded_options, table_tokens
from ._simulate import CONFIG, INFO, REPRODUCE, SIMULATE
from ._tune import TUNE
from ._types import take_pending_warnings

__all__ = ["main", "build_parser", "COMMANDS"]

COMMANDS: tuple[Command, ...] = (SIMULATE, REPRODUCE, INFO, CONFIG, DESIGN, IDENTIFY, EXCITE, TUNE, DOA)
"""Every subcommand, in the order ``idapbc --help`` lists them."""
_BY_NAME = {c.name: c for c in COMMANDS}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, no usage dump
        raise CliError(message)


def cache_dir() -> Path:
    """Where compiled programs are kept between calls: $IDAPBC_CACHE_DIR, else the user's cache."""
    if os.environ.get("IDAPBC_CACHE_DIR"):
        return Path(os.environ["IDAPBC_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "idapbc" / "jax"


def _use_compilation_cache(jax) -> None:
    """JAX's persistent compilation cache: a second identical call loads what the first compiled."""
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warn(f"no compilation cache: cannot create {path} ({e.strerror or e})")
        return
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the many small ones add up
    from idapbc_jax.programs import use_program_cache

    use_program_cache(path / "programs")  # and the traced programs, so a second call need not trace them


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning of the library, printed as ``idapbc: warning: ...`` (its text, no source line)."""
    warn(str(message))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="idapbc",
        allow_abbrev=False,
        description="IDA-PBC with Dahl friction compensation: Furuta pendulum simulator",
    )
    parser.add_argument("--version", action="version", version=f"idapbc {__version__}")
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help=f"do not use the persistent compilation cache ({cache_dir()}; also IDAPBC_NO_CACHE=1)",
    )
    parser.add_argument(
        "--traceback",
        action="store_true",
        help="print the traceback of an unexpected error (also IDAPBC_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for c in COMMANDS:
        c.add_arguments(sub.add_parser(c.name, help=c.help, description=c.help, allow_abbrev=False))
    return parser


_GLOBAL_FLAGS = ("--no-cache", "--traceback")


def _command_index(argv: list[str]) -> int | None:
    """Where the subcommand's name stands in ``argv`` (after the global flags), or None."""
    i = 0
    while i < len(argv) and argv[i] in _GLOBAL_FLAGS:
        i += 1
    return i if i < len(argv) and argv[i] in _BY_NAME else None


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]


_RESULT_USE = {
    "tune": "for its tuned gains give --gains {path}",
    "identify": "for its fitted friction give --friction {path}",
}


def _with_config_tables(parser: argparse.ArgumentParser, argv: list[str]):
    """``argv`` with the options of ``--config``'s table for the command put in where the command
    line does not give them, and the configuration as read (None without --config)."""
    i = _command_index(argv)
    if i is None:
        return argv, None
    name, tail = argv[i], argv[i + 1 :]
    path = config_path_in(tail)
    if path is None or not path.is_file() or path.suffix.lower() not in (".toml", ".json"):
        return argv, None  # none, or argparse names what is wrong with it
    conf = read_config(path)
    if conf.result_of is not None and conf.result_of != name and name != "config":
        use = _RESULT_USE.get(conf.result_of, "").format(path=path)
        raise CliError(
            f"--config {path} is a result of idapbc {conf.result_of}: as --config it reruns that run "
            f"(idapbc {conf.result_of} --config {path} ...)" + (f"; {use}" if use else "")
        )
    sub = _subparser(parser, name)
    positionals, options = table_tokens(sub, name, conf, skip=set(given_options(sub, tail)))
    return argv[: i + 1] + positionals + tail + options, conf


def _check_unknown_options(parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """Name an unknown flag before argparse complains about missing required ones."""
    i = _command_index(argv)
    if i is None:
        return
    argv = argv[i:]
    sub = _subparser(parser, argv[0])
    known = set(sub._option_string_actions)
    for tok in argv[1:]:
        if tok == "--":
            break
        if tok.startswith("-") and not re.fullmatch(r"-[0-9.]+(e-?[0-9]+)?(,.*)?", tok):
            name = tok.split("=", 1)[0]
            if name not in known:
                raise CliError(f"unknown option {name} for 'idapbc {argv[0]}' (see idapbc {argv[0]} --help)")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--x0 -0.1,3,0,0`` -> ``--x0=-0.1,3,0,0`` (argparse would take the value for a flag)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok.startswith("--") and "=" not in tok and nxt is not None and re.match(r"-[0-9.]", nxt):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(arguments: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if arguments is None else arguments)
    show_traceback = "--traceback" in argv[: (_command_index(argv) or 0) + 1] or bool(os.environ.get("IDAPBC_DEBUG"))
    try:
        parser = build_parser()
        argv = _join_negative_values(argv)
        if argv == ["--version"]:
            print(f"idapbc {__version__}")
            return 0
        _check_unknown_options(parser, argv)
        take_pending_warnings()
        given = list(argv)
        argv, conf = _with_config_tables(parser, argv)
        args = parser.parse_args(argv)
        for w in take_pending_warnings():
            warn(w)
        args.argv = given  # recorded in the result files: what was typed
        if args.command is None:
            parser.print_help(sys.stderr)
            raise CliError("a command is required: " + ", ".join(_BY_NAME))
        sub = _subparser(parser, args.command)
        i = _command_index(argv)
        args.config_file_ = conf
        args.physical_ = physical_flags(sub)
        args.options_ = recorded_options(sub, argv[(i or 0) + 1 :])
        import jax

        if not os.environ.get("IDAPBC_FLOAT32"):
            jax.config.update("jax_enable_x64", True)
        if not (args.no_cache or os.environ.get("IDAPBC_NO_CACHE")):
            _use_compilation_cache(jax)
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning  # the library's warnings as the command's own lines
            return _BY_NAME[args.command].run(args) or 0
    except (CliError, ParameterError, LogError) as e:  # bad input (ConfigError is a ParameterError)
        take_pending_warnings()
        print(f"idapbc: error: {e}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("idapbc: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - not the user's: exit 1, the traceback on request
        if show_traceback:
            traceback.print_exc()
        kind = "error" if isinstance(e, OSError) else f"error ({type(e).__name__})"
        hint = "" if show_traceback else " (--traceback or IDAPBC_DEBUG=1 prints the traceback)"
        print(f"idapbc: {kind}: {str(e).splitlines()[0] if str(e) else type(e).__name__}{hint}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
