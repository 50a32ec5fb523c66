"""A clip is arrays: root positions (F, 3), local joint rotations (F, J, 4), and a frame rate."""

from __future__ import annotations

import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from motionsplice.core import quat
from motionsplice.core.kinematics import chain_transforms, forward_kinematics
from motionsplice.core.skeleton import Skeleton
from motionsplice.errors import MotionDataError, MotionspliceError


@dataclass(frozen=True, eq=False)
class Clip:
    """Motion of one skeleton.

    root_pos:    (F, 3) world position of the root joint, metres, Y up
    local_rot:   (F, J, 4) unit quaternions (x, y, z, w), each joint relative to its parent;
                 the root's is its world orientation
    fps:         frames per second
    local_translation: optional (F, J, 3) per-frame translations for non-root joints that
                 carry BVH position channels; None means the skeleton's rest offsets
    """

    skeleton: Skeleton
    root_pos: np.ndarray
    local_rot: np.ndarray
    fps: float
    local_translation: np.ndarray | None = None

    def __post_init__(self) -> None:
        root_pos = np.asarray(self.root_pos, dtype=float)
        local_rot = np.asarray(self.local_rot, dtype=float)
        frames = root_pos.shape[0]
        if root_pos.shape != (frames, 3):
            raise MotionDataError(f"root_pos must be (F, 3), got {root_pos.shape}")
        if local_rot.shape != (frames, self.skeleton.num_joints, 4):
            raise MotionDataError(
                f"local_rot must be (F={frames}, J={self.skeleton.num_joints}, 4), got {local_rot.shape}"
            )
        if not self.fps > 0:
            raise MotionDataError("fps must be positive")
        object.__setattr__(self, "root_pos", root_pos)
        object.__setattr__(self, "local_rot", local_rot)
        object.__setattr__(self, "fps", float(self.fps))
        if self.local_translation is not None:
            lt = np.asarray(self.local_translation, dtype=float)
            if lt.shape != (frames, self.skeleton.num_joints, 3):
                raise MotionDataError("local_translation must be (F, J, 3)")
            object.__setattr__(self, "local_translation", lt)

    # -- basic facts ---------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return max(self.num_frames - 1, 0) / self.fps

    @property
    def times_s(self) -> np.ndarray:
        return np.arange(self.num_frames) / self.fps

    def with_(self, **changes) -> Clip:
        return replace(self, **changes)

    # -- forward kinematics: a loop over joints, vectorised over frames --------------------
    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """World (positions (F, J, 3), rotations (F, J, 4)) of every joint (fresh arrays)."""
        offsets = self.skeleton.offsets if self.local_translation is None else self.local_translation
        return forward_kinematics(self.skeleton.parents, self.root_pos, self.local_rot, offsets)

    def global_positions(self) -> np.ndarray:
        """(F, J, 3) world joint positions, joints in skeleton.names order."""
        offsets = self.skeleton.offsets if self.local_translation is None else self.local_translation
        return forward_kinematics(self.skeleton.parents, self.root_pos, self.local_rot, offsets, rotations=False)[0]

    def global_rotations(self) -> np.ndarray:
        """(F, J, 4) world joint orientations."""
        return self.global_transforms()[1]

    def joint_transforms(self, joints: Sequence[int], rotations: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """World (positions (F, n, 3), rotations (F, n, 4)) of a few joints only: FK along their
        chains (an effector or a clavicle needs a quarter of a rig's joints); same values as
        `global_transforms` at those joints."""
        offsets = self.skeleton.offsets if self.local_translation is None else self.local_translation
        return chain_transforms(self.skeleton.parents, self.root_pos, self.local_rot, offsets, joints, rotations)

    def end_site_positions(self) -> dict[int, np.ndarray]:
        """World positions (F, 3) of each end site, keyed by its joint index."""
        pos, rot = self.global_transforms()
        return {j: pos[:, j] + quat.rotate(rot[:, j], off) for j, off in self.skeleton.end_sites.items()}

    # -- time -----------------------------------------------------------------------------
    def slice(self, start: int, stop: int | None = None) -> Clip:
        """Frames [start, stop), like a Python slice."""
        s = slice(start, stop)
        lt = None if self.local_translation is None else self.local_translation[s]
        return replace(self, root_pos=self.root_pos[s], local_rot=self.local_rot[s], local_translation=lt)

    def sample(self, times_s: np.ndarray, joints: np.ndarray | None = None) -> Clip:
        """The clip at arbitrary times (clamped to its range): slerp per joint, lerp for the root.

        The result's fps is kept; callers that resample set it (see `resample`). joints: slerp
        only these (a caller that reads only them); the others hold the frame before each time.
        """
        times = np.atleast_1d(np.asarray(times_s, dtype=float))
        if times.ndim != 1 or not np.isfinite(times).all():
            raise MotionspliceError("sample times must be a 1-D array of finite seconds")
        if self.num_frames == 0:
            raise MotionspliceError("cannot sample a clip with no frames")
        i0, i1, a = sample_indices(times, self.fps, self.num_frames)
        a = a[:, None]
        root = self.root_pos[i0] * (1 - a) + self.root_pos[i1] * a
        if joints is None:
            rot = quat.slerp(self.local_rot[i0], self.local_rot[i1], a)
        else:
            rot = self.local_rot[i0]
            rot[:, joints] = quat.slerp(rot[:, joints], self.local_rot[:, joints][i1], a)
        lt = None
        if self.local_translation is not None:
            lt = self.local_translation[i0] * (1 - a[..., None]) + self.local_translation[i1] * a[..., None]
        return replace(self, root_pos=root, local_rot=rot, local_translation=lt)

    def resample(self, fps: float) -> Clip:
        """The same motion at another frame rate, covering the same duration."""
        if not (np.isfinite(fps) and fps > 0):
            raise MotionspliceError(f"fps must be a positive number, got {fps}")
        if abs(fps - self.fps) < 1e-9:
            return self
        count = int(np.floor(self.duration_s * fps + 1e-6)) + 1
        return replace(self.sample(np.arange(count) / fps), fps=float(fps))

    # -- clip operations (loop, mirror, scale, character frame, place) ---------------------
    # Thin methods over the pure functions at the end of this module; `partition` defaults
    # to `body_partition.partition_skeleton(self.skeleton)`.
    def character_frame(self, partition=None) -> tuple[np.ndarray, np.ndarray]:
        """Per frame: origin (F, 3) on the ground under the root and yaw-only heading (F, 4)."""
        return character_frame(self, partition)

    def place(self, position, heading_deg: float, partition=None) -> Clip:
        """Moved/rotated so frame 0's character frame sits at position with heading_deg."""
        return place(self, position, heading_deg, partition)

    def loop_to(self, duration_s: float, partition=None, blend_frames: int | None = None) -> Clip:
        """This cycle (last frame = next cycle's first) repeated seamlessly for duration_s."""
        return loop_to(self, duration_s, partition, blend_frames)

    def mirrored(self, name_map=None) -> Clip:
        """Left/right mirror image (reflection across the YZ plane, Left/Right joints swapped)."""
        return mirror(self, name_map)

    def scaled(self, factor: float) -> Clip:
        """Uniformly scaled motion (offsets and root translation), e.g. another character height."""
        return scale(self, factor)


# == clip operations =========================================================================
# Pure functions (the Clip methods above delegate here). Conventions: the character frame's
# origin is the root's ground projection (y = 0), its heading a yaw about +Y, 0 = facing +Z,
# left = +X. A loopable cycle is closed: its last frame is the same gait phase as its first
# (it is the next repetition's first frame), so its period is num_frames - 1 frames and its
# displacement is the character-frame change from the first to the last frame.


def _partition_for(clip: Clip, partition):
    if partition is not None:
        return partition
    from motionsplice.core.body_partition import partition_skeleton  # lazy: body_partition sits above clip

    return partition_skeleton(clip.skeleton)


def sample_indices(times_s: np.ndarray, fps: float, num_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i0, i1, fraction) of each time between two frames, clamped to the clip (`Clip.sample`'s)."""
    t = np.clip(np.asarray(times_s, dtype=float) * fps, 0.0, num_frames - 1)
    # times that are frames up to rounding (k/60 s at 120 fps) take that frame exactly
    nearest = np.round(t)
    t = np.where(np.abs(t - nearest) < 1e-9, nearest, t)
    i0 = np.minimum(np.floor(t).astype(np.int64), num_frames - 1)
    i1 = np.minimum(i0 + 1, num_frames - 1)
    return i0, i1, t - i0


def heading_from_hips(left_hip: np.ndarray, right_hip: np.ndarray) -> np.ndarray:
    """Yaw (radians, 0 = +Z, +pi/2 = +X) of the body's forward: (left hip - right hip) x up, on the ground.

    The hip axis is well defined on any rig (the root's own axes are not: rigs disagree on rest
    orientation). Broadcasts over leading axes.
    """
    left = np.asarray(left_hip, dtype=float) - np.asarray(right_hip, dtype=float)
    # forward = left x (0, 1, 0) = (-left_z, 0, left_x), written out (np.cross costs 40 us a call;
    # a hip axis exactly along -X gives -pi where np.cross gave +pi: the same heading)
    return np.arctan2(-left[..., 2], left[..., 0])


def character_frame_from_hips(root_pos, left_hip, right_hip) -> tuple[np.ndarray, np.ndarray]:
    """The character frame of poses given by positions: (origin (..., 3), heading (..., 4)).

    origin is the root's ground projection (y = 0), heading the yaw-only rotation whose +Z is the
    body's forward and +X its left (`heading_from_hips`). The one definition of the frame that
    targets and action spaces are expressed in (DESIGN.md Sec. 2).
    """
    origin = np.asarray(root_pos, dtype=float) * np.array([1.0, 0.0, 1.0])
    return origin, quat.from_yaw(heading_from_hips(left_hip, right_hip))


def to_character_frame(points: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World points (..., 3) expressed in the character frame (origin, heading)."""
    return quat.rotate(quat.conj(heading), np.asarray(points, dtype=float) - origin)


def from_character_frame(points: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Character-frame points (..., 3) back to world coordinates."""
    return quat.rotate(heading, np.asarray(points, dtype=float)) + origin


def heading_angles(clip: Clip, partition=None, positions: np.ndarray | None = None) -> np.ndarray:
    """(F,) unwrapped heading yaw (radians, 0 = +Z, +pi/2 = +X) from the hips (`heading_from_hips`).

    positions: the clip's (F, J, 3) world positions when the caller has them (saves an FK pass).
    Frames where the hips are degenerate fall back to the root's yaw.
    """
    from motionsplice.core.body_partition import hip_joints
    from motionsplice.errors import MotionspliceError

    part = _partition_for(clip, partition)
    if part.left_hip < 0 or part.right_hip < 0:
        raise MotionspliceError("partition has no hip joints; cannot derive the heading")
    pos = clip.global_positions() if positions is None else positions
    left, right = hip_joints(part, clip.skeleton.parents)
    across = pos[:, left] - pos[:, right]
    angle = heading_from_hips(pos[:, left], pos[:, right])
    degenerate = np.hypot(across[:, 0], across[:, 2]) < 1e-6
    if np.any(degenerate):
        fwd_root = quat.rotate(clip.local_rot[:, 0], np.array([0.0, 0.0, 1.0]))
        angle = np.where(degenerate, np.arctan2(fwd_root[:, 0], fwd_root[:, 2]), angle)
    return np.unwrap(angle)


def character_frame(clip: Clip, partition=None, positions: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of a clip: (origin (F, 3) with y = 0 under the root, heading (F, 4) yaw-only)."""
    origin = clip.root_pos * np.array([1.0, 0.0, 1.0])
    return origin, quat.from_yaw(heading_angles(clip, partition, positions))


def transformed(clip: Clip, yaw_rad: float, pivot, translation) -> Clip:
    """Rigidly moved: rotated about +Y by yaw_rad around pivot (3,), then translated by translation (3,)."""
    q = quat.from_yaw(float(yaw_rad))
    pivot = np.asarray(pivot, dtype=float)
    root = quat.rotate(q, clip.root_pos - pivot) + pivot + np.asarray(translation, dtype=float)
    rot = clip.local_rot.copy()
    rot[:, 0] = quat.mul(q, clip.local_rot[:, 0])
    return replace(clip, root_pos=root, local_rot=rot)


def place(clip: Clip, position, heading_deg: float, partition=None) -> Clip:
    """The clip moved so its first frame's character frame is at position, facing heading_deg.

    position: (3,) ground point (its y lifts the whole clip, e.g. onto a floor); heading 0 = +Z.
    """
    from motionsplice.errors import RequestError

    target = np.asarray(position, dtype=float).reshape(-1)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise RequestError(f"position must be 3 finite numbers, got {position!r}")
    if not np.isfinite(heading_deg):
        raise RequestError(f"heading_deg must be finite, got {heading_deg!r}")
    if clip.num_frames == 0:
        raise RequestError("cannot place an empty clip")
    heading0 = heading_angles(clip.slice(0, 1), partition)[0]
    origin0 = clip.root_pos[0] * np.array([1.0, 0.0, 1.0])
    return transformed(clip, np.radians(heading_deg) - heading0, origin0, target - origin0)


def scale(clip: Clip, factor: float) -> Clip:
    """Uniform scale of the rig and its translations (rotations are unchanged)."""
    from motionsplice.errors import RequestError

    if not (np.isfinite(factor) and factor > 0):
        raise RequestError(f"scale factor must be positive, got {factor!r}")
    lt = None if clip.local_translation is None else clip.local_translation * factor
    return replace(clip, skeleton=clip.skeleton.scaled(factor), root_pos=clip.root_pos * factor, local_translation=lt)


def scale_to_height(clip: Clip, height_m: float) -> Clip:
    """Scaled so the skeleton's rest height (Skeleton.height) becomes height_m."""
    return scale(clip, height_m / clip.skeleton.height())


_SIDE_SWAPS = (
    (re.compile(r"Left"), "Right"),
    (re.compile(r"Right"), "Left"),
    (re.compile(r"left"), "right"),
    (re.compile(r"right"), "left"),
    (re.compile(r"^L(?=[A-Z_])"), "R"),  # LHipJoint, LThumb, L_Foot
    (re.compile(r"^R(?=[A-Z_])"), "L"),
    (re.compile(r"^l(?=[a-z]+$)"), "r"),  # lhand (3ds Max style CMU)
    (re.compile(r"^r(?=[a-z]+$)"), "l"),
    (re.compile(r"_l$"), "_r"),  # upperarm_l (Unreal)
    (re.compile(r"_r$"), "_l"),
    (re.compile(r"_L$"), "_R"),
    (re.compile(r"_R$"), "_L"),
    (re.compile(r"\.L(?=$|\.\d+$)"), ".R"),  # upper_arm.L, upper_arm.L.001 (Blender)
    (re.compile(r"\.R(?=$|\.\d+$)"), ".L"),
    (re.compile(r"\.l(?=$|\.\d+$)"), ".r"),
    (re.compile(r"\.r(?=$|\.\d+$)"), ".l"),
)


def mirror_name_map(skeleton: Skeleton) -> dict[str, str]:
    """Left <-> right counterpart of every joint that has one in the skeleton (others: itself)."""
    names = set(skeleton.names)
    mapping = {}
    for name in skeleton.names:
        base = name.rsplit(":", 1)
        prefix, local = (base[0] + ":", base[1]) if len(base) == 2 else ("", base[0])
        for pattern, repl in _SIDE_SWAPS:
            other = prefix + pattern.sub(repl, local, count=1)
            if other != name and other in names:
                mapping[name] = other
                break
    return mapping


_REFLECT_X = np.array([-1.0, 1.0, 1.0])


def mirror(clip: Clip, name_map=None) -> Clip:
    """Mirror image across the YZ plane (x -> -x), Left/Right joints swapped.

    Positions and offsets: x -> -x. Rotations: (x, y, z, w) -> (x, -y, -z, w), the
    reflection conjugated into a proper rotation. Joint j of the result carries joint
    name_map[j]'s mirrored motion and offset, so world joint positions are exact mirror
    images. name_map (name -> counterpart) defaults to `mirror_name_map`; it must be a
    symmetric pairing.
    """
    from motionsplice.errors import RequestError

    sk = clip.skeleton
    mapping = mirror_name_map(sk) if name_map is None else dict(name_map)
    try:
        src = np.array([sk.index(mapping.get(n, n)) for n in sk.names], dtype=np.int64)
    except KeyError as err:
        raise RequestError(f"mirror name map: {err.args[0]}") from None
    if not np.array_equal(src[src], np.arange(sk.num_joints)):
        raise RequestError("mirror name map must pair joints symmetrically (a -> b and b -> a)")
    if not np.array_equal(sk.parents[src], np.where(sk.parents < 0, -1, src[np.maximum(sk.parents, 0)])):
        raise RequestError("mirror name map must pair joints whose parents are paired too")
    reflect_q = np.array([1.0, -1.0, -1.0, 1.0])
    ends = {int(np.nonzero(src == j)[0][0]): off * _REFLECT_X for j, off in sk.end_sites.items()}
    skeleton = Skeleton(
        sk.names,
        sk.parents,
        sk.offsets[src] * _REFLECT_X,
        ends,
        tuple(sk.channels[s] for s in src),
    )
    lt = None if clip.local_translation is None else clip.local_translation[:, src] * _REFLECT_X
    return replace(
        clip,
        skeleton=skeleton,
        root_pos=clip.root_pos * _REFLECT_X,
        local_rot=clip.local_rot[:, src] * reflect_q,
        local_translation=lt,
    )


def _pose_features(clip: Clip, partition) -> np.ndarray:
    """(F, J, 3) joint positions in each frame's character frame (root on the origin, yaw removed)."""
    pos = clip.global_positions()
    origin, heading = character_frame(clip, partition)
    return quat.rotate(quat.conj(heading)[:, None], pos - origin[:, None])


def find_cycle(clip: Clip, contacts, partition=None, search_frames: int = 3) -> tuple[int, int]:
    """(first, last) frames of the most seamless gait cycle: between two same-foot contact starts.

    Candidates are consecutive contact starts of one foot (a stride); each end is refined
    within +-search_frames to the frame whose pose (joint positions in the character frame)
    and velocity best match the first frame's. The chosen (first, last) minimise that mismatch,
    plus a penalty for a cycle that holds a burst of joint acceleration (capture noise such as
    16_35's first frames, whose neck spins at 700 deg/s): looped, it would hitch every cycle.
    Raises MotionspliceError if no foot has two contacts.
    """
    from motionsplice.errors import MotionspliceError

    part = _partition_for(clip, partition)
    feats = _pose_features(clip, part)
    vel = np.gradient(feats, axis=0) * clip.fps
    bursts = _trunk_bursts(clip, part)
    best: tuple[float, int, int] | None = None
    for intervals in (contacts.left, contacts.right):
        starts = np.asarray(intervals, dtype=np.int64).reshape(-1, 2)[:, 0]
        for a, b in itertools.pairwise(starts):
            for end in range(max(b - search_frames, a + 2), min(b + search_frames, clip.num_frames - 1) + 1):
                # 1 m/s of velocity mismatch costs as much as 0.1 m of pose mismatch
                burst = float(bursts[a : end + 1].max())
                cost = float(
                    np.mean(np.linalg.norm(feats[end] - feats[a], axis=-1))
                    + 0.1 * np.mean(np.linalg.norm(vel[end] - vel[a], axis=-1))
                    + BURST_COST_M * max(0.0, burst - BURST_RATIO)
                )
                if best is None or cost < best[0]:
                    best = (cost, int(a), int(end))
    if best is None:
        raise MotionspliceError("no foot has two contacts: cannot find a gait cycle")
    return best[1], best[2]


# A frame where a trunk joint (spine, neck, head) turns more than BURST_RATIO times its median
# speed in the clip is a burst; each ratio point above it costs a cycle as much as BURST_COST_M of
# pose mismatch.
BURST_RATIO = 4.0
BURST_COST_M = 0.02


def _trunk_bursts(clip: Clip, partition) -> np.ndarray:
    """(F,) per frame the largest trunk-joint angular speed over that joint's median speed."""
    out = np.zeros(clip.num_frames)
    trunk = np.asarray(partition.trunk, dtype=np.int64)
    if clip.num_frames < 3 or not len(trunk):
        return out
    rot = clip.local_rot[:, trunk]
    speed = quat.angle_between(rot[1:], rot[:-1]) * clip.fps  # (F-1, T)
    ratio = speed / np.maximum(np.median(speed, axis=0), 1e-6)
    out[1:] = ratio.max(axis=1)
    return out


def _seam_ramps(count: int, blend: int) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite ramps by distance d (frames) from the seam, zero with zero slope at d >= blend.

    value[d] goes 1 -> 0 (h00), slope[d] is blend * h10: 0 at the seam with unit slope per frame.
    """
    u = np.clip(np.arange(count) / max(blend, 1), 0.0, 1.0)
    return 2 * u**3 - 3 * u**2 + 1, blend * (u**3 - 2 * u**2 + u)


def _rotvec_delta(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation vector of a * conj(b) (the rotation taking b to a, in world axes)."""
    return quat.to_rotvec(quat.mul(a, quat.conj(quat.align_hemisphere(b, a))))


def close_cycle(clip: Clip, partition=None, blend_frames: int | None = None) -> Clip:
    """A closed cycle corrected so it loops with continuous pose and velocity.

    Its last frame becomes exactly its first moved by the cycle's step, and the joints' angular
    velocities (and the root's velocity) match across the seam: the value and slope mismatch
    is split in half between the two ends and faded out with cubic Hermite ramps over
    blend_frames at each end (default 0.15 s), so looping has neither a pop nor a kink.
    """
    from motionsplice.errors import RequestError

    frames = clip.num_frames
    if frames < 4:
        raise RequestError(f"a cycle needs at least 4 frames, got {frames}")
    part = _partition_for(clip, partition)
    blend = round(0.15 * clip.fps) if blend_frames is None else int(blend_frames)
    blend = max(1, min(blend, (frames - 1) // 2))
    step_yaw, pivot, shift = _cycle_step(clip, part)
    step_q = quat.from_yaw(step_yaw)
    # The next repetition's first two frames: the last frame (and velocity) should match them.
    next_root = quat.rotate(step_q, clip.root_pos[:2] - pivot) + pivot + shift
    next_rot = clip.local_rot[:2].copy()
    next_rot[:, 0] = quat.mul(step_q, next_rot[:, 0])
    rot_jump = _rotvec_delta(clip.local_rot[-1], next_rot[0])  # (J, 3)
    rot_kink = _rotvec_delta(clip.local_rot[-1], clip.local_rot[-2]) - _rotvec_delta(next_rot[1], next_rot[0])
    pos_jump = clip.root_pos[-1] - next_root[0]
    pos_kink = (clip.root_pos[-1] - clip.root_pos[-2]) - (next_root[1] - next_root[0])
    value, slope = _seam_ramps(frames, blend)
    # Offsets c(d) by distance from the seam: end side c = -jump/2 value + kink/2 slope,
    # start side c = +jump/2 value + kink/2 slope (slopes per frame, forward in time).
    end_v, end_s = value[::-1][:, None, None], slope[::-1][:, None, None]
    start_v, start_s = value[:, None, None], slope[:, None, None]
    rot_end = -0.5 * rot_jump * end_v + 0.5 * rot_kink * end_s
    rot_start = 0.5 * rot_jump * start_v + 0.5 * rot_kink * start_s
    # the start side lives in the cycle's own frame: bring the root's world-axis offsets back
    unstep = quat.conj(step_q)
    rot_start[:, 0] = quat.rotate(unstep, rot_start[:, 0])
    rot = quat.mul(quat.from_rotvec(rot_start), quat.mul(quat.from_rotvec(rot_end), clip.local_rot))
    root_end = -0.5 * pos_jump * end_v[:, 0] + 0.5 * pos_kink * end_s[:, 0]
    root_start = quat.rotate(unstep, 0.5 * pos_jump * start_v[:, 0] + 0.5 * pos_kink * start_s[:, 0])
    root = clip.root_pos + root_end + root_start
    return replace(clip, root_pos=root, local_rot=quat.normalize(rot))


def _cycle_step(clip: Clip, partition) -> tuple[float, np.ndarray, np.ndarray]:
    """(yaw change, pivot, shift) of the rigid ground transform mapping frame 0's character frame
    onto the last frame's: x -> R(yaw) (x - pivot) + pivot + shift."""
    angles = heading_angles(clip, partition)
    yaw = float(angles[-1] - angles[0])
    pivot = clip.root_pos[0] * np.array([1.0, 0.0, 1.0])
    shift = (clip.root_pos[-1] - clip.root_pos[0]) * np.array([1.0, 0.0, 1.0])
    return yaw, pivot, shift


def loop_to(clip: Clip, duration_s: float, partition=None, blend_frames: int | None = None) -> Clip:
    """A closed cycle repeated to cover duration_s, travelling on.

    Each repetition starts where the previous one ended, rotated by the cycle's net yaw
    change (a veering walk keeps curving) and shifted by its displacement; the seam is
    blended (`close_cycle`). The result has round(duration_s * fps) + 1 frames.
    """
    from motionsplice.errors import RequestError

    if not (np.isfinite(duration_s) and duration_s >= 0):
        raise RequestError(f"duration_s must be a non-negative number, got {duration_s!r}")
    part = _partition_for(clip, partition)
    cycle = close_cycle(clip, part, blend_frames)
    period = cycle.num_frames - 1
    count = round(duration_s * clip.fps) + 1
    reps = -(-count // period)
    step_yaw, pivot, shift = _cycle_step(cycle, part)
    step_q = quat.from_yaw(step_yaw)
    body = cycle.slice(0, period)
    roots, rots, lts = [], [], []
    # Repetition k = T^k(cycle), T(x) = R (x - pivot) + pivot + shift: a loop over repetitions.
    yaw_k = quat.IDENTITY
    offset_k = np.zeros(3)  # T^k(x) = R^k x + offset_k
    for _ in range(reps):
        roots.append(quat.rotate(yaw_k, body.root_pos) + offset_k)
        r = body.local_rot.copy()
        r[:, 0] = quat.mul(yaw_k, r[:, 0])
        rots.append(r)
        if body.local_translation is not None:
            lts.append(body.local_translation)
        # T^(k+1)(x) = T(T^k(x)) = R (R^k x + offset_k - pivot) + pivot + shift
        offset_k = quat.rotate(step_q, offset_k - pivot) + pivot + shift
        yaw_k = quat.mul(step_q, yaw_k)
    root = np.concatenate(roots)[:count]
    rot = np.concatenate(rots)[:count]
    lt = np.concatenate(lts)[:count] if lts else None
    return replace(clip, root_pos=root, local_rot=rot, local_translation=lt)


# -- rigs as files have them -> rigs as the method uses them ----------------------------------

# Position channels that move less than this are taken as the bone's fixed length.
RIGID_TOLERANCE_M = 1e-4


def without_static_root(clip: Clip) -> Clip:
    """The clip with a root above the hips folded into its only child, repeatedly.

    Exporters often put a node above the pelvis (Unity's joint_Root, HumanIK's Reference,
    Unreal's root). The method takes joint 0 as the pelvis, so the node's transform is composed
    into its child's and the node removed: world motion of every remaining joint is unchanged.
    A root with several children (legs and spine hang off it) is the pelvis and stays.
    """
    while clip.skeleton.num_joints > 1 and len(clip.skeleton.children(0)) == 1:
        sk = clip.skeleton
        child = sk.children(0)[0]
        if not sk.children(child):
            break
        offsets = sk.offsets if clip.local_translation is None else clip.local_translation
        child_off = np.broadcast_to(offsets[..., child, :], clip.root_pos.shape)
        root_pos = clip.root_pos + quat.rotate(clip.local_rot[:, 0], child_off)
        local_rot = np.delete(clip.local_rot, 0, axis=1)
        local_rot[:, child - 1] = quat.mul(clip.local_rot[:, 0], clip.local_rot[:, child])
        keep = np.arange(1, sk.num_joints)
        parents = np.where(sk.parents[keep] <= 0, -1, sk.parents[keep] - 1)
        # the child is joint 1 (topological order, only child of the root): it becomes the root
        new_offsets = sk.offsets[keep].copy()
        new_offsets[0] = 0.0
        ends = {j - 1: v for j, v in sk.end_sites.items() if j > 0}
        channels = list(sk.channels[1:])
        if not any(c.endswith("position") for c in channels[0]):  # the new root carries the translation
            channels[0] = ("Xposition", "Yposition", "Zposition", *channels[0])
        skeleton = Skeleton(sk.names[1:], parents, new_offsets, ends, tuple(channels))
        lt = None if clip.local_translation is None else clip.local_translation[:, 1:].copy()
        if lt is not None:
            lt[:, 0] = 0.0
        clip = Clip(skeleton, root_pos, local_rot, clip.fps, lt)
    return clip


def with_rigid_bones(clip: Clip, tolerance_m: float = RIGID_TOLERANCE_M) -> Clip:
    """Position channels of non-root joints that hold still become the bones' offsets.

    Many exporters write 6 channels on every joint with the bone length in the position
    channels (they replace OFFSET). The method moves rigid bones, so a constant translation is
    the offset; a joint whose translation moves by more than tolerance_m is an error naming it.
    """
    if clip.local_translation is None:
        return clip
    lt = clip.local_translation
    mean = lt.mean(axis=0)
    spread = np.abs(lt - mean).max(axis=0).max(axis=-1)
    spread[0] = 0.0  # the root's translation is root_pos
    moving = np.nonzero(spread > tolerance_m)[0]
    if len(moving):
        names = [f"{clip.skeleton.names[j]} ({spread[j] * 100:.2g} cm)" for j in moving[:4]]
        raise MotionDataError(
            f"position channels of {', '.join(names)} move: bones that stretch or slide are not supported "
            "(keep only rotation channels on those joints)"
        )
    sk = clip.skeleton
    offsets = mean.copy()
    offsets[0] = sk.offsets[0]
    skeleton = Skeleton(sk.names, sk.parents, offsets, sk.end_sites, sk.channels)
    return replace(clip, skeleton=skeleton, local_translation=None)


def as_method_rig(clip: Clip) -> Clip:
    """A clip as a file gives it, on a rig the method can use: no static node above the pelvis,
    rigid bones (`without_static_root`, `with_rigid_bones`). World motion is unchanged."""
    return with_rigid_bones(without_static_root(clip))
