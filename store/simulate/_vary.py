"""GMP variants of a motion: same structure, new duration, magnitude or jitter.

The numerical work is :func:`analysis.vary`; this module picks the channels to vary,
turns the accepted variants into :class:`retarget.Motion` objects, writes them (BVH
for a skeleton, else the source's table format), checks the files as written (their
printed precision must keep every string) and stores them in a library as variants of
their source.  :meth:`store.Library.vary` is the door for library motions,
:func:`vary_file` for a file outside any library.  See docs/analysis.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis import BVH_DECIMALS, MotionLibError, SMSRParams

from ._source import Source, source_from_file

if TYPE_CHECKING:
    from retarget import Motion

    from ..library import Catalog


@dataclass(frozen=True, eq=False)
class Variant:
    """One GMP variant.

    Attributes
    ----------
    index : int
        1-based.
    motion : retarget.Motion or None
        The variant (None when :func:`analysis.vary` could not make it).
    ok : bool
        Every channel keeps the source's string (in the file as written, when written).
    reason : str
        Why not, when not ``ok``.
    file : Path or None
        Where it was written.
    stored : dict or None
        ``{"id", "name"}`` of the stored variant (docs/json.md).
    """

    index: int
    motion: Motion | None
    ok: bool
    reason: str
    file: Path | None = None
    stored: dict[str, Any] | None = None

    def as_row(self) -> dict[str, Any]:
        """The variant's row of the ``vary --json`` document."""
        m = self.motion
        row = {"index": self.index, "ok": self.ok, "file": str(self.file) if self.file else None,
               "n_frames": m.n_frames if m is not None else None,
               "duration_s": round(m.duration, 6) if m is not None else None, "reason": self.reason}
        if self.stored is not None:
            row["variant"] = self.stored
        return row


@dataclass(frozen=True, eq=False)
class Variation:
    """GMP variants of one motion and how they came out.

    Attributes
    ----------
    source : str
        The file, or ``library:ID`` of a library motion.
    source_motion : dict or None
        ``{"id", "name"}`` of a library motion.
    motion : retarget.Motion
        The source motion.
    variants : tuple of Variant
    params : SMSRParams
        The SMSR parameters the strings were compared under.
    gmp : dict
        The generalisation parameters (``duration_scale`` ... ``seed``, ``channels``).
    notes : tuple of str
        How the source was read (T-pose dropped, units guessed).
    out_dir : Path or None
        Where the variants were written.
    """

    source: str
    source_motion: dict[str, Any] | None
    motion: Motion
    variants: tuple[Variant, ...]
    params: SMSRParams
    gmp: dict[str, Any]
    notes: tuple[str, ...]
    out_dir: Path | None

    @property
    def written(self) -> int:
        """Variants that keep the structure (written to ``out_dir`` when it is given)."""
        return sum(v.ok for v in self.variants)

    def as_dict(self) -> dict[str, Any]:
        """The ``vary --json`` document (docs/json.md)."""
        n = len(self.variants)
        return {"source": self.source, "source_motion": self.source_motion, "n": n,
                "written": self.written, "broken": n - self.written,
                "out_dir": None if self.out_dir is None else str(self.out_dir),
                "params": self.params.as_dict(), "gmp": self.gmp, "notes": list(self.notes),
                "variants": [v.as_row() for v in self.variants]}


