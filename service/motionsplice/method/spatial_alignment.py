"""Spatial alignment of an action's upper body to the locomotion's (paper Sec. 3.2; DESIGN.md Sec. 4).

After Heck et al. and Horn: the reference motion is the locomotion's upper body, the
integrated motion an action's upper body. Both become point clouds of upper-body joint
positions in their own pelvis frame (translated to the pelvis, pelvis rotation removed),
paired frame by frame after normalising time (each clip's cloud linearly resampled to the same
K normalised times). Horn's closed form gives the rotation qr that best maps the integrated cloud onto
the reference cloud; it is computed once per (locomotion, hand, action) at database load.

API (stable; the splicer composes it):

- ``horn_rotation(reference_points, moving_points, weights=None) -> (..., 4)``
  Rotation q with ``quat.rotate(q, moving) ~= reference`` in least squares, about the
  origin (no centroid removal: the clouds are already anchored at the pivot). Vectorised:
  ``(N, 3) -> (4,)``, ``(F, N, 3) -> (F, 4)``.
- ``upper_body_point_cloud(clip, partition, cloud="torso") -> (F, N, 3)``: upper-body joint
  positions in the pelvis frame, metres; joint order ``upper_body_joints(partition, cloud)``.
  ``cloud="torso"`` (default): trunk joints + each arm's clavicle and shoulder joint.
  ``cloud="upper_body"``: trunk + both whole arms. The torso is the default because the
  acting arm of an action has no counterpart in the locomotion's swinging arm: with whole
  arms in the cloud the fit on CMU's drink vs walk raises the trunk residual instead of lowering
  it (tests/test_spatial_alignment.py); trunk joints alone lie on a line and leave the twist
  about the spine undetermined.
- ``align_upper_body(reference, integrated, partition, mode="pair") -> UpperBodyAlignment``.
  ``integrated`` may be one clip or several (an action's examples: one qr over all of them).
  ``mode="pair"`` (default): ONE rotation for the whole pair, over all time-normalised frame
  pairs. ``mode="per_frame"``: one rotation per normalised frame (kept in ``per_frame_qr``;
  ``qr`` is then their mean). The default is "pair": per-frame rotations pair frames only by
  normalised time, which has no meaning once the action is time-aligned and scheduled at an
  arbitrary phase of the gait; they also rotate away part of the action's own torso motion and
  change quickly from frame to frame, i.e. jitter injected into the trunk
  (tests/test_spatial_alignment.py).
- ``heading_rotation`` / ``rotation="heading"``: the fit restricted to the vertical axis, on
  clouds in the character frame (`character_point_cloud`), so a gait's lean is not read as a turn.
- ``aligned_base_orientation(qp, qr) = qp * qr`` (the paper's formula): the world orientation
  of the upper body's base frame when the action is spliced on a locomotion whose pelvis has
  world orientation qp.

How the splicer applies it (method/splicer.py): with the paper's replacement trunk
(``trunk="replace"``) the upper-body base joint (``partition.trunk[0]``, ``LowerBack``) gets qr::

    spliced.local_rot[:, base] = quat.mul(qr, action.local_rot[:, base])      # apply_alignment
    # world: qp * qr * action_base_local == aligned_base_orientation(qp, qr) * action_base_local

With the default additive trunk the trunk stays the locomotion's (plus the action's delta), and
each acting arm is attached instead (`arm_attachment`): its upper arm turned so that, in the
body's facing frame, it points as the action's did in its actor's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, hip_joints
from motionsplice.core.clip import Clip, character_frame
from motionsplice.errors import RequestError

ALIGNMENT_MODES = ("pair", "per_frame")


@dataclass(frozen=True, eq=False)
class UpperBodyAlignment:
    """Result of aligning an integrated (action) upper body to a reference (locomotion) one.

    qr:                (4,) rotation, pelvis frame, mapping the action's cloud onto the reference's
    mode:              "pair" (one rotation) or "per_frame"
    cloud:             which joints formed the clouds ("torso" or "upper_body")
    frame_pairs:       number of time-normalised frame pairs used
    rms_before_m:      RMS point distance between the paired clouds before alignment
    rms_after_m:       the same after applying qr (per-frame rotations when mode="per_frame")
    angle_deg:         rotation angle of qr
    per_frame_qr:      (K, 4) per-pair rotations when mode="per_frame", else None
    """

    qr: np.ndarray
    mode: str
    cloud: str
    frame_pairs: int
    rms_before_m: float
    rms_after_m: float
    angle_deg: float
    per_frame_qr: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {
            "qr": [float(v) for v in self.qr],
            "mode": self.mode,
            "cloud": self.cloud,
            "frame_pairs": int(self.frame_pairs),
            "rms_before_m": float(self.rms_before_m),
            "rms_after_m": float(self.rms_after_m),
            "angle_deg": float(self.angle_deg),
        }


def horn_rotation(
    reference_points: np.ndarray, moving_points: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Horn's (1987) closed-form absolute orientation, quaternion method.

    Finds the unit quaternion q minimising sum_i w_i |reference_i - rotate(q, moving_i)|^2
    about the origin. reference_points, moving_points: (..., N, 3); weights: (N,) or (..., N).
    Returns (..., 4) quaternions (x, y, z, w) with w >= 0. Degenerate clouds (all points on
    one line through the origin) have no unique answer; one minimiser is returned.
    """
    ref = np.asarray(reference_points, dtype=float)
    mov = np.asarray(moving_points, dtype=float)
    if ref.shape != mov.shape or ref.ndim < 2 or ref.shape[-1] != 3:
        raise RequestError(
            f"horn_rotation needs two (..., N, 3) point arrays of one shape, got {ref.shape} and {mov.shape}"
        )
    if weights is None:
        w = np.ones(ref.shape[:-1])
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=float), ref.shape[:-1])
        if np.any(w < 0):
            raise RequestError("horn_rotation weights must be non-negative")
    # S[a, b] = sum_i w_i moving_i[a] reference_i[b]
    s = np.einsum("...n,...na,...nb->...ab", w, mov, ref)
    sxx, sxy, sxz = s[..., 0, 0], s[..., 0, 1], s[..., 0, 2]
    syx, syy, syz = s[..., 1, 0], s[..., 1, 1], s[..., 1, 2]
    szx, szy, szz = s[..., 2, 0], s[..., 2, 1], s[..., 2, 2]
    # Horn's symmetric 4x4 matrix in (w, x, y, z) order; its top eigenvector is the rotation.
    n = np.stack(
        [
            np.stack([sxx + syy + szz, syz - szy, szx - sxz, sxy - syx], axis=-1),
            np.stack([syz - szy, sxx - syy - szz, sxy + syx, szx + sxz], axis=-1),
            np.stack([szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy], axis=-1),
            np.stack([sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz], axis=-1),
        ],
        axis=-2,
    )
    _, vecs = np.linalg.eigh(n)
    top = vecs[..., :, -1]  # (w, x, y, z)
    q = np.concatenate([top[..., 1:], top[..., :1]], axis=-1)
    return quat.canonical(quat.normalize(q))


