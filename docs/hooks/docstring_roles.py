"""MkDocs hook: Sphinx cross-reference roles in the rendered docstrings read as plain code.

The docstrings are numpydoc and use Sphinx roles (``:func:`read_drive_log```); mkdocstrings
renders the role's target as code and leaves the role's name in front of it. This hook drops
the name (``:func:`` before ``<code>``) and Sphinx's ``~`` (show the last component only).
"""

from __future__ import annotations

import re
from typing import Any

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const):(?=<code>)")
_TILDE = re.compile(r"<code>~((?:[\w]+\.)*)(\w+)</code>")


def strip_roles(html: str) -> str:
    """Drop the roles: ``:func:<code>x</code>`` -> ``<code>x</code>``, ``<code>~a.b.C</code>`` ->
    ``<code>C</code>``."""
    return _TILDE.sub(r"<code>\2</code>", _ROLE.sub("", html))


def on_page_content(html: str, **kwargs: Any) -> str:
    """MkDocs event: clean the roles out of every page's HTML."""
    return strip_roles(html)
