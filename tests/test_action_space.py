"""Action spaces (Sec. 4.1): character frame, Delaunay goal hull, containment, barycentric, nearest point.

Real data: the hand positions of CMU 143_23 (punching) and 79_38 (drinking), checked against
brute force (scipy's ConvexHull facets, a QP over the vertices) on seeded random points.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from motionsplice.core import quat
from motionsplice.core.body_partition import partition_skeleton
from motionsplice.core.clip import Clip, from_character_frame, to_character_frame
from motionsplice.core.clip import character_frame as clip_frames
from motionsplice.core.clip import character_frame_from_hips as character_frame
from motionsplice.data.database import ActionExample
from motionsplice.errors import MotionspliceError
from motionsplice.method.action_space import (
    ActionSpace,
    DegenerateActionSpaceError,
    apex_hand_position,
    barycentric_weights,
    clip_character_frame,
    closest_points_on_triangles,
)
from scipy.optimize import minimize
from scipy.signal import find_peaks
from scipy.spatial import ConvexHull


@pytest.fixture(scope="module")
def punch(cmu_clips) -> Clip:
    return cmu_clips["143_23"].slice(1).resample(60.0)


@pytest.fixture(scope="module")
def partition(punch):
    return partition_skeleton(punch.skeleton)


@pytest.fixture(scope="module")
def punch_apexes(punch, partition) -> dict[str, np.ndarray]:
    """Frames of full extension (shoulder-to-wrist distance peaks) of each hand's punches."""
    pos = punch.global_positions()
    out = {}
    for hand in ("left", "right"):
        extension = np.linalg.norm(pos[:, partition.hand(hand)] - pos[:, partition.shoulder(hand)], axis=1)
        peaks, _ = find_peaks(extension, prominence=0.1, distance=20)
        out[hand] = peaks[extension[peaks] > 0.9 * extension.max()]
    return out


@pytest.fixture(scope="module")
def real_space(cmu_clips, partition) -> ActionSpace:
    """Right-hand space over every 4th frame of the punching and drinking clips (real hand positions)."""
    examples = []
    for name in ("143_23", "79_38"):
        clip = cmu_clips[name].slice(1).resample(60.0)
        examples += [ActionExample(clip, f, f"{name}@{f}") for f in range(0, clip.num_frames, 4)]
    return ActionSpace.from_examples(examples, partition, "right")


# -- character frame -------------------------------------------------------------------------------


def test_punch_apexes_are_in_front_and_on_their_side(punch, partition, punch_apexes):
    for hand in ("left", "right"):
        assert len(punch_apexes[hand]) >= 4
        apex = np.array(
            [apex_hand_position(ActionExample(punch, int(f), "p"), partition, hand) for f in punch_apexes[hand]]
        )
        assert np.all(apex[:, 2] > 0.35), apex  # +Z is forward: punches go there
        assert np.all((apex[:, 1] > 1.0) & (apex[:, 1] < 1.6))  # at chest/head height
    left = [apex_hand_position(ActionExample(punch, int(f), "p"), partition, "left") for f in punch_apexes["left"]]
    right = [apex_hand_position(ActionExample(punch, int(f), "p"), partition, "right") for f in punch_apexes["right"]]
    assert np.mean(np.array(left)[:, 0]) > np.mean(np.array(right)[:, 0]) + 0.1  # +X is the left


def test_character_frame_matches_clip_and_walk_goes_forward(cmu_clips):
    walk = cmu_clips["16_21"].slice(1).resample(60.0)
    part = partition_skeleton(walk.skeleton)
    origins, headings = clip_frames(walk, part)
    for frame in (0, 40, 120):
        origin, heading = clip_character_frame(walk, frame, part)
        np.testing.assert_allclose(origin, origins[frame], atol=1e-12)
        assert quat.angle_between(heading, headings[frame]) < 1e-6  # arccos near 1: ~1e-8 resolution
        assert origin[1] == 0.0
    # one second later the root is ahead (+Z) in frame 0's character frame, barely sideways
    origin, heading = clip_character_frame(walk, 0, part)
    ahead = to_character_frame(walk.root_pos[60], origin, heading)
    assert ahead[2] > 0.8 and abs(ahead[0]) < 0.2 * ahead[2]
    np.testing.assert_allclose(from_character_frame(ahead, origin, heading), walk.root_pos[60], atol=1e-12)


