"""Plainly-correct loop implementations, straight from docs/analysis.md (the test oracle).

No numpy tricks, no fusion of steps, no streaming: each step is written the way docs/analysis.md
states it, on Python lists, so that it can be checked by reading.  The fast path in
``analysis/_kernels.py`` must give the same strings *and* boundary indices.

The comparisons use the same floating-point expressions as docs/analysis.md (and the kernel):
``abs(dx) / dt <= eps_slope + TOL``, ``gap >= eps_time - TOL``, ``dx >= eps_dx - TOL``,
``dx <= -eps_dx + TOL``.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def _naive_scene(pts, n, fps, up):
    """The floor per frame and each point's rest height, by the rule below."""
    import numpy as np

    lowest = [min(v[f, up] for v in pts.values()) for f in range(n)]
    half = round(1.0 * fps)
    floor = [min(lowest[max(0, f - half):f + half + 1]) for f in range(n)]
    rest = {name: min(float(np.percentile([v[f, up] - floor[f] for f in range(n)], 1.0)), 0.10)
            for name, v in pts.items()}
    return floor, rest


def naive_contact(positions, names, fps, up=1, floor_axes=(2, 0), unit_m=1.0, scene_from=None):
    """Foot points in contact, ``{name: [bool per frame]}``, by the body model's documented
    rule (docs/kinematics.md), written out frame by frame:

    * the floor at a frame is the lowest foot point within 1 s either side;
    * a point's rest height is its 1st-percentile height above that floor (at most 10 cm);
    * a point touches when it is at most 5 cm above its rest height and moves slower
      than 0.5 m/s along the floor (central differences);
    * breaks of at most 0.05 s inside a point's contact are closed.

    ``scene_from`` (positions of the same frames, e.g. the recording a modified motion
    came from): the floor and the rest heights are that motion's, the capture's."""
    def feet(p):
        return {q.format(s=s): p[:, names.index(q.format(s=s))] * unit_m
                for s in ("Left", "Right") for q in FOOT_POINTS}

    pts = feet(positions)
    n = positions.shape[0]
    floor, rests = _naive_scene(feet(scene_from) if scene_from is not None else pts, n, fps, up)
    out = {}
    gap = round(0.05 * fps)
    for name, v in pts.items():
        height = [v[f, up] - floor[f] for f in range(n)]
        rest = rests[name]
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


def naive_margins(positions, names, fps, up=1, floor_axes=(2, 0), unit_m=1.0, scene_from=None):
    """COM margin to the base of support per frame (metres, positive inside; NaN when
    no foot point touches): the convex hull of the touching foot points on the floor
    (``scene_from`` as in :func:`naive_contact`)."""
    import numpy as np

    com = naive_com(positions, names) * unit_m
    contact = naive_contact(positions, names, fps, up, floor_axes, unit_m, scene_from)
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


# --------------------------------------------------------------------------- search queries
# A structure query as a plain tree of its own (not the project's AST), the text a user
# would type for it, and its truth for one motion, each written from docs/search.md.  A
# test generates trees, hands their text to the project's parser and search, and
# evaluates the tree here: a parser bug (precedence, quantifiers, quoting) then shows.

@dataclass(frozen=True)
class QMatch:
    """``[any|all] GLOB ~ "REGEX"`` or ``[any|all] GLOB = STRING``."""

    quant: str | None
    glob: str
    op: str
    value: str


@dataclass(frozen=True)
class QCount:
    """``[any|all] segments(GLOB) OP N`` (symbol None) or ``count(SYM in GLOB) OP N``."""

    quant: str | None
    symbol: str | None
    glob: str
    op: str
    n: int


@dataclass(frozen=True)
class QMeta:
    """``FIELD OP VALUE`` on a motion's metadata."""

    field: str
    op: str
    value: str | float


@dataclass(frozen=True)
class QNot:
    item: object


@dataclass(frozen=True)
class QAnd:
    items: tuple


@dataclass(frozen=True)
class QOr:
    items: tuple


#: field -> (metadata key, kind): text compares as text; number as a number (a missing
#: value never compares true); code (subject, trial: stored as text) as a number when the
#: query gives one, else as text.
QUERY_FIELDS = {"category": ("category", "text"), "description": ("description", "text"),
                "subject": ("subject", "code"), "trial": ("trial", "code"),
                "duration": ("duration_s", "number"), "n_frames": ("n_frames", "number"),
                "fps": ("fps", "number")}

