"""Rendered depth, deprojected with the written camera.json, lands on the true surface.

Truth is the simulator's: each object's pose (truth.json) and its primitive's dimensions. The
frames go through the frame-directory format, so the millimetre quantisation is included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from config import GraspdSettings
from drivers.frame_dir import read_frame_dir
from sim import snapshot
from sim.scene import SceneRequest, build_scene

CAMERAS = ("front", "wrist", "top", "fixed")


def surface_distance(points_obj: np.ndarray, shape: dict) -> np.ndarray:
    """Distance (m) from points in the object's frame to its primitive's surface."""
    if shape["kind"] == "box":
        half = np.asarray(shape["size"]) / 2
        q = np.abs(points_obj) - half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(np.max(q, axis=1), 0.0)
        return np.abs(outside + inside)
    if shape["kind"] == "cylinder":
        r, h = shape["radius"], shape["height"]
        radial = np.linalg.norm(points_obj[:, :2], axis=1) - r
        axial = np.abs(points_obj[:, 2]) - h / 2
        outside = np.linalg.norm(np.maximum(np.stack([radial, axial], 1), 0.0), axis=1)
        inside = np.minimum(np.maximum(radial, axial), 0.0)
        return np.abs(outside + inside)
    raise ValueError(shape["kind"])


def deproject_target(record) -> tuple[np.ndarray, dict]:
    """The target's masked pixels as points in its own frame, using only the files."""
    cam = record.frame.intrinsics
    target = record.truth["objects"][0]
    v, u = np.nonzero((record.mask == target["label"]) & (record.frame.depth_m > 0))
    z = record.frame.depth_m[v, u].astype(float)
    pts_cam = np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z, np.ones_like(z)])
    obj_T_hand = np.linalg.inv(np.asarray(target["hand_T_obj"]))
    pts_obj = (obj_T_hand @ record.frame.hand_T_cam @ pts_cam)[:3].T
    return pts_obj, target


@pytest.mark.parametrize("renderer", ["egl", "tiny"])
@pytest.mark.parametrize(("obj", "bound_m"), [("block", 0.001), ("cylinder", 0.0015)])
def test_deprojected_depth_lies_on_the_true_surface(
    settings: GraspdSettings, tmp_path: Path, renderer: str, obj: str, bound_m: float
) -> None:
    world, _ = build_scene(settings, SceneRequest(objects=(obj,)), renderer)
    with world:
        if world.renderer != renderer:
            pytest.skip(f"the {renderer} renderer is not available here")
        for camera in CAMERAS:
            path = snapshot.write(snapshot.take(world, camera), tmp_path / camera, settings)
            pts, target = deproject_target(read_frame_dir(path))
            assert len(pts) > 500, f"{camera}: target barely visible ({len(pts)} px)"
            dist = surface_distance(pts, target["shape"])
            share = float(np.mean(dist <= bound_m))
            assert share >= 0.99, f"{camera}/{renderer}: {share:.4f} within {bound_m * 1e3} mm"


def test_hand_mounted_cameras_move_with_the_hand_and_the_fixed_one_stays(
    settings: GraspdSettings,
) -> None:
    world, _ = build_scene(settings, SceneRequest(), "tiny")
    with world:
        before = {c: snapshot.take(world, c).truth for c in CAMERAS}
        moved = world.wrist_pose()
        moved[:3, 3] += [0.0, -0.03, 0.02]
        world.place_hand(moved)
        world.step(10)
        after = {c: snapshot.take(world, c).truth for c in CAMERAS}
    shift = (
        np.asarray(after["front"]["world_T_hand"])[:3, 3]
        - np.asarray(before["front"]["world_T_hand"])[:3, 3]
    )
    assert np.allclose(shift, [0.0, -0.03, 0.02], atol=1e-3)
    for c in ("front", "wrist", "top"):
        cam_shift = (
            np.asarray(after[c]["world_T_cam"])[:3, 3] - np.asarray(before[c]["world_T_cam"])[:3, 3]
        )
        assert np.allclose(cam_shift, shift, atol=1e-3), c
    assert np.allclose(after["fixed"]["world_T_cam"], before["fixed"]["world_T_cam"])


def test_fixed_camera_sits_where_the_paper_put_it(settings: GraspdSettings) -> None:
    world, _ = build_scene(settings, SceneRequest(), "tiny")
    with world:
        truth = snapshot.take(world, "fixed").truth
        base = world.world_T_hand_nominal[:3, 3]
        centre = world.nominal_grasp_centre_world()
    cam = np.asarray(truth["world_T_cam"])
    assert np.allclose(cam[:3, 3] - base, [0.40, 0.0, 0.70], atol=1e-9)
    # It looks at the nominal grasp centre: the optical axis passes through it.
    to_centre = centre - cam[:3, 3]
    assert np.allclose(cam[:3, 2], to_centre / np.linalg.norm(to_centre), atol=1e-9)


def test_target_truth_centre_is_the_nominal_grasp_centre(settings: GraspdSettings) -> None:
    for obj in ("cylinder", "block", "sphere", "cube"):
        world, _ = build_scene(settings, SceneRequest(objects=(obj,)), "tiny")
        with world:
            truth = snapshot.take(world, "front").truth
        centre = np.asarray(truth["objects"][0]["centre_hand"])
        nominal = np.asarray(settings.workspace.nominal_grasp_centre_m)
        # x, y of the world (on the table) are exact; the height is where the object rests.
        assert np.allclose(centre[[0, 2]], nominal[[0, 2]], atol=2e-3), obj


@pytest.mark.parametrize("renderer", ["egl", "tiny"])
def test_intrinsics_are_exact_for_the_renderer(settings: GraspdSettings, renderer: str) -> None:
    """Before quantisation, a yawed block's pixels deproject to within 0.1 mm of its faces.
    A half-pixel error in cx or cy (the two renderers' conventions differ by that) moves
    the p99 to 0.2-0.8 mm on the front, wrist and fixed cameras, so this catches it."""
    world, _ = build_scene(settings, SceneRequest(objects=("block",), yaw_rad=0.5), renderer)
    with world:
        if world.renderer != renderer:
            pytest.skip(f"the {renderer} renderer is not available here")
        for camera in CAMERAS:
            shot = snapshot.take(world, camera)
            cam, target = shot.frame.intrinsics, shot.truth["objects"][0]
            v, u = np.nonzero(shot.mask == target["label"])
            z = shot.frame.depth_m[v, u].astype(float)
            pts = np.stack(
                [(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z, np.ones_like(z)]
            )
            obj_T_cam = np.linalg.inv(np.asarray(target["hand_T_obj"])) @ shot.frame.hand_T_cam
            dist = surface_distance((obj_T_cam @ pts)[:3].T, target["shape"])
            assert np.percentile(dist, 99) <= 1e-4, f"{camera}/{renderer}"
