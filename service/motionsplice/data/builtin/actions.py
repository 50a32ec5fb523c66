"""Per-hand actions (reach, punch, knock, drink) and the two-handed samples, as standing programs.

Every example stands at the origin facing +Z, starts and ends in the neutral pose (hands
hanging) and is placed by its PALM (the splicer's default effector, halfway from the wrist to
the knuckles): `apex_frame` is the frame at which the palm is exactly on the apex target.

How the body moves (timings in `_reach`, `_punch`, `_knock`, `_drink`):

- Anticipation: the trunk, the clavicle and the gaze start before the hand (about 0.1-0.15 s)
  and the hand is carried by the chest until its own motion takes over.
- The hand travels a curved path (bowed forward and away from the shoulder) with a human speed
  profile (a bell peaking before half-way, `curves.beta_progress`), overshoots the target by a
  centimetre or so and settles onto it; the apex is the settled frame, then the hand goes back
  at once (no frozen hold: it is slow for a few frames only). The trunk returns after the hand
  (follow-through) with a small overshoot of its rest.
- The trunk pose at the apex comes from the trunk model (`trunk.solve_trunk`: what makes the
  target comfortably reachable); the head turns part of the way toward the target.
- A punch turns the body into the strike rather than bowing: a designed apex turn (the pelvis
  yaws 12 deg and shifts onto the punching side, the trunk twists 18 deg more and bends 4 deg;
  CMU 143_23's punches turn the pelvis 8-28 deg and the chest 23-41 deg), the target at full
  extension from it, or (every other punch, the first included) at 90% of it, landing with the elbow bent, so the
  punches' hull has depth that blends can reach. The body winds up a little first, the pelvis leads the trunk, the fist
  speeds up until the impact (ballistic), pronating, and retracts at once.
- A knock raps three times with the wrist (the hand flexes onto the door and cocks back, the
  forearm following a little); the apex is the first contact.
- A drink brings the bottle to the mouth while the head comes forward to meet it, rides the
  head as it tilts back to drink, then lowers it and returns.
- The other arm hangs: partly carried by the chest, partly by gravity, so it sways as the
  trunk moves.

Two-handed samples: both hands (or one) go to shared targets and hold there; their trunk is
the trunk model's for the acting hands (the ground truth of the layered trunk model); the
head takes back a quarter of the trunk rotation each at Neck1 and Head (the gaze stays level).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motionsplice.core import quat
from motionsplice.data.builtin.body import (
    NEUTRAL_HAND_FLEX_RAD,
    RELAXED_CURL_RAD,
    chain_world,
    clavicle_local,
    identity_pose,
    neutral_palm_chest,
    normalized,
    set_trunk,
)
from motionsplice.data.builtin.curves import beta_progress, min_jerk, window
from motionsplice.data.builtin.rig import FPS, HANDS, SIDE, Rig, mirror_x
from motionsplice.data.builtin.standing import Program, neutral_program
from motionsplice.data.builtin.trunk import solve_trunk, trunk_local_rotations

COMFORT_FRACTION = 0.86  # comfortable reach: this share of the straight arm's length
REACH_FRACTION = 0.97  # apex wrists keep the elbow a little bent
PUNCH_FRACTION = 0.998  # punches end at full extension (the palm off the arm line leaves the elbow ~10-17 deg)
# ... except every other one, at a closer target, lands with the elbow bent: a hull of straight-arm
# apexes is a shell whose inside no blend of straight arms reaches (targets inside need a bend)
SHORT_PUNCH_FRACTION = 0.90
TRUNK_STIFFNESS = np.array([0.08, 0.06, 0.12])  # flexion, twist, lateral bend (m^2 / rad^2)
# a punch turns the body rather than bowing it: the pelvis yaws and the trunk twists on top
# (CMU 143_23 at the apex: pelvis 8-28 deg, chest 23-41 deg, flexion change -0.3..12 deg)
PUNCH_PELVIS_YAW_RAD = np.deg2rad(12.0)
PUNCH_TRUNK = np.deg2rad([4.0, 18.0, 0.0])  # flexion, twist toward the other side, lateral bend


def punch_shift(hand: str) -> np.ndarray:
    """The pelvis' shift at a punch's apex: forward and onto the punching side's foot."""
    return np.array([0.015 * SIDE[hand], 0.0, 0.03])


TWO_HANDED_SAMPLES = 64
GAZE_SHARE = 0.55  # the head turns this share of the way toward a target (the eyes do the rest)


def _frames(seconds: float) -> int:
    return max(round(seconds * FPS), 1)


def _ease(t: np.ndarray, start: float, duration: float, a: float = 2.0, b: float = 2.0) -> np.ndarray:
    """0 -> 1 from t = start over `duration` seconds with a beta speed profile (a = b = 2: min-jerk)."""
    return beta_progress((np.asarray(t) - start) / max(duration, 1e-9), a, b)


# -- targets ---------------------------------------------------------------------------------------


