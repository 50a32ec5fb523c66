"""Time normalisation, blending, the apex evaluator, pseudo-blending / IPB / inverse blending, touch-up.

Examples are reaches made on a real rig: the standing pose of CMU 79_38 (frame 1), its arm
driven by two-bone IK to jittered-grid targets in front of the shoulder, with a small trunk
lean, eased in and out over 36-48 frames with the apex at 45-65 % (so time normalisation has
work to do). When the built-in database exists, the convergence tests also run on it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, partition_skeleton
from motionsplice.core.clip import Clip, from_character_frame
from motionsplice.core.kinematics import two_bone_ik
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import ActionExample
from motionsplice.method import pseudo_blending as pb
from motionsplice.method.action_space import ActionSpace, clip_character_frame

TARGET_COUNT = 20
# "Interior": blends cannot reach all the way to the hull's faces (the blended hand bulges off
# them), so targets keep this distance from the surface; bench/ipb.py also reports margin 0.
INTERIOR_MARGIN_M = 0.02


def reach_examples(
    base: Clip, frame: int, partition: BodyPartition, hand: str, seed: int, grid=(6, 6, 5)
) -> list[ActionExample]:
    """Reach examples on base's rig: IK to jittered grid targets (shoulder-relative, character frame)."""
    rng = np.random.default_rng(seed)
    sk = base.skeleton
    side = 1.0 if hand == "left" else -1.0
    hand_j = partition.hand(hand)
    fore_j = int(sk.parents[hand_j])
    upper_j = int(sk.parents[fore_j])
    spine_j = int(sk.parents[sk.parents[upper_j]])  # the trunk joint the clavicle hangs from
    assert spine_j in partition.trunk
    pose = base.local_rot[frame]
    one = base.slice(frame, frame + 1)
    pos0, rot0 = (a[0] for a in one.global_transforms())
    _, heading = clip_character_frame(base, frame, partition)
    arm = np.linalg.norm(pos0[fore_j] - pos0[upper_j]) + np.linalg.norm(pos0[hand_j] - pos0[fore_j])
    lo, hi = np.array([-0.1, -0.35, 0.2]), np.array([0.4, 0.25, 0.5])
    cells = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in grid], indexing="ij"), -1).reshape(-1, 3)
    step = 1.0 / (np.array(grid) - 1)
    out = []
    for cell in cells:
        u = np.clip(cell + rng.uniform(-0.3, 0.3, 3) * step, 0, 1)  # jitter; the box faces stay planar
        rel = (lo + u * (hi - lo)) * np.array([side, 1, 1])
        if np.linalg.norm(rel) >= 0.92 * arm:
            continue
        target = pos0[upper_j] + quat.rotate(heading, rel)
        rot = pose.copy()
        lean = quat.from_rotvec(quat.rotate(heading, np.array([-0.25 * rel[2], 0.4 * rel[0], 0.0])))
        parent = rot0[sk.parents[spine_j]]
        rot[spine_j] = quat.mul(quat.mul(quat.conj(parent), quat.mul(lean, parent)), pose[spine_j])
        p, g = (a[0] for a in Clip(sk, base.root_pos[frame : frame + 1], rot[None], 60.0).global_transforms())
        pole = quat.rotate(heading, [0.5 * side, -1.0, -0.3])
        d_sh, d_el = two_bone_ik(p[upper_j], p[fore_j], p[hand_j], target, pole=pole)
        par = g[sk.parents[upper_j]]
        rot[upper_j] = quat.mul(quat.mul(quat.conj(par), quat.mul(d_sh, par)), rot[upper_j])
        rot[fore_j] = quat.mul(quat.mul(quat.conj(g[upper_j]), quat.mul(d_el, g[upper_j])), rot[fore_j])
        frames = int(rng.integers(36, 49))
        apex = round(frames * rng.uniform(0.45, 0.65))
        t = np.arange(frames)
        ease = np.where(t <= apex, t / apex, (frames - 1 - t) / (frames - 1 - apex))
        ease = (0.5 - 0.5 * np.cos(np.pi * ease))[:, None, None]
        shape = (frames, *pose.shape)
        seq = quat.slerp(np.broadcast_to(pose, shape), np.broadcast_to(rot, shape), ease)
        root = np.repeat(base.root_pos[frame][None], frames, axis=0)
        out.append(ActionExample(Clip(sk, root, seq, 60.0), apex, f"reach{len(out)}"))
    return out


