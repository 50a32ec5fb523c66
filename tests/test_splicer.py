"""The whole splicer on the built-in database and on the real CMU capture (manifest database).

What the motion must look like is measured here from the frames, never taken from the report:
the trunk keeps walking under an action, arms enter and leave without snapping, each hand keeps
its own tempo, a punch keeps its direction, the hand holds at its target; and the report tells
the truth about all of it. Tests that guard the method itself (IPB, the trunk context) are shown
to fail when that part is broken.
"""

from __future__ import annotations

import importlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.clip import character_frame, from_character_frame, to_character_frame
from motionsplice.data.builtin import build_builtin_database
from motionsplice.data.manifest import load_manifest
from motionsplice.errors import RequestError, UnreachableTargetError
from motionsplice.method import splicer as splicer_module
from motionsplice.method.request import Character, HandTask, Limits, SpliceRequest, StartPose, request_from_json
from motionsplice.method.retargeting import common_reachable
from motionsplice.method.splicer import PAPER_MODES, TRACK_MAX_DEG, SpliceModes, Splicer
from pydantic import ValidationError

REPO = Path(__file__).resolve().parents[1]
CONTACT_TOL_M = 0.02
REPORT_HAND_KEYS = {
    "action",
    "kind",
    "target",
    "aimed_target",
    "reachable",
    "effector",
    "contact_time_s",
    "start_time_s",
    "end_time_s",
    "hold",
    "time_scale",
    "tempo",
    "ipb",
    "touch_up",
    "transitions",
    "contact_error_m",
    "aim_error_m",
}


@pytest.fixture(scope="module")
def db():
    return build_builtin_database()


@pytest.fixture(scope="module")
def builtin(db) -> Splicer:
    return Splicer(db)


@pytest.fixture(scope="module")
def paper(db) -> Splicer:
    return Splicer(db, modes=PAPER_MODES)


@pytest.fixture(scope="module")
def cmu(cmu_dir) -> Splicer:
    return Splicer(load_manifest(REPO / "tests" / "data" / "cmu_manifest.toml", root=cmu_dir))


# -- measuring from the frames ---------------------------------------------------------------------


def _plain(splicer: Splicer, locomotion: str, height_m: float = 1.75, **kw):
    return splicer.splice(SpliceRequest(locomotion, character=Character(height_m), **kw)).clip


def _effector(clip, info: dict) -> np.ndarray:
    """(F, 3) the report's effector computed from the frames as a client would: joint + offset."""
    joint = clip.skeleton.index(info["effector"]["joint"])
    pos, rot = clip.global_transforms()
    return pos[:, joint] + quat.rotate(rot[:, joint], np.asarray(info["effector"]["offset_m"]))


def _at(clip, time_s: float) -> int:
    return int(np.clip(round(time_s * clip.fps), 0, clip.num_frames - 1))


def _body(splicer: Splicer, clip, points: np.ndarray) -> np.ndarray:
    """World points (F, 3) in each frame's character frame."""
    origin, heading = character_frame(clip, splicer.partition)
    return to_character_frame(points, origin, heading)


def _yaw(v: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(v[..., 0], v[..., 2]))


def _twist_deg(splicer: Splicer, clip) -> np.ndarray:
    """(F,) the shoulder line's yaw against the hip line's: the trunk's counter-rotation."""
    part = splicer.partition
    pos = clip.global_positions()
    across = lambda a, b: np.cross(pos[:, a] - pos[:, b], [0.0, 1.0, 0.0])  # noqa: E731
    d = _yaw(across(part.left_shoulder, part.right_shoulder)) - _yaw(across(part.left_hip, part.right_hip))
    return (d + 180) % 360 - 180


def _lean_deg(splicer: Splicer, clip) -> np.ndarray:
    """(F,) forward lean of the spine (pelvis -> neck) in the character frame."""
    part = splicer.partition
    pos = clip.global_positions()
    neck = clip.skeleton.index("Neck")
    spine = _body(splicer, clip, pos[:, neck]) - _body(splicer, clip, pos[:, part.pelvis])
    return np.degrees(np.arctan2(spine[:, 2], spine[:, 1]))


def _speed(path: np.ndarray, fps: float) -> np.ndarray:
    return np.r_[0.0, np.linalg.norm(np.diff(path, axis=0), axis=1) * fps]


def _shoulder_height(splicer: Splicer, locomotion: str = "walk") -> float:
    return float(_plain(splicer, locomotion).global_positions()[:, splicer.partition.left_shoulder, 1].mean())


def _inside_target(
    splicer: Splicer,
    hand: str,
    action: str,
    locomotion: str,
    contact_s: float,
    seed: int,
    margin_m: float = 0.02,
    other_action: str | None = None,
):
    """A world target inside the splice's advertised hull, placed at contact_s along the plain path."""
    space = splicer.action_space(hand, action, 1.75, locomotion=locomotion, other_action=other_action)
    plain = _plain(splicer, locomotion)
    origin, heading = character_frame(plain, splicer.partition)
    f = _at(plain, contact_s)
    point = space.sample_interior(1, seed, margin_m=margin_m)[0]
    return from_character_frame(point, origin[f], heading[f])


def _assert_report_complete(report: dict, hands: set[str]) -> None:
    assert {"fps", "frame_count", "hands", "timing_ms", "modes"} <= set(report)
    assert set(report["hands"]) == hands
    for info in report["hands"].values():
        assert set(info) >= REPORT_HAND_KEYS
        assert {"iterations", "initial_error_m", "final_error_m", "converged"} <= set(info["ipb"])
        assert {"joint", "offset_m", "kind"} <= set(info["effector"])
    assert {"time_alignment", "layered", "blending", "contact", "total"} <= set(report["timing_ms"])
    json.dumps(report)  # JSON-ready


def _assert_lower_body_identical(splicer: Splicer, result, base) -> None:
    lower = np.asarray(splicer.partition.lower)
    assert np.array_equal(result.clip.root_pos, base.root_pos)
    assert np.array_equal(result.clip.local_rot[:, lower], base.local_rot[:, lower])


# -- contact, honestly reported --------------------------------------------------------------------


