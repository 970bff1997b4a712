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
from ._generalize import (
    SAFETY_MARGIN,
    boundary_time_bounds,
    boundary_value_bounds,
    check_boundary_points,
    generalize_motion,
    generalize_trajectory,
    reachable_final_interval,
    variant_times,
)
from ._params import ANALYSIS_VERSION, DEFAULT_EPS_DX_POSITION_M, DEFAULT_PARAMS, TOL, SMSRParams
from ._smsr import (
    ChannelStructure,
    MotionStructure,
    SMSRSteps,
    pose_structure,
    smsr_steps,
    structure_from_trajectory,
    structures_from_motion,
    validate_trajectory,
)
from ._variability import LocalFit, kernel_weights, local_linear_fit
from ._vary import GMPParams, Variant, vary

__all__ = [
    "ANALYSIS_VERSION",
    "DEFAULT_EPS_DX_POSITION_M",
    "DEFAULT_PARAMS",
    "SAFETY_MARGIN",
    "TOL",
    "AnalysisError",
    "ChannelStructure",
    "GMPParams",
    "LibraryLocked",
    "LocalFit",
    "MotionLibError",
    "MotionStructure",
    "NotFound",
    "ParseError",
    "QueryError",
    "RetargetError",
    "SMSRParams",
    "SMSRSteps",
    "SchemaError",
    "Variant",
    "boundary_time_bounds",
    "boundary_value_bounds",
    "check_boundary_points",
    "generalize_motion",
    "generalize_trajectory",
    "kernel_weights",
    "local_linear_fit",
    "pose_structure",
    "reachable_final_interval",
    "smsr_steps",
    "structure_from_trajectory",
    "structures_from_motion",
    "validate_trajectory",
    "variant_times",
    "vary",
]
