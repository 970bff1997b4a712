"""The ``motionlib`` command line.

Each command lives in a module of this package that registers itself on :data:`main`;
commands parse arguments, call one library function and format the result.  Library
errors (:class:`analysis.MotionLibError`) become one line on stderr and exit code 1.
"""

from __future__ import annotations

# Each command module registers its commands on ``main`` when imported.
from . import (  # noqa: F401
    _check,
    _demo,
    _library,
    _retarget,
    _search,
    _serve,
    _simulate,
    _structure,
    _vary,
)
from ._common import main

__all__ = ["main"]
