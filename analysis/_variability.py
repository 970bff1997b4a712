"""Motion variability analyzer: boundary points as a locally weighted linear function of the task.

The paper's memory-based simulation predicts, for a new task, where the segment boundary
points of a motion go (times and values) from the samples of the same structure recorded
for nearby tasks.  Here the task is the task-frame target ``x`` (metres) and each
sample's boundary points are one vector ``y``; the prediction at a new target ``x*`` is
a locally weighted linear regression (LOESS of degree 1, Cleveland 1979):

    minimise  sum_i w_i |y_i - a - b (x_i - x*)|^2,    prediction = a

with Gaussian weights ``w_i = exp(-d_i^2 / (2 h^2))`` of the distances ``d_i = |x_i - x*|``
and the bandwidth ``h`` = the largest of the K distances (the K-th nearest sample still
weighs ``exp(-1/2) = 0.61`` of a sample at the target: every selected sample counts, the
near ones more).  The design is centred on the weighted mean target, so the intercept is
not affected by the slopes, and directions in which the samples' targets spread less
than the position threshold of SMSR (1 cm, weighted RMS) are left out of the slope
(a minimum-norm fit there): two samples give the line through them, four in general
position a full 3-D linear map.  docs/simulate.md describes the choices.

The module is pure numpy; :mod:`store.simulate._blend` selects the samples and runs MoM.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._errors import AnalysisError
from ._params import DEFAULT_EPS_DX_POSITION_M


@dataclass(frozen=True, eq=False)
class LocalFit:
    """Result of :func:`local_linear_fit`.

    Attributes
    ----------
    prediction : ndarray, shape (P,)
        The fitted function at the query point.
    weights : ndarray, shape (K,)
        Kernel weights of the samples (max 1).
    slope : ndarray, shape (D, P)
        ``dy/dx`` of the local linear function.
    fitted : ndarray, shape (K, P)
        The local linear function at each sample.
    residuals : ndarray, shape (K, P)
        ``y_i - fitted_i``.
    rank : int
        Number of target directions the slope uses (0..D).
    """

    prediction: np.ndarray
    weights: np.ndarray
    slope: np.ndarray
    fitted: np.ndarray
    residuals: np.ndarray
    rank: int


def kernel_weights(distances: object) -> tuple[np.ndarray, float]:
    """Gaussian weights with the bandwidth set by the farthest of the given samples.

    Parameters
    ----------
    distances : array_like, shape (K,)
        Distances from the query to the samples (>= 0).

    Returns
    -------
    weights : ndarray, shape (K,)
        ``exp(-d^2 / (2 h^2))``; all 1 when every distance is 0.
    bandwidth : float
        ``h = max(d)``.
    """
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    if d.size == 0 or not np.all(np.isfinite(d)) or np.any(d < 0):
        raise AnalysisError(f"kernel_weights: distances must be finite and >= 0, got {d!r}")
    h = float(d.max())
    if h == 0.0:
        return np.ones_like(d), 0.0
    return np.exp(-0.5 * (d / h) ** 2), h


def local_linear_fit(x: object, y: object, query: object, weights: object, *,
                     min_spread: float = DEFAULT_EPS_DX_POSITION_M) -> LocalFit:
    """Weighted linear least squares of ``y`` on ``x``, evaluated at ``query``.

    Parameters
    ----------
    x : array_like, shape (K, D)
        Sample inputs (task-frame targets, metres).
    y : array_like, shape (K, P)
        Sample outputs (boundary points).
    query : array_like, shape (D,)
    weights : array_like, shape (K,)
        Non-negative, not all zero.
    min_spread : float
        Directions of ``x`` along which the weighted RMS spread of the samples is below
        this are not fitted (their slope is zero), so near-collinear samples do not
        produce a huge slope from noise.

    Returns
    -------
    LocalFit
    """
    X = np.asarray(x, dtype=np.float64)
    Y = np.asarray(y, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64).reshape(-1)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or w.shape != (X.shape[0],) \
            or q.shape != (X.shape[1],):
        raise AnalysisError(f"local_linear_fit: shapes x {X.shape}, y {Y.shape}, query {q.shape}, "
                            f"weights {w.shape} do not fit together")
    for label, arr in (("x", X), ("y", Y), ("query", q), ("weights", w)):
        if not np.all(np.isfinite(arr)):
            raise AnalysisError(f"local_linear_fit: {label} must be finite")
    if np.any(w < 0) or not w.sum() > 0:
        raise AnalysisError("local_linear_fit: weights must be >= 0 and not all zero")
    if not (math.isfinite(min_spread) and min_spread > 0):
        raise AnalysisError(f"local_linear_fit: min_spread must be positive, got {min_spread!r}")
    total = float(w.sum())
    xm = w @ X / total
    ym = w @ Y / total
    sw = np.sqrt(w)[:, None]
    A = sw * (X - xm)
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    # singular value s_j = sqrt(total) * weighted RMS spread along direction j
    keep = s > math.sqrt(total) * min_spread
    Bm = sw * (Y - ym)
    slope = Vt[keep].T @ ((U[:, keep].T @ Bm) / s[keep, None])
    fitted = ym + (X - xm) @ slope
    return LocalFit(prediction=ym + (q - xm) @ slope, weights=w, slope=slope, fitted=fitted,
                    residuals=Y - fitted, rank=int(keep.sum()))


def boundary_vector(times: object, values: object, *, reference_values: object = None,
                    period: float | None = None) -> np.ndarray:
    """One channel's boundary points as the vector the fit works on.

    ``[u_1 .. u_{n-1}, B_0 .. B_n]``: the interior boundary times as fractions of the
    span (``u_i = (T_i - T_0) / (T_n - T_0)``; samples of one task differ in duration,
    their phases are what is comparable) and the boundary values.  With ``period``
    (360 for an angle) each value is moved by whole periods to lie within half a period
    of ``reference_values`` (the base sample's), so a +-180 crossing does not average
    to a value on the other side of the circle.
    """
    T = np.asarray(times, dtype=np.float64)
    B = np.asarray(values, dtype=np.float64).copy()
    if T.ndim != 1 or B.shape != T.shape or T.size < 2 or not T[-1] > T[0]:
        raise AnalysisError(f"boundary_vector: need n+1 >= 2 increasing times and as many values, "
                            f"got {T.shape} and {B.shape}")
    if period is not None and reference_values is not None:
        R = np.asarray(reference_values, dtype=np.float64)
        if R.shape != B.shape:
            raise AnalysisError(f"boundary_vector: reference has {R.shape}, values {B.shape}")
        B = R + (B - R + 0.5 * period) % period - 0.5 * period
    u = (T[1:-1] - T[0]) / (T[-1] - T[0])
    return np.concatenate([u, B])


def split_boundary_vector(vec: object, n_symbols: int, start: float, end: float,
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`boundary_vector` on the span ``[start, end]``: ``(tau, beta)``."""
    v = np.asarray(vec, dtype=np.float64)
    if v.shape != (2 * n_symbols,):
        raise AnalysisError(f"split_boundary_vector: expected {2 * n_symbols} numbers, got {v.shape}")
    u = v[: n_symbols - 1]
    tau = np.concatenate([[start], start + u * (end - start), [end]])
    return tau, v[n_symbols - 1:].copy()


def stack_channels(vectors: Sequence[Sequence[np.ndarray]]) -> tuple[np.ndarray, list[slice]]:
    """``vectors[sample][channel]`` -> matrix (K, P) and each channel's column slice."""
    if not vectors:
        raise AnalysisError("stack_channels: no samples")
    sizes = [v.shape[0] for v in vectors[0]]
    for s in vectors:
        if [v.shape[0] for v in s] != sizes:
            raise AnalysisError("stack_channels: samples differ in their boundary points "
                                "(their strings are not equal)")
    cuts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    return (np.vstack([np.concatenate(s) for s in vectors]),
            [slice(int(a), int(b)) for a, b in itertools.pairwise(cuts)])
