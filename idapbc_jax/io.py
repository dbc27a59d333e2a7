"""Files at the edge: CSV tables, JSON, figures, the TOML configuration of a rig, and the kind of a result file."""

from ._config import COMMAND_TABLES as COMMAND_TABLES
from ._config import CONFIG_KEYS as CONFIG_KEYS
from ._config import CONFIG_UNITS as CONFIG_UNITS
from ._config import ConfigError as ConfigError
from ._config import ConfigFile as ConfigFile
from ._config import ConfigKey as ConfigKey
from ._config import config_dict as config_dict
from ._config import config_toml as config_toml
from ._config import experiment_with as experiment_with
from ._config import load_config as load_config
from ._config import parse_angle_text as parse_angle_text
from ._config import read_config as read_config
from ._config import resolve_config as resolve_config
from ._config import system_from_config as system_from_config
from ._io import ResultError as ResultError
from ._io import json_ready as json_ready
from ._io import kind_text as kind_text
from ._io import read_json as read_json
from ._io import read_table_csv as read_table_csv
from ._io import result_kind as result_kind
from ._io import same_values as same_values
from ._io import save_figure as save_figure
from ._io import write_json as write_json
from ._io import write_table_csv as write_table_csv