@pytest.fixture(scope="module")
def base(cmu_clips) -> Clip:
    return cmu_clips["79_38"].slice(1).resample(60.0)


@pytest.fixture(scope="module")
def partition(base) -> BodyPartition:
    return partition_skeleton(base.skeleton)


@pytest.fixture(scope="module", params=["right", "left"])
def reach(request, base, partition):
    hand = request.param
    examples = reach_examples(base, 0, partition, hand, seed=7)
    space = ActionSpace.from_examples(examples, partition, hand)
    stack = pb.time_normalize(examples)
    return hand, examples, space, stack


# -- time normalisation and blending ---------------------------------------------------------------


def test_time_normalize_aligns_start_apex_end_exactly(reach):
    _hand, examples, _, stack = reach
    assert stack.local_rot.shape == (len(examples), stack.num_frames, examples[0].clip.skeleton.num_joints, 4)
    assert stack.root_pos.shape == (len(examples), stack.num_frames, 3)
    lengths = [e.clip.num_frames for e in examples]
    assert min(lengths) <= stack.num_frames <= max(lengths)
    for k, e in enumerate(examples):
        for common, own in ((0, 0), (stack.apex_frame, e.apex_frame), (-1, -1)):
            same = np.abs(np.sum(stack.local_rot[k, common] * e.clip.local_rot[own], axis=-1))
            np.testing.assert_allclose(same, 1.0, atol=1e-12)
            np.testing.assert_allclose(stack.root_pos[k, common], e.clip.root_pos[own], atol=1e-12)


def test_time_warp_is_monotonic_and_piecewise_linear():
    where = pb.time_warp_positions(41, 20, 61, 40)
    assert where[0] == 0 and where[20] == 40 and where[-1] == 60
    assert np.all(np.diff(where) > 0)
    np.testing.assert_allclose(np.diff(where[:21]), 2.0)
    np.testing.assert_allclose(np.diff(where[20:]), 1.0)


def test_one_hot_weights_reproduce_each_example(reach, partition):
    hand, examples, space, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    for k in (0, len(examples) // 2, len(examples) - 1):
        w = np.zeros(len(examples))
        w[k] = 1.0
        np.testing.assert_allclose(evaluator(w), space.vertices[k], atol=1e-9)
        blended = pb.blend_clip(stack, w)
        assert blended.apex_frame == stack.apex_frame
        np.testing.assert_allclose(blended.clip.local_rot, stack.local_rot[k], atol=1e-12)
        # the blended clip's apex pose is the example's own apex pose
        own = examples[k].clip.slice(examples[k].apex_frame, examples[k].apex_frame + 1).global_positions()
        got = blended.clip.slice(stack.apex_frame, stack.apex_frame + 1).global_positions()
        np.testing.assert_allclose(got, own, atol=1e-9)


def test_evaluator_equals_full_fk_of_the_blended_clip(reach, partition):
    hand, examples, _space, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    rng = np.random.default_rng(3)
    for _ in range(5):
        w = np.zeros(len(examples))
        idx = rng.choice(len(examples), 4, replace=False)
        w[idx] = rng.dirichlet(np.ones(4))
        blended = pb.blend_clip(stack, w)
        origin, heading = clip_character_frame(blended.clip, blended.apex_frame, partition)
        full = blended.clip.slice(blended.apex_frame, blended.apex_frame + 1).global_positions()[0]
        world = from_character_frame(evaluator(w), origin, heading)
        np.testing.assert_allclose(world, full[partition.hand(hand)], atol=1e-9)


def test_blend_of_two_is_between_them(reach):
    _, examples, _, stack = reach
    w = np.zeros(len(examples))
    w[[0, 1]] = 0.5
    pose = pb.blend_pose(stack, w, stack.apex_frame)[1]
    a, b = stack.local_rot[0, stack.apex_frame], stack.local_rot[1, stack.apex_frame]
    np.testing.assert_allclose(quat.angle_between(pose, a), quat.angle_between(pose, b), atol=1e-9)
    # equal weights: the geodesic midpoint (arccos resolves ~1e-8 rad near identical joints)
    np.testing.assert_allclose(quat.angle_between(pose, a) * 2, quat.angle_between(a, b), atol=1e-6)


def test_blend_is_continuous_where_a_weight_reaches_zero(reach, partition):
    hand, examples, _, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)

    def weights(eps: float) -> np.ndarray:
        w = np.zeros(len(examples))
        w[[0, 1, 2]] = 0.7 - eps, 0.3, eps
        return w

    # two active examples (a tetrahedron's edge) must give the limit of three
    np.testing.assert_allclose(evaluator(weights(1e-9)), evaluator(weights(0.0)), atol=1e-6)


