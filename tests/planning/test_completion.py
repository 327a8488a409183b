"""The mirrored completion of a mesh's unseen back (`planning.completion`).

Truth: analytic shapes that are symmetric about a vertical plane through their centre (a
standing cylinder, a sphere on the table), seen from a camera as a real one sees them (only the
points whose surface faces the camera, within the tangent cone); the completed back must lie on
the true surface and reach the true back. And properties of any cloud: the reflection moves
points only along the view (so the completion casts the silhouette the camera saw), never
toward the camera, and keeps normals unit length."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.types import Plane
from planning.completion import MIN_POINTS, completed_extent, mirror_plane, mirrored_completion

UP = np.array([0.0, 0.0, 1.0])
TABLE = Plane(UP.copy(), 0.0, 1000)  # z = 0, the free side up


def visible_cylinder(radius: float, height: float, camera: np.ndarray, centre_xy: np.ndarray):
    """Points and outward normals of a standing cylinder's side and top (base on z = 0) that
    the camera sees: facing it and not behind the tangent."""
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 180, endpoint=False), np.linspace(0, height, 40))
    radial = np.stack([np.cos(a.ravel()), np.sin(a.ravel()), np.zeros(a.size)], axis=1)
    side = np.column_stack([centre_xy + radius * radial[:, :2], z.ravel()])
    rr, tt = np.meshgrid(np.linspace(0.0, radius, 12)[1:], np.linspace(0, 2 * np.pi, 60))
    top = np.column_stack(
        [
            centre_xy[0] + (rr * np.cos(tt)).ravel(),
            centre_xy[1] + (rr * np.sin(tt)).ravel(),
            np.full(rr.size, height),
        ]
    )
    pts = np.vstack([side, top])
    nrm = np.vstack([radial, np.tile(UP, (len(top), 1))])
    facing = np.einsum("ij,ij->i", nrm, camera - pts) > 1e-9
    return pts[facing], nrm[facing]


CYLINDER_XY = np.array([0.3, -0.1])
# Standing cylinders and the cameras that see them.
CYLINDER_VIEWS = {
    "radius": st.floats(0.015, 0.04),
    "height": st.floats(0.05, 0.14),
    "azimuth": st.floats(-np.pi, np.pi),
    "distance": st.floats(0.15, 0.4),
    "elevation": st.floats(-0.05, 0.15),
}


def camera_around(centre_xy: np.ndarray, distance: float, azimuth: float, z: float):
    """A camera `distance` from centre_xy across the table, at `azimuth`, `z` up."""
    return np.array(
        [centre_xy[0] + distance * np.cos(azimuth), centre_xy[1] + distance * np.sin(azimuth), z]
    )


def cylinder_distance(p: np.ndarray, radius: float, height: float, centre_xy: np.ndarray):
    """Unsigned distance of points to the cylinder's surface (side, top, base)."""
    r = np.linalg.norm(p[:, :2] - centre_xy, axis=1)
    dr = r - radius
    dz = np.maximum(p[:, 2] - height, -p[:, 2])
    outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    return np.abs(outside + np.minimum(np.maximum(dr, dz), 0.0))


@settings(max_examples=40, deadline=None)
@given(**CYLINDER_VIEWS)
def test_a_standing_cylinders_mirrored_back_lies_on_the_cylinder(
    radius: float, height: float, azimuth: float, distance: float, elevation: float
) -> None:
    centre_xy = CYLINDER_XY
    camera = camera_around(CYLINDER_XY, distance, azimuth, height / 2 + elevation)
    pts, nrm = visible_cylinder(radius, height, camera, centre_xy)
    done = mirrored_completion(pts, nrm, camera, TABLE)
    assert done is not None
    all_pts, all_nrm = done
    np.testing.assert_array_equal(all_pts[: len(pts)], pts)  # the seen points stay as seen
    back = all_pts[len(pts) :]
    # The plane goes through the centre of a circle that spans the seen angle: for a
    # cylinder that is exact but for the 1st-percentile edges (a few per cent of r).
    assert cylinder_distance(back, radius, height, centre_xy).max() <= 0.05 * radius
    # ... and it covers the back: the completed cloud reaches the far side along the view.
    view = centre_xy - camera[:2]
    view /= np.linalg.norm(view)
    far = (all_pts[:, :2] - centre_xy) @ view
    assert far.max() >= radius * 0.85
    np.testing.assert_allclose(np.linalg.norm(all_nrm, axis=1), 1.0, atol=1e-9)
    # The mirrored normals of the side point outward of the cylinder, as the true ones do.
    side = back[:, 2] < height - 1e-6
    outward = back[side, :2] - centre_xy
    assert np.all(np.einsum("ij,ij->i", all_nrm[len(pts) :][side, :2], outward) > 0.0)


