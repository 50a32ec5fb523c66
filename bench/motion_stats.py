"""Statistics of how a motion moves, for realism benchmarks: small pure functions of a Clip.

Conventions are the library's: Y up, metres, seconds, quaternions (x, y, z, w); the character
faces +Z and its left is +X. Angles are in degrees, angular rates in deg/s and deg/s², lengths
in cm where a name says so. Per-side results are dicts keyed "left" / "right".

Every function is vectorised over frames (loops run over joints, sides, repetitions or
contacts only) and rig-independent: angles come from world joint positions, or from local
rotations decomposed about axes taken from the rig's own bone offsets, never from a rig's
rest orientation. Which joints: the ones a `BodyPartition` names (hips = the thigh joints,
shoulder = the upper-arm joint, hand = the wrist, foot = the ankle, toe = the ball of the foot).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from motionsplice import BodyPartition, Clip, FootContacts, Skeleton
from motionsplice.core import quat
from scipy.signal import find_peaks

SIDES = ("left", "right")
UP = np.array([0.0, 1.0, 0.0])


# == quaternion and vector helpers ===========================================================


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (degrees) between vectors, robust near 0 and 180 (atan2 of |a x b| and a . b)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def _yaw_of_left_axis(left: np.ndarray) -> np.ndarray:
    """Heading (radians, 0 = +Z, +pi/2 = +X) of a body whose left axis is `left`: forward = left x up."""
    forward = np.cross(left, UP)
    return np.arctan2(forward[..., 0], forward[..., 2])


def _wrap_deg(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle) + 180.0) % 360.0 - 180.0


# == cycles and contacts ======================================================================


def heading_rad(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) unwrapped pelvis heading, radians: forward = (left hip - right hip) x up on the ground."""
    pos = clip.global_positions()
    return np.unwrap(_yaw_of_left_axis(pos[:, partition.left_hip] - pos[:, partition.right_hip]))


def repeat_cycle(clip: Clip, partition: BodyPartition, times: int) -> Clip:
    """A closed cycle (last frame = next repetition's first) played `times` times, frames concatenated.

    Each repetition is the cycle moved by the rigid ground transform that takes its first frame's
    character frame (root on the ground, pelvis heading) to its last frame's, so a veering cycle
    keeps veering. Nothing is blended: the seam is exactly what the cycle gives. The result has
    times * (F - 1) + 1 frames.
    """
    period = clip.num_frames - 1
    heading = heading_rad(clip, partition)
    step_q = quat.from_yaw(heading[-1] - heading[0])
    pivot = clip.root_pos[0] * np.array([1.0, 0.0, 1.0])
    shift = (clip.root_pos[-1] - clip.root_pos[0]) * np.array([1.0, 0.0, 1.0])
    roots, rots = [], []
    yaw_k, offset_k = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)  # T^k(x) = R^k x + offset_k
    for k in range(times):
        count = period + 1 if k == times - 1 else period  # the last repetition keeps its closing frame
        roots.append(quat.rotate(yaw_k, clip.root_pos[:count]) + offset_k)
        rot = clip.local_rot[:count].copy()
        rot[:, 0] = quat.mul(yaw_k, rot[:, 0])
        rots.append(rot)
        offset_k = quat.rotate(step_q, offset_k - pivot) + pivot + shift
        yaw_k = quat.mul(step_q, yaw_k)
    lt = clip.local_translation
    if lt is not None:
        lt = np.concatenate([lt[:period]] * (times - 1) + [lt])
    return clip.with_(root_pos=np.concatenate(roots), local_rot=np.concatenate(rots), local_translation=lt)