def test_time_normalize_honours_frame_count_and_apex_fraction(reach):
    _, examples, _, _ = reach
    stack = pb.time_normalize(examples[:5], frame_count=61, apex_fraction=0.25)
    assert stack.num_frames == 61 and stack.apex_frame == 15
    for k, e in enumerate(examples[:5]):
        same = np.abs(np.sum(stack.local_rot[k, 15] * e.clip.local_rot[e.apex_frame], axis=-1))
        np.testing.assert_allclose(same, 1.0, atol=1e-12)


def test_blended_clip_is_continuous_and_unit(reach):
    _, examples, _, stack = reach
    w = np.random.default_rng(8).dirichlet(np.ones(len(examples)))
    clip = pb.blend_clip(stack, w).clip
    np.testing.assert_allclose(np.linalg.norm(clip.local_rot, axis=-1), 1.0, atol=1e-9)
    assert np.all(np.sum(clip.local_rot[1:] * clip.local_rot[:-1], axis=-1) > 0.99)  # no sign flips, no jumps


def test_context_from_clip_reproduces_the_vertices(reach, partition):
    hand, examples, space, stack = reach
    context = pb.context_from_clip(examples[3].clip, examples[3].apex_frame, partition)
    evaluator = pb.make_apex_evaluator(stack, partition, hand, context)
    for k in (3, 9):  # every example stands on the same root, so each lands on its own vertex
        w = np.zeros(len(examples))
        w[k] = 1.0
        np.testing.assert_allclose(evaluator(w), space.vertices[k], atol=1e-9)
    world = pb.context_from_clip(examples[3].clip, examples[3].apex_frame, partition, in_character_frame=False)
    np.testing.assert_allclose(world.root_pos, examples[3].clip.root_pos[examples[3].apex_frame])


def test_bad_inputs_raise_blending_errors(reach, base, partition):
    hand, examples, space, stack = reach
    with pytest.raises(pb.BlendingError, match="one entry per example"):
        pb.blend_clip(stack, np.ones(3))
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    with pytest.raises(pb.BlendingError, match="unknown blending method"):
        pb.solve_blend(space, evaluator, space.vertices.mean(axis=0), method="magic")
    with pytest.raises(pb.BlendingError, match="finite"):
        pb.solve_blend(space, evaluator, [np.nan, 0, 0])
    other = Skeleton(("root", "a"), [-1, 0], np.zeros((2, 3)))
    stranger = ActionExample(Clip(other, np.zeros((5, 3)), np.tile(quat.IDENTITY, (5, 2, 1)), 60.0), 2, "x")
    with pytest.raises(pb.BlendingError, match="another skeleton"):
        pb.time_normalize([examples[0], stranger])
    with pytest.raises(pb.BlendingError, match="no examples"):
        pb.time_normalize([])


# -- solvers on the synthetic real-rig space -------------------------------------------------------


@pytest.fixture(scope="module")
def solved(reach, partition):
    hand, _examples, space, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    targets = space.sample_interior(TARGET_COUNT, 11, INTERIOR_MARGIN_M)
    results = {method: [pb.solve_blend(space, evaluator, t, method=method) for t in targets] for method in pb.METHODS}
    return targets, results


