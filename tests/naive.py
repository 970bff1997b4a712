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


# ---------------------------------------------------------------- balance reference
#: Dempster (1955) as tabulated by Winter (2009, Table 4.1): segment, mass fraction,
#: proximal and distal points (CMU BVH joint names; "A+B" is the midpoint), COM
#: fraction from the proximal end.  Written out here, for CMU names only, so that the
#: tests judge balance with a model of their own.
CMU_DEMPSTER = [
    ("head", 0.081, "Neck", "Head", 1.0),
    ("trunk", 0.497, "LeftUpLeg+RightUpLeg", "LeftArm+RightArm", 0.5),
] + [row for s in ("Left", "Right") for row in (
    (f"{s} upper arm", 0.028, f"{s}Arm", f"{s}ForeArm", 0.436),
    (f"{s} forearm", 0.016, f"{s}ForeArm", f"{s}Hand", 0.430),
    (f"{s} hand", 0.006, f"{s}Hand", f"{s}HandIndex1", 0.506),
    (f"{s} thigh", 0.100, f"{s}UpLeg", f"{s}Leg", 0.433),
    (f"{s} shank", 0.0465, f"{s}Leg", f"{s}Foot", 0.433),
    (f"{s} foot", 0.0145, f"{s}Foot", f"{s}ToeBase", 0.5),
)]


def naive_com(positions, names):
    """Whole-body COM per frame, (F, 3), from node positions (F, N, 3) named ``names``."""
    import numpy as np

    def point(label):
        parts = label.split("+")
        return sum(positions[:, names.index(p)] for p in parts) / len(parts)

    total = np.zeros(positions[:, 0].shape)
    for _, mass, prox, dist, frac in CMU_DEMPSTER:
        a, b = point(prox), point(dist)
        total += mass * (a + frac * (b - a))
    return total / sum(row[1] for row in CMU_DEMPSTER)


def _hull(points):
    """Convex hull (counter-clockwise) of 2-D points, Andrew's monotone chain."""
    pts = sorted(set(map(tuple, points)))
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _signed_distance(p, hull):
    """Distance of ``p`` to the hull's boundary, positive inside (a point or a segment
    hull: minus the distance to it)."""
    import math

    def seg_dist(a, b):
        ax, ay = b[0] - a[0], b[1] - a[1]
        L = ax * ax + ay * ay
        u = 0.0 if L == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / L))
        return math.hypot(p[0] - a[0] - u * ax, p[1] - a[1] - u * ay)

    if len(hull) == 1:
        return -math.hypot(p[0] - hull[0][0], p[1] - hull[0][1])
    edges = list(zip(hull, hull[1:] + hull[:1])) if len(hull) > 2 else [(hull[0], hull[1])]
    d = min(seg_dist(a, b) for a, b in edges)
    if len(hull) <= 2:
        return -d
    inside = all((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0 for a, b in edges)
    return d if inside else -d


#: foot points as pybvh names them (ankle, ball, toe tip)
FOOT_POINTS = ("{s}Foot", "{s}ToeBase", "EndSite{s}ToeBase")


def naive_contact(positions, names, fps, up=1, floor_axes=(2, 0), unit_m=1.0):
    """Foot points in contact, ``{name: [bool per frame]}``, by the body model's documented
    rule (docs/kinematics.md), written out frame by frame:

    * the floor at a frame is the lowest foot point within 1 s either side;
    * a point's rest height is its 1st-percentile height above that floor (at most 10 cm);
    * a point touches when it is at most 5 cm above its rest height and moves slower
      than 0.5 m/s along the floor (central differences);
    * breaks of at most 0.05 s inside a point's contact are closed."""
    import numpy as np

    pts = {p.format(s=s): positions[:, names.index(p.format(s=s))] * unit_m
           for s in ("Left", "Right") for p in FOOT_POINTS}
    n = positions.shape[0]
    lowest = [min(v[f, up] for v in pts.values()) for f in range(n)]
    half = round(1.0 * fps)
    floor = [min(lowest[max(0, f - half):f + half + 1]) for f in range(n)]
    out = {}
    gap = round(0.05 * fps)
    for name, v in pts.items():
        height = [v[f, up] - floor[f] for f in range(n)]
        rest = min(float(np.percentile(height, 1.0)), 0.10)
        touch = []
        for f in range(n):
            a, b = max(0, f - 1), min(n - 1, f + 1)
            step = (b - a) if b > a else 1
            vx = (v[b, floor_axes[0]] - v[a, floor_axes[0]]) / step * fps
            vz = (v[b, floor_axes[1]] - v[a, floor_axes[1]]) / step * fps
            touch.append(height[f] - rest <= 0.05 and (vx * vx + vz * vz) ** 0.5 <= 0.5)
        f = 0
        while f < n:                      # close short breaks between two contacts
            if not touch[f]:
                e = f
                while e < n and not touch[e]:
                    e += 1
                if f > 0 and e < n and e - f <= gap:
                    for k in range(f, e):
                        touch[k] = True
                f = e
            else:
                f += 1
        out[name] = touch
    return out


def naive_margins(positions, names, fps, up=1, floor_axes=(2, 0), unit_m=1.0):
    """COM margin to the base of support per frame (metres, positive inside; NaN when
    no foot point touches): the convex hull of the touching foot points on the floor."""
    import numpy as np

    com = naive_com(positions, names) * unit_m
    contact = naive_contact(positions, names, fps, up, floor_axes, unit_m)
    out = np.empty(len(com))
    for f in range(len(com)):
        touching = [(positions[f, names.index(n), floor_axes[0]] * unit_m,
                     positions[f, names.index(n), floor_axes[1]] * unit_m)
                    for n, c in contact.items() if c[f]]
        if not touching:
            out[f] = np.nan
            continue
        out[f] = _signed_distance((com[f, floor_axes[0]], com[f, floor_axes[1]]), _hull(touching))
    return out