def test_walk_and_left_reach_beside_the_path_holds_the_target(builtin):
    """Target 0.6 m left of the path at shoulder height, 2 m ahead (beside the character at t_P)."""
    target = np.array([0.6, _shoulder_height(builtin) - 0.05, 2.0])
    result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(target))))
    _assert_report_complete(result.report, {"left"})
    info = result.report["hands"]["left"]
    assert info["reachable"] is True and info["effector"]["kind"] == "palm"
    # the palm, computed from the frames and the report's effector, is where the report says
    palm = _effector(result.clip, info)
    distance = np.linalg.norm(palm - target, axis=1)
    frame = _at(result.clip, info["contact_time_s"])
    assert distance[frame] == pytest.approx(info["contact_error_m"], abs=1e-9)
    assert info["contact_error_m"] < CONTACT_TOL_M
    # walking past, the hand holds within 2 cm for at least 100 ms, then lets go
    within = distance < CONTACT_TOL_M
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, within.astype(int), 0])))[::2]
    assert runs.max() / result.clip.fps >= 0.1
    assert info["within_2cm_s"] == pytest.approx(runs.max() / result.clip.fps)
    assert distance[_at(result.clip, info["end_time_s"])] > 0.1  # released
    # the wrist is not the effector: it ends short of the target by about the palm's offset
    wrist = result.clip.global_positions()[frame, builtin.partition.left_hand]
    assert np.linalg.norm(wrist - target) > 0.02
    speed = builtin.db.locomotion["walk"].speed_mps
    assert info["contact_time_s"] == pytest.approx(2.0 / speed, abs=0.45)  # when it passes the target
    assert result.report["frame_count"] == result.clip.num_frames == 241 and result.report["fps"] == 60.0
    _assert_lower_body_identical(builtin, result, _plain(builtin, "walk"))


def _arrival_acceleration_ratio(clip, info: dict, window_s: float) -> float:
    """From the frames: the effector's largest acceleration within window_s of the contact over
    the 95th percentile of its accelerations through the rest of the action's own motion (from
    where the entry's offset is gone to the action's end: a whipping entry would flatter it)."""
    acceleration = np.linalg.norm(np.diff(_effector(clip, info), 2, axis=0), axis=1) * clip.fps**2
    t = (np.arange(len(acceleration)) + 1) / clip.fps
    near = np.abs(t - info["contact_time_s"]) <= window_s
    tr = info["transitions"]
    entered = info["start_time_s"] if tr["prepare_from_s"] is None else tr["prepare_from_s"] + tr["enter_s"]
    rest = (t >= entered) & (t <= info["end_time_s"]) & ~near
    return float(acceleration[near].max() / np.percentile(acceleration[rest], 95))


@pytest.mark.parametrize(("locomotion", "ahead_m", "within"), [("walk", 2.0, 3.0), ("run", 6.0, 4.0)])
def test_the_hand_slows_into_the_target_and_speeds_away_without_a_snap(builtin, locomotion, ahead_m, within):
    """Holding a world point while the body moves on changes the hand's velocity by the gait's
    speed; pinned and let go at once, that is a snap (7.3x / 8.6x the rest of the action's own
    accelerations before the eased dwell, measured as here). From the
    frames: within 0.4 s of the contact the palm's largest acceleration stays within 3x (walking;
    2.5x now) and 4x (running at 3 m/s; 3.4x now) the 95th percentile of the rest of the action's
    own motion. Where the bound makes the dwell shallower (the run), the report says by how much."""
    target = (0.5, _shoulder_height(builtin, locomotion) - 0.05, ahead_m)
    result = builtin.splice(SpliceRequest(locomotion, 4.0, left=HandTask("reach", target)))
    info = result.report["hands"]["left"]
    assert info["reachable"] and info["contact_error_m"] < CONTACT_TOL_M
    assert _arrival_acceleration_ratio(result.clip, info, 0.4) < within, locomotion
    touch_up = info["touch_up"]
    assert touch_up["max_deg"] <= 25.0 + 1e-9
    if locomotion == "walk":
        assert touch_up["dwell"] == 1.0 and info["within_2cm_s"] >= 0.1  # the hand stops on the target
    else:  # 3 m/s: the bound lets the hand slow only part of the way, and the report says so
        assert 0.0 < touch_up["dwell"] < 1.0 and touch_up["limited"]


@pytest.mark.parametrize("target", [(0.5, 1.3, 6.0), (0.43, 1.12, 5.55)])
def test_a_shallower_dwell_is_as_deep_as_the_bound_allows(builtin, target):
    """Running past (3 m/s), even a one-frame stop would turn a joint past 25 deg: the dwell is
    made shallower, but only so far, its largest turn within a degree of the bound (the second
    target stalled a false position aimed at the bound itself, which gave up with no dwell)."""
    touch_up = builtin.splice(SpliceRequest("run", 4.0, left=HandTask("reach", target))).report["hands"]["left"][
        "touch_up"
    ]
    assert touch_up["limited"] and 0.0 < touch_up["dwell"] < 1.0 and touch_up["frames"][0] == touch_up["frames"][1]
    assert 24.0 < touch_up["max_deg"] <= 25.0 + 1e-9


def test_a_hold_longer_than_the_bound_allows_is_shortened_not_dragged(builtin):
    """Walking past, a 0.5 s hold would drag the arm back by 65 cm: the hold is shortened about
    the contact to what the 25-deg bound allows (the report's touch_up.frames), and the hand still
    slows into the target and away from it (the hand pinned until the bound cut it, as before, left
    the target at 6.0x the action's p95 acceleration here; 2.7x now)."""
    target = (0.5, _shoulder_height(builtin) - 0.05, 2.0)
    result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target, hold_s=0.5)))
    info = result.report["hands"]["left"]
    touch_up, fps = info["touch_up"], result.clip.fps
    first, last = _at(result.clip, info["hold"]["start_s"]), _at(result.clip, info["hold"]["end_s"])
    held = touch_up["frames"]
    assert first < held[0] <= _at(result.clip, info["contact_time_s"]) <= held[1] < last
    assert touch_up["limited"] and touch_up["dwell"] == 1.0 and touch_up["max_deg"] <= 25.0 + 1e-9
    assert info["within_2cm_s"] >= (held[1] - held[0]) / fps + 0.1  # held, plus the eases around it
    assert _arrival_acceleration_ratio(result.clip, info, 0.4 + 0.25) < 3.0


def test_no_hold_lets_the_hand_pass_through_the_target(builtin):
    """hold_s 0 (as in the paper's splice): only what blending left is corrected, and the hand
    keeps its speed through the contact instead of stopping on the target."""
    target = (0.5, _shoulder_height(builtin) - 0.05, 2.0)
    speeds = {}
    for hold in (None, 0.0):
        result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", target, hold_s=hold)))
        info = result.report["hands"]["left"]
        palm, frame = _effector(result.clip, info), _at(result.clip, info["contact_time_s"])
        speeds[hold] = float(np.linalg.norm(palm[frame + 1] - palm[frame - 1])) * result.clip.fps / 2
        assert info["touch_up"]["dwell"] == (1.0 if hold is None else 0.0)
        assert info["contact_error_m"] < CONTACT_TOL_M
    assert speeds[None] < 0.1 < 1.0 < speeds[0.0], speeds


