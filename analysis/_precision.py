"""Output precision: the values a writer stores, and the margin SMSR's thresholds need.

A motion is verified as it is *written*, not as it sits in memory.  The BVH writer
prints every frame value with a fixed number of decimals (6: ``%.6f``); CSV (pyarrow's
shortest round-trip form) and Parquet (float64) store the double exactly.  Rounding to
``d`` decimals moves a value by at most ``h = 0.5 * 10**-d`` (half an ulp of the
printed decimal: 5e-7 deg for ``d = 6``), so a *difference* of two samples moves by at
most ``2 h``.  Every SMSR decision is a threshold on such a difference (docs/mom.md,
"Exact in the file"):

* the near-flat landmark test ``|x[k+1] - x[k]| / dt <= eps_slope + TOL``: a pair
  keeps its side when ``|dx|`` is more than ``2 h`` from ``(eps_slope + TOL) dt``;
* the symbol test ``dx >= eps_dx - TOL`` (``<= -eps_dx + TOL``) between boundary
  values: the same ``2 h`` on ``dx``;
* the strict-extreme test ``dx_left * dx_right < 0``: rounding can change the sign of
  a difference only when ``|dx| <= 2 h``; such a pair is near-flat before and after
  rounding whenever ``4 h < eps_slope dt`` (0.0014 deg at 120 Hz for ``d = 6``), so
  its samples are landmarks either way and the landmark *set* does not change;
* the time thresholds (``eps_time``): times are not rounded (the frame time is written
  in full), so they need no margin.

So :func:`rounding_margin` (``2 h = 10**-d``) is the margin on differences that makes
a structure survive the writer, and :func:`written_values` is exactly what the BVH
writer prints (it calls this function), so a motion verified on these values is the
file the user receives.
"""

from __future__ import annotations

import numpy as np

from ._errors import AnalysisError

#: Decimals of the BVH writer's frame values (``store.formats.bvh.save``).
BVH_DECIMALS = 6


def _check(decimals: object) -> int:
    if isinstance(decimals, bool) or not isinstance(decimals, (int, np.integer)) or not 0 <= decimals <= 15:
        raise AnalysisError(f"decimals must be an integer 0..15 or None, got {decimals!r}")
    return int(decimals)


def written_values(values: object, decimals: int | None) -> np.ndarray:
    """The values a writer with ``decimals`` places stores (None: exact, a copy).

    ``np.round`` returns ``k / 10**d`` correctly rounded, which prints as the decimal
    ``k * 10**-d`` with ``%.{d}f`` and parses back to the same double, so these values
    equal the parsed file bit for bit.  An exact ``-0.0`` keeps its sign (a parsed
    ``-0.0000``); a tiny negative that rounds to zero becomes ``0.0``.
    """
    v = np.asarray(values, dtype=np.float64)
    if decimals is None:
        return v.copy()
    d = _check(decimals)
    out = np.round(v, d) + 0.0
    out[(v == 0) & np.signbit(v)] = -0.0
    return out


def rounding_margin(decimals: int | None) -> float:
    """Largest change of a difference of two samples by rounding to ``decimals``: ``10**-d``.

    Twice the half-ulp ``0.5 * 10**-d`` of the printed decimal (each sample moves by at
    most that much); 0 for an exact writer (None).
    """
    if decimals is None:
        return 0.0
    return 10.0 ** -_check(decimals)


def extremes_safe(decimals: int | None, eps_slope: float, min_dt: float) -> bool:
    """True when rounding cannot change SMSR's landmark set through the extreme test
    (``4 h < eps_slope * dt``, see the module docstring)."""
    return 2.0 * rounding_margin(decimals) < eps_slope * min_dt
