"""Files at the edge: CSV tables, JSON, figures."""

from ._io import json_ready as json_ready
from ._io import read_table_csv as read_table_csv
from ._io import save_figure as save_figure
from ._io import write_json as write_json
from ._io import write_table_csv as write_table_csv
