"""The splicer: the paper's pipeline composed into one call (docs/architecture.md, "The splicer").

``Splicer(db)`` precomputes, once: the spatial alignment of every action to every locomotion
(Sec. 3.2); per (hand, action) the time-normalised example stack, the goal hull (Sec. 4.1) and
the mean hand path d_U; per (locomotion, hand, action) the hull of the *aligned* examples (where
the hand really goes once the upper body is turned by qr); the layered trunk weights (Sec. 3.4).
``splice(request)`` then:

1. validates the request (``RequestError`` naming the valid choices);
2. takes the database view for the character's height (Sec. 5.1; built once per height, to 1 cm);
3. loops the locomotion to the duration and places it at the start position, heading along its
   direction of travel (frame 0's hip heading twists with the gait);
4. time alignment (Sec. 3.3): the first hand's action at the locomotion's hand speed gives the
   time scale s of both hands (it depends on locomotion and action only, not on the target);
5. scheduling (Sec. 4.2, `splice_on_action`): t_P when the root passes the target, moved by at
   most 0.4 s to a moment the target lies well inside the aligned hull; earliest completion
   when standing; 0.5 s (or a requested start) for a gesture; t_s = t_P - t_U;
6. blending: gestures play their medoid example; each target hand is solved in the context it
   really has at contact — the locomotion's pelvis there and the layered trunk with the other
   hand's layer. The hull is re-measured in that context (vertex k = where example k's hand
   lands), which includes the trunk displacement Pq the first hand's task causes for the second
   (Sec. 4.1, Fig. 5): reachability is tested there (``UnreachableTargetError``, or clamp to the
   nearest reachable point), then IPB (pseudo_blending's default solver) toward the target;
7. composition: each arm eased (smoothstep windows) from the locomotion's swing into its
   spatially aligned, time-aligned action and back; the trunk by eq. 1 from both layers' deviations
   (fitted weights where both hands act; a lone acting layer counts fully); the root and lower
   body copied from the locomotion, bit for bit;
8. a bounded two-bone IK touch-up (at most TOUCH_UP_MAX_DEG per joint) so contact is exact where
   blending falls short;
9. the report (docs/architecture.md), with ``contact_error_m`` measured on the finished
   world-space motion; ``timing_ms`` per stage from perf_counter.

Splices are deterministic: the same request on the same database gives bit-identical output.

Report extras beyond the contract (all JSON-ready): per hand ``aimed_target`` (the point the hand
was sent to: the target, or its clamped version), ``clamped_target`` (None unless clamped),
``hull_centroid`` (world centre of the context hull at contact: a point this hand can reach then),
``schedule`` (rule, shifts, ease windows), ``touch_up``; top level ``locomotion``, ``height_m``,
``duration_s``, ``time_alignment``; after ``resplice`` also ``resplice``. Gestures without a target
report ``target``, ``aimed_target`` and ``contact_error_m`` as None and an ``ipb`` of zero iterations
(method "none").
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from motionsplice.core import quat
from motionsplice.core.clip import Clip, heading_angles, to_character_frame, transformed
from motionsplice.core.kinematics import forward_kinematics
from motionsplice.data.database import ActionExample, MotionDatabase
from motionsplice.errors import RequestError, UnreachableTargetError
from motionsplice.method.action_space import (
    ActionSpace,
    DegenerateActionSpaceError,
    closest_points_on_triangles,
)
from motionsplice.method.layered_interpolation import (
    RECOMMENDED_MODE,
    TrunkWeights,
    fit_trunk_weights,
    from_deviation,
    layer_trunk,
    trunk_deviation,
)
from motionsplice.method.pseudo_blending import (
    BlendContext,
    ExampleStack,
    IPBResult,
    blend_rotations,
    make_apex_evaluator,
    solve_blend,
    time_normalize,
    touch_up_arm,
)
from motionsplice.method.request import HandTask, Limits, SpliceRequest, check_request, parse_target
from motionsplice.method.retargeting import height_scale, scale_database
from motionsplice.method.spatial_alignment import UpperBodyAlignment, apply_alignment, base_joint, precompute_alignments
from motionsplice.method.splice_on_action import (
    DEFAULT_EASE_S,
    ActionSchedule,
    action_local_times,
    ease_rotations,
    ease_weights,
    reachable_contact_frame,
    schedule_action,
)
from motionsplice.method.time_alignment import TimeAlignment, action_hand_path_m, locomotion_hand_swing, time_scale

HANDS = ("left", "right")
RESPLICE_CROSSFADE_S = 0.2
BLEND_MAX_ITERATIONS = 12  # the IK touch-up finishes what blending leaves; bounded cost
TOUCH_UP_MAX_DEG = 15.0  # per joint: a correction that keeps the pose the blend's, not a new motion
CONTACT_SEARCH_FRAMES = 24  # how far (0.4 s) a passing contact may move toward a reachable moment
CLAMP_INSET_M = 0.03  # a clamped target sits this far inside the reachable hull
CONTACT_MARGIN_M = 0.08  # how deep inside the aligned hull the target should sit at contact
_VIEW_CACHE = 16  # heights kept
_PLACED_CACHE = 32  # placed locomotion clips kept


@dataclass
class SpliceResult:
    clip: Clip  # spliced full body, 60 fps, world space
    report: dict  # JSON-ready (docs/architecture.md)
    request: SpliceRequest | None = field(default=None, repr=False)  # the validated request


# -- the per-height view ---------------------------------------------------------------------------


@dataclass
class _ActionModel:
    """Everything one (hand, action) needs at one height."""

    stack: ExampleStack
    space: ActionSpace | None  # None: too few / coplanar examples, so the action takes no target
    medoid: int  # example used for a gesture without target (apex nearest the apexes' centre)
    hand_path_m: float  # d_U: mean path of the hand over the examples (time alignment, Sec. 3.3)


@dataclass
class _View:
    factor: float
    db: MotionDatabase
    actions: dict[tuple[str, str], _ActionModel]
    # (locomotion, hand, action) -> the hull of the spatially aligned examples: where the hand
    # really goes once the action's upper body is turned by qr onto that locomotion
    aligned_spaces: dict[tuple[str, str, str], ActionSpace | None] = field(default_factory=dict)
    hull_equations: dict[tuple[str, str, str], np.ndarray] = field(default_factory=dict)  # facets n.x+d<=0
    swing: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)  # d_hand, t_hand


@dataclass
class _HandPlan:
    hand: str
    task: HandTask
    model: _ActionModel
    alignment: UpperBodyAlignment
    space: ActionSpace | None  # goal hull of the aligned examples on this locomotion
    target: np.ndarray | None  # world target as requested
    aimed: np.ndarray | None = None  # world point the hand is sent to (clamped or not)
    clamped: np.ndarray | None = None
    reachable: bool = True
    contact_s: float = 0.0  # scheduled contact time (t_P)
    weights: np.ndarray | None = None
    ipb: IPBResult | None = None
    schedule: ActionSchedule | None = None
    action_rot: np.ndarray | None = None  # (F, J, 4) aligned action on the output timeline
    ease: np.ndarray | None = None  # (F,)
    touch_up: dict | None = None
    hull_centroid: np.ndarray | None = None  # world centre of that hull's vertices at contact
    blend_key: bytes | None = None  # weights of the cached blend
    blend_cache: Clip | None = None


class Splicer:
    """Splices per-hand actions onto locomotion for one motion database (thread-safe)."""

    def __init__(
        self,
        db: MotionDatabase,
        *,
        ease_s: float = DEFAULT_EASE_S,
        blend_method: str | None = None,
        trunk_mode: str = RECOMMENDED_MODE,
        limits: Limits | None = None,
    ):
        if not db.locomotion:
            raise RequestError(f"database {db.name!r} has no locomotion clips")
        self.db = db
        self.limits = Limits() if limits is None else limits
        self.partition = db.partition
        if getattr(self.partition, "left_hip", -1) < 0 or getattr(self.partition, "right_hip", -1) < 0:
            # clip operations (loop, place, character frame) need the hips: take the full partition
            from motionsplice.core.body_partition import partition_skeleton

            self.partition = partition_skeleton(db.skeleton)
            db = replace(db, partition=self.partition)
            self.db = db
        self.ease_s = float(ease_s)
        self.blend_method = blend_method
        self.base_height_m = float(db.skeleton.height())
        self._trunk = np.asarray(self.partition.trunk, dtype=np.int64)
        self._base_joint = base_joint(self.partition)
        self.alignments = precompute_alignments(db)
        # Unconstrained per-DOF weights by default: held out, they beat the paper's w1 + w2 = 1
        # (which ties the averaged transplant) by 3.6x on trunk error (bench/layered.py).
        self.trunk_weights: TrunkWeights = fit_trunk_weights(db.two_handed, self.partition, mode=trunk_mode)
        self._lock = threading.Lock()
        self._views: OrderedDict[float, _View] = OrderedDict()
        self._placed: OrderedDict[tuple, Clip] = OrderedDict()
        self._views[1.0] = self._build_view(1.0, db, None)

    # -- public helpers ------------------------------------------------------------------------
    @property
    def locomotion_ids(self) -> list[str]:
        return sorted(self.db.locomotion)

    def action_ids(self, hand: str) -> list[str]:
        return sorted(self.db.actions.get(hand, {}))

    def action_space(
        self, hand: str, action: str = "reach", height_m: float | None = None, locomotion: str | None = None
    ) -> ActionSpace:
        """The goal hull of (hand, action) for a character height (character frame, metres).

        locomotion=None: the examples' own apexes (the database's action space). With a
        locomotion id: the hull the splicer tests reachability against on that locomotion
        (examples' upper body spatially aligned to it).
        """
        self._check_hand(hand)
        if action not in self.db.actions.get(hand, {}):
            raise RequestError(f"unknown {hand} action {action!r}; valid: {self.action_ids(hand)}")
        view = self._view(self.base_height_m if height_m is None else height_m)
        if locomotion is not None:
            if locomotion not in self.db.locomotion:
                raise RequestError(f"unknown locomotion {locomotion!r}; valid: {self.locomotion_ids}")
            space = view.aligned_spaces[(locomotion, hand, action)]
        else:
            space = view.actions[(hand, action)].space
        if space is None:
            raise RequestError(f"{hand} action {action!r} has too few distinct examples for a goal hull")
        return space

    # -- views per height ----------------------------------------------------------------------
    def _build_view(self, factor: float, db: MotionDatabase, base: _View | None) -> _View:
        actions: dict[tuple[str, str], _ActionModel] = {}
        for hand, per_hand in db.actions.items():
            for action_id, action in per_hand.items():
                if not action.examples:
                    continue
                if base is not None:  # rotations are height-free: scale the base's arrays
                    b = base.actions[(hand, action_id)]
                    stack = replace(b.stack, skeleton=db.skeleton, root_pos=b.stack.root_pos * factor)
                    space = None if b.space is None else b.space.scaled(factor)
                    actions[(hand, action_id)] = _ActionModel(stack, space, b.medoid, b.hand_path_m * factor)
                    continue
                stack = time_normalize(action.examples)
                try:
                    space = ActionSpace.from_action(action, self.partition)
                    apexes = space.vertices
                except DegenerateActionSpaceError:
                    space = None
                    apexes = None
                medoid = 0
                if apexes is not None:
                    medoid = int(np.argmin(np.linalg.norm(apexes - apexes.mean(axis=0), axis=1)))
                path = float(np.mean([action_hand_path_m(ex.clip, self.partition, hand) for ex in action.examples]))
                actions[(hand, action_id)] = _ActionModel(stack, space, medoid, path)
        if base is not None:
            aligned = {k: None if v is None else v.scaled(factor) for k, v in base.aligned_spaces.items()}
        else:
            aligned = {key: self._aligned_space(db, key) for key in self.alignments}
        equations = {k: ConvexHull(v.vertices).equations for k, v in aligned.items() if v is not None}
        for space in [*aligned.values(), *(m.space for m in actions.values())]:
            if space is not None:  # scipy builds a Delaunay's point-location tables on first use: now
                space.find_tetrahedron(space.vertices.mean(axis=0))
        return _View(factor, db, actions, aligned, equations)

    def _aligned_space(self, db: MotionDatabase, key: tuple[str, str, str]) -> ActionSpace | None:
        """Goal hull of an action's examples with their upper body aligned by qr (Sec. 3.2 + 4.1).

        apply_alignment turns everything above the pelvis rigidly about the base joint, so each
        vertex is the example's own apex hand position after that turn: exact, no approximation.
        """
        _, hand, action_id = key
        action = db.actions[hand][action_id]
        qr = self.alignments[key]
        examples = []
        for ex in action.examples:
            frame = ex.clip.slice(ex.apex_frame, ex.apex_frame + 1)
            rot = apply_alignment(frame.local_rot, qr, self._base_joint)
            examples.append(ActionExample(frame.with_(local_rot=rot), 0, ex.source))
        try:
            return ActionSpace.from_examples(examples, self.partition, hand)
        except DegenerateActionSpaceError:
            return None

    def _view(self, height_m: float) -> _View:
        # Heights resolve to 1 cm: a view costs up to seconds to build, so requests that differ by
        # less than anyone can see share one, and a client can't make the server build thousands.
        height = round(float(height_m), 2)
        factor = 1.0 if abs(height - self.base_height_m) < 5e-3 else height_scale(self.base_height_m, height)
        with self._lock:
            view = self._views.get(factor)
            if view is not None:
                self._views.move_to_end(factor)
                return view
        base = self._views[1.0]
        view = self._build_view(factor, scale_database(self.db, factor), base)
        with self._lock:
            self._views[factor] = view
            while len(self._views) > _VIEW_CACHE:
                oldest = next(k for k in self._views if k != 1.0)
                del self._views[oldest]
        return view

    def _placed_locomotion(self, view: _View, request: SpliceRequest) -> Clip:
        key = (view.factor, request.locomotion, request.duration_s, request.start.position, request.start.heading_deg)
        with self._lock:
            clip = self._placed.get(key)
            if clip is not None:
                self._placed.move_to_end(key)
                return clip
        loco = view.db.locomotion[request.locomotion]
        src = loco.clip
        if loco.loopable:
            src = src.loop_to(request.duration_s, self.partition)
        elif src.duration_s + 1e-9 < request.duration_s:
            raise RequestError(
                f"locomotion {request.locomotion!r} lasts {src.duration_s:.2f} s and does not loop; "
                f"ask for at most that duration"
            )
        frames = int(np.floor(request.duration_s * src.fps + 1e-6)) + 1
        src = src.slice(0, frames)
        # place by the locomotion's travel direction, not frame 0's hip heading: the hips twist
        # +-5 degrees or more in a gait cycle, which would send a walk off the requested line
        reference = self._reference_heading(view, request.locomotion)
        origin0 = src.root_pos[0] * np.array([1.0, 0.0, 1.0])
        target = np.asarray(request.start.position, dtype=float)
        clip = transformed(src, np.radians(request.start.heading_deg) - reference, origin0, target - origin0)
        with self._lock:
            self._placed[key] = clip
            while len(self._placed) > _PLACED_CACHE:
                self._placed.popitem(last=False)
        return clip

    def _reference_heading(self, view: _View, locomotion: str) -> float:
        """Yaw (radians, 0 = +Z) the locomotion faces "on the whole", in its own clip's frame.

        A travelling clip: the direction of its root's ground displacement over the clip; a
        stationary one: the circular mean of its hip heading.
        """
        clip = view.db.locomotion[locomotion].clip
        travel = (clip.root_pos[-1] - clip.root_pos[0])[[0, 2]]
        if np.linalg.norm(travel) > 0.05:
            return float(np.arctan2(travel[0], travel[1]))
        angles = heading_angles(clip, self.partition)
        return float(np.arctan2(np.mean(np.sin(angles)), np.mean(np.cos(angles))))

    def _swing(self, view: _View, locomotion: str, hand: str) -> tuple[float, float]:
        """(d_hand, t_hand): the locomotion's mean hand path and time per step (Sec. 3.3)."""
        key = (locomotion, hand)
        if key not in view.swing:
            loco = view.db.locomotion[locomotion]
            paths, durations = locomotion_hand_swing(loco.clip, self.partition, hand, loco.contacts)
            steps = len(durations)
            view.swing[key] = (
                float(paths.sum()) / steps if steps else 0.0,
                float(durations.sum()) / steps if steps else 0.0,
            )
        return view.swing[key]

    # -- validation ----------------------------------------------------------------------------
    @staticmethod
    def _check_hand(hand: str) -> None:
        if hand not in HANDS:
            raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")

    def validate(self, request: SpliceRequest) -> SpliceRequest:
        """The request if this database and the limits can serve it, else RequestError naming why."""
        check_request(request, self.limits)
        if request.locomotion not in self.db.locomotion:
            raise RequestError(
                f"unknown locomotion {request.locomotion!r}; valid: {self.locomotion_ids}",
                code="unknown_locomotion",
                details={"known": self.locomotion_ids},
            )
        for hand in HANDS:
            task = request.task(hand)
            if task is not None and task.action not in self.db.actions.get(hand, {}):
                valid = self.action_ids(hand)
                raise RequestError(
                    f"unknown {hand} action {task.action!r}; valid: {valid}",
                    code="unknown_action",
                    details={"known": valid},
                )
        return request

    # -- the pipeline --------------------------------------------------------------------------
    def splice(self, request: SpliceRequest) -> SpliceResult:
        """Full-body motion with each hand's action spliced on the locomotion (see module doc)."""
        started = time.perf_counter()
        timing = {"time_alignment": 0.0, "layered": 0.0, "blending": 0.0}
        req = self.validate(request)
        view = self._view(req.character.height_m)
        base = self._placed_locomotion(view, req)
        times = base.times_s
        trunk = self._trunk
        base_trunk = base.local_rot[:, trunk]
        plans = [self._plan(view, req, hand) for hand in HANDS if req.task(hand) is not None]

        # time alignment (Sec. 3.3): the first hand's action at the locomotion's hand speed sets
        # the time scale of both; then each action is scheduled (Sec. 4.2)
        t0 = time.perf_counter()
        alignment = self._time_alignment(view, req.locomotion, plans)
        for plan in plans:
            plan.schedule = self._schedule(base, plan, alignment.scale)
            if plan.schedule.rule == "passing":
                shift = self._contact_shift_s(view, base, req, plan)
                if shift:
                    plan.schedule = self._schedule(base, plan, alignment.scale, contact_shift_s=shift)
            plan.contact_s = plan.schedule.contact_time_s
            if plan.target is not None and plan.schedule.contact_time_s > base.duration_s + 1e-9:
                raise RequestError(
                    f"the {plan.hand} {plan.task.action} reaches its target {plan.schedule.contact_time_s:.2f} s "
                    f"into the motion, after its end at {base.duration_s:.2f} s; ask for a longer duration_s"
                )
        timing["time_alignment"] += time.perf_counter() - t0

        # blending: gestures first (fixed example), then each target hand in the context it really
        # has at contact (locomotion pelvis, layered trunk with the other hand's layer):
        # reachability, then IPB (Secs. 3.5, 4.1, 4.3). With two targets the first is solved
        # again once the second's layer is known, if that layer acts at the first's contact.
        t0 = time.perf_counter()
        placed: list[_HandPlan] = []
        for plan in sorted(plans, key=lambda p: p.target is not None):
            self._solve(base, plan, others=placed, request=req)
            self._place_action(times, plan, alignment.scale)
            placed.append(plan)
        targeted = [p for p in plans if p.target is not None]
        if len(targeted) == 2:
            first, second = targeted
            if second.ease[self._frame_at(base, first.contact_s)] > 0:
                self._solve(base, first, others=[p for p in plans if p is not first], request=req)
                self._place_action(times, first, alignment.scale)
        timing["blending"] += time.perf_counter() - t0

        # composition: arms eased onto the locomotion, trunk layered, lower body untouched
        local_rot = base.local_rot.copy()
        layers = {hand: base_trunk for hand in HANDS}
        for plan in plans:
            arm = self.partition.arm(plan.hand)
            local_rot[:, arm] = ease_rotations(base.local_rot[:, arm], plan.action_rot[:, arm], plan.ease)
            layers[plan.hand] = ease_rotations(base_trunk, plan.action_rot[:, trunk], plan.ease)
        t0 = time.perf_counter()
        if plans:
            active = {hand: np.zeros(len(times)) for hand in HANDS}
            for plan in plans:
                active[plan.hand] = plan.ease
            local_rot[:, trunk] = self._layered(
                base_trunk, layers["left"], layers["right"], active["left"], active["right"]
            )
        timing["layered"] += time.perf_counter() - t0
        clip = base.with_(local_rot=local_rot)

        # bounded IK touch-up where blending fell short, then the report on the finished motion
        t0 = time.perf_counter()
        for plan in plans:
            if plan.aimed is not None:
                clip = self._touch_up(clip, plan)
        timing["blending"] += time.perf_counter() - t0
        report = self._report(req, clip, plans, alignment)
        timing["total"] = time.perf_counter() - started
        report["timing_ms"] = {k: round(v * 1e3, 3) for k, v in timing.items()}
        return SpliceResult(clip=clip, report=report, request=req)

    def resplice(
        self,
        request: SpliceRequest,
        previous: SpliceResult,
        from_frame: int,
        hand: str,
        target,
    ) -> SpliceResult:
        """Re-splice toward a new target for one hand from from_frame on (mid-stream update).

        Frames before from_frame are previous's, bit for bit; the new splice takes over with a
        RESPLICE_CROSSFADE_S smoothstep cross-fade of the upper body (root and lower body are the
        same locomotion in both), so there is no pop.
        """
        self._check_hand(hand)
        req = self.validate(request)
        task = req.task(hand)
        if task is None:  # a hand without a task gets a reach (what a target update asks for)
            if "reach" not in self.db.actions.get(hand, {}):
                raise RequestError(f"the request has no {hand} hand task and the database no {hand} reach")
            task = HandTask("reach")
        frames = previous.clip.num_frames
        from_frame = int(from_frame)
        if not 0 <= from_frame < frames:
            raise RequestError(f"from_frame must be in [0, {frames - 1}], got {from_frame}")
        new_task = replace(task, target=None if target is None else parse_target(target))
        new_req = replace(req, **{hand: new_task})
        fresh = self.splice(new_req)
        if fresh.clip.num_frames != frames:
            raise RequestError("previous result does not match the request (frame counts differ)")
        fps = fresh.clip.fps
        fade = max(round(RESPLICE_CROSSFADE_S * fps), 1)
        earliest_s = min((from_frame + fade) / fps, req.duration_s)
        moved = False
        if new_task.target is not None and fresh.report["hands"][hand]["contact_time_s"] < earliest_s - 1e-9:
            # the character has already passed the new target: reach it as soon as the cross-fade allows
            new_req = replace(req, **{hand: replace(new_task, contact_time_s=earliest_s)})
            fresh = self.splice(new_req)
            moved = True
        ramp = np.zeros(frames)
        ramp[from_frame:] = np.clip((np.arange(frames - from_frame) + 1) / fade, 0.0, 1.0)
        ramp = ramp * ramp * (3.0 - 2.0 * ramp)
        upper = np.setdiff1d(np.arange(fresh.clip.skeleton.num_joints), np.asarray(self.partition.lower))
        local_rot = fresh.clip.local_rot.copy()
        local_rot[:, upper] = ease_rotations(previous.clip.local_rot[:, upper], fresh.clip.local_rot[:, upper], ramp)
        local_rot[:from_frame] = previous.clip.local_rot[:from_frame]
        root_pos = fresh.clip.root_pos.copy()
        root_pos[:from_frame] = previous.clip.root_pos[:from_frame]
        clip = fresh.clip.with_(local_rot=local_rot, root_pos=root_pos)
        report = fresh.report
        self._remeasure_contacts(clip, report)
        report["resplice"] = {"from_frame": from_frame, "hand": hand, "crossfade_frames": fade, "contact_moved": moved}
        return SpliceResult(clip=clip, report=report, request=new_req)

    # -- stages --------------------------------------------------------------------------------
    def _plan(self, view: _View, req: SpliceRequest, hand: str) -> _HandPlan:
        task: HandTask = req.task(hand)
        model = view.actions[(hand, task.action)]
        if task.target is not None and model.space is None:
            raise RequestError(
                f"{hand} action {task.action!r} has too few distinct examples for a goal hull, "
                f"so it takes no target; omit the target to play it as a gesture"
            )
        alignment = self.alignments[(req.locomotion, hand, task.action)]
        space = view.aligned_spaces[(req.locomotion, hand, task.action)]
        if task.target is not None and space is None:
            raise RequestError(f"{hand} action {task.action!r} has no usable goal hull on {req.locomotion!r}")
        target = None if task.target is None else np.asarray(task.target, dtype=float)
        return _HandPlan(hand, task, model, alignment, space, target=target)

    def _frame_at(self, base: Clip, time_s: float) -> int:
        return int(np.clip(round(time_s * base.fps), 0, base.num_frames - 1))

    def _character_frame_at(self, base: Clip, frame: int) -> tuple[np.ndarray, np.ndarray]:
        origin, heading = base.slice(frame, frame + 1).character_frame(self.partition)
        return origin[0], heading[0]

    def _check_reachable(
        self, plan: _HandPlan, req: SpliceRequest, vertices: np.ndarray, origin: np.ndarray, heading: np.ndarray
    ) -> None:
        """Target inside the hull of where the examples' hands land at contact, else error or clamp.

        vertices: (K, 3) in the character frame at contact (`_context_vertices`).
        """
        local = to_character_frame(plan.target, origin, heading)
        try:
            hull = ConvexHull(vertices)
        except QhullError:  # flat in this context: fall back to the aligned hull's own test
            inside = bool(plan.space.contains(local))
            hull = None
        else:
            inside = bool(np.all(hull.equations[:, :3] @ local + hull.equations[:, 3] <= 1e-9))
        if inside:
            plan.aimed, plan.clamped, plan.reachable = plan.target, None, True
            return
        if hull is None:
            nearest, distance = plan.space.nearest_reachable(local)
        else:
            tri = hull.simplices
            cand = closest_points_on_triangles(local, vertices[tri[:, 0]], vertices[tri[:, 1]], vertices[tri[:, 2]])
            dist = np.linalg.norm(cand - local, axis=1)
            nearest, distance = cand[int(np.argmin(dist))], float(np.min(dist))
        # pull the clamped point a little inside (3 cm, at most a quarter of the way to the centre):
        # on the hull's surface a blend has no room to compensate its own error, just inside it has
        centre = vertices.mean(axis=0)
        inward = centre - nearest
        gap = float(np.linalg.norm(inward))
        if gap > 1e-12:
            nearest = nearest + inward * (min(CLAMP_INSET_M, 0.25 * gap) / gap)
        world = quat.rotate(heading, nearest) + origin
        if req.on_unreachable == "error":
            raise UnreachableTargetError(plan.hand, plan.target, world, distance)
        plan.aimed, plan.clamped, plan.reachable = world, world, False

    def _solve(
        self,
        base: Clip,
        plan: _HandPlan,
        others: list[_HandPlan],
        request: SpliceRequest,
    ) -> None:
        """Blend weights for the hand, or the medoid example for a gesture without target.

        The hand's real context at contact: the locomotion's pelvis there and the layered trunk
        with the other hands' layers (those already placed). The hull is re-measured in that context
        (vertex k = where example k's hand really lands), which is the paper's parameterisation
        of each hand's hull by the body it is attached to — for the second hand it includes
        the trunk displacement Pq the first hand's task causes (Sec. 4.1, Fig. 5). The target
        is tested against that hull (error / clamp) and IPB solves in it.
        """
        stack = plan.model.stack
        if plan.target is None:
            w = np.zeros(stack.num_examples)
            w[plan.model.medoid] = 1.0
            plan.weights = w
            return
        frame = self._frame_at(base, plan.contact_s)
        origin, heading = self._character_frame_at(base, frame)
        inv_heading = quat.conj(heading)
        root_pos = quat.rotate(inv_heading, base.root_pos[frame] - origin)
        root_rot = quat.mul(inv_heading, base.local_rot[frame, 0])
        context = BlendContext(root_pos, root_rot, self._trunk_in_context(base, plan, others, frame))
        evaluator = make_apex_evaluator(stack, self.partition, plan.hand, context)
        vertices = self._context_vertices(stack, plan.hand, context)
        plan.hull_centroid = quat.rotate(heading, vertices.mean(axis=0)) + origin
        self._check_reachable(plan, request, vertices, origin, heading)
        target = to_character_frame(plan.aimed, origin, heading)
        kwargs = {"max_iterations": BLEND_MAX_ITERATIONS}
        if self.blend_method is not None:
            kwargs["method"] = self.blend_method
        # IPB on the aligned hull (its Delaunay is built and warmed once): the query shift of the
        # solver absorbs the context's offset. Re-tetrahedralising the context hull per request
        # measured 3x the CPU (bench/splicer.py) for no accuracy gain.
        result = solve_blend(plan.space, evaluator, target, **kwargs)
        plan.weights, plan.ipb = result.weights, result

    def _context_vertices(self, stack: ExampleStack, hand: str, context: BlendContext) -> np.ndarray:
        """(K, 3) where each example's hand lands at its apex in the context (vectorised FK)."""
        sk = stack.skeleton
        rot = stack.local_rot[:, stack.apex_frame].copy()  # (K, J, 4)
        rot[:, self._trunk] = context.trunk_rot(rot[:, self._trunk])
        rot[:, 0] = context.root_rot
        count = len(rot)
        pos, _ = forward_kinematics(sk.parents, np.broadcast_to(context.root_pos, (count, 3)), rot, sk.offsets)
        return pos[:, self.partition.hand(hand)]

    def _trunk_in_context(
        self, base: Clip, plan: _HandPlan, others: list[_HandPlan], frame: int
    ) -> Callable[[np.ndarray], np.ndarray]:
        """blend's trunk (T, 4), or K of them (K, T, 4) -> the layered trunk the hand really has."""
        base_trunk = base.local_rot[frame, self._trunk]
        other = {p.hand: p for p in others if p.action_rot is not None}
        other_layer = {h: self._layer_at(base, p, frame) for h, p in other.items()}
        other_active = {h: float(p.ease[frame]) for h, p in other.items()}
        qr = plan.alignment.qr
        base_slot = int(np.nonzero(self._trunk == self._base_joint)[0][0])
        hand = plan.hand

        def trunk(blend_trunk: np.ndarray) -> np.ndarray:
            own = np.array(blend_trunk, dtype=float, copy=True)
            single = own.ndim == 2
            own = own[None] if single else own
            own[:, base_slot] = quat.mul(qr, own[:, base_slot])  # spatial alignment of the action's base
            count = len(own)
            layers, active = {}, {}
            for h in HANDS:
                if h == hand:
                    layers[h], active[h] = own, np.ones(count)
                else:
                    layers[h] = np.broadcast_to(other_layer.get(h, base_trunk), own.shape)
                    active[h] = np.full(count, other_active.get(h, 0.0))
            out = self._layered(base_trunk, layers["left"], layers["right"], active["left"], active["right"])
            return out[0] if single else out

        return trunk

    def _layered(
        self,
        base_trunk: np.ndarray,
        left: np.ndarray,
        right: np.ndarray,
        active_left: np.ndarray,
        active_right: np.ndarray,
    ) -> np.ndarray:
        """Eq. 1 with the fitted per-DOF weights where both hands act (F, T, 4).

        The weights were fitted (eq. 3) on samples where both layers act; where one hand does
        nothing (its ease weight 0) its layer is the locomotion's own trunk and the acting
        layer's deviation is the whole story, so it counts fully. In between, the weights move
        with the other hand's ease weight: w_left' = w_left + (1 - w_left) (1 - active_right).
        """
        weights = self.trunk_weights
        if weights.w_left is None:  # influence mode already weighs a lone layer fully
            return layer_trunk(base_trunk, left, right, weights)
        base = np.broadcast_to(base_trunk, left.shape)
        d_left = trunk_deviation(left, base)
        d_right = trunk_deviation(right, base)
        idle_right = (1.0 - np.asarray(active_right, dtype=float))[:, None, None]
        idle_left = (1.0 - np.asarray(active_left, dtype=float))[:, None, None]
        w_left = weights.w_left + (1.0 - weights.w_left) * idle_right
        w_right = weights.w_right + (1.0 - weights.w_right) * idle_left
        return from_deviation(base, w_left * d_left + w_right * d_right)

    def _layer_at(self, base: Clip, plan: _HandPlan, frame: int) -> np.ndarray:
        """The trunk (T, 4) plan's layer synthesises at one output frame (eased)."""
        base_trunk = base.local_rot[frame : frame + 1, self._trunk]
        act = plan.action_rot[frame : frame + 1, self._trunk]
        return ease_rotations(base_trunk, act, plan.ease[frame : frame + 1])[0]

    def _time_alignment(self, view: _View, locomotion: str, plans: list[_HandPlan]) -> TimeAlignment:
        """Sec. 3.3: the first hand's action performed at the locomotion's hand speed.

        d_U is the action's mean hand path over its examples and its duration the time-normalised
        examples' (the stack's), so the scale depends on (locomotion, action) only — not on the
        target — and both hands' schedules are known before any blending.
        """
        if not plans:
            return time_scale(0.0, 0.0, 0.0, 1.0)
        first = plans[0]
        d_hand, t_hand = self._swing(view, locomotion, first.hand)
        stack = first.model.stack
        return time_scale(d_hand, t_hand, first.model.hand_path_m, (stack.num_frames - 1) / stack.fps)

    def _contact_shift_s(self, view: _View, base: Clip, req: SpliceRequest, plan: _HandPlan) -> float:
        """Seconds to move a passing contact so the target lies inside the hand's reach."""
        frame = self._frame_at(base, plan.schedule.contact_time_s)
        lo = max(frame - CONTACT_SEARCH_FRAMES, 0)
        hi = min(frame + CONTACT_SEARCH_FRAMES + 1, base.num_frames)
        origin, heading = base.slice(lo, hi).character_frame(self.partition)
        local = quat.rotate(quat.conj(heading), plan.target - origin)
        eq = view.hull_equations[(req.locomotion, plan.hand, plan.task.action)]
        depth = -np.max(local @ eq[:, :3].T + eq[:, 3], axis=1)
        best = reachable_contact_frame(frame - lo, depth, CONTACT_SEARCH_FRAMES, CONTACT_MARGIN_M) + lo
        return (best - frame) / base.fps

    def _schedule(self, base: Clip, plan: _HandPlan, scale: float, contact_shift_s: float = 0.0) -> ActionSchedule:
        """Sec. 4.2 timing of the action played at time scale `scale`."""
        stack = plan.model.stack
        return schedule_action(
            base.root_pos,
            base.fps,
            apex_offset_s=scale * stack.apex_frame / stack.fps,
            duration_s=scale * (stack.num_frames - 1) / stack.fps,
            target=plan.target,
            contact_time_s=plan.task.contact_time_s,
            start_time_s=plan.task.start_time_s,
            ease_in_s=self.ease_s,
            ease_out_s=self.ease_s,
            contact_shift_s=contact_shift_s,
        )

    def _place_action(self, times: np.ndarray, plan: _HandPlan, scale: float) -> None:
        """The blended, spatially aligned action on the output timeline, and its ease weights."""
        blended = self._blended(plan)
        aligned = blended.with_(local_rot=apply_alignment(blended.local_rot, plan.alignment, self._base_joint))
        local = action_local_times(times, plan.schedule, scale)
        plan.action_rot = aligned.sample(local).local_rot
        plan.ease = ease_weights(times, plan.schedule)

    def _blended(self, plan: _HandPlan) -> Clip:
        """The blended action clip for plan's weights (cached per weights).

        Only the joints the splice takes from the action — trunk and this hand's arm — are
        blended (Markley mean); the rest, which the splice never uses, come from the example
        with the largest weight. The root is the weighted mean.
        """
        key = plan.weights.tobytes()
        if plan.blend_key == key:
            return plan.blend_cache
        stack = plan.model.stack
        w = plan.weights / plan.weights.sum()
        joints = np.concatenate([self._trunk, np.asarray(self.partition.arm(plan.hand), dtype=np.int64)])
        rot = stack.local_rot[int(np.argmax(w))].copy()
        active = np.nonzero(np.abs(w) > 1e-12)[0]  # index the few blended examples before the joints
        rot[:, joints] = blend_rotations(stack.local_rot[active][:, :, joints], w[active])
        rot = quat.make_continuous(rot, axis=0)
        clip = Clip(stack.skeleton, np.einsum("k,kfi->fi", w, stack.root_pos), rot, stack.fps)
        plan.blend_key, plan.blend_cache = key, clip
        return clip

    def _touch_up(self, clip: Clip, plan: _HandPlan) -> Clip:
        frame = self._frame_at(clip, plan.schedule.contact_time_s)
        sched = plan.schedule
        window = int(
            np.clip(round(0.6 * min(sched.apex_offset_s, sched.duration_s - sched.apex_offset_s) * clip.fps), 6, 30)
        )
        out, info = touch_up_arm(
            clip, frame, self.partition, plan.hand, plan.aimed, max_angle_deg=TOUCH_UP_MAX_DEG, window_frames=window
        )
        plan.touch_up = {**info.to_dict(), "frame": frame, "window_frames": window}
        return out

    def _report(self, req: SpliceRequest, clip: Clip, plans: list[_HandPlan], alignment: TimeAlignment) -> dict:
        hands = {}
        for plan in plans:
            sched = plan.schedule
            ipb = (
                plan.ipb.to_dict()
                if plan.ipb is not None
                else {
                    "method": "none",
                    "iterations": 0,
                    "initial_error_m": 0.0,
                    "final_error_m": 0.0,
                    "converged": True,
                }
            )
            hands[plan.hand] = {
                "action": plan.task.action,
                "target": None if plan.target is None else [float(v) for v in plan.target],
                "aimed_target": None if plan.aimed is None else [float(v) for v in plan.aimed],
                "clamped_target": None if plan.clamped is None else [float(v) for v in plan.clamped],
                "hull_centroid": None if plan.hull_centroid is None else [float(v) for v in plan.hull_centroid],
                "reachable": bool(plan.reachable),
                "contact_time_s": float(sched.contact_time_s),
                "start_time_s": float(sched.start_time_s),
                "time_scale": float(alignment.scale),
                "ipb": {k: ipb[k] for k in ("method", "iterations", "initial_error_m", "final_error_m", "converged")},
                "contact_error_m": None,
                "schedule": sched.to_dict(),
                "touch_up": plan.touch_up,
            }
        report = {
            "fps": float(clip.fps),
            "frame_count": int(clip.num_frames),
            "locomotion": req.locomotion,
            "duration_s": float(req.duration_s),
            "height_m": float(req.character.height_m),
            "hands": hands,
            "time_alignment": alignment.to_dict(),
        }
        self._remeasure_contacts(clip, report)
        return report

    def _remeasure_contacts(self, clip: Clip, report: dict) -> None:
        """contact_error_m: hand-to-aimed-target distance at contact, on the finished clip."""
        for hand, info in report["hands"].items():
            if info["aimed_target"] is None:
                info["contact_error_m"] = None
                continue
            frame = self._frame_at(clip, info["contact_time_s"])
            pos = clip.slice(frame, frame + 1).global_positions()[0, self.partition.hand(hand)]
            info["contact_error_m"] = float(np.linalg.norm(pos - np.asarray(info["aimed_target"])))


__all__ = ["HandTask", "Limits", "SpliceRequest", "SpliceResult", "Splicer"]
