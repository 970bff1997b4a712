"""Blend + MoM (the motion variability analyzer), the structural term and the four-way validation.

Oracles: ``tests/naive.py`` (plain lstsq / eigh fit, Gaussian weights by loop, SMSR by
loop, Levenshtein by dynamic programme, the validation errors recomputed), the library's
stored effector positions, and the project FK (itself checked against pybvh).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from analysis import AnalysisError, kernel_weights, local_linear_fit
from analysis._variability import boundary_vector, split_boundary_vector
from tests.naive import (
    naive_errors,
    naive_gaussian_weights,
    naive_levenshtein,
    naive_local_linear,
    naive_smsr,
)

# --------------------------------------------------------------------------- the fit


def test_fit_equals_plain_lstsq_on_random_full_rank_data() -> None:
    rng = np.random.default_rng(5)
    for k in (4, 6, 9):
        x = rng.normal(0.0, 0.2, (k, 3))
        y = rng.normal(0.0, 10.0, (k, 7))
        q = rng.normal(0.0, 0.2, 3)
        d = np.linalg.norm(x - q, axis=1)
        w, h = kernel_weights(d)
        assert h == pytest.approx(d.max())
        assert np.allclose(w, naive_gaussian_weights(list(d)), rtol=0, atol=1e-15)
        fit = local_linear_fit(x, y, q, w)
        a, b, fitted = naive_local_linear(x, y, q, w)
        assert fit.rank == 3
        assert np.allclose(fit.prediction, a, atol=1e-9)
        assert np.allclose(fit.slope, b, atol=1e-8)
        assert np.allclose(fit.fitted, fitted, atol=1e-9)
        assert np.allclose(fit.residuals, y - fitted, atol=1e-9)


def test_fit_recovers_a_linear_map_exactly() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.3, 0.3, (5, 3))
    M, c = rng.normal(size=(3, 4)), rng.normal(size=4)
    q = np.array([0.05, -0.1, 0.2])
    fit = local_linear_fit(x, x @ M + c, q, kernel_weights(np.linalg.norm(x - q, axis=1))[0])
    assert np.allclose(fit.prediction, q @ M + c, atol=1e-10)
    assert np.abs(fit.residuals).max() < 1e-10


def test_two_samples_give_the_line_through_them() -> None:
    x = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.0]])
    y = np.array([[10.0, 1.0], [14.0, 2.0]])
    q = np.array([0.3, 0.0, 0.1])
    fit = local_linear_fit(x, y, q, [1.0, 0.5])
    t = (q - x[0]) @ (x[1] - x[0]) / ((x[1] - x[0]) @ (x[1] - x[0]))
    assert fit.rank == 1
    assert np.allclose(fit.prediction, y[0] + t * (y[1] - y[0]))
    assert np.abs(fit.residuals).max() < 1e-12


def test_directions_with_less_than_1cm_spread_are_not_fitted() -> None:
    rng = np.random.default_rng(2)
    # spread 30 cm in x, 2 mm in y and z: one direction is fitted
    x = np.column_stack([rng.uniform(-0.3, 0.3, 6), rng.normal(0, 0.002, 6), rng.normal(0, 0.002, 6)])
    y = rng.normal(size=(6, 3))
    q = np.array([0.1, 0.05, -0.05])
    w = kernel_weights(np.linalg.norm(x - q, axis=1))[0]
    fit = local_linear_fit(x, y, q, w)
    a, _, _ = naive_local_linear(x, y, q, w, min_spread=0.01)
    assert fit.rank == 1
    assert np.allclose(fit.prediction, a, atol=1e-9)
    # all within 1 cm: the weighted mean
    tight = local_linear_fit(x * 0.01, y, q * 0.01, w)
    assert tight.rank == 0 and np.allclose(tight.prediction, w @ y / w.sum())


def test_fit_rejects_bad_input() -> None:
    with pytest.raises(AnalysisError, match="finite"):
        local_linear_fit([[0, 0, np.nan]], [[1.0]], [0, 0, 0], [1.0])
    with pytest.raises(AnalysisError, match="not all zero"):
        local_linear_fit([[0, 0, 0]], [[1.0]], [0, 0, 0], [0.0])
    with pytest.raises(AnalysisError, match="shapes"):
        local_linear_fit([[0, 0, 0]], [[1.0], [2.0]], [0, 0, 0], [1.0])
    with pytest.raises(AnalysisError, match="distances"):
        kernel_weights([0.1, -1.0])


def test_boundary_vector_phases_and_angle_alignment() -> None:
    v = boundary_vector([1.0, 2.0, 5.0], [179.0, -178.0, 10.0], reference_values=[-179.0, 179.0, 12.0],
                        period=360.0)
    # phase of the interior point, then values moved by whole turns next to the reference
    assert np.allclose(v, [0.25, -181.0, 182.0, 10.0])
    tau, beta = split_boundary_vector(v, 2, 0.0, 8.0)
    assert np.allclose(tau, [0.0, 2.0, 8.0]) and np.allclose(beta, [-181.0, 182.0, 10.0])


# --------------------------------------------------------------------------- a lift family


def _first_lift_end(motion) -> int:
    """First frame where the right hand is highest within +-1 s and above its mean height."""
    from retarget import forward_kinematics, task_frame

    z = task_frame(motion).to_task(forward_kinematics(motion.skeleton, motion.values).position("RightHand"))[:, 2]
    w = round(motion.fps)
    return next(i for i in range(w, motion.n_frames - 1)
                if z[i] == z[i - w: i + w + 1].max() and z[i] > z.mean())


@pytest.fixture(scope="module")
def family(data_dir, tmp_path_factory):
    """02_06 and a synthetic lift family: its first scoop-and-lift cycle and GMP variants
    of it (spine and right arm scaled 0.85-1.15 about the start, boundary values jittered
    by 0.5 deg and interior boundary times by 0.05 s), all of one structure with the
    final hand in different places."""
    from store import Library
    from store.ingest import ingest
    from store.simulate import vary_motion

    path = tmp_path_factory.mktemp("blendlib") / "lib"
    with Library.open(path, create=True) as lib:
        res = ingest(lib, [data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"],
                     metadata=data_dir / "cmu" / "trials.csv", jobs=1)
        assert res.ingested == 1
        m = lib.load_motion("02_06")
        end = _first_lift_end(m)
        cycle = replace(m, name="lift_v0", source=None, values=m.values[: end + 1], times=m.times[: end + 1])
        meta = {"description": "vary lift", "subject": "2"}
        lib.add_motion(cycle, metadata=meta)
        _, params, pos_m = lib.param_set()
        n = 0
        for j, amp in enumerate((0.85, 0.9, 0.95, 1.05, 1.1, 1.15)):
            out, _ = vary_motion(cycle, params, pos_m, duration_scale=1.0, amplitude_scale=amp,
                                 jitter_time=0.05, jitter_angle=0.5, n=1, seed=j,
                                 channels=("Right*", "Spine*", "LowerBack"))
            for v, ok, _ in out:
                if ok:
                    n += 1
                    lib.add_motion(replace(v, name=f"lift_v{n}"), metadata=meta)
        assert n >= 4
    return path


def _finals(lib, where=None):
    from store.simulate import allowed_ids, open_index

    index, _ = open_index(lib)
    rows = index.rows_of(index.resolve_effector(None))
    ids = index.motion_ids[rows]
    keep = np.ones(ids.size, bool) if where is None else np.isin(ids, allowed_ids(lib, where))
    return {int(i): index.positions[r] for i, r in zip(ids[keep], rows[keep])}


def _naive_strings(motion, names):
    pos = {n: i for i, n in enumerate(motion.channel_names)}
    return [naive_smsr(motion.values[:, pos[n]], motion.times)[0] for n in names]


def test_simulate_blend_uses_the_k_nearest_sharing_samples(family) -> None:
    from store import Library
    from store.simulate import simulate

    where = 'description ~ "vary lift"'
    with Library.open(family, read_only=True) as lib:
        finals = _finals(lib, where)
        base_id = lib.resolve("lift_v0")
        target = finals[base_id] + np.array([0.03, -0.02, 0.04])
        sim = simulate(lib, target, where=where, blend=4, top=3, store=False)
        b = sim.blend
        assert b.used, b.reason
        assert sim.report["hand_error_m"] < 1e-3
        ids = [s["id"] for s in b.samples]
        assert ids[0] == sim.chosen_motion_id
        # the K nearest by target distance (recomputed from the stored final positions)
        d = {m: float(np.linalg.norm(p - target)) for m, p in finals.items()}
        assert ids[1:] == sorted((m for m in d if m != ids[0]), key=lambda m: (d[m], m))[:3]
        assert [s["distance_m"] for s in b.samples] == pytest.approx([d[m] for m in ids])
        assert [s["weight"] for s in b.samples] == pytest.approx(naive_gaussian_weights([d[m] for m in ids]))
        # every sample has the base's strings on the channels MoM constrained (naive SMSR)
        assert len(b.channels) >= 9 and "RightForeArm.Xrotation" in b.channels
        motions = [lib.load_motion(m) for m in ids]
        ref = _naive_strings(motions[0], b.channels)
        for mo in motions[1:]:
            assert _naive_strings(mo, b.channels) == ref
        # the blended motion MoM adapted keeps them too
        assert _naive_strings(b.blended, b.channels) == ref
        doc = sim.as_dict()
        assert doc["blend"]["used"] and doc["mode"] == sim.report["mode"]
        assert set(doc["blend"]["residuals"]) >= {"values_wrms_deg", "times_wrms_s"}


def test_blend_prediction_is_the_naive_weighted_fit(family) -> None:
    from store import Library
    from store.simulate import open_index, rank
    from store.simulate._blend import blend_values, sharing_samples

    with Library.open(family, read_only=True) as lib:
        index, _ = open_index(lib)
        finals = _finals(lib)
        base_id = lib.resolve("lift_v0")
        target = finals[base_id] + np.array([0.02, 0.02, 0.03])
        base = next(c for c in rank(index, finals[base_id], top=10) if c.motion_id == base_id)
        base_motion = lib.load_motion(base_id)
        channels = [f"{j}.{a}rotation" for j in ("Spine", "RightArm", "RightForeArm") for a in "ZYX"]
        allowed = np.asarray(sorted(set(finals) - {lib.resolve("02_06")}))
        samples, _ = sharing_samples(lib, index, base, base_motion, channels, target, 4, allowed=allowed)
        assert len(samples) == 4
        values, info = blend_values(samples, target, channels)
        x = np.asarray([finals[c.motion_id] for c, _, _ in samples])
        d = np.linalg.norm(x - target, axis=1)
        w = naive_gaussian_weights(list(d))
        # the test's own boundary vectors: phases, then values moved next to the base's
        structs = [[st[n] for n in channels] for _, _, st in samples]
        Y = []
        for chans in structs:
            row = []
            for ch, b0 in zip(chans, structs[0]):
                T, B, R = ch.boundary_times, ch.boundary_values, b0.boundary_values
                row += list((T[1:-1] - T[0]) / (T[-1] - T[0]))
                row += [r + ((v - r + 180.0) % 360.0 - 180.0) for v, r in zip(B, R)]
            Y.append(row)
        a, _, fitted = naive_local_linear(x, np.asarray(Y), target, w, min_spread=0.01)
        got = np.concatenate([np.concatenate([tau[1:-1] - tau[0], beta]) for tau, beta in
                              (info["predicted"][n] for n in channels)])
        span = base_motion.times[-1] - base_motion.times[0]
        want = np.concatenate([np.concatenate([a_[: len(st.string) - 1] * span, a_[len(st.string) - 1:]])
                               for a_, st in zip(np.split(a, np.cumsum([2 * len(s.string) for s in structs[0]])[:-1]),
                                                 structs[0])])
        assert np.allclose(got, want, atol=1e-7)
        assert np.allclose(info["fitted"], fitted, atol=1e-7)
        # the other channels are the base's frames, untouched
        other = [i for i, n in enumerate(base_motion.channel_names) if n not in channels]
        assert np.array_equal(values[:, other], base_motion.values[:, other])


def test_blend_falls_back_and_says_why(family) -> None:
    from store import Library
    from store.simulate import simulate

    with Library.open(family, read_only=True) as lib:
        finals = _finals(lib)
        base_id = lib.resolve("lift_v0")
        target = finals[base_id] + np.array([0.02, 0.0, 0.02])
        n = len(finals)
        sim = simulate(lib, target, where='description ~ "vary lift"', blend=n + 3, top=2, store=False,
                       blend_fallback="mom")
        assert not sim.blend.used
        assert f"of the {n + 3} samples asked for" in sim.blend.reason and "plain nearest-sample MoM" in sim.blend.reason
        # the result is plain MoM of the chosen sample
        assert sim.report["hand_error_m"] < 1e-3 and sim.as_dict()["blend"]["mode"] is None


def test_blend_falls_back_to_the_final_posture_of_the_nearest_samples(family) -> None:
    from store import Library
    from store.simulate import simulate

    where = 'description ~ "vary lift"'
    with Library.open(family, read_only=True) as lib:
        finals = _finals(lib, where)
        base_id = lib.resolve("lift_v0")
        target = finals[base_id] + np.array([0.02, 0.0, 0.02])
        n = len(finals)
        sim = simulate(lib, target, where=where, blend=n + 3, top=2, store=False)
        b = sim.blend
        assert b.used and b.level == "final posture", b.reason
        assert f"only {n} of the {n + 3} samples" in b.reason and "final posture of the" in b.reason
        # every member is a sample (fewer than K exist), nearest first, Gaussian weights
        ids = sorted(finals, key=lambda i: np.linalg.norm(finals[i] - target))
        assert [s["id"] for s in b.samples] == [lib.ref(sim.chosen_motion_id)["id"]] + \
            [i for i in ids if i != sim.chosen_motion_id]
        d = [float(np.linalg.norm(finals[s["id"]] - target)) for s in b.samples]
        w = naive_gaussian_weights(d)
        assert np.allclose([s["weight"] for s in b.samples], w, atol=1e-12)
        base = lib.load_motion(sim.chosen_motion_id)
        motions = [lib.load_motion(s["id"]) for s in b.samples]
        pos = {c: i for i, c in enumerate(base.channel_names)}
        joints: dict[str, list[int]] = {}
        for name in b.channels:
            joints.setdefault(base.channels[pos[name]].joint, []).append(pos[name])
        moved = 0
        for joint, cs in joints.items():
            cs = sorted(cs)
            order = "".join(base.channels[c].axis for c in cs)
            assert len(cs) == 3 and len(set(order)) == 3, joint   # CMU: three rotations per joint
            if any(base.channels[c].name in b.shrunk for c in cs):
                continue
            # the weighted chordal mean of the samples' final rotations, by scipy
            mats = [Rotation.from_euler(order.upper(), m.values[-1, cs], degrees=True).as_matrix() for m in motions]
            u, _, vt = np.linalg.svd(sum(wi * r for wi, r in zip(w, mats)))
            want = Rotation.from_matrix(u @ vt)
            got = Rotation.from_euler(order.upper(), b.blended.values[-1, cs], degrees=True)
            assert np.degrees((want.inv() * got).magnitude()) < 1e-6, joint
            moved += np.abs(b.blended.values[-1, cs] - base.values[-1, cs]).max() > 1e-6
        for name in b.channels:
            c = pos[name]
            # only the last segment moves (Eq. 1 with the last boundary value changed)
            smsr_base = naive_smsr(base.values[:, c], base.times)
            assert naive_smsr(b.blended.values[:, c], base.times)[0] == smsr_base[0], name
            i0 = smsr_base[1][-2] if len(smsr_base[1]) > 1 else 0
            assert np.allclose(b.blended.values[: i0 + 1, c], base.values[: i0 + 1, c], rtol=0, atol=1e-9), name
        assert moved > 0
        # MoM met the target from the blended motion and kept the base's strings
        assert sim.report["hand_error_m"] < 1e-3
        assert _naive_strings(sim.motion, list(b.channels)) == _naive_strings(base, list(b.channels))


def test_like_term_is_the_edit_distance_on_the_effector_chain(family) -> None:
    from store import Library
    from store.simulate import simulate

    with Library.open(family, read_only=True) as lib:
        finals = _finals(lib)
        m = lib.load_motion("lift_v0")
        sk = m.skeleton
        # the chain: RightHand up to (not including) the root, walked here by parent links
        j, chain = sk.index("RightHand"), set()
        while sk.joints[j].parent >= 0:
            chain.add(sk.joints[j].name)
            j = sk.joints[j].parent
        names = [c.name for c in m.channels if c.joint in chain and c.kind == "rotation"]
        sim = simulate(lib, finals[lib.resolve("lift_v0")], like="02_06", top=len(finals), store=False)
        assert set(sim.like_reference["channels"]) == set(names)
        ref = {ch.name: ch.string for ch in lib.structure("02_06").channels}
        for row in sim.ranking:
            st = {ch.name: ch.string for ch in lib.structure(row["id"]).channels}
            want = np.mean([naive_levenshtein(st[n], ref[n]) / max(len(st[n]), len(ref[n])) for n in names])
            assert row["structural"] == pytest.approx(want)
            assert row["score"] == pytest.approx(row["distance_term"] + row["structural_weight"] * row["structural"])
        assert any(r["structural"] > 0 for r in sim.ranking)
        assert {r["name"]: r["structural"] for r in sim.ranking}["02_06"] == 0.0
        # without a reference the term is zero
        plain = simulate(lib, finals[lib.resolve("lift_v0")], top=3, store=False)
        assert all(r["structural"] == 0.0 for r in plain.ranking)


def test_validate_compares_four_predictors_on_the_same_rows(family) -> None:
    from retarget import forward_kinematics, task_frame
    from store import Library
    from store.simulate import validate
    from store.simulate._validate import METRICS, PREDICTORS, ik_baseline, joint_angle_columns

    with Library.open(family, read_only=True) as lib:
        doc = validate(lib, 'description ~ "vary lift"', blend=3)
        rows = doc["rows"]
        assert len(rows) >= 5
        for r in rows:
            assert r["predicted_from"] is not None and r["mode"] == r["mom_mode"]
            for keys in PREDICTORS.values():
                assert all(r[k] is not None and np.isfinite(r[k]) for k in keys)
            assert r["baseline_nearest_final_posture_deg"] == r["baseline_nearest_final_deg"]
            # the nearest sample's errors, recomputed here
            real, near = lib.load_motion(r["id"]), lib.load_motion(r["nearest"]["id"])
            cols = joint_angle_columns(real)

            def path(mo):
                return task_frame(mo).to_task(forward_kinematics(mo.skeleton, mo.values).position("RightHand"))
            want = naive_errors(near.values[:, cols], near.times, path(near), real.values[:, cols],
                                real.times, path(real))
            got = [r[k] for k in PREDICTORS["nearest"]]
            assert got == pytest.approx(want, rel=1e-6, abs=1e-6)
            # the IK baseline: its target reached, its frames a straight line from the
            # sample's start posture, only the arm chain changed, and its errors recomputed
            sample_frame = task_frame(near)
            target_world = sample_frame.to_world(np.asarray(r["target_task_m"])[None, :]).reshape(3)
            ik_motion, _ = ik_baseline(near, "RightHand", target_world)
            end = forward_kinematics(near.skeleton, ik_motion.values[-1:]).position("RightHand")[0]
            assert np.linalg.norm(end - target_world) * near.unit_m < 1e-3
            assert r["baseline_ik_error_m"] == pytest.approx(np.linalg.norm(end - target_world) * near.unit_m,
                                                             abs=1e-9)
            step = (ik_motion.values[-1] - near.values[0] + 180.0) % 360.0 - 180.0
            rot = np.array([c.kind == "rotation" for c in near.channels])
            step[~rot] = ik_motion.values[-1, ~rot] - near.values[0, ~rot]
            s_ = np.linspace(0.0, 1.0, near.n_frames)[:, None]
            assert np.allclose(ik_motion.values, near.values[0] + s_ * step, atol=1e-9)
            sk, j, chain = near.skeleton, near.skeleton.index("RightHand"), set()
            while sk.joints[j].parent >= 0:
                chain.add(sk.joints[j].name)
                j = sk.joints[j].parent
            moved = {c.joint for c, a, b in zip(near.channels, ik_motion.values[-1], near.values[-1])
                     if abs((a - b + 180.0) % 360.0 - 180.0) > 1e-9}
            assert moved and moved <= chain
            want_ik = naive_errors(ik_motion.values[:, cols], near.times, path(ik_motion), real.values[:, cols],
                                   real.times, path(real))
            assert [r[k] for k in PREDICTORS["ik"]] == pytest.approx(want_ik, rel=1e-6, abs=1e-6)
            # MoM and blend end on the hidden motion's final hand (its target)
            assert r["end_cm"] < 0.1 and r["blend_end_cm"] < 0.1
        s = doc["summary"]["paired"]
        assert s["n"] == len(rows)
        for p, keys in PREDICTORS.items():
            for m, k in zip(METRICS, keys):
                assert s["means"][p][m] == pytest.approx(np.mean([r[k] for r in rows]))
        for m in METRICS:
            digits = 2 if m.endswith("deg") else 1
            shown = {p: f"{s['means'][p][m]:.{digits}f}" for p in PREDICTORS}
            best = min(shown.values(), key=float)
            assert set(s["winner"][m].split("=")) == {p for p in PREDICTORS if shown[p] == best}
        assert {"mom", "blend"} <= set(s["winner"]["end_cm"].split("="))   # both end on the target
        assert s["blend_used"] == sum(r["blend_used"] for r in rows) > 0


def test_channel_scope_equals_motion_scope_when_every_string_is_shared(family) -> None:
    """In the family every channel's string is shared, so fitting each channel from the
    samples sharing its own string picks the same samples and gives the same frames."""
    from store import Library
    from store.simulate import allowed_ids, open_index, rank
    from store.simulate._blend import blend_per_channel, blend_values, sharing_samples

    with Library.open(family, read_only=True) as lib:
        index, _ = open_index(lib)
        finals = _finals(lib)
        base_id = lib.resolve("lift_v0")
        target = finals[base_id] + np.array([0.03, 0.0, 0.02])
        base = next(c for c in rank(index, finals[base_id], top=10) if c.motion_id == base_id)
        base_motion = lib.load_motion(base_id)
        channels = [f"{j}.{a}rotation" for j in ("Spine1", "RightShoulder", "RightForeArm") for a in "ZYX"]
        allowed = allowed_ids(lib, 'description ~ "vary lift"')
        samples, _ = sharing_samples(lib, index, base, base_motion, channels, target, 3, allowed=allowed)
        whole, _ = blend_values(samples, target, channels)
        per, info = blend_per_channel(lib, index, base, base_motion, channels, target, 3, allowed=allowed)
        assert info["channels_kept"] == []
        assert np.allclose(per, whole, atol=1e-9)
        assert {s["id"] for s in info["samples"]} == {c.motion_id for c, _, _ in samples}
        # asking for more samples than share a string keeps every channel as the base's
        none, info = blend_per_channel(lib, index, base, base_motion, channels, target, len(finals) + 1,
                                       allowed=allowed)
        assert none is None and len(info["channels_kept"]) == len(channels)


def test_cli_simulate_blend_and_validate_table(family, tmp_path) -> None:
    import json

    from click.testing import CliRunner

    from store import Library
    from store.cli import main
    from store.formats import load

    with Library.open(family, read_only=True) as lib:
        finals = _finals(lib)
        target = finals[lib.resolve("lift_v0")] + np.array([0.02, -0.03, 0.03])
    out = tmp_path / "blend.bvh"
    args = ["simulate", "--target", *map(str, target), "--where", 'description ~ "vary lift"', "--blend", "3",
            "--no-store", "-o", str(out), "--lib", str(family)]
    res = CliRunner().invoke(main, [*args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    b = doc["blend"]
    assert b["used"] and len(b["samples"]) == 3 and b["samples"][0]["id"] == doc["chosen"]["id"]
    # the written file was read back and re-analysed against the blended motion MoM adapted
    assert doc["verification"]["file_check"]["changed"] == []
    # the file as written keeps the chosen sample's strings on the blended channels
    written = load(out)
    with Library.open(family, read_only=True) as lib:
        src = lib.load_motion(doc["chosen"]["id"])
    assert _naive_strings(written, b["channels"]) == _naive_strings(src, b["channels"])
    text = CliRunner().invoke(main, args)
    assert text.exit_code == 0 and "blend of the boundary points of 3 samples" in text.output
    val = CliRunner().invoke(main, ["validate", "--where", 'description ~ "vary lift"', "--blend", "3",
                                    "--top", "2", "--lib", str(family)])
    assert val.exit_code == 0, val.output
    assert "rows every predictor simulated" in val.output and "winner" in val.output
    bad = CliRunner().invoke(main, [*args[:-2], "--blend", "1", "--lib", str(family)])
    assert bad.exit_code != 0 and "--blend" in bad.output


def test_fixed_root_fallback_after_every_candidate_failed(family, monkeypatch) -> None:
    import retarget
    from analysis import RetargetError
    from store import Library
    from store.simulate import NoFeasibleCandidate, open_index, rank
    from store.simulate._simulate import adapt_first_feasible

    real_mom = retarget.mom
    calls = []

    def support_fails(motion, target_world, **kw):
        calls.append((motion.name, kw.get("mode")))
        if kw.get("mode") != "fixed-root":
            raise RetargetError(f"{motion.name}: needs a structure change (test)")
        return real_mom(motion, target_world, **kw)

    with Library.open(family, read_only=True) as lib:
        index, _ = open_index(lib)
        finals = _finals(lib)
        target = finals[lib.resolve("lift_v0")] + np.array([0.02, 0.0, 0.02])
        cands = rank(index, target, top=3)
        monkeypatch.setattr(retarget, "mom", support_fails)
        with pytest.raises(NoFeasibleCandidate, match=r"\(3 tried\)"):
            adapt_first_feasible(lib, cands, target)
        calls.clear()
        chosen, _, result, _, attempts = adapt_first_feasible(lib, cands, target, fixed_root_fallback=True)
        # every candidate in MoM's own mode first, then the first one again in fixed-root
        assert [m for _, m in calls] == [None, None, None, "fixed-root"]
        assert chosen.motion_id == cands[0].motion_id and result.report["mode"] == "fixed-root"
        assert [a.requested_mode for a in attempts] == [None, None, None, "fixed-root"]
        assert attempts[-1].as_dict()["requested_mode"] == "fixed-root" and attempts[-1].ok


def test_validate_mom_and_blend_errors_recomputed(family) -> None:
    """One hidden row redone step by step here: the same candidates, MoM, the blend, and
    the four errors of each prediction recomputed by the test's own code."""
    from retarget import forward_kinematics, task_frame
    from store import Library
    from store.simulate import allowed_ids, open_index, rank, validate
    from store.simulate._blend import blend_and_adapt
    from store.simulate._simulate import adapt_first_feasible
    from store.simulate._validate import PREDICTORS, joint_angle_columns

    where = 'description ~ "vary lift"'
    with Library.open(family, read_only=True) as lib:
        doc = validate(lib, where, blend=3)
        row = doc["rows"][2]
        index, _ = open_index(lib)
        group = allowed_ids(lib, where)
        target = np.asarray(row["target_task_m"])
        cands = rank(index, target, allowed=group, exclude=[row["id"]], top=len(group) - 1)
        chosen, source, result, _, _ = adapt_first_feasible(lib, cands, target)
        assert chosen.motion_id == row["predicted_from"]["id"]
        b = blend_and_adapt(lib, index, chosen, source, result.report, target, 3, allowed=group,
                            exclude=[row["id"]])
        assert b.used == row["blend_used"] is True
        real = lib.load_motion(row["id"])
        cols = joint_angle_columns(real)

        def path(mo, frame):
            return frame.to_task(forward_kinematics(mo.skeleton, mo.values).position("RightHand"))
        real_path = path(real, task_frame(real))
        for name, motion, frame in (("mom", result.motion, task_frame(source)),
                                    ("blend", b.motion, task_frame(b.blended))):
            want = naive_errors(motion.values[:, cols], motion.times, path(motion, frame),
                                real.values[:, cols], real.times, real_path)
            assert [row[k] for k in PREDICTORS[name]] == pytest.approx(want, rel=1e-6, abs=1e-6)


