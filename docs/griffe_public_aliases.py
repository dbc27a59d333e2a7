"""A griffe extension for the API pages: a name re-exported as ``from ._x import y as y`` is public.

The packages mark their public names that way (the explicit re-export of PEP 484) instead of
with ``__all__``; griffe otherwise treats every imported name as private and the API pages would
render none of them.
"""

from __future__ import annotations

import ast
from typing import Any

import griffe


class PublicRedundantAliases(griffe.Extension):
    def on_alias_instance(self, *, node: Any, alias: griffe.Alias, agent: Any, **kwargs: Any) -> None:
        if isinstance(node, ast.ImportFrom) and any(
            a.asname == a.name == alias.name for a in node.names if a.asname is not None
        ):
            alias.public = True
