"""The ``motionlib`` command line.

Each command lives in a module of this package that registers itself on :data:`main`;
commands parse arguments, call one library function and format the result.  Library
errors (:class:`analysis.MotionLibError`) become one line on stderr and exit code 1.
"""

from __future__ import annotations

import importlib

from ._common import main

# Command modules; each one registers its commands on ``main`` when imported.
_COMMAND_MODULES = (
    "_structure",
    "_library",
    "_search",
    "_retarget",
    "_simulate",
    "_vary",
    "_demo",
    "_check",
)

for _name in _COMMAND_MODULES:
    try:
        importlib.import_module(f"{__name__}.{_name}")
    except ModuleNotFoundError as _e:  # a command module not written yet
        if _e.name != f"{__name__}.{_name}":
            raise

__all__ = ["main"]
