"""Example blending, pseudo-blending and inverse pseudo-blending (paper Sec. 3.5, eq. 4).

API (stable; the splicer composes these):

1. ``stack = time_normalize(examples, frame_count=None, apex_fraction=None) -> ExampleStack``:
   every example resampled (piecewise-linear time warp) to ``stack.num_frames`` frames with its
   apex at ``stack.apex_frame``; arrays ``stack.local_rot (K, F, J, 4)``, ``stack.root_pos (K, F, 3)``.
   Example k of the stack is example k of the list, which is vertex k of the ``ActionSpace``.
2. ``evaluator = make_apex_evaluator(stack, partition, hand, context=None)``: a callable
   ``weights (K,) -> hand position (3,)`` at the apex frame, FK only along the chains it needs.
   ``context=None`` evaluates the examples' own blended body, in the blended body's character
   frame (the frame of the ``ActionSpace`` vertices). A ``BlendContext(root_pos, root_rot,
   trunk_rot)`` instead attaches the blended arm to the pelvis and trunk the hand will really
   have (e.g. the locomotion's root at contact time and the layered trunk); the result is then
   in whatever frame root_pos/root_rot are given in (``context_from_clip`` builds one from a clip
   frame, in that frame's character frame by default). ``evaluator.calls`` counts evaluations.
3. ``result = solve_blend(space, evaluator, target, method=DEFAULT_METHOD) -> IPBResult``, with
   methods ``"pseudo"`` (plain pseudo-blending: barycentric weights, no iteration), ``"ipb"``
   (the paper's eq. 4: move one pseudo-vertex per iteration), ``"shift"`` (query shift),
   ``"secant"`` (query shift with a Broyden secant update; the default) and ``"inverse"``
   (inverse blending after Huang & Kallmann: SLSQP on the weights). ``target`` is in the
   evaluator's frame. ``IPBResult.weights`` is full length K; ``to_dict()`` is JSON-ready.
4. ``blend_clip(stack, weights) -> ActionExample``: the blended, time-normalised action clip
   (``.clip``, 60 fps like the stack) and its ``.apex_frame`` (= ``stack.apex_frame``).
(What blending leaves, the splicer's hold corrects by a bounded two-bone IK: `contact.track_target`.)

Also public: ``blend_rotations(q (K, ..., 4), w)`` and ``blend_pose(stack, w, frame)`` (the
weighted quaternion mean used everywhere), ``METHODS``, ``DEFAULT_METHOD``, ``BlendingError``.

Convergence everywhere: the paper's displacement ratio |P_G - P'_G| / |P_G - P'_G at iteration 0|
below ``tolerance`` (0.01), or an absolute error below ``min_error_m`` (0.1 mm, so a target
that plain blending already hits is not iterated on noise). ``iterations`` counts blend
evaluations after the first (the plain pseudo-blend is iteration 0); every solver returns the
best weights it evaluated, so ``final_error_m <= initial_error_m``. A target the examples
cannot reach by any convex blend (inside the hull but, e.g., closer to the shoulder than any
example reaches) ends unconverged with the least error found: check ``converged`` /
``final_error_m`` rather than only ``ActionSpace.contains``.

How the solvers compare (convergence, iterations, cost) on the built-in and CMU spaces is
bench/ipb.py's to measure (bench/out/ipb.json, the README's table). In short: moving one
pseudo-vertex (eq. 4) lowers that vertex's own weight, so each correction falls short and the
paper's IPB stalls often; shifting the query by the error, with a secant model of the map, is
the default.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, hip_joints
from motionsplice.core.clip import Clip, character_frame_from_hips, to_character_frame
from motionsplice.core.kinematics import chain_transforms, pose_transforms
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import ActionExample
from motionsplice.errors import MotionspliceError
from motionsplice.method.action_space import ActionSpace, barycentric_weights
from motionsplice.method.contact import effector_for

DEFAULT_METHOD = "secant"
METHODS = ("pseudo", "ipb", "shift", "secant", "inverse")
DEFAULT_TOLERANCE = 0.01  # the paper's 1% displacement ratio
DEFAULT_MIN_ERROR_M = 1e-4
DEFAULT_MAX_ITERATIONS = 30
# The secant stops when its last STALL_EVALUATIONS evaluations lowered the best error by less
# than STALL_GAIN of it, judged at a step it takes or after that many trials in a row it backed
# off from (not in between: a search backing off is still looking): such a target usually lies
# beyond what the blends reach here, and what is left is the hold's bounded IK's (bench/ipb.py
# measures the default with and without the stop). With the secant's reset after 2 rejections,
# a reset model gets one trial before that stop.
STALL_EVALUATIONS = 3
STALL_GAIN = 0.25


class BlendingError(MotionspliceError):
    """Examples that cannot be blended together, or weights/targets of the wrong shape."""

    code = "blending_invalid"


# -- time normalisation ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ExampleStack:
    """K examples time-normalised to F common frames with the apex at one common frame."""

    skeleton: Skeleton
    fps: float
    local_rot: np.ndarray  # (K, F, J, 4), hemisphere-aligned with example 0 per joint and frame
    root_pos: np.ndarray  # (K, F, 3)
    apex_frame: int  # common apex frame index
    source_apex_frames: np.ndarray  # (K,) apex frame of each example in its own clip
    source_frame_counts: np.ndarray  # (K,)
    sources: tuple[str, ...]

    @property
    def num_examples(self) -> int:
        return int(self.local_rot.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[1])


def _sample_frames(clip: Clip, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(root (F, 3), local_rot (F, J, 4)) at fractional frame positions (exact at integers)."""
    pos = np.clip(positions, 0.0, clip.num_frames - 1)
    i0 = np.minimum(np.floor(pos).astype(np.int64), clip.num_frames - 1)
    i1 = np.minimum(i0 + 1, clip.num_frames - 1)
    alpha = pos - i0
    root = clip.root_pos[i0] * (1 - alpha[:, None]) + clip.root_pos[i1] * alpha[:, None]
    rot = quat.slerp(clip.local_rot[i0], clip.local_rot[i1], alpha[:, None])
    exact = alpha == 0.0  # slerp renormalises; keep integer frames bit-exact
    rot[exact] = clip.local_rot[i0[exact]]
    return root, rot