def heading_rotation(reference_points: np.ndarray, moving_points: np.ndarray) -> np.ndarray:
    """Horn's fit restricted to rotations about the vertical: the yaw (4,) best mapping moving onto reference.

    With R(theta) the yaw, sum_i |r_i - R m_i|^2 is least at
    theta = atan2(sum (r_x m_z - r_z m_x), sum (r_x m_x + r_z m_z)) (only the ground-plane
    components count). reference_points, moving_points: (N, 3) or (F, N, 3) (all points together).
    """
    ref = np.asarray(reference_points, dtype=float).reshape(-1, 3)
    mov = np.asarray(moving_points, dtype=float).reshape(-1, 3)
    if ref.shape != mov.shape:
        raise RequestError(f"heading_rotation needs two point arrays of one shape, got {ref.shape} and {mov.shape}")
    sin_part = np.sum(ref[:, 0] * mov[:, 2] - ref[:, 2] * mov[:, 0])
    cos_part = np.sum(ref[:, 0] * mov[:, 0] + ref[:, 2] * mov[:, 2])
    return quat.from_yaw(np.arctan2(sin_part, cos_part))


ROTATIONS = ("heading", "horn")
CLOUDS = ("torso", "upper_body")


def upper_body_joints(partition: BodyPartition, cloud: str = "torso") -> np.ndarray:
    """Joint indices of the point cloud: trunk, then left arm, then right arm joints.

    "torso": each arm contributes its two joints nearest the trunk (clavicle, shoulder);
    "upper_body": whole arms.
    """
    if cloud not in CLOUDS:
        raise RequestError(f"unknown point cloud {cloud!r}; expected one of {CLOUDS}")
    arms = [np.sort(partition.left_arm), np.sort(partition.right_arm)]
    if cloud == "torso":
        arms = [arm[:2] for arm in arms]
    return np.concatenate([np.asarray(partition.trunk), *arms]).astype(np.int64)