def test_default_method_converges_fast_on_interior_targets(solved):
    _, results = solved
    runs = results[pb.DEFAULT_METHOD]
    converged = [r for r in runs if r.converged]
    assert len(converged) >= 19, [round(r.final_error_m * 1000, 2) for r in runs]
    assert np.mean([r.iterations for r in runs]) < 7.0  # the paper needs ~7
    for r in converged:
        assert r.final_error_m <= max(0.01 * r.initial_error_m, pb.DEFAULT_MIN_ERROR_M)
        assert r.history_m[0] == r.initial_error_m and len(r.history_m) == r.iterations + 1


def test_iterative_methods_beat_plain_pseudo_blending(solved):
    _, results = solved
    plain = np.array([r.final_error_m for r in results["pseudo"]])
    assert np.all(plain > 1e-3)  # joint rotations do not blend linearly: plain blending misses
    for method in ("ipb", "shift", "secant", "inverse"):
        final = np.array([r.final_error_m for r in results[method]])
        assert np.mean(final) < 0.5 * np.mean(plain), method
    assert np.mean([r.final_error_m for r in results["secant"]]) < 0.05 * np.mean(plain)


def test_paper_ipb_reduces_error_and_reports_consistently(solved):
    targets, results = solved
    runs = results["ipb"]
    assert sum(r.final_error_m < 0.5 * r.initial_error_m for r in runs) >= 15
    for r, target in zip(runs, targets, strict=True):
        np.testing.assert_allclose(np.linalg.norm(r.achieved - target), r.final_error_m, atol=1e-12)
        assert r.weights.shape == (results["pseudo"][0].weights.shape[0],)
        assert np.all(r.weights >= 0) and abs(r.weights.sum() - 1) < 1e-9
        assert r.final_error_m == min(r.history_m)


def test_inverse_blending_converges(solved):
    _, results = solved
    runs = results["inverse"]
    assert sum(r.converged for r in runs) >= 18
    assert all(r.evaluations > r.iterations for r in runs if r.iterations > 0)  # gradients cost evaluations


def test_result_dict_is_json_ready(solved):
    _, results = solved
    data = json.loads(json.dumps(results["secant"][0].to_dict()))
    for key in ("iterations", "initial_error_m", "final_error_m", "converged", "weights", "method"):
        assert key in data
    assert data["method"] == "secant"


# -- context ---------------------------------------------------------------------------------------


def _root_in_character_frame(example: ActionExample, partition) -> tuple[np.ndarray, np.ndarray]:
    frame = example.apex_frame
    origin, heading = clip_character_frame(example.clip, frame, partition)
    root = quat.rotate(quat.conj(heading), example.clip.root_pos[frame] - origin)
    return root, quat.mul(quat.conj(heading), example.clip.local_rot[frame, 0])


@pytest.mark.parametrize("rotvec", [(0.0, 0.5, 0.0), (0.3, 0.0, 0.0), (0.1, -0.4, 0.2)])
def test_rotated_pelvis_context_moves_the_hand_and_ipb_still_hits(reach, partition, rotvec):
    hand, examples, space, stack = reach
    root_pos, root_rot = _root_in_character_frame(examples[0], partition)
    displacement = quat.from_rotvec(np.array(rotvec))  # Pq: pelvis turned/tilted about itself
    context = pb.BlendContext(root_pos=root_pos, root_rot=quat.mul(displacement, root_rot))
    evaluator = pb.make_apex_evaluator(stack, partition, hand, context)
    # all examples share the standing root, so one-hot blends give the rotated vertices exactly
    for k in (0, 5):
        w = np.zeros(len(examples))
        w[k] = 1.0
        expected = root_pos + quat.rotate(displacement, space.vertices[k] - root_pos)
        np.testing.assert_allclose(evaluator(w), expected, atol=1e-9)
    moved = space.transformed(displacement, root_pos)  # the second hand's hull, Sec. 4.1
    np.testing.assert_allclose(moved.vertices[5], expected, atol=1e-9)
    for target in moved.sample_interior(5, 5, INTERIOR_MARGIN_M):
        result = pb.solve_blend(moved, evaluator, target)
        assert result.converged, result.history_m
        plain_ev = pb.make_apex_evaluator(stack, partition, hand)
        assert np.linalg.norm(plain_ev(result.weights) - target) > 10 * result.final_error_m


