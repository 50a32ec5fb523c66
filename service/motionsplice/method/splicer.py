"""The splicer: the paper's pipeline as a sequence of stage calls (docs/architecture.md, "The splicer").

``Splicer(db)`` precomputes, once per character height (a "view"): per (hand, action) the
time-normalised example stack, its goal hull (Sec. 4.1) over the effector's apex points, the
motion window of the examples (where the hand leaves rest and comes back), the effector's path
d_U; per (locomotion, hand, action) the spatial alignment (Sec. 3.2) and the arm's attachment;
the layered trunk weights (Sec. 3.4, eqs. 1-3). Another height is a uniform scale: its view
scales the base's lengths, hulls and triangulations about the ground point (nothing rebuilt).
The base view's work, the alignments and the trunk weights are a `Precomputation`: `motionsplice
bake` stores it beside the database, and ``Splicer(db, precomputed=...)`` reuses it when it was
made by the same code and modes (its fingerprint), else computes it again.
``splice(request)`` then reads as its stages::

    req        = validate(request)                      limits, known clips and actions
    base       = placement(view, req)                   the locomotion looped and placed
    tempos     = time_alignment(view, req, tasks)       Sec. 3.3: each hand's time scale
    schedules  = splice_on_action(...)                  Sec. 4.2: when each action runs
    reaches    = blending(...)                          Secs. 3.5, 4.1, 4.3: reachability + IPB
    tracks     = action_tracks(...)                     Sec. 3.2: each action on the output timeline
    clip       = layered_composition(...)               Sec. 3.4 + transitions (inertialization)
    clip, hold = contact(...)                           the effector held on its target
    report     = report(...)

Each stage returns immutable results. Where the paper, taken literally, looks wrong frame by
frame (DESIGN.md Sec. 9b), the defaults differ and the paper's choices stay selectable
(`SpliceModes`; `PAPER_MODES` selects all of them):

- trunk: "additive" (default) keeps the locomotion's trunk and adds each action's trunk motion
  relative to its own neutral pose, weighted per DOF by eqs. 1-3; "replace" interpolates the
  actions' own trunks (the paper), so the gait's trunk stops during an action.
- alignment: "heading" (default) turns each action about the vertical only (pitch and roll from
  the locomotion) and attaches the arm so it keeps the action's direction; "horn" is the paper's
  full rotation (a standing punch on a walk's lean then tilts up).
- tempo: "per_hand" (default): each hand its own scale, reaches by the paper's velocity rule,
  other kinds bounded around their captured tempo (`time_alignment.TEMPO_RANGES`); "linear":
  the first hand's scale for both (the paper's mapping).
- transitions: "inertialize" (default): each arm enters its action where the hand starts to move,
  from its current pose and velocity, the offset decaying over a time that follows the distance
  to travel (`inertialization`); "crossfade": fixed 0.3 s smoothstep blends against an action
  held at its first and last frames.

Contact is measured at the effector (the palm by default, per action in the manifest), held on
the target for a short hold by a bounded IK (`contact.track_target`), and reported against the
REQUESTED target: a clamped target reports how far from what was asked the hand got.

Splices are deterministic: the same request on the same database gives bit-identical output.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import scipy

from motionsplice.core import quat
from motionsplice.core.body_partition import hip_joints, partition_skeleton
from motionsplice.core.clip import (
    Clip,
    character_frame,
    heading_angles,
    heading_from_hips,
    sample_indices,
    to_character_frame,
    transformed,
)
from motionsplice.core.footsteps import true_runs
from motionsplice.core.kinematics import chain_transforms
from motionsplice.data.archive import database_digest
from motionsplice.data.database import MotionDatabase
from motionsplice.errors import RequestError, UnreachableTargetError
from motionsplice.method.action_space import ActionSpace, DegenerateActionSpaceError
from motionsplice.method.contact import DEFAULT_EFFECTOR, Effector, Tracking, effector_for, track_target
from motionsplice.method.inertialization import inertialize_rotations
from motionsplice.method.layered_interpolation import (
    RECOMMENDED_MODE,
    TRUNK_MODES,
    TrunkWeights,
    additive_trunk,
    fit_trunk_weights,
    from_deviation,
    layer_deviations,
    layer_weights,
    trunk_deviation,
)
from motionsplice.method.pseudo_blending import (
    DEFAULT_METHOD,
    METHODS,
    BlendContext,
    ExampleStack,
    IPBResult,
    blend_clip,
    blend_frames,
    effector_points,
    make_apex_evaluator,
    solve_blend,
    time_normalize,
)
from motionsplice.method.request import (
    DEFAULT_HEIGHT_M,
    HandTask,
    Limits,
    SpliceRequest,
    StartPose,
    check_request,
    parse_target,
)
from motionsplice.method.retargeting import height_scale, scale_locomotion
from motionsplice.method.spatial_alignment import (
    ROTATIONS,
    UpperBodyAlignment,
    apply_alignment,
    arm_attachment,
    base_joint,
    precompute_alignments,
)
from motionsplice.method.splice_on_action import (
    DEFAULT_EASE_S,
    ActionSchedule,
    action_clip_times,
    ease_rotations,
    ease_weights,
    motion_window,
    reachable_contact_frame,
    schedule_action,
    smoothstep,
)
from motionsplice.method.time_alignment import TimeAlignment, locomotion_hand_swing, tempo_range
from motionsplice.method.time_alignment import time_scale as velocity_time_scale

HANDS = ("left", "right")
TEMPO_MODES = ("per_hand", "linear")
TRANSITION_MODES = ("inertialize", "crossfade")

BLEND_MAX_ITERATIONS = 12  # the hold's bounded IK finishes what blending leaves; bounded cost
TRACK_MAX_DEG = 25.0  # per joint: the hold's correction keeps the pose the blend's, not a new motion
HOLD_RAMP_S = 0.2  # the hold's correction eases in before the hand arrives and out after it leaves
DEFAULT_HOLD_S = {"reach": 0.15}  # a short hold at the target; other kinds: CONTACT_HOLD_S
CONTACT_HOLD_S = 0.1
HOLD_TRAVEL_M = 0.04  # a default hold pins the hand while the body travels this far (2 cm each way)
CONTACT_SEARCH_FRAMES = 24  # how far (0.4 s) a passing contact may move toward a reachable moment
CONTACT_MARGIN_M = 0.02  # how deep inside the splice's hull the target should sit at contact
CLAMP_INSET_M = 0.02  # a clamped target sits this far inside the splice's hull
TRANSITION_MIN_S, TRANSITION_MAX_S = 0.2, 0.8
TRANSITION_GAP_S = 0.5  # an exit from rest into a swing at the gait's pace takes this long
TRUNK_TRANSITION_S = 0.25  # the trunk's share of an entry or exit
RETIME_OVER = 1.1  # a transition whose hand is this much faster than both motions it joins whips: retimed
RETIME_S = 0.25  # ... its start moved up to this far (a run's half swing) ...
RETIME_STRETCH = (1.0, 1.5, 2.0)  # ... or its length this many times the nominal one
RESPLICE_TRANSITION_S = 0.5  # an update changes where the arm is heading: its velocity offset needs time to fade
RESPLICE_CROSSFADE_S = 0.2  # transitions="crossfade": the fixed cross-fade of an update
TRANSITION_FLOOR_MPS = 1.0  # standing still there is no swing to pace a transition: this pace instead
HULL_PHASES = 8  # locomotion phases the splice's hull must hold at
OTHER_HAND_PHASES = 5  # phases of the other hand's action it must hold at
EARLIEST_LEAD_S = 0.2  # standing still, an action starts this soon
FACING_WINDOW_S = 1.0  # about a gait cycle: the hips' sway averages out over it
_VIEW_CACHE = 16  # heights kept
_PLACED_CACHE = 32  # placed locomotion clips kept
_ORIGIN = StartPose()  # where each locomotion is placed first (the others are moved from there)
_HULL_CACHE = 256  # splice hulls kept per view


@dataclass(frozen=True)
class SpliceModes:
    """How each stage is done: the defaults, or the paper's literal choices (DESIGN.md Sec. 9b)."""

    trunk: str = "additive"  # TRUNK_MODES
    alignment: str = "heading"  # spatial_alignment.ROTATIONS
    tempo: str = "per_hand"  # TEMPO_MODES
    transitions: str = "inertialize"  # TRANSITION_MODES
    blend: str = DEFAULT_METHOD  # pseudo_blending.METHODS
    trunk_weights: str = RECOMMENDED_MODE  # layered_interpolation.WEIGHT_MODES

    def __post_init__(self) -> None:
        for name, value, valid in (
            ("trunk", self.trunk, TRUNK_MODES),
            ("alignment", self.alignment, ROTATIONS),
            ("tempo", self.tempo, TEMPO_MODES),
            ("transitions", self.transitions, TRANSITION_MODES),
            ("blend", self.blend, METHODS),
        ):
            if value not in valid:
                raise RequestError(f"unknown {name} mode {value!r}; choose one of {valid}")

    def to_dict(self) -> dict:
        return dict(self.__dict__)


DEFAULT_MODES = SpliceModes()
# The paper's method taken literally, for comparison (bench/naturalness.py): its replacement trunk,
# Horn's full rotation, one time scale for both hands and fixed ease windows. Blending keeps the
# default solver (the paper's eq. 4 is compared in bench/ipb.py).
PAPER_MODES = SpliceModes(trunk="replace", alignment="horn", tempo="linear", transitions="crossfade")


@dataclass
class SpliceResult:
    clip: Clip  # spliced full body, 60 fps, world space
    report: dict  # JSON-ready (docs/architecture.md)
    request: SpliceRequest | None = field(default=None, repr=False)  # the validated request


# -- what a view holds ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ActionModel:
    """Everything one (hand, action) needs at one height."""

    kind: str
    stack: ExampleStack
    effector: Effector
    space: ActionSpace | None  # the examples' effector apexes; None: too few for a hull (no targets)
    medoid: int  # the example a gesture without target plays (apex nearest the apexes' centre)
    path_m: float  # d_U: the effector's mean path over the examples' motion (time alignment)
    window: tuple[int, int]  # first and last stack frame of the examples' motion
    peak_speed_mps: float  # the effector's peak speed in the examples (median)
    effector_paths: np.ndarray  # (K, F, 3) each example's effector in its own character frame, stack frames
    tempo_range: tuple[float, float]


@dataclass(frozen=True, eq=False)
class Pairing:
    """One action on one locomotion: its spatial alignment."""

    alignment: UpperBodyAlignment


@dataclass(eq=False)
class _View:
    factor: float
    db: MotionDatabase
    actions: dict[tuple[str, str], ActionModel]
    pairings: dict[tuple[str, str, str], Pairing]
    swing: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)  # d_hand, t_hand
    swing_speed: dict[tuple[str, str, str], float] = field(default_factory=dict)  # the arm swing's peak, m/s
    hulls: OrderedDict = field(default_factory=OrderedDict)  # (loco, hand, action, other) -> ActionSpace
    # splice hulls measured in this view's own context (the base and the default height); other
    # heights scale the base's (the same hull to rounding: 1e-16 relative, so no per-height rebuild)
    own_hulls: bool = False