def test_character_frame_is_yaw_only():
    origin, heading = character_frame(np.array([1.0, 0.9, 2.0]), np.array([1.2, 1.0, 2.1]), np.array([0.8, 0.8, 1.9]))
    np.testing.assert_allclose(origin, [1.0, 0.0, 2.0])
    assert abs(heading[0]) < 1e-12 and abs(heading[2]) < 1e-12
    left = quat.rotate(heading, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(left[[0, 2]] / np.linalg.norm(left[[0, 2]]), np.array([0.4, 0.2]) / np.hypot(0.4, 0.2))


# -- hull queries against brute force --------------------------------------------------------------


def test_real_hull_contains_matches_convex_hull_facets(real_space):
    hull = ConvexHull(real_space.vertices)
    assert real_space.num_vertices > 150 and len(real_space.tetrahedra) > 300
    rng = np.random.default_rng(0)
    lo, hi = real_space.bounds
    points = rng.uniform(lo - 0.05, hi + 0.05, size=(2000, 3))
    signed = (points @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1)
    clear = np.abs(signed) > 1e-6
    assert clear.sum() > 1900 and 100 < np.sum(signed < 0) < 1900
    np.testing.assert_array_equal(real_space.contains(points[clear]), signed[clear] < 0)
    assert real_space.contains(points[0]) == (signed[0] < 0)
    np.testing.assert_allclose(
        real_space.depth(points[clear & (signed < 0)]), -signed[clear & (signed < 0)], atol=1e-12
    )


def test_find_tetrahedron_and_barycentric_reconstruct_the_point(real_space):
    rng = np.random.default_rng(1)
    lo, hi = real_space.bounds
    checked = 0
    for p in rng.uniform(lo, hi, size=(300, 3)):
        tetra = real_space.find_tetrahedron(p)
        if tetra < 0:
            assert not real_space.contains(p)
            continue
        checked += 1
        verts = real_space.tetrahedron_vertices(tetra)
        w = real_space.barycentric(p, tetra)
        assert w.shape == (4,) and abs(w.sum() - 1) < 1e-12
        assert w.min() > -1e-8  # the enclosing tetrahedron
        np.testing.assert_allclose(w @ real_space.vertices[verts], p, atol=1e-9)
    assert checked > 30


def test_barycentric_outside_has_a_negative_weight():
    corners = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_allclose(barycentric_weights([0.25, 0.25, 0.25], corners), [0.25] * 4)
    w = barycentric_weights([1.0, 1.0, 0.0], corners)
    assert w.min() < 0 and abs(w.sum() - 1) < 1e-12
    with pytest.raises(DegenerateActionSpaceError):
        barycentric_weights([0.1, 0.1, 0.0], np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]))


def _qp_nearest(vertices: np.ndarray, p: np.ndarray) -> float:
    """Brute force: distance from p to the convex hull of vertices, as a QP over convex weights."""
    n = len(vertices)
    res = minimize(
        lambda lam: float(np.sum((lam @ vertices - p) ** 2)),
        np.full(n, 1.0 / n),
        jac=lambda lam: 2.0 * vertices @ (lam @ vertices - p),
        method="SLSQP",
        bounds=[(0.0, 1.0)] * n,
        constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1.0, "jac": lambda lam: np.ones(n)}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    return float(np.sqrt(res.fun))


def test_nearest_reachable_matches_qp(real_space):
    hull = ConvexHull(real_space.vertices)
    vertices = real_space.vertices[hull.vertices]
    rng = np.random.default_rng(2)
    centre = real_space.vertices.mean(axis=0)
    for _ in range(8):
        direction = rng.normal(size=3)
        p = centre + direction / np.linalg.norm(direction) * rng.uniform(0.6, 1.5)
        if real_space.contains(p):
            continue
        point, distance = real_space.nearest_reachable(p)
        np.testing.assert_allclose(np.linalg.norm(point - p), distance, atol=1e-12)
        assert distance == pytest.approx(_qp_nearest(vertices, p), abs=2e-5)
        assert (hull.equations[:, :3] @ point + hull.equations[:, 3]).max() < 1e-9  # on the hull
    inside = real_space.vertices.mean(axis=0)
    assert real_space.contains(inside)
    point, distance = real_space.nearest_reachable(inside)
    assert distance == 0.0 and np.array_equal(point, inside)