def test_trunk_context_changes_the_hand(reach, partition):
    hand, examples, space, stack = reach
    root_pos, root_rot = _root_in_character_frame(examples[0], partition)
    trunk = np.asarray(partition.trunk)

    def keep(apex, reference):
        return apex

    def bend(apex, reference):  # the lower back bends forward 17 degrees in context
        out = np.array(apex, copy=True)
        out[..., trunk[0], :] = quat.mul(quat.from_rotvec(np.array([0.3, 0.0, 0.0])), out[..., trunk[0], :])
        return out

    same = pb.make_apex_evaluator(stack, partition, hand, pb.BlendContext(root_pos, root_rot, keep))
    leaning = pb.make_apex_evaluator(stack, partition, hand, pb.BlendContext(root_pos, root_rot, bend))
    w = np.zeros(len(examples))
    w[0] = 1.0
    np.testing.assert_allclose(same(w), space.vertices[0], atol=1e-9)
    assert np.linalg.norm(leaning(w) - space.vertices[0]) > 0.05


# -- the hold's bounded correction (contact.track_target) -------------------------------------------


def test_track_target_closes_a_small_residual_within_bounds(reach, partition):
    from motionsplice.method.contact import effector_for, track_target

    hand, _examples, space, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    target = space.sample_interior(1, 2, INTERIOR_MARGIN_M)[0]
    plain = pb.pseudo_blend(space, evaluator, target)
    blended = pb.blend_clip(stack, plain.weights)
    origin, heading = clip_character_frame(blended.clip, blended.apex_frame, partition)
    world_target = from_character_frame(target, origin, heading)
    wrist = effector_for(stack.skeleton, partition, hand, "wrist")
    apex = blended.apex_frame
    # max_dwell 0: only what blending left at the contact (the hand passes through the target)
    clip, report = track_target(blended.clip, partition, hand, wrist, world_target, (apex, apex), 12, 10.0, max_dwell=0)
    assert 1e-3 < report.contact_before_m < 0.05
    assert report.max_error_m < 1e-4
    assert not report.limited and report.max_shoulder_deg <= 10 and report.max_elbow_deg <= 10
    assert report.dwell == 0.0
    changed = np.nonzero(np.any(np.abs(clip.local_rot - blended.clip.local_rot) > 1e-12, axis=(0, 2)))[0]
    hand_j = partition.hand(hand)
    assert set(changed) <= {
        int(clip.skeleton.parents[hand_j]),
        int(clip.skeleton.parents[clip.skeleton.parents[hand_j]]),
    }
    far = np.abs(np.arange(clip.num_frames) - apex) > 12
    np.testing.assert_array_equal(clip.local_rot[far], blended.clip.local_rot[far])
    # stopping the hand on the target as well, while the reach moves on through the ramps, needs
    # more than 10 deg: the dwell is made shallower as a whole, and the report says so
    _clip, stopping = track_target(blended.clip, partition, hand, wrist, world_target, (apex, apex), 12, 10.0)
    assert stopping.limited and 0.0 < stopping.dwell < 1.0 and stopping.max_error_m < 1e-4
    assert stopping.max_shoulder_deg <= 10 + 1e-9 and stopping.max_elbow_deg <= 10 + 1e-9
    # ...and as deep as the bound allows: its largest turn comes within a degree of the bound
    assert max(stopping.max_shoulder_deg, stopping.max_elbow_deg) > 9.0


