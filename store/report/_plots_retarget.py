"""The paper's Figs. 6/7: a motion and its six MoM variants as stick figures.

Each panel shows one motion at a few time slices (lighter = earlier), the path of
the effector, the original target (thick crosshair) and the new one (thin
crosshair), in the task frame (metres; X forward, Y left, Z up).  A target MoM
refuses is drawn with the closest reachable point it reported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from analysis import RetargetError

DIRECTIONS = {
    "up": (0.0, 0.0, 1.0), "down": (0.0, 0.0, -1.0), "forward": (1.0, 0.0, 0.0),
    "backward": (-1.0, 0.0, 0.0), "left": (0.0, 1.0, 0.0), "right": (0.0, -1.0, 0.0),
}


def six_targets(final_task_m: np.ndarray, distance_m: float = 0.3) -> dict[str, np.ndarray]:
    """The paper's six new targets: ``distance_m`` from the original along the task axes."""
    return {k: np.asarray(final_task_m, dtype=np.float64) + distance_m * np.array(v)
            for k, v in DIRECTIONS.items()}


def run_six(motion: Any, effector: str, frame: Any, distance_m: float = 0.3, mode: str = "support",
            rom: Any = None, angles: Any = None) -> list[dict[str, Any]]:
    """MoM for the six targets: ``[{label, target_task_m, result | None, error | None}]``
    (``angles``: a library motion's stored reference, docs/store.md)."""
    from retarget import forward_kinematics, mom

    final = frame.to_task(forward_kinematics(motion.skeleton, motion.values[-1:]).position(effector)[0])
    rows = []
    for label, goal in six_targets(final, distance_m).items():
        row: dict[str, Any] = {"label": label, "target_task_m": goal, "result": None, "error": None}
        try:
            row["result"] = mom(motion, frame.to_world(goal), effector=effector, mode=mode, rom=rom,
                                **({} if angles is None else {"angles": angles}))
        except RetargetError as e:
            row["error"] = e
        rows.append(row)
    return rows


#: Seconds at the end of the motion drawn as time slices and hand path.
WINDOW_S = 2.5


def _crosshair(ax: Any, p: np.ndarray, size: float, lw: float, color: str) -> None:
    for axis in range(3):
        a, b = p.copy(), p.copy()
        a[axis] -= size
        b[axis] += size
        ax.plot(*zip(a, b), color=color, lw=lw)


def _draw(ax: Any, motion: Any, frame: Any, effector: str, slices: int, title: str,
          targets: list[tuple[np.ndarray, float]], original: np.ndarray, extra: np.ndarray | None) -> None:
    from retarget import forward_kinematics

    pose = forward_kinematics(motion.skeleton, motion.values)
    pts = frame.to_task(pose.positions)                       # (F, N, 3) metres
    parents = pose.parents
    # Time slices over the final movement only (the last WINDOW_S seconds): a long trial
    # repeats its task, and slices over the whole of it pile up into an unreadable tangle.
    start = max(0, motion.n_frames - 1 - round(WINDOW_S * motion.fps))
    frames = np.linspace(start, motion.n_frames - 1, max(slices, 1)).round().astype(int)
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    bones = np.arange(1, len(parents))
    for k, f in enumerate(frames):
        shade = 0.25 + 0.75 * (k + 1) / len(frames)
        # one collection per slice: a line object per bone makes 3-D drawing slow
        segs = np.stack([pts[f, bones], pts[f, parents[bones]]], axis=1)
        ax.add_collection3d(Line3DCollection(segs, colors=[(0.1, 0.2, 0.6, shade)], linewidths=1.2))
    hand = pts[start::2, pose.index(effector)]
    ax.plot(hand[:, 0], hand[:, 1], hand[:, 2], color="tab:orange", lw=0.8)
    _crosshair(ax, original, 0.08, 2.5, "black")
    for p, lw in targets:
        _crosshair(ax, p, 0.06, lw, "tab:red")
    if extra is not None:
        ax.scatter(*extra, marker="x", color="tab:purple", s=40)
    ax.set_title(title, fontsize=9)
    lo = pts[start:].reshape(-1, 3).min(axis=0)
    hi = pts[start:].reshape(-1, 3).max(axis=0)
    centre, half = (lo + hi) / 2, float(max(hi - lo)) / 2 + 0.1
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(0, 2 * half)
    ax.view_init(elev=15, azim=-60)
    ax.tick_params(labelsize=6)


def draw_retarget_figure(motion: Any, frame: Any, effector: str, rows: list[dict[str, Any]],
                         output: str | Path, *, slices: int = 4, title: str | None = None) -> Path:
    """Write the figure for already computed variants (see :func:`run_six`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from retarget import forward_kinematics

    output = Path(output)
    original = frame.to_task(forward_kinematics(motion.skeleton, motion.values[-1:]).position(effector)[0])
    fig = plt.figure(figsize=(16, 8.5))
    ax = fig.add_subplot(2, 4, 1, projection="3d")
    _draw(ax, motion, frame, effector, slices, "(a) original",
          [(r["target_task_m"], 0.8) for r in rows], original, None)
    for i, r in enumerate(rows):
        ax = fig.add_subplot(2, 4, i + 2, projection="3d")
        letter = "bcdefg"[i] if i < 6 else str(i)
        if r["result"] is not None:
            rep = r["result"].report
            sub = (f"({letter}) {r['label']}: err {rep['hand_error_m'] * 1000:.2g} mm, "
                   f"ROM {rep['rom_max_excess_deg']:.1g}, bal {rep['frames_out_of_balance']}")
            _draw(ax, r["result"].motion, frame, effector, slices, sub, [(r["target_task_m"], 1.2)],
                  original, None)
        else:
            closest = getattr(r["error"], "closest_world", None)
            extra = frame.to_task(closest) if closest is not None else None
            _draw(ax, motion, frame, effector, slices, f"({letter}) {r['label']}: infeasible",
                  [(r["target_task_m"], 1.2)], original, extra)
    fig.suptitle(title or f"{motion.name}: MoM variants for six targets", fontsize=11)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def retarget_figure(source: Any, output: str | Path, *, distance_m: float = 0.3, slices: int = 4,
                    effector: str | None = None, mode: str = "support",
                    skip_frames: str | int = "auto") -> dict[str, Any]:
    """Run the six variants of a motion and draw Figs. 6/7; returns a summary.

    ``source`` is a motion file (its converter T-pose dropped by ``skip_frames``, units
    guessed) or a loaded :class:`store.simulate.Source`; for a library motion use
    :meth:`store.Library.retarget_figure`.
    """
    from retarget import find_effector, task_frame

    from ..simulate import Source, source_from_file

    src = source if isinstance(source, Source) else source_from_file(Path(source), skip_frames=skip_frames)
    motion = src.motion
    eff = find_effector(motion.skeleton, effector or "right_hand")
    frame = task_frame(motion)
    rows = run_six(motion, eff, frame, distance_m, mode=mode, angles=src.angles)
    draw_retarget_figure(motion, frame, eff, rows, output, slices=slices)
    return {"output": str(output), "variants": [
        {"label": r["label"], "ok": r["result"] is not None,
         "reason": getattr(r["error"], "reason", None) if r["error"] is not None else None}
        for r in rows]}