def test_nearest_tetrahedron_outside_holds_the_nearest_point(real_space):
    far = real_space.bounds[1] + np.array([0.3, 0.2, 0.1])
    assert real_space.find_tetrahedron(far) == -1
    tetra = real_space.nearest_tetrahedron(far)
    near, _ = real_space.nearest_reachable(far)
    assert real_space.barycentric(near, tetra).min() > -1e-7


def test_closest_points_on_triangles_matches_dense_sampling():
    rng = np.random.default_rng(3)
    a, b, c = (rng.normal(size=(50, 3)) for _ in range(3))
    p = rng.normal(size=3) * 2
    got = closest_points_on_triangles(p, a, b, c)
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    for i in range(50):
        samples = a[i] + u[:, None] * (b[i] - a[i]) + v[:, None] * (c[i] - a[i])
        best = np.linalg.norm(samples - p, axis=1).min()
        exact = np.linalg.norm(got[i] - p)
        assert exact <= best + 1e-12
        assert exact > best - 0.02 * np.linalg.norm(b[i] - a[i]) - 0.02 * np.linalg.norm(c[i] - a[i])


# -- derived spaces --------------------------------------------------------------------------------


def test_transformed_rotates_about_the_pivot(real_space):
    pivot = np.array([0.0, 1.0, 0.0])
    q = quat.from_rotvec(np.array([0.1, 0.6, -0.2]))
    moved = real_space.transformed(q, pivot)
    np.testing.assert_allclose(moved.vertices, quat.rotate(q, real_space.vertices - pivot) + pivot, atol=1e-12)
    rng = np.random.default_rng(4)
    lo, hi = real_space.bounds
    points = rng.uniform(lo, hi, size=(300, 3))
    depth = real_space.depth(points)
    clear = np.abs(depth) > 1e-6
    np.testing.assert_array_equal(moved.contains(quat.rotate(q, points[clear] - pivot) + pivot), depth[clear] > 0)


def test_scaled_scales_about_the_ground_origin(real_space):
    bigger = real_space.scaled(1.2)
    np.testing.assert_allclose(bigger.bounds, real_space.bounds * 1.2)
    centre = real_space.vertices.mean(axis=0)
    assert bigger.contains(centre * 1.2)
    assert not bigger.contains(real_space.bounds[1] * 1.2 + 0.01)
    with pytest.raises(DegenerateActionSpaceError):
        real_space.scaled(0.0)


def test_to_dict_is_json_ready(real_space):
    data = json.loads(json.dumps(real_space.to_dict()))
    assert set(data) == {"hand", "vertices", "tetrahedra", "bounds"}
    assert data["hand"] == "right"
    assert len(data["vertices"]) == real_space.num_vertices
    assert all(len(t) == 4 for t in data["tetrahedra"])
    assert np.max(data["tetrahedra"]) < real_space.num_vertices


def test_punch_space_of_four_apexes_is_one_tetrahedron(punch, partition, punch_apexes):
    examples = [ActionExample(punch, int(f), f"punch@{f}") for f in punch_apexes["left"][:4]]
    space = ActionSpace.from_examples(examples, partition, "left")
    assert space.tetrahedra.shape == (1, 4)
    assert space.contains(space.vertices.mean(axis=0))
    assert space.sources[0].startswith("punch@")


# -- degenerate inputs -----------------------------------------------------------------------------


def test_degenerate_inputs_raise_clear_errors():
    with pytest.raises(DegenerateActionSpaceError, match="at least 4"):
        ActionSpace("left", np.eye(3))
    flat = np.random.default_rng(5).normal(size=(10, 3))
    flat[:, 1] = 1.2
    with pytest.raises(DegenerateActionSpaceError, match="coplanar"):
        ActionSpace("left", flat)
    with pytest.raises(DegenerateActionSpaceError, match="hand"):
        ActionSpace("middle", np.random.default_rng(6).normal(size=(10, 3)))
    with pytest.raises(DegenerateActionSpaceError, match="finite"):
        ActionSpace("left", np.full((5, 3), np.nan))
    assert issubclass(DegenerateActionSpaceError, MotionspliceError)


def test_apex_outside_clip_is_an_error(punch, partition):
    with pytest.raises(DegenerateActionSpaceError, match="apex frame"):
        apex_hand_position(ActionExample(punch, punch.num_frames, "late"), partition, "left")
