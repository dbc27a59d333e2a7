"""The ``idapbc`` command line: the top layer, over the core, the domain of attraction,
identification and tuning (``python -m idapbc_jax`` or the ``idapbc`` script)."""

from ._common import CliError as CliError
from ._main import COMMANDS as COMMANDS
from ._main import build_parser as build_parser
from ._main import main as main
