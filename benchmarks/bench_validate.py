"""Leave-one-out validation of the four predictors on the bundled CMU data and families built from it.

Prints, per group, the means of nearest sample / IK baseline / nearest + MoM / blend +
MoM over the rows every predictor simulated, the winner per metric, how many rows the
blend was used on, and the wall time with the load average (the machine is shared).

Groups (all from ``tests/data/cmu``, nothing outside the checkout):

- ``walk`` and ``forward dribble``: the CMU takes with that description.
- ``lift cycles``: CMU 02_06 ("bend over, scoop up, rise, lift arm") is six scoop-and-lift
  cycles of one subject; it is cut at the peaks of the right hand's height (local maxima
  over +-1 s above the motion's mean height) into one motion per cycle, each ending with
  the arm up at a different place: real lifts of one subject with different targets.
- ``vary lifts``: GMP variants (``analysis.vary``: amplitude 0.85-1.15 of the spine and
  right-arm channels about their start, boundary values jittered by up to 0.5 deg; the
  variants that keep every string) of the first lift cycle: a synthetic family of one
  structure with different reach targets.
- ``phase-jittered vary lifts``: the same with the interior boundary times also jittered
  by up to 0.05 s (phases that do not follow the target).

Usage: python benchmarks/bench_validate.py [--json OUT] [--blend K]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DATA = REPO / "tests" / "data" / "cmu"


def _hand_height_peaks(motion) -> list[int]:
    """Frames where the right hand is highest within +-1 s and above its mean height."""
    from retarget import forward_kinematics, task_frame

    z = task_frame(motion).to_task(forward_kinematics(motion.skeleton, motion.values).position("RightHand"))[:, 2]
    w = round(motion.fps)
    peaks = [i for i in range(w, motion.n_frames - 1)
             if z[i] == z[max(0, i - w): i + w + 1].max() and z[i] > z.mean()]
    return peaks


def build(lib_dir: Path) -> dict[str, str]:
    """The library and its groups (name -> --where query)."""
    from store import Library
    from store.ingest import ingest
    from store.simulate import vary_motion

    with Library.open(lib_dir, create=True) as lib:
        res = ingest(lib, sorted((DATA / "bvh").rglob("*.bvh")), metadata=DATA / "trials.csv", jobs=1)
        assert not res.failed, res.failed
        m = lib.load_motion("02_06")
        cuts = [0, *_hand_height_peaks(m)]
        cycles = []
        for k, (a, b) in enumerate(itertools.pairwise(cuts)):
            seg = replace(m, name=f"02_06_lift{k + 1}", source=None, first_frame=0,
                          values=m.values[a: b + 1], times=m.times[a: b + 1] - m.times[a])
            lib.add_motion(seg, metadata={"description": "lift cycle of 02_06", "subject": "2"})
            cycles.append(seg)
        _, params, pos_m = lib.param_set()
        base = cycles[0]
        # two synthetic families from the first cycle: boundary values only, and values
        # plus interior boundary times (phases)
        for label, jitter_time in (("vary lift", 0.0), ("phase-jittered vary lift", 0.05)):
            meta = {"description": f"{label} of 02_06", "subject": "2"}
            prefix = "lift1_vary" if jitter_time == 0 else "lift1_phase"
            n_var = 0
            for j, amp in enumerate((0.85, 0.9, 0.95, 1.05, 1.1, 1.15)):
                out, _ = vary_motion(base, params, pos_m, duration_scale=1.0, amplitude_scale=amp,
                                     jitter_time=jitter_time, jitter_angle=0.5, n=1, seed=j,
                                     channels=("Right*", "Spine*", "LowerBack"))
                for v, ok, _reason in out:
                    if ok and v is not None:
                        n_var += 1
                        lib.add_motion(replace(v, name=f"{prefix}{n_var}"), metadata=meta)
            lib.add_motion(replace(base, name=f"{prefix}0"), metadata=meta)
    return {"walk": 'description ~ "^walk$"', "forward dribble": 'description ~ "forward dribble$"',
            "lift cycles": 'description ~ "^lift cycle"', "vary lifts": 'description ~ "^vary lift"',
            "phase-jittered vary lifts": 'description ~ "^phase-jittered vary lift"'}


def _fmt(v, d=2):
    return "-" if v is None else f"{v:.{d}f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--blend", type=int, default=4)
    ap.add_argument("--only", default=None, help="run one group")
    ap.add_argument("--scope", default="motion", choices=("motion", "channel"))
    args = ap.parse_args()
    from store import Library
    from store.simulate._validate import validate

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        lib_dir = Path(tmp) / "lib"
        t0 = time.perf_counter()
        groups = build(lib_dir)
        print(f"library built in {time.perf_counter() - t0:.1f} s, load average {os.getloadavg()}")
        with Library.open(lib_dir, read_only=True) as lib:
            for name, where in groups.items():
                if args.only and name != args.only:
                    continue
                t0 = time.perf_counter()
                doc = validate(lib, where, blend=args.blend, blend_scope=args.scope)
                wall = time.perf_counter() - t0
                s = doc["summary"]
                p = s["paired"]
                out[name] = doc
                print(f"\n### {name} (`--where '{where}'`): {s['n']} motions, {s['n_simulated']} simulated "
                      f"by MoM, paired rows {p['n']}, blend used on {p['blend_used']}; "
                      f"{wall:.0f} s, load average {tuple(round(x, 1) for x in os.getloadavg())}")
                print("| predictor | RMS joint angle (deg) | final posture (deg) | hand path (cm) | hand end (cm) |")
                print("|---|---|---|---|---|")
                for pred, means in p["means"].items():
                    print(f"| {pred} | " + " | ".join(_fmt(means[m], 2 if m.endswith("deg") else 1)
                                                       for m in ("rms_deg", "final_deg", "path_cm", "end_cm")) + " |")
                print("| winner | " + " | ".join(p["winner"][m] or "-" for m in ("rms_deg", "final_deg",
                                                                                  "path_cm", "end_cm")) + " |")
                for r in doc["rows"]:
                    why = "" if r.get("blend_used") else f" (blend: {r.get('blend_reason', '')[:110]})"
                    src = (r.get("predicted_from") or {}).get("name")
                    print(f"  {r['name']}: nearest {r['nearest']['name']} {r['nearest_distance_m']:.3f} m, MoM from "
                          f"{src} ({r.get('mode')}){why}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1, default=lambda o: np.asarray(o).tolist()))


if __name__ == "__main__":
    main()