@dataclass(frozen=True, eq=False)
class Precomputation:
    """What a Splicer computes from its database before its first splice: the alignments, the
    trunk weights and the base view's action models (stacks, hulls, windows), to be stored beside
    the database (`motionsplice bake`). fingerprint: the code and modes that made it."""

    fingerprint: str
    alignments: dict[tuple[str, str, str], UpperBodyAlignment]
    trunk_weights: TrunkWeights
    actions: dict[tuple[str, str], ActionModel]


# every type a Precomputation is made of, for the archive (`data.archive.save_database`)
PRECOMPUTATION_TYPES = (
    Precomputation,
    UpperBodyAlignment,
    TrunkWeights,
    ActionModel,
    ExampleStack,
    Effector,
    ActionSpace,
)


@lru_cache(maxsize=1)
def _code_digest() -> str | None:
    """sha256 of the motion core's and the method's sources and of numpy's and scipy's versions:
    the code a precomputation depends on; None where the sources cannot be read (a zipped or
    compiled-only install: nothing is then reused)."""
    digest = hashlib.sha256(f"numpy {np.__version__} scipy {scipy.__version__}".encode())
    package = Path(__file__).resolve().parents[1]
    sources = [path for folder in ("core", "method") for path in sorted((package / folder).glob("*.py"))]
    if not sources:
        return None
    for path in sources:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def precomputation_fingerprint(db: MotionDatabase, modes: SpliceModes) -> str | None:
    """What a precomputation was made from: the code, the modes and the database (None: unknown)."""
    code = _code_digest()
    if code is None:
        return None
    return hashlib.sha256(f"{code} {modes!r} {database_digest(db)}".encode()).hexdigest()


# -- what a splice's stages return ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Placement:
    """The locomotion looped to the duration and placed, with its per-frame character frames."""

    clip: Clip
    origins: np.ndarray  # (F, 3)
    headings: np.ndarray  # (F, 4) from the hips: they sway with the gait
    facings: np.ndarray  # (F, 4) where the body faces on the whole: the hips' heading over a gait cycle

    @property
    def fps(self) -> float:
        return self.clip.fps

    def frame_at(self, time_s: float) -> int:
        return int(np.clip(round(time_s * self.clip.fps), 0, self.clip.num_frames - 1))


@dataclass(frozen=True)
class Tempo:
    """One hand's time scale: the velocity rule's answer within the action's bounds (Sec. 3.3)."""

    scale: float
    alignment: TimeAlignment
    range: tuple[float, float]
    rule: str  # "velocity" | "linear" (the first hand's scale) | "captured" (no steps to follow)

    def to_dict(self) -> dict:
        return {
            "scale": self.scale,
            "raw_scale": self.alignment.raw_scale,
            "range": list(self.range),
            "clamped": bool(self.scale != self.alignment.raw_scale),
            "rule": self.rule,
        }


@dataclass(frozen=True, eq=False)
class HandPlan:
    locomotion: str
    hand: str
    task: HandTask
    model: ActionModel
    pairing: Pairing
    target: np.ndarray | None  # world target as requested
    tempo: Tempo
    schedule: ActionSchedule


@dataclass(frozen=True, eq=False)
class Reach:
    """Where one hand aims and the blend that gets it there (Secs. 3.5, 4.1, 4.3)."""

    weights: np.ndarray
    ipb: IPBResult | None  # None for a gesture without target
    aimed: np.ndarray | None  # world point the hand is sent to (the target, or its clamped point)
    reachable: bool
    clamp_distance_m: float  # how far the target lies outside the splice's hull (0 inside)
    hull_centroid: np.ndarray | None


@dataclass(frozen=True, eq=False)
class OtherLayer:
    """What the other hand's action does to the body at one frame (for a hand's blend context)."""

    trunk_delta: np.ndarray  # (T, 3)
    pelvis_turn: np.ndarray  # (3,)
    activity: float
    hand: str = ""  # whose action it is


@dataclass(frozen=True, eq=False)
class ActionTrack:
    """One hand's action on the output timeline (time-scaled), before composition."""

    hand: str
    rotations: np.ndarray  # (F, J, 4) the action's local rotations (replace: its base aligned by qr)
    trunk_delta: np.ndarray  # (F, T, 3) what it adds to the trunk (additive) / its trunk's deviation
    pelvis_delta: np.ndarray  # (F, 3) its pelvis's turn from rest, character frame (additive), else 0
    source_clavicle: np.ndarray  # (F, 4) its acting clavicle, in its rest character frame (additive)
    active: np.ndarray  # (F,) 1 inside the action, 0 outside; crossfade: the ease weights
    pace_mps: float  # how fast the arm travels into and out of it
    effector: Effector
    reach_s: float  # from the start of its motion to the hand's arrival (the hold)
    joined_peak_mps: float  # the faster peak of the two motions a transition joins: the action's, the arm swing's


@dataclass(frozen=True)
class Transition:
    """How one hand's arm entered and left its action (inertialization), as composed."""

    enter_frame: int  # where the entry starts (the action's first pose held from here to its motion)
    exit_frame: int  # the last frame before the exit starts (the action's last, or its last pose held to here)
    enter_s: float
    exit_s: float
    retime: Retime | None = None  # how it was retimed so the hand does not whip


@dataclass(frozen=True)
class Retime:
    """How a hand's transitions were retimed from the planned ones, and its hand's peak speed
    (body frame, on the composition before the hold's correction) through the planned and the
    retimed transitions, against the faster of the two motions they join."""

    enter_earlier_s: float
    enter_longer_x: float
    exit_later_s: float
    exit_longer_x: float
    peak_before_mps: float
    peak_mps: float
    joined_peak_mps: float

    @classmethod
    def between(cls, planned: Transition, retimed: Transition, fps: float, peaks: tuple[float, float, float]) -> Retime:
        return cls(
            (planned.enter_frame - retimed.enter_frame) / fps,
            retimed.enter_s / planned.enter_s,
            (retimed.exit_frame - planned.exit_frame) / fps,
            retimed.exit_s / planned.exit_s,
            *peaks,
        )