def target_from_spherical(rig: Rig, hand: str, azimuth_deg, elevation_deg, distance_m) -> np.ndarray:
    """World targets around the hand's rest shoulder (standing at the origin, facing +Z).

    azimuth: from straight ahead (0) toward the hand's side (90 = lateral); elevation: up from
    the horizontal.
    """
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    direction = np.stack([SIDE[hand] * np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=-1)
    return rig.rest_shoulder_world(hand) + np.asarray(distance_m)[..., None] * direction


# Reaches that fill the goal hull's interior (azimuth deg, elevation deg, distance m from the
# shoulder). The two shells alone leave a hollow near the shoulder inside their convex hull
# that no blend reaches (a blend's hand is never nearer the shoulder than its nearest example,
# since blended elbows flex between the examples'). The fill: elbow-bent reaches in front of /
# beside / above / below the shoulder, a little inside where the shells' hull begins along
# each direction; and the hull's side faces between the shells (medial and lateral-back, low
# front, high); nothing low behind the hip.
ELBOW_BENT_AZ = (-15.0, 20.0, 55.0, 90.0)
ELBOW_BENT_EL = (50.0, 20.0, -10.0, -40.0)
ELBOW_BENT_D = ((0.25, 0.19, 0.19, 0.27), (0.20, 0.17, 0.17, 0.21), (0.20, 0.17, 0.17, 0.21), (0.25, 0.18, 0.18, 0.28))
REACH_FILL = np.array(
    [(a, e, ELBOW_BENT_D[i][j]) for i, e in enumerate(ELBOW_BENT_EL) for j, a in enumerate(ELBOW_BENT_AZ)]
    + [(a, e, 0.50) for a in (-28.0, 110.0) for e in (-40.0, -12.0, 18.0, 45.0)]
    + [(a, -56.0, d) for a in (10.0, 45.0, 75.0) for d in (0.30, 0.45)]
    + [(106.0, -15.0, 0.30), (106.0, 15.0, 0.30), (30.0, 66.0, 0.36), (75.0, 66.0, 0.36), (-22.0, 10.0, 0.30)]
)


def reach_design(rig: Rig, hand: str) -> np.ndarray:
    """Nominal palm targets: two shells (6 azimuths x 4 elevations x 2 distances, jittered) plus 4
    overhead, then the interior fill (`REACH_FILL`, jittered from its own seed)."""
    rng = np.random.default_rng(7 if hand == "left" else 11)
    az_grid = np.array([-25.0, 10.0, 40.0, 65.0, 90.0, 110.0])
    el_grid = np.array([-45.0, -15.0, 15.0, 45.0])
    az, el = np.meshgrid(az_grid, el_grid, indexing="ij")
    az = np.repeat(az.ravel(), 2) + rng.uniform(-7, 7, az.size * 2)
    el = np.repeat(el.ravel(), 2) + rng.uniform(-6, 6, el.size * 2)
    az = np.where(el < -20, np.minimum(az, 92.0), az)  # nothing low behind the hip
    dist = np.tile([0.44, 0.68], az_grid.size * el_grid.size) + rng.uniform(-0.04, 0.04, az.size)
    over_az = np.array([0.0, 35.0, 70.0, 100.0]) + rng.uniform(-5, 5, 4)
    over_el = np.full(4, 72.0) + rng.uniform(-5, 5, 4)
    over_d = np.array([0.54, 0.64, 0.56, 0.64])
    fill = np.random.default_rng(107 if hand == "left" else 111)
    fill_az = REACH_FILL[:, 0] + fill.uniform(-5, 5, len(REACH_FILL))
    fill_el = REACH_FILL[:, 1] + fill.uniform(-4, 4, len(REACH_FILL))
    fill_az = np.where(fill_el < -20, np.minimum(fill_az, 92.0), fill_az)
    fill_d = REACH_FILL[:, 2] + 0.04 + fill.uniform(-0.01, 0.01, len(REACH_FILL))  # palm: 4 cm past the wrist
    return target_from_spherical(
        rig,
        hand,
        np.concatenate([az, over_az, fill_az]),
        np.concatenate([el, over_el, fill_el]),
        np.concatenate([dist, over_d, fill_d]),
    )


def punch_design(rig: Rig, hand: str) -> np.ndarray:
    az = np.array([-12.0, -5.0, -8.0, 25.0, 5.0, -2.0, 12.0, -15.0])  # slightly toward the midline, one hook-like
    el = np.array([5.0, -12.0, -28.0, 0.0, 18.0, 10.0, -18.0, -5.0])
    return target_from_spherical(rig, hand, az, el, np.full(az.size, 0.7))


def knock_design(rig: Rig, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """Door contact points (palm) and the door's normal (pointing at the character)."""
    sh = rig.rest_shoulder_world(hand)
    offsets = [[-0.1, 0.05, 0.48], [0.0, -0.12, 0.46], [0.46, 0.0, 0.18], [0.3, 0.1, 0.38]]
    normals = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [-0.7071, 0.0, -0.7071]]
    return sh + mirror_x(hand, offsets), normalized(mirror_x(hand, normals))


MOUTH_IN_HEAD = np.array([0.0, 0.045, 0.1])  # the mouth, in the head joint's frame
DRINK_PALM_FROM_MOUTH = np.array([[0.03, -0.11, 0.03], [0.045, -0.12, 0.04], [0.02, -0.105, 0.035]])


# -- trunk and reachability ----------------------------------------------------------------------


def _rest_program_arrays(rig: Rig, samples: int, root_yaw=None, root_shift=None):
    """Pelvis (position, rotation) of S standing poses: at rest, or yawed and shifted (a punch)."""
    root_pos = np.broadcast_to(rig.stand_root, (samples, 3))
    if root_shift is not None:
        root_pos = root_pos + root_shift
    yaw = np.zeros(samples) if root_yaw is None else np.asarray(root_yaw, dtype=float)
    return root_pos, quat.from_yaw(yaw)


def _shoulders_for_targets(
    rig: Rig, trunk_r: np.ndarray, targets: np.ndarray, root_yaw=None, root_shift=None
) -> np.ndarray:
    """(S, 2, 3) world shoulder joints of standing poses with trunk r, clavicles following targets."""
    sk = rig.skeleton
    poses = trunk_r.shape[0]
    local_rot = identity_pose(rig, poses)
    local_rot[:, [rig.j(n) for n in ("LowerBack", "Spine", "Spine1")]] = trunk_local_rotations(trunk_r)
    root_pos, root_rot = _rest_program_arrays(rig, poses, root_yaw, root_shift)
    chest_pos, chest_rot = chain_world(rig, root_pos, root_rot, local_rot, rig.j("Spine1"))
    out = np.empty((poses, 2, 3))
    for k, hand in enumerate(HANDS):
        target_chest = quat.rotate(quat.conj(chest_rot), targets[:, k] - chest_pos)
        clav = clavicle_local(hand, target_chest - rig.rest_shoulder_chest(hand))
        clav_j, arm_j = rig.side_j(hand, "LeftShoulder"), rig.side_j(hand, "LeftArm")
        clav_pos = chest_pos + quat.rotate(chest_rot, sk.offsets[clav_j])
        out[:, k] = clav_pos + quat.rotate(quat.mul(chest_rot, clav), sk.offsets[arm_j])
    return out


def apex_trunk(rig: Rig, targets: np.ndarray, weights: np.ndarray, stiffness=TRUNK_STIFFNESS):
    """The trunk model's rotation (S, 3) for palm targets (S, 2, 3) with hand weights (S, 2),
    standing at rest."""
    root_pos, root_rot = _rest_program_arrays(rig, targets.shape[0])
    comfort = COMFORT_FRACTION * rig.arm_length
    return solve_trunk(rig.skeleton, root_pos, root_rot, targets, weights, rig.shoulder_joints(), comfort, stiffness)


# -- one example ------------------------------------------------------------------------------------


@dataclass
class Example:
    """One action example before posing: its program and where and when its palm meets the target."""

    label: str
    hand: str
    kind: str
    program: Program
    apex_frame: int
    apex_target: np.ndarray  # (3,) the palm's world position at the apex frame


def _neutral_palm_world(rig: Rig, hand: str) -> np.ndarray:
    return rig.chest_rest + neutral_palm_chest(rig, hand)


def _gaze(rig: Rig, target: np.ndarray) -> np.ndarray:
    """(pitch, yaw, 0) rotation vector that points the head at a world target (clamped)."""
    head = rig.stand_root + rig.skeleton.rest_positions()[rig.j("Head")] + np.array([0.0, 0.08, 0.08])
    d = target - head
    yaw = np.clip(np.arctan2(d[..., 0], d[..., 2]), -1.1, 1.1)
    pitch = np.clip(-np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2])), -0.6, 0.7)
    return np.stack([pitch, yaw, np.zeros_like(yaw)], axis=-1)