def vary_motion(motion: Motion, params: SMSRParams, eps_dx_position_m: float, *, duration_scale: float = 1.0,
                amplitude_scale: float = 1.0, jitter_time: float = 0.0, jitter_angle: float = 0.0, n: int = 1,
                seed: int = 0, channels: Sequence[str] = (), decimals: int | None = None,
                angles: Any = None) -> tuple[list[tuple[Motion | None, bool, str]], dict[str, str]]:
    """GMP variants of a motion as ``(Motion or None, ok, reason)``, and the source's
    strings (channel name -> string).

    Rotation channels (of every joint, the root's included) are scaled in amplitude and
    jittered; translation channels are only stretched in time with the duration, so the
    root keeps its recorded path (a larger amplitude would make the feet slide).

    **In the library's angles** (docs/store.md, "Which angles the strings are of"): the
    rotation channels of converted joints (``angles``, the stored reference; default the
    rule on the motion's own mean posture, as ingest and ``structure`` read a file) are
    varied in their reference-relative angles and converted back to the file's
    channels; every variant is verified there, after rounding the file's values to
    ``decimals``, so that it keeps its source's strings where the library looks.

    Parameters
    ----------
    motion : retarget.Motion
    params : SMSRParams
        Thresholds the strings are compared under.
    eps_dx_position_m : float
        Delta-x threshold of translation channels, metres.
    duration_scale, amplitude_scale : float
        Overall duration factor, magnitude factor of the rotation channels (about their start).
    jitter_time, jitter_angle : float
        Random shift of interior boundary times (s) and of boundary angles (deg), at most.
    n, seed : int
        Number of variants, random seed.
    channels : sequence of str
        Shell globs on channel or joint names restricting the varied rotation channels;
        the others then stay as recorded (apart from the duration).  Default: all.
    decimals : int, optional
        Decimals of the writer the variants are meant for: they are verified at that precision.

    Raises
    ------
    MotionLibError
        Fewer than 2 frames, or ``channels`` matches no rotation channel.
    """
    from fnmatch import fnmatchcase

    from analysis import GMPParams, structures_from_motion, vary
    from retarget import ROTATION

    from ..ingest import channel_eps_dx
    from ..ingest._analyse import analysis_values, motion_angles

    if motion.n_frames < 2:
        raise MotionLibError(f"{motion.source or motion.name}: need at least 2 frames to vary")
    eps = channel_eps_dx(motion, params, eps_dx_position_m)
    angles = motion_angles(motion, angles)
    converted = angles is not None and bool(angles.joints)
    structure = structures_from_motion(analysis_values(motion, angles), motion.times,
                                       names=list(motion.channel_names), params=params, eps_dx=eps)
    rotations = [c.name for c in motion.channels if c.kind == ROTATION]
    if channels:
        rotations = [c.name for c in motion.channels if c.kind == ROTATION and any(
            fnmatchcase(c.name, p) or fnmatchcase(c.joint, p) for p in channels)]
        if not rotations:
            raise MotionLibError(f"channels {' '.join(channels)} matches no rotation channel of "
                                 f"{motion.name} (e.g. {motion.channels[-1].name})", params=("channels",))
    gmp = GMPParams(duration_scale=duration_scale, amplitude_scale=amplitude_scale,
                    jitter_time=jitter_time, jitter_angle=jitter_angle, n=n, seed=seed,
                    channels=rotations, decimals=decimals)
    results = vary(analysis_values(motion, angles), motion.times, structure, gmp, params=params)
    out = []
    for i, v in enumerate(results):
        if v.values is None:
            out.append((None, False, v.reason))
            continue
        values, ok, reason = v.values, v.ok, v.reason
        if converted:
            values, ok, reason = _in_file_channels(motion, v, angles, structure, params, eps, decimals)
        meta = dict(motion.meta)
        meta["gmp_variant"] = {"of": motion.name, "index": i + 1, "seed": seed,
                               "duration_scale": duration_scale, "amplitude_scale": amplitude_scale,
                               "jitter_time": jitter_time, "jitter_angle": jitter_angle}
        variant = motion.with_values(values, times=v.times, name=f"{motion.name}_v{i + 1:03d}",
                                     first_frame=0, source=None, meta=meta)
        out.append((variant, ok, reason))
    return out, structure.strings()


def _in_file_channels(motion: Motion, v: Any, angles: Any, structure: Any, params: SMSRParams,
                      eps: Any, decimals: int | None) -> tuple[Any, bool, str]:
    """A variant made in the library's angles, back in the file's channels (rounded to
    ``decimals``) and verified again in those angles: ``(values, ok, reason)``."""
    import numpy as np

    from analysis import structures_from_motion
    from retarget.modification._conditioning import file_values

    from ..ingest._analyse import analysis_values

    # the Euler branch of each frame nearest the source's at the same phase of the motion
    n_src, n_var = motion.n_frames, len(v.values)
    near = np.rint(np.arange(n_var) * ((n_src - 1) / max(n_var - 1, 1))).astype(int)
    values = file_values(motion, v.values, angles, like=motion.values[near])
    if decimals is not None:
        values = np.round(values, decimals)
    if not v.ok:
        return values, False, v.reason
    back = analysis_values(motion.with_values(values, times=v.times), angles)
    got = structures_from_motion(back, v.times, names=list(structure.names), params=params, eps_dx=eps)
    changed = [(a.name, a.string, b.string) for a, b in zip(structure.channels, got.channels)
               if a.string != b.string]
    if not changed:
        return values, True, ""
    shown = "; ".join(f"{nm}: {a} -> {b}" for nm, a, b in changed[:3])
    return values, False, (f"{len(changed)} channel(s) changed structure in the file's channels "
                           f"(read in the library's angles): {shown}")


