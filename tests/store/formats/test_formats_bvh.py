"""BVH reader/writer on every real BVH in tests/data, its quirk files, and broken copies."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis import MotionLibError, ParseError
from store import formats
from store.formats import bvh


def _header_counts(path: Path) -> tuple[int, int, float]:
    """Frames, channel count and frame time read with plain regexes (an independent reading)."""
    text = path.read_text()
    frames = int(re.search(r"Frames:\s*(\d+)", text).group(1))
    frame_time = float(re.search(r"Frame Time:\s*(\S+)", text).group(1))
    channels = sum(int(n) for n in re.findall(r"CHANNELS\s+(\d+)", text))
    return frames, channels, frame_time


def _lines(path: Path) -> list[str]:
    return path.read_text().split("\n")


def _line_of(lines: list[str], pattern: str, start: int = 0) -> int:
    """0-based index of the first line at or after ``start`` matching ``pattern``."""
    return next(i for i in range(start, len(lines)) if re.search(pattern, lines[i]))


def _write(tmp_path: Path, lines: list[str], name: str = "broken.bvh") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines))
    return p


def _parse_error(path: Path) -> ParseError:
    with pytest.raises(ParseError) as info:
        bvh.load(path)
    assert info.value.path == str(path)
    return info.value


def test_every_bvh_loads(all_bvh_files):
    for path in all_bvh_files:
        m = bvh.load(path)
        frames, channels, frame_time = _header_counts(path)
        assert m.values.shape == (frames, channels), path.name
        assert m.name == path.stem and m.format == "bvh" and m.source == str(path)
        assert m.meta["frame_time"] == frame_time
        # a printed frame time that rounds 1/n (CMU .0083333) means n fps exactly
        assert m.fps == pytest.approx(1.0 / frame_time, rel=1e-4)
        assert m.fps == round(m.fps), path.name
        np.testing.assert_allclose(m.times, np.arange(frames) / m.fps)
        assert m.skeleton is not None and m.channels == m.skeleton.channels()


def test_values_match_pybvh(all_bvh_files):
    """pybvh (radians, root positions split off) is an independent reading of the same numbers."""
    pybvh = pytest.importorskip("pybvh")
    warnings.simplefilter("ignore")
    for path in all_bvh_files:
        ours = bvh.load(path)
        theirs = pybvh.read_bvh_file(path)
        rot = np.array([c.kind == "rotation" for c in ours.channels])
        angles = ours.values[:, rot].reshape(ours.n_frames, -1, 3)
        np.testing.assert_allclose(angles, np.degrees(theirs.joint_angles), atol=1e-9, err_msg=path.name)
        root = ours.skeleton.root
        pos = [ours.channel_index(f"{root.name}.{a}position") for a in "XYZ"]
        np.testing.assert_allclose(ours.values[:, pos], theirs.root_pos, atol=1e-12, err_msg=path.name)


def test_cmu_files_follow_the_documented_layout(cmu_bvh_files):
    for path in cmu_bvh_files:
        m = bvh.load(path)
        sk = m.skeleton
        assert len(sk.joints) == 31
        assert sk.root.channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
        assert all(j.channels == ("Zrotation", "Yrotation", "Xrotation") for j in sk.joints[1:])
        assert sum(j.end_site is not None for j in sk.joints) == 7
        assert m.meta["frame_time"] == 0.0083333  # written ".0083333"


# --------------------------------------------------------------------------- quirk files

def test_bvhio_zxy_two_frames(data_dir):
    m = bvh.load(data_dir / "bvh-quirks" / "bvhio_example.bvh")
    assert m.n_frames == 2
    assert {j.rotation_order for j in m.skeleton.joints} == {"ZXY"}
    np.testing.assert_allclose(m.values[:, :3], [[8.03, 35.01, 88.36], [7.81, 35.10, 86.47]])


def test_pybvh_mixed_orders(data_dir):
    m = bvh.load(data_dir / "bvh-quirks" / "pybvh_mixed_orders.bvh")
    orders = {j.rotation_order for j in m.skeleton.joints}
    assert {"XZY", "YZX", "ZYX", "XYZ"} <= orders


def test_pybvh_rotation_first_root(data_dir):
    m = bvh.load(data_dir / "bvh-quirks" / "pybvh_rotation_first_root.bvh")
    assert m.skeleton.root.channels[:3] == ("Zrotation", "Xrotation", "Yrotation")
    # columns stay in file order: the first three numbers of each frame are the root's Z, X, Y rotation
    np.testing.assert_array_equal(m.column("Hips.Zrotation"), [5, 6, 7, 8])
    np.testing.assert_array_equal(m.column("Hips.Xposition"), [10, 11, 12, 13])
    np.testing.assert_array_equal(m.column("Hips.Zposition"), [-20, -19, -18, -17])


def test_bvhtoolbox_scientific_notation_and_tab_frames(data_dir):
    path = data_dir / "bvh-quirks" / "bvhtoolbox_walk01_scientific.bvh"
    assert "Frames:\t101" in path.read_text()
    m = bvh.load(path)
    lines = _lines(path)
    first = _line_of(lines, r"^Frame Time") + 1
    row = next(i for i in range(first, len(lines)) if "e-0" in lines[i])
    tokens = lines[row].split()
    col = next(k for k, t in enumerate(tokens) if "e-0" in t)
    assert m.values[row - first, col] == float(tokens[col])
    assert abs(m.values[row - first, col]) < 1e-3


def test_mixamo_colon_names(data_dir):
    m = bvh.load(data_dir / "bvh-quirks" / "bvhtoolbox_mixamo_colons.bvh")
    assert len(m.skeleton.joints) == 55
    assert m.skeleton.root.name == "mixamorig:Hips"
    assert m.channel_names[0] == "mixamorig:Hips.Xposition"
    assert m.column("mixamorig:Spine.Zrotation").shape == (69,)


@pytest.mark.parametrize("name, x0, child1", [("fairmotion_sinusoidal.bvh", -3.0, 5.0),
                                              ("fairmotion_sinusoidal_2.bvh", -4.0, 2.0)])
def test_fairmotion_triangle_wave_known_by_construction(data_dir, name, x0, child1):
    m = bvh.load(data_dir / "bvh-quirks" / name)
    assert m.skeleton.names == ("base", "child1", "child2", "child3")
    assert all(j.end_site is None for j in m.skeleton.joints)
    np.testing.assert_array_equal(m.skeleton.joints[1].offset, [0.0, child1, 0.0])
    k = np.arange(120)
    wave = -90.0 + (45.0 - np.abs(k % 90 - 45.0))  # -90 -> -45 -> -90 -> ...
    expected = np.zeros((120, 15))
    expected[:, :3] = [x0, 6.0, 5.0]
    expected[:, m.channel_index("child2.Xrotation")] = wave
    np.testing.assert_array_equal(m.values, expected)
    assert m.fps == pytest.approx(60.0)


def test_pymo_xyz_end_joints(data_dir):
    m = bvh.load(data_dir / "bvh-quirks" / "pymo_walk_xyz.bvh")
    assert m.n_frames == 1064
    assert {j.rotation_order for j in m.skeleton.joints} == {"XYZ"}
    end_joints = [j for j in m.skeleton.joints if j.name.endswith("_End")]
    assert end_joints and all(j.end_site is not None for j in end_joints)


# --------------------------------------------------------------------------- T-pose rule

def test_leading_tpose_rule_on_every_file(all_bvh_files):
    for path in all_bvh_files:
        m = bvh.load(path)
        expected = 1 if "cmu" in path.parts else 0
        assert formats.leading_tpose_frames(m) == expected, path.name


def test_skip_frames_auto(data_dir):
    path = data_dir / "cmu" / "bvh" / "02" / "02_03.bvh"
    full = bvh.load(path)
    m = bvh.load(path, skip_frames="auto")
    assert m.first_frame == 1 and m.n_frames == full.n_frames - 1
    np.testing.assert_array_equal(m.values, full.values[1:])
    assert m.times[0] == 0.0
    quirk = bvh.load(data_dir / "bvh-quirks" / "fairmotion_sinusoidal.bvh", skip_frames="auto")
    assert quirk.first_frame == 0 and quirk.n_frames == 120


# --------------------------------------------------------------------------- format variants

def test_crlf_tabs_to_spaces_and_brace_on_joint_line_parse_the_same(data_dir, tmp_path):
    path = data_dir / "cmu" / "bvh" / "02" / "02_03.bvh"
    ref = bvh.load(path)
    text = path.read_text()
    crlf = tmp_path / "crlf.bvh"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    spaces = _write(tmp_path, [line.replace("\t", "  ") for line in text.split("\n")], "spaces.bvh")
    inline = tmp_path / "inline.bvh"
    inline.write_text(re.sub(r"(JOINT \S+)\n\s*\{", r"\1 {", text))
    for variant in (crlf, spaces, inline):
        m = bvh.load(variant)
        np.testing.assert_array_equal(m.values, ref.values)
        assert m.skeleton.names == ref.skeleton.names
        assert [j.offset.tolist() for j in m.skeleton.joints] == [j.offset.tolist() for j in ref.skeleton.joints]


def test_one_frame_and_frame_time_forms(data_dir, tmp_path):
    lines = _lines(data_dir / "cmu" / "bvh" / "02" / "02_03.bvh")
    at = _line_of(lines, r"^Frames:")
    one = lines[:at] + ["Frames: 1", "Frame Time: 0.0083333", lines[at + 2]]
    m = bvh.load(_write(tmp_path, one, "one.bvh"))
    assert m.n_frames == 1 and m.fps == 120.0
    long_time = lines[:at] + ["Frames:\t1", "Frame Time:\t8.333333333333333e-03", lines[at + 2]]
    assert bvh.load(_write(tmp_path, long_time, "sci.bvh")).fps == pytest.approx(120.0)
    # a frame time that is not a rounded 1/n keeps its own rate
    odd = lines[:at] + ["Frames: 1", "Frame Time: 0.0123", lines[at + 2]]
    assert bvh.load(_write(tmp_path, odd, "odd.bvh")).fps == pytest.approx(1 / 0.0123)


def test_six_channel_joint_below_root(data_dir, tmp_path):
    """Give Spine (not the root) position channels in front of its rotations."""
    src = data_dir / "bvh-quirks" / "pybvh_rotation_first_root.bvh"
    lines = _lines(src)
    spine = _line_of(lines, r"JOINT Spine")
    ch = _line_of(lines, r"CHANNELS", spine)
    lines[ch] = lines[ch].replace("CHANNELS 3", "CHANNELS 6 Xposition Yposition Zposition")
    first = _line_of(lines, r"^Frame Time") + 1
    for i in range(first, len(lines)):
        if lines[i].strip():
            t = lines[i].split()
            lines[i] = " ".join(t[:6] + ["0.5", "-1.5", str(i)] + t[6:])
    m = bvh.load(_write(tmp_path, lines, "six.bvh"))
    assert m.skeleton.joints[1].channels[:3] == ("Xposition", "Yposition", "Zposition")
    np.testing.assert_array_equal(m.column("Spine.Zposition"), np.arange(first, first + 4))
    np.testing.assert_array_equal(m.column("Spine.Zrotation"), bvh.load(src).column("Spine.Zrotation"))


def test_loads_matches_load(data_dir):
    path = data_dir / "bvh-quirks" / "bvhio_example.bvh"
    m = bvh.loads(path.read_text(), str(path))
    np.testing.assert_array_equal(m.values, bvh.load(path).values)
    assert m.name == "bvhio_example"


# --------------------------------------------------------------------------- malformed copies

@pytest.fixture()
def cmu_lines(data_dir) -> list[str]:
    return _lines(data_dir / "cmu" / "bvh" / "02" / "02_03.bvh")


def test_truncated_mid_frame(cmu_lines, tmp_path):
    last = _line_of(cmu_lines, r"^Frame Time") + 100
    cut = cmu_lines[:last] + [cmu_lines[last][: len(cmu_lines[last]) // 2]]
    e = _parse_error(_write(tmp_path, cut))
    assert e.line == last + 1 and "truncated mid-frame" in e.detail and "expected 96 values" in e.detail


def test_truncated_at_a_line_end(cmu_lines, tmp_path):
    frames_at = _line_of(cmu_lines, r"^Frames:")
    e = _parse_error(_write(tmp_path, cmu_lines[: frames_at + 2 + 50]))
    assert e.line == frames_at + 1 and "only 50 frame lines" in e.detail


def test_wrong_value_count_in_a_middle_line(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"^Frame Time") + 30
    cmu_lines[row] = " ".join(cmu_lines[row].split()[:-1])
    cmu_lines[row + 1] = cmu_lines[row + 1] + " 1.0"  # the total still adds up
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == row + 1 and "found 95" in e.detail


def test_corrupt_number(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"^Frame Time") + 77
    tokens = cmu_lines[row].split()
    tokens[40] = "1.2.3"
    cmu_lines[row] = " ".join(tokens)
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == row + 1 and "'1.2.3'" in e.detail


def test_non_finite_number(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"^Frame Time") + 5
    cmu_lines[row] = cmu_lines[row].replace(" ", " nan ", 1)
    cmu_lines[row] = " ".join(cmu_lines[row].split()[:96])
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == row + 1 and "finite" in e.detail


def test_crlf_keeps_line_numbers(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"^Frame Time") + 12
    cmu_lines[row] = cmu_lines[row].replace("0", "x", 1)
    p = tmp_path / "crlf.bvh"
    p.write_bytes("\r\n".join(cmu_lines).encode())
    assert _parse_error(p).line == row + 1


def test_dropped_opening_brace(cmu_lines, tmp_path):
    joint = _line_of(cmu_lines, r"JOINT LeftUpLeg")
    del cmu_lines[joint + 1]
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == joint + 2 and "expected '{' after JOINT LeftUpLeg" in e.detail


def test_dropped_closing_brace(cmu_lines, tmp_path):
    motion = _line_of(cmu_lines, r"^MOTION")
    close = max(i for i in range(motion) if cmu_lines[i].strip() == "}" and i < motion - 1)
    del cmu_lines[close]
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == motion  # MOTION moved up one line: the block is still open there
    assert "unbalanced braces" in e.detail and "ROOT Hips" in e.detail


def test_extra_closing_brace(cmu_lines, tmp_path):
    motion = _line_of(cmu_lines, r"^MOTION")
    cmu_lines.insert(motion, "}")
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == motion + 1 and "without a matching" in e.detail


def test_duplicate_joint_name(cmu_lines, tmp_path):
    first = _line_of(cmu_lines, r"JOINT LeftLeg")
    second = _line_of(cmu_lines, r"JOINT RightLeg")
    cmu_lines[second] = cmu_lines[second].replace("RightLeg", "LeftLeg")
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == second + 1 and f"first declared at line {first + 1}" in e.detail


def test_unknown_channel_name(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"CHANNELS 3", _line_of(cmu_lines, r"JOINT LeftFoot"))
    cmu_lines[row] = cmu_lines[row].replace("Yrotation", "Yrotaton")
    e = _parse_error(_write(tmp_path, cmu_lines))
    assert e.line == row + 1 and "unknown channel name 'Yrotaton'" in e.detail


def test_zero_and_too_many_frames(cmu_lines, tmp_path):
    at = _line_of(cmu_lines, r"^Frames:")
    zero = list(cmu_lines)
    zero[at] = "Frames: 0"
    e = _parse_error(_write(tmp_path, zero, "zero.bvh"))
    assert e.line == at + 1 and "at least 1 frame" in e.detail
    more = list(cmu_lines)
    n = int(more[at].split()[1])
    more[at] = f"Frames: {n + 3}"
    e = _parse_error(_write(tmp_path, more, "more.bvh"))
    assert e.line == at + 1 and f"declares {n + 3} frames but only {n}" in e.detail
    fewer = list(cmu_lines)
    fewer[at] = f"Frames: {n - 1}"
    e = _parse_error(_write(tmp_path, fewer, "fewer.bvh"))
    assert e.line == at + 2 + n and "more frame lines" in e.detail


def test_non_utf8_byte(cmu_lines, tmp_path):
    row = _line_of(cmu_lines, r"JOINT Spine1")
    data = "\n".join(cmu_lines).encode()
    start = data.index(b"JOINT Spine1")
    p = tmp_path / "latin1.bvh"
    p.write_bytes(data[:start + 6] + b"\xe9" + data[start + 6:])
    e = _parse_error(p)
    assert e.line == row + 1 and "not UTF-8" in e.detail and "0xe9" in e.detail


def test_bad_offset_and_missing_motion(cmu_lines, tmp_path):
    off = _line_of(cmu_lines, r"OFFSET", _line_of(cmu_lines, r"JOINT Neck"))
    bad = list(cmu_lines)
    bad[off] = bad[off].replace("OFFSET", "OFFSET abc", 1)
    e = _parse_error(_write(tmp_path, bad, "offset.bvh"))
    assert e.line == off + 1 and "expected a number (OFFSET of Neck)" in e.detail
    motion = _line_of(cmu_lines, r"^MOTION")
    e = _parse_error(_write(tmp_path, cmu_lines[:motion], "nomotion.bvh"))
    assert "no MOTION section" in e.detail


def test_missing_file_is_a_parse_error(tmp_path):
    with pytest.raises(ParseError, match="cannot read file"):
        bvh.load(tmp_path / "nope.bvh")


# --------------------------------------------------------------------------- writer

def test_round_trip_every_file(all_bvh_files, tmp_path):
    for path in all_bvh_files:
        m = bvh.load(path)
        out = tmp_path / path.name
        bvh.save(m, out, precision=6)
        back = bvh.load(out)
        assert back.skeleton.names == m.skeleton.names, path.name
        for a, b in zip(m.skeleton.joints, back.skeleton.joints):
            assert a.channels == b.channels and a.parent == b.parent
            np.testing.assert_allclose(b.offset, a.offset, atol=5e-7)
            assert (a.end_site is None) == (b.end_site is None)
            if a.end_site is not None:
                np.testing.assert_allclose(b.end_site, a.end_site, atol=5e-7)
        np.testing.assert_allclose(back.values, m.values, rtol=0, atol=5e-7 + 1e-12)
        assert back.meta["frame_time"] == m.meta["frame_time"]


def test_save_precision_and_no_skeleton(data_dir, tmp_path):
    m = bvh.load(data_dir / "bvh-quirks" / "bvhtoolbox_walk01_scientific.bvh")
    out = tmp_path / "p2.bvh"
    bvh.save(m, out, precision=2)
    np.testing.assert_allclose(bvh.load(out).values, m.values, atol=0.005 + 1e-12)
    table = formats.load(data_dir / "opensim" / "inverse_kin.mot")
    with pytest.raises(MotionLibError, match="BVH needs a skeleton"):
        bvh.save(table, tmp_path / "x.bvh")


# --------------------------------------------------------------------------- fast path vs construction

_NUMBER_FORMS = (lambda v: repr(v), lambda v: f"{v:.6e}", lambda v: f"{v:E}",
                 lambda v: f"{v:.5f}".replace("0.", ".", 1) if 0 <= v < 1 else f"{v:.5f}")
_SEPARATORS = (" ", "\t", "  ", " \t ")


@settings(max_examples=40, deadline=None)
@given(values=st.lists(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=9, max_size=9),
                       min_size=1, max_size=30),
       form=st.sampled_from(range(len(_NUMBER_FORMS))), sep=st.sampled_from(_SEPARATORS),
       newline=st.sampled_from(["\n", "\r\n"]), trailing=st.booleans())
def test_motion_block_parses_whatever_the_spacing(values, form, sep, newline, trailing):
    """The vectorised MOTION parse returns the numbers each line was printed from."""
    fmt = _NUMBER_FORMS[form]
    header = ["HIERARCHY", "ROOT a", "{", "OFFSET 0 0 0",
              "CHANNELS 6 Zrotation Xposition Yrotation Yposition Zposition Xrotation",
              "JOINT b:c", "{", "OFFSET 1 0 0", "CHANNELS 3 Xrotation Zrotation Yrotation", "}", "}",
              "MOTION", f"Frames: {len(values)}", "Frame Time: .04"]
    rows = [sep.join(fmt(v) for v in row) + (sep if trailing else "") for row in values]
    m = bvh.loads(newline.join(header + rows) + newline, "gen.bvh")
    expected = np.array([[float(fmt(v)) for v in row] for row in values])
    np.testing.assert_array_equal(m.values, expected)
    assert m.channel_names[1] == "a.Xposition" and m.channel_names[6] == "b:c.Xrotation"


def test_fast_and_general_paths_agree(all_bvh_files):
    """Every real file takes the compiled fast path, and it equals the general parse."""
    from store.formats.bvh import _fast_values, _general_values

    for path in all_bvh_files:
        raw = path.read_bytes()
        m = bvh.load(path)
        start = raw.index(b"\n", raw.index(b"Frame Time")) + 1
        general = _general_values(raw[start:], m.n_channels, m.n_frames, str(path), 0, 0, 0)
        fast = _fast_values(raw[start:], m.n_channels, m.n_frames)
        assert fast is not None, path.name
        np.testing.assert_array_equal(fast, general)
        np.testing.assert_array_equal(m.values, general)


def test_fast_path_is_exact_or_declines():
    """Random numbers in the forms BVH writers use parse bit-for-bit as float() does."""
    from store.formats.bvh import _fast_values

    rng = np.random.default_rng(7)
    x = rng.normal(scale=10.0 ** rng.integers(-8, 6, 6000), size=6000)
    forms = ["%.4f", "%.6f", "%.9f", "%.5e", "%.8E", "%.3g", "%.15g", "%r"]
    tokens = [(f % v) if f != "%r" else repr(float(v)) for f, v in zip(forms * 750, x)]
    accepted = dict.fromkeys(forms, 0)
    for k, tok in enumerate(tokens):
        fast = _fast_values(tok.encode(), 1, 1)
        if fast is not None:
            accepted[forms[k % 8]] += 1
            assert fast[0, 0] == float(tok), tok  # bit for bit
    # up to 15 significant digits within 1e±22 the fast path never declines
    assert all(accepted[f] == 750 for f in forms[:6])
    assert accepted["%.15g"] > 600 and accepted["%r"] > 200  # the rest go to the general path
    assert _fast_values(b"1 2\n3 nan\n", 2, 2) is None and _fast_values(b"1 2\n3\n", 2, 2) is None
    assert _fast_values(b"1 2\n3 4\n", 2, 3) is None and _fast_values(b"1 1e-30\n", 2, 1) is None
    # mantissa limits: digits are counted, 16-18 compared with 2**53, more declined
    # (19+ digits would overflow int64)
    assert _fast_values(b"9007199254740992", 1, 1)[0, 0] == 2.0**53
    assert _fast_values(b"-900719925474099.2", 1, 1)[0, 0] == float("-900719925474099.2")
    for tok in (b"9007199254740993", b"99999999999999999.9", b"123456789012345678901",
                b"18446744073709551617", b"0.0000000000000000001"):
        assert _fast_values(tok, 1, 1) is None, tok


def _skeleton_tuple(sk):
    return [(j.name, j.parent, j.offset.tolist(), j.channels,
             None if j.end_site is None else j.end_site.tolist()) for j in sk.joints]


def test_fast_hierarchy_equals_the_checking_parser_or_declines(all_bvh_files, cmu_lines):
    """The one-pass hierarchy reader gives the checking parser's skeleton on every
    real file, and declines (None) every malformed variant, so that the checking
    parser names the error."""
    from store.formats.bvh import _fast_hierarchy, _parse_hierarchy, _Tokens

    def head(text: str) -> str:
        return text[: text.index("MOTION")]

    for path in all_bvh_files:
        text = head(path.read_text(encoding="utf-8-sig"))
        fast = _fast_hierarchy(text)
        assert fast is not None, path.name
        assert _skeleton_tuple(fast) == _skeleton_tuple(_parse_hierarchy(_Tokens(text, str(path), 1)))
    good = head("\n".join(cmu_lines))
    assert _fast_hierarchy(good) is not None
    broken = {
        "dropped brace": good.replace("{", "", 3),
        "extra brace": good + "}\n",
        "duplicate name": good.replace("JOINT RightLeg", "JOINT LeftLeg"),
        "unknown channel": good.replace("Yrotation", "Yrotaton", 1),
        "count too big": good.replace("CHANNELS 3", "CHANNELS 4", 1),
        "nan offset": good.replace("OFFSET", "OFFSET nan", 1),
        "second end site": good.replace("End Site", "End Site {\nOFFSET 0 0 0\n}\nEnd Site", 1),
        "second root": good + "ROOT X\n{\nOFFSET 0 0 0\n}\n",
        "no hierarchy": good.replace("HIERARCHY", "HIERARCHIE"),
        "cut short": good[: len(good) // 2],
    }
    for label, text in broken.items():
        assert _fast_hierarchy(text) is None, label


def test_fast_hierarchy_never_accepts_what_the_checking_parser_rejects(cmu_lines):
    """Random token edits of a CMU hierarchy: whenever the one-pass reader returns a
    skeleton, the checking parser returns the same one (never an error)."""
    import random

    from analysis import MotionLibError
    from store.formats.bvh import _fast_hierarchy, _parse_hierarchy, _Tokens

    text = "\n".join(cmu_lines)
    tokens = text[: text.index("MOTION")].replace("{", " { ").replace("}", " } ").split()
    vocab = ["{", "}", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "3", "6", "0", "7", "-1",
             "Xrotation", "Zposition", "ROOT", "nan", "1e400", "x", "Hips"]
    rng = random.Random(5)
    accepted = 0
    for _ in range(1500):
        t = list(tokens)
        for _ in range(rng.randint(1, 3)):
            op, i = rng.random(), rng.randrange(len(t))
            if op < 0.3:
                del t[i]
            elif op < 0.6:
                t.insert(i, rng.choice(vocab))
            elif op < 0.8:
                t[i] = rng.choice(vocab)
            else:
                j = rng.randrange(len(t))
                t[i], t[j] = t[j], t[i]
        mutated = " ".join(t)
        fast = _fast_hierarchy(mutated)
        if fast is None:
            continue
        accepted += 1
        try:
            slow = _parse_hierarchy(_Tokens(mutated, "mutant", 1))
        except (ParseError, MotionLibError) as e:
            pytest.fail(f"the one-pass reader accepted a hierarchy the parser rejects: {e}")
        assert _skeleton_tuple(fast) == _skeleton_tuple(slow)
    assert accepted > 10  # some edits stay valid (a swapped offset, a changed number)


#: 3ds Max Character Studio Biped names for CMU's joints (Biped's BVH export keeps the
#: spaces: ``JOINT Bip01 L Thigh``); an inner tab and a brace on the line are kept too
_BIPED = {"Hips": "Bip01 Pelvis", "LowerBack": "Bip01 Spine", "Spine": "Bip01 Spine1",
          "Spine1": "Bip01 Spine2", "Neck": "Bip01 Neck", "Neck1": "Bip01\tNeck1", "Head": "Bip01 Head"}
for _s, _w in (("Left", "L"), ("Right", "R")):
    _BIPED.update({f"{_s}{k}": f"Bip01 {_w} {v}" for k, v in (
        ("UpLeg", "Thigh"), ("Leg", "Calf"), ("Foot", "Foot"), ("ToeBase", "Toe0"),
        ("Shoulder", "Clavicle"), ("Arm", "UpperArm"), ("ForeArm", "Forearm"), ("Hand", "Hand"),
        ("FingerBase", "Finger1"), ("HandIndex1", "Finger11"))})
    _BIPED[f"{_w}HipJoint"] = f"Bip01 {_w} Hip Socket"
    _BIPED[f"{_w}Thumb"] = f"Bip01 {_w} Finger0"


def test_joint_names_with_spaces_are_kept_and_round_trip(data_dir, tmp_path):
    """A Biped-named copy of a real CMU file: every name is the rest of its JOINT line.

    The names are checked against the renaming written here, the values and offsets
    against the original file and against pybvh, which reads the same numbers but keeps
    only a name's first word (every Biped joint is 'Bip01' there)."""
    from store.formats.bvh import _fast_hierarchy, _parse_hierarchy, _Tokens

    src = data_dir / "cmu" / "bvh" / "02" / "02_03.bvh"
    ref = bvh.load(src)
    assert set(_BIPED) == set(ref.skeleton.names)
    lines = []
    for i, line in enumerate(src.read_text().split("\n")):
        m = re.match(r"(\s*)(ROOT|JOINT) (\S+)$", line)
        if m:  # every other joint line with its brace, and a trailing space on some
            line = f"{m[1]}{m[2]} {_BIPED[m[3]]}" + (" {" if i % 2 else "   ")
        lines.append(line)
    text = "\n".join(lines)
    text = re.sub(r"( \{)\n\s*\{\n", r"\1\n", text)  # drop the brace line after an inline brace
    assert 5 < len(re.findall(r"JOINT Bip01 [^\n]* \{\n", text)) < len(_BIPED) - 5
    path = tmp_path / "biped.bvh"
    path.write_text(text)
    m = bvh.load(path)
    assert m.skeleton.names == tuple(_BIPED[n] for n in ref.skeleton.names)
    assert [c.name for c in m.channels] == [f"{_BIPED[c.joint]}.{c.keyword}" for c in ref.channels]
    np.testing.assert_array_equal(m.values, ref.values)
    for a, b in zip(m.skeleton.joints, ref.skeleton.joints):
        assert (a.parent, a.channels, a.offset.tolist()) == (b.parent, b.channels, b.offset.tolist())
    # both hierarchy readers agree (the one-pass reader does not decline such names)
    head = text[: text.index("MOTION")]
    fast = _fast_hierarchy(head)
    assert fast is not None
    assert _skeleton_tuple(fast) == _skeleton_tuple(_parse_hierarchy(_Tokens(head, str(path), 1)))
    # pybvh: the same numbers, joint by joint
    pybvh = pytest.importorskip("pybvh")
    warnings.simplefilter("ignore")
    theirs = pybvh.read_bvh_file(path)
    rot = np.array([c.kind == "rotation" for c in m.channels])
    np.testing.assert_allclose(m.values[:, rot].reshape(m.n_frames, -1, 3), np.degrees(theirs.joint_angles),
                               atol=1e-9)
    # the writer keeps the names (single spaces and the tab) and the reader reads them back
    out = tmp_path / "again.bvh"
    bvh.save(m, out)
    assert "\tJOINT Bip01 L Thigh\n" in out.read_text()
    back = bvh.load(out)
    assert back.skeleton.names == m.skeleton.names
    np.testing.assert_allclose(back.values, m.values, atol=5e-7)
    # a name BVH cannot hold is refused by the writer, naming the joint
    from retarget import Joint, Skeleton

    for bad in ("Bip01 L Thigh ", "L {Thigh}", "Bip01 OFFSET"):
        joints = list(m.skeleton.joints)
        joints[1] = Joint(bad, joints[1].parent, joints[1].offset, joints[1].channels, joints[1].end_site)
        odd = type(m)(m.name, Skeleton(tuple(joints)).channels(), m.values, m.times, m.fps,
                      skeleton=Skeleton(tuple(joints)))
        with pytest.raises(MotionLibError, match=re.escape(repr(bad))):
            bvh.dumps(odd)


