"""`analyze` makes a new parameter set; search/show/ls use the newest unless --params says."""

from __future__ import annotations

import json

from click.testing import CliRunner

from store.cli import main


def _run(*args):
    res = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return res.stdout


def test_analyze_new_params_and_queries_follow(samples_dir, tmp_path):
    lib = str(tmp_path / "lib")
    _run("init", "--lib", lib)
    _run("ingest", str(samples_dir / "02_01.bvh"), str(samples_dir / "02_06.bvh"), "--lib", lib)
    before = json.loads(_run("show", "02_06", "--lib", lib, "--json"))
    _run("analyze", "--eps-time", "0.5", "--lib", lib)
    after = json.loads(_run("show", "02_06", "--lib", lib, "--json"))
    old = json.loads(_run("show", "02_06", "--lib", lib, "--json", "--params", "1"))
    assert after["params"]["eps_time"] == 0.5 and old["params"]["eps_time"] == before["params"]["eps_time"]
    s_before = {c["name"]: c["string"] for c in before["channels"]}
    s_after = {c["name"]: c["string"] for c in after["channels"]}
    assert {c["name"]: c["string"] for c in old["channels"]} == s_before
    # a longer minimum segment duration can only merge segments
    assert all(len(s_after[n]) <= len(s_before[n]) for n in s_before)
    assert sum(map(len, s_after.values())) < sum(map(len, s_before.values()))
    elbow_new, elbow_old = s_after["RightForeArm.Xrotation"], s_before["RightForeArm.Xrotation"]
    q = f'RightForeArm.Xrotation = "{elbow_old}"'
    assert [r["name"] for r in json.loads(_run("search", q, "--lib", lib, "--json", "--params", "1"))] == ["02_06"]
    newest = json.loads(_run("search", q, "--lib", lib, "--json"))
    assert ("02_06" in [r["name"] for r in newest]) == (elbow_new == elbow_old)
