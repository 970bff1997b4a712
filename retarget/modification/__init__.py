"""The motion modification (MoM) algorithm, one module per step in the paper's order.

=================  ===========================================================
:mod:`._mom`        :func:`mom`: runs the steps below in order, writes the report
:mod:`._conditioning`  step 0: angles relative to the mean posture near gimbal lock
:mod:`._setup`      step 1: input checks, settings, the constrained channels, the
                   posture problem Eq. 6 keeps fixed
:mod:`._kinbase`    step 2: the kinematic base (support joint, derived root)
:mod:`._stance`     step 2: the final stance window of a motion that steps
:mod:`._eq6`        step 3: the final posture (Eq. 6: least change, target, balance)
:mod:`._eq7`        step 4: the trajectories (Eq. 7: boundary points per channel)
:mod:`._verify`     step 5: every constraint checked on the output; infeasibility
:mod:`._repair`     step 5: the solve-verify-repair rounds
:mod:`._threads`    one BLAS thread during the solves
:mod:`._transfer`   before step 1: a sample carried over onto a new body (SPEC 5)
=================  ===========================================================

Imported on first use by :mod:`retarget` (the solvers need scipy.optimize, which
commands that never retarget do not pay for).
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_SETTINGS",
    "MIDDLE_DEG",
    "AngleReference",
    "Conditioning",
    "MoMResult",
    "MoMSettings",
    "angle_reference",
    "condition",
    "file_values",
    "ill_conditioned",
    "mom",
    "relative_values",
    "transfer",
]

_WHERE = {"DEFAULT_SETTINGS": "._setup", "MoMSettings": "._setup", "MoMResult": "._mom", "mom": "._mom",
          "MIDDLE_DEG": "._conditioning", "Conditioning": "._conditioning",
          "condition": "._conditioning", "ill_conditioned": "._conditioning",
          "AngleReference": "._conditioning", "angle_reference": "._conditioning",
          "relative_values": "._conditioning", "file_values": "._conditioning", "transfer": "._transfer"}


def __getattr__(name: str) -> object:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value