def mask_runs(mask: np.ndarray) -> np.ndarray:
    """(N, 2) inclusive [first, last] frames of each run of True in a (F,) bool mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return (edges.reshape(-1, 2) - np.array([0, 1])).astype(np.int64)


def repeat_contacts(contacts: FootContacts, period: int, times: int) -> FootContacts:
    """Contacts of a closed cycle of `period` frames repeated like `repeat_cycle` (seam contacts merged)."""
    frames = times * period + 1
    result = {}
    for side in SIDES:
        cycle = contacts.mask(side, period + 1)
        mask = np.zeros(frames, dtype=bool)
        for k in range(times):
            mask[k * period : k * period + period + 1] |= cycle
        result[side] = mask_runs(mask)
    return FootContacts(result["left"], result["right"], contacts.fps)


def complete_contacts(contacts: FootContacts, num_frames: int) -> dict[str, np.ndarray]:
    """Per side, the (N, 2) contacts that touch neither the clip's first nor its last frame, so
    that their start is a foot strike and their end a toe-off."""
    out = {}
    for side in SIDES:
        iv = np.asarray(contacts.side(side), dtype=np.int64).reshape(-1, 2)
        out[side] = iv[(iv[:, 0] > 0) & (iv[:, 1] < num_frames - 1)]
    return out


def toe_off_frames(contacts: FootContacts, num_frames: int) -> dict[str, np.ndarray]:
    """Per side, the last frames of contacts that end before the clip does."""
    out = {}
    for side in SIDES:
        ends = np.asarray(contacts.side(side), dtype=np.int64).reshape(-1, 2)[:, 1]
        out[side] = ends[ends < num_frames - 1]
    return out


def foot_strike_frames(contacts: FootContacts) -> dict[str, np.ndarray]:
    """Per side, the footstrike frames (`FootContacts.strikes`: explicit, or contact starts after frame 0)."""
    return {side: np.asarray(contacts.strikes(side), dtype=np.int64) for side in SIDES}


def frames_near(events: np.ndarray, num_frames: int, half_width: int) -> np.ndarray:
    """(num_frames,) bool: frames within +-half_width of any event frame."""
    mask = np.zeros(num_frames + 1, dtype=np.int64)
    events = np.asarray(events, dtype=np.int64)
    np.add.at(mask, np.clip(events - half_width, 0, num_frames), 1)
    np.add.at(mask, np.clip(events + half_width + 1, 0, num_frames), -1)
    return np.cumsum(mask)[:num_frames] > 0


def gait_cycles(strikes: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frame pairs of consecutive strikes of one foot: one gait cycle each."""
    strikes = np.sort(np.asarray(strikes, dtype=np.int64))
    return [(int(a), int(b)) for a, b in itertools.pairwise(strikes) if b > a]


def time_normalised(values: np.ndarray, first: int, last: int, samples: int = 101) -> np.ndarray:
    """values[first..last] (inclusive, frames on axis 0) linearly resampled to `samples` points, 0-100 %."""
    x = np.linspace(first, last, samples)
    flat = values.reshape(values.shape[0], -1)
    out = np.stack([np.interp(x, np.arange(values.shape[0]), flat[:, i]) for i in range(flat.shape[1])], -1)
    return out.reshape((samples, *values.shape[1:]))


def stride_frames(contacts: FootContacts, default: int) -> int:
    """Median frames between consecutive strikes of the same foot (default without two strikes)."""
    gaps = [np.diff(np.sort(contacts.strikes(side))) for side in SIDES]
    gaps = np.concatenate(gaps)
    gaps = gaps[gaps > 0]
    return int(np.median(gaps)) if gaps.size else int(default)


def standing_frames(clip: Clip, max_speed_mps: float = 0.25, smooth_s: float = 0.25) -> np.ndarray:
    """(F,) bool: the clip's leading and trailing runs of frames in which the root stands.

    Standing = the root's horizontal speed, averaged over smooth_s, below max_speed_mps (weight
    shifts while standing stay below it, the first step does not). Slow frames in the middle of
    the clip (a pause between steps) are not counted.
    """
    speed = np.linalg.norm(np.gradient(clip.root_pos[:, [0, 2]], axis=0), axis=-1) * clip.fps
    width = max(1, round(smooth_s * clip.fps))
    smooth = np.convolve(speed, np.ones(width) / width, mode="same")
    slow = smooth < max_speed_mps
    lead = np.cumprod(slow).astype(bool)
    trail = np.cumprod(slow[::-1]).astype(bool)[::-1]
    return lead | trail


# == joint angles (per frame) =================================================================


