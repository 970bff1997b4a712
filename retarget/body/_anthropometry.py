"""Population anthropometry: stature percentiles by sex, segment-length fractions, a skeleton's stature.

* :func:`stature_table`: the bundled ANSUR II table (``data/stature_percentiles.csv``,
  provenance and the check against the published figures in ``data/STATURE-SOURCES.md``;
  rebuilt from the public CSV files by ``benchmarks/build_stature_table.py``).
* :func:`stature_for_percentile` / :func:`percentile_for_stature`: the stature of a
  percentile of one sex and back, by linear interpolation between the table's whole
  percentiles.
* :data:`DRILLIS_CONTINI`: segment lengths as fractions of stature H (Drillis & Contini
  1966, as drawn in Winter 2009, Fig. 4.1).
* :func:`estimate_stature`: a skeleton's stature from its legs.

What ``female p5`` means here: a woman whose *stature* is the 5th percentile of the
ANSUR II women (1.525 m), with the sample subject's proportions (or Drillis & Contini's,
on request).  It is not a body whose every link is a 5th-percentile link: link lengths
are correlated with stature but not perfectly, so summing 5th-percentile links gives a
body shorter than any 5th-percentile woman, one that does not exist (docs/body.md).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from analysis import MotionLibError

from ..kinematics._model import Skeleton

STATURE_TABLE = Path(__file__).with_name("data") / "stature_percentiles.csv"
SEXES = ("female", "male")
_SEX_WORDS = {"f": "female", "female": "female", "w": "female", "woman": "female",
              "m": "male", "male": "male", "man": "male"}
#: A request farther than this many standard deviations from its sex's mean is extrapolation.
EXTRAPOLATION_SD = 2.0

#: Segment lengths as fractions of stature H (Drillis & Contini 1966; Winter 2009, Fig. 4.1).
#: ``trunk`` and ``head_neck`` are heights (hip 0.530 H to shoulder 0.818 H, shoulder to
#: vertex 1.0 H); ``shoulder_width`` is between the shoulder joints.
DRILLIS_CONTINI = {
    "upper_arm": 0.186,
    "forearm": 0.146,
    "thigh": 0.245,
    "shank": 0.246,
    "trunk": 0.288,
    "head_neck": 0.182,
    "shoulder_width": 0.259,
}
#: Heights above the floor as fractions of H (same source): the hip joint (greater
#: trochanter) and the ankle joint.  A straight leg from hip to ankle is ``0.491 H``.
HIP_HEIGHT = 0.530
ANKLE_HEIGHT = 0.039
LEG_FRACTION = HIP_HEIGHT - ANKLE_HEIGHT
#: Toe length, the ball of the foot (first metatarsophalangeal joint) to the tip of the
#: longest toe, as a fraction of stature: ANSUR II's foot length minus ball-of-foot length
#: over stature, mean of each subject's ratio, women 0.0395 (n = 1,986), men 0.0400
#: (n = 4,082); the public files of ``data/STATURE-SOURCES.md``, recomputed by
#: ``benchmarks/build_stature_table.py``.  The foot length over stature in the same files
#: (0.151 / 0.154) is Drillis & Contini's 0.152.
TOE_FRACTION = 0.040


@dataclass(frozen=True, eq=False)
class StatureStats:
    """Stature of one sex in the ANSUR II table.

    Attributes
    ----------
    sex : str
    n : int
    mean_m, sd_m, min_m, max_m : float
        Metres.
    percentiles : ndarray, shape (99,)
        1, 2, ..., 99.
    values_m : ndarray, shape (99,)
        The stature at each percentile, metres.
    """

    sex: str
    n: int
    mean_m: float
    sd_m: float
    min_m: float
    max_m: float
    percentiles: np.ndarray
    values_m: np.ndarray


@lru_cache(maxsize=4)
def stature_table(path: str | Path = STATURE_TABLE) -> dict[str, StatureStats]:
    """The stature table by sex (``{"female": StatureStats, "male": StatureStats}``)."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    except OSError as e:
        raise MotionLibError(f"{path}: cannot read the stature table: {e}") from e
    header, body = rows[0], rows[1:]
    if header[0] != "statistic" or sorted(header[1:]) != list(SEXES):
        raise MotionLibError(f"{path}: header must be statistic,female,male, got {','.join(header)}")
    out = {}
    for c, sex in enumerate(header[1:], start=1):
        col = {r[0]: float(r[c]) for r in body}
        pct = sorted((int(k[1:]), v) for k, v in col.items() if k.startswith("p"))
        out[sex] = StatureStats(sex=sex, n=int(col["n"]), mean_m=col["mean"] / 1000, sd_m=col["sd"] / 1000,
                                min_m=col["min"] / 1000, max_m=col["max"] / 1000,
                                percentiles=np.array([p for p, _ in pct], dtype=np.float64),
                                values_m=np.array([v for _, v in pct]) / 1000)
    return out


def parse_sex(text: str) -> str:
    """``"f"``, ``"female"``, ``"woman"`` ... -> ``"female"`` (or ``"male"``)."""
    sex = _SEX_WORDS.get(str(text).strip().lower())
    if sex is None:
        raise MotionLibError(f"sex must be female or male (f or m), got {text!r}", params=("sex",))
    return sex


