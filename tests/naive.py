"""Plainly-correct loop implementations, straight from SPEC section 1 (the test oracle).

No numpy tricks, no fusion of steps, no streaming: each step is written the way SPEC
states it, on Python lists, so that it can be checked by reading.  The fast path in
``analysis/_kernels.py`` must give the same strings *and* boundary indices.

The comparisons use the same floating-point expressions as SPEC (and the kernel):
``abs(dx) / dt <= eps_slope + TOL``, ``gap >= eps_time - TOL``, ``dx >= eps_dx - TOL``,
``dx <= -eps_dx + TOL``.
"""

from __future__ import annotations

from analysis import TOL


def naive_landmarks(x, t, eps_slope):
    """Step 1: indices k that are 0, K, a strict extreme, or next to a near-flat slope."""
    x = [float(v) for v in x]
    t = [float(v) for v in t]
    last = len(x) - 1
    out = []
    for k in range(last + 1):
        if k == 0 or k == last:
            out.append(k)
            continue
        left = x[k] - x[k - 1]
        right = x[k + 1] - x[k]
        extreme = left * right < 0
        flat_left = abs(left) / (t[k] - t[k - 1]) <= eps_slope + TOL
        flat_right = abs(right) / (t[k + 1] - t[k]) <= eps_slope + TOL
        if extreme or flat_left or flat_right:
            out.append(k)
    return out


def naive_boundaries(landmarks, t, eps_time):
    """Step 2: the first and last landmarks, and each interior landmark meeting both rules."""
    t = [float(v) for v in t]
    lm = list(landmarks)
    m = len(lm) - 1
    chosen = [lm[0]]
    for i in range(1, m):
        here = t[lm[i]]
        far_from_a_landmark = (here - t[lm[i - 1]] >= eps_time - TOL
                               or t[lm[i + 1]] - here >= eps_time - TOL)
        b_prev = chosen[-1]
        far_from_boundaries = min(here - t[b_prev], t[lm[m]] - here) >= eps_time - TOL
        if far_from_a_landmark and far_from_boundaries:
            chosen.append(lm[i])
    chosen.append(lm[m])
    return chosen


def naive_symbols(x, boundaries, eps_dx):
    """Step 3: one symbol per segment between consecutive boundary points."""
    x = [float(v) for v in x]
    out = []
    for s in range(len(boundaries) - 1):
        dx = x[boundaries[s + 1]] - x[boundaries[s]]
        if dx >= eps_dx - TOL:
            out.append("U")
        elif dx <= -eps_dx + TOL:
            out.append("D")
        else:
            out.append("S")
    return out


def naive_merge(boundaries, symbols):
    """Step 4: merge runs of equal symbols, dropping the boundary points inside a run."""
    merged_b = [boundaries[0]]
    merged_s = []
    for s, sym in enumerate(symbols):
        if merged_s and merged_s[-1] == sym:
            merged_b[-1] = boundaries[s + 1]
        else:
            merged_s.append(sym)
            merged_b.append(boundaries[s + 1])
    return "".join(merged_s), merged_b


def naive_smsr(x, t, eps_slope=1 / 60, eps_time=1 / 6, eps_dx=1.0):
    """All four steps; returns ``(string, boundary indices)``."""
    lm = naive_landmarks(x, t, eps_slope)
    b = naive_boundaries(lm, t, eps_time)
    sym = naive_symbols(x, b, eps_dx)
    return naive_merge(b, sym)


def naive_steps(x, t, eps_slope=1 / 60, eps_time=1 / 6, eps_dx=1.0):
    """Intermediate results: landmarks, pre-merge boundaries and string, merged result."""
    lm = naive_landmarks(x, t, eps_slope)
    b = naive_boundaries(lm, t, eps_time)
    sym = naive_symbols(x, b, eps_dx)
    string, merged = naive_merge(b, sym)
    return lm, b, "".join(sym), string, merged