def _set_head(prog: Program, trunk: np.ndarray, gaze: np.ndarray) -> None:
    """Neck and head: take back part of the trunk's rotation (the gaze stays level) and turn toward
    the gaze (rotation vectors, (F, 3))."""
    prog.neck[:] = 0.3 * gaze - 0.1 * trunk
    prog.head[:] = 0.35 * gaze - 0.2 * trunk


def _hang_other(rig: Rig, prog: Program, other: int, motion: np.ndarray) -> None:
    """The free arm hangs partly from the chest and partly under gravity (world), so it sways a
    little as the trunk turns; motion (F,) in [0, 1] is how much the body is moving."""
    hand = HANDS[other]
    prog.palm_world[:, other] = _neutral_palm_world(rig, hand)
    gravity = 0.35 * motion
    prog.anchor[:, other] = np.stack([1.0 - gravity, gravity, np.zeros_like(gravity)], axis=1)


def _carried(prog: Program, k: int, goal: np.ndarray, s: np.ndarray, bulge=None) -> None:
    """The acting palm at progress s from its rest, carried by the moving chest (s = 0), toward a
    world goal (F, 3) (s = 1; past it while s > 1): palm = (1 - s) rest + s goal, plus a bow
    bulge * sin(pi s) off that line. So the hand starts from wherever the trunk has taken it."""
    s = np.asarray(s, dtype=float)
    prog.palm_world[:, k] = goal
    if bulge is not None:  # s * (goal + pi bulge sinc(s)) = s goal + bulge sin(pi s)
        prog.palm_world[:, k] = goal + np.pi * np.sinc(np.clip(s, 0.0, 1.0))[:, None] * bulge
    prog.anchor[:, k] = np.stack([1.0 - s, s, np.zeros_like(s)], axis=1)


def _bulge(rig: Rig, hand: str, start: np.ndarray, target: np.ndarray, forward_m: float) -> np.ndarray:
    """Offset (3,) of a hand path's middle from the straight line: a little forward, and away from
    the shoulder where the line would pass close to it (the elbow cannot fold that far)."""
    shoulder = rig.rest_shoulder_world(hand)
    bulge = np.array([0.0, 0.0, forward_m])
    middle = 0.5 * (start + target) + bulge - shoulder
    dist = np.linalg.norm(middle)
    clearance = 0.32
    if dist < clearance:
        bulge = bulge + (clearance - dist) * middle / max(dist, 1e-9)
    return bulge