def test_a_hold_is_shortened_about_the_contact_only_as_far_as_the_bound_needs(reach, partition):
    """Holding the hand still for 41 frames while the reach moves on needs more than 20 deg: the
    hold is cut to the longest one about the contact that fits (one frame more on each side does
    not), at the full dwell."""
    from motionsplice.method.contact import effector_for, track_target

    hand, _examples, space, stack = reach
    evaluator = pb.make_apex_evaluator(stack, partition, hand)
    target = space.sample_interior(1, 2, INTERIOR_MARGIN_M)[0]
    blended = pb.blend_clip(stack, pb.pseudo_blend(space, evaluator, target).weights)
    origin, heading = clip_character_frame(blended.clip, blended.apex_frame, partition)
    world_target = from_character_frame(target, origin, heading)
    wrist = effector_for(stack.skeleton, partition, hand, "wrist")
    apex = blended.apex_frame

    def track(first: int, last: int):
        return track_target(blended.clip, partition, hand, wrist, world_target, (first, last), 12, 20.0)[1]

    report = track(apex - 20, apex + 20)
    first, last = report.frames
    assert report.limited and report.dwell == 1.0 and apex - 20 < first <= apex <= last < apex + 20
    assert last - apex == apex - first  # about the contact
    exactly = track(first, last)
    assert not exactly.limited and exactly.frames == (first, last)  # what was kept fits...
    wider = track(first - 1, last + 1)
    assert wider.limited and wider.frames == (first, last)  # ...and one frame more does not


def test_the_holds_ease_is_flat_to_the_second_derivative_at_both_ends():
    """smoother_ramp, the hold's ease: 0 to 1 with zero slope and curvature at both ends, so the
    hand's goal gets no step in velocity or acceleration where an ease starts or ends."""
    from motionsplice.method.contact import smoother_ramp

    h = 1e-3
    assert smoother_ramp(np.array(0.0)) == 0.0 and smoother_ramp(np.array(1.0)) == 1.0
    # within h of an end it moves by O(h^3), not O(h^2) (smoothstep's 3 h^2: a step in acceleration)
    assert smoother_ramp(np.array(h)) < 20 * h**3 and 1.0 - smoother_ramp(np.array(1.0 - h)) < 20 * h**3
    xs = np.linspace(0.0, 1.0, 101)
    assert np.all(np.diff(smoother_ramp(xs)) >= 0) and smoother_ramp(np.array(0.5)) == pytest.approx(0.5)


def test_track_target_is_bounded_for_a_large_residual(reach, partition):
    from motionsplice.method.contact import effector_for, track_target

    hand, examples, _space, stack = reach
    clip = examples[0].clip
    frame = examples[0].apex_frame
    wrist = effector_for(stack.skeleton, partition, hand, "wrist")
    target = wrist.of_clip(clip.slice(frame, frame + 1))[0] + np.array([0.0, 0.3, 0.0])
    _out, report = track_target(clip, partition, hand, wrist, target, (frame, frame), 12, 10.0)
    assert report.limited
    assert report.max_shoulder_deg <= 10.0 + 1e-9 and report.max_elbow_deg <= 10.0 + 1e-9
    assert report.max_error_m < report.contact_before_m


# -- the built-in database (when it exists) --------------------------------------------------------


@pytest.fixture(scope="module")
def builtin_reach():
    try:
        from motionsplice.data.builtin.database import build_builtin_database
    except ImportError:
        pytest.skip("built-in database not available yet")
    db = build_builtin_database()
    out = []
    for hand in ("left", "right"):
        action = db.actions.get(hand, {}).get("reach")
        if action is None or len(action.examples) < 5:
            pytest.skip(f"built-in database has no {hand} reach space")
        space = ActionSpace.from_action(action, db.partition)
        stack = pb.time_normalize(action.examples)
        out.append((hand, space, pb.make_apex_evaluator(stack, db.partition, hand)))
    return out


def test_builtin_reach_space_converges_on_reachable_targets(builtin_reach):
    for hand, space, evaluator in builtin_reach:
        targets = pb.sample_blend_reachable(space, evaluator, TARGET_COUNT, seed=11)
        runs = [pb.solve_blend(space, evaluator, t) for t in targets]
        assert sum(r.converged for r in runs) >= 19, (hand, [round(r.final_error_m * 1e3, 2) for r in runs])
        assert np.mean([r.iterations for r in runs]) < 7.0
        plain = [pb.pseudo_blend(space, evaluator, t).final_error_m for t in targets]
        assert np.mean([r.final_error_m for r in runs]) < 0.05 * np.mean(plain)