@pytest.fixture(scope="module")
def lift_cycles(data_dir, tmp_path_factory):
    """CMU 02_06 cut at the peaks of the right hand's height into its scoop-and-lift
    cycles (real lifts of one subject, each ending with the arm up somewhere else)."""
    import itertools

    from retarget import forward_kinematics, task_frame
    from store import Library
    from store.ingest import ingest

    path = tmp_path_factory.mktemp("cycles") / "lib"
    with Library.open(path, create=True) as lib:
        assert ingest(lib, [data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"],
                      metadata=data_dir / "cmu" / "trials.csv", jobs=1).ingested == 1
        m = lib.load_motion("02_06")
        z = task_frame(m).to_task(forward_kinematics(m.skeleton, m.values).position("RightHand"))[:, 2]
        w = round(m.fps)
        peaks = [i for i in range(w, m.n_frames - 1) if z[i] == z[max(0, i - w): i + w + 1].max() and z[i] > z.mean()]
        for k, (a, b) in enumerate(itertools.pairwise([0, *peaks])):
            lib.add_motion(replace(m, name=f"cycle{k + 1}", source=None, values=m.values[a: b + 1],
                                   times=m.times[a: b + 1] - m.times[a]),
                           metadata={"description": "lift cycle", "subject": "2"})
    return path


def test_blend_starts_from_a_nearer_sample_plain_mom_refused(lift_cycles) -> None:
    """Hidden cycle 4: plain MoM cannot adapt the nearest cycle to its final hand and
    takes a farther one; blended to the final posture of the nearest samples, the
    nearest one can be adapted, and the simulation starts from it."""
    from store import Library
    from store.simulate import simulate

    with Library.open(lift_cycles, read_only=True) as lib:
        finals = _finals(lib, 'description ~ "lift cycle"')
        hidden = lib.resolve("cycle4")
        target = finals[hidden]
        where = 'description ~ "lift cycle" and not name = cycle4'
        plain = simulate(lib, target, where=where, top=5, store=False)
        nearest = min((i for i in finals if i != hidden), key=lambda i: np.linalg.norm(finals[i] - target))
        assert plain.ranking[0]["id"] == nearest
        # the situation the test is about (measured: the nearest cycle is 45 cm away and out of
        # reach under its ROM and strings)
        assert plain.chosen_motion_id != nearest and not plain.attempts[0].ok
        sim = simulate(lib, target, where=where, top=5, blend=4, store=False)
        assert sim.blend.used and sim.blend.level == "final posture", sim.blend.reason
        assert sim.chosen_motion_id == nearest and sim.blend.base["id"] == nearest
        assert "plain MoM could not adapt" in sim.blend.reason
        assert sim.report["hand_error_m"] < 1e-3
        src = lib.load_motion(nearest)
        names = list(sim.blend.channels)
        assert _naive_strings(sim.motion, names) == _naive_strings(src, names)


def test_blend_adapts_a_target_plain_mom_refuses_on_every_candidate(lift_cycles) -> None:
    """With only the nearest cycle as a candidate (``top=1``), plain MoM refuses hidden
    cycle 4's final hand; blend + MoM adapts that cycle after moving its final posture."""
    from analysis import RetargetError
    from store import Library
    from store.simulate._simulate import simulate

    with Library.open(lift_cycles, read_only=True) as lib:
        finals = _finals(lib, 'description ~ "lift cycle"')
        hidden = lib.resolve("cycle4")
        target = finals[hidden]
        where = 'description ~ "lift cycle" and not name = cycle4'
        nearest = min((i for i in finals if i != hidden), key=lambda i: np.linalg.norm(finals[i] - target))
        with pytest.raises(RetargetError, match="no candidate could be adapted"):
            simulate(lib, target, where=where, top=1, store=False)
        sim = simulate(lib, target, where=where, top=1, blend=4, store=False)
        assert sim.chosen_motion_id == nearest and sim.blend.used, sim.blend.reason
        assert "(nor any other candidate)" in sim.blend.reason
        assert sim.report["hand_error_m"] < 1e-3
        names = list(sim.blend.channels)
        assert _naive_strings(sim.motion, names) == _naive_strings(lib.load_motion(nearest), names)


def test_validate_row_predicted_by_blend_alone(lift_cycles) -> None:
    """``top=1``: plain MoM refuses hidden cycle 4's only candidate (cycle 5); blend + MoM
    adapts it, so the row has a prediction and the summary counts it."""
    from store import Library
    from store.simulate._validate import validate

    with Library.open(lift_cycles, read_only=True) as lib:
        doc = validate(lib, 'description ~ "lift cycle"', top=1)
        rows = {r["name"]: r for r in doc["rows"]}
        r = rows["cycle4"]
        assert r["mode"] is None and r["rms_deg"] is None and r["mom_failures"]
        assert r["blend_used"] and r["blend_from"]["name"] == r["nearest"]["name"] == "cycle5"
        assert r["blend_end_cm"] < 0.1 and r["blend_rms_deg"] is not None
        s = doc["summary"]
        alone = [n for n, x in rows.items() if x["rms_deg"] is None and x["blend_rms_deg"] is not None]
        assert "cycle4" in alone
        assert s["n_predicted"] == s["n_simulated"] + len(alone) and s["n_unpredicted"] == s["n"] - s["n_predicted"]