def test_every_test_file_tokenises_as_before(all_bvh_files):
    """No real file here has a spaced name: names read the rest of the line, and every
    file's hierarchy tokens are still the plain whitespace split's."""
    from store.formats.bvh import _hierarchy_tokens

    for path in all_bvh_files:
        text = path.read_text(encoding="utf-8-sig")
        head = text[: text.index("MOTION")]
        assert _hierarchy_tokens(head) == head.replace("{", " { ").replace("}", " } ").split(), path.name


def test_a_name_that_swallowed_a_lost_brace_is_still_an_error(cmu_lines, tmp_path):
    """``JOINT A OFFSET ...`` on one line is a missing brace, not a joint named 'A OFFSET ...'."""
    text = "\n".join(cmu_lines)
    one_line = re.sub(r"JOINT LeftUpLeg\n\s*\{\n\s*OFFSET", "JOINT LeftUpLeg OFFSET", text)
    assert one_line != text
    e = _parse_error(_write(tmp_path, one_line.split("\n")))
    assert "expected '{' after JOINT LeftUpLeg, found 'OFFSET'" in e.detail


def test_one_skeleton_per_hierarchy_text_equal_to_a_fresh_parse(all_bvh_files, tmp_path):
    """Files with the same HIERARCHY text share one (read-only) skeleton object, equal
    joint by joint to what the checking parser reads from that file; another text gets
    its own."""
    from store.formats.bvh import _parse_hierarchy, _Tokens

    seen = {}
    for path in all_bvh_files:
        raw = path.read_bytes()
        head = raw[: raw.index(b"MOTION")].decode("utf-8")
        m = bvh.load(path)
        again = bvh.load(path)
        assert again.skeleton is m.skeleton
        fresh = _parse_hierarchy(_Tokens(head, str(path), 1))
        assert [(j.name, j.parent, j.channels) for j in m.skeleton.joints] == \
            [(j.name, j.parent, j.channels) for j in fresh.joints], path
        for j, f in zip(m.skeleton.joints, fresh.joints):
            assert j.offset.tobytes() == f.offset.tobytes() and not j.offset.flags.writeable
            assert (j.end_site is None) == (f.end_site is None)
            if j.end_site is not None:
                assert j.end_site.tobytes() == f.end_site.tobytes()
        if head in seen:
            assert seen[head] is m.skeleton
        seen[head] = m.skeleton
    assert len({id(s) for s in seen.values()}) == len(seen)
    assert len(seen) < len(all_bvh_files)  # the CMU takes of a subject share a hierarchy
    # a copy with one offset changed is another skeleton
    cmu = next(p for p in all_bvh_files if p.name == "02_01.bvh")
    text = cmu.read_text()
    changed = re.sub(r"OFFSET (\S+)", lambda mt: "OFFSET 0.5", text, count=2)
    (tmp_path / "other.bvh").write_text(changed)
    other = bvh.load(tmp_path / "other.bvh")
    assert other.skeleton is not bvh.load(cmu).skeleton
    assert other.skeleton.joints[1].offset[0] == 0.5
