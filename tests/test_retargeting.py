"""Retargeting (Sec. 5.1, Fig. 8): uniform scale to a height, and the intersection of goal hulls."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from motionsplice.errors import RequestError
from motionsplice.method.retargeting import common_reachable, contains_both, height_scale, scale_clip
from scipy.spatial import ConvexHull, Delaunay


def _cube(lo, hi):
    return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)


def test_height_scale_needs_positive_heights():
    """The bounds a server accepts are its Limits' (tests/test_splicer.py); the scale needs a height."""
    assert height_scale(1.75, 1.5) == pytest.approx(1.5 / 1.75)
    assert height_scale(1.75, 3.0) == pytest.approx(3.0 / 1.75)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(RequestError):
            height_scale(1.75, bad)


def test_scaled_real_clip_scales_every_joint_position_and_height(cmu_clips):
    walk = cmu_clips["16_21"].slice(1, 60)
    f = 1.95 / walk.skeleton.height()
    tall = scale_clip(walk, f)
    assert tall.skeleton.height() == pytest.approx(1.95, rel=1e-12)
    # rotations unchanged, so every world joint position scales about the world origin
    np.testing.assert_allclose(tall.global_positions(), walk.global_positions() * f, atol=1e-12)
    np.testing.assert_array_equal(tall.local_rot, walk.local_rot)


def test_intersection_of_two_boxes_is_exact():
    a = _cube([0, 0, 0], [1, 1, 1])
    b = _cube([0.5, 0.25, -1], [2, 0.75, 0.5])
    common = common_reachable(a, b)
    assert common.volume_m3 == pytest.approx(0.5 * 0.5 * 0.5, rel=1e-9)
    assert common.contains(np.array([0.75, 0.5, 0.25]))
    assert not common.contains(np.array([0.25, 0.5, 0.25]))  # in a only
    assert not common.contains(np.array([1.5, 0.5, 0.25]))  # in b only


def test_disjoint_hulls_have_an_empty_intersection():
    common = common_reachable(_cube([0, 0, 0], [1, 1, 1]), _cube([2, 0, 0], [3, 1, 1]))
    assert common.empty and common.volume_m3 == 0.0
    assert not common.contains(np.array([0.5, 0.5, 0.5]))
    assert len(common.sample(10)) == 0


def test_contains_both_matches_two_delaunay_tests_on_random_hulls():
    rng = np.random.default_rng(7)
    a = rng.normal([0.3, 1.2, 0.3], 0.25, (40, 3))
    b = rng.normal([0.45, 1.3, 0.35], 0.3, (40, 3))
    points = rng.uniform([-0.5, 0.4, -0.5], [1.2, 2.0, 1.2], (4000, 3))
    expected = (Delaunay(a).find_simplex(points) >= 0) & (Delaunay(b).find_simplex(points) >= 0)
    got = contains_both(a, b, points)
    assert expected.sum() > 100
    assert np.mean(got == expected) > 0.999  # only points within float noise of a facet may differ
    common = common_reachable(a, b)
    samples = common.sample(200, seed=1)
    assert len(samples) == 200
    assert np.all(Delaunay(a).find_simplex(samples) >= 0) and np.all(Delaunay(b).find_simplex(samples) >= 0)
    # Monte Carlo estimate of the volume agrees with the exact polytope volume
    lo, hi = points.min(axis=0), points.max(axis=0)
    mc = expected.mean() * np.prod(hi - lo)
    assert common.volume_m3 == pytest.approx(mc, rel=0.15)


def test_hulls_of_two_heights_overlap_in_less_than_either():
    rng = np.random.default_rng(2)
    short = rng.normal([0.3, 1.2, 0.3], 0.2, (30, 3))
    tall = short * (1.95 / 1.5)  # scaling about the ground origin lifts and widens the hull
    common = common_reachable(short, tall)
    assert 0 < common.volume_m3 < min(ConvexHull(short).volume, ConvexHull(tall).volume)
    with pytest.raises(RequestError):
        common_reachable(np.zeros((3, 3)), short)
