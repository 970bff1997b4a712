"""Memory-based simulation on a library ingested from the bundled real CMU samples."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from naive import levenshtein

from analysis import NotFound, RetargetError
from store import Library
from store.simulate import NoFeasibleCandidate, open_index, simulate


@pytest.fixture(scope="module")
def lib_dir(samples_dir, tmp_path_factory):
    from store.ingest import ingest

    path = tmp_path_factory.mktemp("simlib") / "lib"
    with Library.open(path, create=True) as lib:
        res = ingest(lib, [samples_dir], metadata=samples_dir / "trials.csv", jobs=1)
        assert res.ingested == 5 and not res.failed
    return path


def _final(lib, name: str) -> np.ndarray:
    row = lib.con.execute("SELECT x_m, y_m, z_m FROM effectors e JOIN motions m ON m.id = e.motion_id "
                          "WHERE m.name = ? AND e.effector = 'right_hand' AND m.origin = 'file'",
                          [name]).fetchone()
    return np.asarray(row, dtype=np.float64)


def _hand_task_m(motion, joint="RightHand") -> np.ndarray:
    from retarget import forward_kinematics, task_frame

    pos = forward_kinematics(motion.skeleton, motion.values).position(joint)[-1]
    return np.asarray(task_frame(motion).to_task(pos[None, :]), dtype=np.float64).reshape(3)


def test_reach_near_02_06_is_adapted_from_it(lib_dir, tmp_path) -> None:
    with Library.open(lib_dir) as lib:
        target = _final(lib, "02_06") + np.array([0.10, 0.0, 0.05])
        n_variants = lib.con.execute("SELECT count(*) FROM variants").fetchone()[0]
        sim = simulate(lib, target, output=tmp_path / "reach.bvh")
        doc = sim.as_dict()
        assert doc["chosen"] == {"id": lib.resolve("02_06"), "name": "02_06"}
        ranking = doc["ranking"]
        assert [r["score"] for r in ranking] == sorted(r["score"] for r in ranking)
        finals = {r["id"]: np.asarray(r["final_task_m"]) for r in ranking}
        for r in ranking:
            assert r["distance_m"] == pytest.approx(float(np.linalg.norm(finals[r["id"]] - target)))
            assert r["normalised_by"] == "none (metres)"       # CMU metadata has no stature
            assert r["score"] == pytest.approx(r["distance_term"])
        assert ranking[0]["distance_m"] == pytest.approx(np.hypot(0.10, 0.05))
        rep = doc["verification"]
        assert rep["hand_error_m"] < 1e-3
        assert set(doc) >= {"chosen", "ranking", "target_task_m", "target_world", "verification", "output"}
        # the written file, re-read: its final hand is on the target in the task frame
        from store.formats import load

        out = load(tmp_path / "reach.bvh")
        out = replace(out, unit_m=sim.motion.unit_m, up_axis=sim.motion.up_axis)
        assert np.linalg.norm(_hand_task_m(out) - target) < 2e-3
        # stored as a variant of 02_06, and variants never become candidates
        assert lib.con.execute("SELECT count(*) FROM variants").fetchone()[0] == n_variants + 1
        src = lib.con.execute("SELECT source_motion_id FROM variants WHERE motion_id = ?",
                              [doc["variant"]["id"]]).fetchone()[0]
        assert src == sim.chosen_motion_id == doc["chosen"]["id"]
        # under its own name, so that "02_06" still names the recorded take
        assert lib.motion_info(doc["variant"]["id"])["name"] == doc["variant"]["name"]
        assert doc["variant"]["name"].startswith("02_06+simulate")
        assert lib.resolve("02_06") == sim.chosen_motion_id
        index, _ = open_index(lib)
        assert doc["variant"]["id"] not in index.motion_ids


def test_where_filter_and_top(lib_dir) -> None:
    with Library.open(lib_dir, read_only=True) as lib:
        target = _final(lib, "06_02")
        sim = simulate(lib, target, where='description ~ "dribble"', top=5, store=False)
        names = [r["name"] for r in sim.as_dict()["ranking"]]
        assert sorted(names) == ["06_02", "06_03"]
        assert [r["id"] for r in sim.as_dict()["ranking"]] == [lib.resolve(n) for n in names]
        assert names[0] == "06_02" and sim.as_dict()["ranking"][0]["distance_m"] == pytest.approx(0.0)
        with pytest.raises(NotFound, match="matching"):
            simulate(lib, target, where='description ~ "no such task"', store=False)


def test_next_candidate_when_mom_fails(lib_dir, monkeypatch) -> None:
    """The orchestration: a candidate MoM rejects is skipped, the next one is adapted."""
    import retarget
    from retarget import forward_kinematics

    real_mom = retarget.mom
    calls = []

    def picky(motion, target_world, **kw):
        calls.append(motion.name)
        if len(calls) == 1:
            raise RetargetError(f"{motion.name}: target out of reach (test)")
        # the other samples are metres away from this target: let MoM keep their own
        # final hand position, which is always feasible, to see that its result is used
        own = forward_kinematics(motion.skeleton, motion.values[-1]).position(kw["effector"])[0]
        return real_mom(motion, own, **kw)

    monkeypatch.setattr(retarget, "mom", picky)
    with Library.open(lib_dir, read_only=True) as lib:
        target = _final(lib, "02_06") + np.array([0.05, 0.0, 0.0])
        sim = simulate(lib, target, top=3, store=False)
        doc = sim.as_dict()
        assert len(calls) == 2 and doc["attempts"][0]["ok"] is False
        assert "out of reach (test)" in doc["attempts"][0]["reason"]
        assert doc["ranking"][0]["name"] == "02_06"
        assert doc["chosen"]["id"] == doc["ranking"][1]["id"] == doc["attempts"][1]["id"]
        assert doc["chosen"]["name"] == doc["ranking"][1]["name"] == doc["attempts"][1]["name"]
        assert sim.chosen_motion_id == doc["ranking"][1]["id"]

    monkeypatch.undo()
    with Library.open(lib_dir, read_only=True) as lib:
        # a target 1.5 m above the floor 2 m to the left: no sample can reach it
        with pytest.raises(NoFeasibleCandidate, match=r"no candidate .* \(2 tried\).*closest reachable") as err:
            simulate(lib, [0.0, 2.0, 1.5], top=2, store=False)
        assert [a.ok for a in err.value.attempts] == [False, False]
        assert isinstance(err.value, RetargetError)


def test_like_adds_structural_term(lib_dir) -> None:
    with Library.open(lib_dir, read_only=True) as lib:
        target = _final(lib, "02_01")
        sim = simulate(lib, target, like="02_02", top=5, store=False)
        rows = sim.as_dict()["ranking"]
        by_id = {r["name"]: r for r in rows}
        assert by_id["02_02"]["structural"] == 0.0
        assert all(0.0 <= r["structural"] <= 1.0 for r in rows)
        assert any(r["structural"] > 0 for r in rows)
        for r in rows:
            assert r["score"] == pytest.approx(r["distance_term"] + r["structural_weight"] * r["structural"])


def test_cli_simulate_json(lib_dir, tmp_path) -> None:
    from store.cli import main

    with Library.open(lib_dir, read_only=True) as lib:
        target = _final(lib, "02_06") + np.array([0.0, 0.1, 0.0])
    out = tmp_path / "cli.bvh"
    res = CliRunner().invoke(main, ["simulate", "--target", *map(str, target), "--lib", str(lib_dir),
                                    "--no-store", "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["output"] == str(out) and out.exists()
    assert doc["verification"]["hand_error_m"] < 1e-3
    assert {"id", "distance_m", "score"} <= set(doc["ranking"][0])
    bad = CliRunner().invoke(main, ["simulate", "--target", "0", "0", "1", "--effector", "Tail",
                                    "--lib", str(lib_dir), "-o", str(out)])
    assert bad.exit_code == 1 and "Tail" in bad.output and "Traceback" not in bad.output
    tall = CliRunner().invoke(main, ["simulate", "--target", "0", "0", "1", "--stature", "17",
                                     "--lib", str(lib_dir), "-o", str(out)])
    assert tall.exit_code == 1 and "--stature must be a body height in metres" in tall.output
    missing = CliRunner().invoke(main, ["simulate", "--target", "0", "0", "1", "--lib",
                                        str(tmp_path / "nolib"), "-o", str(out)])
    assert missing.exit_code == 1 and "no library" in missing.output


def test_failure_kinds() -> None:
    from store.simulate._simulate import failure_kind

    assert failure_kind("target ... is infeasible: needs a structure change: ...") == "structure change"
    assert failure_kind("infeasible: out of reach under the range of motion, balance ...") == "out of reach"
    assert failure_kind("could not satisfy every constraint: 140 frames out of balance") == "balance"
    assert failure_kind("Spine1.Zrotation cannot reach -34 inside its ROM on every frame") == "ROM"
    assert failure_kind("read from the file") == "other"      # "from" is not ROM


def test_pattern_terms_of_where_give_the_structural_term(lib_dir) -> None:
    from store.simulate import open_index, rank
    from store.simulate._simulate import pattern_terms, structural_fn

    chan = "RightForeArm.Xrotation"
    with Library.open(lib_dir, read_only=True) as lib:
        ids = {n: lib.resolve(n) for n in ("02_06", "02_01", "02_02", "06_02", "06_03")}
        strings = {n: lib.structure(i)[chan].string for n, i in ids.items()}
        a, b = strings["02_06"], strings["02_01"]
        where = f'{chan} = "{a}" or ({chan} = "{b}" and not {chan} ~ "^$")'
        assert [t.value for t in pattern_terms(where)] == [a, b]     # the negated regex is no cue
        fn = structural_fn(lib, None, where)
        got = fn(np.asarray(list(ids.values())))
        for (n, _), g in zip(ids.items(), got):
            s = strings[n]
            want = np.mean([levenshtein(s, p) / max(len(s), len(p), 1) for p in (a, b)])
            assert g == pytest.approx(want), n
        # through the ranking: the score carries the term with its weight
        index, _ = open_index(lib)
        cands = rank(index, _final(lib, "02_06"), structural=fn, top=5)
        for c in cands:
            assert c.score == pytest.approx(c.distance_term + c.structural_weight * c.structural)
        sim = simulate(lib, _final(lib, "02_06"), where=where, store=False)
        assert {r["name"] for r in sim.ranking} <= {n for n, s in strings.items() if s in (a, b)}
        assert all(0 <= r["structural"] <= 0.5 for r in sim.ranking)
