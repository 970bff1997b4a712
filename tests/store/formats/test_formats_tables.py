"""Skeleton-less formats (OpenSim .mot/.sto, CSV/Parquet), marker files and the dispatcher."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from analysis import MotionLibError, ParseError
from store import formats
from store.formats import c3d, opensim, table


@pytest.fixture(scope="module")
def mot_path() -> Path:
    from conftest import DATA_DIR

    return DATA_DIR / "opensim" / "inverse_kin.mot"


def _csv_rows(path: Path) -> tuple[list[str], np.ndarray]:
    """Labels and numbers of the comma-separated .mot, read independently of the reader."""
    lines = path.read_text().split("\n")
    end = next(i for i, line in enumerate(lines) if line.startswith("endheader"))
    labels = lines[end + 1].split(",")
    rows = [[float(x) for x in line.split(",")] for line in lines[end + 2:] if line.strip()]
    return labels, np.array(rows)


def test_opensim_comma_file(mot_path):
    m = opensim.load(mot_path)
    labels, rows = _csv_rows(mot_path)
    assert m.skeleton is None and m.format == "mot" and m.unit_m == 1.0
    assert m.channel_names == tuple(labels[1:]) and m.n_frames == len(rows) == 88
    np.testing.assert_array_equal(m.values, rows[:, 1:])
    np.testing.assert_allclose(m.times, rows[:, 0] - 1.56)
    assert m.meta["time_start"] == 1.56 and m.fps == 100.0
    assert m.meta["separator"] == "," and m.meta["rows_declared"] == 250
    positions = {c.name: (c.joint, c.axis) for c in m.channels if c.kind == "position"}
    assert positions == {"thorax_tx": ("thorax", "X"), "thorax_ty": ("thorax", "Y"), "thorax_tz": ("thorax", "Z"),
                         "box_transX": ("box", "X"), "box_transY": ("box", "Y"), "box_transZ": ("box", "Z")}
    elbow = m.channels[m.channel_index("elbow_flexion")]
    assert elbow.kind == "rotation" and elbow.axis == ""


def test_opensim_tab_separated_radians_variant(mot_path, tmp_path):
    """OpenSim's own layout: tabs, inDegrees=no (rotations in radians, translations in metres)."""
    ref = opensim.load(mot_path)
    labels, rows = _csv_rows(mot_path)
    rot = np.array([True] + [c.kind == "rotation" for c in ref.channels])
    rot[0] = False
    rad = rows.copy()
    rad[:, rot] = np.radians(rad[:, rot])
    text = ["inverse_kin", "version=1", f"nRows={len(rows)}", f"nColumns={len(labels)}", "inDegrees=no",
            "endheader", "\t".join(labels)] + ["\t".join(repr(float(v)) for v in r) for r in rad]
    p = tmp_path / "ik.sto"
    p.write_text("\n".join(text) + "\n")
    m = formats.load(p)
    np.testing.assert_allclose(m.values, ref.values, rtol=1e-12, atol=1e-12)
    assert m.meta["separator"] == "\t"


def test_opensim_malformed(mot_path, tmp_path):
    lines = mot_path.read_text().split("\n")
    end = next(i for i, line in enumerate(lines) if line.startswith("endheader"))
    row = end + 10

    def check(edit, line, text):
        new = list(lines)
        edit(new)
        p = tmp_path / "bad.mot"
        p.write_text("\n".join(new))
        with pytest.raises(ParseError) as info:
            opensim.load(p)
        assert info.value.line == line and text in info.value.detail, info.value

    check(lambda n: n.__setitem__(row, n[row] + ",1.0"), row + 1, "expected 26 columns")
    check(lambda n: n.__setitem__(row, ",".join(["1.65", "abc"] + n[row].split(",")[2:])),
          row + 1, "column 'thorax_tilt': expected a number, found 'abc'")
    check(lambda n: n.__setitem__(row, ",".join(["1.0"] + n[row].split(",")[1:])), row + 1, "increase strictly")
    check(lambda n: n.__setitem__(end, "end"), len(lines), "no 'endheader'")


