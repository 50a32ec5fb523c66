"""Layered interpolation of the trunk (paper Sec. 3.4, eqs. 1-3; DESIGN.md Sec. 6).

The trunk (LowerBack, Spine, Spine1, Neck, Neck1, Head for CMU) belongs to both upper
layers: the left layer (left action spliced on the locomotion) and the right layer each
propose a trunk. Their degrees of freedom are the rotation vectors of each trunk joint's
local rotation relative to a base pose (3 DOF per joint; deviation d = rotvec(base^-1 * rot),
so rot = base * exp(d)). Eq. 1 combines the two layers' deviations per DOF::

    d_body(n) = w_left(n) d_left(n) + w_right(n) d_right(n)

With the paper's constraint w_left + w_right = 1 (mode "constrained", the reference) the
weights solve eq. 2 over all S samples and frames in closed form (eq. 3)::

    w_left(n) = sum (dL - dR)(dB - dR) / sum (dL - dR)^2,  clipped to [0, 1]; 0.5 if the sum vanishes

Other modes (options, measured against the paper's in bench/layered.py):

- "free":      w_left, w_right fitted independently per DOF (2-variable least squares, each
               clipped to [0, 2]); falls back to the constrained weight where the 2x2 system is
               singular.
- "additive":  w_left = w_right = 1 (superpose both layers' deviations; no fit).
- "influence": the fallback without samples: each layer's influence is its own deviation,
               w_left = |dL| / (|dL| + |dR|) per DOF and frame (0.5 where both vanish),
               w_right = 1 - w_left; computed inside `layer_trunk`.

Which mode wins held out, and by how much, is measured by bench/layered.py (bench/out/layered.json,
the README's table), not restated here. Why the paper's w1 + w2 = 1 falls short: it can only
interpolate between the two layers' trunks, while a trunk carrying two reaches bends about as
much as the two single-reach bends together, so the constrained fit lands on the plain average;
it also scales a lone layer's deviation by its weight when only one hand acts, unless the
activities gate it (see ``layer_trunk``). Hence ``RECOMMENDED_MODE = "free"`` for the splicer (a
fitted model, so it adapts to other databases, where fixed "additive" would not);
``DEFAULT_MODE`` stays the paper's.

The limb-transplant baseline (Ikemoto & Forsyth; the paper's Fig. 9) pastes both arms on one
trunk: `transplant_trunk(..., variant)` with variant "left", "right", "base" or "average"
(the constrained combination with w = 0.5, i.e. a fair plain average).

API (stable; the splicer composes it):

- ``trunk_deviation(rot (..., T, 4), base) -> (..., T, 3)`` and ``from_deviation(base, dev)``.
- ``sample_trunks(sample, partition, base=None) -> (base, left, right, both)``, each (F, T, 4).
- ``fit_trunk_weights(samples, partition, base=None, mode=DEFAULT_MODE) -> TrunkWeights``
  (no samples -> the influence fallback). The splicer should pass ``mode=RECOMMENDED_MODE``.
- ``layer_trunk(base_rot, left_rot, right_rot, weights, left_activity=None, right_activity=None)
  -> (F, T, 4)``: local rotations of the
  trunk joints ``partition.trunk`` (in that order). base_rot may be (T, 4) or (F, T, 4). In the
  splicer: base = the locomotion's trunk, left/right = each layer's trunk (``action_layer``).
  Activities (F,) in [0, 1] (each hand's ease weight) gate the weights so a lone action counts
  fully: w' = w + (1 - w)(1 - a_other) (the same rule splicer._layered applies by hand).
- ``action_layer(base_rot, action_trunk, neutral=None, activity=None) -> (F, T, 4)``: builds a
  layer's trunk from an action: base * exp(activity * rotvec(neutral^-1 * action_trunk)), i.e.
  the action's trunk motion relative to its own rest pose, on the locomotion's trunk, eased.
  A hand without an action: pass ``base_rot`` itself as that layer.
  Two ways to build a layer, the splicer's choice: (A, the paper's) the action's own trunk with
  the spatial alignment applied (``spatial_alignment.apply_alignment``: LowerBack <- qr * LowerBack)
  used directly as the layer; or (B) ``action_layer``, which keeps the gait's own trunk motion and
  adds only what the action adds. In (B) qr cancels out of the trunk (it multiplies the action's
  rest and its frames alike), so the alignment then matters only if the splicer uses it for the
  arms' attachment.
- ``transplant_trunk(base_rot, left_rot, right_rot, variant) -> (F, T, 4)``.
- ``trunk_error_deg(predicted, truth) -> (F, T)``: geodesic angle per frame and joint.

Base pose of a two-handed sample when ``base=None``: the sample's first frame (``sample.left``
frame 0) held for all frames; the samples start from the neutral pose before either arm acts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition
from motionsplice.errors import RequestError

WEIGHT_MODES = ("constrained", "free", "additive", "influence")
DEFAULT_MODE = "constrained"  # the paper's eq. 3
RECOMMENDED_MODE = "free"  # measurably better held out (see module docstring)
TRANSPLANT_VARIANTS = ("left", "right", "base", "average")
DOF_PER_JOINT = 3
_EPS = 1e-12  # squared-radian sums below this carry no information about a DOF
FREE_WEIGHT_RANGE = (0.0, 2.0)


@dataclass(frozen=True, eq=False)
class TrunkWeights:
    """Per-DOF layer weights for the trunk joints.

    w_left, w_right: (T, 3) weights of the left / right layer's deviation per trunk joint and
                     rotation-vector component; None for mode "influence" (per frame, computed
                     from the layers themselves in `layer_trunk`)
    mode:            one of WEIGHT_MODES
    sample_count:    two-handed samples used by the fit (0 for "additive"/"influence")
    frame_count:     frames over all samples used by the fit
    degenerate_dofs: DOFs whose denominator vanished (weight set to 0.5)
    """

    w_left: np.ndarray | None
    w_right: np.ndarray | None
    mode: str
    sample_count: int = 0
    frame_count: int = 0
    degenerate_dofs: int = 0

    def to_dict(self) -> dict:
        return {
            "mode": self.mode,
            "w_left": None if self.w_left is None else self.w_left.tolist(),
            "w_right": None if self.w_right is None else self.w_right.tolist(),
            "sample_count": int(self.sample_count),
            "frame_count": int(self.frame_count),
            "degenerate_dofs": int(self.degenerate_dofs),
        }


# -- trunk degrees of freedom -------------------------------------------------------------------


def trunk_deviation(rot: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of base^-1 * rot, per joint: the DOFs of eq. 1. Broadcasts."""
    rel = quat.mul(quat.conj(np.asarray(base, dtype=float)), np.asarray(rot, dtype=float))
    return quat.to_rotvec(rel)  # to_rotvec takes the w >= 0 sign itself