def time_warp_positions(frame_count: int, apex_frame: int, source_frames: int, source_apex: int) -> np.ndarray:
    """Source frame position of each common frame: start->start, apex->apex, end->end, linear between."""
    f = np.arange(frame_count, dtype=float)
    before = f * (source_apex / apex_frame) if apex_frame > 0 else np.zeros_like(f)
    tail_common = frame_count - 1 - apex_frame
    tail_source = source_frames - 1 - source_apex
    after = source_apex + (f - apex_frame) * (tail_source / tail_common if tail_common > 0 else 0.0)
    out = np.where(f <= apex_frame, before, after)
    out[apex_frame] = source_apex
    return out


def time_normalize(
    examples: Sequence[ActionExample], frame_count: int | None = None, apex_fraction: float | None = None
) -> ExampleStack:
    """Resample examples so start, apex and end align (piecewise-linear time warp).

    frame_count defaults to the median example length, apex_fraction (apex / (frames - 1)) to the
    median of the examples'. All examples must share the skeleton's topology and frame rate;
    the stack keeps the first example's skeleton (its offsets) for all of them.
    Per-joint translations (``local_translation``) are not blended: the stack uses rest offsets.
    """
    if len(examples) == 0:
        raise BlendingError("no examples to blend")
    skeleton = examples[0].clip.skeleton
    fps = examples[0].clip.fps
    for e in examples:
        if not e.clip.skeleton.same_topology(skeleton):
            raise BlendingError(f"example {e.source!r} has another skeleton than {examples[0].source!r}")
        if abs(e.clip.fps - fps) > 1e-6:
            raise BlendingError(f"example {e.source!r} is at {e.clip.fps} fps, not {fps}")
        if e.clip.num_frames < 2 or not 0 <= e.apex_frame < e.clip.num_frames:
            raise BlendingError(
                f"example {e.source!r}: apex frame {e.apex_frame} outside its {e.clip.num_frames} frames"
            )
    counts = np.array([e.clip.num_frames for e in examples])
    apexes = np.array([e.apex_frame for e in examples])
    if frame_count is None:
        frame_count = round(float(np.median(counts)))
    if apex_fraction is None:
        apex_fraction = float(np.median(apexes / (counts - 1)))
    if frame_count < 2 or not 0.0 <= apex_fraction <= 1.0:
        raise BlendingError(f"bad frame_count {frame_count} or apex_fraction {apex_fraction}")
    apex = round(apex_fraction * (frame_count - 1))
    roots, rots = [], []
    for e in examples:
        where = time_warp_positions(frame_count, apex, e.clip.num_frames, e.apex_frame)
        root, rot = _sample_frames(e.clip, where)
        roots.append(root)
        rots.append(quat.make_continuous(rot, axis=0))
    local_rot = np.stack(rots)
    local_rot = quat.align_hemisphere(local_rot, local_rot[:1])
    return ExampleStack(
        skeleton=skeleton,
        fps=float(fps),
        local_rot=local_rot,
        root_pos=np.stack(roots),
        apex_frame=apex,
        source_apex_frames=apexes,
        source_frame_counts=counts,
        sources=tuple(e.source for e in examples),
    )


# -- weighted blending -----------------------------------------------------------------------------


def _check_weights(weights: np.ndarray, count: int) -> np.ndarray:
    w = np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (count,):
        raise BlendingError(f"weights must have one entry per example ({count}), got {w.shape}")
    if not np.all(np.isfinite(w)) or abs(w.sum()) < 1e-12:
        raise BlendingError("weights must be finite and not sum to zero")
    return w / w.sum()


