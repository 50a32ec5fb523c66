"""Action spaces (paper Sec. 4.1): the Delaunay "goal hull" of one hand's example actions.

API (stable; the splicer and the server use it):

- The character frame is `core.clip`'s (origin at the root's ground projection, yaw-only heading,
  +Z forward, +X left); ``clip_character_frame(clip, frame, partition)`` gives it for one frame.
- ``apex_hand_position(example, partition, hand)``: the hand joint's position at the example's apex
  frame, in that frame's character frame: one vertex.
- ``ActionSpace.from_examples(examples, partition, hand)`` / ``ActionSpace.from_action(action,
  partition)``: vertex i is example i (same order as ``action.examples``), so the weights the
  blending solvers return index the examples directly.
- ``ActionSpace(hand, vertices)``: the same from precomputed points, e.g. the examples' hands
  measured in a splice context.
- ``space.contains(points) -> bool | (N,) bool``, ``space.find_tetrahedron(p) -> int`` (simplex
  index, -1 outside), ``space.nearest_tetrahedron(p)`` (the enclosing one, else the one at the
  nearest hull point), ``space.tetrahedron_vertices(t) -> (4,) vertex indices``,
  ``space.barycentric(p, t) -> (4,)`` weights of those vertices (sum 1; negative outside),
  ``space.nearest_reachable(p) -> (point (3,), distance_m)`` (p itself when inside, else the
  closest point of the hull surface), ``space.transformed(rotation_quat, pivot)`` (rigidly rotated
  hull, for the second hand: rotate by the pelvis displacement Pq that the first hand's task
  causes, about the pelvis), ``space.scaled(factor)`` (another character height, about the
  character-frame origin), ``space.bounds -> (2, 3)`` [min, max], ``space.to_dict()`` ->
  ``{"hand", "vertices", "tetrahedra", "bounds"}`` (JSON-ready lists), ``space.depth(points)``
  (signed distance to the hull surface: positive inside).

Degenerate inputs (fewer than 4 examples, all apexes coplanar/collinear) raise
``DegenerateActionSpaceError``: a hull with no volume cannot enclose targets, and silently
"joggling" the points would invent reach directions the examples do not have.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
from scipy.spatial import ConvexHull, Delaunay, QhullError

from motionsplice.core import quat
from motionsplice.core.body_partition import BodyPartition, hip_joints
from motionsplice.core.clip import Clip, character_frame_from_hips, to_character_frame
from motionsplice.data.database import Action, ActionExample
from motionsplice.errors import MotionspliceError

# relative size below which a hull has no volume (coplanar apexes)
_FLAT_TOLERANCE = 1e-6


class DegenerateActionSpaceError(MotionspliceError):
    """Examples whose apex positions span no volume (fewer than 4, or coplanar)."""

    code = "action_space_degenerate"


# -- the character frame ---------------------------------------------------------------------------


def clip_character_frame(clip: Clip, frame: int, partition: BodyPartition) -> tuple[np.ndarray, np.ndarray]:
    """The character frame (origin, heading) of one frame of a clip."""
    pos = clip.slice(frame, frame + 1).global_positions()[0]
    left, right = hip_joints(partition, clip.skeleton.parents)
    return character_frame_from_hips(clip.root_pos[frame], pos[left], pos[right])


def apex_hand_position(example: ActionExample, partition: BodyPartition, hand: str, effector=None) -> np.ndarray:
    """The effector's position (3,) at the example's apex frame, in that frame's character frame: one vertex.

    effector: a `contact.Effector` (default: the hand joint itself, the wrist).
    """
    clip = example.clip
    if not 0 <= example.apex_frame < clip.num_frames:
        raise DegenerateActionSpaceError(
            f"example {example.source!r}: apex frame {example.apex_frame} outside its {clip.num_frames} frames"
        )
    frame = example.apex_frame
    pos, rot = clip.slice(frame, frame + 1).global_transforms()
    left, right = hip_joints(partition, clip.skeleton.parents)
    origin, heading = character_frame_from_hips(clip.root_pos[frame], pos[0, left], pos[0, right])
    point = pos[0, partition.hand(hand)] if effector is None else effector.positions(pos, rot)[0]
    return to_character_frame(point, origin, heading)


def apex_points(examples: Sequence[ActionExample], partition: BodyPartition, hand: str, effector=None) -> np.ndarray:
    """(K, 3) `apex_hand_position` of many examples of one rig, in one FK pass over their apex frames."""
    examples = list(examples)
    if not examples:
        return np.zeros((0, 3))
    skeleton = examples[0].clip.skeleton
    if not all(e.clip.skeleton is skeleton and e.clip.local_translation is None for e in examples):
        return np.array([apex_hand_position(e, partition, hand, effector) for e in examples]).reshape(-1, 3)
    for e in examples:
        if not 0 <= e.apex_frame < e.clip.num_frames:
            raise DegenerateActionSpaceError(
                f"example {e.source!r}: apex frame {e.apex_frame} outside its {e.clip.num_frames} frames"
            )
    apex = Clip(
        skeleton,
        np.array([e.clip.root_pos[e.apex_frame] for e in examples]),
        np.array([e.clip.local_rot[e.apex_frame] for e in examples]),
        examples[0].clip.fps,
    )
    pos, rot = apex.global_transforms()
    left, right = hip_joints(partition, skeleton.parents)
    origin, heading = character_frame_from_hips(apex.root_pos, pos[:, left], pos[:, right])
    point = pos[:, partition.hand(hand)] if effector is None else effector.positions(pos, rot)
    return to_character_frame(point, origin, heading)


# -- geometry helpers ------------------------------------------------------------------------------


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point to p (3,) on each triangle (a, b, c each (M, 3)) -> (M, 3).

    Ericson, Real-Time Collision Detection, 5.1.5, vectorised over triangles.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_face = vb / denom
        w_face = vc / denom
        out = a + ab * v_face[:, None] + ac * w_face[:, None]
        # edge regions (overwrite in order; the tests below are mutually exclusive regions)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out = np.where(on_bc[:, None], b + (c - b) * t_bc[:, None], out)
        t_ac = d2 / (d2 - d6)
        on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(on_ac[:, None], a + ac * t_ac[:, None], out)
        t_ab = d1 / (d1 - d3)
        on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(on_ab[:, None], a + ab * t_ab[:, None], out)
    # vertex regions
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out


def barycentric_weights(p: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (4,) of p (3,) in the tetrahedron corners (4, 3); sum to 1.

    Raises DegenerateActionSpaceError for a flat tetrahedron.
    """
    corners = np.asarray(corners, dtype=float)
    basis = (corners[1:] - corners[0]).T  # (3, 3): columns v1-v0, v2-v0, v3-v0
    try:
        tail = np.linalg.solve(basis, np.asarray(p, dtype=float) - corners[0])
    except np.linalg.LinAlgError:
        raise DegenerateActionSpaceError("tetrahedron has no volume") from None
    return np.concatenate([[1.0 - tail.sum()], tail])


