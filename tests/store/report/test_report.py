"""Dataset report: every number checked against direct SQL / numpy on the CMU library."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from store.cli import main
from store.report import render_report_html, report, write_report_html


@pytest.fixture(scope="module")
def doc(cmu_lib_dir):
    from store import Library

    with Library.open(cmu_lib_dir) as lib:
        return report(lib)


def _q(lib, sql, params=None):
    return lib.con.execute(sql, params or []).fetchall()


def test_size_numbers(doc, cmu_lib):
    n, frames, secs, subjects = _q(cmu_lib, "SELECT count(*), sum(n_frames), sum(duration_s), "
                                            "count(DISTINCT subject) FROM motions")[0]
    assert (doc["motions"], doc["frames"], doc["subjects"]) == (n, frames, subjects) == (23, frames, 4)
    assert doc["hours"] == pytest.approx(secs / 3600)
    assert doc["channels"] == _q(cmu_lib, "SELECT count(*) FROM channels")[0][0] == 23 * 96
    assert doc["structures"] == _q(cmu_lib, "SELECT count(*) FROM structures")[0][0]
    assert doc["distinct_strings"] == _q(cmu_lib, "SELECT count(DISTINCT string_id) FROM structures")[0][0]
    ps, params = cmu_lib.current_param_set()
    assert doc["param_set_id"] == ps and "id" not in doc["params"]
    assert doc["params"]["eps_time"] == pytest.approx(params.eps_time)
    assert doc["params"]["eps_dx"] == pytest.approx(params.eps_dx)


def _all_strings(lib):
    return _q(lib, "SELECT cn.joint, cn.name, st.string, s.boundary_times FROM structures s "
                   "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id")


def test_symbols_and_lengths_match_python_counts(doc, cmu_lib):
    rows = _all_strings(cmu_lib)
    text = "".join(r[2] for r in rows)
    assert doc["symbols"]["U"] == text.count("U")
    assert doc["symbols"]["D"] == text.count("D")
    assert doc["symbols"]["S"] == text.count("S")
    assert sum(doc["symbols"]["fraction"].values()) == pytest.approx(1.0)
    by_joint: dict[str, list[int]] = {}
    for joint, _, s, _ in rows:
        by_joint.setdefault(joint, []).append(len(s))
    got = {j["joint"]: j for j in doc["joints"]}
    assert set(got) == set(by_joint)
    for joint, lengths in by_joint.items():
        j = got[joint]
        assert j["rows"] == len(lengths)
        assert j["length"]["median"] == pytest.approx(np.median(lengths))
        assert j["length"]["max"] == max(lengths)
        assert sum(j["histogram"].values()) == len(lengths)
        assert j["histogram"][max(lengths)] == lengths.count(max(lengths))


def test_most_common_strings_per_channel(doc, cmu_lib):
    rows = _all_strings(cmu_lib)
    per_channel: dict[str, list[str]] = {}
    for _, ch, s, _ in rows:
        per_channel.setdefault(ch, []).append(s)
    for j in doc["joints"]:
        for ch, top in j["channels"].items():
            vals = per_channel[ch]
            best = max(set(vals), key=lambda s: (vals.count(s), [-ord(c) for c in s]))
            assert top[0]["count"] == vals.count(best)
            assert top[0]["share"] == pytest.approx(vals.count(best) / len(vals))
            counts = [t["count"] for t in top]
            assert counts == sorted(counts, reverse=True)


def test_segment_durations_per_symbol(doc, cmu_lib):
    durs: dict[str, list[float]] = {"U": [], "D": [], "S": []}
    for _, _, s, bt in _all_strings(cmu_lib):
        for sym, d in zip(s, np.diff(bt)):
            durs[sym].append(d)
    seg = doc["segment_durations"]
    assert seg["sampled"] is False
    for sym, vals in durs.items():
        got = seg["by_symbol"][sym]
        assert got["count"] == len(vals) == doc["symbols"][sym]
        assert got["median_s"] == pytest.approx(np.median(vals))
        assert got["min_s"] == pytest.approx(min(vals))
        assert sum(got["counts"]) == len(vals)
        want = np.histogram(vals, bins=np.asarray(seg["bin_edges_s"]))[0]
        assert np.abs(np.asarray(got["counts"]) - want).sum() <= 2  # bin-edge rounding only
    eps_time = doc["params"]["eps_time"]
    assert doc["outliers"]["n_below_eps_time"] == sum(d < eps_time - 1e-9 for v in durs.values() for d in v)
    shortest = min(d for v in durs.values() for d in v)
    assert doc["outliers"]["short_segments"][0]["duration_s"] == pytest.approx(shortest)


def test_long_string_outliers_use_the_iqr_rule(doc, cmu_lib):
    rows = _q(cmu_lib, "SELECT cn.name, st.n_segments, m.duration_s, m.id FROM structures s "
                       "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
                       "JOIN motions m ON m.id = s.motion_id")
    rates: dict[str, list[float]] = {}
    for ch, n, dur, _ in rows:
        rates.setdefault(ch, []).append(n / dur)
    thr = {ch: np.quantile(v, 0.75) + 3 * (np.quantile(v, 0.75) - np.quantile(v, 0.25))
           for ch, v in rates.items()}
    want = {(mid, ch) for ch, n, dur, mid in rows if n / dur > thr[ch] and n >= 3}
    got = doc["outliers"]["long_strings"]
    assert len(got) == min(20, len(want))
    for o in got:
        assert (o["id"], o["channel"]) in want
        assert o["threshold_per_s"] == pytest.approx(thr[o["channel"]])


def test_typical_structures_per_category(doc, cmu_lib):
    walk = next(c for c in doc["categories"] if c["category"] == "walk")
    n_walk = _q(cmu_lib, "SELECT count(*) FROM motions WHERE category = 'walk'")[0][0]
    assert walk["motions"] == n_walk == 4
    for t in walk["typical"]:
        vals = [r[0] for r in _q(cmu_lib, "SELECT st.string FROM structures s JOIN motions m ON m.id = s.motion_id "
                                          "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
                                          "WHERE m.category = 'walk' AND cn.name = ?", [t["channel"]])]
        assert t["share"] == pytest.approx(vals.count(t["string"]) / len(vals))
        assert vals.count(t["string"]) == max(vals.count(v) for v in vals)
        assert len(t["string"]) >= 2


def test_html_is_self_contained_and_carries_the_numbers(doc, tmp_path):
    page = render_report_html(doc)
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert not re.search(r"""(src|href)=["']https?://""", page)
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(images) == 3
    for b64 in images:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"<td>{doc['motions']}</td>" in page and f"<td>{doc['frames']}</td>" in page
    embedded = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', page, re.DOTALL)
    import html as _html

    assert json.loads(_html.unescape(embedded.group(1)))["symbols"] == doc["symbols"]


def test_cli_report_json_and_html(cmu_lib_dir, tmp_path):
    out = tmp_path / "r.html"
    res = CliRunner().invoke(main, ["report", "--json", "-o", str(out), "--lib", str(cmu_lib_dir)])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert {"motions", "frames", "channels", "params"} <= set(d)
    assert d["motions"] == 23 and d["channels"] == 23 * 96
    assert out.read_text().count("data:image/png;base64,") == 3


def test_write_report_html_returns_the_numbers(cmu_lib, tmp_path):
    d = write_report_html(cmu_lib, tmp_path / "x.html")
    assert d["motions"] == 23 and (tmp_path / "x.html").stat().st_size > 10_000