class Splicer:
    """Splices per-hand actions onto locomotion for one motion database (thread-safe)."""

    def __init__(
        self,
        db: MotionDatabase,
        *,
        modes: SpliceModes = DEFAULT_MODES,
        limits: Limits | None = None,
        ease_s: float = DEFAULT_EASE_S,
        precomputed: Precomputation | None = None,
    ):
        if not db.locomotion:
            raise RequestError(f"database {db.name!r} has no locomotion clips")
        if getattr(db.partition, "left_hip", -1) < 0 or getattr(db.partition, "right_hip", -1) < 0:
            # clip operations (loop, place, character frame) need the hips: take the full partition
            db = replace(db, partition=partition_skeleton(db.skeleton))
        self.db = db
        self.partition = db.partition
        self.modes = modes
        self.limits = Limits() if limits is None else limits
        self.ease_s = float(ease_s)
        self.base_height_m = db.standing_height_m()  # what character heights scale from
        self._trunk = np.asarray(self.partition.trunk, dtype=np.int64)
        self._base_joint = base_joint(self.partition)
        # a precomputation from other code, modes or data would be silently wrong: it is computed again
        self.reused_precomputation = precomputed is not None and precomputed.fingerprint == self.fingerprint
        if self.reused_precomputation:
            self.alignments = precomputed.alignments
            self.trunk_weights: TrunkWeights = precomputed.trunk_weights
        else:
            self.alignments = precompute_alignments(db, rotation=modes.alignment)
            self.trunk_weights = fit_trunk_weights(db.two_handed, self.partition, mode=modes.trunk_weights)
        self._lock = threading.Lock()
        self._views: OrderedDict[float, _View] = OrderedDict()
        self._placed: OrderedDict[tuple, Placement] = OrderedDict()
        models = precomputed.actions if self.reused_precomputation else None
        self._views[1.0] = self._build_view(1.0, db, None, models)
        self._views[1.0].own_hulls = True

    @cached_property
    def fingerprint(self) -> str | None:
        """`precomputation_fingerprint` of this Splicer's database and modes (computed once: 50 ms)."""
        return precomputation_fingerprint(self.db, self.modes)

    def precomputation(self) -> Precomputation:
        """What this Splicer computed from its database (see `Precomputation`)."""
        return Precomputation(self.fingerprint or "", self.alignments, self.trunk_weights, self._views[1.0].actions)

    # -- public helpers ------------------------------------------------------------------------
    @property
    def locomotion_ids(self) -> list[str]:
        return sorted(self.db.locomotion)

    def action_ids(self, hand: str) -> list[str]:
        return sorted(self.db.actions.get(hand, {}))

    def action_space(
        self,
        hand: str,
        action: str = "reach",
        height_m: float | None = None,
        locomotion: str | None = None,
        other_action: str | None = None,
    ) -> ActionSpace:
        """The goal hull of (hand, action) for a character height (character frame, metres).

        locomotion=None: the examples' own effector apexes (the database's action space). With a
        locomotion (and optionally the other hand's action): exactly the hull the splice tests a
        target against at contact, the part of the examples' reach that holds at every phase of
        the gait and of the other hand's action (`_splice_hull`).
        """
        self._check_hand(hand)
        if action not in self.db.actions.get(hand, {}):
            raise RequestError(
                f"unknown {hand} action {action!r}; valid: {self.action_ids(hand)}", code="unknown_action"
            )
        other = "right" if hand == "left" else "left"
        if other_action is not None and other_action not in self.db.actions.get(other, {}):
            raise RequestError(
                f"unknown {other} action {other_action!r}; valid: {self.action_ids(other)}", code="unknown_action"
            )
        if height_m is not None:
            self.limits.check_height(height_m)
        view = self._view(self.base_height_m if height_m is None else height_m)
        if locomotion is None:
            space = view.actions[(hand, action)].space
        else:
            if locomotion not in self.db.locomotion:
                raise RequestError(
                    f"unknown locomotion {locomotion!r}; valid: {self.locomotion_ids}", code="unknown_locomotion"
                )
            space = self._splice_hull(view, locomotion, hand, action, other_action)
        if space is None:
            raise RequestError(f"{hand} action {action!r} has too few distinct examples for a goal hull")
        return space

    # -- views per height ----------------------------------------------------------------------
    def _build_view(self, factor: float, db: MotionDatabase, base: _View | None, models: dict | None = None) -> _View:
        if base is not None:  # rotations are height-free: scale the base's lengths
            actions = {
                key: replace(
                    m,
                    stack=replace(m.stack, skeleton=db.skeleton, root_pos=m.stack.root_pos * factor),
                    effector=m.effector.scaled(factor),
                    space=None if m.space is None else m.space.scaled(factor),
                    path_m=m.path_m * factor,
                    peak_speed_mps=m.peak_speed_mps * factor,
                    effector_paths=m.effector_paths * factor,
                )
                for key, m in base.actions.items()
            }
            return _View(factor, db, actions, base.pairings)
        if models is None:
            models = {
                (hand, action_id): self._action_model(db, hand, action)
                for hand, per_hand in db.actions.items()
                for action_id, action in per_hand.items()
                if action.examples
            }
        actions = dict(models)
        pairings = {}
        for key, alignment in self.alignments.items():
            _, hand, action_id = key
            if (hand, action_id) not in actions:
                continue
            pairings[key] = Pairing(alignment)
        return _View(factor, db, actions, pairings)

    def _action_model(self, db: MotionDatabase, hand: str, action) -> ActionModel:
        effector = effector_for(db.skeleton, self.partition, hand, action.effector or DEFAULT_EFFECTOR)
        try:
            space = ActionSpace.from_action(action, self.partition, effector)
            medoid = int(np.argmin(np.linalg.norm(space.vertices - space.vertices.mean(axis=0), axis=1)))
        except DegenerateActionSpaceError:
            space, medoid = None, 0
        # the common timeline is the medoid's own: a gesture plays its capture unwarped, so the
        # tempo bounds hold against the captured tempo (the others are warped onto it)
        reference = action.examples[medoid]
        stack = time_normalize(
            action.examples,
            frame_count=reference.clip.num_frames,
            apex_fraction=reference.apex_frame / max(reference.clip.num_frames - 1, 1),
        )
        # the effector relative to the body, per example on the stack's common frames
        paths = self._effector_paths(stack, effector)  # (K, F, 3)
        windows = np.array([motion_window(p, stack.apex_frame, stack.fps) for p in paths])
        first, last = int(np.median(windows[:, 0])), int(np.median(windows[:, 1]))
        speed = np.linalg.norm(np.diff(paths, axis=1), axis=-1) * stack.fps
        moving = [
            float(np.sum(np.linalg.norm(np.diff(p[w0 : w1 + 1], axis=0), axis=-1)))
            for p, (w0, w1) in zip(paths, windows, strict=True)
        ]
        return ActionModel(
            kind=action.kind,
            stack=stack,
            effector=effector,
            space=space,
            medoid=medoid,
            path_m=float(np.mean(moving)),
            window=(first, max(last, stack.apex_frame)),
            peak_speed_mps=float(np.median(speed.max(axis=1))),
            effector_paths=paths,
            tempo_range=tempo_range(action.kind, action.tempo_range),
        )

    def _effector_paths(self, stack: ExampleStack, effector: Effector) -> np.ndarray:
        """(K, F, 3) each example's effector in its own character frame, on the stack's frames."""
        sk = stack.skeleton
        clip = Clip(sk, stack.root_pos.reshape(-1, 3), stack.local_rot.reshape(-1, sk.num_joints, 4), stack.fps)
        return self._body_points(clip, effector).reshape(stack.num_examples, stack.num_frames, 3)

    def _view(self, height_m: float) -> _View:
        # Heights resolve to 1 cm, so requests that differ by less than anyone can see share a view.
        # A view is cheap: the locomotion scaled, the base's stacks and hulls scaled (no rebuild).
        height = round(float(height_m), 2)
        factor = 1.0 if abs(height - self.base_height_m) < 5e-3 else height_scale(self.base_height_m, height)
        with self._lock:
            view = self._views.get(factor)
            if view is not None:
                self._views.move_to_end(factor)
                return view
        # only the locomotion is scaled: action stacks and hulls come from the base view, scaled
        view = self._build_view(factor, scale_locomotion(self.db, factor), self._views[1.0])
        view.own_hulls = height == DEFAULT_HEIGHT_M
        with self._lock:
            self._views[factor] = view
            while len(self._views) > _VIEW_CACHE:
                oldest = next(k for k in self._views if k != 1.0)
                del self._views[oldest]
        return view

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
        timing: dict[str, float] = {}
        req = self.validate(request)
        view = self._view(req.character.height_m)
        base = self._placement(view, req)
        tasks = {hand: req.task(hand) for hand in HANDS if req.task(hand) is not None}

        t0 = time.perf_counter()
        tempos = self._time_alignment(view, req.locomotion, tasks)
        plans = {hand: self._plan(view, base, req, hand, task, tempos[hand]) for hand, task in tasks.items()}
        timing["time_alignment"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        reaches, tracks = self._blending(view, base, req, plans)
        timing["blending"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        clip, transitions = self._layered_composition(base, tracks)
        timing["layered"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        clip, holds = self._contact(clip, plans, reaches)
        timing["contact"] = time.perf_counter() - t0
        report = self._report(req, clip, plans, reaches, transitions, holds)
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

        Frames before from_frame are previous's, bit for bit; from there the new splice plays,
        and the upper body's difference between the two at the switch decays by inertialization,
        so the motion and its velocity stay continuous (the root and lower body are the same
        locomotion in both).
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
        new_task = replace(task, target=None if target is None else parse_target(target), contact_time_s=None)
        new_req = replace(req, **{hand: new_task})
        fresh = self.splice(new_req)
        if fresh.clip.num_frames != frames:
            raise RequestError("previous result does not match the request (frame counts differ)")
        fps = fresh.clip.fps
        model = self._view(req.character.height_m).actions[(hand, new_task.action)]
        duration = self._update_transition_s(req, previous, fresh, from_frame, hand, model)
        moved = False
        # the arm may be on its way already: it needs the transition's time to turn toward the new
        # target, not a whole new reach; a contact sooner than that (the character has passed the
        # target) moves to the first moment the hand can be there
        earliest_s = min(from_frame / fps + duration, req.duration_s)
        if new_task.target is not None and fresh.report["hands"][hand]["contact_time_s"] < earliest_s - 1e-9:
            new_req = replace(req, **{hand: replace(new_task, contact_time_s=earliest_s)})
            fresh = self.splice(new_req)
            duration = self._update_transition_s(req, previous, fresh, from_frame, hand, model)
            moved = True
        upper = np.setdiff1d(np.arange(fresh.clip.skeleton.num_joints), np.asarray(self.partition.lower))
        prev_rot, new_rot = previous.clip.local_rot, fresh.clip.local_rot
        local_rot = new_rot.copy()
        local_rot[:from_frame] = prev_rot[:from_frame]
        if from_frame > 0 and self.modes.transitions == "crossfade":
            # the fixed cross-fade from the previous splice to the new one (DESIGN 9b's "before")
            ramp = smoothstep((np.arange(frames - from_frame) + 1) / max(round(duration * fps), 1))
            local_rot[from_frame:, upper] = ease_rotations(
                prev_rot[from_frame:, upper], new_rot[from_frame:, upper], ramp
            )
        elif from_frame > 0:
            lo = max(from_frame - 3, 0)
            local_rot[from_frame:, upper], _ = inertialize_rotations(
                prev_rot[lo:from_frame, upper], new_rot[from_frame:, upper], fps, duration
            )
        root_pos = fresh.clip.root_pos.copy()
        root_pos[:from_frame] = previous.clip.root_pos[:from_frame]
        clip = fresh.clip.with_(local_rot=local_rot, root_pos=root_pos)
        report = fresh.report
        self._measure_contacts(clip, report)
        report["resplice"] = {
            "from_frame": from_frame,
            "hand": hand,
            "transition_s": float(duration),
            "contact_moved": moved,
        }
        return SpliceResult(clip=clip, report=report, request=new_req)

    def _update_transition_s(
        self, req: SpliceRequest, previous: SpliceResult, fresh: SpliceResult, frame: int, hand: str, model: ActionModel
    ) -> float:
        """How long an update's switch from the previous splice to the fresh one takes."""
        if self.modes.transitions == "crossfade":
            return RESPLICE_CROSSFADE_S
        if frame == 0:
            return 0.0
        distance = self._effector_distance(previous.clip, fresh.clip, frame, model.effector)
        scale = fresh.report["hands"][hand]["time_scale"]
        pace = self._transition_pace(self._view(req.character.height_m), req.locomotion, hand, model, scale)
        return max(self._transition_s(distance, 0.0, pace), RESPLICE_TRANSITION_S)

    # -- placement -----------------------------------------------------------------------------
    def _placement(self, view: _View, request: SpliceRequest) -> Placement:
        """The locomotion looped to the duration and placed at the start, heading along its travel.

        Placed at the origin facing +Z once per (height, locomotion, duration); any other start is
        that placement moved rigidly, its character frames too (a game's characters start wherever
        they are: looping and the hips' headings were nine tenths of placing one). So a start's
        height is a floor: the character frames, the ones targets are aimed in, stand on it."""
        start = request.start
        key = (view.factor, request.locomotion, request.duration_s, start.position, start.heading_deg)
        with self._lock:
            placed = self._placed.get(key)
            if placed is not None:
                self._placed.move_to_end(key)
                return placed
        if start == _ORIGIN:
            placed = self._placed_at_origin(view, request.locomotion, request.duration_s)
        else:
            at_origin = self._placement(view, replace(request, start=_ORIGIN))
            yaw = np.radians(start.heading_deg)
            turn, position = quat.from_yaw(yaw), np.asarray(start.position, dtype=float)
            clip = transformed(at_origin.clip, yaw, np.zeros(3), position)
            headings = quat.mul(turn, at_origin.headings)
            origins = quat.rotate(turn, at_origin.origins) + position
            placed = Placement(clip, origins, headings, facings(clip, headings))
        with self._lock:
            self._placed[key] = placed
            while len(self._placed) > _PLACED_CACHE:
                self._placed.popitem(last=False)
        return placed

    def _placed_at_origin(self, view: _View, locomotion: str, duration_s: float) -> Placement:
        loco = view.db.locomotion[locomotion]
        src = loco.clip
        if loco.loopable:
            src = src.loop_to(duration_s, self.partition)
        elif src.duration_s + 1e-9 < duration_s:
            raise RequestError(
                f"locomotion {locomotion!r} lasts {src.duration_s:.2f} s and does not loop; "
                f"ask for at most that duration"
            )
        src = src.slice(0, int(np.floor(duration_s * src.fps + 1e-6)) + 1)
        # place by the locomotion's travel direction, not frame 0's hip heading: the hips twist
        # +-5 degrees or more in a gait cycle, which would send a walk off the requested line
        origin0 = src.root_pos[0] * np.array([1.0, 0.0, 1.0])
        clip = transformed(src, -self._reference_heading(view, locomotion), origin0, -origin0)
        origins, headings = character_frame(clip, self.partition)
        return Placement(clip, origins, headings, facings(clip, headings))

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

    # -- time alignment (Sec. 3.3) -------------------------------------------------------------
    def _swing(self, view: _View, locomotion: str, hand: str) -> tuple[float, float]:
        """(d_hand, t_hand): the locomotion's mean hand path and time per step."""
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

    def _time_alignment(self, view: _View, locomotion: str, tasks: dict[str, HandTask]) -> dict[str, Tempo]:
        """Each hand's time scale: its action at the locomotion's hand speed, within its kind's bounds.

        Per hand (default) each action follows the rule on its own; "linear" (the paper) gives the
        second hand the first's scale. The scale depends on (locomotion, action) only, not on the
        target, so schedules are known before any blending.
        """
        tempos: dict[str, Tempo] = {}
        for hand, task in tasks.items():
            model = view.actions[(hand, task.action)]
            d_hand, t_hand = self._swing(view, locomotion, hand)
            first, last = model.window
            duration = (last - first) / model.stack.fps
            alignment = velocity_time_scale(d_hand, t_hand, model.path_m, max(duration, 1e-3), model.tempo_range)
            rule = "velocity" if alignment.reason == "ok" else "captured"
            if self.modes.tempo == "linear" and tempos:
                leader = next(iter(tempos.values()))
                tempos[hand] = Tempo(leader.scale, leader.alignment, leader.range, "linear")
            else:
                tempos[hand] = Tempo(alignment.scale, alignment, model.tempo_range, rule)
        return tempos

    # -- splice on action (Sec. 4.2) -----------------------------------------------------------
    def _plan(
        self, view: _View, base: Placement, req: SpliceRequest, hand: str, task: HandTask, tempo: Tempo
    ) -> HandPlan:
        model = view.actions[(hand, task.action)]
        if task.target is not None and model.space is None:
            raise RequestError(
                f"{hand} action {task.action!r} has too few distinct examples for a goal hull, "
                f"so it takes no target; omit the target to play it as a gesture"
            )
        pairing = view.pairings[(req.locomotion, hand, task.action)]
        target = None if task.target is None else np.asarray(task.target, dtype=float)
        schedule = self._schedule(base, model, task, target, tempo)
        plan = HandPlan(req.locomotion, hand, task, model, pairing, target, tempo, schedule)
        if plan.schedule.rule == "passing":
            other = req.task("right" if hand == "left" else "left")
            shift = self._contact_shift_s(view, base, req.locomotion, plan, other.action if other else None)
            if shift:
                plan = replace(plan, schedule=self._schedule(base, model, task, target, tempo, shift))
        if target is not None and plan.schedule.contact_time_s > base.clip.duration_s + 1e-9:
            raise RequestError(
                f"the {hand} {task.action} reaches its target {plan.schedule.contact_time_s:.2f} s "
                f"into the motion, after its end at {base.clip.duration_s:.2f} s; ask for a longer duration_s"
            )
        return plan

    def _clip_window_s(self, model: ActionModel) -> tuple[float, float]:
        """The part of the action's clip the splice plays: its motion (inertialize) or all of it."""
        if self.modes.transitions == "crossfade":
            return 0.0, (model.stack.num_frames - 1) / model.stack.fps
        first, last = model.window
        return first / model.stack.fps, last / model.stack.fps

    def _schedule(
        self,
        base: Placement,
        model: ActionModel,
        task: HandTask,
        target: np.ndarray | None,
        tempo: Tempo,
        contact_shift_s: float = 0.0,
    ) -> ActionSchedule:
        """When the action runs: apex at the contact time, held around it (Sec. 4.2)."""
        start_s, end_s = self._clip_window_s(model)
        apex_s = model.stack.apex_frame / model.stack.fps
        hold = task.hold_s
        if hold is None:
            hold = 0.0 if target is None else self._default_hold_s(base, model.kind)
        if self.modes.transitions == "crossfade" and task.hold_s is None:
            hold = 0.0  # the paper's splice has no hold
        crossfade = self.modes.transitions == "crossfade"
        return schedule_action(
            base.clip.root_pos,
            base.fps,
            apex_offset_s=tempo.scale * (apex_s - start_s),
            duration_s=tempo.scale * (end_s - start_s),
            target=target,
            contact_time_s=task.contact_time_s,
            start_time_s=task.start_time_s,
            ease_in_s=self.ease_s if crossfade else 0.0,
            ease_out_s=self.ease_s if crossfade else 0.0,
            contact_shift_s=contact_shift_s,
            hold_s=hold,
            earliest_lead_s=self.ease_s if crossfade else EARLIEST_LEAD_S,
        )

    @staticmethod
    def _default_hold_s(base: Placement, kind: str) -> float:
        """A target's hold when the request names none: DEFAULT_HOLD_S standing, shorter as the body
        moves on, by HOLD_TRAVEL_M of its travel (a pinned hand's arm is dragged back by all the
        body travels; `contact.track_target`'s eased dwell around it keeps a walk's hand within
        2 cm of the target for 0.1 s or more)."""
        step = np.linalg.norm(np.diff(base.clip.root_pos[:, [0, 2]], axis=0), axis=1)
        speed = float(np.median(step)) * base.fps if len(step) else 0.0
        hold = DEFAULT_HOLD_S.get(kind, CONTACT_HOLD_S)
        return min(hold, HOLD_TRAVEL_M / speed) if speed > 0 else hold

    def _contact_shift_s(
        self, view: _View, base: Placement, locomotion: str, plan: HandPlan, other_action: str | None
    ) -> float:
        """Seconds to move a passing contact so the target lies inside the splice's hull."""
        frame = base.frame_at(plan.schedule.contact_time_s)
        lo = max(frame - CONTACT_SEARCH_FRAMES, 0)
        hi = min(frame + CONTACT_SEARCH_FRAMES + 1, base.clip.num_frames)
        hull = self._splice_hull(view, locomotion, plan.hand, plan.task.action, other_action)
        if hull is None:
            return 0.0
        local = to_character_frame(plan.target, base.origins[lo:hi], base.headings[lo:hi])
        depth = -np.max(local @ hull.facet_normals.T + hull.facet_offsets, axis=1)  # > 0 inside; ranks outside
        best = reachable_contact_frame(frame - lo, depth, CONTACT_SEARCH_FRAMES, CONTACT_MARGIN_M) + lo
        return (best - frame) / base.fps

    # -- the splice's hull (Sec. 4.1) ----------------------------------------------------------
    def _splice_hull(
        self, view: _View, locomotion: str, hand: str, action: str, other_action: str | None
    ) -> ActionSpace | None:
        """The hull a target is tested against: where the examples' effectors land on this body.

        Vertex k is where example k's effector lands at its apex in context (the locomotion's
        pelvis and trunk, the example's own trunk delta, the other hand's action), averaged over
        HULL_PHASES phases of the locomotion's cycle and OTHER_HAND_PHASES phases of the other
        hand's motion. The phase moves the shoulder by a few centimetres; the blend in the real
        context at contact and the hold's bounded IK absorb that. (Intersecting the phases' hulls
        instead empties the small hulls of real capture: CMU's four punches.) Cached.
        """
        key = (locomotion, hand, action, other_action)
        with self._lock:
            if key in view.hulls:
                view.hulls.move_to_end(key)
                return view.hulls[key]
        model = view.actions[(hand, action)]
        if model.space is None:
            return None
        if not view.own_hulls:  # another height: the base body's hull, scaled about the ground point
            base_hull = self._splice_hull(self._views[1.0], locomotion, hand, action, other_action)
            return self._keep_hull(view, key, None if base_hull is None else base_hull.scaled(view.factor))
        loco = view.db.locomotion[locomotion].clip
        phases = np.unique(np.linspace(0, loco.num_frames - 1, HULL_PHASES).round().astype(int))
        origins, headings = character_frame(loco, self.partition)
        facing = facings(loco, headings)
        layers: list[OtherLayer | None] = [None]
        other_hand = "right" if hand == "left" else "left"
        if other_action is not None:
            other = view.actions[(other_hand, other_action)]
            first, last = other.window
            frames = np.linspace(first, last, OTHER_HAND_PHASES).round().astype(int)
            rot = blend_clip(other.stack, self._gesture_weights(other)).clip.local_rot
            layers = [
                OtherLayer(
                    trunk_deviation(rot[f, self._trunk], rot[0, self._trunk]),
                    pelvis_turn(rot[f, 0], rot[0, 0]),
                    1.0,
                )
                for f in frames
            ]
        pairing = view.pairings[(locomotion, hand, action)]
        vertices = np.mean(
            [
                self._context_vertices(
                    model, self._context(loco, origins[f], headings[f], facing[f], f, hand, pairing, layer)
                )
                for f in phases
                for layer in layers
            ],
            axis=0,
        )
        try:
            space = ActionSpace(hand, vertices, model.space.sources)
        except DegenerateActionSpaceError:
            space = None
        return self._keep_hull(view, key, space)

    def _keep_hull(self, view: _View, key: tuple, space: ActionSpace | None) -> ActionSpace | None:
        with self._lock:
            view.hulls[key] = space
            while len(view.hulls) > _HULL_CACHE:
                view.hulls.popitem(last=False)
        return space

    @staticmethod
    def _gesture_weights(model: ActionModel) -> np.ndarray:
        w = np.zeros(model.stack.num_examples)
        w[model.medoid] = 1.0
        return w

    # -- blending in context (Secs. 3.5, 4.1, 4.3) ---------------------------------------------
    def _blending(
        self, view: _View, base: Placement, req: SpliceRequest, plans: dict[str, HandPlan]
    ) -> tuple[dict[str, Reach], dict[str, ActionTrack]]:
        """Each hand's blend: gestures first (their example), then each target hand in the context it
        really has at contact (locomotion pelvis, layered trunk with the other hand's layer). With two
        targets the first is solved again once the second's layer is known, if it acts then."""
        reaches: dict[str, Reach] = {}
        tracks: dict[str, ActionTrack] = {}
        order = sorted(plans, key=lambda h: plans[h].target is not None)
        targeted = [h for h in order if plans[h].target is not None]
        first = second = None
        if len(targeted) == 2:
            first, second = targeted
            # the second acting at the first's contact: the first is solved again in the second's
            # layer, so its first solve only needs its layer at the second's contact (one frame)
            if not self._activity(base, plans[second])[base.frame_at(plans[first].schedule.contact_time_s)] > 0:
                first = second = None
        for hand in order:
            other = "right" if hand == "left" else "left"
            if hand == second:
                layer = self._layer_at(
                    base, plans[first], reaches[first], base.frame_at(plans[hand].schedule.contact_time_s)
                )
            else:
                layer = self._layer(tracks.get(other), base.frame_at(plans[hand].schedule.contact_time_s))
            reaches[hand] = self._reach(view, base, req, plans[hand], layer, final=hand != first)
            if hand != first:
                tracks[hand] = self._action_track(view, base, plans[hand], reaches[hand])
        if first is not None:
            layer = self._layer(tracks[second], base.frame_at(plans[first].schedule.contact_time_s))
            reaches[first] = self._reach(view, base, req, plans[first], layer)
            tracks[first] = self._action_track(view, base, plans[first], reaches[first])
        return reaches, {h: tracks[h] for h in order}

    @staticmethod
    def _layer(track: ActionTrack | None, frame: int) -> OtherLayer | None:
        """What an action's track does to the body at one frame (for the other hand's blend)."""
        if track is None:
            return None
        return OtherLayer(track.trunk_delta[frame], track.pelvis_delta[frame], float(track.active[frame]), track.hand)

    def _reach(
        self, view: _View, base: Placement, req: SpliceRequest, plan: HandPlan, layer: OtherLayer | None, final=True
    ) -> Reach:
        """final=False: only the weights are used (solved again later): no hull centroid."""
        model = plan.model
        if plan.target is None:
            return Reach(self._gesture_weights(model), None, None, True, 0.0, None)
        frame = base.frame_at(plan.schedule.contact_time_s)
        origin, heading = base.origins[frame], base.headings[frame]
        context = self._context(base.clip, origin, heading, base.facings[frame], frame, plan.hand, plan.pairing, layer)
        other_action = None if layer is None else req.task(layer.hand).action
        hull = self._splice_hull(view, req.locomotion, plan.hand, plan.task.action, other_action)
        # without a splice hull the context's own hull stands in (the examples' effectors here)
        vertices = None if hull is not None else self._context_vertices(model, context)
        centroid = None
        if final:  # the centre of the hull the target is tested against: inside it, so never clamped
            centroid = quat.rotate(heading, (hull.vertices if vertices is None else vertices).mean(axis=0)) + origin
        local = to_character_frame(plan.target, origin, heading)
        aimed_local, distance = self._aim(plan.hand, hull, local, vertices)
        aimed = quat.rotate(heading, aimed_local) + origin
        if distance > 0 and req.on_unreachable == "error":
            raise UnreachableTargetError(plan.hand, plan.target, aimed, distance)
        evaluator = make_apex_evaluator(model.stack, self.partition, plan.hand, context, model.effector)
        # IPB on the examples' own hull (its Delaunay is built and warmed once): the solver's query
        # shift absorbs the context's offset; re-tetrahedralising per request costs 3x for nothing
        result = solve_blend(
            model.space, evaluator, aimed_local, method=self.modes.blend, max_iterations=BLEND_MAX_ITERATIONS
        )
        return Reach(result.weights, result, aimed, distance == 0, distance, centroid)

    @staticmethod
    def _aim(
        hand: str, hull: ActionSpace | None, local: np.ndarray, vertices: np.ndarray | None
    ) -> tuple[np.ndarray, float]:
        """(point to aim at, distance the target lies outside): the target, or the nearest point of
        the splice's hull pulled a little inside it (on the surface a blend has no room to spare)."""
        if hull is None:  # no hull holds at every phase: this context's own
            try:
                hull = ActionSpace(hand, vertices)
            except DegenerateActionSpaceError:
                return local, 0.0
        if hull.contains(local):
            return local, 0.0
        nearest, distance = hull.nearest_reachable(local)
        inward = hull.vertices.mean(axis=0) - nearest
        gap = float(np.linalg.norm(inward))
        if gap > 1e-12:
            nearest = nearest + inward * (min(CLAMP_INSET_M, 0.25 * gap) / gap)
        return nearest, max(distance, 1e-9)

    def _context(
        self,
        clip: Clip,
        origin: np.ndarray,
        heading: np.ndarray,
        facing: np.ndarray,
        frame: int,
        hand: str,
        pairing: Pairing,
        other: OtherLayer | None,
    ) -> BlendContext:
        """The body a hand's blend is attached to at one frame, in that frame's character frame:
        the locomotion's pelvis and trunk, the blend's own trunk delta and pelvis turn, the other
        hand's layer (eq. 1), and the arm's attachment."""
        inv_heading = quat.conj(heading)
        root_pos = quat.rotate(inv_heading, clip.root_pos[frame] - origin)
        root_rot = quat.mul(inv_heading, clip.local_rot[frame, 0])
        loco_trunk = clip.local_rot[frame, self._trunk]
        trunk, base = self._trunk, self._base_joint
        upper_arm = int(self.partition.shoulder(hand))
        additive = self.modes.trunk == "additive"
        qr = pairing.alignment.qr
        skeleton = clip.skeleton
        clavicle = int(skeleton.parents[upper_arm])
        facing_here = quat.mul(inv_heading, facing)  # the body's facing in this frame's character frame
        hips = hip_joints(self.partition, skeleton.parents)
        arm_turn = self._arm_turn(pairing)
        weights = self.trunk_weights
        base_slot = int(np.nonzero(trunk == base)[0][0])
        activity = 0.0 if other is None else float(other.activity)
        # the other hand's layer at this frame, and eq. 1's weights of both layers here (the
        # activities are fixed for every candidate blend): worked out once, not per candidate
        their_trunk = np.zeros((len(trunk), 3)) if other is None else other.trunk_delta * activity
        their_turn = np.zeros(3) if other is None else other.pelvis_turn * activity
        gates = layer_weights(weights, 1.0, activity) if hand == "left" else layer_weights(weights, activity, 1.0)

        def layered(own: np.ndarray, theirs: np.ndarray, slot=slice(None)) -> np.ndarray:
            """Eq. 1 of this hand's deviations `own` (n, T, 3) and the other's (T, 3) (as
            `layer_deviations` with these activities); slot picks trunk joints of the weights."""
            if gates is None:  # "influence": weights from the deviations themselves, per element (no slot)
                theirs = np.broadcast_to(theirs, own.shape)
                pair = (own, theirs) if hand == "left" else (theirs, own)
                return layer_deviations(*pair, weights)
            w_left, w_right = gates[0][slot], gates[1][slot]
            if hand == "left":
                return w_left * own + w_right * theirs
            return w_left * theirs + w_right * own

        def pose(apex: np.ndarray, reference: np.ndarray) -> np.ndarray:
            out = np.array(apex, dtype=float, copy=True)
            lead = out.shape[:-2]
            n = int(np.prod(lead)) if lead else 1
            if additive:
                own = trunk_deviation(out[..., trunk, :], reference[..., trunk, :]).reshape(n, len(trunk), 3)
            else:  # the paper: the action's own trunk, aligned, as this hand's layer
                own_rot = out[..., trunk, :].reshape(n, len(trunk), 4).copy()
                own_rot[:, base_slot] = quat.mul(qr, own_rot[:, base_slot])
                own = trunk_deviation(own_rot, loco_trunk)
            trunk_rot = from_deviation(loco_trunk, layered(own, their_trunk))
            if additive:
                turn = pelvis_turn(out[..., 0, :].reshape(n, 4), reference[..., 0, :].reshape(n, 4))
                both = layered(turn[:, None], their_turn, slice(base_slot, base_slot + 1))[:, 0]
                # the pelvis and the (identity) heading broadcast against the n poses
                trunk_rot[:, base_slot] = carry_pelvis_turn(root_rot, quat.IDENTITY, both, trunk_rot[:, base_slot])
            out[..., trunk, :] = trunk_rot.reshape(*lead, len(trunk), 4)
            if additive:  # the arm attached so it points as in its capture (as `_compose` does)
                flat = out.reshape(n, skeleton.num_joints, 4)
                spliced = flat.copy()
                spliced[:, 0] = root_rot
                # one FK for the three poses (spliced, source apex, source rest): poses are independent
                poses = np.concatenate(
                    [spliced, apex.reshape(n, skeleton.num_joints, 4), reference.reshape(n, skeleton.num_joints, 4)]
                )
                pos, rot = chain_transforms(
                    skeleton.parents, np.zeros((3 * n, 3)), poses, skeleton.offsets, [clavicle, *hips]
                )
                spliced_clavicle = quat.mul(quat.conj(facing_here), rot[:n, 0])
                source_world = rot[n : 2 * n, 0]
                rest = quat.from_yaw(heading_from_hips(pos[2 * n :, 1], pos[2 * n :, 2]))
                source_clavicle = quat.mul(arm_turn, quat.mul(quat.conj(rest), source_world))
                flat[:, upper_arm] = quat.mul(arm_attachment(spliced_clavicle, source_clavicle), flat[:, upper_arm])
                out = flat.reshape(out.shape)
            return out

        return BlendContext(root_pos, root_rot, pose)

    def _context_vertices(self, model: ActionModel, context: BlendContext) -> np.ndarray:
        """(K, 3) where each example's effector lands at its apex in the context (vectorised FK)."""
        stack = model.stack
        apex = stack.local_rot[:, stack.apex_frame]
        rot = apex.copy() if context.pose is None else context.pose(apex, stack.local_rot[:, 0])
        rot[:, 0] = context.root_rot
        return effector_points(rot, context.root_pos, stack.skeleton, model.effector)

    # -- each action on the output timeline (Sec. 3.2 alignment) ------------------------------
    def _action_track(self, view: _View, base: Placement, plan: HandPlan, reach: Reach) -> ActionTrack:
        model = plan.model
        joints = np.concatenate([[0], self._trunk, np.asarray(self.partition.arm(plan.hand), dtype=np.int64)])
        blended = blend_clip(model.stack, reach.weights, joints=joints).clip
        times = base.clip.times_s
        clip_start, clip_end = self._clip_window_s(model)
        local_times = action_clip_times(times, plan.schedule, plan.tempo.scale, clip_start, clip_end)
        # the track is read at the blended joints and the acting clavicle's chain only
        clavicle = int(self.db.skeleton.parents[int(self.partition.shoulder(plan.hand))])
        sampled = blended.sample(local_times, np.union1d(joints, model.stack.skeleton.chain(clavicle)))
        rot = sampled.local_rot
        sched = plan.schedule
        active = self._activity(base, plan)
        pelvis_delta = np.zeros((len(times), 3))
        source_clavicle = np.broadcast_to(quat.IDENTITY, (len(times), 4))
        if self.modes.trunk == "additive":
            trunk_delta = trunk_deviation(rot[:, self._trunk], blended.local_rot[0, self._trunk])
            pelvis_delta = pelvis_turn(rot[:, 0], blended.local_rot[0, 0])
            world = sampled.joint_transforms([clavicle])[1][:, 0]
            _, rest = character_frame(blended.slice(0, 1), self.partition)  # where the actor faced at rest
            source_clavicle = quat.mul(self._arm_turn(plan.pairing), quat.mul(quat.conj(rest[0]), world))
        else:  # the paper: the action's own trunk, aligned, replaces the locomotion's (eased by `active`)
            rot = apply_alignment(rot, plan.pairing.alignment, self._base_joint)
            trunk_delta = trunk_deviation(rot[:, self._trunk], base.clip.local_rot[:, self._trunk])
        pace = self._transition_pace(view, plan.locomotion, plan.hand, model, plan.tempo.scale)
        return ActionTrack(
            plan.hand,
            rot,
            trunk_delta,
            pelvis_delta,
            source_clavicle,
            active,
            pace,
            model.effector,
            sched.apex_offset_s,
            max(
                self._played_peak_mps(model, reach.weights, plan.tempo.scale),
                self._swing_speed(view, plan.locomotion, plan.hand, model),
            ),
        )

    def _activity(self, base: Placement, plan: HandPlan) -> np.ndarray:
        """(F,) an action's weight on the output timeline: 1 inside it (crossfade: its ease weights)."""
        times, sched = base.clip.times_s, plan.schedule
        if self.modes.transitions == "crossfade":
            return ease_weights(times, sched)
        return ((times >= sched.start_time_s - 1e-9) & (times <= sched.end_time_s + 1e-9)).astype(float)

    def _layer_at(self, base: Placement, plan: HandPlan, reach: Reach, frame: int) -> OtherLayer:
        """`_layer(_action_track(...), frame)` without the track: the blend at the two stack frames
        around that frame's clip time (and its rest frame) only; the same numbers bit for bit (the
        deviations below do not see a quaternion's sign, the one thing the whole track adds)."""
        model = plan.model
        stack = model.stack
        arm = np.asarray(self.partition.arm(plan.hand), dtype=np.int64)
        joints = np.concatenate([[0], self._trunk, arm])
        clip_start, clip_end = self._clip_window_s(model)
        times = base.clip.times_s
        local = action_clip_times(times, plan.schedule, plan.tempo.scale, clip_start, clip_end)[frame : frame + 1]
        i0, i1, a = sample_indices(local, stack.fps, stack.num_frames)
        rest, before, after = blend_frames(stack, reach.weights, np.r_[0, i0, i1], joints)
        rot = quat.slerp(before[None], after[None], a[:, None])[0]  # (n, 4) as Clip.sample's
        trunk = slice(1, 1 + len(self._trunk))
        active = float(self._activity(base, plan)[frame])
        if self.modes.trunk == "additive":
            trunk_delta = trunk_deviation(rot[None, trunk], rest[trunk])[0]
            turn = pelvis_turn(rot[None, 0], rest[0])[0]
        else:
            aligned = rot.copy()
            slot = 1 + int(np.nonzero(self._trunk == self._base_joint)[0][0])  # the base joint in `joints`
            aligned[slot] = quat.mul(plan.pairing.alignment.qr, rot[slot])  # apply_alignment's
            trunk_delta = trunk_deviation(aligned[None, trunk], base.clip.local_rot[frame : frame + 1, self._trunk])[0]
            turn = np.zeros(3)
        return OtherLayer(trunk_delta, turn, active, plan.hand)

    def _arm_turn(self, pairing: Pairing) -> np.ndarray:
        """The rotation an acting arm's direction gets on top of its capture (additive trunk).

        "heading": none. The arm is attached in the body's facing frame (`arm_attachment`): the
        action's relative to where its actor faced at rest, the splice's relative to where the body
        travels, which aligns the action's heading to the locomotion's already; the torso fit's
        yaw would turn it further by the gait's habitual chest twist (10 degrees on CMU's run).
        "horn": the paper's full rotation qr (with its pitch: a standing punch on a lean tilts).
        """
        return pairing.alignment.qr if self.modes.alignment == "horn" else quat.IDENTITY

    def _transition_pace(self, view: _View, locomotion: str, hand: str, model: ActionModel, scale: float) -> float:
        """How fast an arm travels into and out of an action: the gait's own arm swing, but never
        faster than the action's peak (nor slower than TRANSITION_FLOOR_MPS standing still)."""
        swing = max(self._swing_speed(view, locomotion, hand, model), TRANSITION_FLOOR_MPS)
        return min(model.peak_speed_mps / scale, swing)

    @staticmethod
    def _played_peak_mps(model: ActionModel, weights: np.ndarray, scale: float) -> float:
        """The effector's peak speed in the action as played: its examples' paths (body frame) as
        blended, at its tempo."""
        path = np.tensordot(weights, model.effector_paths, axes=1)  # (F, 3)
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).max() * model.stack.fps / scale)

    def _swing_speed(self, view: _View, locomotion: str, hand: str, model: ActionModel) -> float:
        """The gait's arm swing's peak: the effector's largest speed in the body's frame (m/s)."""
        key = (locomotion, hand, model.effector.kind)
        if key not in view.swing_speed:
            clip = view.db.locomotion[locomotion].clip
            path = self._body_points(clip, model.effector)
            view.swing_speed[key] = float(np.max(np.linalg.norm(np.diff(path, axis=0), axis=1)) * clip.fps)
        return view.swing_speed[key]

    def _body_points(self, clip: Clip, effector: Effector) -> np.ndarray:
        """(F, 3) the effector in each frame's character frame (the body's own frame)."""
        pos, rot = clip.global_transforms()
        origin, heading = character_frame(clip, self.partition, positions=pos)
        return to_character_frame(effector.positions(pos, rot), origin, heading)

    @staticmethod
    def _effector_distance(a: Clip, b: Clip, frame: int, effector: Effector) -> float:
        return float(
            np.linalg.norm(
                effector.of_clip(a.slice(frame, frame + 1))[0] - effector.of_clip(b.slice(frame, frame + 1))[0]
            )
        )

    @staticmethod
    def _transition_s(distance_m: float, speed_gap_mps: float, pace_mps: float) -> float:
        """A transition whose length follows the distance to travel at the given pace.

        The quintic offset's peak rate is about 1.875 x0 / t1, so t1 = 1.875 d / pace keeps the
        effector's own speed in the transition at the pace (`_transition_pace`). A velocity gap
        (an arm at rest joining a swinging one) needs time too, or the offset's decay overshoots:
        TRANSITION_GAP_S per pace of gap.
        """
        wanted = max(1.875 * distance_m, TRANSITION_GAP_S * speed_gap_mps) / max(pace_mps, 1e-6)
        return float(np.clip(wanted, TRANSITION_MIN_S, TRANSITION_MAX_S))

    # -- layered composition (Sec. 3.4) and transitions ---------------------------------------
    def _layered_composition(
        self, base: Placement, tracks: dict[str, ActionTrack]
    ) -> tuple[Clip, dict[str, Transition]]:
        """The trunk by eq. 1 from both layers, the arms from their actions, root and legs the
        locomotion's; then each arm's entry and exit by inertialization (transitions="inertialize").

        Entry: the arm travels from its swing to where the action's motion starts, over a time that
        follows the distance at the track's pace; half of it happens before the motion starts (the
        action's first pose held), the rest overlaps the action's own gentle start. Exit likewise.
        """
        loco = base.clip
        if not tracks:
            return loco, {}
        actives = {hand: track.active for hand, track in tracks.items()}
        edges = {}  # hand -> its first and last active frame
        for hand, track in tracks.items():
            inside = np.nonzero(track.active > 0)[0]
            if len(inside):
                edges[hand] = (int(inside[0]), int(inside[-1]))
        if self.modes.transitions == "crossfade" or not edges:  # nothing to inertialize
            return loco.with_(local_rot=self._compose(base, tracks, actives)), {}
        # the gaps below read the composed arm at each edge and the frame before it, so those
        # frames are composed alone (composition works frame by frame); the whole clip is
        # composed once, below, with the entries' lead-ins
        gap_frames = np.array(sorted({f for edge in edges.values() for e in edge for f in self._gap_frames(loco, e)}))
        at_gaps = dict(zip(gap_frames.tolist(), self._compose_at(base, tracks, actives, gap_frames), strict=True))
        transitions: dict[str, Transition] = {}
        arms = {hand: np.asarray(self.partition.arm(hand), dtype=np.int64) for hand in edges}
        gaps = self._arm_gaps(
            loco, at_gaps, [(edge, arms[hand], tracks[hand].effector) for hand in edges for edge in edges[hand]]
        )
        for slot, (hand, (enter, exit_)) in enumerate(edges.items()):
            track = tracks[hand]
            enter_gap, exit_gap = gaps[2 * slot], gaps[2 * slot + 1]
            # an entry overlaps the action's own start, which takes up the velocity gap: distance only
            enter_s = self._transition_s(enter_gap[0], 0.0, track.pace_mps)
            # the offset is gone by the time the hand arrives: half the entry runs before the motion
            enter_s = max(min(enter_s, 2.0 * track.reach_s), TRANSITION_MIN_S)
            exit_s = self._transition_s(*exit_gap, track.pace_mps)
            prep = min(round(0.5 * enter_s * loco.fps), enter)
            transitions[hand] = Transition(enter - prep, exit_, enter_s, exit_s)
        raw = self._compose(base, tracks, self._held_actives(tracks, edges, transitions))
        out = self._inertialized(raw, transitions, loco.fps)
        # a transition whose hand whips (faster than both motions it joins, measured from the
        # frames) moves its start or runs longer; the frames it holds anew are composed at once
        # (a later candidate search sees them), and the transitions applied again. Measured once
        # more: a retimed hand no faster than the nominal one, or the nominal splice stands.
        nominal, measured = dict(transitions), {}
        for hand, t in nominal.items():
            track = tracks[hand]
            peaks = self._switch_peaks_in(base, out, track.effector, self._switches(t))
            measured[hand] = max(peaks)
            for kind, peak in zip(("enter", "exit"), peaks, strict=True):
                if peak > RETIME_OVER * track.joined_peak_mps:
                    retimed = self._retimed(base, tracks, edges, transitions, raw, hand, kind, peak)
                    frames = self._newly_held(transitions[hand], retimed)
                    transitions[hand] = retimed
                    if len(frames):
                        actives = self._held_actives(tracks, edges, transitions)
                        raw[frames] = self._compose_at(base, tracks, actives, frames)
        if transitions != nominal:
            retimed_out = self._inertialized(raw, transitions, loco.fps)
            after = {
                h: max(self._switch_peaks_in(base, retimed_out, tracks[h].effector, self._switches(t)))
                for h, t in transitions.items()
                if t != nominal[h]
            }
            if any(peak > measured[h] for h, peak in after.items()):  # all or nothing: holds move the trunk
                transitions = nominal
            else:
                out = retimed_out
                for h, peak in after.items():
                    peaks = (measured[h], peak, tracks[h].joined_peak_mps)
                    transitions[h] = replace(
                        transitions[h], retime=Retime.between(nominal[h], transitions[h], loco.fps, peaks)
                    )
        return loco.with_(local_rot=out), transitions

    @staticmethod
    def _switches(t: Transition) -> list[tuple[int, float]]:
        """(first frame, length s) of the entry and of the exit."""
        return [(t.enter_frame, t.enter_s), (t.exit_frame + 1, t.exit_s)]

    @staticmethod
    def _newly_held(old: Transition, new: Transition) -> np.ndarray:
        """The frames `new` holds an action's first or last pose on that `old` did not."""
        return np.r_[np.arange(new.enter_frame, old.enter_frame), np.arange(old.exit_frame + 1, new.exit_frame + 1)]

    @staticmethod
    def _held_actives(
        tracks: dict[str, ActionTrack], edges: dict[str, tuple[int, int]], transitions: dict[str, Transition]
    ) -> dict[str, np.ndarray]:
        """Each action's weight, its first pose held from its entry's start to its motion's and its
        last pose from its end to its exit's start."""
        actives = {hand: track.active for hand, track in tracks.items()}
        for hand, t in transitions.items():
            actives[hand] = tracks[hand].active.copy()
            actives[hand][t.enter_frame : edges[hand][0]] = 1.0
            actives[hand][edges[hand][1] + 1 : t.exit_frame + 1] = 1.0
        return actives

    def _inertialized(self, raw: np.ndarray, transitions: dict[str, Transition], fps: float) -> np.ndarray:
        """(F, J, 4) the composition `raw` (at `fps`) with each arm's entry and exit inertialized."""
        out = raw.copy()
        events = []
        for hand, t in transitions.items():
            arm = np.asarray(self.partition.arm(hand), dtype=np.int64)
            joints = np.concatenate([self._trunk, arm])
            for frame, arm_s in ((t.enter_frame, t.enter_s), (t.exit_frame + 1, t.exit_s)):
                # the trunk only steps by what the action adds at its edges: it settles quickly, so
                # the other hand's contact is not left on a drifting trunk
                durations = np.r_[np.full(len(self._trunk), min(TRUNK_TRANSITION_S, arm_s)), np.full(len(arm), arm_s)]
                events.append((frame, joints, durations))
        for frame, joints, durations in sorted(events, key=lambda e: e[0]):
            if 0 < frame < len(raw):
                lo = max(frame - 3, 0)
                out[frame:, joints], _ = inertialize_rotations(
                    out[lo:frame, joints], raw[frame:, joints], fps, durations
                )
        return out

    def _placed_body_points(
        self, base: Placement, rotations: np.ndarray, frames: np.ndarray, effector: Effector
    ) -> np.ndarray:
        """(..., 3) the effector in the body's frame for poses (..., J, 4) at clip frames (...) of
        the placed locomotion (its root, legs and character frames)."""
        loco = base.clip
        lt = loco.local_translation
        clip = loco.with_(
            root_pos=loco.root_pos[frames].reshape(-1, 3),
            local_rot=rotations.reshape(-1, *rotations.shape[-2:]),
            local_translation=None if lt is None else lt[frames].reshape(-1, *lt.shape[1:]),
        )
        points = effector.of_clip(clip).reshape(*frames.shape, 3)
        return to_character_frame(points, base.origins[frames], base.headings[frames])

    def _switch_peaks_in(
        self, base: Placement, rotations: np.ndarray, effector: Effector, switches: list[tuple[int, float]]
    ) -> list[float]:
        """The effector's peak speed in the body's frame through each switch (start frame,
        length s) of the composed `rotations` (F, J, 4), from the frame before it: one FK."""
        fps, count = base.fps, base.clip.num_frames
        spans = [
            np.arange(max(start - 1, 0), min(start + int(np.ceil(length * fps)) + 1, count))
            for start, length in switches
        ]
        frames = np.concatenate(spans)
        points = np.split(
            self._placed_body_points(base, rotations[frames], frames, effector), np.cumsum([len(f) for f in spans])[:-1]
        )
        return [float(np.linalg.norm(np.diff(p, axis=0), axis=1).max() * fps) if len(p) > 1 else 0.0 for p in points]

    def _retimed(
        self,
        base: Placement,
        tracks: dict[str, ActionTrack],
        edges: dict[str, tuple[int, int]],
        transitions: dict[str, Transition],
        raw: np.ndarray,
        hand: str,
        kind: str,
        peak_mps: float,
    ) -> Transition:
        """A hand's transition (`kind` "enter" or "exit", whose hand peaks at `peak_mps` in the
        composed frames) retimed so its hand is no faster than the two motions it joins, if one of
        the candidates is, else the one with the slowest hand.

        Where the arm swings away from the pose it joins at the switch (a run's swing), the
        inertialized offset first carries the swing on and then brings the hand back at twice its
        speed; an exit from rest into a fast swing likewise overshoots to catch it. The entry may
        start up to RETIME_S earlier (the action's first pose held longer), the exit as much later
        (its last pose held), where the swing heads toward the pose, and/or it may last longer
        (RETIME_STRETCH, at most TRANSITION_MAX_S unless planned longer). The candidate that adds
        the least time wins, each measured by
        inertializing its arm and following its hand in the body's frame, and scaled by what the
        nominal one measured over what it simulated (what the trunk's step adds); `raw` is the
        composition `transitions` hold their poses in.
        """
        loco, track, t = base.clip, tracks[hand], transitions[hand]
        fps = loco.fps
        shift = round(RETIME_S * fps)
        if kind == "enter":  # latest first (ties go to it)
            nominal, length = t.enter_frame, t.enter_s
            starts = np.arange(nominal, max(nominal - shift, 3) - 1, -2)
        else:  # earliest first
            nominal, length = t.exit_frame + 1, t.exit_s
            starts = np.arange(nominal, min(nominal + shift, loco.num_frames - 1) + 1, 2)
        if len(starts) == 0 or starts.min() < 3:  # the offset's rates need three frames before
            return t
        if kind == "enter":
            widest = replace(t, enter_frame=int(starts.min()))
        else:
            widest = replace(t, exit_frame=int(starts.max()) - 1)
        # the composition with the longest hold any candidate has: the action's side of the switch
        held = raw.copy()
        frames = self._newly_held(t, widest)
        held[frames] = self._compose_at(
            base, tracks, self._held_actives(tracks, edges, transitions | {hand: widest}), frames
        )
        old, new = (raw, held) if kind == "enter" else (held, raw)
        arm = np.asarray(self.partition.arm(hand), dtype=np.int64)
        lengths = np.unique(np.minimum(length * np.asarray(RETIME_STRETCH), max(TRANSITION_MAX_S, length)))
        if kind == "enter":  # the offset is gone by the time the hand arrives, as the nominal entry's is
            arrival = max(edges[hand][0] + track.reach_s * fps, nominal + length * fps)
            allowed = starts[:, None] + lengths[None] * fps <= arrival
        else:
            allowed = np.ones((len(starts), len(lengths)), dtype=bool)
        added = np.abs(starts - nominal)[:, None] / fps + (lengths - length)[None]
        # moving the start costs least: every start at the nominal length first; if none fits,
        # the longer ones from every third start (6 frames apart)
        peaks, calibration = np.full(allowed.shape, np.inf), 1.0
        for rows, columns in ((slice(None), slice(0, 1)), (slice(None, None, 3), slice(1, None))):
            simulated = self._switch_peaks(base, old, new, track.effector, arm, starts[rows], lengths[columns])
            if columns.start == 0:  # starts[0], lengths[0] is the nominal switch, measured at peak_mps
                calibration = peak_mps / max(float(simulated[0, 0]), 1e-9)
            peaks[rows, columns] = simulated * calibration
            fits = allowed & (peaks <= track.joined_peak_mps)
            if fits.any() or len(lengths) == 1:
                break
        cost = np.where(fits, added, np.inf) if fits.any() else np.where(allowed, peaks, np.inf)
        best = np.unravel_index(int(np.argmin(cost)), cost.shape)
        if not np.isfinite(cost[best]):
            return t
        start, length = int(starts[best[0]]), float(lengths[best[1]])
        if kind == "enter":
            return replace(t, enter_frame=start, enter_s=length)
        return replace(t, exit_frame=start - 1, exit_s=length)

    def _switch_peaks(
        self,
        base: Placement,
        old: np.ndarray,
        new: np.ndarray,
        effector: Effector,
        arm: np.ndarray,
        starts: np.ndarray,
        lengths: np.ndarray,
    ) -> np.ndarray:
        """(C, M) the effector's peak speed in the body's frame through a switch of the arm's joints
        from the composition `old` to `new` (F, J, 4) at each of `starts` (frames) lasting each of
        `lengths` (s), inertialized as `_inertialized` does (the trunk's own, smaller step left
        out). One inertialization and one FK for all candidates."""
        fps = base.fps
        span = int(np.ceil(lengths.max() * fps)) + 1
        at = np.minimum(starts[:, None] + np.arange(span), len(new) - 1)  # (C, L) clip frames
        count, steps, joints = len(starts), len(lengths), len(arm)
        # every (start, length, joint) is one column of a single inertialization (it works per joint)
        shape = (count, steps, joints, 4)
        prev = old[starts[:, None] + np.arange(-3, 0)][:, :, arm]  # (C, 3, n, 4) the three frames before
        prev = np.broadcast_to(prev.transpose(1, 0, 2, 3)[:, :, None], (3, *shape)).reshape(3, -1, 4)
        target = new[at][:, :, arm].transpose(1, 0, 2, 3)[:, :, None]  # (L, C, 1, n, 4)
        target = np.broadcast_to(target, (span, *shape)).reshape(span, -1, 4)
        durations = np.broadcast_to(lengths[None, :, None], shape[:-1]).reshape(-1)
        arm_rot = inertialize_rotations(prev, target, fps, durations)[0].reshape(span, *shape)
        poses = np.repeat(new[at][:, None], steps, axis=1)  # (C, M, L, J, 4)
        poses[:, :, :, arm] = arm_rot.transpose(1, 2, 0, 3, 4)
        where = np.repeat(at[:, None], steps, axis=1)
        points = self._placed_body_points(base, poses, where, effector)  # (C, M, L, 3)
        speed = np.linalg.norm(np.diff(points, axis=2), axis=-1) * fps  # (C, M, L - 1)
        step = np.arange(1, span)
        # the switch's own frames, inside the clip
        inside = (step <= np.ceil(lengths * fps)[:, None])[None] & (starts[:, None] + step < len(new))[:, None]
        return np.max(np.where(inside, speed, 0.0), axis=-1)

    def _compose(self, base: Placement, tracks: dict[str, ActionTrack], actives: dict[str, np.ndarray]) -> np.ndarray:
        """(F, J, 4) the spliced local rotations, each action in where its `actives` weight is on."""
        loco = base.clip
        raw = loco.local_rot.copy()
        additive = self.modes.trunk == "additive"
        # additive: each action's delta from its own neutral; replace (the paper): each layer's
        # deviation from the locomotion's trunk. Either way eq. 1 weighs them per DOF.
        deltas = {h: (tracks[h].trunk_delta if h in tracks else None) for h in HANDS}
        active = {h: actives.get(h) for h in HANDS}
        raw[:, self._trunk] = additive_trunk(
            loco.local_rot[:, self._trunk], deltas["left"], deltas["right"], self.trunk_weights,
            active["left"], active["right"],
        )  # fmt: skip
        if additive:
            turns = {h: (tracks[h].pelvis_delta if h in tracks else None) for h in HANDS}
            turn = self._layered_turn(turns["left"], turns["right"], active["left"], active["right"])
            raw[:, self._base_joint] = carry_pelvis_turn(
                loco.local_rot[:, 0], base.headings, turn, raw[:, self._base_joint]
            )
            parents = loco.skeleton.parents
            chests = [int(parents[parents[int(self.partition.shoulder(h))]]) for h in tracks]
            world = loco.with_(local_rot=raw).joint_transforms(chests)[1]  # the spliced chest(s) only
        for slot, (hand, track) in enumerate(tracks.items()):
            arm = np.asarray(self.partition.arm(hand), dtype=np.int64)
            action_arm = track.rotations[:, arm].copy()
            if additive:  # each acting arm attached so it points as in its capture
                upper = int(self.partition.shoulder(hand))
                clavicle = int(loco.skeleton.parents[upper])
                # the clavicle's world rotation with the action's own clavicle on the spliced chest
                action_clavicle = quat.mul(world[:, slot], track.rotations[:, clavicle])
                spliced = quat.mul(quat.conj(base.facings), action_clavicle)
                slot = int(np.nonzero(arm == upper)[0][0])
                action_arm[:, slot] = quat.mul(arm_attachment(spliced, track.source_clavicle), action_arm[:, slot])
            if self.modes.transitions == "crossfade":
                raw[:, arm] = ease_rotations(loco.local_rot[:, arm], action_arm, actives[hand])
            else:
                inside = actives[hand] > 0
                raw[np.ix_(inside, arm)] = action_arm[inside]
        return raw

    def _compose_at(
        self, base: Placement, tracks: dict[str, ActionTrack], actives: dict[str, np.ndarray], frames: np.ndarray
    ) -> np.ndarray:
        """`_compose` at some frames only, (n, J, 4): it works frame by frame, so these are its
        poses there (to rounding: numpy takes other paths on small arrays)."""
        loco = base.clip
        lt = loco.local_translation
        clip = loco.with_(
            root_pos=loco.root_pos[frames],
            local_rot=loco.local_rot[frames],
            local_translation=None if lt is None else lt[frames],
        )
        placed = Placement(clip, base.origins[frames], base.headings[frames], base.facings[frames])
        picked = {
            hand: replace(
                track,
                rotations=track.rotations[frames],
                trunk_delta=track.trunk_delta[frames],
                pelvis_delta=track.pelvis_delta[frames],
                source_clavicle=track.source_clavicle[frames],
                active=track.active[frames],
            )
            for hand, track in tracks.items()
        }
        return self._compose(placed, picked, {hand: active[frames] for hand, active in actives.items()})

    @staticmethod
    def _gap_frames(loco: Clip, frame: int) -> tuple[int, int]:
        """The two frames `_arm_gaps` compares at a frame: it and the one before (inside the clip)."""
        frame = int(np.clip(frame, 1, loco.num_frames - 1))
        return frame - 1, frame

    @classmethod
    def _arm_gaps(
        cls, loco: Clip, composed: dict[int, np.ndarray], asks: list[tuple[int, np.ndarray, Effector]]
    ) -> list[tuple[float, float]]:
        """For each (frame, arm joints, effector): (distance m, speed difference m/s) of the
        effector between the locomotion's arm and the action's (`composed`: frame -> (J, 4)
        composed pose, at least at `_gap_frames`) at that frame: what a transition there has to
        close. One FK for all: the locomotion's two frames and the acting ones, ask by ask."""
        picks, poses = [], []
        for frame, arm, _ in asks:
            before, frame = cls._gap_frames(loco, frame)
            plain = loco.local_rot[before : frame + 1]
            acting = plain.copy()
            acting[:, arm] = np.stack([composed[before][arm], composed[frame][arm]])
            picks.append(np.r_[before, frame, before, frame])
            poses += [plain, acting]
        frames = np.concatenate(picks)
        lt = loco.local_translation
        both = loco.with_(
            root_pos=loco.root_pos[frames],
            local_rot=np.concatenate(poses),
            local_translation=None if lt is None else lt[frames],
        )
        joints = sorted({effector.joint for _, _, effector in asks})
        pos, rot = both.joint_transforms(joints)
        gaps = []
        for slot, (_, _, effector) in enumerate(asks):
            rows, column = slice(4 * slot, 4 * slot + 4), joints.index(effector.joint)
            points = pos[rows, column] + quat.rotate(rot[rows, column], effector.offset_m)
            a, b = points[:2], points[2:]  # the locomotion's arm, the action's
            gaps.append((float(np.linalg.norm(a[1] - b[1])), float(np.linalg.norm(np.diff(a - b, axis=0)) * loco.fps)))
        return gaps

    def _layered_turn(
        self,
        left: np.ndarray | None,
        right: np.ndarray | None,
        left_activity: np.ndarray | None,
        right_activity: np.ndarray | None,
    ) -> np.ndarray:
        """(F, 3) both actions' pelvis turns weighed as the trunk's base joint is by eq. 1."""
        shape = (left if left is not None else right).shape
        zero = np.zeros(shape)
        d_left = (
            zero if left is None else left * (np.ones(len(left)) if left_activity is None else left_activity)[:, None]
        )
        d_right = (
            zero
            if right is None
            else right * (np.ones(len(right)) if right_activity is None else right_activity)[:, None]
        )
        slot = int(np.nonzero(self._trunk == self._base_joint)[0][0])
        frames = shape[0]
        a_left = np.zeros(frames) if left is None else (np.ones(frames) if left_activity is None else left_activity)
        a_right = np.zeros(frames) if right is None else (np.ones(frames) if right_activity is None else right_activity)
        both = layer_deviations(
            d_left[:, None].repeat(len(self._trunk), axis=1),
            d_right[:, None].repeat(len(self._trunk), axis=1),
            self.trunk_weights,
            a_left,
            a_right,
        )
        return both[:, slot]

    # -- contact --------------------------------------------------------------------------------
    def _contact(
        self, clip: Clip, plans: dict[str, HandPlan], reaches: dict[str, Reach]
    ) -> tuple[Clip, dict[str, Tracking]]:
        """Each target hand's effector held on its aimed point through the hold (bounded IK)."""
        holds = {}
        for hand, plan in plans.items():
            reach = reaches[hand]
            if reach.aimed is None:
                continue
            sched = plan.schedule
            hold = (int(np.ceil(sched.arrival_time_s * clip.fps - 1e-6)), int(sched.release_time_s * clip.fps + 1e-6))
            clip, holds[hand] = track_target(
                clip,
                self.partition,
                hand,
                plan.model.effector,
                reach.aimed,
                hold,
                round(HOLD_RAMP_S * clip.fps),
                TRACK_MAX_DEG,
                max_dwell=1.0 if sched.hold_s > 0 else 0.0,  # no hold: the hand passes through the target
            )
        return clip, holds

    # -- the report -----------------------------------------------------------------------------
    def _report(
        self,
        req: SpliceRequest,
        clip: Clip,
        plans: dict[str, HandPlan],
        reaches: dict[str, Reach],
        transitions: dict[str, Transition],
        holds: dict[str, Tracking],
    ) -> dict:
        hands = {}
        for hand, plan in plans.items():
            sched, reach, transition = plan.schedule, reaches[hand], transitions.get(hand)
            ipb = (
                reach.ipb.to_dict()
                if reach.ipb is not None
                else {
                    "method": "none",
                    "iterations": 0,
                    "initial_error_m": 0.0,
                    "final_error_m": 0.0,
                    "converged": True,
                }
            )
            hands[hand] = {
                "action": plan.task.action,
                "kind": plan.model.kind,
                "target": _vec(plan.target),
                "aimed_target": _vec(reach.aimed),
                "clamped_target": _vec(reach.aimed) if not reach.reachable else None,
                "reachable": bool(reach.reachable),
                "clamp_distance_m": float(reach.clamp_distance_m),
                "hull_centroid": _vec(reach.hull_centroid),
                "effector": plan.model.effector.to_dict(),
                # which captured examples the arm plays, and how much of each (non-zero weights)
                "examples": [
                    {"source": source, "weight": float(w)}
                    for source, w in zip(plan.model.stack.sources, reach.weights, strict=True)
                    if abs(w) > 1e-9
                ],
                "contact_time_s": float(sched.contact_time_s),
                "start_time_s": float(sched.start_time_s),
                "end_time_s": float(sched.end_time_s),
                "hold": {
                    "start_s": float(sched.arrival_time_s),
                    "end_s": float(sched.release_time_s),
                    "duration_s": float(sched.hold_s),
                },
                "time_scale": float(plan.tempo.scale),
                "tempo": plan.tempo.to_dict(),
                "ipb": {k: ipb[k] for k in ("method", "iterations", "initial_error_m", "final_error_m", "converged")},
                "touch_up": None if hand not in holds else holds[hand].to_dict(),
                "transitions": {
                    "mode": self.modes.transitions,
                    "enter_s": float(self.ease_s if transition is None else transition.enter_s),
                    "exit_s": float(self.ease_s if transition is None else transition.exit_s),
                    "prepare_from_s": None if transition is None else transition.enter_frame / clip.fps,
                    "exit_from_s": None if transition is None else (transition.exit_frame + 1) / clip.fps,
                    "retimed": None if transition is None or transition.retime is None else asdict(transition.retime),
                },
                "schedule": sched.to_dict(),
                "contact_error_m": None,
                "aim_error_m": None,
            }
        report = {
            "fps": float(clip.fps),
            "frame_count": int(clip.num_frames),
            "locomotion": req.locomotion,
            "duration_s": float(req.duration_s),
            "height_m": float(req.character.height_m),
            "modes": self.modes.to_dict(),
            "hands": hands,
        }
        self._measure_contacts(clip, report)
        return report

    def _measure_contacts(self, clip: Clip, report: dict) -> None:
        """Errors measured on the finished clip at the effector: to the requested target
        (contact_error_m, never 0 for a target outside reach) and to the aimed point (aim_error_m);
        the time the effector spends within 2 cm of the requested target."""
        view = self._view(report["height_m"])
        for hand, info in report["hands"].items():
            if info["target"] is None:
                continue
            path = view.actions[(hand, info["action"])].effector.of_clip(clip)
            frame = int(np.clip(round(info["contact_time_s"] * clip.fps), 0, clip.num_frames - 1))
            target = np.asarray(info["target"])
            distance = np.linalg.norm(path - target, axis=-1)
            info["contact_error_m"] = float(distance[frame])
            info["aim_error_m"] = float(np.linalg.norm(path[frame] - np.asarray(info["aimed_target"])))
            info["within_2cm_s"] = float(_longest_run(distance < 0.02) / clip.fps)


# -- small helpers ---------------------------------------------------------------------------------


def facings(clip: Clip, headings: np.ndarray, window_s: float = FACING_WINDOW_S) -> np.ndarray:
    """(F, 4) where the body faces on the whole: the direction it travels over window_s (about a gait
    cycle), or standing, the hips' yaw averaged over it; so an arm aimed in the body's frame neither
    swings with the pelvis's sway nor takes a runner's habitual hip turn for a change of aim."""
    fps = clip.fps
    half = max(1, round(0.5 * window_s * fps))
    frames = np.arange(clip.num_frames)
    ahead = clip.root_pos[np.minimum(frames + half, clip.num_frames - 1)]
    behind = clip.root_pos[np.maximum(frames - half, 0)]
    travel = (ahead - behind)[:, [0, 2]]
    angles = np.unwrap(2.0 * np.arctan2(headings[:, 1], headings[:, 3]))
    padded = np.pad(angles, half, mode="edge")
    mean_hips = np.convolve(padded, np.ones(2 * half + 1) / (2 * half + 1), mode="valid")
    moving = np.linalg.norm(travel, axis=1) > 0.05
    return quat.from_yaw(np.where(moving, np.arctan2(travel[:, 0], travel[:, 1]), mean_hips))


def pelvis_turn(pelvis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(F, 3) an action's pelvis rotation from its rest pose, as a rotation vector in the rest
    pose's character frame (yaw-only, from the pelvis: a standing actor's frame does not move).

    The lower body is the locomotion's, so the hips' share of an action (a punch turns the pelvis
    with the trunk) is carried onto the trunk's base instead (`carry_pelvis_turn`).
    """
    heading = quat.yaw(reference)
    turn = quat.mul(quat.mul(quat.conj(heading), pelvis), quat.mul(quat.conj(reference), heading))
    return quat.to_rotvec(turn)  # to_rotvec takes the w >= 0 sign itself


def carry_pelvis_turn(pelvis: np.ndarray, headings: np.ndarray, turn: np.ndarray, base_local: np.ndarray) -> np.ndarray:
    """(F, 4) the trunk base joint's local rotations turned, about the pelvis, by `turn` (F, 3,
    rotation vectors in each frame's character frame): L' = P^-1 (H exp(turn) H^-1) P L."""
    world_turn = quat.mul(headings, quat.mul(quat.from_rotvec(turn), quat.conj(headings)))
    return quat.mul(quat.conj(pelvis), quat.mul(world_turn, quat.mul(pelvis, base_local)))


def _vec(value) -> list[float] | None:
    return None if value is None else [float(v) for v in value]


def _longest_run(mask: np.ndarray) -> int:
    """The most consecutive True entries of a 1-D mask."""
    runs = true_runs(mask)
    return int((runs[:, 1] - runs[:, 0] + 1).max(initial=0))


__all__ = [
    "DEFAULT_MODES",
    "PAPER_MODES",
    "HandTask",
    "Limits",
    "SpliceModes",
    "SpliceRequest",
    "SpliceResult",
    "Splicer",
]