def _reach_wrist(target_dir_chest: np.ndarray) -> np.ndarray:
    """Apex wrist (supination, flexion, radial deviation) of a reach toward a direction (chest frame,
    left side): the palm turns to face forward-down for targets ahead, up for low targets."""
    forward, up = target_dir_chest[2], target_dir_chest[1]
    supination = np.deg2rad(35.0) * max(forward, 0.0) - np.deg2rad(15.0) * max(-up, 0.0)
    return np.array([supination, np.deg2rad(-12.0), np.deg2rad(4.0)])


def reach(rig: Rig, hand: str, number: int, target: np.ndarray, trunk_apex: np.ndarray) -> Example:
    """A reach: anticipation, a curved approach with overshoot and settle, no frozen apex, return
    with the trunk's follow-through."""
    k = HANDS.index(hand)
    start = _neutral_palm_world(rig, hand)
    dist = float(np.linalg.norm(target - start))
    lead, go, settle = _frames(0.15), _frames(0.4 + 0.45 * dist), _frames(0.12)  # the trunk starts 0.12 s early
    back, tail = _frames(0.45 + 0.5 * dist), _frames(0.35)
    apex = lead + go + settle
    n = apex + back + tail + 1
    t = np.arange(n) / FPS
    t_on, t_apex = lead / FPS, apex / FPS
    go_s, back_s = go / FPS, back / FPS
    over = min(0.012, 0.03 * dist) / max(dist, 1e-9)  # about a centimetre past the target
    s = np.where(
        t < t_on + go_s,
        (1 + over) * _ease(t, t_on, go_s, 1.5, 2.0),
        1 + over * (1 - min_jerk((t - t_on - go_s) / (settle / FPS))),
    )
    s = np.where(t > t_apex, 1 - _ease(t, t_apex, back_s, 2.0, 2.3), s)
    bulge = _bulge(rig, hand, start, target, 0.07)
    along = np.clip(s, 0.0, 1.0)
    prog = neutral_program(rig, n)
    _carried(prog, k, np.broadcast_to(target, (n, 3)), s, bulge)
    # the trunk and the clavicle start first; the trunk comes back after the hand, past its rest
    trunk_in = _ease(t, t_on - 0.12, go_s + 0.1, 1.8, 2.4)
    trunk_out = _ease(t, t_apex + 0.08, back_s + 0.25, 2.0, 2.0)
    recoil = 0.06 * np.sin(np.pi * np.clip((t - t_apex - 0.08) / (back_s + 0.25), 0.0, 1.0)) ** 2
    trunk_share = trunk_in * (1 - trunk_out) - recoil * (t > t_apex + 0.08)
    prog.trunk[:] = trunk_share[:, None] * trunk_apex
    rest_dir = prog.clav_dir[0, k]
    apex_dir = target - rig.rest_shoulder_world(hand)
    clav = _ease(t, t_on - 0.08, go_s, 1.8, 2.4) * (1 - _ease(t, t_apex + 0.03, back_s, 2.0, 2.0))
    prog.clav_dir[:, k] = rest_dir + clav[:, None] * (apex_dir - rest_dir)
    gaze = _ease(t, t_on - 0.15, 0.45 * go_s + 0.15, 1.5, 2.5) * (1 - _ease(t, t_apex + 0.1, 0.6 * back_s, 2, 2))
    _set_head(prog, prog.trunk, GAZE_SHARE * gaze[:, None] * _gaze(rig, target))
    apex_wrist = _reach_wrist(mirror_x(hand, normalized(apex_dir)))
    rest_wrist = prog.wrist[0, k]
    prog.wrist[:, k] = rest_wrist + along[:, None] * (apex_wrist - rest_wrist)
    prog.curl[:, k] = RELAXED_CURL_RAD * (1 - 0.65 * min_jerk(along / 0.7))  # the hand opens on the way
    _hang_other(rig, prog, 1 - k, np.maximum(trunk_in * (1 - trunk_out), clav))
    return Example(f"builtin:reach:{hand}:{number:02d}", hand, "reach", prog, apex, target)


def _guard_world(rig: Rig, hand: str) -> np.ndarray:
    return rig.rest_shoulder_world(hand) + mirror_x(hand, [-0.07, -0.17, 0.24])


