"""Pure-numpy motion analysis: SMSR structure strings and motion generalization."""

from ._errors import (
    AnalysisError,
    LibraryLocked,
    MotionLibError,
    NotFound,
    ParseError,
    QueryError,
    RetargetError,
    SchemaError,
)
from ._params import ANALYSIS_VERSION, DEFAULT_PARAMS, DEFAULT_POSITION_EPS_M, TOL, SMSRParams

__all__ = [
    "ANALYSIS_VERSION", "DEFAULT_PARAMS", "DEFAULT_POSITION_EPS_M", "TOL",
    "AnalysisError", "LibraryLocked", "MotionLibError", "NotFound", "ParseError",
    "QueryError", "RetargetError", "SMSRParams", "SchemaError",
]