def test_builtin_reach_space_converges_on_uniform_interior_targets(builtin_reach):
    # uniform targets fill the whole hull, so this holds only if the examples leave no part of
    # the hull's interior that no blend reaches (the goal: 19 of 20, fewer than 7 iterations)
    for hand, space, evaluator in builtin_reach:
        targets = space.sample_interior(TARGET_COUNT, 11, INTERIOR_MARGIN_M)
        runs = [pb.solve_blend(space, evaluator, t) for t in targets]
        assert sum(r.converged for r in runs) >= 19, (hand, [round(r.final_error_m * 1e3, 2) for r in runs])
        assert np.mean([r.iterations for r in runs]) < 7.0, hand


def _first_stall(history: list[float], window: int, gain: float) -> int | None:
    """Where the stall rule stops a search with this error history: the first evaluation after
    `window` evaluations that lowered the best error by less than `gain` of it, that is a step
    taken (not above the error of the point it came from: the secant backs off those) or ends
    `window` trials backed off in a row."""
    best = np.minimum.accumulate(history)
    current, taken = history[0], [True]
    for i in range(1, len(history)):
        taken.append(history[i] <= current)
        current = history[i] if taken[-1] else current
        if i >= window and best[i] > (1 - gain) * best[i - window] and (taken[-1] or not any(taken[-window:])):
            return i
    return None


def test_the_secant_stops_where_it_stalls_on_a_target_no_blend_reaches(builtin_reach):
    """Beyond the blends' reach the secant stops once STALL_EVALUATIONS evaluations have lowered
    its best error by less than STALL_GAIN (at a step taken, or after as many trials backed off),
    instead of spending every iteration (what is left is the hold IK's); it returns the best
    blend it found, unconverged."""
    spaces = {hand: (space, evaluator) for hand, space, evaluator in builtin_reach}
    # beyond the mean of the hull's `count` vertices furthest along `direction`: searches that
    # stall after trials backed off in a row, one that gains for a while first, and one that
    # stalls at a step taken with a trial backed off in its window
    cases = (
        ("left", (0, 1, 0), 8, 0.12, "backed off"),
        ("right", (0, 1, 0), 8, 0.12, "backed off"),
        ("right", (0, 1, 0), 5, 0.05, "backed off"),
        ("left", (-1, 0, 0), 3, 0.02, "taken"),
    )
    for hand, direction, count, beyond_m, stop_kind in cases:
        space, evaluator = spaces[hand]
        centre = space.vertices.mean(axis=0)
        edge = space.vertices[np.argsort(space.vertices @ np.array(direction))[-count:]].mean(axis=0)
        target = edge + beyond_m * (edge - centre) / np.linalg.norm(edge - centre)
        stopped = pb.solve_blend(space, evaluator, target, max_iterations=12)
        full = pb.solve_blend(space, evaluator, target, max_iterations=12, stall_evaluations=0)
        assert not stopped.converged and not full.converged
        assert full.evaluations == 13 and stopped.evaluations < full.evaluations, hand
        # at the first stall, not before or after; the same search, cut short
        stall = _first_stall(full.history_m, pb.STALL_EVALUATIONS, pb.STALL_GAIN)
        assert stall is not None and stopped.evaluations == stall + 1, (hand, direction)
        assert stopped.history_m == full.history_m[: stopped.evaluations]
        assert stopped.final_error_m == min(stopped.history_m) < stopped.initial_error_m
        taken = stopped.history_m[-1] == min(stopped.history_m)  # a step taken is the best so far
        assert ("taken" if taken else "backed off") == stop_kind, (hand, direction, stopped.history_m)


def test_a_search_backing_off_a_trial_step_is_not_a_stall(builtin_reach):
    """A target the blends reach, where the secant's third evaluation is a trial it backs off
    from: counting that trial as no progress would stop it at 4.9 mm; it converges."""
    space, evaluator = {hand: (space, ev) for hand, space, ev in builtin_reach}["right"]
    target = space.sample_interior(20, 6, INTERIOR_MARGIN_M)[6]
    result = pb.solve_blend(space, evaluator, target, max_iterations=12)
    history = result.history_m
    assert history[2] > history[1] and history[3] < history[1]  # a trial backed off, then progress
    assert result.converged and result.final_error_m < 1e-3, np.round(np.array(history) * 1e3, 2)