def base_joint(partition: BodyPartition) -> int:
    """The upper body's base joint (LowerBack for CMU): the first trunk joint, child of the pelvis."""
    if len(partition.trunk) == 0:
        raise RequestError("body partition has no trunk joints; cannot align the upper body")
    return int(np.min(partition.trunk))


def upper_body_point_cloud(clip: Clip, partition: BodyPartition, cloud: str = "torso") -> np.ndarray:
    """(F, N, 3) upper-body joint positions in the pelvis frame (translate to it, undo its rotation).

    Joints in `upper_body_joints(partition, cloud)` order, metres.
    """
    joints = upper_body_joints(partition, cloud)
    sk = clip.skeleton
    pelvis = int(partition.pelvis)
    chains = [sk.chain(int(j)) for j in joints]
    if not all(pelvis in chain for chain in chains):
        pos, rot = clip.global_transforms()
        rel = pos[:, joints] - pos[:, pelvis, None]
        return quat.rotate(quat.conj(rot[:, pelvis, None]), rel)
    # FK from the pelvis with its transform set to identity: the pelvis frame directly, and only
    # along the chains the cloud needs (a loop over those joints, vectorised over frames)
    needed = sorted({j for chain in chains for j in chain[chain.index(pelvis) + 1 :]})
    offsets = sk.offsets if clip.local_translation is None else clip.local_translation
    frames = clip.num_frames
    pos = {pelvis: np.zeros((frames, 3))}
    rot = {pelvis: np.broadcast_to(quat.IDENTITY, (frames, 4))}
    for j in needed:
        parent = int(sk.parents[j])
        offset = offsets[j] if offsets.ndim == 2 else offsets[:, j]
        pos[j] = pos[parent] + quat.rotate(rot[parent], offset)
        rot[j] = quat.mul(rot[parent], clip.local_rot[:, j])
    return np.stack([pos[int(j)] for j in joints], axis=1)


def character_point_cloud(clip: Clip, partition: BodyPartition, cloud: str = "torso") -> np.ndarray:
    """(F, N, 3) upper-body joints about the base joint in each frame's character frame (Y vertical).

    The cloud for heading-only alignment: unlike the pelvis frame, the character frame keeps the
    world's vertical, so the gait's pelvis tilt does not leak into the heading.
    """
    joints = upper_body_joints(partition, cloud)
    base = base_joint(partition)
    # FK along the chains the cloud and the heading read only (the hips', the torso's: about half
    # of a rig's joints), scattered where character_frame looks for them (NaN elsewhere: loud if read)
    needed = np.unique(np.concatenate([joints, [base], hip_joints(partition, clip.skeleton.parents)]))
    pos = np.full((clip.num_frames, clip.skeleton.num_joints, 3), np.nan)
    pos[:, needed] = clip.joint_transforms(needed, rotations=False)[0]
    _, heading = character_frame(clip, partition, positions=pos)
    rel = pos[:, joints] - pos[:, base, None]
    return quat.rotate(quat.conj(heading)[:, None], rel)


def resample_cloud(points: np.ndarray, frame_count: int) -> np.ndarray:
    """(F, N, 3) cloud linearly resampled to `frame_count` frames at normalised times 0..1."""
    frames = points.shape[0]
    if frame_count == frames:
        return points
    if frames == 1:
        return np.repeat(points, frame_count, axis=0)
    where = np.linspace(0.0, frames - 1, frame_count)
    i0 = np.minimum(np.floor(where).astype(np.int64), frames - 2)
    a = (where - i0)[:, None, None]
    return points[i0] * (1.0 - a) + points[i0 + 1] * a


def pivot_point_cloud(clip: Clip, partition: BodyPartition, cloud: str = "torso") -> np.ndarray:
    """Pelvis-frame cloud about the base joint, so qr is a pure left factor of its local rotation."""
    points = upper_body_point_cloud(clip, partition, cloud)
    joints = upper_body_joints(partition, cloud)
    pivot = int(np.nonzero(joints == base_joint(partition))[0][0])
    return points - points[:, pivot : pivot + 1]