def _limb(clip: Clip, partition: BodyPartition, side: str, arm: bool) -> tuple[np.ndarray, ...]:
    """World positions (F, 3) of (shoulder, elbow, wrist) or (hip, knee, ankle) of one side."""
    pos = clip.global_positions()
    end = partition.hand(side) if arm else partition.foot(side)
    base = partition.shoulder(side) if arm else (partition.left_hip if side == "left" else partition.right_hip)
    middle = int(clip.skeleton.parents[end])
    return pos[:, base], pos[:, middle], pos[:, end]


def knee_flexion_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F, 2) knee flexion, left and right: the angle between thigh (hip -> knee) and shank
    (knee -> ankle) joint-position vectors; 0 = straight leg."""
    out = []
    for side in SIDES:
        hip, knee, ankle = _limb(clip, partition, side, arm=False)
        out.append(_angle_between_deg(knee - hip, ankle - knee))
    return np.stack(out, axis=-1)


def elbow_flexion_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F, 2) elbow flexion, left and right: the angle between upper arm (shoulder -> elbow) and
    forearm (elbow -> wrist) joint-position vectors; 0 = straight arm."""
    out = []
    for side in SIDES:
        shoulder, elbow, wrist = _limb(clip, partition, side, arm=True)
        out.append(_angle_between_deg(elbow - shoulder, wrist - elbow))
    return np.stack(out, axis=-1)


def chest_axes(clip: Clip, partition: BodyPartition) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal (left, up, forward) axes (F, 3) of the rigid chest.

    The chest is the joint the clavicles hang from. Its axes are the rig's rest-pose geometry
    carried by the chest's world rotation: left = rest left shoulder - rest right shoulder
    (upper-arm joints), up = rest head - rest pelvis made orthogonal to left, forward = left x up.
    Positions of the actual shoulder joints are not used, so clavicle shrugs do not tilt it.
    """
    sk = clip.skeleton
    chest = int(sk.parents[partition.left_arm[0]])
    rest = sk.rest_positions()
    rot = clip.global_rotations()[:, chest]
    left = _unit(quat.rotate(rot, rest[partition.left_shoulder] - rest[partition.right_shoulder]))
    up = quat.rotate(rot, rest[partition.head] - rest[partition.pelvis])
    up = _unit(up - np.sum(up * left, axis=-1, keepdims=True) * left)
    return left, up, np.cross(left, up)


def character_axes(clip: Clip, partition: BodyPartition) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left, up, forward) axes (F, 3) of the character frame: world up, pelvis heading from the hips."""
    yaw = heading_rad(clip, partition)
    forward = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], axis=-1)
    up = np.broadcast_to(UP, forward.shape)
    return np.cross(up, forward), up, forward


def shoulder_sagittal_angle_deg(clip: Clip, partition: BodyPartition, reference: str = "character") -> np.ndarray:
    """(F, 2) sagittal shoulder angle, left and right: the upper arm (shoulder -> elbow joint
    positions) projected on the sagittal plane, as its angle from the down axis; positive = forward
    (flexion), negative = behind the body (extension).

    reference "character" (default): the sagittal plane is the vertical plane along the pelvis
    heading and "down" is world down (`character_axes`); trunk lean counts as arm swing. This is
    the frame that reproduces the issue's numbers (e.g. CMU 16_35 -50..-17). reference "chest":
    the plane and the down axis of the rigid chest (`chest_axes`): the shoulder's own flexion.
    """
    _, up, forward = character_axes(clip, partition) if reference == "character" else chest_axes(clip, partition)
    out = []
    for side in SIDES:
        shoulder, elbow, _ = _limb(clip, partition, side, arm=True)
        arm = elbow - shoulder
        out.append(np.degrees(np.arctan2(np.sum(arm * forward, -1), -np.sum(arm * up, -1))))
    return np.stack(out, axis=-1)