def test_a_default_hold_is_shorter_the_faster_the_body_moves_on(builtin):
    """Standing, a reach holds 0.15 s; walking, only while the body travels 4 cm (the eased dwell
    around it keeps the hand within 2 cm for longer: the test above)."""
    holds = {}
    for locomotion in ("idle", "walk", "run"):
        target = _inside_target(builtin, "left", "reach", locomotion, 2.0, 1)
        task = HandTask("reach", tuple(target), contact_time_s=2.0)
        holds[locomotion] = builtin.splice(SpliceRequest(locomotion, 4.0, left=task)).report["hands"]["left"]["hold"]
    assert holds["idle"]["duration_s"] == pytest.approx(0.15)
    for locomotion in ("walk", "run"):
        speed = builtin.db.locomotion[locomotion].speed_mps
        assert holds[locomotion]["duration_s"] == pytest.approx(0.04 / speed, rel=0.05), locomotion


def test_ipb_reaches_the_target_before_the_touch_up_and_the_touch_up_is_bounded(builtin, cmu):
    """IPB's own error in the real context is small; the hold's IK only finishes the job."""
    cases = [(builtin, "left", "reach", "walk", s, 0.02) for s in (1, 2, 3)] + [(cmu, "right", "punch", "walk", 4, 0.0)]
    for splicer, hand, action, loco, seed, margin in cases:
        target = _inside_target(splicer, hand, action, loco, 2.0, seed, margin)
        task = HandTask(action, tuple(target), contact_time_s=2.0)
        info = splicer.splice(SpliceRequest(loco, 4.0, **{hand: task})).report["hands"][hand]
        # a hull of 87 reaches: within 1 cm; CMU's four punches span centimetres, so within 3
        assert info["ipb"]["final_error_m"] < (0.01 if action == "reach" else 0.03), (action, seed, info["ipb"])
        assert info["touch_up"]["max_deg"] <= TRACK_MAX_DEG + 1e-6
        assert info["contact_error_m"] < CONTACT_TOL_M


def test_plain_pseudo_blending_would_fail_the_ipb_test(db):
    """The test above guards IPB: with plain pseudo-blending in its place it fails."""
    pseudo = Splicer(db, modes=SpliceModes(blend="pseudo"))
    errors = []
    for seed in (1, 2, 3):
        target = _inside_target(pseudo, "left", "reach", "walk", 2.0, seed)
        task = HandTask("reach", tuple(target), contact_time_s=2.0)
        errors.append(
            pseudo.splice(SpliceRequest("walk", 4.0, left=task)).report["hands"]["left"]["ipb"]["final_error_m"]
        )
    assert max(errors) > 0.01, errors


def test_the_blend_is_solved_in_the_trunk_it_really_has(builtin, monkeypatch):
    """Blending sees the layered trunk (the other hand's layer, its own delta): before the touch-up
    the hand is within 2 cm. Dropped, the blend lands elsewhere and the same check fails."""
    left_target = _inside_target(builtin, "left", "reach", "walk", 2.0, 5, other_action="punch")
    request = SpliceRequest(
        "walk",
        4.0,
        left=HandTask("reach", tuple(left_target), contact_time_s=2.0),
        right=HandTask("punch", start_time_s=1.7),
    )
    with_context = builtin.splice(request).report["hands"]["left"]["touch_up"]["contact_before_m"]
    assert with_context < CONTACT_TOL_M

    original = Splicer._context

    def without_trunk(self, *args, **kwargs):
        context = original(self, *args, **kwargs)
        return replace(context, pose=None)  # the blend's own standing trunk, as if nothing acted

    monkeypatch.setattr(Splicer, "_context", without_trunk)
    dropped = builtin.splice(request).report["hands"]["left"]["touch_up"]["contact_before_m"]
    assert dropped > CONTACT_TOL_M, (with_context, dropped)


@pytest.mark.parametrize(
    "modes",
    [
        SpliceModes(),
        PAPER_MODES,
        SpliceModes(trunk="replace", trunk_weights="constrained"),
        SpliceModes(trunk="replace", trunk_weights="influence"),
    ],
    ids=["default", "paper", "constrained", "influence"],
)
def test_the_blends_context_is_the_composed_body_for_either_hand(db, modes):
    """A hand solved in its final context (the other hand's layer known) lands where the composed
    motion puts it before the touch-up, to the micrometre: the left hand re-solved in the right
    reach's layer, and a right reach in a left gesture's; in every trunk mode."""
    splicer = Splicer(db, modes=modes)
    left = _inside_target(splicer, "left", "reach", "walk", 2.0, 3, margin_m=0.03, other_action="reach")
    right = _inside_target(splicer, "right", "reach", "walk", 2.3, 4, margin_m=0.03, other_action="reach")
    both = splicer.splice(
        SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(left), 2.0), right=HandTask("reach", tuple(right), 2.3))
    )
    right_only = _inside_target(splicer, "right", "reach", "walk", 2.3, 4, margin_m=0.03, other_action="punch")
    gesture = splicer.splice(
        SpliceRequest(
            "walk", 4.0, left=HandTask("punch", start_time_s=1.8), right=HandTask("reach", tuple(right_only), 2.3)
        )
    )
    for report, hand in ((both.report, "left"), (gesture.report, "right")):
        info = report["hands"][hand]
        assert info["touch_up"]["contact_before_m"] == pytest.approx(info["ipb"]["final_error_m"], abs=1e-6)


def test_unreachable_targets_error_with_a_hint_or_clamp_and_report_the_true_distance(builtin):
    far = np.array([0.6, 3.5, 2.0])  # far above the head
    with pytest.raises(UnreachableTargetError) as err:
        builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(far))))
    assert err.value.hand == "left" and err.value.distance_m > 1.0
    assert "on_unreachable" in str(err.value) and "clamp" in str(err.value)
    clamped = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(far)), on_unreachable="clamp"))
    info = clamped.report["hands"]["left"]
    assert info["reachable"] is False and info["clamped_target"] == info["aimed_target"]
    palm = _effector(clamped.clip, info)[_at(clamped.clip, info["contact_time_s"])]
    # the error is to what was asked for: never 0 for a target 1.5 m out of reach
    assert info["contact_error_m"] == pytest.approx(np.linalg.norm(palm - far), abs=1e-9)
    assert info["contact_error_m"] == pytest.approx(info["clamp_distance_m"], abs=0.05)
    assert info["aim_error_m"] < CONTACT_TOL_M  # and the hand did get to the nearest reachable point


def test_the_advertised_hull_is_the_one_the_splice_tests_and_it_is_reachable(builtin, cmu):
    """Targets sampled inside GET /v1/action-spaces/{hand}?locomotion= (this call) are reached."""
    for splicer, hand, action in ((builtin, "left", "reach"), (builtin, "right", "punch"), (cmu, "right", "punch")):
        space = splicer.action_space(hand, action, 1.75, locomotion="walk")
        plain = _plain(splicer, "walk")
        origin, heading = character_frame(plain, splicer.partition)
        f = _at(plain, 2.0)
        reached = 0
        samples = space.sample_interior(12, 7)
        for point in samples:
            target = from_character_frame(point, origin[f], heading[f])
            info = splicer.splice(
                SpliceRequest("walk", 4.0, **{hand: HandTask(action, tuple(target), contact_time_s=2.0)})
            ).report["hands"][hand]
            reached += info["contact_error_m"] < CONTACT_TOL_M
        assert reached >= 0.95 * len(samples), (action, reached)
    # and a point just outside it is refused: the splice tests exactly this hull
    space = builtin.action_space("left", "reach", 1.75, locomotion="walk")
    outside = space.vertices[np.argmax(space.vertices[:, 1])] + [0.0, 0.15, 0.0]
    plain = _plain(builtin, "walk")
    origin, heading = character_frame(plain, builtin.partition)
    target = from_character_frame(outside, origin[120], heading[120])
    with pytest.raises(UnreachableTargetError):
        builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(target), contact_time_s=2.0)))


