"""The compiled kernels (core/kernels.py) compute what the numpy paths beside them compute.

Each test runs the library function twice on real capture, with the kernels and with
`kernels.ENABLED` switched off (the numpy path every caller falls back to without numba), and
compares. The fallback's whole splices are checked against the golden frames in
test_golden.py (`test_golden_splices_without_the_compiled_kernels`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core import kernels, kinematics, quat


@pytest.fixture
def numpy_path(monkeypatch):
    """Call fn with the kernels off (the numpy fallback), return its result."""

    def run(fn, *args, **kwargs):
        monkeypatch.setattr(kernels, "ENABLED", False)
        try:
            return fn(*args, **kwargs)
        finally:
            monkeypatch.setattr(kernels, "ENABLED", True)

    return run


def test_the_development_install_has_the_kernels():
    """`make test` installs numba (the `fast` extra): the comparisons below must not compare the
    numpy path with itself."""
    if os.environ.get("MOTIONSPLICE_KERNELS", "").lower() == "numpy":
        pytest.skip("MOTIONSPLICE_KERNELS=numpy: the fallback is under test")
    assert kernels.ENABLED and kernels.NAME == "numba"


@pytest.fixture(autouse=True)
def _kernels_on(request):
    if not kernels.ENABLED and request.node.name != "test_the_development_install_has_the_kernels":
        pytest.skip("no compiled kernels in this environment")


def test_splices_call_each_kernel_with_the_one_signature_warm_loads():
    """A kernel called with a new argument type (a read-only view is one) compiles again, for
    seconds, in the middle of a request: every wrapper passes writeable contiguous arrays."""
    from motionsplice.data.builtin.database import build_builtin_database
    from motionsplice.method.request import request_from_json
    from motionsplice.method.splicer import Splicer

    kernels.warm()
    dispatchers = {name: getattr(kernels, name) for name in dir(kernels) if name.endswith("_kernel")}
    assert len(dispatchers) == 6
    splicer = Splicer(build_builtin_database())
    for body in (
        {"locomotion": "walk", "left": {"action": "reach", "target": [0.6, 1.35, 2.0]}, "right": {"action": "drink"}},
        {"locomotion": "run", "left": {"action": "reach", "target": [0.5, 1.3, 6.0]}},
        {"locomotion": "idle", "right": {"action": "punch"}, "character": {"height_m": 1.6}},
    ):
        request = request_from_json({**body, "on_unreachable": "clamp"})
        result = splicer.splice(request)
        splicer.resplice(request, result, 60, "left", [0.55, 1.25, 2.6])
    signatures = {name: len(d.signatures) for name, d in dispatchers.items()}
    assert signatures == dict.fromkeys(dispatchers, 1), signatures


def test_forward_kinematics_equals_the_numpy_paths(cmu_clips, numpy_path):
    """Whole clips (the row path), a few poses (the matrix path), per-frame offsets and chains."""
    for clip in cmu_clips.values():
        sk = clip.skeleton
        for frames in (slice(0, 3), slice(None)):
            rot, root = clip.local_rot[frames], clip.root_pos[frames]
            got = kinematics.forward_kinematics(sk.parents, root, rot, sk.offsets)
            want = numpy_path(kinematics.forward_kinematics, sk.parents, root, rot, sk.offsets)
            np.testing.assert_allclose(got[0], want[0], atol=1e-12)
            np.testing.assert_allclose(got[1], want[1], atol=1e-12)
        per_frame = np.broadcast_to(sk.offsets, (5, *sk.offsets.shape)) * np.linspace(0.9, 1.1, 5)[:, None, None]
        got = kinematics.forward_kinematics(sk.parents, clip.root_pos[:5], clip.local_rot[:5], per_frame)
        want = numpy_path(kinematics.forward_kinematics, sk.parents, clip.root_pos[:5], clip.local_rot[:5], per_frame)
        np.testing.assert_allclose(got[0], want[0], atol=1e-12)
        hand = int(np.argmax([len(sk.chain(j)) for j in range(sk.num_joints)]))
        got = clip.joint_transforms([hand, 0])
        want = numpy_path(clip.joint_transforms, [hand, 0])
        np.testing.assert_allclose(got[0], want[0], atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def test_quaternion_kernels_equal_the_numpy_paths(cmu_clips, numpy_path):
    """mul, rotate, slerp, rotation vectors, continuity: real rotations, the shapes the library
    broadcasts (one quaternion against a clip, a time per frame against its joints)."""
    clip = cmu_clips["131_01"]
    q = clip.local_rot[:200]
    other = clip.local_rot[200:400]
    one = q[0, 3]
    vectors = clip.root_pos[:200, None, :] - clip.root_pos[0]
    t = np.linspace(-0.1, 1.1, 200)[:, None]
    cases = [
        (quat.mul, (q, other)),
        (quat.mul, (one, q)),
        (quat.mul, (q[:, :1], other)),
        (quat.rotate, (q, vectors)),
        (quat.rotate, (one, vectors[:, 0])),
        (quat.slerp, (q, other, t)),
        (quat.slerp, (q, -other, 0.3)),
        (quat.slerp, (q, q, t)),  # no angle: the linear limit
        (quat.to_rotvec, (np.concatenate([q, -q, [[[0.0, 0.0, 0.0, 1.0]] * q.shape[1]]]),)),
        (quat.from_rotvec, (np.concatenate([quat.to_rotvec(q), np.zeros((1, q.shape[1], 3))]),)),
        (quat.make_continuous, (q * np.where(np.arange(200) % 7 < 3, -1.0, 1.0)[:, None, None],)),
        (quat.make_continuous, (np.swapaxes(-q, 0, 1), 1)),
    ]
    for fn, args in cases:
        got, want = fn(*args), numpy_path(fn, *args)
        assert got.shape == want.shape, fn.__name__
        np.testing.assert_allclose(got, want, atol=1e-12, err_msg=fn.__name__)


def test_weighted_average_kernel_equals_the_numpy_path(cmu_clips, numpy_path):
    """Four 20-frame windows of each take: certified sums and iterated means alike."""
    rng = np.random.default_rng(2)
    for clip in cmu_clips.values():
        starts = rng.choice(clip.num_frames - 20, size=4, replace=False)
        q = clip.local_rot[starts[:, None] + np.arange(20)]
        w = rng.dirichlet(np.ones(4))
        np.testing.assert_allclose(quat.weighted_average(q, w), numpy_path(quat.weighted_average, q, w), atol=1e-12)
        one = np.array([0.0, 0.0, 1.0, 0.0])
        np.testing.assert_allclose(quat.weighted_average(q[:1], w[:1]), quat.canonical(q[0]), atol=1e-15)
        assert np.allclose(quat.weighted_average(np.stack([one, one]), np.array([0.5, 0.5])), one)


def test_two_bone_ik_kernel_equals_the_numpy_path(cmu_clips, numpy_path):
    """Arms of a real take toward targets near and out of reach, straight limbs, a pole and a
    hinge limit (the database's legs)."""
    clip = cmu_clips["16_21"]
    sk = clip.skeleton
    wrist = sk.names.index("LeftHand")
    elbow = int(sk.parents[wrist])
    shoulder = int(sk.parents[elbow])
    pos = clip.global_positions()
    root, mid, end = pos[:, shoulder], pos[:, elbow], pos[:, wrist]
    rng = np.random.default_rng(4)
    target = end + rng.normal(scale=0.2, size=end.shape)
    target[:10] = root[:10] + 5.0  # out of reach
    end = end.copy()
    end[10:15] = mid[10:15] + (mid[10:15] - root[10:15])  # straight
    pole = np.broadcast_to([0.0, 0.0, 1.0], root.shape)
    cases = (
        {},
        {"pole": pole, "min_inner_rad": 0.4},  # one pole per limb
        {"pole": np.array([0.3, 0.0, 1.0])},  # one for all
        {"bend_axis_hint": np.array([0.0, 1.0, 0.0])},
        {"bend_axis_hint": np.tile([0.0, 0.6, 0.8], (len(root), 1))},
    )
    for kwargs in cases:
        got = kinematics.two_bone_ik(root, mid, end, target, **kwargs)
        want = numpy_path(kinematics.two_bone_ik, root, mid, end, target, **kwargs)
        np.testing.assert_allclose(got[0], want[0], atol=1e-12)
        np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def test_inertialization_kernel_equals_the_numpy_path(cmu_clips, numpy_path):
    """A switch between two real takes, with one to three frames before it, one to many after, one
    duration or one per joint, the measured acceleration or Bollo's."""
    from motionsplice.method.inertialization import inertialize_rotations

    walk, other = cmu_clips["16_21"].local_rot, cmu_clips["131_01"].local_rot
    joints = min(walk.shape[1], other.shape[1])
    for before in (1, 2, 3):
        for after in (1, 2, 40):
            for duration in (0.3, np.linspace(0.02, 0.6, joints)):
                for match in (True, False):
                    args = (walk[100 - before : 100, :joints], other[200 : 200 + after, :joints], 60.0, duration, match)
                    got, want = inertialize_rotations(*args), numpy_path(inertialize_rotations, *args)
                    np.testing.assert_allclose(got[0], want[0], atol=1e-12)
                    np.testing.assert_allclose(got[1], want[1], atol=1e-12)


def test_a_read_only_numba_cache_is_copied_where_numba_can_write(tmp_path):
    """The image's baked cache under a read-only root filesystem: numba would refuse it (it caches
    only where it can write) and compile every kernel again, about 8 s a process."""
    baked = tmp_path / "baked"
    (baked / "core_0123").mkdir(parents=True)  # numba keeps a folder per source folder
    (baked / "core_0123" / "kernels.nbi").write_bytes(b"index")
    for path in (baked / "core_0123" / "kernels.nbi", baked / "core_0123", baked):
        path.chmod(0o555 if path.is_dir() else 0o444)  # as the image has it
    environ = {"NUMBA_CACHE_DIR": str(baked)}
    copy = kernels.usable_cache_dir(environ, writable=lambda path: False)
    assert copy is not None and environ["NUMBA_CACHE_DIR"] == copy != str(baked)
    assert (Path(copy) / "core_0123" / "kernels.nbi").read_bytes() == b"index"
    for path in (Path(copy), Path(copy) / "core_0123", Path(copy) / "core_0123" / "kernels.nbi"):
        assert path.stat().st_mode & 0o200, f"{path} is not writable: numba would not use it"
    writable = {"NUMBA_CACHE_DIR": str(baked)}
    assert kernels.usable_cache_dir(writable, writable=lambda path: True) is None
    assert writable["NUMBA_CACHE_DIR"] == str(baked)
    assert kernels.usable_cache_dir({}) is None


def test_the_kernel_paths_refuse_shapes_numpy_would_refuse():
    """A compiled kernel takes its arrays' sizes on trust (it would read past them): the wrappers
    raise where the numpy paths raise, and where those misread quietly (a quaternion rotating a
    quaternion, fewer parents than joints)."""
    q, v = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)), np.zeros((5, 3))
    for call in (
        lambda: quat.mul(q, v),
        lambda: quat.rotate(v, v),
        lambda: quat.rotate(q, q),
        lambda: quat.slerp(q[0], q, np.linspace(0, 1, 5)),
        lambda: quat.weighted_average(q[:, None], np.ones(3)),
        lambda: quat.to_rotvec(v),
        lambda: quat.from_rotvec(q),
        lambda: kinematics.two_bone_ik(q, q, q, q),
        lambda: kinematics.forward_kinematics(np.array([-1, 0]), v, q[:, None].repeat(3, axis=1), np.zeros((3, 3))),
        lambda: kinematics.forward_kinematics(np.array([-1, 0]), v, q[:, None].repeat(2, axis=1), np.zeros((2, 2, 3))),
    ):
        with pytest.raises(ValueError):
            call()
    assert quat.make_continuous(np.zeros((0, 3, 4))).shape == (0, 3, 4)