def _batched(clips: Sequence[Clip], per_clip, partition: BodyPartition, cloud: str) -> list[np.ndarray]:
    """per_clip(clip, partition, cloud) of many clips of one rig, in one pass over all their frames."""
    clips = list(clips)
    if not clips:
        return []
    first = clips[0]
    batchable = all(
        c.skeleton.same_topology(first.skeleton)
        and np.array_equal(c.skeleton.offsets, first.skeleton.offsets)
        and c.local_translation is None
        for c in clips
    )
    if not batchable:
        return [per_clip(c, partition, cloud) for c in clips]
    frames = [c.num_frames for c in clips]
    joined = Clip(
        first.skeleton,
        np.concatenate([c.root_pos for c in clips]),
        np.concatenate([c.local_rot for c in clips]),
        first.fps,
    )
    points = per_clip(joined, partition, cloud)
    return np.split(points, np.cumsum(frames)[:-1])


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def align_upper_body(
    reference: Clip,
    integrated: Clip | Sequence[Clip],
    partition: BodyPartition,
    mode: str = "pair",
    frame_pairs: int | None = None,
    cloud: str = "torso",
) -> UpperBodyAlignment:
    """Rotation qr aligning the integrated motion's upper body to the reference's (Horn).

    reference:   the locomotion clip (its upper body is the reference)
    integrated:  an action clip, or several (one qr fitted over all of their frame pairs)
    mode:        "pair" (default, one rotation) or "per_frame" (see module docstring)
    frame_pairs: K normalised frames per integrated clip; default max(reference, integrated frames)
    cloud:       "torso" (default) or "upper_body", see `upper_body_joints`
    """
    if mode not in ALIGNMENT_MODES:
        raise RequestError(f"unknown alignment mode {mode!r}; expected one of {ALIGNMENT_MODES}")
    clips = [integrated] if isinstance(integrated, Clip) else list(integrated)
    if not clips:
        raise RequestError("align_upper_body needs at least one integrated clip")
    for clip in clips:
        if clip.skeleton.num_joints != reference.skeleton.num_joints:
            raise RequestError(
                f"integrated clip has {clip.skeleton.num_joints} joints, reference has {reference.skeleton.num_joints}"
            )
    if frame_pairs is not None and frame_pairs < 1:
        raise RequestError("frame_pairs must be at least 1")
    ref_cloud = pivot_point_cloud(reference, partition, cloud)
    mov_clouds = [pivot_point_cloud(clip, partition, cloud) for clip in clips]
    return align_point_clouds(ref_cloud, mov_clouds, mode, frame_pairs, cloud)


