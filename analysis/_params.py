"""Tunables of the analysis in one place (the paper's defaults), echoed in reports."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from ._errors import AnalysisError

#: Tolerance of every threshold comparison (docs/analysis.md), so that a gap of exactly
#: eps_time (20 frames at 120 Hz) is judged the same on every platform.
TOL = 1e-9

#: Version of the analysis code; stored with every parameter set so that a change of
#: algorithm is visible in the library even when the epsilons are equal.
ANALYSIS_VERSION = 1

#: Displacement threshold of translation channels, in metres (converted to file units).
DEFAULT_EPS_DX_POSITION_M = 0.01


@dataclass(frozen=True)
class SMSRParams:
    """SMSR thresholds (Park et al. 2005, section 2.1).

    Parameters
    ----------
    eps_slope : float
        Near-flat slope threshold, deg/s.  Default 1 deg/min = 1/60 deg/s.
    eps_time : float
        Minimum segment duration, s.  Default 1/6 s.
    eps_dx : float
        Minimum displacement of a U/D segment, deg.  Default 1 deg.
    """

    eps_slope: float = 1.0 / 60.0
    eps_time: float = 1.0 / 6.0
    eps_dx: float = 1.0

    def __post_init__(self) -> None:
        for field in ("eps_slope", "eps_time", "eps_dx"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise AnalysisError(f"SMSR parameter {field} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise AnalysisError(f"SMSR parameter {field} must be positive and finite, got {value!r}")

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


DEFAULT_PARAMS = SMSRParams()