def punch(rig: Rig, hand: str, number: int, target: np.ndarray, trunk_apex: np.ndarray) -> Example:
    """A punch: the fist comes up to the guard, the body winds up, then the pelvis and the trunk
    turn into a ballistic strike (fastest just before the impact); it retracts at once."""
    k = HANDS.index(hand)
    side = SIDE[hand]
    guard = _guard_world(rig, hand)
    lead, up, ready = _frames(0.12), _frames(0.45), _frames(0.14)
    strike = _frames(0.13 + 0.12 * float(np.linalg.norm(target - guard)))
    retract, hold, down, tail = _frames(0.22), _frames(0.12), _frames(0.45), _frames(0.2)
    t_up, t_ready = lead / FPS, (lead + up) / FPS
    t_strike = (lead + up + ready) / FPS
    apex = lead + up + ready + strike
    t_apex, t_down = apex / FPS, (apex + retract + hold) / FPS
    n = apex + retract + hold + down + tail + 1
    t = np.arange(n) / FPS
    g = _ease(t, t_up, up / FPS) * (1 - _ease(t, t_down, down / FPS))  # neutral -> guard -> neutral
    x = _ease(t, t_strike, strike / FPS, 2.6, 0.9)  # guard -> target: speeds up to the impact
    x = np.where(t > t_apex, 1 - _ease(t, t_apex, retract / FPS, 1.1, 2.6), x)  # snaps back
    prog = neutral_program(rig, n)
    _carried(prog, k, guard + x[:, None] * (target - guard), g)  # x > 0 only in the guard (g = 1)
    # the body: wind-up against the punch, then the pelvis leads the trunk into it
    wind = 0.15 * window(t, t_ready + 0.05, ready / FPS, t_strike + 0.06, 0.08)
    turn = _ease(t, t_strike - 0.03, strike / FPS + 0.03, 2.0, 1.4) * (1 - _ease(t, t_apex + 0.05, 0.4, 2.0, 2.0))
    pelvis = turn - wind
    trunk = _ease(t, t_strike - 0.01, strike / FPS + 0.01, 2.2, 1.2) * (1 - _ease(t, t_apex + 0.07, 0.45, 2.0, 2.0))
    trunk = trunk - wind
    prog.root_yaw[:] = -side * PUNCH_PELVIS_YAW_RAD * pelvis  # a right punch turns the body to the left
    prog.root_pos[:] += pelvis[:, None] * punch_shift(hand)  # the weight goes into it
    prog.trunk[:] = trunk[:, None] * trunk_apex
    rest_dir = prog.clav_dir[0, k]
    apex_dir = target - rig.rest_shoulder_world(hand)
    guard_dir = guard - rig.rest_shoulder_world(hand)
    prog.clav_dir[:, k] = rest_dir + g[:, None] * (guard_dir - rest_dir) + trunk[:, None] * (apex_dir - guard_dir)
    gaze = _gaze(rig, target) * np.array([1.0, 0.5, 0.0])  # eyes on the target, face not fully turned
    _set_head(prog, prog.trunk - prog.root_yaw[:, None] * np.array([0.0, 1.0, 0.0]), g[:, None] * GAZE_SHARE * gaze)
    # a fist: pronating into the impact (palm down), wrist straight
    prog.curl[:, k] = RELAXED_CURL_RAD + np.deg2rad(75.0) * min_jerk(g / 0.6)
    prog.wrist[:, k, 0] = np.deg2rad(25.0) * g - np.deg2rad(75.0) * x
    prog.wrist[:, k, 1] = NEUTRAL_HAND_FLEX_RAD * (1 - g)
    prog.wrist[:, k, 2] = np.deg2rad(6.0) * g
    _hang_other(rig, prog, 1 - k, np.maximum(np.abs(pelvis), g))
    return Example(f"builtin:punch:{hand}:{number:02d}", hand, "punch", prog, apex, target)


KNOCK_PERIOD = 16  # frames between raps (3.75 per second)
KNOCK_GAP_M = 0.045  # how far the palm comes back between raps


def knock(rig: Rig, hand: str, number: int, target: np.ndarray, normal: np.ndarray, trunk_apex: np.ndarray) -> Example:
    """A knock: the hand comes up in a loose fist, raps three times with the wrist (flexing onto the
    door, cocking back between raps, the forearm following a little), and returns."""
    k = HANDS.index(hand)
    ready = target + KNOCK_GAP_M * normal
    lead, go = _frames(0.2), _frames(0.85)
    half = KNOCK_PERIOD // 2
    first = lead + go + half  # the first contact (the apex)
    raps = 3
    last = first + (raps - 1) * KNOCK_PERIOD
    pause, back, tail = _frames(0.15), _frames(0.85), _frames(0.25)
    t_back = (last + half + pause) / FPS
    n = last + half + pause + back + tail + 1
    i = np.arange(n)
    t = i / FPS
    s = _ease(t, lead / FPS, go / FPS, 1.8, 2.5) * (1 - _ease(t, t_back, back / FPS, 2.0, 2.2))
    rapping = (i >= first - half) & (i <= last + half)
    gap = np.where(rapping, 0.5 - 0.5 * np.cos(2 * np.pi * (i - first) / KNOCK_PERIOD), 1.0)
    gap = gap**0.8  # quick onto the door, slower away
    door = target + KNOCK_GAP_M * gap[:, None] * normal
    prog = neutral_program(rig, n)
    _carried(prog, k, np.where(rapping[:, None], door, ready), s)
    body = _ease(t, lead / FPS - 0.1, go / FPS, 1.8, 2.4) * (1 - _ease(t, t_back + 0.05, back / FPS + 0.15))
    prog.trunk[:] = body[:, None] * trunk_apex
    rest_dir = prog.clav_dir[0, k]
    prog.clav_dir[:, k] = rest_dir + body[:, None] * (target - rig.rest_shoulder_world(hand) - rest_dir)
    _set_head(prog, prog.trunk, GAZE_SHARE * body[:, None] * _gaze(rig, target))
    prog.curl[:, k] = RELAXED_CURL_RAD + np.deg2rad(60.0) * s
    # the wrist does the rapping: flexed onto the door, cocked back (extended) between raps
    prog.wrist[:, k, 0] = np.deg2rad(10.0) * s
    prog.wrist[:, k, 1] = NEUTRAL_HAND_FLEX_RAD * (1 - s) + s * np.where(
        rapping, np.deg2rad(28.0) - np.deg2rad(50.0) * gap, -np.deg2rad(22.0)
    )
    _hang_other(rig, prog, 1 - k, body)
    return Example(f"builtin:knock:{hand}:{number:02d}", hand, "knock", prog, first, target)


