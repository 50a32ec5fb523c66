"""Layered trunk interpolation (Sec. 3.4, eqs. 1-3) and the limb-transplant baseline."""

from __future__ import annotations

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import partition_skeleton
from motionsplice.core.clip import Clip
from motionsplice.data.database import TwoHandedSample
from motionsplice.errors import RequestError
from motionsplice.method import layered_interpolation as li
from scipy.optimize import minimize_scalar


@pytest.fixture(scope="module")
def walk(cmu_clips) -> Clip:
    return cmu_clips["16_21"].slice(1).resample(60.0)


@pytest.fixture(scope="module")
def partition(walk):
    return partition_skeleton(walk.skeleton)


@pytest.fixture(scope="module")
def cmu_trunk_motions(cmu_clips, partition) -> list[np.ndarray]:
    """Real trunk deviations (F, T, 3) from their own first frame: drink, punches, walk, run."""
    out = []
    for name, start, stop in (("79_38", 1, 241), ("143_23", 1, 241), ("143_23", 300, 540), ("16_21", 1, 241)):
        rot = cmu_clips[name].local_rot[start:stop:2][:, partition.trunk]
        out.append(li.trunk_deviation(rot, rot[:1]))
    return out


def _sample_from_deviations(walk: Clip, partition, d_left, d_right, d_body) -> TwoHandedSample:
    """Three whole-body clips on the walk's rig: frame-0 pose held, trunk = base * exp(d)."""
    frames = len(d_left)
    pose = np.repeat(walk.local_rot[:1], frames, axis=0)
    base = pose[:, partition.trunk]
    clips = []
    for dev in (d_left, d_right, d_body):
        rot = pose.copy()
        rot[:, partition.trunk] = li.from_deviation(base, dev)
        clips.append(Clip(walk.skeleton, np.repeat(walk.root_pos[:1], frames, axis=0), rot, walk.fps))
    return TwoHandedSample(*clips)


def _paper_model_samples(walk, partition, motions, w_true, rng, noise_rad=0.005):
    """Samples whose both-arm trunk follows eq. 1 with weights w_true, plus capture-like noise."""
    samples = []
    for i in range(len(motions)):
        d_left = motions[i]
        d_right = motions[(i + 1) % len(motions)][:, ::-1] * 0.8  # another real motion, other joints
        d_body = w_true * d_left + (1 - w_true) * d_right + rng.normal(scale=noise_rad, size=d_left.shape)
        samples.append(_sample_from_deviations(walk, partition, d_left, d_right, d_body))
    return samples


# -- DOFs ---------------------------------------------------------------------------------------------


def test_deviation_round_trip(cmu_trunk_motions):
    rng = np.random.default_rng(0)
    base = quat.from_rotvec(rng.normal(scale=0.3, size=(6, 3)))
    for dev in cmu_trunk_motions:
        rot = li.from_deviation(base, dev)
        assert np.allclose(li.trunk_deviation(rot, base), dev, atol=1e-10)


