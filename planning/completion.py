"""The unseen back of an object no primitive fits (a free-form mesh), by mirror symmetry.

A camera sees one side of an object; with a primitive (cylinder, box, sphere) the planner has
its back, but a mesh's model is only its visible points. Then the thumb has no surface to
oppose the fingers with, and the pre-shape is checked against nothing where the object's back
really is. Most everyday objects are close to symmetric about some vertical plane, so the
visible shell is reflected through a vertical plane facing the camera (after Bohg et al.,
"Mind the gap: robotic grasping under incomplete observation", ICRA 2011):

- "vertical" is the support plane's normal. Seen from above, from the camera, the points span
  a horizontal angle 2 alpha; the plane faces along the middle of that angle (d, away from
  the camera).
- Its depth: a round object is as deep as it is wide. A circle of radius r whose centre is D
  from the camera spans 2 alpha with r = D sin(alpha), and its nearest point is D - r away,
  so the centre is at D = rho / (1 - sin(alpha)), rho being the nearest point's horizontal
  distance (percentiles of the angles and distances, not extremes: stray points). Angles,
  not widths: a close camera sees less than half a round object (its rim lies r^2 / D in
  front of the centre), and a width-based guess falls short by that much.
- Never nearer than the 90th percentile of the side points' depths along d: an object
  elongated along the view shows its sides far behind its nearest point, and mirroring them
  in front of the seen surface would contradict the view. Only the sides (normals within
  `SIDE_MAX_ELEVATION_DEG` of horizontal) count: a top seen from above reaches to the
  object's far edge, and its far half mirrors onto its near half, which the camera saw too.
  Counted in, a cylinder's top pushed the plane up to 13 mm behind its axis (the more so the
  less of its side was in view).
- The reflection keeps each point's height and its position across the view.
- With the wrist fixed, the object cannot reach into the hand: mirrored points behind the
  palm's front are pressed onto it, facing the palm.

Pure: arrays in, arrays out, in whatever frame the inputs share.
"""

from __future__ import annotations

import numpy as np

from perception.types import AABB, Plane

# Fewer visible points than this say too little of a shape to mirror it.
MIN_POINTS = 20
# Of the points' depths along the view, this percentile bounds the plane's (module docstring).
DEPTH_PERCENTILE = 90.0
# The silhouette's angular extent from these percentiles of the points' angles (stray points).
EDGE_PERCENTILES = (1.0, 99.0)
# Points whose normal rises more than this above the horizontal are top, not side.
SIDE_MAX_ELEVATION_DEG = 45.0


def mirror_plane(
    points: np.ndarray,
    camera_origin: np.ndarray,
    up: np.ndarray,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(a point on the plane, its unit normal d pointing away from the camera), or None when
    the view is (nearly) straight down the support's normal, with no horizontal direction to
    mirror along, or there are too few points. Without `normals`, every point counts as side
    for the depth floor."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < MIN_POINTS:
        return None
    camera = np.asarray(camera_origin, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    v = pts - camera
    h = v - np.outer(v @ up, up)  # horizontal offsets from the camera
    mean_h = h.mean(axis=0)
    norm = float(np.linalg.norm(mean_h))
    if norm < 0.2 * float(np.linalg.norm(v.mean(axis=0))):  # within ~80 deg of straight down
        return None
    e1 = mean_h / norm
    e2 = np.cross(up, e1)
    angle = np.arctan2(h @ e2, h @ e1)
    lo, hi = np.percentile(angle, EDGE_PERCENTILES)
    alpha = min(0.5 * float(hi - lo), np.pi / 2 - 0.05)
    mid = 0.5 * float(hi + lo)
    d = np.cos(mid) * e1 + np.sin(mid) * e2
    depth = h @ d
    rho = float(np.percentile(depth, EDGE_PERCENTILES[0]))  # the nearest, but a stray point
    centre_range = rho / (1.0 - np.sin(alpha))
    side = np.ones(len(pts), dtype=bool)
    if normals is not None:
        rise = np.asarray(normals, dtype=np.float64) @ up
        side = rise < np.sin(np.radians(SIDE_MAX_ELEVATION_DEG))
    floor = float(np.percentile(depth[side] if side.any() else depth, DEPTH_PERCENTILE))
    return camera + max(centre_range, floor) * d, d


def mirrored_completion(
    points: np.ndarray,
    normals: np.ndarray,
    camera_origin: np.ndarray,
    plane: Plane | None,
    palm_limit_x: float | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The visible points and normals followed by their mirror images ((2n, 3) each), or None
    when no mirror plane can be placed (no support plane, a view from straight above, too few
    points): the caller keeps the visible points alone."""
    if plane is None:
        return None
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    found = mirror_plane(pts, camera_origin, plane.normal, nrm)
    if found is None:
        return None
    origin, d = found
    behind = (origin - pts) @ d  # how far each point lies in front of the plane
    back = pts + 2.0 * behind[:, None] * d
    back_n = nrm - 2.0 * (nrm @ d)[:, None] * d
    if palm_limit_x is not None:
        inside = back[:, 0] < palm_limit_x
        back[inside, 0] = palm_limit_x
        back_n[inside] = (-1.0, 0.0, 0.0)
    return np.vstack([pts, back]), np.vstack([nrm, back_n])


def completed_extent(
    points: np.ndarray,
    normals: np.ndarray,
    camera_origin: np.ndarray,
    plane: Plane | None,
    palm_limit_x: float | None = None,
) -> AABB | None:
    """The axis-aligned box of the completed object (seen points and their mirror images), or
    None when no mirror plane can be placed. A free-form object's box of seen points alone
    is its near half: its centre lies toward the camera by about half the object's depth
    (9-15 mm on the extended set's bars and meshes, against 1-8 mm for this box). The box
    reaches down to the support plane."""
    done = mirrored_completion(points, normals, camera_origin, plane, palm_limit_x)
    if done is None:
        return None
    assert plane is not None  # mirrored_completion places no mirror plane without one
    # The object stands on the support plane: its feet are there too, however little of its
    # lower part the camera saw (fingers closed in front of it hide it on a replan).
    pts = done[0]
    n = np.asarray(plane.normal, dtype=np.float64)
    feet = pts - np.outer(plane.signed_distance(pts), n) / float(n @ n)
    return AABB.of_points(np.vstack([pts, feet]))