def test_the_reported_hull_centroid_is_the_tested_hulls_centre(builtin):
    """hands.<hand>.hull_centroid: the centre of the hull the target was tested against, placed at
    the contact frame (with the other hand's action): inside it, so a target there is not clamped."""
    plain = _plain(builtin, "walk")
    origin, heading = character_frame(plain, builtin.partition)
    f = _at(plain, 2.0)
    space = builtin.action_space("left", "reach", 1.75, locomotion="walk", other_action="drink")
    target = from_character_frame(space.sample_interior(1, 3)[0], origin[f], heading[f])
    request = SpliceRequest(
        "walk", 4.0, left=HandTask("reach", tuple(target), contact_time_s=2.0), right=HandTask("drink")
    )
    centroid = np.array(builtin.splice(request).report["hands"]["left"]["hull_centroid"])
    assert to_character_frame(centroid, origin[f], heading[f]) == pytest.approx(space.vertices.mean(axis=0), abs=1e-9)
    aimed = replace(request, left=HandTask("reach", tuple(centroid), contact_time_s=2.0))
    assert builtin.splice(aimed).report["hands"]["left"]["reachable"]


def test_a_requested_hold_keeps_the_hand_on_the_target(builtin):
    """Standing, pressing a button for a second: the palm stays within 2 cm for that second."""
    target = _inside_target(builtin, "left", "reach", "idle", 1.5, 3)
    task = HandTask("reach", tuple(target), contact_time_s=1.5, hold_s=1.0)
    result = builtin.splice(SpliceRequest("idle", 3.5, left=task))
    info = result.report["hands"]["left"]
    assert info["hold"]["duration_s"] == pytest.approx(1.0)
    hold = slice(_at(result.clip, info["hold"]["start_s"]), _at(result.clip, info["hold"]["end_s"]) + 1)
    distance = np.linalg.norm(_effector(result.clip, info)[hold] - target, axis=1)
    assert distance.max() < CONTACT_TOL_M
    assert info["within_2cm_s"] >= 1.0


# -- the trunk keeps walking -----------------------------------------------------------------------


@pytest.mark.parametrize("locomotion", ["walk", "run"])
def test_the_gait_goes_on_under_an_action(builtin, paper, locomotion):
    """During a drink the trunk keeps >= 70% of the gait's counter-rotation, and its lean stays the
    gait's within 3 deg (plus what the drink itself leans); the paper's replacement trunk loses it."""
    example = builtin.db.actions["left"]["drink"].examples[0].clip
    own_lean = float(_lean_deg(builtin, example).mean() - _lean_deg(builtin, example)[0])
    request = SpliceRequest(locomotion, 4.0, left=HandTask("drink", start_time_s=0.8))
    plain = _plain(builtin, locomotion, duration_s=4.0)
    twist_plain = _twist_deg(builtin, plain)
    shares = {}
    for name, splicer in (("default", builtin), ("paper", paper)):
        result = splicer.splice(request)
        info = result.report["hands"]["left"]
        window = slice(_at(result.clip, info["start_time_s"]), _at(result.clip, info["end_time_s"]))
        twist = _twist_deg(splicer, result.clip)[window]
        centred = twist_plain[window] - twist_plain[window].mean()
        shares[name] = float(np.sum((twist - twist.mean()) * centred) / np.sum(centred**2))
        if name == "default":
            lean = _lean_deg(splicer, result.clip)[window].mean() - _lean_deg(splicer, plain)[window].mean()
            assert abs(lean - own_lean) < 3.0, (lean, own_lean)
    assert shares["default"] >= 0.7, shares
    assert shares["paper"] < 0.7, shares  # the guard: the paper's trunk fails it


def test_a_far_reach_still_leans_and_turns_the_trunk_into_it(builtin):
    space = builtin.action_space("left", "reach", 1.75, locomotion="walk")
    far = space.vertices[np.argmax(space.vertices[:, 0] + space.vertices[:, 2])]  # out to the left, ahead
    plain = _plain(builtin, "walk")
    origin, heading = character_frame(plain, builtin.partition)
    target = from_character_frame(far * 0.97, origin[120], heading[120])
    result = builtin.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(target), contact_time_s=2.0)))
    frame = _at(result.clip, 2.0)
    trunk = np.asarray(builtin.partition.trunk)
    turned = quat.angle_between(result.clip.local_rot[frame, trunk], plain.local_rot[frame, trunk])
    assert np.degrees(turned).sum() > 5.0  # the trunk moved into the reach on top of the gait


def test_trunk_combines_both_layers_by_the_fitted_weights(builtin):
    """Eq. 1 on the trunk: both hands acting -> w_left dL + w_right dR; one hand -> its layer alone.

    Measured as each splice's trunk deviation from the plain locomotion's, standing (time scale 1
    whichever hand sets it) with gestures (fixed examples), away from the transitions; the trunk's
    base joint also carries the actions' pelvis turns, so it is left out.
    """
    from motionsplice.method.layered_interpolation import trunk_deviation

    trunk = np.asarray(builtin.partition.trunk)[1:]
    base = _plain(builtin, "idle", duration_s=4.0).local_rot[:, trunk]
    tasks = {"left": HandTask("drink", start_time_s=0.4), "right": HandTask("knock", start_time_s=1.2)}
    left = builtin.splice(SpliceRequest("idle", 4.0, left=tasks["left"]))
    right = builtin.splice(SpliceRequest("idle", 4.0, right=tasks["right"]))
    both = builtin.splice(SpliceRequest("idle", 4.0, **tasks))
    d_left, d_right, d_both = (trunk_deviation(r.clip.local_rot[:, trunk], base) for r in (left, right, both))
    weights = builtin.trunk_weights
    assert weights.w_left is not None and 0 < weights.w_left.mean() < 1.5  # fitted on the two-handed samples

    def steady(report, hand):  # fully on: past the entry's transition, before the exit
        info = report["hands"][hand]
        return info["start_time_s"] + info["transitions"]["enter_s"], info["end_time_s"]

    times = np.arange(len(base)) / 60.0
    (l0, l1), (r0, r1) = steady(both.report, "left"), steady(both.report, "right")
    both_on = (times > max(l0, r0)) & (times < min(l1, r1))
    left_only = (times > l0) & (times < min(l1, both.report["hands"]["right"]["transitions"]["prepare_from_s"]))
    assert both_on.sum() > 10 and left_only.sum() > 5
    w_l, w_r = weights.w_left[1:], weights.w_right[1:]
    np.testing.assert_allclose(d_both[both_on], (w_l * d_left + w_r * d_right)[both_on], atol=1e-6)
    np.testing.assert_allclose(d_both[left_only], d_left[left_only], atol=1e-6)
    # and the layered trunk is neither layer's nor their plain sum where both act
    assert np.abs(d_both[both_on] - d_left[both_on]).max() > 1e-3
    assert np.abs(d_both[both_on] - (d_left + d_right)[both_on]).max() > 1e-3


