"""The paper's figures on real CMU trajectories (Fig. 1 SMSR steps, Fig. 2 a variant)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from analysis import MotionLibError, NotFound, smsr_steps, structure_from_trajectory
from store.cli import main
from store.formats import bvh
from store.report import plot_structure, plot_variant, structure_figure, variant_figure

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def elbow(samples_dir):
    m = bvh.load(samples_dir / "02_06.bvh", skip_frames=1)
    col = [c.name for c in m.channels].index("LeftForeArm.Xrotation")
    return m.values[:, col], m.times


def test_fig1_panels_show_each_step(elbow, tmp_path):
    x, t = elbow
    fig = plot_structure(x, t, name="LeftForeArm.Xrotation", path=tmp_path / "f.png")
    steps = smsr_steps(x, t, name="LeftForeArm.Xrotation")
    axes = fig.axes
    assert len(axes) == 5
    assert axes[1].get_title(loc="left") == f"(b) landmarks ({len(steps.landmarks)})"
    assert axes[2].get_title(loc="left") == f"(c) segment boundary points ({len(steps.boundary_frames)})"
    assert axes[3].get_title(loc="left") == f"(d) symbol assignment: {steps.symbols}"
    assert axes[4].get_title(loc="left").endswith(structure_from_trajectory(x, t).string)
    # one symbol label per segment in (d) and (e)
    assert [tx.get_text() for tx in axes[3].texts] == list(steps.symbols)
    assert "".join(tx.get_text() for tx in axes[4].texts) == steps.structure.string
    # the boundary markers sit on the trajectory at the boundary frames
    _, ys = axes[4].lines[1].get_data()
    np.testing.assert_allclose(ys, x[steps.structure.boundary_frames])
    assert (tmp_path / "f.png").read_bytes()[:8] == PNG


def test_svg_and_bad_extension(elbow, tmp_path):
    x, t = elbow
    plot_structure(x, t, path=tmp_path / "f.svg")
    assert "<svg" in (tmp_path / "f.svg").read_text()[:2000]
    with pytest.raises(MotionLibError, match="figure format"):
        plot_structure(x, t, path=tmp_path / "f.gif")


def test_fig2_variant_keeps_the_string(elbow, tmp_path):
    from analysis import generalize_trajectory

    x, t = elbow
    st = structure_from_trajectory(x, t)
    beta = np.asarray(st.boundary_values) + np.r_[0.0, np.full(len(st.boundary_values) - 1, 8.0)]
    xv = generalize_trajectory(x, t, st, st.boundary_times, beta)
    sv = structure_from_trajectory(xv, t)
    fig = plot_variant(x, t, (st.boundary_times, st.boundary_values), (st.boundary_times, beta),
                       xv, t, original_string=st.string, variant_string=sv.string,
                       path=tmp_path / "v.png")
    ax = fig.axes[0]
    assert st.string in ax.get_title() and "same structure" in ax.get_title()
    styles = [ln.get_linestyle() for ln in ax.lines]
    assert styles[:2] == ["-", "--"]  # original solid, variant dashed
    np.testing.assert_allclose(ax.lines[3].get_data()[1], beta)  # new boundary points
    assert ax.lines[3].get_markerfacecolor() == "white"  # empty circles, as in the paper
    assert (tmp_path / "v.png").read_bytes()[:8] == PNG


def test_library_figures(cmu_lib, tmp_path):
    info = structure_figure(cmu_lib, "02_06", "LeftForeArm.Xrotation", tmp_path / "a.png")
    s = cmu_lib.structure("02_06")["LeftForeArm.Xrotation"].string
    assert s in info["title"]
    v = variant_figure(cmu_lib, "02_06", "LeftForeArm.Xrotation", tmp_path / "b.svg", value_shift=10.0)
    assert v["original_string"] == s and v["same_structure"]
    with pytest.raises(NotFound, match="no channel"):
        structure_figure(cmu_lib, "02_06", "LeftForeArm.Qrotation", tmp_path / "c.png")


def test_cli_plot_commands(cmu_lib_dir, tmp_path):
    out = tmp_path / "fig1.png"
    res = CliRunner().invoke(main, ["plot", "structure", "02_06", "--channel", "LeftForeArm.Xrotation",
                                    "-o", str(out), "--lib", str(cmu_lib_dir)])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == PNG
    out2 = tmp_path / "fig2.svg"
    res = CliRunner().invoke(main, ["plot", "variant", "02_06", "--channel", "LeftForeArm.Xrotation",
                                    "-o", str(out2), "--lib", str(cmu_lib_dir)])
    assert res.exit_code == 0, res.output
    assert "same structure" in res.output and "<svg" in out2.read_text()[:2000]
    res = CliRunner().invoke(main, ["plot", "structure", "02_06", "--channel", "Nope",
                                    "-o", str(out), "--lib", str(cmu_lib_dir)])
    assert res.exit_code == 1 and "no channel 'Nope'" in res.output


def test_cli_plot_retarget_looks_ids_up_in_the_open_library(cmu_lib_dir, tmp_path):
    """An ID goes to Library.retarget_figure on the library given; no library, no lookup.

    (The figure itself, six MoM runs, is drawn by the demo test from a file.)"""
    out = tmp_path / "fig6.png"
    res = CliRunner().invoke(main, ["plot", "retarget", "no_such_motion", "-o", str(out),
                                    "--lib", str(cmu_lib_dir)])
    assert res.exit_code == 1 and "no_such_motion" in res.output and "no such file" not in res.output
    res = CliRunner().invoke(main, ["plot", "retarget", "02_06", "-o", str(out),
                                    "--lib", str(tmp_path / "none")])
    assert res.exit_code == 1 and "no such file, and no library at" in res.output
    assert not out.exists()