def normalised_pairs(
    reference_cloud: np.ndarray, moving_cloud: np.ndarray, frame_pairs: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Both clouds at the same K normalised times (K defaults to the longer one's frame count)."""
    k = frame_pairs or max(reference_cloud.shape[0], moving_cloud.shape[0])
    return resample_cloud(reference_cloud, k), resample_cloud(moving_cloud, k)


def align_point_clouds(
    reference_cloud: np.ndarray,
    moving_clouds: Sequence[np.ndarray],
    mode: str = "pair",
    frame_pairs: int | None = None,
    cloud: str = "torso",
    rotation: str = "horn",
) -> UpperBodyAlignment:
    """`align_upper_body` on precomputed clouds (F, N, 3) (`pivot_point_cloud` or `character_point_cloud`).

    rotation: "horn" (any rotation, the paper) or "heading" (about the vertical only: the clouds
    must then be in the character frame, whose Y is the world's vertical).
    """
    if mode not in ALIGNMENT_MODES:
        raise RequestError(f"unknown alignment mode {mode!r}; expected one of {ALIGNMENT_MODES}")
    if rotation not in ROTATIONS:
        raise RequestError(f"unknown alignment rotation {rotation!r}; expected one of {ROTATIONS}")
    pairs = [normalised_pairs(reference_cloud, m, frame_pairs) for m in moving_clouds]
    ref = np.concatenate([r for r, _ in pairs])
    mov = np.concatenate([m for _, m in pairs])
    before = _rms(ref, mov)
    if rotation == "heading":
        qr = heading_rotation(ref, mov)
        after = _rms(ref, quat.rotate(qr, mov))
        per_frame = None
    elif mode == "pair":
        # all frame pairs form one cloud: one rotation for the whole pair
        qr = horn_rotation(ref.reshape(-1, 3), mov.reshape(-1, 3))
        after = _rms(ref, quat.rotate(qr, mov))
        per_frame = None
    else:
        per_frame = horn_rotation(ref, mov)
        after = _rms(ref, quat.rotate(per_frame[:, None], mov))
        qr = quat.weighted_average(per_frame, np.ones(len(per_frame)))
    angle = float(np.degrees(quat.angle_between(qr, quat.IDENTITY)))
    return UpperBodyAlignment(
        qr=qr,
        mode=mode if rotation == "horn" else "heading",
        cloud=cloud,
        frame_pairs=int(ref.shape[0]),
        rms_before_m=before,
        rms_after_m=after,
        angle_deg=angle,
        per_frame_qr=per_frame,
    )


def aligned_base_orientation(qp: np.ndarray, qr: np.ndarray) -> np.ndarray:
    """The paper's qp * qr: world orientation of the aligned upper-body base frame (broadcasts)."""
    return quat.mul(qp, qr)


def apply_alignment(local_rot: np.ndarray, alignment: UpperBodyAlignment | np.ndarray, base: int) -> np.ndarray:
    """Action local rotations (F, J, 4) with the base joint's rotation left-multiplied by qr.

    Only the base joint (``base_joint(partition)``) changes; returns a new array. With an
    alignment of mode "per_frame" its mean ``qr`` is applied (the per-frame rotations are indexed
    by normalised pair time, which has no meaning on the splice's timeline: diagnostics only).
    """
    qr = alignment.qr if isinstance(alignment, UpperBodyAlignment) else np.asarray(alignment, dtype=float)
    out = np.array(local_rot, dtype=float, copy=True)
    out[:, base] = quat.mul(qr, out[:, base])
    return out


def precompute_alignments(
    db, mode: str = "pair", cloud: str = "torso", rotation: str = "horn"
) -> dict[tuple[str, str, str], UpperBodyAlignment]:
    """Alignment of every action to every locomotion, keyed (locomotion_id, hand, action_id).

    For database load time. Each action's examples are aligned together (one qr per key).
    rotation "horn": the paper's, on pelvis-frame clouds; "heading": about the vertical only, on
    character-frame clouds. `db` is a `database.MotionDatabase`.
    """
    out: dict[tuple[str, str, str], UpperBodyAlignment] = {}
    keys = [(hand, action_id) for hand, actions in db.actions.items() for action_id in actions]
    clips = [ex.clip for hand, action_id in keys for ex in db.actions[hand][action_id].examples]
    # each clip's cloud is computed once, all of them in one FK pass: FK dominates, the fits are cheap
    flat = _batched(clips, character_point_cloud if rotation == "heading" else pivot_point_cloud, db.partition, cloud)
    action_clouds = {}
    for hand, action_id in keys:
        count = len(db.actions[hand][action_id].examples)
        action_clouds[(hand, action_id)], flat = flat[:count], flat[count:]
    for loco_id, loco in db.locomotion.items():
        if rotation == "heading":
            ref_cloud = character_point_cloud(loco.clip, db.partition, cloud)
        else:
            ref_cloud = pivot_point_cloud(loco.clip, db.partition, cloud)
        for (hand, action_id), clouds in action_clouds.items():
            if clouds:
                out[(loco_id, hand, action_id)] = align_point_clouds(
                    ref_cloud, clouds, mode=mode, cloud=cloud, rotation=rotation
                )
    return out


def arm_attachment(spliced_parent: np.ndarray, source_parent: np.ndarray) -> np.ndarray:
    """(..., 4) rotation for the upper arm so the spliced arm points where the action's did.

    With an additive trunk the arm hangs from the spliced chest: the locomotion's, which leans and
    turns with the gait, plus the action's own trunk motion. Left as it is, a standing punch
    spliced on a run aims down by the run's lean and swings with its twist. Applied to the upper
    arm's local rotation (upper' = R * upper), R = C_spliced^-1 * C_source turns its parent (the
    clavicle) as spliced (in the body's facing frame) into the action's own clavicle at the same
    moment (its rest facing frame), so the arm keeps the action's direction in the body's frame
    while the shoulder girdle still rides the gait.
    """
    return quat.normalize(quat.mul(quat.conj(spliced_parent), source_parent))