# -- arms enter and leave without snapping ---------------------------------------------------------


@pytest.mark.parametrize(
    ("locomotion", "hand", "task"),
    [("walk", "right", HandTask("drink", start_time_s=0.8)), ("run", "right", HandTask("punch", start_time_s=1.0))],
)
def test_transitions_are_never_the_fastest_thing_the_arm_does(builtin, locomotion, hand, task):
    """While the arm enters and leaves the action the effector (body frame) is no faster than the
    faster of the two motions it joins: the action at its tempo, or the gait's own swing."""
    result = builtin.splice(SpliceRequest(locomotion, 4.0, **{hand: task}))
    plain = _plain(builtin, locomotion, duration_s=4.0)
    info = result.report["hands"][hand]
    v = _speed(_body(builtin, result.clip, _effector(result.clip, info)), 60.0)
    v_plain = _speed(_body(builtin, plain, _effector(plain, info)), 60.0)
    (played,) = info["examples"]  # a gesture plays one example at the splice's tempo
    examples = {e.source: e.clip for e in builtin.db.actions[hand][task.action].examples}
    example = examples[played["source"]]
    v_action = _speed(_body(builtin, example, _effector(example, info)), example.fps).max() / info["time_scale"]
    tr = info["transitions"]
    # while each transition's offset decays: the entry from its preparation on, the exit from its start
    for lo, hi in (
        (tr["prepare_from_s"], tr["prepare_from_s"] + tr["enter_s"]),
        (tr["exit_from_s"], tr["exit_from_s"] + tr["exit_s"]),
    ):
        window = slice(_at(result.clip, lo), _at(result.clip, hi) + 1)
        assert v[window].max() <= 1.1 * max(v_action, v_plain[window].max()), (lo, v[window].max(), v_action)
    # and a hard switch into the action would be
    hard = plain.local_rot.copy()
    arm = np.asarray(builtin.partition.arm(hand))
    start = _at(result.clip, info["start_time_s"])
    hard[start:, arm] = result.clip.local_rot[start:, arm]
    clip = plain.with_(local_rot=hard)
    v_hard = _speed(_body(builtin, clip, _effector(clip, info)), 60.0)
    assert v_hard[start - 2 : start + 3].max() > v[start - 2 : start + 3].max()


def test_an_exit_from_rest_into_the_swing_does_not_overshoot(builtin):
    """A low reach ends with the hand at rest while the walk's arm swings at full speed: the exit
    takes the time that velocity gap needs, so the hand is no faster than the swing it joins."""
    task = HandTask("reach", (-0.45, 1.0, 2.6))
    result = builtin.splice(SpliceRequest("walk", 4.0, right=task))
    plain = _plain(builtin, "walk")
    info = result.report["hands"]["right"]
    v = _speed(_body(builtin, result.clip, _effector(result.clip, info)), 60.0)
    v_plain = _speed(_body(builtin, plain, _effector(plain, info)), 60.0)
    start = info["transitions"]["exit_from_s"]
    window = slice(_at(result.clip, start), _at(result.clip, start + info["transitions"]["exit_s"]) + 1)
    assert v[window].max() <= 1.1 * v_plain[window].max(), (v[window].max(), v_plain[window].max())


def _played_peak(splicer: Splicer, hand: str, info: dict, height_m: float) -> float:
    """The effector's peak speed (body frame) in the action as played: bench/naturalness.py's
    measure (the report's examples on the medoid's timeline, mixed by its weights)."""
    bench = str(REPO / "bench")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    return importlib.import_module("naturalness").played_peak_mps(splicer, hand, info, height_m)


@pytest.mark.parametrize(
    ("target", "contact_s"),
    [((0.5, 1.3, 6.0), None), ((0.361, 1.223, 7.994), 2.62)],
    ids=["whipped-in", "whipped-out"],
)
def test_a_running_arm_neither_whips_into_a_reach_nor_out_of_it(builtin, target, contact_s):
    """A run's arm swings at 1.7 m/s. Switched at the nominal moment, from a swing heading away
    from the reach's first pose (or at its end from rest into a swing moving away from the hand),
    the inertialized offset carries the swing on and brings the hand back: it whipped in at 1.7x
    the faster of the reach and the swing (the first target) and out at 1.9x (the second). Each
    transition now starts earlier (or later) or lasts longer until, from the frames, the hand is
    no faster than the faster of the reach as played and the gait's own swing."""
    result = builtin.splice(SpliceRequest("run", 4.0, left=HandTask("reach", target, contact_s)))
    plain = _plain(builtin, "run", duration_s=4.0)
    info = result.report["hands"]["left"]
    v = _speed(_body(builtin, result.clip, _effector(result.clip, info)), 60.0)
    joined = max(
        _played_peak(builtin, "left", info, result.report["height_m"]),
        _speed(_body(builtin, plain, _effector(plain, info)), 60.0).max(),
    )
    tr = info["transitions"]
    peaks = []
    for lo, length in ((tr["prepare_from_s"], tr["enter_s"]), (tr["exit_from_s"], tr["exit_s"])):
        window = slice(_at(result.clip, lo), _at(result.clip, lo + length) + 1)
        peaks.append(v[window].max())
        assert peaks[-1] <= 1.02 * joined, (lo, peaks[-1] / joined)
    # the report says the transitions were retimed, from how fast to how fast
    retimed = tr["retimed"]
    assert retimed["peak_mps"] == pytest.approx(max(peaks), rel=1e-6)
    assert retimed["peak_before_mps"] > 1.3 * retimed["joined_peak_mps"]
    assert retimed["joined_peak_mps"] == pytest.approx(joined, rel=0.02)
    assert retimed["enter_earlier_s"] > 0 or retimed["enter_longer_x"] > 1 or retimed["exit_later_s"] > 0