# -- the action space ------------------------------------------------------------------------------


class ActionSpace:
    """The goal hull of one hand's examples: Delaunay tetrahedra over apex hand positions.

    vertices (N, 3) are in the character frame; vertex i belongs to example i.
    """

    def __init__(self, hand: str, vertices: np.ndarray, sources: Sequence[str] | None = None):
        if hand not in ("left", "right"):
            raise DegenerateActionSpaceError(f"hand must be 'left' or 'right', got {hand!r}")
        vertices = np.asarray(vertices, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise DegenerateActionSpaceError(f"vertices must be (N, 3), got {vertices.shape}")
        if not np.all(np.isfinite(vertices)):
            raise DegenerateActionSpaceError("vertices must be finite")
        if len(vertices) < 4:
            raise DegenerateActionSpaceError(
                f"{hand} hand: {len(vertices)} examples cannot span a volume (need at least 4)"
            )
        centred = vertices - vertices.mean(axis=0)
        singular = np.linalg.svd(centred, compute_uv=False)
        if singular[-1] <= _FLAT_TOLERANCE * max(singular[0], 1e-12):
            raise DegenerateActionSpaceError(
                f"{hand} hand: the {len(vertices)} apex positions are coplanar (no volume to reach into)"
            )
        try:
            self._delaunay = Delaunay(vertices)
        except QhullError as e:
            raise DegenerateActionSpaceError(f"{hand} hand: Delaunay failed: {e}") from None
        self.hand = hand
        self.vertices = vertices
        self.sources = tuple(sources) if sources is not None else tuple(f"v{i}" for i in range(len(vertices)))
        self.tetrahedra = np.asarray(self._delaunay.simplices, dtype=np.int64)  # (T, 4)
        self.hull_triangles = np.asarray(self._delaunay.convex_hull, dtype=np.int64)  # (M, 3)
        hull = ConvexHull(vertices)
        self.facet_normals = hull.equations[:, :3]  # outward unit normals
        self.facet_offsets = hull.equations[:, 3]
        self._query_scale = 1.0  # `scaled` hulls locate points in the unscaled triangulation

    # -- construction --------------------------------------------------------------------------
    def archive_fields(self) -> dict:
        """What `from_archive_fields` rebuilds this hull from (a database archive's extras)."""
        return {"hand": self.hand, "vertices": self.vertices, "sources": self.sources}

    @classmethod
    def from_archive_fields(cls, hand: str, vertices: np.ndarray, sources: Sequence[str]) -> ActionSpace:
        return cls(hand, vertices, sources)

    @classmethod
    def from_examples(
        cls, examples: Sequence[ActionExample], partition: BodyPartition, hand: str, effector=None
    ) -> ActionSpace:
        vertices = apex_points(examples, partition, hand, effector)
        return cls(hand, vertices, [e.source for e in examples])

    @classmethod
    def from_action(cls, action: Action, partition: BodyPartition, effector=None) -> ActionSpace:
        return cls.from_examples(action.examples, partition, action.hand, effector)

    # -- queries -------------------------------------------------------------------------------
    @property
    def num_vertices(self) -> int:
        return len(self.vertices)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3): per-axis minimum and maximum of the vertices."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def volume_m3(self) -> float:
        """The hull's volume: the sum of its tetrahedra's."""
        v = self.vertices[self.tetrahedra]  # (T, 4, 3)
        edges = v[:, 1:] - v[:, :1]
        return float(np.abs(np.linalg.det(edges)).sum() / 6.0)

    @property
    def thickness_m(self) -> float:
        """The hull's width across its thinnest facet direction (small: a sliver)."""
        heights = self.vertices @ self.facet_normals.T  # (V, M)
        return float((heights.max(axis=0) - heights.min(axis=0)).min())

    def contains(self, points: np.ndarray) -> bool | np.ndarray:
        """Whether each point (3,) or (N, 3) lies inside the hull (boundary counts as inside)."""
        pts = np.asarray(points, dtype=float)
        inside = self._delaunay.find_simplex(pts.reshape(-1, 3) / self._query_scale) >= 0
        return bool(inside[0]) if pts.ndim == 1 else inside

    def find_tetrahedron(self, p: np.ndarray) -> int:
        """Index of the tetrahedron holding p (3,), or -1 when p is outside the hull."""
        return int(self._delaunay.find_simplex(np.asarray(p, dtype=float).reshape(1, 3) / self._query_scale)[0])

    def tetrahedron_vertices(self, tetra: int) -> np.ndarray:
        """(4,) vertex (= example) indices of a tetrahedron."""
        if not 0 <= tetra < len(self.tetrahedra):
            raise DegenerateActionSpaceError(f"no tetrahedron {tetra} (hull has {len(self.tetrahedra)})")
        return self.tetrahedra[tetra]

    def barycentric(self, p: np.ndarray, tetra: int) -> np.ndarray:
        """Barycentric weights (4,) of p in a tetrahedron, in tetrahedron_vertices(tetra) order."""
        return barycentric_weights(p, self.vertices[self.tetrahedron_vertices(tetra)])

    def nearest_tetrahedron(self, p: np.ndarray) -> int:
        """The tetrahedron holding p, or for outside points the one holding its nearest hull point."""
        tetra = self.find_tetrahedron(p)
        if tetra >= 0:
            return tetra
        near, _ = self.nearest_reachable(p)
        tetra = self.find_tetrahedron(near)
        if tetra >= 0:
            return tetra
        # the projection sits on a face within rounding: take the tetrahedron with the least negative weight
        weights = np.array([self.barycentric(near, t).min() for t in range(len(self.tetrahedra))])
        return int(np.argmax(weights))

    def nearest_reachable(self, p: np.ndarray) -> tuple[np.ndarray, float]:
        """(point, distance_m): p itself when inside, else the closest point of the hull surface."""
        p = np.asarray(p, dtype=float).reshape(3)
        if self.contains(p):
            return p.copy(), 0.0
        tri = self.hull_triangles
        cand = closest_points_on_triangles(
            p, self.vertices[tri[:, 0]], self.vertices[tri[:, 1]], self.vertices[tri[:, 2]]
        )
        dist = np.linalg.norm(cand - p, axis=1)
        best = int(np.argmin(dist))
        return cand[best], float(dist[best])

    def depth(self, points: np.ndarray) -> float | np.ndarray:
        """Signed distance to the hull surface: positive inside (how deep), negative outside."""
        pts = np.asarray(points, dtype=float)
        flat = pts.reshape(-1, 3)
        # for a convex hull, the distance of an inside point to the surface is its least facet distance
        inside_depth = -(flat @ self.facet_normals.T + self.facet_offsets).max(axis=1)
        out = inside_depth.copy()
        for i in np.nonzero(inside_depth < 0)[0]:
            out[i] = -self.nearest_reachable(flat[i])[1]
        return float(out[0]) if pts.ndim == 1 else out

    # -- derived spaces ------------------------------------------------------------------------
    def transformed(self, rotation_quat: np.ndarray, pivot: np.ndarray | None = None) -> ActionSpace:
        """The hull rotated by rotation_quat (x, y, z, w) about pivot (3,; default the origin).

        For the second hand: rotate by the pelvis displacement Pq the first hand's task causes,
        about the pelvis position (paper Sec. 4.1, Fig. 5). Rigid motions keep the Delaunay
        property, so the tetrahedra stay the same up to ties.
        """
        pivot = np.zeros(3) if pivot is None else np.asarray(pivot, dtype=float).reshape(3)
        q = quat.normalize(np.asarray(rotation_quat, dtype=float).reshape(4))
        moved = quat.rotate(q, self.vertices - pivot) + pivot
        return ActionSpace(self.hand, moved, self.sources)

    def scaled(self, factor: float) -> ActionSpace:
        """The hull of a character scaled by factor (about the character-frame origin on the ground)."""
        if not factor > 0:
            raise DegenerateActionSpaceError(f"scale factor must be positive, got {factor}")
        # a uniform scale keeps the Delaunay tetrahedra and the facets' normals: no rebuild (another
        # height costs a multiplication); points are located in the unscaled triangulation
        out = copy.copy(self)
        out.vertices = self.vertices * float(factor)
        out.facet_offsets = self.facet_offsets * float(factor)
        out._query_scale = self._query_scale * float(factor)
        return out

    def sample_interior(self, count: int, seed: int, margin_m: float = 0.0) -> np.ndarray:
        """Seeded uniform points inside the hull, at least margin_m from its surface (rejection sampling).

        Raises DegenerateActionSpaceError when the hull is too thin for the margin (a few of CMU's
        punches span only centimetres), instead of drawing forever.
        """
        rng = np.random.default_rng(seed)
        lo, hi = self.bounds
        out: list[np.ndarray] = []
        for _ in range(200):  # batches of candidates; the inside depth is the least facet distance
            points = rng.uniform(lo, hi, size=(max(64, 4 * count), 3))
            depth = -(points @ self.facet_normals.T + self.facet_offsets).max(axis=1)
            out.extend(points[depth >= margin_m])
            if len(out) >= count:
                return np.array(out[:count])
        raise DegenerateActionSpaceError(
            f"{self.hand} hull has too little room for points {margin_m} m inside its surface"
        )

    def to_dict(self) -> dict:
        return {
            "hand": self.hand,
            "vertices": self.vertices.tolist(),
            "tetrahedra": self.tetrahedra.tolist(),
            "bounds": self.bounds.tolist(),
        }

    def __repr__(self) -> str:
        tetras = len(self.tetrahedra)
        return f"ActionSpace(hand={self.hand!r}, vertices={self.num_vertices}, tetrahedra={tetras})"