@settings(max_examples=30, deadline=None)
@given(
    radius=st.floats(0.02, 0.05), azimuth=st.floats(-np.pi, np.pi), distance=st.floats(0.15, 0.4)
)
def test_a_spheres_mirrored_back_lies_on_the_sphere(
    radius: float, azimuth: float, distance: float
) -> None:
    centre = np.array([0.1, 0.2, radius])  # resting on the table
    camera = centre + distance * np.array([np.cos(azimuth), np.sin(azimuth), 0.3])
    i = np.arange(2000) + 0.5
    phi, theta = np.arccos(1 - 2 * i / len(i)), np.pi * (1 + 5**0.5) * i
    n = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    p = centre + radius * n
    seen = np.einsum("ij,ij->i", n, camera - p) > 0.0
    done = mirrored_completion(p[seen], n[seen], camera, TABLE)
    assert done is not None
    back = done[0][int(seen.sum()) :]
    # Seen from above, the sphere's points span a horizontal angle from its equator and its
    # cap alike, and the plane lands within ~10 % of r of the centre (measured: median 4 %).
    assert np.abs(np.linalg.norm(back - centre, axis=1) - radius).max() <= 0.12 * radius


@settings(max_examples=40, deadline=None)
@given(**CYLINDER_VIEWS, hidden=st.floats(0.0, 0.7))
def test_the_completed_box_of_a_standing_cylinder_is_its_box(
    radius: float, height: float, azimuth: float, distance: float, elevation: float, hidden: float
) -> None:
    """The box of the completed cloud is the cylinder's own box, [c - r, c + r] across and
    [0, h] up, within the mirror's few per cent of r (measured: 2.2 % at most). With the lower
    `hidden` part of the cylinder out of view (fingers closed in front of it), the box still
    reaches down to the table. Seen from above, the top's far half does not push the mirror
    back: counted as side, it put the box's far face up to 0.44 r behind the cylinder's."""
    centre_xy = CYLINDER_XY
    camera = camera_around(CYLINDER_XY, distance, azimuth, height / 2 + elevation)
    pts, nrm = visible_cylinder(radius, height, camera, centre_xy)
    keep = pts[:, 2] >= hidden * height
    box = completed_extent(pts[keep], nrm[keep], camera, TABLE)
    assert box is not None
    truth_min = np.array([*(centre_xy - radius), 0.0])
    truth_max = np.array([*(centre_xy + radius), height])
    np.testing.assert_allclose(box.min, truth_min, atol=0.06 * radius)
    np.testing.assert_allclose(box.max, truth_max, atol=0.06 * radius)


def test_no_completed_box_without_a_support_plane_or_points() -> None:
    camera = np.array([0.0, 0.0, 0.1])
    pts, nrm = visible_cylinder(0.03, 0.1, camera, np.array([0.3, 0.0]))
    assert completed_extent(pts, nrm, camera, None) is None
    assert completed_extent(pts[: MIN_POINTS - 1], nrm[: MIN_POINTS - 1], camera, TABLE) is None


cloud = st.integers(0, 2**32 - 1).map(
    lambda s: np.random.default_rng(s).normal([0.05, 0.0, 0.14], 0.02, size=(80, 3))
)