def test_a_retime_that_would_make_the_hand_faster_is_not_kept(builtin, monkeypatch):
    """The candidate search predicts; the retimed splice is measured again, and where a retimed
    hand came out faster than its nominal transitions, the nominal splice stands (here a search
    made to answer a 0.05 s entry, a snap)."""
    request = SpliceRequest("run", 4.0, left=HandTask("reach", (0.5, 1.3, 6.0)))
    monkeypatch.setattr(splicer_module, "RETIME_OVER", float("inf"))
    nominal = builtin.splice(request)
    monkeypatch.setattr(splicer_module, "RETIME_OVER", 1.1)
    monkeypatch.setattr(
        Splicer,
        "_retimed",
        lambda self, base, tracks, edges, transitions, raw, hand, kind, peak: replace(transitions[hand], enter_s=0.05),
    )
    result = builtin.splice(request)
    assert np.array_equal(result.clip.local_rot, nominal.clip.local_rot)
    assert result.report["hands"]["left"]["transitions"] == nominal.report["hands"]["left"]["transitions"]


@pytest.mark.parametrize(
    ("locomotion", "task"),
    [("walk", HandTask("reach", (0.55, 1.3, 2.6))), ("run", HandTask("reach", (0.361, 1.223, 7.994), 2.62))],
)
def test_the_report_says_where_each_transition_runs(builtin, locomotion, task):
    """The arm is the gait's until the entry's reported start and again once the exit, from its
    reported start, has had its length; in between it is not (exactly, from the frames). On the
    run both transitions are retimed: the entry starts earlier than half its length before the
    motion, the exit 10 frames after the action's end."""
    result = builtin.splice(SpliceRequest(locomotion, 4.5, left=task))
    plain = _plain(builtin, locomotion, duration_s=4.5)
    arm = np.asarray(builtin.partition.arm("left"))
    tr = result.report["hands"]["left"]["transitions"]
    enter = round(tr["prepare_from_s"] * 60.0)
    exit_ = round(tr["exit_from_s"] * 60.0)
    done = exit_ + int(np.ceil(tr["exit_s"] * 60.0))
    assert 0 < enter < exit_ < done < result.clip.num_frames
    if locomotion == "run":
        info = result.report["hands"]["left"]
        assert tr["prepare_from_s"] < info["start_time_s"] - 0.5 * tr["enter_s"] - 1.5 / 60.0
        assert tr["exit_from_s"] > info["end_time_s"] + 0.1
        assert tr["retimed"]["enter_earlier_s"] > 0 and tr["retimed"]["exit_later_s"] == pytest.approx(10 / 60.0)
    else:
        assert tr["retimed"] is None
    same = np.all(np.abs(result.clip.local_rot[:, arm] - plain.local_rot[:, arm]) == 0.0, axis=(1, 2))
    assert same[:enter].all() and not same[enter + 1 : exit_ + 1].any() and same[done:].all()
    assert not same[done - 2]


def test_the_free_arm_keeps_its_swing(builtin):
    result = builtin.splice(SpliceRequest("walk", 4.0, right=HandTask("punch", start_time_s=1.0)))
    plain = _plain(builtin, "walk")
    arm = np.asarray(builtin.partition.left_arm)
    assert np.array_equal(result.clip.local_rot[:, arm], plain.local_rot[:, arm])


# -- tempo per hand, per kind ----------------------------------------------------------------------


def test_each_hand_keeps_its_own_tempo(builtin, paper):
    """Running plays reaches faster than walking (the velocity rule); ballistic actions stay within
    15% of their captured tempo and gestures 25%; a drink beside a punch keeps its own scale and
    finishes in the clip; the paper's linear mapping gives the second hand the first's scale."""
    shoulder = _shoulder_height(builtin)
    scales = {}
    for loco, z in (("walk", 2.0), ("run", 4.0)):
        info = builtin.splice(SpliceRequest(loco, 4.0, left=HandTask("reach", (0.6, shoulder - 0.05, z)))).report
        scales[loco] = info["hands"]["left"]["time_scale"]
    assert scales["run"] < scales["walk"]
    request = SpliceRequest(
        "walk", 5.0, left=HandTask("drink", start_time_s=0.6), right=HandTask("punch", start_time_s=1.0)
    )
    hands = builtin.splice(request).report["hands"]
    assert 0.85 - 1e-9 <= hands["right"]["time_scale"] <= 1.15 + 1e-9
    assert 0.75 - 1e-9 <= hands["left"]["time_scale"] <= 1.25 + 1e-9
    assert hands["left"]["end_time_s"] <= 5.0
    assert hands["left"]["tempo"]["rule"] != "linear"
    linear = paper.splice(request).report["hands"]
    assert (
        linear["right"]["time_scale"] == linear["left"]["time_scale"] and linear["right"]["tempo"]["rule"] == "linear"
    )


def test_a_manifest_tempo_range_bounds_the_scale(db):
    slow = {"left": {}, "right": {}}
    for hand, per_hand in db.actions.items():
        for action_id, action in per_hand.items():
            slow[hand][action_id] = replace(action, tempo_range=(1.0, 1.0)) if action_id == "drink" else action
    fixed = Splicer(replace(db, actions=slow))
    info = fixed.splice(SpliceRequest("run", 3.0, left=HandTask("drink"))).report["hands"]["left"]
    assert info["time_scale"] == 1.0 and info["tempo"]["range"] == [1.0, 1.0]


# -- direction ------------------------------------------------------------------------------------


def _punch_direction(splicer: Splicer, clip, info: dict, frame: int, facing_deg: float | None) -> tuple[float, float]:
    """(elevation, azimuth) of shoulder -> effector at a frame, in the facing frame (yaw, degrees)
    or, without one, in the clip's first character frame."""
    part = splicer.partition
    pos = clip.global_positions()
    hand = "right" if info["effector"]["joint"].startswith("Right") else "left"
    d = (_effector(clip, info) - pos[:, part.shoulder(hand)])[frame]
    if facing_deg is None:
        _, heading = character_frame(clip.slice(0, 1), part)
        local = quat.rotate(quat.conj(heading[0]), d)
    else:
        local = quat.rotate(quat.conj(quat.from_yaw(np.radians(facing_deg))), d)
    return float(np.degrees(np.arctan2(local[1], np.hypot(local[0], local[2])))), float(_yaw(local))


@pytest.mark.parametrize("which", ["builtin", "cmu"])
def test_a_punch_keeps_its_direction_on_the_run_and_walk(which, request):
    """The punch's elevation and azimuth at its apex, in the body's frame, stay within 5 deg of
    the capture's (the example it plays, at its apex frame)."""
    splicer = request.getfixturevalue(which)
    locomotion = "run" if which == "builtin" else "walk"
    result = splicer.splice(SpliceRequest(locomotion, 4.0, right=HandTask("punch", start_time_s=1.0)))
    info = result.report["hands"]["right"]
    f = _at(result.clip, info["contact_time_s"])
    travel = result.clip.root_pos[min(f + 30, result.clip.num_frames - 1)] - result.clip.root_pos[max(f - 30, 0)]
    spliced = _punch_direction(splicer, result.clip, info, f, float(_yaw(travel)))
    (played,) = info["examples"]
    example = next(e for e in splicer.db.actions["right"]["punch"].examples if e.source == played["source"])
    source = _punch_direction(splicer, example.clip, info, example.apex_frame, None)
    assert abs(spliced[0] - source[0]) < 5.0 and abs((spliced[1] - source[1] + 180) % 360 - 180) < 5.0


