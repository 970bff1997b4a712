"""One structure per joint, whoever reads it (issue 21 part 5; docs/store.md, "Which angles
the strings are of").

A joint near gimbal lock (median |middle Euler angle| > 60 deg) has its rotation channels'
strings stored in the angles MoM solves in, relative to a reference posture stored with
the motion; a variant is analysed with its source's reference.  End to end, from the
written files and the library, never from MoM's report: on a cut of CMU 02_06 re-expressed
with turned rest frames (``tests/gimbal.py``, 29 of 31 joints converted) and on the CMU
original (no joint converted, everything in the file's channels as before), ingest,
``Library.retarget(..., store=True)`` to the paper's six 30 cm targets, ``vary``, then
``Library.search`` with the source's exact strings finds every variant, and each variant's
stored strings equal its source's on every channel MoM constrained.

The oracle: scipy's rotations (``tests/naive.py``, ``naive_relative_angles``) read each
written BVH (``naive.read_bvh_motion``) in the stored reference, ``naive_smsr`` segments it.
The turned variants' *file-channel* strings differ from their source's (measured: 7-9 of
the 21 constrained channels on this cut; 15 of 21 on the whole file), so a library that
stored file-channel strings fails these tests.
"""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
from gimbal import turned_zxy
from naive import naive_chordal_mean, naive_relative_angles, naive_smsr, read_bvh_motion

from analysis import RetargetError

#: frames of 02_06 kept (its end: the lift): MoM reaches 5 of the six targets on both copies
CUT = 600
DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}


def _file_motion(data_dir, kind):
    from retarget import with_units
    from store.formats import load

    m, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"))
    m = m.drop_frames(1)
    m = replace(m, values=m.values[-CUT:], times=m.times[-CUT:] - m.times[-CUT])
    out = turned_zxy(m) if kind == "turned" else m
    return replace(out, name="02_06", unit_m=None, up_axis=None)


@pytest.fixture(scope="module", params=["turned", "cmu"])
def made(request, data_dir, tmp_path_factory):
    """The source ingested, its six MoM variants and one ``vary`` variant stored."""
    from store import Library
    from store.formats import bvh

    kind = request.param
    tmp = tmp_path_factory.mktemp(f"angles_{kind}")
    src_file = tmp / "02_06.bvh"
    bvh.save(_file_motion(data_dir, kind), src_file)
    lib = Library.open(tmp / "lib", create=True)
    res = lib.ingest([src_file], jobs=1)
    assert res.ingested == 1 and not res.failed
    variants = {}
    for label, d in DIRS.items():
        try:
            r = lib.retarget("02_06", offset=0.3 * np.asarray(d, dtype=float), store=True,
                             output=tmp / f"{label}.bvh")
        except RetargetError:
            continue
        variants[label] = (r.report["variant"]["id"], tmp / f"{label}.bvh", r.report["constrained_channels"])
    varied = lib.vary("02_06", amplitude_scale=1.1, n=1, seed=3, out_dir=tmp / "vary", store=True)
    yield {"kind": kind, "lib": lib, "file": src_file, "variants": variants, "varied": varied, "tmp": tmp}
    lib.close()


def _times(n):
    """The files' time axis: 120 fps (BVH ``Frame Time: 0.0083333`` is 1/120 rounded, which
    the reader snaps; at the rounded step a 20-frame segment would be shorter than 1/6 s)."""
    return np.arange(n) / 120.0


def _oracle_strings(path, reference):
    """Each rotation channel's string of a written BVH: in ``reference``'s relative angles
    for its converted joints, the file's values elsewhere (scipy + naive SMSR)."""
    names, values, _ = read_bvh_motion(path)
    t = _times(len(values))
    cols = {}
    for j in reference.joints:
        idx = [i for i, n in enumerate(names) if n.startswith(f"{j}.") and n.endswith("rotation")]
        order = "".join(names[i].split(".")[-1][0] for i in idx)
        rel = naive_relative_angles(values[:, idx], order, reference.rotations[j], reference.axes[j])
        for a, col in zip("XYZ", rel.T):
            cols[f"{j}.{a}rotation"] = col
    return {n: naive_smsr(cols.get(n, values[:, i]), t)[0]
            for i, n in enumerate(names) if n.endswith("rotation")}, names, values


def _stored(lib, ref):
    return lib.structure(ref).strings()


