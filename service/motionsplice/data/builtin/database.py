"""The built-in motion database, generated procedurally by this package (no capture involved).

`build_builtin_database()` returns a deterministic `MotionDatabase` (fixed seeds, no clock,
nothing cached on disk) for a 1.75 m, 31-joint rig with the CMU MotionBuilder joint names
(`rig`). It is meant to move like a person: bench/realism.py measures it side by side with
real CMU capture, and its statistics sit inside capture's range.

- locomotion `idle` (8 s), `walk` (1.3 m/s), `run` (3.0 m/s): one closed cycle each at 60 fps,
  in the convention of `clip.loop_to`: the last frame is the next repetition's first (frame 0
  moved by the cycle's displacement `speed_mps * (num_frames - 1) / fps` along +Z). Gaits
  (`gait`): heel-to-toe roll with a quick foot slap and a smooth heel rise, stance knees that
  bend through the loading response (the pelvis height follows from them), swing legs that
  continue the stance without a kink, a little left/right asymmetry, pelvis yaw, list and
  tilt, trunk counter-rotation, a stabilised head, arms swinging with a relaxed, lagging
  elbow, forearm twist and a trailing wrist; the seam sits at the cycle's calmest frame.
  Contacts are the generator's own stance phases (ground truth), heel strike to toe-off,
  with explicit footstrikes like `footsteps.detect_cycle_contacts`. Idle (`idle`): weight
  shifts, breathing, glances, postural sway and fidgeting.
- per hand (`actions`): `reach` (87 examples: front, side, above and below the shoulder,
  favouring lateral and forward-lateral targets; two shells and elbow-bent reaches that fill
  their hull), `punch` (8), `knock` (4), `drink` (3), each with `effector="palm"`: targets and
  `apex_frame` are for the palm (halfway from the wrist to the knuckles), the point the
  splicer measures contact at. Each example stands at the origin facing +Z and starts and
  ends in the neutral pose. Reaches anticipate (trunk, clavicle and gaze first), curve,
  overshoot and settle and go back without a frozen apex; punches turn pelvis and trunk;
  knocks rap with the wrist; drinks meet the bottle with the head. `action_targets(hand,
  action)` gives the palm targets the apexes reach.
- `two_handed`: 64 samples (left arm only, right arm only, both) with a ground-truth trunk:
  each clip goes from the neutral pose to its targets and holds there; the three clips of a
  sample share their targets, and a hand not acting hangs neutral.

The trunk model (a hypothesis, not capture; `trunk`). A trunk moves to make the acting hands'
targets comfortably reachable: at an action's apex, the trunk rotation r (a rotation vector in
the pelvis frame, spread over LowerBack/Spine/Spine1 in fixed shares 0.4/0.35/0.25) minimises

    sum over acting hands  excess_h(r)^2  +  sum_k stiffness_k * r_k^2,
    excess_h(r) = softplus(|target_h - shoulder_h(r)| - comfortable reach)

(the comfortable reach is 86% of the straight arm), solved by a few vectorised Newton steps
(`trunk.solve_trunk`); over time the trunk follows that apex rotation on its own schedule,
leading the hand on the way out and trailing it on the way back. Every trunk of the reaches,
knocks and two-handed samples (one hand or two) comes from this one model, so the layered
trunk interpolation is tested against a nonlinear ground truth rather than a restatement of
itself. Punches are the exception: the model would bow the trunk toward a far target, while
people turn into a punch, so their apex turn is designed (`actions.PUNCH_TRUNK`). Drinks bring
the trunk forward to meet the bottle (the model's answer for a hand at the mouth is no trunk).
Apex targets are first moved along their direction until the arm reaches them with the trunk
the model gives (`actions._solve_rows`; for two-handed samples, in all three configurations).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import partition_skeleton
from motionsplice.core.clip import Clip
from motionsplice.data.builtin.actions import ACTION_KINDS, TWO_HANDED_SAMPLES, design
from motionsplice.data.builtin.gait import RUN, WALK, locomotion
from motionsplice.data.builtin.idle import idle
from motionsplice.data.builtin.rig import FPS, HANDS, Rig, rig
from motionsplice.data.builtin.standing import Program, neutral_pose, pose
from motionsplice.data.database import Action, ActionExample, MotionDatabase, TwoHandedSample
from motionsplice.errors import RequestError

__all__ = ["ACTION_KINDS", "action_targets", "build_builtin_database"]


def _split_clips(rig: Rig, root_pos, local_rot, lengths) -> list[Clip]:
    """Consecutive clips from one batch. Every joint of a generated pose turns less than 180 deg
    from its rest (the largest are the knees and elbows, at most 150 deg), so quaternions with
    w >= 0 are already continuous over time."""
    local_rot = quat.canonical(local_rot)
    out, start = [], 0
    for n in lengths:
        out.append(Clip(rig.skeleton, root_pos[start : start + n], local_rot[start : start + n], FPS))
        start += n
    return out


def build_builtin_database() -> MotionDatabase:
    """Generate the built-in database (deterministic, well under 2 s). See the module docstring."""
    the_rig = rig()
    designs, two_programs, two_frames = design(the_rig)
    examples = [ex for exs in designs.values() for ex in exs]
    programs = [ex.program for ex in examples] + two_programs
    # every standing pose of the database in one vectorised batch
    root_pos, local_rot, _ = pose(the_rig, Program.concat(programs))
    clips = _split_clips(the_rig, root_pos, local_rot, [p.poses for p in programs])
    actions: dict[str, dict[str, Action]] = {h: {} for h in HANDS}
    i = 0
    for (hand, kind), exs in designs.items():
        items = [
            ActionExample(clip=clip, apex_frame=int(ex.apex_frame), source=ex.label)
            for ex, clip in zip(exs, clips[i : i + len(exs)], strict=True)
        ]
        actions[hand][kind] = Action(id=kind, hand=hand, kind=kind, examples=items, effector="palm")
        i += len(exs)
    left, right, both = (
        [c.slice(k * two_frames, (k + 1) * two_frames) for k in range(TWO_HANDED_SAMPLES)] for c in clips[i:]
    )
    two_handed = [TwoHandedSample(left=a, right=b, both=c) for a, b, c in zip(left, right, both, strict=True)]
    neutral = neutral_pose(the_rig)
    loco = {
        "idle": idle(the_rig),
        "walk": locomotion(the_rig, "walk", WALK, neutral),
        "run": locomotion(the_rig, "run", RUN, neutral),
    }
    return MotionDatabase(
        name="builtin",
        skeleton=the_rig.skeleton,
        partition=partition_skeleton(the_rig.skeleton),
        fps=FPS,
        locomotion=loco,
        actions=actions,
        two_handed=two_handed,
    )


def action_targets(hand: str, action: str) -> np.ndarray:
    """(N, 3) world palm targets that the built-in examples of `action` reach at their apex frames.

    The examples stand at the origin facing +Z, so world = character frame.
    """
    if hand not in HANDS:
        raise RequestError(f"hand must be 'left' or 'right', got {hand!r}")
    if action not in ACTION_KINDS:
        raise RequestError(f"no built-in action {action!r}; known: {list(ACTION_KINDS)}")
    return _apex_targets()[(hand, action)].copy()


@lru_cache(maxsize=1)
def _apex_targets() -> dict[tuple[str, str], np.ndarray]:
    """The designs' apex targets, computed once per process for `action_targets` (the build
    itself always designs afresh)."""
    return {key: np.array([ex.apex_target for ex in exs]) for key, exs in design(rig())[0].items()}