# -- loops, retargeting, updates, determinism, placement -------------------------------------------


@pytest.mark.parametrize("height_m", [1.5, 1.95])
def test_retargeted_characters_hit_a_target_both_can_reach(builtin, height_m):
    short = builtin.action_space("left", "reach", 1.5, locomotion="idle")
    tall = builtin.action_space("left", "reach", 1.95, locomotion="idle")
    common = common_reachable(short, tall)
    assert 0 < common.volume_m3 < min(_volume(short), _volume(tall))
    base = builtin.action_space("left", "reach", 1.75, locomotion="idle")
    np.testing.assert_allclose(tall.vertices, base.vertices * (1.95 / 1.75), atol=1e-9)
    idle = _plain(builtin, "idle", duration_s=3.0, height_m=height_m)
    origin, heading = character_frame(idle, builtin.partition)
    target = from_character_frame(common.vertices.mean(axis=0), origin[90], heading[90])
    task = HandTask("reach", tuple(target), contact_time_s=1.5)
    result = builtin.splice(SpliceRequest("idle", 3.0, character=Character(height_m), left=task))
    assert result.clip.skeleton.height() == pytest.approx(height_m, rel=1e-9)
    assert result.report["hands"]["left"]["contact_error_m"] < CONTACT_TOL_M


def _volume(space) -> float:
    from scipy.spatial import ConvexHull

    return ConvexHull(space.vertices).volume


def test_resplice_keeps_the_prefix_and_stays_smooth(builtin):
    """A mid-stream update: frames before the switch are the old splice's, the hand reaches the new
    target, and the effector's acceleration does not step at the switch (inertialization)."""
    shoulder = _shoulder_height(builtin)
    request = SpliceRequest("walk", 4.0, left=HandTask("reach", (0.6, shoulder - 0.05, 2.6)))
    first = builtin.splice(request)
    info = first.report["hands"]["left"]
    from_frame = _at(first.clip, info["start_time_s"] + 0.25)  # the hand is on its way
    new_target = (0.55, shoulder + 0.1, 2.9)
    second = builtin.resplice(request, first, from_frame, "left", new_target)
    assert np.array_equal(second.clip.local_rot[:from_frame], first.clip.local_rot[:from_frame])
    assert np.array_equal(second.clip.root_pos[:from_frame], first.clip.root_pos[:from_frame])
    moved = second.report["hands"]["left"]
    assert moved["target"] == list(new_target) and moved["contact_error_m"] < CONTACT_TOL_M

    def acc_steps(result):
        eff = _effector(result.clip, moved)
        acc = np.diff(eff, n=2, axis=0) * 3600.0
        return np.linalg.norm(np.diff(acc, axis=0), axis=1)[from_frame - 3 : from_frame + 1].max()

    fresh = builtin.splice(replace(request, left=HandTask("reach", new_target)))
    hard = second.clip.with_(
        local_rot=np.concatenate([first.clip.local_rot[:from_frame], fresh.clip.local_rot[from_frame:]])
    )
    assert acc_steps(second) < 10.0  # m/s^2 in one frame (the old 0.2 s cross-fade: ~40)
    assert acc_steps(type(second)(hard, moved)) > 2 * acc_steps(second)  # a hard switch would step


def test_resplice_to_a_target_already_passed_says_so_or_aims_at_what_it_can(builtin):
    """At 2.5 s the walker has passed z = 3.0 m: reaching back there is out of reach by the time
    the hand could get there; the update is refused with the clamp hint, or clamped honestly."""
    shoulder = _shoulder_height(builtin)
    first = builtin.splice(SpliceRequest("walk", 4.0, right=HandTask("drink")))
    from_frame = 150
    target = (0.6, shoulder - 0.05, 3.0)
    with pytest.raises(UnreachableTargetError, match="clamp"):
        builtin.resplice(SpliceRequest("walk", 4.0, right=HandTask("drink")), first, from_frame, "left", target)
    request = SpliceRequest("walk", 4.0, right=HandTask("drink"), on_unreachable="clamp")
    second = builtin.resplice(request, first, from_frame, "left", target)  # left had no task: a reach
    info = second.report["hands"]["left"]
    assert info["action"] == "reach" and second.report["resplice"]["contact_moved"] is True
    assert info["contact_time_s"] * 60 > from_frame
    assert info["aim_error_m"] < CONTACT_TOL_M
    assert (
        info["contact_error_m"] == pytest.approx(info["clamp_distance_m"], abs=0.05) and info["contact_error_m"] > 0.1
    )
    assert np.array_equal(second.clip.local_rot[:from_frame], first.clip.local_rot[:from_frame])


def test_splices_are_deterministic(builtin):
    target = (0.6, _shoulder_height(builtin) - 0.05, 2.0)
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


def test_a_new_start_moves_the_placed_locomotion(db, monkeypatch):
    """Starts differ per character in a game: the locomotion is looped and placed once per
    duration, and a splice at any start is the one at the origin moved rigidly, its target too,
    on an upper floor as well (the start's height is the floor the character frames stand on):
    the same motion to a nanometre, and bit for bit what a splicer that saw only that start makes."""
    from motionsplice.core.clip import Clip

    loops = []
    loop_to = Clip.loop_to
    monkeypatch.setattr(Clip, "loop_to", lambda clip, *a, **k: loops.append(a) or loop_to(clip, *a, **k))
    splicer = Splicer(db)
    target = np.asarray(_inside_target(splicer, "left", "reach", "walk", 2.0, 5))
    at_origin = splicer.splice(SpliceRequest("walk", 4.0, left=HandTask("reach", tuple(target), 2.0)))
    assert len(loops) == 1  # the walk looped to 4 s once, placed at the origin
    placed = []
    for position, heading_deg in (((1.5, 0.0, -2.0), 30.0), ((-4.0, 3.0, 7.0), -120.0)):
        turn = quat.from_yaw(np.radians(heading_deg))
        moved_target = quat.rotate(turn, target) + np.asarray(position)
        start = StartPose(position, heading_deg)
        request = SpliceRequest("walk", 4.0, start=start, left=HandTask("reach", tuple(moved_target), 2.0))
        moved = splicer.splice(request)
        np.testing.assert_allclose(
            moved.clip.root_pos, quat.rotate(turn, at_origin.clip.root_pos) + position, rtol=0, atol=1e-9
        )
        expected_rot = at_origin.clip.local_rot.copy()
        expected_rot[:, 0] = quat.mul(turn, expected_rot[:, 0])
        aligned = quat.align_hemisphere(moved.clip.local_rot, expected_rot)
        np.testing.assert_allclose(aligned, expected_rot, rtol=0, atol=1e-9)
        assert moved.report["hands"]["left"]["reachable"]
        placed.append((request, moved))
    assert len(loops) == 1  # the other starts moved it, looping nothing
    for request, moved in placed:
        alone = Splicer(db).splice(request)
        assert np.array_equal(moved.clip.local_rot, alone.clip.local_rot)
        assert np.array_equal(moved.clip.root_pos, alone.clip.root_pos)