def stature_for_percentile(sex: str, percentile: float) -> float:
    """Stature (m) of the given percentile (1-99) of one sex's ANSUR II distribution."""
    stats = stature_table()[parse_sex(sex)]
    p = float(percentile)
    lo, hi = stats.percentiles[0], stats.percentiles[-1]
    if not (np.isfinite(p) and lo <= p <= hi):
        raise MotionLibError(f"percentile must be between p{lo:g} and p{hi:g} (the table's range), "
                             f"got p{percentile:g}", params=("body",))
    return float(np.interp(p, stats.percentiles, stats.values_m))


def percentile_for_stature(sex: str, stature_m: float) -> float | None:
    """The percentile of a stature in one sex (1-99), None when outside the table's P1-P99."""
    stats = stature_table()[parse_sex(sex)]
    s = float(stature_m)
    if not (stats.values_m[0] <= s <= stats.values_m[-1]):
        return None
    return float(np.interp(s, stats.values_m, stats.percentiles))


def extrapolation_warning(stature_m: float, sex: str | None) -> str | None:
    """A warning when a stature lies beyond :data:`EXTRAPOLATION_SD` standard deviations of
    its sex's mean (of both sexes' range when the sex is not given), else None."""
    table = stature_table()
    sexes = (parse_sex(sex),) if sex else SEXES
    z = {s: (stature_m - table[s].mean_m) / table[s].sd_m for s in sexes}
    if sex:
        zs = z[sexes[0]]
        if abs(zs) <= EXTRAPOLATION_SD:
            return None
        what = f"{zs:+.1f} sd from the ANSUR II {sexes[0]} mean {table[sexes[0]].mean_m:.3f} m"
    else:
        if table["female"].mean_m - EXTRAPOLATION_SD * table["female"].sd_m <= stature_m <= \
                table["male"].mean_m + EXTRAPOLATION_SD * table["male"].sd_m:
            return None
        what = (f"{z['female']:+.1f} sd from the women's and {z['male']:+.1f} sd from the men's "
                "ANSUR II mean")
    return (f"stature {stature_m:.3f} m is {what}: beyond {EXTRAPOLATION_SD:g} sd the body is an "
            "extrapolation of the sample's proportions")


# ------------------------------------------------------------------- a skeleton's stature
def rest_positions(skeleton: Skeleton) -> dict[str, np.ndarray]:
    """Every node's position in the rest pose (all rotations zero), file units.

    With zero rotations every local transform is a translation by the offset (an ASF
    axis ``A`` cancels in ``A @ I @ A.T``), so a node sits at the sum of the offsets on
    its path from the root: no forward kinematics is needed, and scaling the offsets of
    a path scales the distance they span.
    """
    from ._landmarks import node_names

    pos: dict[str, np.ndarray] = {}
    for j in skeleton.joints:
        pos[j.name] = j.offset.copy() if j.parent < 0 else pos[skeleton.joints[j.parent].name] + j.offset
    for name in node_names(skeleton)[len(skeleton.joints):]:
        joint = skeleton.joints[skeleton.index(name.removesuffix("_EndSite"))]
        pos[name] = pos[joint.name] + joint.end_site
    return pos


def leg_length(skeleton: Skeleton) -> float:
    """Hip-to-knee plus knee-to-ankle length in the rest pose, mean of both legs (file units)."""
    from ._landmarks import landmarks

    _, marks = landmarks(skeleton, required=("left_hip", "left_knee", "left_ankle", "right_hip",
                                             "right_knee", "right_ankle"),
                         purpose="the stature estimate (leg length)")
    pos = rest_positions(skeleton)
    legs = [np.linalg.norm(pos[marks[f"{s}_knee"]] - pos[marks[f"{s}_hip"]])
            + np.linalg.norm(pos[marks[f"{s}_ankle"]] - pos[marks[f"{s}_knee"]]) for s in ("left", "right")]
    return float(np.mean(legs))


def toe_length(skeleton: Skeleton) -> float:
    """Estimated toe length (ball of the foot to toe tip) in file units: ``TOE_FRACTION``
    of the stature estimated from the legs (:func:`estimate_stature`'s rule)."""
    return TOE_FRACTION * leg_length(skeleton) / LEG_FRACTION


def estimate_stature(skeleton: Skeleton, unit_m: float) -> tuple[float, str]:
    """A skeleton's stature (m) from its legs, and how it was estimated.

    *Decision*: ``H = (thigh + shank) / (0.530 - 0.039)``, the hip-to-ankle length over
    Drillis & Contini's hip height minus ankle height.  Joint centres of the legs are
    where motion capture puts them most reliably; the vertex above the ankle is not a
    usable measure on the CMU BVH conversion, which lacks the ASF's thorax bone (it gives
    1.44-1.50 m for the CMU subjects, against 1.67-1.76 m from the legs), and the CMU
    wrist joints sit short of the wrist (forearms 0.14-0.20 m).  docs/body.md gives the
    figures for every subject in tests/data.
    """
    if not (unit_m and np.isfinite(unit_m) and unit_m > 0):
        raise MotionLibError("the stature estimate needs the skeleton's length unit (unit_m)")
    leg = leg_length(skeleton) * float(unit_m)
    h = leg / LEG_FRACTION
    return h, (f"legs (hip-knee-ankle) {leg:.3f} m / {LEG_FRACTION:.3f} "
               f"(Drillis & Contini hip height {HIP_HEIGHT} H - ankle height {ANKLE_HEIGHT} H)")
