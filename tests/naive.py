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