_COMPARE = {"=": lambda a, b: a == b, "!=": lambda a, b: a != b, "<": lambda a, b: a < b,
            "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, ">=": lambda a, b: a >= b}


def naive_query_text(node, *, all_parens: bool = False, upper: bool = False) -> str:
    """The query text of a tree: ``not`` binds tightest, then ``and``, then ``or``, so
    parentheses go only where the tree needs them (``all_parens``: around every ``and``,
    ``or`` and ``not`` operand too; ``upper``: keywords in capitals)."""
    def kw(word: str) -> str:
        return word.upper() if upper else word

    def number(v: float) -> str:
        return str(int(v)) if float(v).is_integer() else repr(float(v))

    def quoted(v: str) -> str:
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'

    def text(n, need: int) -> str:
        if isinstance(n, QOr):
            out, prec = f" {kw('or')} ".join(text(i, 1) for i in n.items), 1
        elif isinstance(n, QAnd):
            out, prec = f" {kw('and')} ".join(text(i, 2) for i in n.items), 2
        elif isinstance(n, QNot):
            out, prec = f"{kw('not')} {text(n.item, 3)}", 3
        else:
            return term(n)
        return f"({out})" if prec < need or (all_parens and need > 0) else out

    def term(n) -> str:
        q = f"{kw(n.quant)} " if getattr(n, "quant", None) else ""
        if isinstance(n, QMatch):
            # an exact string is a bare word or quoted; the all-parentheses style quotes it
            value = quoted(n.value) if n.op == "~" or all_parens else n.value
            return f"{q}{n.glob} {n.op} {value}"
        if isinstance(n, QCount):
            inner = (f"{kw('segments')}({n.glob})" if n.symbol is None
                     else f"{kw('count')}({n.symbol} {kw('in')} {n.glob})")
            return f"{q}{inner} {n.op} {n.n}"
        value = number(n.value) if isinstance(n.value, float) else quoted(n.value)
        return f"{n.field} {n.op} {value}"

    return text(node, 0)


def naive_query_holds(node, strings, meta) -> bool:
    """Whether a motion satisfies a query tree.

    ``strings``: channel name -> its SMSR string; ``meta``: the motion's catalog fields.
    A term on channels holds only for a motion with at least one channel matching the
    glob; ``any`` (the default) needs one of them to satisfy it, ``all`` every one;
    ``segments``/``count`` without a quantifier compare the total over those channels.
    Regexes match anywhere unless anchored.
    """
    import fnmatch
    import re

    if isinstance(node, QAnd):
        return all(naive_query_holds(i, strings, meta) for i in node.items)
    if isinstance(node, QOr):
        return any(naive_query_holds(i, strings, meta) for i in node.items)
    if isinstance(node, QNot):
        return not naive_query_holds(node.item, strings, meta)
    if isinstance(node, QMeta):
        key = QUERY_FIELDS[node.field][0]
        v = meta.get(key)
        if node.op == "~":
            return re.search(node.value, "" if v is None else str(v)) is not None
        if isinstance(node.value, float):
            if v is None:
                return False
            try:
                v = float(v)
            except ValueError:
                return False
            return _COMPARE[node.op](v, node.value)
        if node.op == "!=":
            return v is None or str(v) != node.value   # a missing value differs
        return v is not None and str(v) == node.value
    chans = [s for c, s in strings.items() if fnmatch.fnmatchcase(c, node.glob)]
    if not chans:
        return False
    if isinstance(node, QCount):
        def size(s: str) -> int:
            return len(s) if node.symbol is None else s.count(node.symbol)

        if node.quant is None:
            return _COMPARE[node.op](sum(size(s) for s in chans), node.n)
        hits = [_COMPARE[node.op](size(s), node.n) for s in chans]
    else:
        hits = [(re.search(node.value, s) is not None) if node.op == "~" else s == node.value
                for s in chans]
    return all(hits) if node.quant == "all" else any(hits)


def levenshtein(a: str, b: str) -> int:
    """Edit distance (insert, delete, substitute, each 1) by the textbook two-row recurrence."""
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def catalog_strings(lib) -> dict[int, dict[str, str]]:
    """Per motion id, each channel's string under the current parameter set, read with plain
    SQL from the catalog (the search references compare against this, not the index)."""
    ps = lib.current_param_set()[0]
    strings: dict[int, dict[str, str]] = {}
    for mid, ch, s in lib.con.execute(
            "SELECT s.motion_id, cn.name, st.string FROM structures s "
            "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
            "WHERE s.param_set_id = ?", [ps]).fetchall():
        strings.setdefault(mid, {})[ch] = s
    return strings


# ---------------------------------------------------------------- reference-relative angles
def naive_chordal_mean(rotations):
    """The rotation nearest the arithmetic mean of rotation matrices (F, 3, 3): the mean
    projected back onto SO(3) by an SVD (docs/mom.md, "Well-conditioned joint angles")."""
    import numpy as np

    u, _, vt = np.linalg.svd(np.mean(rotations, axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def naive_relative_angles(file_angles, order, r_ref, axes):
    """Angles (F, 3) relative to ``r_ref`` about ``axes`` (columns), XYZ-intrinsic, of the
    rotations whose intrinsic Euler angles in the file's ``order`` are ``file_angles``
    (degrees): ``R_rel = R_ref^T R``, read in the axes' frame.  scipy, not the project's
    rotation code."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler(order.upper(), np.asarray(file_angles, dtype=float), degrees=True).as_matrix()
    rel = np.asarray(axes).T @ np.asarray(r_ref).T @ r @ np.asarray(axes)
    return Rotation.from_matrix(rel).as_euler("XYZ", degrees=True)