def test_trunk_error_is_the_geodesic_angle():
    rng = np.random.default_rng(1)
    a = quat.from_rotvec(rng.normal(size=(20, 6, 3)))
    angle = rng.uniform(0, np.pi, size=(20, 6))
    axis = rng.normal(size=(20, 6, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    b = quat.mul(a, quat.from_rotvec(axis * angle[..., None]))
    assert np.allclose(li.trunk_error_deg(b, a), np.degrees(angle), atol=1e-9)


# -- eq. 3 ------------------------------------------------------------------------------------------


def test_closed_form_equals_brute_force_minimiser(cmu_trunk_motions):
    rng = np.random.default_rng(2)
    d_left = np.concatenate(cmu_trunk_motions[:2])
    d_right = np.concatenate(cmu_trunk_motions[2:])
    d_body = 0.3 * d_left + 0.5 * d_right + rng.normal(scale=0.02, size=d_left.shape)
    w, degenerate = li.constrained_weights(d_left, d_right, d_body)
    assert degenerate == 0 and w.shape == (6, 3)
    assert np.all((w >= 0) & (w <= 1))
    for joint in range(6):
        for dof in range(3):
            dl, dr, db = d_left[:, joint, dof], d_right[:, joint, dof], d_body[:, joint, dof]
            best = minimize_scalar(
                lambda x, dl=dl, dr=dr, db=db: np.sum((db - x * dl - (1 - x) * dr) ** 2),
                bounds=(0.0, 1.0),
                method="bounded",
                options={"xatol": 1e-10},
            )
            assert w[joint, dof] == pytest.approx(best.x, abs=1e-6)


def test_weights_clipped_and_degenerate():
    rng = np.random.default_rng(3)
    d_left = rng.normal(size=(100, 2, 3))
    d_right = rng.normal(size=(100, 2, 3))
    d_body = 1.5 * d_left - 0.5 * d_right  # outside [0, 1] on purpose
    w, _ = li.constrained_weights(d_left, d_right, d_body)
    assert np.allclose(w, 1.0)
    w, _ = li.constrained_weights(d_left, d_right, -0.5 * d_left + 1.5 * d_right)
    assert np.allclose(w, 0.0)
    same = rng.normal(size=(50, 2, 3))
    w, degenerate = li.constrained_weights(same, same, rng.normal(size=(50, 2, 3)))
    assert degenerate == 6 and np.all(w == 0.5)


def test_fit_recovers_paper_model_weights_on_real_trunk_motion(walk, partition, cmu_trunk_motions):
    rng = np.random.default_rng(4)
    w_true = rng.uniform(0.15, 0.85, size=(6, 3))
    samples = _paper_model_samples(walk, partition, cmu_trunk_motions, w_true, rng)
    weights = li.fit_trunk_weights(samples, partition)
    assert weights.mode == "constrained" and weights.sample_count == len(samples)
    assert weights.frame_count == sum(s.left.num_frames for s in samples)
    assert np.allclose(weights.w_left + weights.w_right, 1.0)
    assert np.max(np.abs(weights.w_left - w_true)) < 0.05


def test_layered_beats_every_transplant_on_held_out_samples(walk, partition, cmu_trunk_motions):
    """Fit on samples from three real motions, test on a sample made from the fourth."""
    rng = np.random.default_rng(5)
    w_true = rng.uniform(0.15, 0.85, size=(6, 3))
    samples = _paper_model_samples(walk, partition, cmu_trunk_motions, w_true, rng)
    fit, held_out = samples[:3], samples[3:]
    weights = li.fit_trunk_weights(fit, partition)
    errors = {"layered": [], **{v: [] for v in li.TRANSPLANT_VARIANTS}}
    for sample in held_out:
        base, left, right, both = li.sample_trunks(sample, partition)
        errors["layered"].append(li.trunk_error_deg(li.layer_trunk(base, left, right, weights), both))
        for variant in li.TRANSPLANT_VARIANTS:
            errors[variant].append(li.trunk_error_deg(li.transplant_trunk(base, left, right, variant), both))
    mean = {k: float(np.mean(v)) for k, v in errors.items()}
    best_transplant = min(mean[v] for v in li.TRANSPLANT_VARIANTS)
    assert mean["layered"] < best_transplant


# -- eq. 1 and the other modes -----------------------------------------------------------------------


def test_one_layer_deviating_follows_it_by_its_weight(walk, partition, cmu_trunk_motions):
    base = walk.local_rot[:1, partition.trunk]
    d_left = cmu_trunk_motions[0]
    left = li.from_deviation(base, d_left)
    right = np.broadcast_to(base, left.shape)
    w_left = np.linspace(0.1, 0.9, 18).reshape(6, 3)
    weights = li.TrunkWeights(w_left, 1 - w_left, "constrained")
    out = li.layer_trunk(base, left, right, weights)
    assert np.allclose(li.trunk_deviation(out, base), w_left * d_left, atol=1e-10)
    # the influence fallback follows the only deviating layer fully
    follow = li.layer_trunk(base, left, right, li.influence_weights())
    assert np.max(li.trunk_error_deg(follow, left)) < 1e-6
    # and with both layers equal, it returns that pose
    same = li.layer_trunk(base, left, left, li.influence_weights())
    assert np.max(li.trunk_error_deg(same, left)) < 1e-6


def test_no_samples_gives_influence_fallback(partition):
    weights = li.fit_trunk_weights([], partition)
    assert weights.mode == "influence" and weights.w_left is None
    assert li.fit_trunk_weights([], partition, mode="free").mode == "influence"


def test_free_and_additive_modes_fit_superposition(walk, partition, cmu_trunk_motions):
    """When the true trunk superposes both deviations, the free fit finds w ~ (1, 1)."""
    samples = []
    for i in range(len(cmu_trunk_motions)):
        d_left = cmu_trunk_motions[i]
        d_right = cmu_trunk_motions[(i + 1) % len(cmu_trunk_motions)][:, ::-1]
        samples.append(_sample_from_deviations(walk, partition, d_left, d_right, d_left + d_right))
    free = li.fit_trunk_weights(samples, partition, mode="free")
    assert np.allclose(free.w_left, 1.0, atol=0.02) and np.allclose(free.w_right, 1.0, atol=0.02)
    additive = li.fit_trunk_weights(samples, partition, mode="additive")
    base, left, right, both = li.sample_trunks(samples[0], partition)
    assert np.max(li.trunk_error_deg(li.layer_trunk(base, left, right, additive), both)) < 1e-6
    constrained = li.fit_trunk_weights(samples, partition)
    paper = li.trunk_error_deg(li.layer_trunk(base, left, right, constrained), both)
    assert np.mean(paper) > 0.5  # w1 + w2 = 1 cannot superpose


def test_transplant_variants(walk, partition, cmu_trunk_motions):
    base = walk.local_rot[:1, partition.trunk]
    left = li.from_deviation(base, cmu_trunk_motions[0])
    right = li.from_deviation(base, cmu_trunk_motions[1])
    assert np.array_equal(li.transplant_trunk(base, left, right, "left"), left)
    assert np.array_equal(li.transplant_trunk(base, left, right, "right"), right)
    assert np.allclose(li.transplant_trunk(base, left, right, "base"), np.broadcast_to(base, left.shape))
    avg = li.transplant_trunk(base, left, right, "average")
    half = li.TrunkWeights(np.full((6, 3), 0.5), np.full((6, 3), 0.5), "constrained")
    assert np.allclose(avg, li.layer_trunk(base, left, right, half))


def test_bad_input(partition):
    q = np.tile(quat.IDENTITY, (5, 6, 1))
    with pytest.raises(RequestError):
        li.layer_trunk(q, q, q[:4], li.influence_weights())
    with pytest.raises(RequestError):
        li.layer_trunk(q[:, :3], q, q, li.influence_weights())
    with pytest.raises(RequestError):
        li.transplant_trunk(q, q, q, "torso")
    with pytest.raises(RequestError):
        li.fit_trunk_weights([], partition, mode="magic")
    wrong = li.TrunkWeights(np.ones((3, 3)), np.ones((3, 3)), "constrained")
    with pytest.raises(RequestError):
        li.layer_trunk(q, q, q, wrong)


# -- the built-in database's two-handed samples (ground truth from a nonlinear trunk model) ----------


@pytest.fixture(scope="module")
def builtin():
    from motionsplice.data.builtin.database import build_builtin_database

    return build_builtin_database()


def _held_out_errors(db, folds: int = 4) -> dict[str, float]:
    samples, part = db.two_handed, db.partition
    errors: dict[str, list[np.ndarray]] = {}
    for fold in range(folds):
        fit = [s for i, s in enumerate(samples) if i % folds != fold]
        weights = {m: li.fit_trunk_weights(fit, part, mode=m) for m in li.WEIGHT_MODES}
        for sample in samples[fold::folds]:
            base, left, right, truth = li.sample_trunks(sample, part)
            for mode, w in weights.items():
                errors.setdefault(mode, []).append(li.trunk_error_deg(li.layer_trunk(base, left, right, w), truth))
            for v in li.TRANSPLANT_VARIANTS:
                pred = li.transplant_trunk(base, left, right, v)
                errors.setdefault(v, []).append(li.trunk_error_deg(pred, truth))
    out = {}
    for name, e in errors.items():
        flat = np.concatenate(e).reshape(-1)
        out[name] = float(flat.mean())
        out[name + "_p95"] = float(np.percentile(flat, 95))
    return out


def test_builtin_held_out_layered_beats_transplants(builtin):
    assert len(builtin.two_handed) >= 16
    err = _held_out_errors(builtin)
    best = min(err[v] for v in li.TRANSPLANT_VARIANTS)
    best_p95 = min(err[v + "_p95"] for v in li.TRANSPLANT_VARIANTS)
    # the recommended variant: well under every limb transplant, mean and tail
    assert err[li.RECOMMENDED_MODE] < 0.7 * best
    assert err[li.RECOMMENDED_MODE + "_p95"] < 0.7 * best_p95
    # the influence fallback (no samples at all) also beats every transplant
    assert err["influence"] < best
    # the paper's constrained weights: beat the one-trunk transplants, and are no worse than the
    # plain average (its hypothesis class contains w = 0.5; held out it lands on it, see the bench)
    assert err["constrained"] < 0.9 * min(err["left"], err["right"], err["base"])
    assert err["constrained"] <= 1.02 * err["average"]


def test_builtin_weights_in_range(builtin):
    constrained = li.fit_trunk_weights(builtin.two_handed, builtin.partition)
    assert np.all((constrained.w_left >= 0) & (constrained.w_left <= 1))
    assert np.allclose(constrained.w_left + constrained.w_right, 1.0)
    free = li.fit_trunk_weights(builtin.two_handed, builtin.partition, mode=li.RECOMMENDED_MODE)
    lo, hi = li.FREE_WEIGHT_RANGE
    assert np.all((free.w_left >= lo) & (free.w_left <= hi))
    assert free.sample_count == len(builtin.two_handed)
    # the Neck joint never moves in the built-in trunk model: its DOFs are degenerate -> 0.5
    neck = list(builtin.partition.trunk).index(builtin.skeleton.index("Neck"))
    assert np.all(constrained.w_left[neck] == 0.5) and constrained.degenerate_dofs >= 3


def test_action_layer(walk, partition, cmu_trunk_motions):
    base = np.repeat(walk.local_rot[:1, partition.trunk], len(cmu_trunk_motions[0]), axis=0)
    rest = quat.from_rotvec(np.full((6, 3), 0.1))
    action = li.from_deviation(rest, cmu_trunk_motions[0])
    layer = li.action_layer(base, action, neutral=rest)
    assert np.allclose(li.trunk_deviation(layer, base), cmu_trunk_motions[0], atol=1e-10)
    ease = np.linspace(0.0, 1.0, len(action))
    eased = li.action_layer(base, action, neutral=rest, activity=ease)
    assert np.max(li.trunk_error_deg(eased[:1], base[:1])) < 1e-9
    assert np.allclose(li.trunk_deviation(eased, base), cmu_trunk_motions[0] * ease[:, None, None], atol=1e-10)
    with pytest.raises(RequestError):
        li.action_layer(base, action, activity=np.ones(3))


def test_activity_gating_lets_a_lone_action_count_fully(walk, partition, cmu_trunk_motions):
    base = walk.local_rot[:1, partition.trunk]
    d_left = cmu_trunk_motions[0]
    frames = len(d_left)
    left = li.from_deviation(base, d_left)
    right = np.broadcast_to(base, left.shape)
    w = np.full((6, 3), 0.4)
    weights = li.TrunkWeights(w, 1 - w, "constrained")
    idle = li.layer_trunk(base, left, right, weights, np.ones(frames), np.zeros(frames))
    assert np.max(li.trunk_error_deg(idle, left)) < 1e-6
    ramp = np.linspace(0.0, 1.0, frames)
    eased = li.layer_trunk(base, left, right, weights, np.ones(frames), ramp)
    expected = (0.4 + 0.6 * (1 - ramp))[:, None, None] * d_left
    assert np.allclose(li.trunk_deviation(eased, base), expected, atol=1e-10)
    both_active = li.layer_trunk(base, left, right, weights, np.ones(frames), np.ones(frames))
    assert np.allclose(both_active, li.layer_trunk(base, left, right, weights))
    with pytest.raises(RequestError):
        li.layer_trunk(base, left, right, weights, np.ones(frames), np.full(frames, 2.0))


def test_layer_weights_are_layer_deviations_weights_at_one_moment():
    """The weights worked out once for many deviations at one moment (the splicer's candidate
    blends) give layer_deviations' numbers bit for bit, whichever hand is the idle one."""
    rng = np.random.default_rng(3)
    weights = li.TrunkWeights(rng.uniform(-0.2, 1.2, (6, 3)), rng.uniform(-0.2, 1.2, (6, 3)), "free")
    d_left, d_right = rng.normal(0.0, 0.2, (7, 6, 3)), rng.normal(0.0, 0.2, (7, 6, 3))
    for a_left, a_right in ((1.0, 0.3), (0.6, 1.0), (1.0, 1.0), (0.0, 0.8)):
        gated_left, gated_right = li.layer_weights(weights, a_left, a_right)
        expected = li.layer_deviations(d_left, d_right, weights, np.full(7, a_left), np.full(7, a_right))
        assert np.array_equal(gated_left * d_left + gated_right * d_right, expected)
    assert li.layer_weights(li.influence_weights(), 1.0, 0.5) is None  # they follow the deviations
    with pytest.raises(RequestError):
        li.layer_weights(weights, 1.0, 1.5)