def from_deviation(base: np.ndarray, deviation: np.ndarray) -> np.ndarray:
    """base * exp(deviation): local rotations from DOFs. Broadcasts."""
    return quat.mul(np.asarray(base, dtype=float), quat.from_rotvec(deviation))


def _trunk(clip_rot: np.ndarray, partition: BodyPartition) -> np.ndarray:
    return np.asarray(clip_rot)[:, np.asarray(partition.trunk)]


def sample_trunks(
    sample, partition: BodyPartition, base: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(base, left, right, both) trunk local rotations (F, T, 4) of a `database.TwoHandedSample`.

    base: None (the sample's first frame, see module docstring), (T, 4) or (F, T, 4).
    """
    left = _trunk(sample.left.local_rot, partition)
    right = _trunk(sample.right.local_rot, partition)
    both = _trunk(sample.both.local_rot, partition)
    if not left.shape == right.shape == both.shape:
        raise RequestError(f"two-handed sample clips differ in shape: {left.shape}, {right.shape}, {both.shape}")
    if base is None:
        base_rot = np.broadcast_to(left[:1], left.shape)
    else:
        base_rot = np.broadcast_to(np.asarray(base, dtype=float), left.shape)
    return base_rot, left, right, both


# -- fitting (eqs. 2-3) -----------------------------------------------------------------------------


def constrained_weights(d_left: np.ndarray, d_right: np.ndarray, d_body: np.ndarray) -> tuple[np.ndarray, int]:
    """Eq. 3 per DOF over axis 0 (samples x frames): (w_left (...), degenerate count).

    Clipped to [0, 1] (the constrained minimiser of the convex 1-D quadratic on [0, 1]);
    0.5 where sum (dL - dR)^2 vanishes (the two layers agree: any weight gives the same pose).
    """
    diff = d_left - d_right
    num = np.sum(diff * (d_body - d_right), axis=0)
    den = np.sum(diff * diff, axis=0)
    degenerate = den <= _EPS
    w = np.where(degenerate, 0.5, num / np.where(degenerate, 1.0, den))
    return np.clip(w, 0.0, 1.0), int(np.count_nonzero(degenerate))


def free_weights(d_left: np.ndarray, d_right: np.ndarray, d_body: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Unconstrained two-weight least squares per DOF: min sum (dB - a dL - b dR)^2.

    Returns (a, b, singular count); singular DOFs take the constrained weights.
    """
    sll = np.sum(d_left * d_left, axis=0)
    srr = np.sum(d_right * d_right, axis=0)
    slr = np.sum(d_left * d_right, axis=0)
    sbl = np.sum(d_body * d_left, axis=0)
    sbr = np.sum(d_body * d_right, axis=0)
    det = sll * srr - slr * slr
    singular = det <= 1e-9 * np.maximum(sll * srr, _EPS)
    safe = np.where(singular, 1.0, det)
    a = (sbl * srr - sbr * slr) / safe
    b = (sbr * sll - sbl * slr) / safe
    w_c, _ = constrained_weights(d_left, d_right, d_body)
    a = np.where(singular, w_c, a)
    b = np.where(singular, 1.0 - w_c, b)
    lo, hi = FREE_WEIGHT_RANGE
    return np.clip(a, lo, hi), np.clip(b, lo, hi), int(np.count_nonzero(singular))


def sample_deviations(
    samples: Sequence, partition: BodyPartition, base: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d_left, d_right, d_body), each (sum of frames, T, 3), stacked over all samples."""
    parts: list[list[np.ndarray]] = [[], [], []]
    for sample in samples:
        b, left, right, both = sample_trunks(sample, partition, base)
        for bucket, rot in zip(parts, (left, right, both), strict=True):
            bucket.append(trunk_deviation(rot, b))
    d_left, d_right, d_body = (np.concatenate(p) for p in parts)
    return d_left, d_right, d_body


def influence_weights() -> TrunkWeights:
    """The fallback without two-handed samples: each layer weighted by its own deviation."""
    return TrunkWeights(None, None, "influence")


def fit_trunk_weights(
    samples: Sequence,
    partition: BodyPartition,
    base: np.ndarray | None = None,
    mode: str = DEFAULT_MODE,
) -> TrunkWeights:
    """Per-DOF trunk weights from two-handed samples (eqs. 2-3 for mode "constrained").

    samples: `database.TwoHandedSample`s; none -> the influence fallback (any mode but
    "additive", which needs no samples).
    """
    if mode not in WEIGHT_MODES:
        raise RequestError(f"unknown trunk weight mode {mode!r}; expected one of {WEIGHT_MODES}")
    trunk_joints = len(partition.trunk)
    if trunk_joints == 0:
        raise RequestError("body partition has no trunk joints")
    if mode == "additive":
        ones = np.ones((trunk_joints, DOF_PER_JOINT))
        return TrunkWeights(ones, ones.copy(), "additive")
    if mode == "influence" or len(samples) == 0:
        return influence_weights()
    d_left, d_right, d_body = sample_deviations(samples, partition, base)
    if mode == "constrained":
        w_left, degenerate = constrained_weights(d_left, d_right, d_body)
        w_right = 1.0 - w_left
    else:
        w_left, w_right, degenerate = free_weights(d_left, d_right, d_body)
    return TrunkWeights(w_left, w_right, mode, len(samples), int(d_left.shape[0]), degenerate)


# -- synthesis (eq. 1) and the baseline -----------------------------------------------------------------


def action_layer(
    base_rot: np.ndarray,
    action_trunk: np.ndarray,
    neutral: np.ndarray | None = None,
    activity: np.ndarray | None = None,
) -> np.ndarray:
    """A layer's trunk for the splicer: the action's trunk motion carried onto the base trunk.

    base_rot (F, T, 4): the locomotion's trunk; action_trunk (F, T, 4): the (time-aligned,
    spatially aligned) action's trunk on the same frames; neutral (T, 4): the action's own rest
    trunk (default: its first frame), so only what the action adds is transferred, not the
    difference between standing and walking trunks; activity (F,) in [0, 1]: ease weights that
    scale the deviation (0 -> the base itself). Returns base * exp(activity * d_action).
    """
    action = np.asarray(action_trunk, dtype=float)
    if action.ndim != 3 or action.shape[-1] != 4:
        raise RequestError(f"action trunk must be (F, T, 4), got {action.shape}")
    rest = action[0] if neutral is None else np.asarray(neutral, dtype=float)
    deviation = trunk_deviation(action, rest)
    if activity is not None:
        a = np.asarray(activity, dtype=float).reshape(-1)
        if a.shape != (action.shape[0],):
            raise RequestError(f"activity must be (F={action.shape[0]},), got {a.shape}")
        deviation = deviation * a[:, None, None]
    try:
        base = np.broadcast_to(np.asarray(base_rot, dtype=float), action.shape)
    except ValueError:
        raise RequestError(f"base trunk {np.shape(base_rot)} does not broadcast to {action.shape}") from None
    return from_deviation(base, deviation)


def _check_trunks(base_rot, left_rot, right_rot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    left = np.asarray(left_rot, dtype=float)
    right = np.asarray(right_rot, dtype=float)
    if left.shape != right.shape or left.ndim != 3 or left.shape[-1] != 4:
        raise RequestError(f"left and right trunks must both be (F, T, 4), got {left.shape} and {right.shape}")
    try:
        base = np.broadcast_to(np.asarray(base_rot, dtype=float), left.shape)
    except ValueError:
        raise RequestError(f"base trunk {np.shape(base_rot)} does not broadcast to the layers' {left.shape}") from None
    return base, left, right


def _activity(activity: np.ndarray | None, frames: int, what: str) -> np.ndarray | None:
    if activity is None:
        return None
    a = np.asarray(activity, dtype=float).reshape(-1)
    if a.shape == (1,):
        a = np.full(frames, a[0])
    if a.shape != (frames,) or np.any(a < 0) or np.any(a > 1):
        raise RequestError(f"{what} must be (F={frames},) values in [0, 1], got shape {a.shape}")
    return a[:, None, None]


def layer_deviations(
    d_left: np.ndarray,
    d_right: np.ndarray,
    weights: TrunkWeights,
    left_activity: np.ndarray | None = None,
    right_activity: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 1 in DOF space: w_left * dL + w_right * dR (influence weights computed per frame).

    left_activity / right_activity (F,) in [0, 1], optional: how engaged each hand's action is
    (its ease weight). The fitted weights hold where both act; as the other hand goes idle a
    layer's weight moves to 1 (w' = w + (1 - w)(1 - a_other)), so a lone action counts fully
    instead of being scaled by its two-hand weight. None: both fully active.
    """
    if weights.mode == "influence":
        mag_left, mag_right = np.abs(d_left), np.abs(d_right)
        total = mag_left + mag_right
        w_left = np.where(total > 1e-12, mag_left / np.where(total > 1e-12, total, 1.0), 0.5)
        return w_left * d_left + (1.0 - w_left) * d_right
    if weights.w_left is None or weights.w_right is None:
        raise RequestError(f"trunk weights of mode {weights.mode!r} carry no weight arrays")
    if weights.w_left.shape != d_left.shape[-2:]:
        raise RequestError(f"trunk weights are {weights.w_left.shape}, the layers' DOFs {d_left.shape[-2:]}")
    frames = d_left.shape[0] if d_left.ndim == 3 else 1
    w_left, w_right = _gated(
        weights,
        _activity(left_activity, frames, "left_activity"),
        _activity(right_activity, frames, "right_activity"),
    )
    return w_left * d_left + w_right * d_right


def _gated(weights: TrunkWeights, a_left, a_right) -> tuple[np.ndarray, np.ndarray]:
    w_left, w_right = weights.w_left, weights.w_right
    if a_right is not None:
        w_left = w_left + (1.0 - w_left) * (1.0 - a_right)
    if a_left is not None:
        w_right = w_right + (1.0 - w_right) * (1.0 - a_left)
    return w_left, w_right


def layer_weights(
    weights: TrunkWeights, left_activity: float, right_activity: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """(w_left, w_right), each (T, 3): the weights `layer_deviations` gives the layers while the
    hands act this much, for many deviations at one moment (`w_left * dL + w_right * dR`, the same
    numbers); None for "influence", whose weights follow the deviations themselves."""
    if weights.mode == "influence":
        return None
    if weights.w_left is None or weights.w_right is None:
        raise RequestError(f"trunk weights of mode {weights.mode!r} carry no weight arrays")
    if not (0.0 <= left_activity <= 1.0 and 0.0 <= right_activity <= 1.0):
        raise RequestError(f"activities must be in [0, 1], got {left_activity} and {right_activity}")
    return _gated(weights, float(left_activity), float(right_activity))


def layer_trunk(
    base_rot: np.ndarray,
    left_rot: np.ndarray,
    right_rot: np.ndarray,
    weights: TrunkWeights,
    left_activity: np.ndarray | None = None,
    right_activity: np.ndarray | None = None,
) -> np.ndarray:
    """(F, T, 4) trunk local rotations combining both layers by eq. 1 on deviations from base.

    Optional per-frame activities gate the weights as in `layer_deviations`.
    """
    base, left, right = _check_trunks(base_rot, left_rot, right_rot)
    d_body = layer_deviations(
        trunk_deviation(left, base), trunk_deviation(right, base), weights, left_activity, right_activity
    )
    return from_deviation(base, d_body)


def transplant_trunk(base_rot: np.ndarray, left_rot: np.ndarray, right_rot: np.ndarray, variant: str) -> np.ndarray:
    """The limb-transplant baseline: both arms on one trunk (left's, right's, base's, or the average)."""
    if variant not in TRANSPLANT_VARIANTS:
        raise RequestError(f"unknown transplant variant {variant!r}; expected one of {TRANSPLANT_VARIANTS}")
    base, left, right = _check_trunks(base_rot, left_rot, right_rot)
    if variant == "left":
        return left.copy()
    if variant == "right":
        return right.copy()
    if variant == "base":
        return base.copy()
    half = 0.5 * (trunk_deviation(left, base) + trunk_deviation(right, base))
    return from_deviation(base, half)


def trunk_error_deg(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) between predicted and true local rotations, per frame and joint."""
    p = quat.normalize(np.asarray(predicted, dtype=float))
    t = quat.normalize(np.asarray(truth, dtype=float))
    if p.shape != t.shape:
        raise RequestError(f"trunk shapes differ: {p.shape} vs {t.shape}")
    # via the relative rotation's vector part: accurate for small angles, unlike arccos(dot)
    rel = quat.mul(quat.conj(t), p)
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(rel[..., :3], axis=-1), np.abs(rel[..., 3])))


# -- the additive trunk layer (DESIGN.md Sec. 9b-9c) --------------------------------------------------

TRUNK_MODES = ("additive", "replace")


def additive_trunk(
    locomotion_trunk: np.ndarray,
    left_delta: np.ndarray | None,
    right_delta: np.ndarray | None,
    weights: TrunkWeights,
    left_activity: np.ndarray | None = None,
    right_activity: np.ndarray | None = None,
) -> np.ndarray:
    """(F, T, 4) the locomotion's trunk with both actions' deltas added, weighted per DOF by eq. 1.

    q_out = q_loco * exp(w_left dL + w_right dR), as engines apply a local-space additive
    animation (base * additive). A hand without an action contributes nothing (None); activities
    (F,) in [0, 1] fade a layer in and out and gate the weights as in `layer_deviations`, so a lone
    action counts fully. The gait's own trunk motion (counter-rotation, a run's lean) goes on.
    """
    base = np.asarray(locomotion_trunk, dtype=float)
    zero = np.zeros((*base.shape[:-1], 3))
    d_left = zero if left_delta is None else np.asarray(left_delta, dtype=float)
    d_right = zero if right_delta is None else np.asarray(right_delta, dtype=float)
    frames = base.shape[0]
    a_left = np.zeros(frames) if left_delta is None else _unit_activity(left_activity, frames)
    a_right = np.zeros(frames) if right_delta is None else _unit_activity(right_activity, frames)
    d_left = d_left * a_left[:, None, None]
    d_right = d_right * a_right[:, None, None]
    return from_deviation(base, layer_deviations(d_left, d_right, weights, a_left, a_right))


def _unit_activity(activity: np.ndarray | None, frames: int) -> np.ndarray:
    return np.ones(frames) if activity is None else np.clip(np.asarray(activity, dtype=float).reshape(frames), 0, 1)