def _twist_rad(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Twist angle (radians, in (-pi, pi]) of rotations q (F, 4) about a unit axis (3,).

    Swing-twist decomposition q = swing * twist: twist = normalise(projection of q's vector part
    on the axis, w). The angle is the same whichever side (parent or child frame) the axis is
    read in, as long as its coordinates are the same.
    """
    q = np.where(q[..., 3:] < 0, -q, q)
    return 2.0 * np.arctan2(q[..., :3] @ axis, q[..., 3])


def forearm_wrist_twist_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F, 2) forearm + wrist twist, left and right, unwrapped over time: the twist of the
    forearm joint's local rotation plus the twist of the wrist (hand joint) local rotation,
    both about the forearm's bone axis (the hand joint's rest offset from the forearm joint,
    in the forearm's frame): pronation/supination wherever the rig puts it."""
    out = []
    for side in SIDES:
        hand = partition.hand(side)
        forearm = int(clip.skeleton.parents[hand])
        axis = _unit(clip.skeleton.offsets[hand])
        total = _twist_rad(clip.local_rot[:, forearm], axis) + _twist_rad(clip.local_rot[:, hand], axis)
        out.append(np.degrees(np.unwrap(total)))
    return np.stack(out, axis=-1)


def progression_yaw_rad(clip: Clip, stride: int) -> np.ndarray:
    """(F,) unwrapped direction of travel, radians: the root's horizontal displacement over one
    stride centred on each frame, so the pelvis' side-to-side sway cancels. Near the clip's ends
    the one-stride window slides inside the clip rather than shrinking (a shorter window would
    let the sway back in). Frames with no travel keep the last direction."""
    length = int(np.clip(stride, 1, clip.num_frames - 1))
    idx = np.arange(clip.num_frames)
    first = np.clip(idx - length // 2, 0, clip.num_frames - 1 - length)
    d = clip.root_pos[first + length] - clip.root_pos[first]
    moving = np.hypot(d[:, 0], d[:, 2]) > 1e-6
    yaw = np.where(moving, np.arctan2(d[:, 0], d[:, 2]), np.nan)
    if not moving.any():
        return np.zeros(clip.num_frames)
    last = np.maximum.accumulate(np.where(moving, idx, -1))
    yaw = yaw[np.where(last >= 0, last, np.argmax(moving))]
    return np.unwrap(yaw)


def pelvis_yaw_deg(clip: Clip, partition: BodyPartition, stride: int) -> np.ndarray:
    """(F,) pelvis yaw relative to the line of progression, degrees: the pelvis heading (from the
    hip joints, `heading_rad`) minus the stride-averaged direction of travel (`progression_yaw_rad`),
    so a veering walk's turn is not counted as pelvis rotation."""
    return _wrap_deg(np.degrees(heading_rad(clip, partition) - progression_yaw_rad(clip, stride)))


def chest_pelvis_twist_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) chest-vs-pelvis twist, degrees: heading of the rigid chest (`chest_axes` left axis on
    the ground) minus the pelvis heading (hip joints); positive = chest turned to the left."""
    left, _, _ = chest_axes(clip, partition)
    pos = clip.global_positions()
    chest = _yaw_of_left_axis(left)
    pelvis = _yaw_of_left_axis(pos[:, partition.left_hip] - pos[:, partition.right_hip])
    return _wrap_deg(np.degrees(chest - pelvis))


def trunk_flexion_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) forward lean of the rigid chest, degrees: the chest's up axis (`chest_axes`) tilted
    toward the pelvis heading (`character_axes` forward), from world up; + = bent forward."""
    _, up, _ = chest_axes(clip, partition)
    _, world_up, forward = character_axes(clip, partition)
    return np.degrees(np.arctan2(np.sum(up * forward, -1), np.sum(up * world_up, -1)))


def chest_heading_deg(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) unwrapped heading of the rigid chest, degrees (its left axis on the ground, like the
    pelvis' `heading_rad` from the hips); + = turned to the left."""
    left, _, _ = chest_axes(clip, partition)
    return np.degrees(np.unwrap(_yaw_of_left_axis(left)))


def apex_turns_deg(clip: Clip, partition: BodyPartition, onset: int, apex: int) -> dict[str, float]:
    """How the body moved from an action's onset frame to its apex: the pelvis heading's and the
    chest heading's absolute change and the chest's forward-lean change (signed), degrees."""
    pelvis = np.degrees(heading_rad(clip, partition))
    chest = chest_heading_deg(clip, partition)
    flexion = trunk_flexion_deg(clip, partition)
    return {
        "pelvis_turn_deg": float(abs(pelvis[apex] - pelvis[onset])),
        "chest_turn_deg": float(abs(chest[apex] - chest[onset])),
        "trunk_flexion_change_deg": float(flexion[apex] - flexion[onset]),
    }


def early_stance_knee_deg(
    clip: Clip, partition: BodyPartition, contacts: FootContacts, share: float = 0.4
) -> dict[str, np.ndarray]:
    """Per side, the largest knee flexion (`knee_flexion_deg`) in the first `share` of each
    complete contact (`complete_contacts`): the loading response's flexion, degrees."""
    knee = knee_flexion_deg(clip, partition)
    out = {}
    for k, (side, intervals) in enumerate(complete_contacts(contacts, clip.num_frames).items()):
        out[side] = np.array([knee[a : a + max(1, round(share * (b - a))) + 1, k].max() for a, b in intervals])
    return out


# == scalar statistics ========================================================================


def value_range(values: np.ndarray) -> dict[str, float]:
    """{"range", "min", "max"} of a signal (NaNs ignored)."""
    lo, hi = float(np.nanmin(values)), float(np.nanmax(values))
    return {"range": hi - lo, "min": lo, "max": hi}


def peak_knee_flexion_difference_deg(clip: Clip, partition: BodyPartition) -> float:
    """|max left knee flexion - max right knee flexion| over the clip (`knee_flexion_deg`), degrees."""
    peak = knee_flexion_deg(clip, partition).max(axis=0)
    return float(abs(peak[0] - peak[1]))


def upper_body_joints(skeleton: Skeleton, partition: BodyPartition) -> np.ndarray:
    """Joint indices of the upper body: the trunk (spine, neck, head) and both arms from the
    clavicle down to the wrist. Finger joints are left out: capture barely sees them (CMU's
    index joint never moves, its finger and thumb joints spike) and the built-in rig's are
    frozen by design, so either would decide a median. With them, the built-in idle's median
    joint speed is 0.10 deg/s instead of the issue's 0.33."""
    fingers = set()
    for side in SIDES:
        hand = partition.hand(side)
        fingers.update(j for j in skeleton.descendants(hand) if j != hand)
    joints = np.concatenate([partition.trunk, partition.left_arm, partition.right_arm])
    return np.array([j for j in joints if j not in fingers], dtype=np.int64)


def _half_frame_angular_velocity(clip: Clip, joints: np.ndarray) -> np.ndarray:
    """(F-1, K, 3) angular velocity (rad/s) of the joints' local rotations between frames t and t+1,
    in the joint's own frame: rotvec(conj(q_t) q_t+1) * fps."""
    q = clip.local_rot[:, joints]
    return quat.to_rotvec(quat.mul(quat.conj(q[:-1]), q[1:])) * clip.fps


def angular_speed_deg_s(clip: Clip, joints: np.ndarray) -> np.ndarray:
    """(F, K) angular speed of the joints' local rotations, deg/s (mean of the two half-frame
    speeds around each frame; one-sided at the ends)."""
    speed = np.degrees(np.linalg.norm(_half_frame_angular_velocity(clip, joints), axis=-1))
    padded = np.concatenate([speed[:1], speed, speed[-1:]])
    return 0.5 * (padded[:-1] + padded[1:])


def angular_acceleration_deg_s2(clip: Clip, joints: np.ndarray) -> np.ndarray:
    """(F, K) angular acceleration magnitude of the joints' local rotations, deg/s²: the change of
    the half-frame angular velocity across each frame times fps (a 3-frame stencil). NaN on the
    first and last frame."""
    omega = _half_frame_angular_velocity(clip, joints)
    acc = np.full((clip.num_frames, len(joints)), np.nan)
    acc[1:-1] = np.degrees(np.linalg.norm(np.diff(omega, axis=0), axis=-1)) * clip.fps
    return acc


def ankle_acceleration_p99_deg_s2(
    clip: Clip,
    partition: BodyPartition,
    events: dict[str, np.ndarray],
    window_s: float = 0.1,
    percentile: float = 99.0,
) -> dict[str, float]:
    """Per side: the given percentile of the ankle's angular acceleration (`angular_acceleration_deg_s2`
    of the foot joint's local rotation, i.e. the foot relative to the shank) over the frames within
    +-window_s of that foot's events (toe-offs or foot strikes), deg/s². NaN without events."""
    half = round(window_s * clip.fps)
    out = {}
    for side in SIDES:
        acc = angular_acceleration_deg_s2(clip, np.array([partition.foot(side)]))[:, 0]
        near = frames_near(events[side], clip.num_frames, half) & np.isfinite(acc)
        out[side] = float(np.percentile(acc[near], percentile)) if near.any() else float("nan")
    return out


def step_widths_cm(clip: Clip, partition: BodyPartition, contacts: FootContacts) -> dict[str, np.ndarray]:
    """Per side, the step width of each of its footprints, cm.

    Footprint = the ankle's ground position at mid-stance (middle frame of a contact that neither
    touches the clip's first nor its last frame). A footprint's step width is its distance from
    the line through the other foot's footprints just before and after it (the gait-lab
    definition; independent of any heading estimate, so veering walks are fine).

    The issue's numbers (built-in 17.0 / 9.8, CMU 8.1 / 20.3 / 4.0) were not reproduced exactly
    by this or by an ankle-to-ankle lateral distance at mid-stance; this one ranks the clips as
    the issue does (the run narrower than the walk), the ankle-to-ankle one does not.
    """
    pos = clip.global_positions()
    complete = complete_contacts(contacts, clip.num_frames)
    mids = np.concatenate([complete[s][:, 0] + (complete[s][:, 1] - complete[s][:, 0]) // 2 for s in SIDES])
    sides = np.concatenate([np.full(len(complete[s]), k) for k, s in enumerate(SIDES)])
    order = np.argsort(mids, kind="stable")
    mids, sides = mids[order], sides[order]
    ankle = np.where(sides[:, None] == 0, pos[mids, partition.left_foot], pos[mids, partition.right_foot])[:, [0, 2]]
    out = {side: np.zeros(0) for side in SIDES}
    if len(mids) < 3:
        return out
    before, here, after = ankle[:-2], ankle[1:-1], ankle[2:]
    alternate = (sides[:-2] == sides[2:]) & (sides[:-2] != sides[1:-1])
    line = after - before
    length = np.linalg.norm(line, axis=-1)
    cross = line[:, 0] * (here - before)[:, 1] - line[:, 1] * (here - before)[:, 0]
    width = 100.0 * np.abs(cross) / np.where(length > 0, length, np.nan)
    for k, side in enumerate(SIDES):
        out[side] = width[alternate & (sides[1:-1] == k)]
    return out


def toe_slide_cm(clip: Clip, partition: BodyPartition, contacts: FootContacts) -> dict[str, np.ndarray]:
    """Per side, the toe's horizontal travel during each complete contact, cm: the largest
    horizontal distance between any two positions of the toe joint (ball of the foot) while
    its foot is in contact (a planted ball travels 0; the diameter is not inflated by jitter
    the way a path length is). Only complete contacts (`complete_contacts`) count."""
    pos = clip.global_positions()
    out = {}
    for side, intervals in complete_contacts(contacts, clip.num_frames).items():
        toe = pos[:, partition.toe(side)][:, [0, 2]]
        values = []
        for a, b in intervals:
            p = toe[a : b + 1]
            values.append(np.linalg.norm(p[:, None] - p[None], axis=-1).max())
        out[side] = 100.0 * np.array(values)
    return out


def foot_sink_cm(clip: Clip, partition: BodyPartition, contacts: FootContacts) -> dict[str, float]:
    """Per side, how far the foot sinks below its stance level, cm (0 if never).

    For the ankle and the toe joint each: stance level = the median of its height over the
    frames its foot is in contact (a planted ball's height; for the ankle the flat foot's, as
    the heel is down for most of a stance); sink = stance level - the joint's lowest height
    anywhere in the clip. The larger of ankle and toe is reported. A median, not a low
    percentile, so that a foot pushed down over a stretch of its stance (a blended seam) still
    shows as sinking.
    """
    pos = clip.global_positions()
    out = {}
    for side in SIDES:
        mask = contacts.mask(side, clip.num_frames)
        sink = 0.0
        for joint in (partition.foot(side), partition.toe(side)):
            height = pos[:, joint, 1]
            level = np.median(height[mask] if mask.any() else height)
            sink = max(sink, float(level - height.min()))
        out[side] = 100.0 * sink
    return out


def median_joint_speed_deg_s(clip: Clip, joints: np.ndarray, frames: np.ndarray | None = None) -> float:
    """Median over joints and frames (a bool mask or indices, default all) of the local angular
    speed (`angular_speed_deg_s`), deg/s."""
    speed = angular_speed_deg_s(clip, joints)
    return float(np.median(speed if frames is None else speed[frames]))


def upper_body_acceleration_deg_s2(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F,) mean over the upper-body joints (`upper_body_joints`) of the local angular acceleration
    magnitude (`angular_acceleration_deg_s2`), deg/s²; NaN on the first and last frame."""
    return np.mean(angular_acceleration_deg_s2(clip, upper_body_joints(clip.skeleton, partition)), axis=1)


def seam_ratio(clip: Clip, partition: BodyPartition, seam_frame: int, half_width: int = 1) -> float:
    """Upper-body angular acceleration at a loop seam over its median: the largest
    `upper_body_acceleration_deg_s2` within +-half_width frames of seam_frame (the seam frame's
    3-frame stencil spans both repetitions; its neighbours catch a blend's edge) divided by the
    median over the whole clip. About 1 = an ordinary frame; a pop or a kink at the seam shows
    as a large ratio."""
    acc = upper_body_acceleration_deg_s2(clip, partition)
    near = acc[max(seam_frame - half_width, 0) : seam_frame + half_width + 1]
    return float(np.nanmax(near) / np.nanmedian(acc))


def acceleration_over_median(clip: Clip, partition: BodyPartition) -> np.ndarray:
    """(F - 2,) `upper_body_acceleration_deg_s2` over its median at every interior frame: the
    distribution a seam's `seam_ratio` is compared with."""
    acc = upper_body_acceleration_deg_s2(clip, partition)[1:-1]
    return acc / np.median(acc)


# == actions: apexes and wrist speed profiles ==================================================


def arm_length(clip: Clip, partition: BodyPartition, hand: str) -> float:
    """Shoulder-to-wrist length along the bones (upper arm + forearm offsets) of the rig, m."""
    sk = clip.skeleton
    wrist = partition.hand(hand)
    elbow = int(sk.parents[wrist])
    return float(np.linalg.norm(sk.offsets[wrist]) + np.linalg.norm(sk.offsets[elbow]))


def action_apex_frames(
    clip: Clip,
    partition: BodyPartition,
    hand: str,
    kind: str,
    min_separation_s: float = 0.4,
    prominence_share: float = 0.25,
) -> np.ndarray:
    """Apex frames of one hand's actions: prominent peaks of the wrist's distance from the shoulder
    joint (kind "punch"/"reach") or of its closeness to the head joint (kind "drink").

    A peak counts when it stands out by prominence_share of the arm length; apexes of the same
    hand are at least min_separation_s apart. The apex is the peak frame itself (no refinement).
    """
    pos = clip.global_positions()
    wrist = pos[:, partition.hand(hand)]
    if kind == "drink":
        signal = -np.linalg.norm(wrist - pos[:, partition.head], axis=-1)
    else:
        signal = np.linalg.norm(wrist - pos[:, partition.shoulder(hand)], axis=-1)
    peaks, _ = find_peaks(
        signal,
        prominence=prominence_share * arm_length(clip, partition, hand),
        distance=max(1, round(min_separation_s * clip.fps)),
    )
    return peaks.astype(np.int64)


def wrist_speed(clip: Clip, hand_joint: int) -> np.ndarray:
    """(F,) world speed of the wrist joint, m/s (central differences)."""
    return np.linalg.norm(np.gradient(clip.global_positions()[:, hand_joint], axis=0), axis=-1) * clip.fps


@dataclass(frozen=True)
class WristProfile:
    """Wrist speed profile of one action example (see `wrist_speed_profile`)."""

    peak_time_ratio: float  # (peak - onset) / (arrival - onset); 0.5 = symmetric bell
    overshoot_cm: float  # how far the wrist passes its settling position along the approach
    hold_s: float  # time the wrist stays below slow_fraction of its peak speed around the apex
    peak_speed_mps: float
    onset: int  # frames
    peak: int
    arrival: int
    hold_end: int


def wrist_speed_profile(
    clip: Clip,
    hand_joint: int,
    apex_frame: int,
    first: int = 0,
    stop: int | None = None,
    slow_fraction: float = 0.05,
) -> WristProfile:
    """The approach of one action example to its apex, from the wrist joint's world speed
    (`wrist_speed`); "slow" = below slow_fraction of the peak speed.

    Frames [first, stop) are the example (default the whole clip). Peak = the fastest frame from
    first to the apex. Onset = the last slow frame before the peak (else first). Arrival = the
    first slow frame from the peak to 0.1 s after the apex (else the slowest frame there: a punch
    turns back without stopping). peak_time_ratio = (peak - onset) / (arrival - onset), the
    issue's "time of peak wrist speed / duration" with the duration taken as the approach.
    hold_s = time from the arrival to the last frame of the run of slow frames starting there
    (0 when the arrival is not slow, and for a single slow frame: an instant stop is no hold).
    Settling position = the wrist at the end of the hold (the arrival without one); overshoot_cm
    = the furthest the wrist gets beyond it along the onset-to-settling direction, from onset to
    settling.
    """
    stop = clip.num_frames if stop is None else stop
    wrist = clip.global_positions()[first:stop, hand_joint]
    speed = wrist_speed(clip, hand_joint)[first:stop]
    apex = int(np.clip(apex_frame - first, 1, len(speed) - 1))
    peak = int(np.argmax(speed[: apex + 1]))
    slow = speed < slow_fraction * speed[peak]
    before = np.flatnonzero(slow[:peak])
    onset = int(before[-1]) if before.size else 0
    end = min(len(speed), apex + round(0.1 * clip.fps) + 1)
    after = np.flatnonzero(slow[peak:end])
    if after.size:
        arrival = peak + int(after[0])
        hold = int(np.argmin(np.concatenate([slow[arrival:], [False]])))  # length of the slow run
    else:
        arrival = peak + int(np.argmin(speed[peak:end]))
        hold = 0
    hold_end = arrival + max(hold - 1, 0)
    settle = wrist[hold_end]
    direction = settle - wrist[onset]
    norm = np.linalg.norm(direction)
    beyond = (wrist[onset : hold_end + 1] - settle) @ (direction / norm) if norm > 0 else np.zeros(1)
    return WristProfile(
        peak_time_ratio=float((peak - onset) / max(arrival - onset, 1)),
        overshoot_cm=100.0 * float(max(beyond.max(), 0.0)),
        hold_s=max(hold - 1, 0) / clip.fps,
        peak_speed_mps=float(speed[peak]),
        onset=first + onset,
        peak=first + peak,
        arrival=first + arrival,
        hold_end=first + hold_end,
    )


def example_bounds(speed: np.ndarray, apexes: np.ndarray, fps: float, max_s: float = 1.5) -> list[tuple[int, int]]:
    """[first, stop) frames of one example per apex in a clip of repeated actions: each example
    runs from the slowest wrist frame between the previous apex and this one (at most max_s
    before it) to the slowest frame between this apex and the next (at most max_s after)."""
    reach = round(max_s * fps)
    apexes = np.sort(np.asarray(apexes, dtype=np.int64))
    bounds = []
    for i, apex in enumerate(apexes):
        lo = max(int(apexes[i - 1]) if i > 0 else 0, apex - reach)
        hi = min(int(apexes[i + 1]) if i + 1 < len(apexes) else len(speed) - 1, apex + reach)
        first = lo + int(np.argmin(speed[lo : apex + 1]))
        last = apex + int(np.argmin(speed[apex : hi + 1]))
        bounds.append((int(first), int(last) + 1))
    return bounds