@settings(max_examples=60, deadline=None)
@given(points=cloud, seed=st.integers(0, 2**32 - 1))
def test_the_reflection_moves_points_only_along_the_view_and_away_from_the_camera(
    points: np.ndarray, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    camera = np.array([0.3, 0.0, 0.14]) + rng.normal(0.0, 0.05, 3)
    up = np.array([0.0, -1.0, 0.0])  # the hand frame's table normal in the handshake pose
    plane = Plane(up, 0.06, 1000)
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    done = mirrored_completion(points, normals, camera, plane)
    assert done is not None
    back, back_n = done[0][len(points) :], done[1][len(points) :]
    found = mirror_plane(points, camera, up)
    assert found is not None
    _, d = found
    assert abs(float(d @ up)) < 1e-12  # a vertical mirror: heights are kept
    moved = back - points
    across = moved - np.outer(moved @ d, d)
    np.testing.assert_allclose(across, 0.0, atol=1e-12)  # the silhouette the camera saw
    # The plane is never nearer the camera than the median seen depth: at least half the
    # points move away from the camera.
    view = points.mean(axis=0) - camera
    assert float(d @ view) > 0.0
    assert np.mean(moved @ d >= 0.0) >= 0.5
    np.testing.assert_allclose(np.linalg.norm(back_n, axis=1), 1.0, atol=1e-9)


def test_mirrored_points_stop_at_the_palms_front() -> None:
    # A cylinder in front of the palm, built z-up and moved into hand axes (x toward the
    # camera, y down: the table's normal is -y, z along the fingers). Its back reaches
    # x = 0.02; with the palm's front at x = 0.04 the mirrored back is pressed onto it.
    camera_zup = np.array([0.19, 0.0, 0.05])
    pts, nrm = visible_cylinder(0.03, 0.1, camera_zup, np.zeros(2))
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    t = np.array([0.05, 0.06, 0.14])
    p, n, camera = pts @ R.T + t, nrm @ R.T, R @ camera_zup + t
    plane = Plane(np.array([0.0, -1.0, 0.0]), 0.06, 1000)
    free = mirrored_completion(p, n, camera, plane)
    limited = mirrored_completion(p, n, camera, plane, palm_limit_x=0.04)
    assert free is not None and limited is not None
    assert free[0][:, 0].min() < 0.025
    back, back_n = limited[0][len(p) :], limited[1][len(p) :]
    assert back[:, 0].min() >= 0.04 - 1e-12
    pressed = back[:, 0] <= 0.04 + 1e-12
    assert pressed.any()
    np.testing.assert_array_equal(back_n[pressed], np.tile([-1.0, 0.0, 0.0], (pressed.sum(), 1)))
    # Those not pressed are where the free completion put them.
    np.testing.assert_allclose(back[~pressed], free[0][len(p) :][~pressed])


def test_no_completion_without_a_table_a_view_from_above_or_enough_points() -> None:
    camera = np.array([0.5, 0.0, 0.2])
    pts, nrm = visible_cylinder(0.03, 0.1, camera, np.array([0.3, 0.0]))
    assert mirrored_completion(pts, nrm, camera, None) is None
    above = np.array([0.3, 0.0, 0.6])
    top, top_n = visible_cylinder(0.03, 0.1, above, np.array([0.3, 0.0]))
    assert mirrored_completion(top, top_n, above, TABLE) is None
    few = MIN_POINTS - 1
    assert mirrored_completion(pts[:few], nrm[:few], camera, TABLE) is None


@pytest.fixture(scope="module")
def graspd_settings():
    from config import load_settings

    return load_settings(env={})


@pytest.mark.parametrize("yaw", [0.0, 1.8, -0.6, -1.2])
def test_the_completed_duck_centres_on_the_simulators_duck(graspd_settings, yaw: float) -> None:
    """pybullet_data's duck (no primitive fits it), at rest clear of the hand, seen by the
    front camera at four yaws: the completed cloud's centroid lies within 7 mm (across the
    table) of the simulator's centre of the duck, and at least 2 mm nearer it than the seen
    points' centroid, which is off toward the camera. Of ten yaws 0.6 apart, these are the
    four where the duck comes to rest touching no part of the hand and no primitive fits it
    (at 1.2 a cylinder fits it, at 0.6 it is still rolling after 8 s, and at 2.4, 3.0, -1.8
    and -2.4 it is set down against the fingers, which the evaluation's layouts never are).
    Measured: 1.9-6.0 mm completed against 10.6-11.7 mm seen."""
    from perception.pipeline import perceive
    from planning.collision import plane_to_hand
    from service.perceive_cli import hand_shape_for
    from sim import snapshot
    from sim.scene import SceneRequest, build_scene

    settings = graspd_settings
    world, placed = build_scene(
        settings, SceneRequest(objects=("duck.obj@0.0337",), yaw_rad=yaw), "tiny"
    )
    with world:
        assert world.settled is not None and world.settled.at_rest
        assert not world.settled.hand_touched
        world.step(50)
        shot = snapshot.take(world, "front")
        hand_T_world = np.linalg.inv(world.wrist_pose())
        centre = (
            hand_T_world @ world.object_pose(placed[0]) @ np.append(placed[0].local_centre, 1.0)
        )[:3]
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    scene = perceive(shot.frame, settings.for_perception(), hand).scene
    target = scene.target
    assert target is not None and target.primitive_hand.kind == "none"
    plane = plane_to_hand(scene.support_plane_cam, scene.hand_T_cam)
    done = mirrored_completion(
        target.points_hand, target.normals_hand, scene.hand_T_cam[:3, 3], plane
    )
    assert done is not None

    def across_the_table(p: np.ndarray) -> float:
        e = p - centre
        return float(np.linalg.norm(e - (e @ plane.normal) * plane.normal))

    seen = across_the_table(target.points_hand.mean(axis=0))
    completed = across_the_table(done[0].mean(axis=0))
    assert completed <= 0.007
    assert seen - completed >= 0.002