def blend_rotations(rotations: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted mean of (K, ..., 4) quaternions along K; only examples with non-zero weight count.

    One example: copied exactly; more: Markley's eigenvector mean (quat.weighted_average) of the
    active ones only (the 4 of a tetrahedron, not all K). No slerp shortcut for two: Markley's
    mean of two is not slerp at the same fraction, and switching between them where a weight
    reaches zero (a tetrahedron's edge) would make the blend jump.
    """
    active = np.nonzero(np.abs(weights) > 1e-12)[0]
    if len(active) == 1:
        return rotations[active[0]].copy()
    return quat.weighted_average(rotations[active], weights[active])


def blend_pose(stack: ExampleStack, weights: np.ndarray, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(root_pos (3,), local_rot (J, 4)) of the blend at one common frame."""
    w = _check_weights(weights, stack.num_examples)
    return w @ stack.root_pos[:, frame], blend_rotations(stack.local_rot[:, frame], w)


def blend_clip(
    stack: ExampleStack, weights: np.ndarray, source: str | None = None, joints: np.ndarray | None = None
) -> ActionExample:
    """The blended action: a whole-body Clip at the stack's rate and its apex frame index.

    joints: blend only these (e.g. the ones a splice takes from the action: the trunk and one arm);
    the others come from the example with the largest weight. The root is the weighted mean.
    """
    w = _check_weights(weights, stack.num_examples)
    root = np.einsum("k,kfi->fi", w, stack.root_pos)
    active = np.nonzero(np.abs(w) > 1e-12)[0]  # the few blended examples, indexed before the joints
    if joints is None:
        rot = blend_rotations(stack.local_rot[active], w[active])
    else:
        joints = np.asarray(joints, dtype=np.int64)
        rot = stack.local_rot[int(np.argmax(w))].copy()
        rot[:, joints] = blend_rotations(np.take(stack.local_rot[active], joints, axis=2), w[active])
    rot = quat.make_continuous(rot, axis=0)
    clip = Clip(stack.skeleton, root, rot, stack.fps)
    if source is None:
        source = "blend(" + ", ".join(f"{stack.sources[k]}:{w[k]:.3f}" for k in active) + ")"
    return ActionExample(clip=clip, apex_frame=stack.apex_frame, source=source)


def blend_frames(stack: ExampleStack, weights: np.ndarray, frames: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(len(frames), len(joints), 4) the blend at a few stack frames only: each frame's mean as in
    `blend_clip` (bit for bit), before blend_clip makes the clip continuous, so up to sign."""
    w = _check_weights(weights, stack.num_examples)
    active = np.nonzero(np.abs(w) > 1e-12)[0]
    frames = np.asarray(frames, dtype=np.int64)
    return blend_rotations(stack.local_rot[active][:, frames][:, :, np.asarray(joints, dtype=np.int64)], w[active])


# -- the apex evaluator ----------------------------------------------------------------------------

PoseInContext = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class BlendContext:
    """The body the blended arm is attached to at the apex.

    root_pos (3,), root_rot (4,): the pelvis (root joint) transform, in the frame the target is in.
    pose: None keeps the blend's own body above the pelvis; else a callable
        (apex (..., J, 4), reference (..., J, 4)) -> (..., J, 4) local rotations in context, given the
        blend's apex pose and its reference pose (the action's first frame, hand at rest), e.g. the
        locomotion's trunk with the action's trunk delta and the other hand's layer (eq. 1), and the
        arm's attachment. It must broadcast over leading axes (K examples at once for hull vertices).
    """

    root_pos: np.ndarray
    root_rot: np.ndarray
    pose: PoseInContext | None = None


def context_from_clip(
    clip: Clip,
    frame: int,
    partition: BodyPartition,
    use_clip_trunk: bool = False,
    in_character_frame: bool = True,
) -> BlendContext:
    """A context from one frame of a clip (e.g. the locomotion at contact time).

    in_character_frame: express the root in that frame's character frame (targets then too),
    else in world coordinates. use_clip_trunk: attach the arm to the clip's trunk instead of
    the blend's.
    """
    pos = clip.slice(frame, frame + 1).global_positions()[0]
    root_pos = clip.root_pos[frame]
    root_rot = clip.local_rot[frame, 0]
    if in_character_frame:
        left, right = hip_joints(partition, clip.skeleton.parents)
        origin, heading = character_frame_from_hips(root_pos, pos[left], pos[right])
        root_pos = to_character_frame(root_pos, origin, heading)
        root_rot = quat.mul(quat.conj(heading), root_rot)
    pose = None
    if use_clip_trunk:
        trunk = np.asarray(partition.trunk, dtype=np.int64)
        clip_trunk = clip.local_rot[frame, trunk].copy()

        def pose(apex: np.ndarray, reference: np.ndarray) -> np.ndarray:
            out = np.array(apex, dtype=float, copy=True)
            out[..., trunk, :] = clip_trunk
            return out

    return BlendContext(root_pos=np.array(root_pos), root_rot=np.array(root_rot), pose=pose)


def effector_points(stack_rot: np.ndarray, root_pos: np.ndarray, skeleton: Skeleton, effector) -> np.ndarray:
    """(..., 3) effector points of poses (..., J, 4) with root positions (..., 3): vectorised FK."""
    lead = stack_rot.shape[:-2]
    flat = stack_rot.reshape(-1, skeleton.num_joints, 4)
    roots = np.broadcast_to(root_pos, (*lead, 3)).reshape(-1, 3)
    pos, rot = chain_transforms(skeleton.parents, roots, flat, skeleton.offsets, [effector.joint])
    return (pos[:, 0] + quat.rotate(rot[:, 0], effector.offset_m)).reshape(*lead, 3)


class ApexEvaluator:
    """weights (K,) -> effector position (3,) at the apex frame; FK along the needed chains only."""

    def __init__(
        self,
        stack: ExampleStack,
        partition: BodyPartition,
        hand: str,
        context: BlendContext | None = None,
        effector=None,
    ):
        if hand not in ("left", "right"):
            raise BlendingError(f"hand must be 'left' or 'right', got {hand!r}")
        sk = stack.skeleton
        self.stack = stack
        self.hand = hand
        self.context = context
        self.effector = effector_for(sk, partition, hand, "wrist") if effector is None else effector
        self.calls = 0
        needed = set(sk.chain(self.effector.joint))
        self._hips = hip_joints(partition, sk.parents)
        if context is None:  # the blended body's own character frame needs the hips
            for j in self._hips:
                needed |= set(sk.chain(j))
        self._joints = np.array(sorted(needed), dtype=np.int64)  # topological order
        where = {int(j): i for i, j in enumerate(self._joints)}
        self._offset_list = [tuple(o) for o in sk.offsets[self._joints].tolist()]
        self._parent_list = [where.get(int(sk.parents[j]), -1) for j in self._joints]
        self._end_slot = where[self.effector.joint]
        self._hip_slots = (where.get(self._hips[0], -1), where.get(self._hips[1], -1))
        apex = stack.apex_frame
        self._root = stack.root_pos[:, apex]  # (K, 3)
        if context is not None and context.pose is not None:
            # the context's pose sees the trunk and the arm too: blend those joints as well
            self._blended = np.array(
                sorted(needed | {int(j) for j in partition.trunk} | {int(j) for j in partition.arm(hand)}),
                dtype=np.int64,
            )
            self._apex = stack.local_rot[:, apex][:, self._blended]
            self._reference = stack.local_rot[:, 0][:, self._blended]
            self._apex_and_reference = np.concatenate([self._apex, self._reference], axis=1)  # (K, 2n, 4)
        else:
            self._blended = self._joints
            self._apex = stack.local_rot[:, apex][:, self._joints]
        if context is not None:
            self._ctx_root_pos = np.asarray(context.root_pos, dtype=float).reshape(3)
            self._ctx_root_rot = quat.normalize(np.asarray(context.root_rot, dtype=float).reshape(4))

    def local_rotations(self, weights: np.ndarray) -> np.ndarray:
        """Blended (and placed in context) local rotations of the evaluated joints, (n, 4)."""
        w = _check_weights(weights, self.stack.num_examples)
        active = np.nonzero(np.abs(w) > 1e-12)[0]
        if self.context is None or self.context.pose is None:
            return blend_rotations(self._apex[active], w[active])
        # the apex and the reference pose in one average (each joint's mean is its own)
        n = len(self._blended)
        both = blend_rotations(self._apex_and_reference[active], w[active])
        apex = np.zeros((self.stack.skeleton.num_joints, 4))
        apex[:, 3] = 1.0  # the identity where nothing is blended
        reference = apex.copy()
        apex[self._blended] = both[:n]
        reference[self._blended] = both[n:]
        return np.asarray(self.context.pose(apex, reference), dtype=float)[self._joints]

    def __call__(self, weights: np.ndarray) -> np.ndarray:
        self.calls += 1
        w = _check_weights(weights, self.stack.num_examples)
        rot = self.local_rotations(w)
        if self.context is None:
            root_pos = w @ self._root
            root_rot = rot[0]
        else:
            root_pos = self._ctx_root_pos
            root_rot = self._ctx_root_rot
        positions, rotations = pose_transforms(self._parent_list, self._offset_list, rot.tolist(), root_pos, root_rot)
        end = np.array(positions[self._end_slot]) + quat.rotate(
            np.array(rotations[self._end_slot]), self.effector.offset_m
        )
        if self.context is not None:
            return end
        # in the blended body's own character frame, like the ActionSpace's vertices
        left, right = positions[self._hip_slots[0]], positions[self._hip_slots[1]]
        origin, heading = character_frame_from_hips(np.array(positions[0]), np.array(left), np.array(right))
        return to_character_frame(end, origin, heading)


def make_apex_evaluator(
    stack: ExampleStack, partition: BodyPartition, hand: str, context: BlendContext | None = None, effector=None
) -> ApexEvaluator:
    """weights -> effector position at the apex (see ApexEvaluator and the module docstring)."""
    return ApexEvaluator(stack, partition, hand, context, effector)


# -- solvers ---------------------------------------------------------------------------------------


@dataclass
class IPBResult:
    """Outcome of one blending solve. weights index the examples (= the space's vertices)."""

    weights: np.ndarray  # (K,)
    tetrahedron: np.ndarray  # (4,) example indices of the final tetrahedron (start one for inverse)
    iterations: int  # updates after the initial (plain pseudo-) blend
    initial_error_m: float
    final_error_m: float
    converged: bool
    history_m: list[float]  # error per iteration, history_m[0] = initial
    method: str
    evaluations: int = 0  # evaluator calls
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    achieved: np.ndarray = field(default_factory=lambda: np.zeros(3))  # P'_G of the final weights
    time_ms: float = 0.0

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "iterations": int(self.iterations),
            "evaluations": int(self.evaluations),
            "initial_error_m": float(self.initial_error_m),
            "final_error_m": float(self.final_error_m),
            "converged": bool(self.converged),
            "history_m": [float(h) for h in self.history_m],
            "weights": [float(w) for w in self.weights],
            "tetrahedron": [int(t) for t in self.tetrahedron],
            "target": [float(x) for x in self.target],
            "achieved": [float(x) for x in self.achieved],
            "time_ms": float(self.time_ms),
        }


def _full_weights(count: int, vertices: np.ndarray, local: np.ndarray) -> np.ndarray:
    w = np.zeros(count)
    np.add.at(w, vertices, local)
    return w


def _clip_weights(w: np.ndarray) -> np.ndarray:
    w = np.maximum(w, 0.0)
    return w / w.sum()


def _query_weights(
    space: ActionSpace, q: np.ndarray, extrapolation: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tetra vertices (4,), local weights (4,), the query actually used) for a query point.

    Inside the hull: the enclosing tetrahedron's barycentric weights. Outside: the tetrahedron
    of the nearest hull point, and the query pulled back toward that point until no weight is
    below -extrapolation (0 = clamp to the hull: blends never extrapolate).
    """
    q = np.asarray(q, dtype=float)
    tetra = space.find_tetrahedron(q)
    if tetra >= 0:
        verts = space.tetrahedron_vertices(tetra)
        return verts, _clip_weights(barycentric_weights(q, space.vertices[verts])), q
    near, _ = space.nearest_reachable(q)
    verts = space.tetrahedron_vertices(space.nearest_tetrahedron(near))
    corners = space.vertices[verts]
    w_near = _clip_weights(barycentric_weights(near, corners))
    if extrapolation <= 0.0:
        return verts, w_near, near
    w_far = barycentric_weights(q, corners)
    # weights are affine along near -> q: stop where the first one reaches -extrapolation
    falling = w_far < w_near
    reach = np.ones(4)
    reach[falling] = (w_near[falling] + extrapolation) / (w_near[falling] - w_far[falling])
    t = float(np.clip(reach.min(), 0.0, 1.0))
    used = near + t * (q - near)
    local = w_near + t * (w_far - w_near)
    return verts, local / local.sum(), used


class _Tracker:
    """Error history and convergence test shared by the solvers."""

    def __init__(
        self,
        target: np.ndarray,
        tolerance: float,
        min_error_m: float,
        stall_evaluations: int = 0,
        stall_gain: float = 0.0,
    ):
        self.target = target
        self.tolerance = tolerance
        self.min_error_m = min_error_m
        self.stall_evaluations = stall_evaluations  # 0: no stall stop
        self.stall_gain = stall_gain
        self.taken: list[bool] = []  # per evaluation: a step the solver took (False: a trial it backed off)
        self.history: list[float] = []
        self.best_history: list[float] = []  # the best error after each evaluation
        self.best = (np.inf, None, None, None)  # error, weights, verts, point

    def record(self, point: np.ndarray, weights: np.ndarray, verts: np.ndarray) -> float:
        err = float(np.linalg.norm(point - self.target))
        self.history.append(err)
        if err < self.best[0]:
            self.best = (err, weights.copy(), np.asarray(verts).copy(), point.copy())
        self.best_history.append(self.best[0])
        self.taken.append(True)
        return err

    def backed_off(self) -> None:
        """The last evaluation was a trial step the solver rejected (it stays where it was)."""
        self.taken[-1] = False

    def done(self) -> bool:
        err = self.history[-1]
        return err <= self.min_error_m or err <= self.tolerance * self.history[0] or self.stalled()

    def stalled(self) -> bool:
        """The last stall_evaluations evaluations lowered the best error by less than stall_gain of
        it, judged at a step taken or after as many trials backed off (see STALL_EVALUATIONS)."""
        n = self.stall_evaluations
        best = self.best_history
        if not 0 < n < len(best) or best[-1] <= (1.0 - self.stall_gain) * best[-1 - n]:
            return False
        recent = self.taken[-n:]
        return recent[-1] or not any(recent)

    def result(self, method: str, evaluations: int, started: float, iterations: int | None = None) -> IPBResult:
        err, w, verts, point = self.best
        initial = self.history[0]
        return IPBResult(
            weights=w,
            tetrahedron=verts,
            iterations=len(self.history) - 1 if iterations is None else iterations,
            initial_error_m=initial,
            final_error_m=err,
            converged=bool(err <= self.min_error_m or err <= self.tolerance * initial),
            history_m=list(self.history),
            method=method,
            evaluations=evaluations,
            target=self.target.copy(),
            achieved=point,
            time_ms=(time.perf_counter() - started) * 1e3,
        )


def _prepare(space: ActionSpace, evaluator: Callable, target: np.ndarray) -> tuple[np.ndarray, int]:
    target = np.asarray(target, dtype=float).reshape(-1)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise BlendingError(f"target must be a finite (3,) point, got {target}")
    count = getattr(getattr(evaluator, "stack", None), "num_examples", space.num_vertices)
    if count != space.num_vertices:
        raise BlendingError(f"evaluator blends {count} examples but the space has {space.num_vertices} vertices")
    return target, count


def pseudo_blend(space: ActionSpace, evaluator: Callable, target: np.ndarray, **_: object) -> IPBResult:
    """Plain pseudo-blending: barycentric weights of the target in its tetrahedron, no iteration."""
    started = time.perf_counter()
    target, count = _prepare(space, evaluator, target)
    track = _Tracker(target, DEFAULT_TOLERANCE, DEFAULT_MIN_ERROR_M)
    verts, local, _ = _query_weights(space, target)
    w = _full_weights(count, verts, local)
    track.record(np.asarray(evaluator(w)), w, verts)
    return track.result("pseudo", 1, started)


def ipb_paper(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    min_error_m: float = DEFAULT_MIN_ERROR_M,
    damping: float = 1.0,
    min_weight: float = 0.05,
    switch_tetrahedra: bool = True,
) -> IPBResult:
    """The paper's IPB (eq. 4 as reconstructed in DESIGN.md Sec. 7).

    Pseudo-vertices start at the real vertices (connectivity fixed). Each iteration: weights =
    barycentric(P_G; pseudo-tetrahedron); blend; P'_G; the over-expressed vertex
    i = argmax(barycentric(P'_G) - w) moves by damping (P'_G - P_G) / w_i (w_i floored at
    min_weight so a nearly unused vertex does not fly off). When P_G leaves the deformed
    tetrahedron, the one of the pseudo-mesh that now encloses it takes over (switch_tetrahedra).
    """
    started = time.perf_counter()
    target, count = _prepare(space, evaluator, target)
    track = _Tracker(target, tolerance, min_error_m)
    pseudo = space.vertices.copy()
    tetra = space.nearest_tetrahedron(target)
    calls = 0
    for it in range(max_iterations + 1):
        verts = space.tetrahedra[tetra]
        local = barycentric_weights(target, pseudo[verts])
        if switch_tetrahedra and local.min() < -1e-9:
            tetra = _enclosing_pseudo_tetrahedron(space.tetrahedra, pseudo, target, tetra)
            verts = space.tetrahedra[tetra]
            local = barycentric_weights(target, pseudo[verts])
        local = _clip_weights(local)
        w = _full_weights(count, verts, local)
        point = np.asarray(evaluator(w))
        calls += 1
        track.record(point, w, verts)
        if track.done() or it == max_iterations:
            break
        generated = barycentric_weights(point, pseudo[verts])
        i = int(np.argmax(generated - local))
        pseudo[verts[i]] += damping * (point - target) / max(local[i], min_weight)
    return track.result("ipb", calls, started)


def _enclosing_pseudo_tetrahedron(tetrahedra: np.ndarray, pseudo: np.ndarray, p: np.ndarray, current: int) -> int:
    """The tetrahedron of the (deformed) pseudo-mesh whose barycentric weights of p are most inside."""
    corners = pseudo[tetrahedra]  # (T, 4, 3)
    basis = np.transpose(corners[:, 1:] - corners[:, :1], (0, 2, 1))  # (T, 3, 3)
    det = np.linalg.det(basis)
    ok = np.abs(det) > 1e-15
    min_weight = np.full(len(tetrahedra), -np.inf)
    tail = np.linalg.solve(basis[ok], (p - corners[ok, 0])[..., None])[..., 0]
    weights = np.concatenate([1.0 - tail.sum(axis=1, keepdims=True), tail], axis=1)
    min_weight[ok] = weights.min(axis=1)
    best = int(np.argmax(min_weight))
    return best if min_weight[best] > -np.inf else current


def _barycentric_jacobian(corners: np.ndarray) -> np.ndarray:
    """d(barycentric weights)/d(point), (4, 3), for a tetrahedron's corners (4, 3)."""
    tail = np.linalg.inv((corners[1:] - corners[0]).T)  # rows: d w1..w3 / d p
    return np.vstack([-tail.sum(axis=0), tail])


def _solve_query(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    method: str,
    model: str | None,
    tolerance: float,
    max_iterations: int,
    min_error_m: float,
    damping: float,
    extrapolation: float,
    max_step_ratio: float,
    backtrack: bool,
    reset_after: int = 0,
    stall_evaluations: int = 0,
    stall_gain: float = 0.0,
) -> IPBResult:
    """Iterate on the query point q whose barycentric weights are blended (shared by shift/secant).

    Step dq = J^-1 (P_G - P'_G) with J = I (model None: query shift) or a Broyden secant model:
    "query" keeps J of q -> P'_G itself; "weights" keeps B ~ dP'_G/dw (3 x K, starting at the
    vertices, i.e. linear blending) and uses J = B dw/dq of the current tetrahedron, so what it
    has learnt carries over when the query crosses into another tetrahedron (on the
    built-in reach spaces: no better than "query", so not the default). |dq| is capped at
    max_step_ratio * |P_G - P'_G| (a trust region: the map is close to the identity); with
    backtrack, a step that raises the error is halved and retried (each retry is an evaluation,
    counted as an iteration); reset_after > 0 consecutive rejections restart the model at J = I;
    stall_evaluations > 0 stops early when those last evaluations lowered the best error by less
    than stall_gain of it (`_Tracker.stalled`).
    """
    started = time.perf_counter()
    target, count = _prepare(space, evaluator, target)
    track = _Tracker(target, tolerance, min_error_m, stall_evaluations, stall_gain)
    jac = np.eye(3)
    blend_jac = space.vertices.T.copy()  # (3, K): d P'_G / d w, linear blending to start with
    verts, local, q = _query_weights(space, target, extrapolation)
    w = _full_weights(count, verts, local)
    point = np.asarray(evaluator(w))
    calls = 1
    err = track.record(point, w, verts)
    shrink = 1.0
    rejected = 0
    reset_here = False
    while calls <= max_iterations and not track.done():
        residual = target - point
        if model == "weights":
            jac = blend_jac[:, verts] @ _barycentric_jacobian(space.vertices[verts])
        try:
            step = residual if model is None else np.linalg.solve(jac, residual)
        except np.linalg.LinAlgError:
            jac = np.eye(3)
            step = residual
        step = damping * shrink * step
        cap = max_step_ratio * float(np.linalg.norm(residual))
        size = float(np.linalg.norm(step))
        if size > cap > 0:
            step *= cap / size
        verts_new, local_new, q_new = _query_weights(space, q + step, extrapolation)
        w_new = _full_weights(count, verts_new, local_new)
        new_point = np.asarray(evaluator(w_new))
        calls += 1
        new_err = track.record(new_point, w_new, verts_new)
        if model == "query":
            dq = q_new - q
            norm2 = float(dq @ dq)
            if norm2 > 1e-16:
                jac = jac + np.outer(new_point - point - jac @ dq, dq) / norm2
        elif model == "weights":
            dw = w_new - w
            norm2 = float(dw @ dw)
            if norm2 > 1e-20:
                blend_jac += np.outer(new_point - point - blend_jac @ dw, dw) / norm2
        if backtrack and new_err > err:
            track.backed_off()
            shrink *= 0.5  # stay at q, try a shorter step with the updated model
            rejected += 1
            if reset_after and rejected >= reset_after:
                jac, blend_jac, rejected = np.eye(3), space.vertices.T.copy(), 0
                if not reset_here:  # the first reset at a point retries full steps; later ones keep
                    shrink = 1.0  # halving (a fresh model from the same point repeats its steps)
                reset_here = True
            continue
        shrink = 1.0
        rejected = 0
        reset_here = False
        q, point, err, w, verts = q_new, new_point, new_err, w_new, verts_new
    return track.result(method, calls, started)


def ipb_query_shift(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    min_error_m: float = DEFAULT_MIN_ERROR_M,
    damping: float = 1.0,
    extrapolation: float = 0.0,
    max_step_ratio: float = 3.0,
    backtrack: bool = False,
) -> IPBResult:
    """All four vertices move by the error: q <- q + damping (P_G - P'_G), re-finding its tetrahedron."""
    return _solve_query(
        space, evaluator, target, "shift", None, tolerance, max_iterations, min_error_m,
        damping, extrapolation, max_step_ratio, backtrack,
    )  # fmt: skip


def ipb_secant(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    min_error_m: float = DEFAULT_MIN_ERROR_M,
    damping: float = 1.0,
    extrapolation: float = 0.0,
    max_step_ratio: float = 10.0,
    backtrack: bool = True,
    model: str = "query",
    reset_after: int = 2,
    stall_evaluations: int = STALL_EVALUATIONS,
    stall_gain: float = STALL_GAIN,
) -> IPBResult:
    """Query shift with a Broyden ("good") secant model J of q -> P'_G, starting from J = I.

    Step: q <- q + J^-1 (P_G - P'_G), capped and backtracked (see _solve_query); after each
    evaluation J += (dP - J dq) dq^T / |dq|^2 with the step actually taken (clamped queries).
    The cap is generous (10x the residual): where blending contracts space the query must move
    several times the residual (bench/ipb.py compares caps).
    After reset_after consecutive rejected steps the model restarts from J = I (a model learnt
    in one tetrahedron can mislead in the next; bench/ipb.py measures both).
    It stops early when it stalls (STALL_EVALUATIONS, STALL_GAIN; stall_evaluations=0: never).
    """
    return _solve_query(
        space, evaluator, target, "secant", model, tolerance, max_iterations, min_error_m,
        damping, extrapolation, max_step_ratio, backtrack, reset_after, stall_evaluations, stall_gain,
    )  # fmt: skip


class _Reached(Exception):
    pass


def inverse_blend(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    tolerance: float = DEFAULT_TOLERANCE,
    max_iterations: int = 100,
    min_error_m: float = DEFAULT_MIN_ERROR_M,
    neighbours: int = 8,
) -> IPBResult:
    """Inverse blending (after Huang & Kallmann): optimise the weights directly.

    Minimises |P'_G(w) - P_G|^2 with SLSQP over the weights of the target's tetrahedron plus its
    nearest examples (``neighbours`` in all), w >= 0, sum w = 1, from the barycentric start; stops
    as soon as an evaluation meets the convergence test. ``iterations`` is SLSQP's; every
    evaluation (finite-difference gradients included) is in ``history_m`` and ``evaluations``.
    """
    from scipy.optimize import minimize  # here: 0.15 s of a server's start, for a solver not the default

    started = time.perf_counter()
    target, count = _prepare(space, evaluator, target)
    track = _Tracker(target, tolerance, min_error_m)
    verts, local, _ = _query_weights(space, target)
    near = np.argsort(np.linalg.norm(space.vertices - target, axis=1))
    chosen = list(verts)
    for k in near:
        if len(chosen) >= max(neighbours, 4):
            break
        if k not in chosen:
            chosen.append(int(k))
    chosen = np.array(chosen)
    start = np.zeros(len(chosen))
    start[:4] = local
    calls = 0
    scale = 1.0

    def objective(x: np.ndarray) -> float:
        nonlocal calls, scale
        x = np.maximum(x, 0.0)
        w = _full_weights(count, chosen, x / x.sum() if x.sum() > 1e-12 else np.full(len(x), 1 / len(x)))
        point = np.asarray(evaluator(w))
        calls += 1
        err = track.record(point, w, chosen[w[chosen] > 1e-12])
        if calls == 1:
            scale = max(err, 1e-6)
        if track.done():
            raise _Reached
        return float((err / scale) ** 2)

    iterations = 0

    def count_iteration(_x: np.ndarray) -> None:
        nonlocal iterations
        iterations += 1

    with contextlib.suppress(_Reached):
        minimize(
            objective,
            start,
            method="SLSQP",
            bounds=[(0.0, 1.0)] * len(chosen),
            constraints=[{"type": "eq", "fun": lambda x: np.sum(x) - 1.0}],
            callback=count_iteration,
            options={"maxiter": max_iterations, "ftol": (tolerance * 0.5) ** 2},
        )
    result = track.result("inverse", calls, started, iterations=iterations)
    # report the tetrahedron the solve started from, padded weights index the examples
    result.tetrahedron = np.asarray(verts)
    return result


_SOLVERS: dict[str, Callable[..., IPBResult]] = {
    "pseudo": pseudo_blend,
    "ipb": ipb_paper,
    "shift": ipb_query_shift,
    "secant": ipb_secant,
    "inverse": inverse_blend,
}


def sample_blend_reachable(space: ActionSpace, evaluator: Callable, count: int, seed: int) -> np.ndarray:
    """Seeded targets that blending can reach: the apex hand of random barycentric blends.

    A tetrahedron is drawn by volume, its weights uniformly (Dirichlet(1)); the blended hand is
    kept when it lies inside the hull. (Uniform hull targets include points the examples cannot
    reach by any blend, e.g. close to the shoulder.)
    """
    rng = np.random.default_rng(seed)
    corners = space.vertices[space.tetrahedra]
    volume = np.abs(np.linalg.det(corners[:, 1:] - corners[:, :1]))
    out = []
    while len(out) < count:
        tetra = rng.choice(len(volume), p=volume / volume.sum())
        w = np.zeros(space.num_vertices)
        w[space.tetrahedra[tetra]] = rng.dirichlet(np.ones(4))
        p = evaluator(w)
        if space.contains(p):
            out.append(p)
    return np.array(out)


def solve_blend(
    space: ActionSpace,
    evaluator: Callable,
    target: np.ndarray,
    method: str = DEFAULT_METHOD,
    **options: object,
) -> IPBResult:
    """Blend weights whose apex hand position reaches target (in the evaluator's frame)."""
    try:
        solver = _SOLVERS[method]
    except KeyError:
        raise BlendingError(f"unknown blending method {method!r}; choose one of {', '.join(METHODS)}") from None
    return solver(space, evaluator, target, **options)
