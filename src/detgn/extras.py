"""The optional extras (``pip install "detgn[NAME]"``): imported where they are used, with one message when
one is missing."""

from __future__ import annotations

import importlib
from types import ModuleType


def import_extra(module: str, purpose: str, package: str, extra: str) -> ModuleType:
    """``import module``, or an ``ImportError`` that says ``'{purpose} needs {package}: pip install
    "detgn[{extra}]"'`` (e.g. ``import_extra("rerun", "writing .rrd files", "rerun-sdk", "rerun")``)."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(f'{purpose} needs {package}: pip install "detgn[{extra}]"') from err