def test_the_papers_modes_stay_selectable(paper):
    result = paper.splice(SpliceRequest("walk", 4.0, left=HandTask("drink", start_time_s=0.8)))
    modes = result.report["modes"]
    assert (modes["trunk"], modes["alignment"], modes["tempo"], modes["transitions"]) == (
        "replace",
        "horn",
        "linear",
        "crossfade",
    )
    with pytest.raises(RequestError, match="unknown trunk mode"):
        SpliceModes(trunk="fused")


# -- requests --------------------------------------------------------------------------------------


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
        {"left": {"action": "reach", "hold_s": -1.0}},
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
    request = SpliceRequest("walk", 2.0, left=HandTask("reach", (0.6, 1.3, 1.5)), on_unreachable="clamp")
    previous = builtin.splice(request)
    with pytest.raises(RequestError, match="hand"):
        builtin.resplice(request, previous, 10, "middle", [0.6, 1.3, 1.5])
    with pytest.raises(RequestError, match="target"):
        builtin.resplice(request, previous, 10, "right", [0.6, float("nan"), 1.5])
    with pytest.raises(RequestError, match="from_frame"):
        builtin.resplice(request, previous, 500, "left", [0.6, 1.3, 1.5])


# -- the real CMU capture --------------------------------------------------------------------------


def test_cmu_walk_punch_and_drink_on_real_capture(cmu):
    """Real clips: the left punch sent to a point inside its hull at 2 s, the right hand drinking."""
    target = _inside_target(cmu, "left", "punch", "walk", 2.0, 11, margin_m=0.0, other_action="drink")
    result = cmu.splice(
        SpliceRequest("walk", 4.0, left=HandTask("punch", tuple(target), contact_time_s=2.0), right=HandTask("drink"))
    )
    _assert_report_complete(result.report, {"left", "right"})
    left = result.report["hands"]["left"]
    assert left["reachable"] is True and left["contact_error_m"] < CONTACT_TOL_M
    _assert_lower_body_identical(cmu, result, _plain(cmu, "walk"))


def test_cmu_run_is_faster_than_walk_and_targets_outside_error(cmu):
    walk = cmu.splice(SpliceRequest("walk", 3.0, right=HandTask("drink")))
    run = cmu.splice(SpliceRequest("run", 3.0, right=HandTask("drink")))
    assert run.report["hands"]["right"]["time_scale"] <= walk.report["hands"]["right"]["time_scale"]
    with pytest.raises(UnreachableTargetError):
        cmu.splice(SpliceRequest("walk", 3.0, left=HandTask("punch", (3.0, 0.2, 1.0), contact_time_s=1.0)))
    with pytest.raises(RequestError, match="too few"):  # one drink example: no hull, so no target
        cmu.splice(SpliceRequest("walk", 3.0, right=HandTask("drink", (0.0, 1.5, 1.0))))
    with pytest.raises(RequestError, match="does not loop"):
        cmu.splice(SpliceRequest("start_walk_stop", 30.0))


def test_the_cmu_run_loops_without_a_hitch(cmu):
    """Upper-body angular acceleration at the cycle seams stays within 3x its median (the capture's
    first frames spin the neck at 700 deg/s: the loop's cycle leaves them out)."""
    clip = _plain(cmu, "run", duration_s=4.0)
    part = cmu.partition
    upper = np.concatenate([part.trunk, part.left_arm, part.right_arm])
    rot = clip.local_rot[:, upper]
    rates = quat.to_rotvec(quat.canonical(quat.mul(rot[1:], quat.conj(rot[:-1])))) * clip.fps
    acc = np.linalg.norm(np.diff(rates, axis=0), axis=-1).mean(axis=1) * clip.fps
    period = cmu.db.locomotion["run"].clip.num_frames - 1
    seams = np.arange(period, len(acc) - 2, period)
    assert len(seams) >= 3
    at_seams = max(acc[s - 2 : s + 2].max() for s in seams)
    assert at_seams <= 3.0 * np.median(acc), (at_seams, np.median(acc))


def test_composing_at_some_frames_gives_the_whole_clips_poses_there(builtin, monkeypatch):
    """The transitions' gaps read the composed arm at a few frames, composed there only: the same
    poses as composing the whole clip (to rounding), in both trunk modes, two hands acting."""
    # (the paper's modes cross-fade, which needs no gaps: its trunk with inertialized arms does)
    for splicer in (
        builtin,
        Splicer(builtin.db, modes=PAPER_MODES),
        Splicer(builtin.db, modes=SpliceModes(trunk="replace")),
    ):
        captured = {}
        compose_all = Splicer._layered_composition

        def capture(self, base, tracks, compose_all=compose_all, captured=captured):
            captured.update(base=base, tracks=tracks)
            return compose_all(self, base, tracks)

        monkeypatch.setattr(Splicer, "_layered_composition", capture)
        left = _inside_target(splicer, "left", "reach", "walk", 1.5, 3, other_action="drink")
        splicer.splice(SpliceRequest("walk", 3.0, left=HandTask("reach", tuple(left)), right=HandTask("drink")))
        monkeypatch.undo()
        base, tracks = captured["base"], captured["tracks"]
        actives = {hand: track.active for hand, track in tracks.items()}
        frames = np.array([0, 1, 40, 41, 90, 150, base.clip.num_frames - 1])
        whole = splicer._compose(base, tracks, actives)
        np.testing.assert_allclose(splicer._compose_at(base, tracks, actives, frames), whole[frames], atol=1e-12)


@pytest.mark.parametrize("duration_s", [2.99, 3.0])
def test_an_action_that_starts_as_the_clip_ends_is_no_error(builtin, duration_s):
    """A gesture may start at the duration (the request allows it): it is on at no frame, so
    nothing is inertialized, and the splice is the plain locomotion (to rounding: the layering
    still adds its zero layer)."""
    result = builtin.splice(SpliceRequest("walk", duration_s, right=HandTask("drink", start_time_s=duration_s)))
    plain = builtin.splice(SpliceRequest("walk", duration_s))
    np.testing.assert_allclose(result.clip.local_rot, plain.clip.local_rot, atol=1e-12)


@pytest.mark.parametrize(
    "mask, longest",
    [([], 0), ([True] * 5, 5), ([False] * 4, 0), ([True, False, True, True, False, True, True, True, False], 3)],
)
def test_the_longest_run_of_frames_within_reach(mask, longest):
    """within_2cm_s's count: the most consecutive True frames (the splice test checks it on frames)."""
    from motionsplice.method.splicer import _longest_run

    assert _longest_run(np.array(mask, dtype=bool)) == longest
