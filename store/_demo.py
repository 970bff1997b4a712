"""``motionlib demo``: the main job, end to end, on the bundled real sample motions.

Builds a library from ``store/data/samples`` (five CMU trials with their trial index),
searches it by structure, simulates a reach to a new target with nearest-sample
retrieval + MoM, writes the dataset report and the paper's figures, and says where
everything is.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis import MotionLibError

SAMPLES = Path(__file__).resolve().parent / "data" / "samples"
MARKER = ".motionlib-demo"

#: The structure search the demo runs: motions whose right elbow goes through at least
#: four flexion-extension cycles in a row (dribbling, repeated scooping).
DEMO_QUERY = 'RightForeArm.Xrotation ~ "(DU){4}"'
#: The reach the demo simulates: 02_06's recorded final right-hand position moved by this
#: offset (metres, task frame: X forward, Y left, Z up).
DEMO_OFFSET_M = (0.15, 0.10, 0.10)
DEMO_SOURCE = "02_06"
DEMO_CHANNEL = "RightForeArm.Xrotation"


@dataclass
class DemoResult:
    out: Path
    library: Path
    steps: list[dict[str, Any]] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "library": str(self.library), "steps": self.steps,
                "files": self.files, "seconds": self.seconds}


def _fresh_dir(out: Path) -> Path:
    """Make ``out`` empty; refuse to wipe a folder the demo did not create."""
    if out.exists():
        if any(out.iterdir()) and not (out / MARKER).exists():
            raise MotionLibError(f"{out} exists and was not made by `run_demo()`; "
                                 "choose another out", params=("out",))
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text("made by motionlib demo; safe to delete\n")
    return out


def run_demo(out: str | Path, *, jobs: int | None = None,
             say: Callable[[str], None] = lambda s: None) -> DemoResult:
    """Run the demo into the folder ``out`` (wiped and rebuilt each time)."""
    from ._api import Library
    from .report import retarget_figure, structure_figure, variant_figure

    t0 = time.perf_counter()
    out = _fresh_dir(Path(out).expanduser().resolve())
    lib_dir = out / "library"
    res = DemoResult(out=out, library=lib_dir)
    files = sorted(SAMPLES.glob("*.bvh"))
    with Library.open(lib_dir, create=True) as lib:
        t = time.perf_counter()
        ing = lib.ingest(files, metadata=SAMPLES / "trials.csv", jobs=jobs)
        if ing.failed:
            raise MotionLibError(f"demo ingest failed: {ing.failed}")
        res.steps.append({"step": "ingest", "ingested": ing.ingested, "seconds": time.perf_counter() - t})
        say(f"1. ingested {ing.ingested} bundled CMU motions into {lib_dir} "
            f"({time.perf_counter() - t:.1f} s)")

        t = time.perf_counter()
        rows = [h.as_dict() for h in lib.search(DEMO_QUERY)]
        res.steps.append({"step": "search", "query": DEMO_QUERY, "hits": [r["name"] for r in rows],
                          "seconds": time.perf_counter() - t})
        say(f"2. search {DEMO_QUERY!r}: {len(rows)} motion(s): "
            + ", ".join(f"{r['name']} ({r['matches'].get(DEMO_CHANNEL, '')})" for r in rows))

        t = time.perf_counter()
        src = lib.resolve(DEMO_SOURCE)
        final = lib.con.execute(
            "SELECT x_m, y_m, z_m FROM effectors WHERE motion_id = ? AND effector = 'right_hand'",
            [src]).fetchall()
        if not final:
            raise MotionLibError(f"demo: {DEMO_SOURCE} has no recorded right-hand position")
        target = np.asarray(final[0], dtype=np.float64) + np.asarray(DEMO_OFFSET_M)
        sim = lib.simulate(target, output=out / "simulated_reach.bvh")
        doc = sim.as_dict()
        rep = doc["verification"]
        res.steps.append({"step": "simulate", "target_task_m": target.tolist(), "chosen": doc["chosen"],
                          "ranking": doc["ranking"], "verification": rep,
                          "seconds": time.perf_counter() - t})
        res.files["simulated motion (BVH)"] = str(out / "simulated_reach.bvh")
        say(f"3. simulate a reach to {np.round(target, 3).tolist()} m (task frame): chose "
            f"{doc['chosen']['name']} of {len(doc['ranking'])} ranked; hand error "
            f"{rep['hand_error_m'] * 1000:.2f} mm, ROM excess {rep['rom_max_excess_deg']:.2f} deg, "
            f"{rep['frames_out_of_balance']} frames out of balance, strings equal: "
            f"{all(rep['strings_equal'].values())} ({time.perf_counter() - t:.1f} s)")

        t = time.perf_counter()
        lib.report().write_html(out / "report.html")
        res.files["dataset report (HTML)"] = str(out / "report.html")
        structure_figure(lib, DEMO_SOURCE, DEMO_CHANNEL, out / "fig1_structure.png")
        res.files["Fig. 1 structure of 02_06 right elbow"] = str(out / "fig1_structure.png")
        if doc["variant"]:
            variant_figure(lib, doc["variant"]["id"], DEMO_CHANNEL, out / "fig2_variant.png")
            res.files["Fig. 2 original vs simulated variant"] = str(out / "fig2_variant.png")
        fig6 = retarget_figure(str(SAMPLES / f"{DEMO_SOURCE}.bvh"), out / "fig6_retarget.png")
        ok = sum(v["ok"] for v in fig6["variants"])
        res.files["Figs. 6/7 six retargeted variants of 02_06"] = str(out / "fig6_retarget.png")
        res.steps.append({"step": "report+figures", "seconds": time.perf_counter() - t})
        say(f"4. wrote the report and figures; the paper's experiment on {DEMO_SOURCE}: {ok} of "
            f"{len(fig6['variants'])} targets 30 cm away reached ({time.perf_counter() - t:.1f} s)")
    res.seconds = time.perf_counter() - t0
    return res