def read_bvh_motion(path):
    """A tiny BVH MOTION reader for the tests and benchmark (the real one is store.formats.bvh).

    Returns ``(names, values, frame_time)`` with ``names`` ``"<joint>.<keyword>"`` in file
    order and ``values`` of shape (n_frames, n_channels).
    """
    import numpy as np

    names = []
    joint = None
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            words = line.split()
            if not words:
                continue
            if words[0] in ("ROOT", "JOINT"):
                joint = " ".join(words[1:])
            elif words[0] == "CHANNELS":
                names.extend(f"{joint}.{kw}" for kw in words[2:2 + int(words[1])])
            elif words[0] == "MOTION":
                break
        n_frames = int(fh.readline().split(":")[1])
        frame_time = float(fh.readline().split(":")[1])
        data = np.array(fh.read().split(), dtype=np.float64)
    return names, data[: n_frames * len(names)].reshape(n_frames, len(names)), frame_time


def naive_gaussian_weights(distances):
    """``exp(-d^2 / (2 h^2))`` with ``h`` the largest distance, one sample at a time."""
    import math

    h = max(distances)
    if h == 0:
        return [1.0 for _ in distances]
    return [math.exp(-0.5 * (d / h) ** 2) for d in distances]


def naive_local_linear(x, y, query, weights, min_spread=None):
    """Weighted least squares ``y ~ a + b (x - query)`` by plain ``numpy.linalg.lstsq``.

    The rows are scaled by sqrt(w); the intercept is the prediction at ``query``.  With
    ``min_spread``, the inputs are first expressed in the eigenvectors of their weighted
    covariance whose standard deviation exceeds it (numpy.linalg.eigh), the others dropped.
    """
    import numpy as np

    X = np.asarray(x, dtype=float)
    q = np.asarray(query, dtype=float)
    w = np.asarray(weights, dtype=float)
    coords = X - q
    if min_spread is not None:
        xm = (w[:, None] * X).sum(axis=0) / w.sum()
        cov = ((X - xm).T * w) @ (X - xm) / w.sum()
        lam, vec = np.linalg.eigh(cov)
        coords = coords @ vec[:, lam > min_spread ** 2]
    design = np.column_stack([np.ones(len(X)), coords])
    sw = np.sqrt(np.asarray(weights, dtype=float))[:, None]
    coef, *_ = np.linalg.lstsq(sw * design, sw * np.asarray(y, dtype=float), rcond=None)
    return coef[0], coef[1:], design @ coef


def naive_levenshtein(a, b):
    """Edit distance by the textbook dynamic programme."""
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def naive_errors(pred_values, pred_times, pred_path, real_values, real_times, real_path, n=101):
    """RMS joint angle over normalised time, final posture, path and end error (deg, deg, cm, cm).

    Values are the joint-angle columns of both motions in the same order.  Each column
    is unwrapped (period 360) and interpolated onto ``n`` points of ``t / T``.
    """
    import numpy as np

    def resample(v, t):
        v = np.unwrap(np.asarray(v, dtype=float), period=360.0, axis=0)
        u = (np.asarray(t) - t[0]) / (t[-1] - t[0])
        g = np.linspace(0, 1, n)
        return np.array([[np.interp(gi, u, v[:, c]) for c in range(v.shape[1])] for gi in g])

    def wrap(d):
        return (d + 180.0) % 360.0 - 180.0

    a, b = resample(pred_values, pred_times), resample(real_values, real_times)
    rms = float(np.sqrt(np.mean(wrap(a - b) ** 2)))
    final = float(np.sqrt(np.mean(wrap(np.asarray(pred_values)[-1] - np.asarray(real_values)[-1]) ** 2)))

    def resample_path(p, t):
        u = (np.asarray(t) - t[0]) / (t[-1] - t[0])
        g = np.linspace(0, 1, n)
        return np.column_stack([np.interp(g, u, np.asarray(p)[:, k]) for k in range(3)])

    pa, pb = resample_path(pred_path, pred_times), resample_path(real_path, real_times)
    path = 100.0 * float(np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=1))))
    end = 100.0 * float(np.linalg.norm(np.asarray(pred_path)[-1] - np.asarray(real_path)[-1]))
    return rms, final, path, end
