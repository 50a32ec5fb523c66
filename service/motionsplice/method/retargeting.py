"""Retargeting to another character height (paper Sec. 5.1, Fig. 8; DESIGN.md Sec. 9).

A taller or shorter character is the same rig scaled uniformly: bone offsets, end sites and the
root's translation scale by ``height / database height``; rotations are unchanged. Everything
measured in the character frame (action-space hulls, targets) scales with it, about the
character-frame origin on the ground.

Targets two characters can both reach lie in the intersection of their goal hulls. Both hulls
are convex (a Delaunay tetrahedralisation covers its points' convex hull), so the intersection is
convex too and computed exactly by half-space intersection: `common_reachable`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from motionsplice.core.clip import Clip
from motionsplice.data.database import MotionDatabase
from motionsplice.errors import RequestError


def height_scale(skeleton_height_m: float, height_m: float) -> float:
    """Uniform factor that turns a rig of `skeleton_height_m` into one of `height_m`."""
    if not (np.isfinite(height_m) and height_m > 0):
        raise RequestError(f"height_m must be a positive number of metres, got {height_m}")
    if not (np.isfinite(skeleton_height_m) and skeleton_height_m > 0):
        raise RequestError(f"the database skeleton has no usable height ({skeleton_height_m})")
    return float(height_m) / float(skeleton_height_m)


def scale_clip(clip: Clip, factor: float) -> Clip:
    """The clip on a uniformly scaled rig: offsets, end sites, root and joint translations."""
    if factor == 1.0:
        return clip
    scaled = getattr(clip, "scaled", None)
    if callable(scaled):  # clip.py's own operation when it has one
        return scaled(factor)
    lt = None if clip.local_translation is None else clip.local_translation * factor
    return clip.with_(skeleton=clip.skeleton.scaled(factor), root_pos=clip.root_pos * factor, local_translation=lt)


def scale_database(db: MotionDatabase, factor: float) -> MotionDatabase:
    """A view of the database for another height: every clip scaled, contacts/apexes/ids kept."""
    if factor == 1.0:
        return db
    locomotion = {
        k: replace(loco, clip=scale_clip(loco.clip, factor), speed_mps=loco.speed_mps * factor)
        for k, loco in db.locomotion.items()
    }
    actions = {
        hand: {
            k: replace(act, examples=[replace(ex, clip=scale_clip(ex.clip, factor)) for ex in act.examples])
            for k, act in per_hand.items()
        }
        for hand, per_hand in db.actions.items()
    }
    two_handed = [
        replace(
            s,
            left=scale_clip(s.left, factor),
            right=scale_clip(s.right, factor),
            both=scale_clip(s.both, factor),
        )
        for s in db.two_handed
    ]
    return replace(
        db,
        name=f"{db.name}@x{factor:.4f}",
        skeleton=db.skeleton.scaled(factor),
        locomotion=locomotion,
        actions=actions,
        two_handed=two_handed,
    )


def scale_locomotion(db: MotionDatabase, factor: float) -> MotionDatabase:
    """The database's skeleton and locomotion for another height; no action examples (a splicer's
    height view takes its action stacks and hulls from the base view, scaled: rotations are
    height-free). Cheap: a few clips, not every example."""
    if factor == 1.0:
        return db
    locomotion = {
        k: replace(loco, clip=scale_clip(loco.clip, factor), speed_mps=loco.speed_mps * factor)
        for k, loco in db.locomotion.items()
    }
    return replace(
        db,
        name=f"{db.name}@x{factor:.4f}",
        skeleton=db.skeleton.scaled(factor),
        locomotion=locomotion,
        actions={},
        two_handed=[],
    )


def _vertices(space) -> np.ndarray:
    """Hull points of an ActionSpace (its `vertices`) or an (N, 3) array."""
    pts = np.asarray(getattr(space, "vertices", space), dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4:
        raise RequestError(f"a goal hull needs at least 4 points in 3-D, got shape {pts.shape}")
    return pts


@dataclass(frozen=True, eq=False)
class CommonReachable:
    """Intersection of two goal hulls: the targets both characters can reach (character frame).

    vertices:   (N, 3) corners of the intersection polytope (empty when the hulls are disjoint)
    volume_m3:  its volume (0 when empty or flat)
    equations:  (M, 4) outward facets n.x + d <= 0 of both hulls (inside test)
    """

    vertices: np.ndarray
    volume_m3: float
    equations: np.ndarray = field(repr=False)

    @property
    def empty(self) -> bool:
        return self.volume_m3 <= 0.0

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Boolean per point (..., 3): inside both hulls."""
        p = np.asarray(points, dtype=float)
        return np.all(p @ self.equations[:, :3].T + self.equations[:, 3] <= tol, axis=-1)

    def sample(self, count: int, seed: int = 0) -> np.ndarray:
        """`count` deterministic points inside the intersection (rejection sampling in its box)."""
        if self.empty:
            return np.zeros((0, 3))
        rng = np.random.default_rng(seed)
        lo, hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        out: list[np.ndarray] = []
        have = 0
        while have < count:
            cand = rng.uniform(lo, hi, size=(max(4 * count, 64), 3))
            inside = cand[self.contains(cand)]
            out.append(inside)
            have += len(inside)
        return np.concatenate(out)[:count]


def common_reachable(space_a, space_b) -> CommonReachable:
    """Exact intersection of two convex goal hulls (ActionSpace or (N, 3) points) by half-spaces."""
    from scipy.optimize import linprog  # here: scipy.optimize is 0.15 s of a server's start, which never calls this

    eq = np.concatenate([ConvexHull(_vertices(space_a)).equations, ConvexHull(_vertices(space_b)).equations])
    # Chebyshev centre: the interior point deepest inside every facet (maximise r with n.x + d + r <= 0)
    norms = np.linalg.norm(eq[:, :3], axis=1)
    res = linprog(
        c=[0, 0, 0, -1],
        A_ub=np.hstack([eq[:, :3], norms[:, None]]),
        b_ub=-eq[:, 3],
        bounds=[(None, None)] * 3 + [(0, None)],
        method="highs",
    )
    if not res.success or res.x[3] <= 1e-9:
        return CommonReachable(np.zeros((0, 3)), 0.0, eq)
    try:
        corners = HalfspaceIntersection(eq, res.x[:3]).intersections
        volume = float(ConvexHull(corners).volume)
    except QhullError:  # a flat sliver: no volume to reach into
        return CommonReachable(np.zeros((0, 3)), 0.0, eq)
    return CommonReachable(corners, volume, eq)


def contains_both(space_a, space_b, points: np.ndarray) -> np.ndarray:
    """Boolean per point: reachable by both characters (inside both hulls)."""
    return common_reachable(space_a, space_b).contains(points)
