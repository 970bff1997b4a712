"""MoM's compiled posture model gives the numpy formulation's numbers, bit for bit.

The kernels of ``retarget/modification/_kinbase_kernel.py`` replace the numpy pose and
Jacobian of :class:`KinematicBase` inside Eq. 6 only where they reproduce them exactly
(MoM's results must not depend on which path ran).  Checked here on every kind of
skeleton the test data has (CMU BVH, the ASF with its ``axis`` rotations, mixed rotation
orders, 55 joints with colons, the studio layout with position channels on every joint
and turned ZXY frames), in fixed-root and support mode, one posture and several at once;
and the guard: a kernel that rounds one step differently is not used.  The kernels'
own correctness against an independent FK and finite differences is
``test_mom_core.py::test_kinematic_base_pose_and_jacobian`` (which runs them).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from studio import studio_layout

from retarget import with_units
from retarget.modification import _kinbase
from retarget.modification._kinbase import KinematicBase
from store.formats import load

FILES = {
    "cmu_bvh": "cmu/bvh/02/02_06.bvh",
    "asf_axis": "cmu/asfamc/01_01.amc",
    "mixed_orders": "bvh-quirks/pybvh_mixed_orders.bvh",
    "mixamo_55_joints": "bvh-quirks/bvhtoolbox_mixamo_colons.bvh",
    "studio_layout": "cmu/bvh/02/02_01.bvh",
}


@pytest.fixture(scope="module", params=list(FILES))
def skeleton_case(request, data_dir):
    motion, _ = with_units(load(data_dir / FILES[request.param]))
    if request.param == "studio_layout":
        motion = studio_layout(motion.drop_frames(1)).motion
    return request.param, motion


def _models(motion):
    sk = motion.skeleton
    cols = np.array([c for c, ch in enumerate(motion.channels)
                     if ch.kind == "rotation" and ch.joint != sk.root.name])
    feet = [j for j, jt in enumerate(sk.joints) if "foot" in jt.name.lower() or "toe" in jt.name.lower()]
    return [KinematicBase(sk, None, cols), KinematicBase(sk, feet[0] if feet else len(sk.joints) - 1, cols)]


def _inputs(kb, motion, k, seed):
    rng = np.random.default_rng(seed)
    v = motion.values[rng.integers(0, motion.n_frames, k)].copy()
    v[:, kb.variables] += rng.uniform(-40.0, 40.0, (k, len(kb.variables)))
    sp = None
    if kb.support is not None:
        sp = (Rotation.random(k, random_state=seed).as_matrix(), rng.uniform(-50.0, 50.0, (k, 3)))
    return v, sp


@pytest.mark.parametrize("k", [1, 6])
def test_kernels_equal_the_numpy_path_bit_for_bit(skeleton_case, k):
    name, motion = skeleton_case
    for kb in _models(motion):
        assert kb.compiled() is not None, f"{name}: the kernels differ from the numpy path here"
        v, sp = _inputs(kb, motion, k, seed=7 + k)
        points = np.arange(len(kb.names))
        want_pos, want_rot = kb._numpy_pose(v, sp)
        want_jac = kb._numpy_jacobian(v, want_pos, want_rot, points)
        if k == 1:  # one posture, as Eq. 6 evaluates it (no leading axis)
            pos, rot = kb.pose(v[0], None if sp is None else (sp[0][0], sp[1][0]))
            jac = kb.jacobian(v[0], pos, rot, points)
            want_pos, want_rot, want_jac = want_pos[0], want_rot[0], want_jac[0]
        else:
            pos, rot = kb.pose(v, sp)
            jac = kb.jacobian(v, pos, rot, points)
        # the same bits, not merely close: compare the raw bytes; and the same memory
        # layout (numpy's sums over these arrays downstream depend on the strides)
        for got, want in ((pos, want_pos), (rot, want_rot), (jac, want_jac)):
            assert got.tobytes() == want.tobytes(), name
            assert got.strides == want.strides, name


def test_a_kernel_that_rounds_differently_is_not_used(data_dir, monkeypatch):
    from retarget.modification import _kinbase_kernel as kernels

    motion, _ = with_units(load(data_dir / FILES["cmu_bvh"]))
    exact = kernels.posture_pose

    def one_ulp_off(*args):
        pos, rot = exact(*args)
        pos[..., -1, 0] = np.nextafter(pos[..., -1, 0], np.inf)
        return pos, rot

    monkeypatch.setattr(kernels, "posture_pose", one_ulp_off)
    kb = _models(motion)[0]
    assert kb.compiled() is None
    v, _ = _inputs(kb, motion, 1, seed=3)
    pos, _ = kb.pose(v[0])
    assert pos.tobytes() == kb._numpy_pose(v, None)[0][0].tobytes()
    monkeypatch.setattr(kernels, "posture_pose", exact)
    assert _models(motion)[0].compiled() is kernels


def test_use_kernels_off_is_the_numpy_path(data_dir, monkeypatch):
    motion, _ = with_units(load(data_dir / FILES["cmu_bvh"]))
    monkeypatch.setattr(_kinbase, "USE_KERNELS", False)
    assert _models(motion)[1].compiled() is None