def test_converted_joints_are_stored_with_their_reference_and_strings(made):
    lib, kind = made["lib"], made["kind"]
    ref = lib.angle_reference("02_06")
    doc = lib.show("02_06")
    if kind == "cmu":
        assert ref.joints == ()  # CMU's own channels need no conversion: as before
    else:
        assert len(ref.joints) >= 25
    names, values, _ = read_bvh_motion(made["file"])
    from scipy.spatial.transform import Rotation

    for j in ref.joints:
        idx = [i for i, n in enumerate(names) if n.startswith(f"{j}.") and n.endswith("rotation")]
        order = "".join(names[i].split(".")[-1][0] for i in idx)
        rot = Rotation.from_euler(order, values[:, idx], degrees=True).as_matrix()
        # the reference is the motion's own mean posture, the axes an orthonormal frame
        np.testing.assert_allclose(ref.rotations[j], naive_chordal_mean(rot), atol=1e-9)
        np.testing.assert_allclose(ref.axes[j].T @ ref.axes[j], np.eye(3), atol=1e-12)
    relative = {c["name"] for c in doc["channels"] if c["representation"] == "reference-relative"}
    assert relative == {n for n in names if n.split(".")[0] in ref.joints and n.endswith("rotation")}
    assert doc["angles"]["relative_channels"] == [n for n in names if n in relative]
    assert doc["angles"]["reference"] == "the motion's own mean posture"
    assert lib.skeleton("02_06")["angles"] == doc["angles"]
    oracle, _, _ = _oracle_strings(made["file"], ref)
    stored = _stored(lib, "02_06")
    assert {n: stored[n] for n in oracle} == oracle
    # ``structure FILE`` reads the file by the same rule: the strings ingest stored
    from store.ingest import structure_of_file

    sdoc, _ = structure_of_file(made["file"])
    assert [(c["name"], c["representation"], c["string"]) for c in sdoc["channels"]] == \
        [(c["name"], c["representation"], c["string"]) for c in doc["channels"]]
    # the web page's Fig. 1 of a channel draws the angles its stored string is of
    from store.report import structure_figure

    fig = structure_figure(lib, "02_06", "Spine.Xrotation", made["tmp"] / "fig1.png")
    assert f": {stored['Spine.Xrotation']} " in fig["title"]
    assert ("(relative to the reference posture)" in fig["title"]) == (kind == "turned")


def test_mom_variants_keep_their_sources_strings_where_the_library_looks(made):
    lib, kind = made["lib"], made["kind"]
    assert len(made["variants"]) >= 5  # the paper's outcome: `down` is refused
    ref = lib.angle_reference("02_06")
    src = _stored(lib, "02_06")
    names0, values0, _ = read_bvh_motion(made["file"])
    t = _times(len(values0))
    raw_src = {n: naive_smsr(values0[:, i], t)[0] for i, n in enumerate(names0)}
    raw_changed = []
    for label, (vid, path, constrained) in made["variants"].items():
        assert len(constrained) == 21
        stored = _stored(lib, vid)
        assert {n: stored[n] for n in constrained} == {n: src[n] for n in constrained}, label
        # the written file, read in the source's reference by the oracle
        oracle, names, values = _oracle_strings(path, ref)
        assert {n: oracle[n] for n in constrained} == {n: src[n] for n in constrained}, label
        # the variant carries its source's reference
        vref = lib.angle_reference(vid)
        assert vref.joints == ref.joints
        assert all(np.array_equal(vref.rotations[j], ref.rotations[j]) for j in ref.joints)
        assert lib.show(vid)["angles"]["reference_of"]["name"] == "02_06"
        raw = {n: naive_smsr(values[:, i], t)[0] for i, n in enumerate(names)}
        raw_changed.append(sum(raw[n] != raw_src[n] for n in constrained))
    if kind == "turned":
        # in the file's Euler channels every variant changes strings (7-9 of 21 measured):
        # a library of file-channel strings would not find them by their source's
        assert min(raw_changed) >= 1
    else:
        assert raw_changed == [0] * len(made["variants"])


def test_search_finds_every_variant_by_its_sources_strings(made):
    lib, kind = made["lib"], made["kind"]
    src = _stored(lib, "02_06")
    constrained = next(iter(made["variants"].values()))[2]
    query = " and ".join(f'{n} = "{src[n]}"' for n in constrained)
    hits = lib.search(query)
    ids = {h.id for h in hits}
    want = {lib.resolve("02_06")} | {v[0] for v in made["variants"].values()}
    want.add(made["varied"].variants[0].stored["id"])
    assert want <= ids
    doc = lib.show("02_06")
    relative = {c["name"] for c in doc["channels"] if c["representation"] == "reference-relative"} & set(constrained)
    joints = set(lib.angle_reference("02_06").joints)
    assert relative == {n for n in constrained if n.split(".")[0] in joints}
    # the turned cut: the spine, clavicle, forearm and hand converted, the upper arm (whose
    # middle angle swings below 60 deg on the lift) in the file's channels
    assert len(relative) == (18 if kind == "turned" else 0)
    assert all(set(h.relative) == relative for h in hits if h.id in want)


