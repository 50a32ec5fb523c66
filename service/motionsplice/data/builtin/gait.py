"""Walk and run: one closed gait cycle each, built as continuous functions of the gait phase.

Phase g counts strides (1 = one gait cycle); g = 0 is the left heel strike, the right foot
strikes at g = 0.5 + right_offset (a little left/right asymmetry). Order of construction:

1. The pelvis travels along +Z with a speed surge, sways over the stance foot, rotates (yaw:
   the hip of the swing leg comes forward), lists (the swing side drops) and tilts.
2. Stance feet roll heel -> flat -> ball: the foot lands toes up and rotates about the heel
   until flat (the "slap" is quick, as in capture), stays flat, then the heel rises with a
   smooth power law and the foot rotates about the ball (ToeBase joint, fixed on the ground)
   while the toes stay flat. A run lands flatter (midfoot).
3. The pelvis height is not a prescribed bob: it is the smooth periodic curve (a Fourier series,
   least squares) that gives the loaded leg its designed stance knee flexion (loading-response
   flexion ~25-30 deg in a walk, as in CMU 16_21), so stance knees bend like a person's.
4. Swing legs are designed in the hip's frame: knee flexion, the hip-ankle line's sagittal and
   frontal angles, foot pitch and toe angle are quintic Hermite curves that continue the stance
   with matching value, velocity and acceleration at toe-off and meet the next heel strike with
   matching value and velocity, plus a knee-flexion bump placing the swing peak (~65-70 deg at a
   third of the swing) and a toe-clearance bump. So the toe-off rolls without a kink.
5. The legs are solved by the core's two-bone IK to the ankles; the trunk counter-rotates
   against the pelvis, leans and bends against the list; the head stabilises the gaze; the arms
   swing from the shoulder against the legs with a relaxed, lagging elbow, forearm twist and a
   wrist that trails the forearm (fitted to the amplitudes and phases of CMU 16_21 / 16_35).

The clip is one cycle sampled at 60 fps, closed (the last frame is the next repetition's first),
with its seam (frame 0) moved to the calmest frame of the cycle, so that `Clip.loop_to`'s seam
blend has next to nothing to smooth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from motionsplice.core import quat
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts, true_runs
from motionsplice.data.builtin.body import (
    X_AXIS,
    Z_AXIS,
    axis_angle,
    chain_world,
    hand_local,
    identity_pose,
    set_fingers,
    set_legs,
    set_trunk,
)
from motionsplice.data.builtin.curves import (
    beta_progress,
    bump,
    c2_start,
    hermite,
    keyframes,
    min_jerk,
    quintic,
    smooth_ramp,
)
from motionsplice.data.builtin.rig import FPS, HANDS, SIDE, Rig
from motionsplice.data.database import Locomotion

_H = 1e-3  # phase step of the finite differences that carry stance states into the swing


@dataclass(frozen=True)
class Gait:
    """Parameters of one gait. Pairs are (left, right)."""

    frames: int  # cycle period at 60 fps (the clip has one more: the closing frame)
    speed: float  # m/s along +Z
    duty: float  # share of the cycle a foot is on the ground
    right_offset: float  # right strike at g = 0.5 + right_offset
    heel_lead_m: float  # heel ahead of the pelvis at heel strike
    step_half_width: tuple[float, float]
    toe_out_deg: tuple[float, float]
    # stance foot roll
    strike_pitch_deg: float  # toes up at contact
    foot_flat: float  # share of the stance at foot-flat
    heel_off: float  # share of the stance at which the heel starts to rise
    toe_off_pitch_deg: float  # heel rise at toe-off
    heel_rise_power: float
    # knees
    stance_knee: tuple[tuple[float, float], ...]  # (stance share, knee flexion deg) keypoints
    stance_weight: tuple[float, float]  # stance shares where the loaded leg stops setting the height
    swing_knee_peak_deg: tuple[float, float]
    swing_knee_peak_at: float  # share of the swing
    terminal_at: float  # share of the swing where the knee is straightest before the strike
    terminal_knee_drop_deg: float  # how much straighter than at the strike
    toe_clear_deg: float  # extra dorsiflexion in the first half of the swing
    clear_late: float  # shape of the toe-clearance bump (peak at 3 / (3 + clear_late) of the swing)
    c2_span: float  # share of the swing over which it still follows the stance's acceleration
    clearance_m: float  # the swing foot's lowest point clears the floor by at least ~this mid-swing
    swing_medial_deg: float  # the swing foot passes a little inside the straight line
    leg_extension: float  # hip-ankle distance at most this share of the straight leg
    # pelvis
    surge_m: float  # fore-aft oscillation about steady travel (2 per cycle)
    surge_phase: float  # phase of the slowest travel minus 0.25
    sway_m: float
    sway_phase: float  # phase of the largest sway to the left
    yaw_deg: float  # amplitude
    yaw_phase: float  # phase of the left hip's most forward turn (walk ~0: the swing hip comes
    # forward; run ~0.55: reversed, as in CMU 16_35, the shoulders turning with the pelvis)
    list_deg: float  # amplitude; peak left-hip-up at list_phase
    list_phase: float
    tilt_deg: float  # mean anterior tilt
    tilt_swing_deg: float  # 2 per cycle
    # trunk and head
    lean_deg: float
    lean_swing_deg: float  # 2 per cycle, after each loading response
    twist_deg: float  # chest against pelvis
    twist_phase: float
    bend_share: float  # lateral bend taking back this share of the list
    # arms
    shoulder_mean_deg: float  # chest frame, + forward
    shoulder_amp_deg: tuple[float, float]
    shoulder_phase: float  # phase of the left arm's most forward
    shoulder_shape: float  # 2nd harmonic share (the back swing dwells, the forward swing peaks)
    shoulder_abduct_deg: float
    elbow_mean_deg: float
    elbow_amp_deg: float
    elbow_lag: float  # phase lag of the elbow behind the shoulder
    supination_mean_deg: float
    supination_amp_deg: float
    wrist_amp_deg: float  # the hand trails the forearm
    wrist_lag: float
    curl_mean_deg: float
    curl_amp_deg: float
    clavicle_amp_deg: float  # protraction with the forward swing


WALK = Gait(
    frames=64, speed=1.3, duty=0.6, right_offset=0.006, heel_lead_m=0.33,
    step_half_width=(0.043, 0.038), toe_out_deg=(6.0, 8.5),
    strike_pitch_deg=24.0, foot_flat=0.2, heel_off=0.15, toe_off_pitch_deg=60.0, heel_rise_power=3.2,
    stance_knee=((0.0, 8.0), (0.06, 10.0), (0.22, 26.0), (0.6, 16.0), (0.8, 26.0), (1.0, 40.0)),
    stance_weight=(0.72, 0.9), swing_knee_peak_deg=(67.0, 72.0), swing_knee_peak_at=0.33,
    terminal_at=0.9, terminal_knee_drop_deg=6.0,
    toe_clear_deg=20.0, clear_late=9.0, c2_span=0.25,
    clearance_m=0.03, swing_medial_deg=1.5, leg_extension=0.995,
    surge_m=0.007, surge_phase=0.0, sway_m=0.024, sway_phase=0.3, yaw_deg=7.5, yaw_phase=0.05, list_deg=4.5,
    list_phase=0.36, tilt_deg=2.5, tilt_swing_deg=1.2,
    lean_deg=1.0, lean_swing_deg=1.2, twist_deg=8.0, twist_phase=0.0, bend_share=0.6,
    shoulder_mean_deg=3.0, shoulder_amp_deg=(8.2, 7.6), shoulder_phase=0.5, shoulder_shape=0.08,
    shoulder_abduct_deg=-2.0, elbow_mean_deg=28.0, elbow_amp_deg=11.0, elbow_lag=0.07,
    supination_mean_deg=0.0, supination_amp_deg=8.5, wrist_amp_deg=7.0, wrist_lag=0.14,
    curl_mean_deg=24.0, curl_amp_deg=5.0, clavicle_amp_deg=2.5,
)  # fmt: skip
RUN = Gait(
    frames=44, speed=3.0, duty=0.31, right_offset=-0.004, heel_lead_m=0.24,
    step_half_width=(0.024, 0.022), toe_out_deg=(4.0, 6.0),
    strike_pitch_deg=9.0, foot_flat=0.2, heel_off=0.15, toe_off_pitch_deg=46.0, heel_rise_power=1.9,
    stance_knee=((0.0, 28.0), (0.35, 48.0), (1.0, 26.0)),
    stance_weight=(0.95, 1.0), swing_knee_peak_deg=(101.0, 99.0), swing_knee_peak_at=0.5,
    terminal_at=0.9, terminal_knee_drop_deg=10.0,
    toe_clear_deg=14.0, clear_late=9.0, c2_span=0.25,
    clearance_m=0.05, swing_medial_deg=1.0, leg_extension=0.99,
    surge_m=0.006, surge_phase=-0.1, sway_m=0.01, sway_phase=0.16, yaw_deg=5.5, yaw_phase=0.55, list_deg=4.0,
    list_phase=0.2, tilt_deg=6.0, tilt_swing_deg=1.5,
    lean_deg=7.0, lean_swing_deg=1.5, twist_deg=9.0, twist_phase=0.88, bend_share=0.6,
    shoulder_mean_deg=-19.0, shoulder_amp_deg=(11.8, 11.2), shoulder_phase=0.35, shoulder_shape=0.15,
    shoulder_abduct_deg=-4.0, elbow_mean_deg=106.0, elbow_amp_deg=12.5, elbow_lag=-0.14,
    supination_mean_deg=25.0, supination_amp_deg=8.5, wrist_amp_deg=6.0, wrist_lag=0.12,
    curl_mean_deg=55.0, curl_amp_deg=6.0, clavicle_amp_deg=3.0,
)  # fmt: skip


def _knee_from_distance(rig: Rig, d: np.ndarray) -> np.ndarray:
    a, b = rig.thigh, rig.shank
    return np.pi - np.arccos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1.0, 1.0))


def _distance_from_knee(rig: Rig, knee: np.ndarray) -> np.ndarray:
    a, b = rig.thigh, rig.shank
    return np.sqrt(a * a + b * b + 2 * a * b * np.cos(knee))


def _polar(v: np.ndarray) -> np.ndarray:
    """(..., 3) hip -> ankle vectors as (distance, sagittal angle, frontal angle)."""
    d = np.linalg.norm(v, axis=-1)
    alpha = np.arctan2(v[..., 2], -v[..., 1])
    beta = np.arctan2(v[..., 0], np.hypot(v[..., 1], v[..., 2]))
    return np.stack([d, alpha, beta], axis=-1)


def _from_polar(d, alpha, beta) -> np.ndarray:
    cb = np.cos(beta)
    return np.stack([d * np.sin(beta), -d * cb * np.cos(alpha), d * cb * np.sin(alpha)], axis=-1)


class GaitModel:
    """A gait as continuous functions of the phase g (vectorised over arrays of phases)."""

    def __init__(self, rig: Rig, gait: Gait):
        self.rig, self.g = rig, gait
        self.cycle_s = gait.frames / FPS
        self.stride = gait.speed * self.cycle_s
        self.leg_max = gait.leg_extension * rig.leg_length
        sk = rig.skeleton
        self.hip_offsets = [
            sk.offsets[rig.side_j(h, "LHipJoint")] + sk.offsets[rig.side_j(h, "LeftUpLeg")] for h in HANDS
        ]
        self.strike0 = (0.0, 0.5 + gait.right_offset)
        self.yaw_q = [quat.from_yaw(SIDE[h] * np.deg2rad(gait.toe_out_deg[k])) for k, h in enumerate(HANDS)]
        knots = np.array(gait.stance_knee)
        self.stance_knee = PchipInterpolator(knots[:, 0], np.deg2rad(knots[:, 1]))
        self._height = np.zeros(1)  # Fourier coefficients of the pelvis height, fitted below
        self._height = self._fit_height()

    # pelvis -----------------------------------------------------------------------------------
    def pelvis_rotation(self, g) -> np.ndarray:
        p = self.g
        two_pi = 2 * np.pi
        yaw = -np.deg2rad(p.yaw_deg) * np.cos(two_pi * (g - p.yaw_phase))
        roll = np.deg2rad(p.list_deg) * np.cos(two_pi * (g - p.list_phase))
        tilt = np.deg2rad(p.tilt_deg) + np.deg2rad(p.tilt_swing_deg) * np.cos(2 * two_pi * (g - 0.1))
        return quat.mul(quat.from_yaw(yaw), quat.mul(axis_angle(Z_AXIS, roll), axis_angle(X_AXIS, tilt)))

    def _height_basis(self, g) -> np.ndarray:
        g = np.asarray(g, dtype=float)
        k = np.arange(1, 7)
        angle = 2 * np.pi * g[..., None] * k
        return np.concatenate([np.ones((*g.shape, 1)), np.cos(angle), np.sin(angle)], axis=-1)

    def pelvis_position(self, g) -> np.ndarray:
        p = self.g
        g = np.asarray(g, dtype=float)
        pos = np.zeros((*g.shape, 3))
        pos[..., 0] = p.sway_m * np.cos(2 * np.pi * (g - p.sway_phase))
        pos[..., 1] = self._height_basis(g) @ self._height if self._height.size > 1 else 0.0
        pos[..., 2] = self.stride * g + p.surge_m * np.sin(4 * np.pi * (g - p.surge_phase))
        return pos

    def hip(self, g, foot: int) -> np.ndarray:
        return self.pelvis_position(g) + quat.rotate(self.pelvis_rotation(g), self.hip_offsets[foot])

    # stance -----------------------------------------------------------------------------------
    def contact(self, g, foot: int) -> tuple[np.ndarray, np.ndarray]:
        """(contact index, phase since that contact's strike) of one foot at phases g."""
        local = np.asarray(g, dtype=float) - self.strike0[foot]
        index = np.floor(local)
        return index, local - index

    def heel_point(self, index, foot: int) -> np.ndarray:
        index = np.asarray(index, dtype=float)
        z = self.stride * (index + self.strike0[foot]) + self.g.heel_lead_m
        x = np.full_like(z, SIDE[HANDS[foot]] * self.g.step_half_width[foot])
        return np.stack([x, np.zeros_like(z), z], axis=-1)

    def stance_pitch(self, s) -> np.ndarray:
        """Scheduled foot pitch (radians, + = heel up) at stance share s."""
        p = self.g
        s = np.asarray(s, dtype=float)
        # the foot starts lowering with zero speed and an impact's jump in acceleration, is
        # fastest a third of the way down (the slap) and lands flat softly (C2)
        lowering = -np.deg2rad(p.strike_pitch_deg) * (1.0 - beta_progress(s / p.foot_flat, 1.0, 2.0))
        rise = np.deg2rad(p.toe_off_pitch_deg) * np.clip((s - p.heel_off) / (1.0 - p.heel_off), 0.0, None) ** (
            p.heel_rise_power
        )
        return lowering + rise

    def _stance_at(self, index, s, foot: int, pitch) -> tuple[np.ndarray, np.ndarray]:
        """Ankle (N, 3) and foot rotation (N, 4) of a stance foot with the given pitch."""
        rig = self.rig
        yaw = np.broadcast_to(self.yaw_q[foot], (*np.shape(s), 4))
        heel = self.heel_point(index, foot)
        ankle_flat = heel - quat.rotate(yaw, rig.heel_from_ankle)
        ball = ankle_flat + quat.rotate(yaw, rig.toe_from_ankle)
        rot = quat.mul(yaw, axis_angle(X_AXIS, pitch))
        down = (pitch < 0)[..., None]
        pivot = np.where(down, heel, ball)
        arm = np.where(down, rig.heel_from_ankle, rig.toe_from_ankle)
        return pivot - quat.rotate(rot, arm), rot

    def stance(self, g, index, s, foot: int):
        """Ankle, foot rotation, toe angle and pitch of a stance foot. Where the hip is further
        from the scheduled ankle than the leg reaches, the heel rises as far as it must (about the
        ball; a soft maximum so the roll stays smooth)."""
        rig = self.rig
        pitch = self.stance_pitch(s)
        yaw = self.yaw_q[foot]
        ball = (
            self.heel_point(index, foot) - quat.rotate(yaw, rig.heel_from_ankle) + quat.rotate(yaw, rig.toe_from_ankle)
        )
        h = quat.rotate(quat.conj(yaw), self.hip(g, foot) - ball)
        c = -rig.toe_from_ankle  # ankle relative to the ball, foot frame
        a_coef = h[..., 1] * c[1] + h[..., 2] * c[2]
        b_coef = h[..., 2] * c[1] - h[..., 1] * c[2]
        k = (np.sum(h * h, -1) + c @ c - self.leg_max**2) / 2.0
        radius = np.hypot(a_coef, b_coef)
        delta = np.arctan2(b_coef, a_coef)
        needed = np.maximum(delta - np.arccos(np.clip(k / radius, -1.0, 1.0)), 0.0)
        pitch = pitch + smooth_ramp(needed - np.maximum(pitch, 0.0), np.deg2rad(2.0)) * (s > self.g.foot_flat)
        ankle, rot = self._stance_at(index, s, foot, pitch)
        return ankle, rot, -np.maximum(pitch, 0.0), pitch

    # pelvis height ----------------------------------------------------------------------------
    def _fit_height(self) -> np.ndarray:
        """Fourier coefficients of the pelvis height that give the loaded leg its stance knee.

        For each foot's stance share s: the hip height at which the hip-ankle distance gives the
        designed knee flexion, weighted 1 while that leg carries the body and fading to 0 in
        pre-swing (whose knee follows from the heel rise). Least squares with a roughness penalty
        on the higher harmonics; where the curve then lifts a heel-down stance foot beyond the
        leg's reach, that height becomes a heavily weighted target and the fit is repeated (an
        active set), so only those phases are lowered.
        """
        p, rig = self.g, self.rig
        rows, target, weight, limit_rows, limit = [], [], [], [], []
        s = np.linspace(0.0, 1.0, 121)
        for foot in (0, 1):
            g = self.strike0[foot] + s * p.duty
            ankle, _ = self._stance_at(np.zeros_like(s), s, foot, self.stance_pitch(s))
            hip_rel = self.pelvis_position(g) + quat.rotate(self.pelvis_rotation(g), self.hip_offsets[foot])
            horiz = np.hypot(*(hip_rel - ankle)[:, [0, 2]].T)
            d = _distance_from_knee(rig, self.stance_knee(s))
            hip_y = ankle[:, 1] + np.sqrt(np.maximum(d * d - horiz * horiz, 0.0))
            rows.append(self._height_basis(g))
            target.append(hip_y - hip_rel[:, 1])  # pelvis height (hip_rel has the height 0 here)
            lo, hi = p.stance_weight
            weight.append(1.0 - min_jerk((s - lo) / max(hi - lo, 1e-9)))
            down = s <= p.heel_off
            room = np.sqrt(np.maximum((0.999 * self.leg_max) ** 2 - horiz**2, 0.0))
            limit_rows.append(self._height_basis(g)[down])
            limit.append((ankle[:, 1] + room - hip_rel[:, 1])[down])
        a, b = np.concatenate(rows), np.concatenate(target)
        w = np.concatenate(weight)
        a_lim, b_lim = np.concatenate(limit_rows), np.concatenate(limit)
        harmonics = np.arange(1, 7, dtype=float)
        penalty = np.diag(np.concatenate([[0.0], harmonics**4, harmonics**4]) * 2e-4)
        active = np.zeros(b_lim.size, dtype=bool)
        for _ in range(6):
            rows_all = np.concatenate([a, a_lim[active]])
            rhs = np.concatenate([b, b_lim[active]])
            wts = np.concatenate([w, np.full(int(active.sum()), 50.0)])
            coef = np.linalg.solve((rows_all * wts[:, None]).T @ rows_all + penalty, (rows_all * wts[:, None]).T @ rhs)
            over = a_lim @ coef > b_lim
            if not (over & ~active).any():
                break
            active |= over
        coef[0] -= max(float(np.max(a_lim @ coef - b_lim)), 0.0)  # what the active set left over
        return coef

    # swing ------------------------------------------------------------------------------------
    def _state(self, values: np.ndarray, h: float, backward: bool) -> tuple[np.ndarray, ...]:
        """(value, first, second derivative) from three samples spaced h (one-sided differences)."""
        f0, f1, f2 = values
        sign = -1.0 if backward else 1.0
        first = sign * (-3 * f0 + 4 * f1 - f2) / (2 * h)
        second = (f0 - 2 * f1 + f2) / (h * h)
        return f0, first, second

    def swing(self, g, index, w, foot: int):
        """Ankle, foot rotation and toe angle of a swinging foot at swing shares w.

        Each channel (knee flexion, the hip-ankle line's sagittal and frontal angles, foot pitch)
        is a cubic Hermite curve between the toe-off and the heel-strike states (value and
        velocity), plus a local term near toe-off that matches the stance's acceleration too
        (C2: no kink as the foot leaves the ground) and fades out by a third of the swing; the
        heel strike keeps its velocity but may change acceleration (an impact). Bumps then add
        the swing's knee flexion peak, toe clearance and a slightly medial path.
        """
        p, rig = self.g, self.rig
        swing_len = 1.0 - p.duty
        off = index + self.strike0[foot] + p.duty  # phase of this swing's toe-off
        land = index + self.strike0[foot] + 1.0
        samples_off, samples_land = [], []
        for k in range(3):
            go = off - k * _H
            ankle, _, toe, pitch = self.stance(go, index, (go - index - self.strike0[foot]) / p.duty, foot)
            v = ankle - self.hip(go, foot)
            samples_off.append(self._channels(v, pitch, toe))
            gl = land + k * _H
            ankle, _, toe, pitch = self.stance(gl, index + 1, np.full_like(gl, k * _H / p.duty), foot)
            v = ankle - self.hip(gl, foot)
            samples_land.append(self._channels(v, pitch, toe))
        v0, d0, a0 = self._state(np.stack(samples_off), _H, backward=True)
        v1, d1, _ = self._state(np.stack(samples_land), _H, backward=False)
        d0, a0, d1 = d0 * swing_len, a0 * swing_len**2, d1 * swing_len  # per unit w
        w = np.asarray(w, dtype=float)[:, None]
        base = hermite(v0, d0, v1, d1, w)
        start_curvature = -6 * v0 - 4 * d0 + 6 * v1 - 2 * d1  # the cubic's second derivative at w = 0
        x = base + (a0 - start_curvature) * c2_start(w, p.c2_span)
        _, alpha, beta, pitch, _ = x.T
        w = w[:, 0]
        # the knee: keyframes from the toe-off state (C2) to the swing's peak flexion, then an
        # almost straight terminal swing, then the heel strike's flexion and its velocity
        at = p.swing_knee_peak_at
        peak = np.full_like(w, np.deg2rad(p.swing_knee_peak_deg[foot]))
        straight = np.maximum(v1[:, 0] - np.deg2rad(p.terminal_knee_drop_deg), np.deg2rad(2.0))
        zero = np.zeros_like(w)
        knee = keyframes(
            w,
            [0.0, at, p.terminal_at, 1.0],
            np.stack([v0[:, 0], peak, straight, v1[:, 0]]),
            np.stack([d0[:, 0], zero, zero, d1[:, 0]]),
            first_curvature=a0[:, 0],
        )
        beta = beta - SIDE[HANDS[foot]] * np.deg2rad(p.swing_medial_deg) * bump(w, 3.0, 3.0)
        ankle = self.hip(g, foot) + _from_polar(_distance_from_knee(rig, knee), alpha, beta)
        pitch = pitch - np.deg2rad(p.toe_clear_deg) * bump(w, 3.0, p.clear_late)  # dorsiflexed early in the swing
        rot = quat.mul(np.broadcast_to(self.yaw_q[foot], (*w.shape, 4)), axis_angle(X_AXIS, pitch))
        share = 0.35  # the toes straighten in the first third of the swing
        toe = quintic(v0[:, 4], d0[:, 4] * share, a0[:, 4] * share**2, 0.0, 0.0, 0.0, np.minimum(w / share, 1.0))
        # the hip-frame curves know nothing of the floor: lift the ankle where the foot's lowest
        # point (heel, ball or toe tip) would pass closer to the ground than a clearance that
        # peaks mid-swing (smoothly; nothing changes where the foot is clear anyway)
        lowest = self._lowest_point(ankle, rot, toe)
        width = 0.008
        ankle[:, 1] += smooth_ramp(p.clearance_m * bump(w, 2.0, 2.0) - lowest - width, width)
        return ankle, rot, toe

    def _lowest_point(self, ankle: np.ndarray, rot: np.ndarray, toe: np.ndarray) -> np.ndarray:
        rig = self.rig
        heel = ankle + quat.rotate(rot, rig.heel_from_ankle)
        ball = ankle + quat.rotate(rot, rig.toe_from_ankle)
        tip = ball + quat.rotate(quat.mul(rot, axis_angle(X_AXIS, toe)), rig.toe_tip)
        return np.minimum(np.minimum(heel[:, 1], ball[:, 1]), tip[:, 1])

    def _channels(self, v: np.ndarray, pitch: np.ndarray, toe: np.ndarray) -> np.ndarray:
        """(N, 5) swing channels of hip -> ankle vectors: knee flexion, sagittal and frontal angle,
        foot pitch, toe angle."""
        polar = _polar(v)
        knee = _knee_from_distance(self.rig, polar[:, 0])
        return np.stack([knee, polar[:, 1], polar[:, 2], pitch, toe], axis=1)

    def foot(self, g, foot: int):
        """Ankle (N, 3), foot rotation (N, 4), toe angle (N,), in contact (N,) at phases g."""
        p = self.g
        g = np.asarray(g, dtype=float)
        index, u = self.contact(g, foot)
        ankle = np.empty((*g.shape, 3))
        rot = np.empty((*g.shape, 4))
        toe = np.empty(g.shape)
        stance = u < p.duty
        ankle[stance], rot[stance], toe[stance], _ = self.stance(g[stance], index[stance], u[stance] / p.duty, foot)
        swing = ~stance
        w = (u[swing] - p.duty) / (1.0 - p.duty)
        ankle[swing], rot[swing], toe[swing] = self.swing(g[swing], index[swing], w, foot)
        return ankle, rot, toe, stance


# -- the upper body ---------------------------------------------------------------------------------


def _trunk(gait: Gait, g: np.ndarray) -> np.ndarray:
    """Trunk rotation vectors (flexion, twist, lateral bend) relative to the pelvis."""
    two_pi = 2 * np.pi
    r = np.zeros((g.size, 3))
    r[:, 0] = np.deg2rad(gait.lean_deg) + np.deg2rad(gait.lean_swing_deg) * np.cos(2 * two_pi * (g - 0.12))
    r[:, 1] = np.deg2rad(gait.twist_deg) * np.cos(two_pi * (g - gait.twist_phase))  # chest against the pelvis
    r[:, 2] = -gait.bend_share * np.deg2rad(gait.list_deg) * np.cos(two_pi * (g - gait.list_phase))
    return r


def _stabilise_head(rig: Rig, local_rot, root_pos, root_rot, nod: np.ndarray) -> None:
    """Neck and head take back most of the chest's turn, tilt and lean, so the gaze stays on the
    path (with a small nod), spread over Neck, Neck1 and Head."""
    _, chest = chain_world(rig, root_pos, root_rot, local_rot, rig.j("Spine1"))
    heading = quat.from_yaw(np.zeros(len(chest)))
    want = quat.mul(heading, axis_angle(X_AXIS, nod))
    rest = quat.to_rotvec(quat.canonical(quat.mul(quat.conj(chest), want))) * 0.85
    for name, share in (("Neck", 0.3), ("Neck1", 0.3), ("Head", 0.4)):
        local_rot[:, rig.j(name)] = quat.from_rotvec(share * rest)


def _swing_arms(rig: Rig, local_rot, neutral: np.ndarray, gait: Gait, g: np.ndarray) -> None:
    """Arms swing from the shoulder opposite to the same-side leg; the elbow flexes with the forward
    swing a little later, the forearm twists, the wrist trails, the fingers breathe with it."""
    two_pi = 2 * np.pi
    for k, hand in enumerate(HANDS):
        side = SIDE[hand]
        offset = 0.0 if hand == "left" else 0.5 + gait.right_offset
        phase = two_pi * (g - offset - gait.shoulder_phase)
        swing = np.cos(phase) + gait.shoulder_shape * np.cos(2 * phase)
        flex = np.deg2rad(gait.shoulder_mean_deg) + np.deg2rad(gait.shoulder_amp_deg[k]) * swing
        clav_j, arm_j, fore_j = (rig.side_j(hand, n) for n in ("LeftShoulder", "LeftArm", "LeftForeArm"))
        protract = np.deg2rad(gait.clavicle_amp_deg) * np.cos(phase)
        local_rot[:, clav_j] = quat.mul(axis_angle([0.0, -side, 0.0], protract), neutral[clav_j])
        abduct = axis_angle([0.0, 0.0, side], np.full(g.size, np.deg2rad(gait.shoulder_abduct_deg)))
        local_rot[:, arm_j] = quat.mul(axis_angle(-X_AXIS, flex), quat.mul(abduct, neutral[arm_j]))
        elbow = np.deg2rad(gait.elbow_mean_deg) + np.deg2rad(gait.elbow_amp_deg) * np.cos(
            phase - two_pi * gait.elbow_lag
        )
        local_rot[:, fore_j] = axis_angle([0.0, -side, 0.0], elbow)
        sup = np.deg2rad(gait.supination_mean_deg) - np.deg2rad(gait.supination_amp_deg) * np.cos(phase - 0.6)
        wrist = np.deg2rad(gait.wrist_amp_deg) * np.cos(phase - two_pi * gait.wrist_lag) + np.deg2rad(6.0)
        local_rot[:, rig.side_j(hand, "LeftHand")] = hand_local(hand, sup, wrist, np.full(g.size, np.deg2rad(4.0)))
        curl = np.deg2rad(gait.curl_mean_deg) + np.deg2rad(gait.curl_amp_deg) * np.cos(phase - 2.0)
        set_fingers(rig, hand, local_rot, curl)


# -- assembling the clip ------------------------------------------------------------------------------


def _pose_cycle(rig: Rig, model: GaitModel, neutral: np.ndarray, g: np.ndarray):
    """(root_pos, local_rot, feet) of the poses at phases g."""
    gait = model.g
    feet = [model.foot(g, f) for f in (0, 1)]
    root_rot = model.pelvis_rotation(g)
    root_pos = model.pelvis_position(g)
    local_rot = identity_pose(rig, g.size)
    local_rot[:, 0] = root_rot
    ankles = np.stack([f[0] for f in feet], 1)
    foot_rot = np.stack([f[1] for f in feet], 1)
    toes = np.stack([f[2] for f in feet], 1)
    poles = np.stack([np.broadcast_to(quat.rotate(model.yaw_q[f], Z_AXIS), (g.size, 3)) for f in (0, 1)], 1)
    set_legs(rig, local_rot, root_pos, root_rot, ankles, foot_rot, toes, poles)
    set_trunk(rig, local_rot, _trunk(gait, g))
    nod = np.deg2rad(1.5) * np.cos(4 * np.pi * (g - 0.2))
    _stabilise_head(rig, local_rot, root_pos, root_rot, nod)
    _swing_arms(rig, local_rot, neutral, gait, g)
    return root_pos, local_rot, feet


def _calm_frame(local_rot: np.ndarray, root_pos: np.ndarray) -> int:
    """The frame of a closed cycle whose joints accelerate least (angular second differences of
    all joints plus the root's, cyclic): there a loop seam's blend has the least to smooth."""
    period = local_rot.shape[0] - 1
    q = quat.make_continuous(local_rot[:period])
    prev, nxt = np.roll(q, 1, axis=0), np.roll(q, -1, axis=0)
    back = quat.to_rotvec(quat.canonical(quat.mul(quat.conj(prev), q)))
    fwd = quat.to_rotvec(quat.canonical(quat.mul(quat.conj(q), nxt)))
    acc = np.sum(np.linalg.norm(fwd - back, axis=-1) ** 2, axis=1)
    shift = root_pos[-1] - root_pos[0]
    ext = np.concatenate([root_pos[period - 1 : period] - shift, root_pos[:period], root_pos[:1] + shift])
    acc = acc + 100.0 * np.sum((ext[2:] - 2 * ext[1:-1] + ext[:-2]) ** 2, axis=1)
    # smooth over +-2 frames: the seam blend spans several
    padded = np.concatenate([acc[-2:], acc, acc[:2]])
    return int(np.argmin(np.convolve(padded, np.ones(5), mode="valid")))


def _contact_intervals(mask: np.ndarray) -> np.ndarray:
    """Runs of True in a closed cycle's frame mask as (N, 2) inclusive [first, last] frame pairs.

    As in `footsteps.detect_cycle_contacts`, a contact over the seam shows as [a, last] and
    [0, b], and a one-frame stub at either end (the neighbouring repetition's contact touching
    the seam) is left out; its footstrike is listed in the strikes.
    """
    intervals = true_runs(mask).astype(np.int64)
    last = mask.size - 1
    stub = (intervals[:, 0] == intervals[:, 1]) & ((intervals[:, 0] == 0) | (intervals[:, 0] == last))
    return intervals[~stub]


def locomotion(rig: Rig, name: str, gait: Gait, neutral: np.ndarray) -> Locomotion:
    """One closed cycle of `gait` as a loopable Locomotion with ground-truth contacts.

    neutral: (J, 4) local rotations of the standing pose (the arms' rest, from the arm IK).
    """
    model = GaitModel(rig, gait)
    period = gait.frames
    # the cycle from the left strike, then rolled so that it starts at its calmest frame (the
    # frames after the old end are the cycle's first ones moved on by its displacement)
    g = np.arange(period + 1) / period
    root_pos, local_rot, _ = _pose_cycle(rig, model, neutral, g)
    first = _calm_frame(local_rot, root_pos)
    index = first + np.arange(period + 1)
    wrapped = index >= period
    root_pos = root_pos[index % period] + wrapped[:, None] * (root_pos[period] - root_pos[0])
    local_rot = local_rot[index % period]
    g = index / period
    root_pos[:, 2] -= root_pos[0, 2]  # the cycle starts at z = 0
    clip = Clip(rig.skeleton, root_pos, quat.canonical(local_rot), FPS)  # every joint turns < 180 deg
    masks, strikes = [], []
    for f in (0, 1):
        _, u = model.contact(g, f)
        masks.append(u < gait.duty)
        strikes.append(np.flatnonzero(u < 1.0 / period - 1e-9).astype(np.int64))
    contacts = FootContacts(
        left=_contact_intervals(masks[0]),
        right=_contact_intervals(masks[1]),
        fps=FPS,
        left_strikes=strikes[0],
        right_strikes=strikes[1],
    )
    return Locomotion(id=name, clip=clip, loopable=True, contacts=contacts, speed_mps=gait.speed)