def test_table_round_trips(data_dir, mot_path, tmp_path):
    skel = formats.load(data_dir / "bvh-quirks" / "bvhio_example.bvh")
    formats.save(skel, tmp_path / "a.csv")
    back = table.load(tmp_path / "a.csv")
    assert back.skeleton is None and back.format == "csv"
    assert back.channels == skel.channels  # Joint.Xrotation names give back joint, kind and axis
    np.testing.assert_array_equal(back.values, skel.values)
    assert back.fps == pytest.approx(skel.fps)

    mot = opensim.load(mot_path)
    formats.save(mot, tmp_path / "b.parquet")
    back = formats.load(tmp_path / "b.parquet")
    assert back.channels == mot.channels and back.fps == mot.fps and back.unit_m == 1.0
    np.testing.assert_array_equal(back.values, mot.values)
    np.testing.assert_array_equal(back.times, mot.times)

    formats.save(mot, tmp_path / "c.mot")
    again = opensim.load(tmp_path / "c.mot")
    np.testing.assert_allclose(again.values, mot.values, rtol=1e-11)
    assert again.meta["time_start"] == 1.56 and again.meta["separator"] == "\t"


def test_table_frame_column_and_errors(data_dir, tmp_path):
    p = tmp_path / "frames.csv"
    p.write_text("frame,knee,hip_tx\n10,1.5,0.1\n11,2.5,0.2\n12,3.5,0.3\n")
    with pytest.raises(ParseError, match="pass fps="):
        table.load(p)
    m = table.load(p, fps=50)
    np.testing.assert_allclose(m.times, [0, 0.02, 0.04])
    assert m.fps == 50 and m.channels[1].kind == "position"
    hole = tmp_path / "hole.csv"
    hole.write_text("time,knee\n0,1\n0.1,\n0.2,3\n")
    with pytest.raises(ParseError) as info:
        table.load(hole)
    assert info.value.line == 3 and "'knee' has an empty value" in info.value.detail
    text = tmp_path / "text.csv"
    text.write_text("time,knee\n0,a\n0.1,b\n")
    with pytest.raises(ParseError, match="column 'knee' is string"):
        table.load(text)
    with pytest.raises(ParseError, match="needs a 'time' column"):
        formats.load(data_dir / "cmu" / "trials.csv")


def test_c3d_files_are_refused_with_an_explanation(data_dir):
    files = sorted((data_dir / "c3d").glob("*.c3d"))
    assert len(files) == 5
    for path in files:
        data = c3d.read_markers(path)
        with pytest.raises(ParseError) as info:
            formats.load(path)
        msg = str(info.value)
        assert str(path) in msg and "marker trajectories only" in msg and "inverse kinematics" in msg
        assert f"{len(data.labels)} markers at {data.rate:g} Hz, {data.n_frames} frames" in msg
        assert data.positions.shape == (data.n_frames, len(data.labels), 3)
    opti = c3d.read_markers(data_dir / "c3d" / "walkingOptiTrack.c3d")
    assert opti.units == "mm" and opti.rate == 160.0 and len(opti.labels) == 12
    assert c3d.read_markers(data_dir / "c3d" / "sample_propulsion.c3d").rate == pytest.approx(69.9926, abs=1e-4)


def test_trc_is_refused_with_an_explanation(data_dir):
    path = data_dir / "opensim" / "markers.trc"
    data = c3d.read_markers(path)
    assert data.positions.shape == (93, 51, 3) and data.units == "mm" and data.labels[0] == "ASISl"
    with pytest.raises(ParseError, match="TRC files hold marker trajectories only"):
        formats.load(path)


def test_dispatcher(data_dir, tmp_path):
    assert {".bvh", ".amc", ".asf", ".mot", ".sto", ".csv", ".parquet", ".c3d"} <= set(formats.SUPPORTED_EXTENSIONS)
    with pytest.raises(MotionLibError, match=r"cannot read extension '\.fbx'") as info:
        formats.load(tmp_path / "x.fbx")
    assert not isinstance(info.value, ParseError)
    m = formats.load(data_dir / "bvh-quirks" / "bvhio_example.bvh")
    with pytest.raises(MotionLibError, match=r"cannot write extension '\.c3d'"):
        formats.save(m, tmp_path / "x.c3d")
    formats.save(m, tmp_path / "x.bvh")
    np.testing.assert_allclose(formats.load(tmp_path / "x.bvh").values, m.values, atol=5e-7)
    with pytest.raises(MotionLibError, match="skip_frames must be an integer or 'auto'"):
        formats.load(data_dir / "bvh-quirks" / "bvhio_example.bvh", skip_frames="first")