def test_vary_varies_in_the_library_angles_and_keeps_every_string(made):
    lib = made["lib"]
    v = made["varied"].variants[0]
    assert v.ok and v.stored is not None, v.reason
    src = _stored(lib, "02_06")
    assert _stored(lib, v.stored["id"]) == src
    # the written file, read by the oracle in the source's reference: every rotation string
    oracle, _, values = _oracle_strings(v.file, lib.angle_reference("02_06"))
    assert oracle == {n: src[n] for n in oracle}
    _, _, source_values = read_bvh_motion(made["file"])
    assert np.abs(values - source_values).max() > 1.0  # it did vary (amplitude x1.1)


def test_a_variant_retargeted_again_keeps_its_first_sources_strings(made):
    """MoM on a stored variant is built from the variant's stored reference (its source's),
    not from the variant's own mean posture (about that, on the turned cut, the written file
    changes some of the source's strings in the library's angles, e.g. ``LowerBack.Zrotation``
    and ``Spine.Zrotation`` at +10 cm forward, and ``retarget -o`` refuses it); the second
    variant keeps the first source's strings in the written file and in the library, and
    search finds it by them."""
    lib = made["lib"]
    first, _, _ = made["variants"]["up"]
    path = made["tmp"] / "again.bvh"
    r = lib.retarget(first, offset=(0.1, 0.0, 0.0), store=True, output=path)
    second, constrained = r.report["variant"]["id"], r.report["constrained_channels"]
    src = _stored(lib, "02_06")
    stored = _stored(lib, second)
    assert {n: stored[n] for n in constrained} == {n: src[n] for n in constrained}
    oracle, _, _ = _oracle_strings(path, lib.angle_reference("02_06"))
    assert {n: oracle[n] for n in constrained} == {n: src[n] for n in constrained}
    assert lib.show(second)["angles"]["reference_of"]["name"] == "02_06"
    query = " and ".join(f'{n} = "{src[n]}"' for n in constrained)
    assert second in {h.id for h in lib.search(query)}


def test_analyze_applies_the_rule_to_a_library_stored_before_it(made, tmp_path):
    """A library from before migration 0007: every string of the file's channels (ingested
    as the code before the rule did), no references; a variant stored then is analysed in
    the file's channels, like its source, and search does not find it by its source's
    strings.  After the migration ``analyze`` stores the references (the variant's is its
    source's) and re-analyses every motion in them: the strings a new library stores, and
    search finds the variant."""
    from store import Library
    from store.ingest import _prepare
    from store.library import _migrate
    from store.library._angles import no_joints

    lib, kind = made["lib"], made["kind"]
    vid_made, _, constrained = next(iter(made["variants"].values()))
    variant = lib.motion(vid_made)
    new = _stored(lib, "02_06")
    with Library.open(tmp_path / "old", create=True) as old:
        with pytest.MonkeyPatch.context() as mp:  # the ingest before the rule
            mp.setattr(_prepare, "motion_angles", lambda motion, angles=None: no_joints())
            assert old.ingest([made["file"]], jobs=1).ingested == 1
        _migrate.downgrade(old.engine, "0006")
        _migrate.upgrade(old.engine)
        before = _stored(old, "02_06")
        names, values, _ = read_bvh_motion(made["file"])
        t = _times(len(values))
        # the oracle: every rotation string of the file's Euler channels
        assert {n: before[n] for n in names if n.endswith("rotation")} == \
            {n: naive_smsr(values[:, i], t)[0] for i, n in enumerate(names) if n.endswith("rotation")}
        assert (before != new) == (kind == "turned")
        assert old.angle_reference("02_06") is None
        assert old.show("02_06")["angles"]["reference"].startswith("not stored")
        vid = old.add_variant("02_06", variant, "mom", None, {}, {})
        assert old.angle_reference(vid) is None
        in_file = _stored(old, vid)
        changed = [n for n in constrained if in_file[n] != before[n]]
        assert bool(changed) == (kind == "turned")
        query = " and ".join(f'{n} = "{new[n]}"' for n in constrained)
        assert (vid in {h.id for h in old.search(query)}) == (kind == "cmu")
        old.analyze()
        assert old.angle_reference("02_06").joints == lib.angle_reference("02_06").joints
        assert old.show(vid)["angles"]["reference_of"]["name"] == "02_06"
        after = _stored(old, vid)
        assert _stored(old, "02_06") == new
        assert {n: after[n] for n in constrained} == {n: new[n] for n in constrained}
        assert {old.resolve("02_06"), vid} <= {h.id for h in old.search(query)}
    shutil.rmtree(tmp_path / "old")
