"""The whole splicer on the built-in database and on the real CMU capture (manifest database)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core.clip import from_character_frame
from motionsplice.data.builtin.database import build_builtin_database
from motionsplice.data.manifest import load_manifest
from motionsplice.errors import RequestError, UnreachableTargetError
from motionsplice.method.request import Character, HandTask, Limits, SpliceRequest, StartPose, request_from_json
from motionsplice.method.retargeting import common_reachable
from motionsplice.method.splice_on_action import joint_angular_speed
from motionsplice.method.splicer import Splicer
from pydantic import ValidationError

REPO = Path(__file__).resolve().parents[1]
CONTACT_TOL_M = 0.02
REPORT_HAND_KEYS = {
    "action",
    "target",
    "reachable",
    "contact_time_s",
    "start_time_s",
    "time_scale",
    "ipb",
    "contact_error_m",
}


@pytest.fixture(scope="module")
def builtin() -> Splicer:
    return Splicer(build_builtin_database())


@pytest.fixture(scope="module")
def cmu(cmu_dir) -> Splicer:
    return Splicer(load_manifest(REPO / "tests" / "data" / "cmu_manifest.toml", root=cmu_dir))


def _plain(splicer: Splicer, locomotion: str, height_m: float = 1.75, **kw):
    return splicer.splice(SpliceRequest(locomotion, character=Character(height_m), **kw)).clip


def _shoulder_height(splicer: Splicer, locomotion: str = "walk", height_m: float = 1.75) -> float:
    clip = _plain(splicer, locomotion, height_m=height_m)
    return float(clip.global_positions()[:, splicer.partition.left_shoulder, 1].mean())


def _hand_at_contact(splicer: Splicer, result, hand: str) -> np.ndarray:
    frame = round(result.report["hands"][hand]["contact_time_s"] * result.clip.fps)
    return result.clip.global_positions()[frame, splicer.partition.hand(hand)]


def _assert_report_complete(report: dict, hands: set[str]) -> None:
    assert {"fps", "frame_count", "hands", "timing_ms"} <= set(report)
    assert set(report["hands"]) == hands
    for info in report["hands"].values():
        assert set(info) >= REPORT_HAND_KEYS
        assert {"iterations", "initial_error_m", "final_error_m", "converged"} <= set(info["ipb"])
    assert {"time_alignment", "layered", "blending", "total"} <= set(report["timing_ms"])
    assert all(v >= 0 for v in report["timing_ms"].values())
    json.dumps(report)  # JSON-ready


def _assert_lower_body_identical(splicer: Splicer, result, base) -> None:
    lower = np.asarray(splicer.partition.lower)
    assert np.array_equal(result.clip.root_pos, base.root_pos)
    assert np.array_equal(result.clip.local_rot[:, lower], base.local_rot[:, lower])


# -- the built-in database -------------------------------------------------------------------------


def test_walk_and_left_reach_beside_the_path_hits_the_target(builtin):
    """Target 0.6 m left of the path at shoulder height, 2 m ahead (beside the character at t_P)."""
    target = np.array([0.6, _shoulder_height(builtin), 2.0])
    result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target)))
    report = result.report
    _assert_report_complete(report, {"left"})
    left = report["hands"]["left"]
    assert left["reachable"] is True
    assert left["contact_error_m"] < CONTACT_TOL_M
    # the contact error is the finished clip's hand-to-target distance, not a solver's number
    assert np.linalg.norm(_hand_at_contact(builtin, result, "left") - target) == pytest.approx(
        left["contact_error_m"], abs=1e-9
    )
    speed = builtin.db.locomotion["walk"].speed_mps
    assert left["contact_time_s"] == pytest.approx(2.0 / speed, abs=0.45)  # when it passes the target
    assert left["start_time_s"] == pytest.approx(left["contact_time_s"] - left["schedule"]["apex_offset_s"])
    assert report["frame_count"] == result.clip.num_frames == 241 and report["fps"] == 60.0
    _assert_lower_body_identical(builtin, result, _plain(builtin, "walk"))


def test_easing_keeps_joint_speeds_within_the_inputs(builtin):
    """No pop: the spliced joints' per-frame angular speeds stay near the locomotion's and action's.

    Upper body only: the lower body is the locomotion's, bit for bit (tested above).
    """
    target = np.array([0.6, _shoulder_height(builtin), 2.0])
    result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target), right=HandTask("drink")))
    base = _plain(builtin, "walk")
    part = builtin.partition
    upper = np.concatenate([part.trunk, part.left_arm, part.right_arm])
    scale = result.report["hands"]["left"]["time_scale"]
    inputs = [joint_angular_speed(base.local_rot[:, upper], 60.0).max()]
    for hand, action in (("left", "reach"), ("right", "drink")):
        for ex in builtin.db.actions[hand][action].examples:
            inputs.append(joint_angular_speed(ex.clip.local_rot[:, upper], ex.clip.fps).max() / scale)
    got = joint_angular_speed(result.clip.local_rot[:, upper], 60.0).max()
    assert got <= 1.25 * max(inputs)
    # ...while a hard switch to the action's first pose at its start would jump beyond that
    start = round(result.report["hands"]["left"]["start_time_s"] * 60) - 1
    hard = base.local_rot[:, upper].copy()
    arm = np.isin(upper, part.left_arm)
    hard[start:, arm] = builtin.db.actions["left"]["reach"].examples[0].clip.local_rot[0, upper[arm]]
    assert joint_angular_speed(hard, 60.0).max() > got


def test_both_hands_left_reach_and_right_drink_or_punch(builtin):
    shoulder = _shoulder_height(builtin)
    target = np.array([0.6, shoulder, 2.0])
    drink = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target), right=HandTask("drink")))
    _assert_report_complete(drink.report, {"left", "right"})
    left, right = drink.report["hands"]["left"], drink.report["hands"]["right"]
    assert left["contact_error_m"] < CONTACT_TOL_M
    assert right["target"] is None and right["contact_error_m"] is None and right["reachable"] is True
    assert right["start_time_s"] == pytest.approx(0.5, abs=1 / 60)  # gesture default start
    assert left["time_scale"] == right["time_scale"]  # one tempo for both hands (Sec. 3.3)
    # the right arm really performs the drink: the hand rises to the head near its apex
    head = drink.clip.global_positions()[:, builtin.partition.head]
    hand = drink.clip.global_positions()[:, builtin.partition.right_hand]
    apex = round(right["contact_time_s"] * 60)
    base = _plain(builtin, "walk")
    base_hand = base.global_positions()[:, builtin.partition.right_hand]
    assert np.linalg.norm(hand[apex] - head[apex]) < 0.5 * np.linalg.norm(base_hand[apex] - head[apex])
    _assert_lower_body_identical(builtin, drink, base)
    # two targets, one per hand
    right_target = np.array([-0.6, shoulder - 0.15, 3.0])
    both = builtin.splice(
        SpliceRequest("walk", 4.0, left=HandTask("reach", target), right=HandTask("reach", right_target))
    )
    for hand_name, goal in (("left", target), ("right", right_target)):
        info = both.report["hands"][hand_name]
        assert info["contact_error_m"] < CONTACT_TOL_M
        assert np.linalg.norm(_hand_at_contact(builtin, both, hand_name) - goal) < CONTACT_TOL_M
    assert both.report["hands"]["right"]["contact_time_s"] > both.report["hands"]["left"]["contact_time_s"]
    punch = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target), right=HandTask("punch")))
    assert punch.report["hands"]["left"]["contact_error_m"] < CONTACT_TOL_M
    assert punch.report["hands"]["right"]["action"] == "punch"


def test_running_plays_actions_faster_than_walking(builtin):
    shoulder = _shoulder_height(builtin)
    scales = {}
    for loco in ("walk", "run"):
        target = np.array([0.6, shoulder, 2.0 if loco == "walk" else 4.0])
        result = builtin.splice(SpliceRequest(loco, 4.0, left=HandTask("reach", target)))
        info = result.report["hands"]["left"]
        assert info["contact_error_m"] < CONTACT_TOL_M
        scales[loco] = info["time_scale"]
    assert scales["run"] < scales["walk"]


def test_idle_reach_uses_the_earliest_contact_or_the_requested_one(builtin):
    shoulder = _shoulder_height(builtin, "idle")
    target = np.array([0.45, shoulder, 0.3])
    result = builtin.splice(SpliceRequest("idle", 3.0, left=HandTask("reach", target)))
    info = result.report["hands"]["left"]
    assert info["schedule"]["rule"] == "earliest"
    assert info["start_time_s"] == pytest.approx(builtin.ease_s, abs=1 / 60)
    assert info["time_scale"] == 1.0  # standing: no steps, captured timing (time_alignment's rule)
    assert info["contact_error_m"] < CONTACT_TOL_M
    later = builtin.splice(SpliceRequest("idle", 3.0, left=HandTask("reach", target, contact_time_s=2.0)))
    info = later.report["hands"]["left"]
    assert (info["schedule"]["rule"], info["contact_time_s"]) == ("requested", 2.0)
    assert info["contact_error_m"] < CONTACT_TOL_M


def test_unreachable_target_errors_or_is_clamped(builtin):
    far = np.array([0.6, 3.5, 2.0])  # far above the head
    with pytest.raises(UnreachableTargetError) as err:
        builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", far)))
    assert err.value.hand == "left" and err.value.distance_m > 1.0
    clamped = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", far), on_unreachable="clamp"))
    info = clamped.report["hands"]["left"]
    assert info["reachable"] is False
    aimed = np.array(info["clamped_target"])
    assert info["aimed_target"] == info["clamped_target"]
    assert np.linalg.norm(aimed - far) == pytest.approx(err.value.distance_m, abs=0.05)
    assert info["contact_error_m"] < CONTACT_TOL_M
    assert np.linalg.norm(_hand_at_contact(builtin, clamped, "left") - aimed) < CONTACT_TOL_M


@pytest.mark.parametrize("height_m", [1.5, 1.95])
def test_retargeted_characters_hit_a_target_both_can_reach(builtin, height_m):
    short = builtin.action_space("left", "reach", 1.5, locomotion="idle")
    tall = builtin.action_space("left", "reach", 1.95, locomotion="idle")
    common = common_reachable(short, tall)
    assert 0 < common.volume_m3 < min(_volume(short), _volume(tall))
    # hulls scale with the character, about the character-frame origin on the ground
    base = builtin.action_space("left", "reach", 1.75, locomotion="idle")
    np.testing.assert_allclose(tall.vertices, base.vertices * (1.95 / 1.75), atol=1e-12)
    # idle at the origin facing +Z: the character frame is (nearly) the world frame
    idle = _plain(builtin, "idle", duration_s=3.0, height_m=height_m)
    origin, heading = idle.slice(0, 1).character_frame(builtin.partition)
    target = from_character_frame(common.vertices.mean(axis=0), origin[0], heading[0])
    result = builtin.splice(SpliceRequest("idle", 3.0, character=Character(height_m), left=HandTask("reach", target)))
    assert result.clip.skeleton.height() == pytest.approx(height_m, rel=1e-9)
    assert result.report["hands"]["left"]["contact_error_m"] < CONTACT_TOL_M


def _volume(space) -> float:
    from scipy.spatial import ConvexHull

    return ConvexHull(space.vertices).volume


def test_resplice_keeps_the_prefix_and_does_not_pop(builtin):
    shoulder = _shoulder_height(builtin)
    request = SpliceRequest("walk", 4.0, left=HandTask("reach", np.array([0.6, shoulder, 2.6])))
    first = builtin.splice(request)
    new_target = np.array([0.55, shoulder + 0.2, 2.9])
    # Switch while the reach is under way (a few frames after it starts), whatever the database's timing.
    from_frame = round(first.report["hands"]["left"]["start_time_s"] * 60) + 12
    second = builtin.resplice(request, first, from_frame, "left", new_target)
    assert np.array_equal(second.clip.local_rot[:from_frame], first.clip.local_rot[:from_frame])
    assert np.array_equal(second.clip.root_pos[:from_frame], first.clip.root_pos[:from_frame])
    info = second.report["hands"]["left"]
    assert info["target"] == new_target.tolist()
    assert info["contact_error_m"] < CONTACT_TOL_M
    assert info["contact_time_s"] * 60 > from_frame + second.report["resplice"]["crossfade_frames"]
    # continuity across the switch: no upper-body joint (the lower body is the locomotion's in
    # both) jumps more per frame than the two motions do there plus the spread-out pose gap
    part = builtin.partition
    upper = np.concatenate([part.trunk, part.left_arm, part.right_arm])
    window = slice(from_frame - 1, from_frame + 15)
    fresh = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", new_target)))

    def speed(rot):
        return joint_angular_speed(rot[window][:, upper], 60.0).max()

    jumps, old, new = speed(second.clip.local_rot), speed(first.clip.local_rot), speed(fresh.clip.local_rot)
    gap = np.max(_angle(first.clip.local_rot[from_frame, upper], fresh.clip.local_rot[from_frame, upper]))
    assert gap > np.radians(1.0)  # the new target really changes the pose at the switch
    assert jumps <= max(old, new) + gap * 60 * 1.5 / second.report["resplice"]["crossfade_frames"]
    hard = np.concatenate([first.clip.local_rot[:from_frame], fresh.clip.local_rot[from_frame:]])
    assert speed(hard) > jumps  # switching without the crossfade would pop


def test_resplice_to_a_target_already_passed_reaches_it_after_the_crossfade(builtin):
    shoulder = _shoulder_height(builtin)
    request = SpliceRequest("walk", 4.0, right=HandTask("drink"))
    first = builtin.splice(request)
    from_frame = 150  # at 2.5 s the walker passes z = 3.3 m: too soon to reach there before the crossfade
    target = np.array([0.6, shoulder, 3.3])
    second = builtin.resplice(request, first, from_frame, "left", target)  # left had no task: a reach
    info = second.report["hands"]["left"]
    assert info["action"] == "reach" and second.report["resplice"]["contact_moved"] is True
    assert info["contact_time_s"] * 60 >= from_frame + second.report["resplice"]["crossfade_frames"] - 1e-9
    assert info["contact_error_m"] < CONTACT_TOL_M
    assert np.array_equal(second.clip.local_rot[:from_frame], first.clip.local_rot[:from_frame])


def _angle(a, b):
    return 2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0, 1))


def test_splices_are_deterministic(builtin):
    target = np.array([0.6, _shoulder_height(builtin), 2.0])
    request = SpliceRequest("walk", 3.0, left=HandTask("reach", target), right=HandTask("knock"))
    a = builtin.splice(request)
    builtin.splice(SpliceRequest("run", 2.0, character=Character(1.6), right=HandTask("drink")))  # other work between
    b = builtin.splice(request)
    assert np.array_equal(a.clip.local_rot, b.clip.local_rot)
    assert np.array_equal(a.clip.root_pos, b.clip.root_pos)
    strip = [{k: v for k, v in r.report.items() if k != "timing_ms"} for r in (a, b)]
    assert strip[0] == strip[1]


def test_start_position_and_heading_place_the_motion(builtin):
    result = builtin.splice(SpliceRequest("walk", 2.0, start=StartPose((1.0, 0.0, -2.0), 90.0)))
    root = result.clip.root_pos
    assert root[0, [0, 2]] == pytest.approx([1.0, -2.0], abs=1e-9)
    travel = root[-1] - root[0]
    assert travel[0] > 1.5 and abs(travel[2]) < 0.1 * travel[0]  # heading 90 deg walks along +X


@pytest.mark.parametrize(
    "change",
    [
        {"duration_s": float("nan")},
        {"duration_s": 0.0},
        {"start": {"position": (0.0, float("inf"), 0.0)}},
        {"on_unreachable": "ignore"},
        {"left": {"action": "reach", "target": (0.1, float("nan"), 0.2)}},
        {"left": {"action": "reach", "target": (0.1, 0.2)}},
        {"left": {"action": "reach", "speed": 2}},
        {"left": "reach"},
        {"locomotion": ["walk"]},
        {"character": {"height_m": -1.0}},
    ],
)
def test_the_schema_rejects_malformed_requests(change):
    with pytest.raises(ValidationError):
        request_from_json({"locomotion": "walk", "duration_s": 2.0, **change})


@pytest.mark.parametrize(
    ("change", "message", "code"),
    [
        ({"locomotion": "moonwalk"}, "valid: ['idle', 'run', 'walk']", "unknown_locomotion"),
        ({"duration_s": 61.0}, "limit of 60 s", "duration_too_long"),
        ({"character": Character(3.0)}, "height_m must be in [0.5, 2.5]", "height_out_of_range"),
        ({"left": HandTask("fly")}, "valid: ['drink', 'knock', 'punch', 'reach']", "unknown_action"),
        ({"right": HandTask("reach", (0.1, 1.0, 0.2), contact_time_s=9.0)}, "contact_time_s", "invalid_request"),
        ({"duration_s": 0.3, "left": HandTask("reach", (0.6, 1.3, 2.0))}, "longer duration_s", "invalid_request"),
    ],
)
def test_bad_requests_raise_clear_request_errors(builtin, change, message, code):
    with pytest.raises(RequestError) as err:
        builtin.splice(replace(SpliceRequest("walk", 2.0), **change))
    assert message in str(err.value)
    assert err.value.code == code


def test_limits_are_the_splicers_to_set(builtin):
    """A server that raises its duration limit serves longer splices; one that lowers it refuses."""
    longer = Splicer(builtin.db, limits=Limits(max_duration_s=120.0))
    assert longer.splice(SpliceRequest("walk", 90.0)).clip.num_frames == 90 * 60 + 1
    shorter = Splicer(builtin.db, limits=Limits(max_duration_s=2.0, min_height_m=1.6))
    with pytest.raises(RequestError, match="limit of 2 s"):
        shorter.splice(SpliceRequest("walk", 3.0))
    with pytest.raises(RequestError, match=r"\[1.6, 2.5\]"):
        shorter.splice(SpliceRequest("walk", 1.0, character=Character(1.5)))


def test_bad_resplice_requests(builtin):
    request = SpliceRequest("walk", 2.0, left=HandTask("reach", np.array([0.6, 1.3, 1.5])))
    previous = builtin.splice(request)
    with pytest.raises(RequestError, match="hand"):
        builtin.resplice(request, previous, 10, "middle", [0.6, 1.3, 1.5])
    with pytest.raises(RequestError, match="target"):
        builtin.resplice(request, previous, 10, "right", [0.6, float("nan"), 1.5])
    with pytest.raises(RequestError, match="from_frame"):
        builtin.resplice(request, previous, 500, "left", [0.6, 1.3, 1.5])


# -- the real CMU capture --------------------------------------------------------------------------


def test_cmu_walk_punch_and_drink_on_real_capture(cmu):
    """Real clips: the left punch sent to a point of its reachable region at 2 s, right drink."""
    probe = cmu.splice(
        SpliceRequest(
            "walk",
            4.0,
            left=HandTask("punch", np.array([0.0, 5.0, 0.0]), contact_time_s=2.0),
            right=HandTask("drink"),
            on_unreachable="clamp",
        )
    )
    info = probe.report["hands"]["left"]
    assert info["reachable"] is False and info["contact_error_m"] < CONTACT_TOL_M  # clamped target hit
    target = np.array(info["hull_centroid"])  # centre of where the punches land at 2 s on this walk
    result = cmu.splice(
        SpliceRequest("walk", 4.0, left=HandTask("punch", target, contact_time_s=2.0), right=HandTask("drink"))
    )
    _assert_report_complete(result.report, {"left", "right"})
    left = result.report["hands"]["left"]
    assert left["reachable"] is True
    assert left["contact_error_m"] < CONTACT_TOL_M
    _assert_lower_body_identical(cmu, result, _plain(cmu, "walk"))


def test_cmu_run_is_faster_than_walk_and_targets_outside_error(cmu):
    walk = cmu.splice(SpliceRequest("walk", 3.0, right=HandTask("drink")))
    run = cmu.splice(SpliceRequest("run", 3.0, right=HandTask("drink")))
    assert run.report["hands"]["right"]["time_scale"] < walk.report["hands"]["right"]["time_scale"]
    with pytest.raises(UnreachableTargetError):
        cmu.splice(SpliceRequest("walk", 3.0, left=HandTask("punch", np.array([3.0, 0.2, 1.0]), contact_time_s=1.0)))
    with pytest.raises(RequestError, match="too few"):  # one drink example: no hull, so no target
        cmu.splice(SpliceRequest("walk", 3.0, right=HandTask("drink", np.array([0.0, 1.5, 1.0]))))
    with pytest.raises(RequestError, match="does not loop"):
        cmu.splice(SpliceRequest("start_walk_stop", 30.0))


def test_trunk_combines_both_layers_by_the_fitted_weights(builtin):
    """Eq. 1 on the trunk: both hands acting -> w_left dL + w_right dR; one hand -> its layer alone.

    Gestures (fixed examples) while standing (time scale 1 whichever hand sets it), so each layer
    is the same in the one- and two-handed splices.
    """
    from motionsplice.method.layered_interpolation import trunk_deviation

    trunk = np.asarray(builtin.partition.trunk)
    base = _plain(builtin, "idle", duration_s=4.0).local_rot[:, trunk]
    left = builtin.splice(SpliceRequest("idle", 4.0, left=HandTask("drink", start_time_s=0.4)))
    right = builtin.splice(SpliceRequest("idle", 4.0, right=HandTask("knock", start_time_s=1.2)))
    both = builtin.splice(
        SpliceRequest("idle", 4.0, left=HandTask("drink", start_time_s=0.4), right=HandTask("knock", start_time_s=1.2))
    )
    d_left, d_right, d_both = (trunk_deviation(r.clip.local_rot[:, trunk], base) for r in (left, right, both))
    weights = builtin.trunk_weights
    assert weights.w_left is not None and 0 < weights.w_left.mean() < 1  # fitted on the two-handed samples

    def span(report, hand):
        s = report["hands"][hand]["schedule"]
        return s["start_time_s"] - s["ease_in_s"], s["start_time_s"] + s["duration_s"] + s["ease_out_s"]

    times = np.arange(len(base)) / 60.0
    (l0, l1), (r0, r1) = span(both.report, "left"), span(both.report, "right")
    lo, hi = max(l0 + 0.3, r0 + 0.3), min(l1 - 0.3, r1 - 0.3)  # both fully on
    both_on = (times > lo) & (times < hi)
    left_only = (times > l0 + 0.3) & (times < min(l1 - 0.3, r0))  # the right hand not yet acting
    assert both_on.sum() > 10 and left_only.sum() > 5
    expected = weights.w_left * d_left + weights.w_right * d_right
    np.testing.assert_allclose(d_both[both_on], expected[both_on], atol=1e-9)
    np.testing.assert_allclose(d_both[left_only], d_left[left_only], atol=1e-9)
    # and the layered trunk is neither layer's nor their plain sum where both act
    assert np.abs(d_both[both_on] - d_left[both_on]).max() > 1e-3
    assert np.abs(d_both[both_on] - (d_left + d_right)[both_on]).max() > 1e-3
