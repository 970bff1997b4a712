"""``motionlib plot reach``: the reach envelope of a library's motions for two bodies side by side.

For each body (``female p5``, ``male p95``, a stature ...) and each target of a grid in the
sagittal plane in front of it (task frame: X forward from the support toe, Z up, at a
fixed Y), memory-based simulation (:func:`store.simulate.simulate`, the library's nearest
samples carried over onto the body, then MoM) says whether the target is reached, and if
not how far short the closest candidate came.  The figure draws the grid for each body,
reached targets filled, unreached ones open and labelled with the shortfall in cm (or,
when MoM refused a target it could reach within 5 mm, the reason: ``structure change``,
``balance``), over the
stick figure of the body (the first reached sample's final posture on it, else the
nearest sample's first frame).

The grid is small by default (4 x 5 targets per body): every cell is a simulation.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from analysis import MotionLibError, RetargetError


def reach_grid(x_m: tuple[float, float], z_m: tuple[float, float], nx: int, nz: int,
               y_m: float) -> np.ndarray:
    """Targets (task frame, metres) of the grid, shape (nz, nx, 3), rows bottom to top."""
    if nx < 1 or nz < 1:
        raise MotionLibError(f"grid needs at least 1 x 1 targets, got {nx} x {nz}", params=("grid",))
    xs, zs = np.linspace(*x_m, nx), np.linspace(*z_m, nz)
    return np.stack(np.meshgrid(xs, [y_m], zs, indexing="ij"), axis=-1)[:, 0].transpose(1, 0, 2)


def reach_envelope(lib: Any, bodies: list[str], *, where: str | None = None, effector: str | None = None,
                   x_m: tuple[float, float] = (0.2, 0.8), z_m: tuple[float, float] = (0.6, 1.8),
                   nx: int = 4, nz: int = 5, y_m: float = -0.2, top: int = 2,
                   lengths: str = "ratio") -> dict[str, Any]:
    """Which grid targets each body reaches with the library's motions (the figure's numbers).

    Returns
    -------
    dict
        ``{"grid": {"x_m", "z_m", "nx", "nz", "y_m"}, "bodies": [{"request", "stature_m",
        "cells": [{"target_task_m", "reachable", "short_by_m", "chosen", "body"}],
        "reached": int}], "seconds": float}``.
    """
    from ..simulate import NoFeasibleCandidate, simulate
    from ..simulate._body import body_request
    from ..simulate._simulate import failure_kind

    if not bodies:
        raise MotionLibError("give at least one body (body \"female p5\")", params=("body",))
    grid = reach_grid(x_m, z_m, nx, nz, y_m)
    t0 = time.perf_counter()
    out = []
    for text in bodies:
        request = body_request(text, lengths=lengths)
        cells = []
        for target in grid.reshape(-1, 3):
            cell: dict[str, Any] = {"target_task_m": target.tolist()}
            try:
                sim = simulate(lib, target, effector=effector, where=where, top=top, store=False,
                               body=request, closest=False)
                cell.update(reachable=True, short_by_m=0.0, chosen=lib.ref(sim.chosen_motion_id),
                            body=sim.report.get("body"), motion=sim.motion)
            except NoFeasibleCandidate as e:
                tried = sorted((a for a in e.attempts if a.shortfall_m is not None), key=lambda a: a.shortfall_m)
                cell.update(reachable=False, short_by_m=tried[0].shortfall_m if tried else None,
                            why=failure_kind(tried[0].reason) if tried else "other", chosen=None, body=None)
            except RetargetError as e:  # the samples could not be put on this body at all
                raise MotionLibError(f"plot reach, body {text!r}: {e}") from e
            cells.append(cell)
        stature = next((c["body"]["stature_m"] for c in cells if c.get("body")), None)
        if stature is None:
            stature = float(request.stature_m) if request.stature_m is not None else None
            if request.percentile is not None:
                from retarget.body import stature_for_percentile

                stature = stature_for_percentile(request.sex, request.percentile)
        out.append({"request": request.label(), "stature_m": stature, "cells": cells,
                    "reached": sum(c["reachable"] for c in cells)})
    return {"grid": {"x_m": list(x_m), "z_m": list(z_m), "nx": nx, "nz": nz, "y_m": y_m},
            "bodies": out, "seconds": time.perf_counter() - t0}


def _figure_motion(body: dict[str, Any]) -> Any:
    return next((c["motion"] for c in body["cells"] if c.get("motion") is not None), None)


def draw_reach_figure(doc: dict[str, Any], output: str | Path) -> Path:
    """Write the reach-envelope figure (PNG, SVG or PDF) of :func:`reach_envelope`'s result."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from retarget import forward_kinematics, task_frame

    output = Path(output)
    bodies = doc["bodies"]
    fig, axes = plt.subplots(1, len(bodies), figsize=(5.2 * len(bodies), 6.2), sharey=True, squeeze=False)
    for ax, body in zip(axes[0], bodies):
        motion = _figure_motion(body)
        if motion is not None:
            pose = forward_kinematics(motion.skeleton, motion.values[-1:])
            pts = task_frame(motion).to_task(pose.positions)[0]
            for child, parent in enumerate(pose.parents):
                if parent >= 0:
                    ax.plot(pts[[parent, child], 0], pts[[parent, child], 2], color="0.55", lw=1.4)
        for c in body["cells"]:
            x, _, z = c["target_task_m"]
            if c["reachable"]:
                ax.scatter([x], [z], s=90, color="tab:green", edgecolor="black", zorder=3)
            else:
                ax.scatter([x], [z], s=90, facecolor="white", edgecolor="tab:red", lw=1.6, zorder=3)
                # the shortfall in cm; a target MoM refuses within 5 mm says why instead
                label = (f"{c['short_by_m'] * 100:.0f}" if c["short_by_m"] is not None and c["short_by_m"] >= 0.005
                         else c.get("why", ""))
                ax.annotate(label, (x, z), xytext=(0, -14), textcoords="offset points",
                            ha="center", fontsize=7, color="tab:red")
        stature = f", {body['stature_m']:.3f} m" if body["stature_m"] else ""
        ax.set_title(f"{body['request']}{stature}: {body['reached']}/{len(body['cells'])} reached", fontsize=10)
        ax.set_xlabel("forward from the support toe (m)")
        ax.axhline(0, color="0.3", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("height (m)")
    g = doc["grid"]
    fig.suptitle(f"Reach envelope of the library's motions at Y = {g['y_m']:+.2f} m (task frame): filled "
                 "reached, open not (cm short, or why refused)", fontsize=10)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def reach_figure(lib: Any, output: str | Path, bodies: list[str], **options: Any) -> dict[str, Any]:
    """Compute the envelope and write the figure; returns the numbers (without the motions)."""
    doc = reach_envelope(lib, bodies, **options)
    draw_reach_figure(doc, output)
    for body in doc["bodies"]:
        for c in body["cells"]:
            c.pop("motion", None)
            c.pop("body", None)
    doc["output"] = str(output)
    return doc
