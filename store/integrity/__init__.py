"""Library integrity: ``check`` (an fsck of a library) and ``repair`` (docs/integrity.md).

Reads verify themselves (``store._frames.FrameReader``); this package verifies a whole
library at once and restores what can be restored.
"""

from ._check import CheckReport, check, check_open
from ._repair import QUARANTINE_DIR, RepairReport, repair

__all__ = ["QUARANTINE_DIR", "CheckReport", "RepairReport", "check", "check_open", "repair"]
