"""The paper's figures: Fig. 1 (SMSR steps of one channel) and Fig. 2 (a variant).

Drawing functions take arrays (numpy in, matplotlib figure out) so they work on any
trajectory; the ``*_figure`` helpers fetch the arrays from a library.  The output format
follows the file extension (``.png``, ``.svg``, ``.pdf``); matplotlib runs on the
headless Agg backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from analysis import DEFAULT_PARAMS, AnalysisError, MotionLibError, NotFound, SMSRParams

__all__ = [
    "FIGURE_FORMATS",
    "plot_structure",
    "plot_variant",
    "structure_figure",
    "variant_figure",
]

FIGURE_FORMATS = (".png", ".svg", ".pdf")
_SYMBOL_COLORS = {"U": "#2a8f5a", "D": "#c2453a", "S": "#7a7a7a"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path | None) -> None:
    if path is None:
        return
    p = Path(path)
    if p.suffix.lower() not in FIGURE_FORMATS:
        raise MotionLibError(f"{p}: figure format must be one of {', '.join(FIGURE_FORMATS)}")
    fig.savefig(p, dpi=130, bbox_inches="tight")


def _label_segments(ax: Any, times: np.ndarray, values: np.ndarray, frames: np.ndarray,
                    symbols: str) -> None:
    top = ax.get_ylim()[1]
    for i, s in enumerate(symbols):
        t0, t1 = times[frames[i]], times[frames[i + 1]]
        ax.axvspan(t0, t1, color=_SYMBOL_COLORS[s], alpha=0.12, lw=0)
        ax.text((t0 + t1) / 2, top, s, ha="center", va="top", fontsize=9, fontweight="bold",
                color=_SYMBOL_COLORS[s])


def plot_structure(x: Any, times: Any, *, name: str = "channel",
                   params: SMSRParams = DEFAULT_PARAMS, eps_dx: float | None = None,
                   unit: str = "deg", path: str | Path | None = None) -> Any:
    """The paper's Fig. 1 for one trajectory: (a) trajectory, (b) landmarks, (c) segment
    boundary points, (d) a symbol per segment, (e) the merged final string.

    Parameters
    ----------
    x : array_like, shape (n_frames,)
        The channel, degrees (or file units for translations).
    times : array_like, shape (n_frames,)
        Seconds.
    name : str
        Channel name for the title.
    params, eps_dx
        SMSR thresholds (``eps_dx`` overrides ``params.eps_dx``, e.g. translations).
    path : str or Path, optional
        Save there (format from the extension).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from analysis._smsr import smsr_steps

    xa = np.asarray(x, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if xa.ndim != 1 or t.shape != xa.shape:
        raise AnalysisError(f"channel {name}: x and times must be 1-D of one length, "
                            f"got {xa.shape} and {t.shape}")
    steps = smsr_steps(xa, t, params=params, eps_dx=eps_dx, name=name)
    st = steps.structure
    plt = _plt()
    fig, axes = plt.subplots(5, 1, figsize=(8, 10.5), sharex=True)
    titles = ["(a) joint angle trajectory", f"(b) landmarks ({len(steps.landmarks)})",
              f"(c) segment boundary points ({len(steps.boundary_frames)})",
              f"(d) symbol assignment: {steps.symbols}",
              f"(e) redundancy elimination: {st.string}"]
    for ax, title in zip(axes, titles):
        ax.plot(t, xa, color="k", lw=1.0)
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_ylabel(unit)
    axes[1].plot(t[steps.landmarks], xa[steps.landmarks], "o", ms=3, color="#1f6fb4")
    pre = steps.boundary_frames
    for ax in axes[2:4]:
        ax.plot(t[pre], xa[pre], "o", ms=5, mfc="#1f6fb4", mec="k")
    _label_segments(axes[3], t, xa, pre, steps.symbols)
    fr = np.asarray(st.boundary_frames)
    axes[4].plot(t[fr], xa[fr], "o", ms=6, mfc="#1f6fb4", mec="k")
    _label_segments(axes[4], t, xa, fr, st.string)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"SMSR of {name}: {st.string}  (eps_slope={params.eps_slope:.4g}/s, "
                 f"eps_time={params.eps_time:.4g} s, eps_dx={eps_dx if eps_dx is not None else params.eps_dx:.4g})",
                 fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return fig


def plot_variant(x: Any, times: Any, original_points: tuple[Any, Any], new_points: tuple[Any, Any],
                 variant: Any, variant_times: Any, *, original_string: str,
                 variant_string: str, name: str = "channel", unit: str = "deg",
                 path: str | Path | None = None) -> Any:
    """The paper's Fig. 2: original trajectory (solid) with its boundary points (filled),
    the new boundary points (empty circles), the variant (dashed), and both strings.

    Parameters
    ----------
    x, times : array_like, shape (n,)
        Original trajectory.
    original_points, new_points : (times, values), each shape (n_points,)
        Boundary points of the original and of the variant.
    variant, variant_times : array_like, shape (m,)
    original_string, variant_string : str
        SMSR strings (the variant's from re-running SMSR on it).

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = np.asarray(times, dtype=np.float64)
    xa = np.asarray(x, dtype=np.float64)
    tv = np.asarray(variant_times, dtype=np.float64)
    xv = np.asarray(variant, dtype=np.float64)
    if xa.shape != t.shape or xv.shape != tv.shape:
        raise AnalysisError(f"channel {name}: each trajectory needs as many times as values")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    ax.plot(t, xa, "-", color="k", lw=1.2, label="original")
    ax.plot(tv, xv, "--", color="#1f6fb4", lw=1.2, label="variant")
    ax.plot(*original_points, "o", ms=6, color="k", label="original boundary points")
    ax.plot(*new_points, "o", ms=7, mfc="white", mec="#1f6fb4", mew=1.5,
            label="new boundary points")
    same = "same structure" if original_string == variant_string else "STRUCTURE CHANGED"
    ax.set_title(f"{name}: original {original_string} / variant {variant_string} ({same})",
                 fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(unit)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    _save(fig, path)
    return fig


# --------------------------------------------------------------------------- library

def _channel_column(motion: Any, channel: str) -> int:
    names = [c.name for c in motion.channels]
    if channel not in names:
        close = [n for n in names if channel.lower() in n.lower()][:5]
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise NotFound(f"motion {motion.name}: no channel {channel!r}{hint}")
    return names.index(channel)


def _unit(motion: Any, col: int) -> str:
    return "file units" if motion.channels[col].kind == "position" else "deg"


def _eps_dx(motion: Any, col: int, params: SMSRParams) -> float:
    from ..ingest import channel_eps_dx

    return float(channel_eps_dx(motion, params)[col])


def _stored_values(lib: Any, motion: Any, mid: int) -> tuple[np.ndarray, Any]:
    """The values whose strings the library stores (converted joints in reference-relative
    angles, docs/store.md) and the stored reference (None: stored before the rule, the
    file's channels)."""
    from ..ingest._analyse import analysis_values
    from ..library._angles import stored_angles

    angles = stored_angles(lib, mid)
    if angles is None or motion.skeleton is None:
        return motion.values, None
    return analysis_values(motion, angles), angles


def _label(motion: Any, channel: str, angles: Any) -> str:
    joint = motion.channels[_channel_column(motion, channel)].joint
    return f"{channel} (relative to the reference posture)" if angles is not None and joint in angles.joints \
        else channel


def structure_figure(lib: Any, ref: Any, channel: str, path: str | Path) -> dict:
    """Fig. 1 for channel ``channel`` of a stored motion, in the angles its stored string
    is of (reference-relative for a converted joint); returns a summary dict."""
    mid = lib.resolve(ref)
    motion = lib.load_motion(mid)
    if motion.n_frames < 2:
        raise MotionLibError(f"{motion.name} is a pose (one frame): its channels have no "
                             "segments to draw")
    _, params = lib.current_param_set()
    col = _channel_column(motion, channel)
    values, angles = _stored_values(lib, motion, mid)
    fig = plot_structure(values[:, col], motion.times, name=f"{motion.name} {_label(motion, channel, angles)}",
                         params=params, eps_dx=_eps_dx(motion, col, params),
                         unit=_unit(motion, col), path=path)
    title = fig._suptitle.get_text() if fig._suptitle is not None else ""
    _plt().close(fig)
    return {"path": str(path), "motion": motion.name, "channel": channel, "title": title}


def variant_figure(lib: Any, ref: Any, channel: str, path: str | Path, *,
                   source: Any = None, time_scale: float = 1.0, value_shift: float = 0.0) -> dict:
    """Fig. 2 for one channel.

    If ``ref`` is a stored variant (``variants`` table) or ``source`` is given, the
    variant is that motion and the original its source.  Otherwise a variant of ``ref``
    is derived with the generalisation method: boundary times scaled by ``time_scale``
    about the start, interior and final boundary values shifted by ``value_shift``.
    """
    from analysis._generalize import generalize_trajectory, variant_times
    from analysis._smsr import structure_from_trajectory

    _, params = lib.current_param_set()
    vid = lib.resolve(ref)
    if source is None:
        row = lib.con.execute("SELECT source_motion_id FROM variants WHERE motion_id = ?",
                              [vid]).fetchall()
        source = row[0][0] if row else None
    if source is not None:
        orig = lib.load_motion(source)
        var = lib.load_motion(vid)
        col = _channel_column(orig, channel)
        vcol = _channel_column(var, channel)
        eps = _eps_dx(orig, col, params)
        # each in the angles its stored strings are of (a variant: its source's reference)
        ov, angles = _stored_values(lib, orig, lib.resolve(source))
        vv, _ = _stored_values(lib, var, vid)
        so = structure_from_trajectory(ov[:, col], orig.times, params=params, eps_dx=eps, name=channel)
        sv = structure_from_trajectory(vv[:, vcol], var.times, params=params, eps_dx=eps, name=channel)
        x, t, xv, tv = ov[:, col], orig.times, vv[:, vcol], var.times
        new_pts = (sv.boundary_times, sv.boundary_values)
        name = f"{orig.name} -> {var.name} {_label(orig, channel, angles)}"
    else:
        if not (time_scale > 0 and np.isfinite(time_scale) and np.isfinite(value_shift)):
            raise AnalysisError("time_scale must be positive and value_shift finite")
        orig = lib.load_motion(vid)
        col = _channel_column(orig, channel)
        eps = _eps_dx(orig, col, params)
        x, _ = _stored_values(lib, orig, vid)
        x, t = x[:, col], orig.times
        so = structure_from_trajectory(x, t, params=params, eps_dx=eps, name=channel)
        tau = so.boundary_times[0] + (so.boundary_times - so.boundary_times[0]) * time_scale
        beta = np.asarray(so.boundary_values, dtype=np.float64).copy()
        beta[1:] += value_shift
        tv = variant_times(t, float(tau[0]), float(tau[-1]))
        xv = generalize_trajectory(x, t, so, tau, beta, out_times=tv)
        sv = structure_from_trajectory(xv, tv, params=params, eps_dx=eps, name=channel)
        new_pts = (tau, beta)
        name = f"{orig.name} {channel} (time x{time_scale:g}, shift {value_shift:+g})"
    fig = plot_variant(x, t, (so.boundary_times, so.boundary_values), new_pts, xv, tv,
                       original_string=so.string, variant_string=sv.string, name=name,
                       unit=_unit(orig, col), path=path)
    _plt().close(fig)
    return {"path": str(path), "channel": channel, "original_string": so.string,
            "variant_string": sv.string, "same_structure": so.string == sv.string}