def vary_source(src: Source, *, duration_scale: float = 1.0, amplitude_scale: float = 1.0,
                jitter_time: float = 0.0, jitter_angle: float = 0.0, n: int = 1, seed: int = 0,
                channels: Sequence[str] = (), out_dir: str | Path | None = None,
                library: Catalog | None = None) -> Variation:
    """GMP variants of a loaded source, written to ``out_dir`` and stored in ``library``
    (as variants of the source, which must be one of its motions) when given.

    A variant whose file, as written, re-analyses to another string on any channel is
    removed again and counts as broken.  Parameters as for :func:`vary_motion`.
    """
    motion = src.motion
    channels = tuple(channels)
    angles = src.angles
    if angles is None and src.motion_id is not None and motion.skeleton is not None:
        # a library motion stored before the rule: its strings (and so its variants') are
        # of the file's channels until ``analyze`` (docs/store.md)
        from ..library._angles import no_joints

        angles = no_joints()
    # BVH stores 6 decimals (store.formats.bvh.save): verify what will be written
    results, expected = vary_motion(motion, src.params, src.eps_dx_position_m, duration_scale=duration_scale,
                                    amplitude_scale=amplitude_scale, jitter_time=jitter_time,
                                    jitter_angle=jitter_angle, n=n, seed=seed, channels=channels,
                                    decimals=BVH_DECIMALS if motion.skeleton is not None else None,
                                    angles=angles)
    out = Path(out_dir) if out_dir is not None else None
    suffix = Path(motion.source).suffix.lower() if motion.source else ""
    gmp = {"duration_scale": duration_scale, "amplitude_scale": amplitude_scale,
           "jitter_time": jitter_time, "jitter_angle": jitter_angle, "seed": seed,
           "channels": list(channels) or ["all rotation channels"]}
    variants = []
    for i, (variant, ok, reason) in enumerate(results):
        path = _save(variant, out, suffix) if ok and out is not None else None
        if path is not None:
            changed = _changed_when_written(path, motion, src.params, src.eps_dx_position_m, expected, angles)
            if changed:  # the file's precision changed a string: do not leave it behind
                path.unlink()
                path, ok = None, False
                reason = (f"{len(changed)} channel(s) changed structure when written to "
                          f"{suffix or 'the file'}: {', '.join(changed[:3])}")
        stored = None
        if ok and library is not None:
            stored = library.ref(library.add_variant(
                src.motion_id, variant, "gmp", None, dict(gmp, index=i + 1),
                {"strings_equal": True, "file": str(path) if path else None}))
        variants.append(Variant(index=i + 1, motion=variant, ok=ok, reason=reason, file=path, stored=stored))
    return Variation(source=src.origin, source_motion=src.ref, motion=motion, variants=tuple(variants),
                     params=src.params, gmp=gmp, notes=src.notes, out_dir=out)


def vary_file(path: str | Path, *, skip_frames: str | int = "auto", **options: Any) -> Variation:
    """GMP variants of a motion file (its converter T-pose dropped, units guessed);
    ``options`` as for :func:`vary_source` (without ``library``)."""
    return vary_source(source_from_file(Path(path), skip_frames=skip_frames, require_skeleton=False),
                       **options)


def _save(motion: Motion, out_dir: Path, source_suffix: str) -> Path:
    from ..formats import WRITABLE_EXTENSIONS, bvh, save

    out_dir.mkdir(parents=True, exist_ok=True)
    if motion.skeleton is not None:
        path = out_dir / f"{motion.name}.bvh"
        bvh.save(motion, path)
    else:  # no skeleton, no BVH: keep the source's table format
        ext = source_suffix if source_suffix in WRITABLE_EXTENSIONS else ".csv"
        path = out_dir / f"{motion.name}{ext}"
        save(motion, path)
    return path


def _changed_when_written(path: Path, motion: Motion, params: SMSRParams, eps_dx_position_m: float,
                          expected: dict[str, str], angles: Any = None) -> list[str]:
    """Channels whose string changed in the file as written (numbers printed with finite
    precision), read back with the project's reader (in the library's angles, ``angles``
    as :func:`vary_motion`); empty when all are equal."""
    from analysis import structures_from_motion

    from ..formats import load
    from ..ingest import channel_eps_dx
    from ..ingest._analyse import analysis_values

    back = load(path)
    back = back.with_values(back.values, unit_m=motion.unit_m)
    values = back.values
    if motion.skeleton is not None and back.channel_names == motion.channel_names:
        values = analysis_values(motion.with_values(back.values, times=back.times), angles)
    got = structures_from_motion(values, back.times, names=list(back.channel_names),
                                 params=params, eps_dx=channel_eps_dx(back, params, eps_dx_position_m))
    return [ch.name for ch in got if expected.get(ch.name) != ch.string]