def test_bvh_decimal_kernel_equals_the_numpy_fast_path(cmu_dir, numpy_path):
    """The motion tables of the CMU takes, and bodies either path must decline (loadtxt reads or
    refuses those): the same values bit for bit, or the same refusal."""
    from motionsplice.core.bvh import _parse_motion_fast

    bodies = []
    for path in sorted(cmu_dir.glob("*.bvh")):
        data = path.read_bytes()
        body = data[data.index(b"\n", data.index(b"Frame Time")) + 1 :]
        frames, width = body.count(b"\n"), len(body.split(b"\n", 1)[0].split())
        bodies.append((body, frames, width))
        assert _parse_motion_fast(body, frames, width) is not None, path.name  # read, not declined
    declined = (b"1 2\n3 4 5\n", b"1 2\r3 4\n", b"1\r 2\n3 4\n", b"1-2 3\n4 5\n", b"1e3 3\n4 5\n", b"1..2 3\n4 5\n")
    bodies += [(bad, 2, 2) for bad in (*declined, b"- 3\n4 5\n")]
    bodies.append((b"\n-0.0 .5\r\n\n 5. +3\t\r\n-.25 007", 3, 2))  # no newline at the end
    for body, frames, width in bodies:
        got, want = _parse_motion_fast(body, frames, width), numpy_path(_parse_motion_fast, body, frames, width)
        assert (got is None) == (want is None), body[:40]
        if got is not None:
            assert got.tobytes() == want.tobytes()