def _head_pose(rig: Rig, trunk: np.ndarray, neck: np.ndarray, head: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World (position, rotation) of the Head joint of standing poses with these rotations (S, 3)."""
    local = identity_pose(rig, trunk.shape[0])
    set_trunk(rig, local, trunk, neck, head, head)
    root_pos = np.broadcast_to(rig.stand_root, (trunk.shape[0], 3))
    return chain_world(rig, root_pos, np.broadcast_to(quat.IDENTITY, (trunk.shape[0], 4)), local, rig.j("Head"))


DRINK_MEET = np.array([np.deg2rad(25.0), 0.0, 0.0])  # the trunk comes forward to meet the bottle (79_38: 27)
DRINK_TILT_RAD = np.deg2rad(38.0)  # the head tips back to drink
DRINK_POUR = np.array([0.0, 0.045, 0.0])  # the hand lifts the bottle's bottom, head frame
DRINK_OVERSHOOT_M = 0.003  # the bottle comes up a little past the mouth ...
DRINK_SETTLE_S = 0.15  # ... and back while the head takes it over
DRINK_TAKE_S = 0.35  # the head takes the bottle over in the last part of the approach
DRINK_LEAD_S = 0.3  # the head starts tipping back and the bottle up before the apex
DRINK_HOOK_M = 0.025  # the bottle lifts onto the mouth by this much as it arrives ...
DRINK_HOOK_S = 0.3  # ... over this long, centred on its turn
DRINK_SPEED_SHAPE = (1.4, 2.6)  # the approach's speed bell (`beta_progress`): peaks early


def drink(rig: Rig, hand: str, number: int, trunk_apex: np.ndarray) -> Example:
    """A drink: the bottle comes up to the mouth while the trunk and head come forward to meet it
    (the apex), rides the head as it tips back while the hand tips the bottle up (never still:
    capture's drink never drops below 5% of its peak speed), comes down and returns."""
    k = HANDS.index(hand)
    start = _neutral_palm_world(rig, hand)
    lead, go, ride, lower = _frames(0.25), _frames(0.72 + 0.04 * number), _frames(1.25), _frames(0.3)
    back, tail = _frames(0.85), _frames(0.25)
    apex = lead + go
    n = apex + ride + lower + back + tail + 1
    t = np.arange(n) / FPS
    t_on, t_apex = lead / FPS, apex / FPS
    t_lower, t_back = (apex + ride) / FPS, (apex + ride + lower) / FPS
    settle = DRINK_SETTLE_S
    meet = _ease(t, t_on - 0.1, go / FPS + 0.1, 1.6, 2.2) * (1 - _ease(t, t_apex + 0.1, 0.5))
    tilt = _ease(t, t_apex - DRINK_LEAD_S, ride / FPS, 1.3, 2.0) * (1 - _ease(t, t_lower - 0.05, lower / FPS + 0.25))
    pour = _ease(t, t_apex - DRINK_LEAD_S, ride / FPS, 1.2, 2.0) * (1 - _ease(t, t_lower - 0.1, lower / FPS + 0.2))
    body = _ease(t, t_on - 0.1, go / FPS, 1.6, 2.2) * (1 - _ease(t, t_back, back / FPS + 0.1))
    trunk = body[:, None] * trunk_apex + meet[:, None] * DRINK_MEET - tilt[:, None] * np.array([0.12, 0.0, 0.0])
    gaze = np.stack([np.deg2rad(12.0) * meet - DRINK_TILT_RAD * tilt, np.zeros(n), np.zeros(n)], axis=1)
    prog = neutral_program(rig, n)
    prog.trunk[:] = trunk
    _set_head(prog, trunk, gaze)
    # the bottle at the mouth (head frame), tipped up as the head goes back
    in_head = MOUTH_IN_HEAD + mirror_x(hand, DRINK_PALM_FROM_MOUTH[number % len(DRINK_PALM_FROM_MOUTH)])
    prog.palm_head[:, k] = in_head + pour[:, None] * DRINK_POUR
    at = slice(apex, apex + 1)
    head_pos, head_rot = _head_pose(rig, prog.trunk[at], prog.neck[at], prog.head[at])
    apex_target = (head_pos + quat.rotate(head_rot, prog.palm_head[at, k]))[0]
    # approach: a fast start and a long braking (peak speed at a third), past the mouth and back
    # while the head takes the bottle over
    dist = float(np.linalg.norm(apex_target - start))
    over = DRINK_OVERSHOOT_M / dist
    s = (1 + over) * _ease(t, t_on, go / FPS - settle, DRINK_SPEED_SHAPE[0], DRINK_SPEED_SHAPE[1])
    s = np.where(t > t_apex - settle, 1 + over * (1 - min_jerk((t - t_apex + settle) / settle)), s)
    s = np.where(t > t_back, 1 - _ease(t, t_back, back / FPS, 2.0, 2.2), s)
    along = np.clip(s, 0.0, 1.0)
    on_head = np.where(
        t < t_apex, min_jerk((t - t_apex + settle) / settle), 1.0 - min_jerk((t - t_lower) / (lower / FPS))
    )
    on_head = np.where(t > t_back, 0.0, on_head)
    # ... hooking in: it comes from a little below and lifts onto the mouth as it turns back,
    # so it never stops (capture's drink never drops below 5% of its peak speed)
    approach = normalized(apex_target - start)
    lift = normalized(np.array([0.0, 1.0, 0.0]) - approach[1] * approach)
    t_turn = t_apex - settle
    hook = DRINK_HOOK_M * (min_jerk((t - t_turn + 0.5 * DRINK_HOOK_S) / DRINK_HOOK_S) - 1.0)
    goal = apex_target + hook[:, None] * lift
    _carried(prog, k, goal, s, _bulge(rig, hand, start, apex_target, 0.1))
    prog.anchor[:, k] = np.concatenate([prog.anchor[:, k, :2] * (1 - on_head[:, None]), on_head[:, None]], axis=1)
    rest_dir = prog.clav_dir[0, k]
    prog.clav_dir[:, k] = rest_dir + body[:, None] * (apex_target - rig.rest_shoulder_world(hand) - rest_dir)
    prog.curl[:, k] = RELAXED_CURL_RAD + np.deg2rad(45.0) * min_jerk(along / 0.6)  # around the bottle
    prog.wrist[:, k, 0] = np.deg2rad(40.0) * along + np.deg2rad(15.0) * pour  # the bottle upright, then tipped
    prog.wrist[:, k, 1] = NEUTRAL_HAND_FLEX_RAD * (1 - along) - np.deg2rad(25.0) * pour
    _hang_other(rig, prog, 1 - k, body)
    return Example(f"builtin:drink:{hand}:{number:02d}", hand, "drink", prog, apex, apex_target)


# -- all examples --------------------------------------------------------------------------------------

ACTION_KINDS = ("reach", "punch", "knock", "drink")
DRINKS = 3


@dataclass
class _Rows:
    """Apex target rows of every action example and two-handed configuration, solved together."""

    targets: list = field(default_factory=list)  # (2, 3) each
    weights: list = field(default_factory=list)  # (2,)
    fraction: list = field(default_factory=list)  # (2,)
    extend: list = field(default_factory=list)  # (2,) bool
    yaw: list = field(default_factory=list)  # pelvis yaw at the apex
    trunk: list = field(default_factory=list)  # (3,) a designed apex trunk, NaN: the trunk model's
    shift: list = field(default_factory=list)  # (3,) pelvis shift at the apex

    def add(self, target, weights, fraction, extend, yaw=0.0, trunk=None, shift=None) -> int:
        self.targets.append(np.asarray(target, dtype=float))
        self.weights.append(np.asarray(weights, dtype=float))
        self.fraction.append(np.full(2, fraction))
        self.extend.append(np.full(2, extend))
        self.yaw.append(yaw)
        self.trunk.append(np.full(3, np.nan) if trunk is None else np.asarray(trunk, dtype=float))
        self.shift.append(np.zeros(3) if shift is None else np.asarray(shift, dtype=float))
        return len(self.targets) - 1


def _solve_rows(rig: Rig, rows: _Rows, tied: list[list[int]], passes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Reachable palm targets (R, 2, 3) and apex trunks (R, 3) of all rows, one batch per pass.

    Each pass solves every row's trunk, then moves each acting palm target along its direction
    from the shoulder until the wrist (the palm continues the arm by the palm offset) lies
    within [1.1 x the folded arm, fraction x the straight arm], or exactly at that share where
    `extend` is set (a punch ends extended). Rows in a `tied` group share their targets (a
    two-handed sample's three configurations): the clamps of the group apply in turn, so the
    targets are reachable with every configuration's trunk.
    """
    targets = np.array(rows.targets)
    weights, fraction = np.array(rows.weights), np.array(rows.fraction)
    extend, yaw = np.array(rows.extend), np.array(rows.yaw)
    designed, shift = np.array(rows.trunk), np.array(rows.shift)
    fixed = ~np.isnan(designed[:, 0])  # rows with a designed trunk (punches: yawed, shifted pelvis)

    def trunks(targets: np.ndarray) -> np.ndarray:
        model = apex_trunk(rig, np.where(fixed[:, None, None], 0.0, targets), weights * ~fixed[:, None])
        return np.where(fixed[:, None], designed, model)

    palm = float(np.linalg.norm(rig.palm))
    d_max = (fraction * rig.arm_length)[..., None]
    a, b = rig.upper_arm, rig.forearm
    d_min = np.where(extend[..., None], d_max, 1.1 * np.sqrt(a * a + b * b - 2 * a * b * np.cos(np.deg2rad(30.0))))

    def clamp(point, shoulder, row):
        v = point - shoulder
        d = np.linalg.norm(v, axis=-1, keepdims=True)
        moved = shoulder + v / d * (np.clip(d - palm, d_min[row], d_max[row]) + palm)
        return np.where((weights[row] > 0)[..., None], moved, point)

    every = np.arange(len(targets))
    for _ in range(passes):
        trunk = trunks(targets)
        shoulders = _shoulders_for_targets(rig, trunk, targets, yaw, shift)
        moved = clamp(targets, shoulders, every)
        for members in tied:
            shared = targets[members[0]]
            for m in members:
                shared = clamp(shared, shoulders[m], m)
            moved[members] = shared
        targets = moved
    return targets, trunks(targets)


def design(rig: Rig) -> tuple[dict[tuple[str, str], list[Example]], list[Program], int]:
    """Every action example of both hands and the two-handed samples' programs (with the frames per
    sample). Apex targets are made reachable and their trunks solved in one batch."""
    rows, tied = _Rows(), []
    plan = []  # (hand, kind, index, row, normal)
    for hand in HANDS:
        k = HANDS.index(hand)
        one = np.eye(2)[k]
        knock_pts, knock_normals = knock_design(rig, hand)
        for kind, pts in (("reach", reach_design(rig, hand)), ("punch", punch_design(rig, hand)), ("knock", knock_pts)):
            for i, p in enumerate(pts):
                target = np.zeros((2, 3))
                target[k] = p
                if kind == "punch":  # a designed turn, the target at full extension from it
                    trunk = PUNCH_TRUNK * np.array([1.0, -SIDE[hand], 1.0])
                    yaw = -SIDE[hand] * PUNCH_PELVIS_YAW_RAD
                    fraction = SHORT_PUNCH_FRACTION if i % 2 == 0 else PUNCH_FRACTION
                    row = rows.add(target, one, fraction, True, yaw, trunk, punch_shift(hand))
                else:
                    row = rows.add(target, one, REACH_FRACTION, False)
                plan.append((hand, kind, i, row, knock_normals[i] if kind == "knock" else None))
    two_targets = _two_handed_targets(rig)
    for target in two_targets:
        tied.append([rows.add(target, w, REACH_FRACTION, False) for w in ([1, 0], [0, 1], [1, 1])])
    targets, trunks = _solve_rows(rig, rows, tied)
    designs: dict[tuple[str, str], list[Example]] = {(h, kind): [] for h in HANDS for kind in ACTION_KINDS}
    for hand, kind, i, row, normal in plan:
        target, trunk = targets[row, HANDS.index(hand)], trunks[row]
        if kind == "reach":
            designs[(hand, kind)].append(reach(rig, hand, i, target, trunk))
        elif kind == "punch":
            designs[(hand, kind)].append(punch(rig, hand, i, target, trunk))
        else:
            designs[(hand, kind)].append(knock(rig, hand, i, target, normal, trunk))
    # drinks: the trunk model's answer for a hand near the mouth is ~0; the body meets the bottle
    for hand in HANDS:
        designs[(hand, "drink")] = [drink(rig, hand, i, np.zeros(3)) for i in range(DRINKS)]
    leaders = [members[0] for members in tied]
    programs, frames = two_handed_programs(rig, targets[leaders], trunks[np.array(tied)])
    return designs, programs, frames


# -- two-handed samples -----------------------------------------------------------------------------------


def _two_handed_targets(rig: Rig) -> np.ndarray:
    """(S, 2, 3) nominal palm targets of the two-handed samples (the same ranges as the reaches)."""
    rng = np.random.default_rng(2024)
    count = TWO_HANDED_SAMPLES
    targets = np.zeros((count, 2, 3))
    for k, hand in enumerate(HANDS):
        az = rng.uniform(-25.0, 110.0, count)
        el = rng.uniform(-45.0, 70.0, count)
        az = np.where(el < -20, np.minimum(az, 92.0), az)
        targets[:, k] = target_from_spherical(rig, hand, az, el, rng.uniform(0.54, 0.76, count))
    return targets


def two_handed_programs(rig: Rig, targets: np.ndarray, trunks: np.ndarray) -> tuple[list[Program], int]:
    """Programs of the three configurations (left only, right only, both) of every sample, and the
    frames per sample. targets (S, 2, 3) shared; trunks (S, 3 configurations, 3) at the targets.

    The hands go to the targets with a minimum-jerk bell and hold; the trunk leads by a little.
    """
    count = targets.shape[0]
    lead, go, hold = _frames(0.1), _frames(0.55), _frames(0.15)
    frames = lead + go + hold
    t = np.arange(frames) / FPS
    s = _ease(t, lead / FPS, go / FPS)  # rest, reach, hold (no return)
    trunk_share = _ease(t, lead / FPS - 0.08, go / FPS)
    starts = np.stack([_neutral_palm_world(rig, h) for h in HANDS])
    bulge = np.array([[_bulge(rig, h, starts[k], tg[k], 0.07) for k, h in enumerate(HANDS)] for tg in targets])
    share = np.tile(s, count)
    programs = []
    for c, acting in enumerate(([True, False], [False, True], [True, True])):
        prog = neutral_program(rig, count * frames)
        prog.trunk[:] = (trunks[:, c, None] * trunk_share[None, :, None]).reshape(-1, 3)
        prog.head[:] = -0.25 * prog.trunk  # Neck1 and Head each: the gaze stays level
        for k, hand in enumerate(HANDS):
            if not acting[k]:
                continue
            goal = np.repeat(targets[:, k], frames, axis=0)
            _carried(prog, k, goal, share, np.repeat(bulge[:, k], frames, axis=0))
            rest_dir = prog.clav_dir[0, k]
            apex_dir = np.repeat(targets[:, k] - rig.rest_shoulder_world(hand), frames, axis=0)
            prog.clav_dir[:, k] = rest_dir + share[:, None] * (apex_dir - rest_dir)
            prog.wrist[:, k, 1] = NEUTRAL_HAND_FLEX_RAD + share * (np.deg2rad(-12.0) - NEUTRAL_HAND_FLEX_RAD)
            prog.curl[:, k] = RELAXED_CURL_RAD * (1 - 0.65 * share)
        programs.append(prog)
    return programs, frames
