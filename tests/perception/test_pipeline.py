"""The pipeline against the simulator's ground truth, and every bad input.

Truth: the rendered label mask (restricted to valid depth) and each object's pose and
primitive in truth.json. The bounds here are what must never regress; the benchmark
(`graspd bench perception`) measures against the design's tighter targets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from config import GraspdSettings, load_settings
from config.o7 import ACTUATED_JOINTS
from drivers.types import RGBDFrame
from perception.pipeline import perceive
from perception.types import PerceptionFailure
from service.eval.metrics import segmentation_score
from service.perceive_cli import hand_shape_for
from sim import snapshot
from sim.scene import SceneRequest, build_scene


@pytest.fixture(scope="module")
def settings() -> GraspdSettings:
    return load_settings(env={})


def shoot(settings, objects=("cylinder",), camera="front", noise=False, **kw):
    world, _ = build_scene(settings, SceneRequest(objects=objects, **kw), "tiny")
    with world:
        return snapshot.take(world, camera, noise=noise)


def run(settings, shot, **kw):
    hand = hand_shape_for(settings, shot.hand_positions_rad)
    return perceive(shot.frame, settings.for_perception(), hand, **kw)


def score(result, shot, label):
    k = shot.frame.intrinsics
    return segmentation_score(
        result.target_mask(k.width, k.height), shot.mask == label, shot.frame.depth_m > 0
    )


@pytest.mark.parametrize("camera", ["front", "wrist", "top", "fixed"])
@pytest.mark.parametrize("obj", ["cylinder", "block"])
def test_paper_objects_segment_against_ground_truth(settings, obj: str, camera: str) -> None:
    shot = shoot(settings, (obj,), camera)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    target = shot.truth["objects"][0]
    s = score(result, shot, target["label"])
    assert s.iou >= 0.95, s
    t = result.scene.target
    prim = t.primitive_hand
    assert prim.kind == {"cylinder": "cylinder", "block": "box"}[obj]
    err = t.centre_hand - np.asarray(target["centre_hand"])
    seen = np.asarray(prim.dims.get("size_observed", (1.0, 1.0, 1.0)))
    # Along an axis where the view shows one face only, the depth is a prior (flagged as
    # unobserved): the centre is checked along the axes the view measures.
    err_axes = np.abs(np.asarray(prim.axes).T @ err)
    assert np.all(err_axes[seen > 0] < 0.003), f"centre off by {err_axes * 1e3} mm"
    if obj == "block" and camera in ("top", "fixed"):
        assert np.all(seen > 0) or camera == "top"
    # The hand-frame AABB is tight around the hand-frame points, axis-aligned.
    assert np.allclose(t.cluster.aabb_hand.min, t.cluster.points_hand.min(axis=0))
    assert 0.0 <= t.eta_empty <= 1.0 and t.hull_volume_m3 > 0


# Table 2's protocol: the fixed camera, some 70 deg above the can and 0.75 m away, with the
# noise model. Seeds 3, 6 and 8 of the committed run had centre errors of 4.7, 6.5 and 3.2 mm:
# the side shows only 30-170 voxels over a short arc, lying just outside the true surface,
# and its circle came out 2-7 mm too large, so the axis sat that much too far from the camera.
# The cap's outline is a whole circle; with it the centre comes within the paper's 1.3 mm.
@pytest.mark.parametrize("seed", [3, 6, 8])
def test_a_steep_noisy_view_of_a_can_puts_its_centre_within_the_papers_error(
    settings, seed: int
) -> None:
    from service.eval.trial import TrialSpec, build_trial_world
    from sim.cameras import render, with_depth_noise

    spec = TrialSpec("cylinder", "fixed", seed=seed, offset_range_m=0.12, noise="realsense")
    world, placed, _ = build_trial_world(settings, spec, "egl")
    with world:
        world.step(2)
        frame = with_depth_noise(
            render(world, "fixed").frame, settings, np.random.default_rng(seed)
        )
        hand_T_world = np.linalg.inv(world.wrist_pose())
        target = placed[0]
        truth = hand_T_world @ world.object_pose(target) @ np.append(target.local_centre, 1.0)
        joints = world.hand_state().positions_rad.tolist()
    hand = hand_shape_for(settings, dict(zip(ACTUATED_JOINTS, joints, strict=True)))
    scene = perceive(frame, settings.for_perception(), hand).scene
    assert scene.found, scene.reason
    prim = scene.target.primitive_hand
    assert prim.kind == "cylinder"
    assert np.linalg.norm(scene.target.centre_hand - truth[:3]) <= 1.3e-3
    assert prim.dims["radius_m"] == pytest.approx(0.028, abs=1.5e-3)


def test_noise_keeps_the_segmentation(settings) -> None:
    shot = shoot(settings, ("cylinder",), "front", noise=True)
    result = run(settings, shot)
    assert result.scene.found
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.9


def test_touching_objects_of_different_colours_stay_apart(settings) -> None:
    world, placed = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
    with world:
        # The cube stands against the cylinder's side (radius 28 mm + half side 25 mm).
        from sim.objects import resolve

        world.add_object(resolve("cube"), (0.0, 0.0531))
        world.step(300)
        assert world.objects[1].body and placed
        shot = snapshot.take(world, "fixed")
    result = run(settings, shot)
    assert result.scene.found
    cyl, cube = shot.truth["objects"][0], shot.truth["objects"][1]
    s = score(result, shot, cyl["label"])
    assert s.iou >= 0.9, s
    assert len(result.scene.obstacles) >= 1
    # The cube's pixels went to an obstacle, not to the target.
    k = shot.frame.intrinsics
    target = result.target_mask(k.width, k.height)
    assert np.count_nonzero(target & (shot.mask == cube["label"])) < 0.02 * target.sum()


# Two frames of the detection benchmark's committed run, each detected as one face of the
# object (IoU 0.19 and 0.13): a gap split the object into two spatial clusters and the seed,
# nearest the grasp centre, fell on the smaller. The block's gap is a depth edge that the
# bilateral filter pulled open where its side is seen edge-on (in the noisy EGL frame); the
# cube's is the strip the hand mask cut out next to the thumb.
@pytest.mark.parametrize(
    ("obj", "offset", "yaw", "seed", "camera", "noise"),
    [
        ("block", (0.0010649, -0.0034080), -0.4252215, 1, "front", True),
        ("cube", (0.0108221, -0.0107110), -1.8763004, 2, "wrist", False),
    ],
)
def test_an_object_split_by_a_narrow_gap_is_one_target(
    settings, obj, offset, yaw, seed, camera, noise
) -> None:
    request = SceneRequest(objects=(obj,), offset_m=(*offset, 0.0), yaw_rad=yaw, seed=seed)
    world, _ = build_scene(settings, request, "egl")
    with world:
        world.step(2)
        shot = snapshot.take(world, camera, noise=noise, seed=seed)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.95


def extended_first_frame(settings, obj: str):
    """The first frame of the extended set's trial of `obj` on seed 0: its layout, the front
    camera, the noise model on."""
    from service.eval.trial import TrialSpec, build_trial_world

    spec = TrialSpec(obj, "front", offset_range_m=0.01, yaw_range_deg=180.0, seed=0)
    world, _, _ = build_trial_world(settings, spec, "egl")
    with world:
        return snapshot.take(world, "front", noise=True, seed=0)


def front_frame(settings, obj: str, noise: bool):
    """`obj` alone at the nominal grasp centre, seen by the front camera (EGL, seed 0): the
    perception benchmark's frame of it."""
    world, _ = build_scene(settings, SceneRequest(objects=(obj,)), "egl")
    with world:
        return snapshot.take(world, "front", noise=noise, seed=0)


# Objects whose parts are joined by thin posts, seen through the noise model: random_urdfs/642
# (a chair-like mesh, seed 0 of the extended set) and the duck (its neck, the perception
# benchmark's noisy front frame). The camera barely sees the thin parts, and the outlier
# statistic shaves off most of what it sees, so the object fell apart into pieces 12-16 mm
# apart: the seed's piece was the target (IoU 0.28 and 0.25) and the rest an obstacle the
# planner kept the fingers off. The shaved voxels still chain the pieces together.
@pytest.mark.parametrize("obj", ["random_urdfs/642/642.obj@0.00872", "duck_vhacd.urdf"])
def test_an_object_whose_thin_parts_the_outlier_stage_shaves_is_one_target(settings, obj) -> None:
    if obj.startswith("random_urdfs"):
        shot = extended_first_frame(settings, obj)
    else:
        shot = front_frame(settings, obj, noise=True)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.95
    assert not result.scene.obstacles


def test_the_table_around_an_objects_foot_is_not_reclaimed_however_alike_its_colour(
    settings,
) -> None:
    """random_urdfs/133, a tan bar stood on end on the brown table (seed 0 of the extended
    set): the reclaim of the plane's band took a skirt of table 2-3 cm wide around its foot
    (precision 0.82, and no primitive fitted the bar). Only band voxels under its walls join,
    and the image mask does not grow onto the table beyond them either (a rim 8 px wide,
    precision 0.90)."""
    shot = extended_first_frame(settings, "random_urdfs/133/133.urdf^-y")
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    s = score(result, shot, shot.truth["objects"][0]["label"])
    assert s.precision >= 0.95 and s.recall >= 0.95, s
    assert result.scene.target.primitive_hand.kind == "box"


@pytest.mark.parametrize(
    "obj",
    [
        "random_urdfs/133/133.urdf^-y",
        "random_urdfs/166/166.urdf^-y",
        "random_urdfs/898/898.urdf^+y",
    ],
)
def test_a_bar_seen_face_on_through_the_noise_is_as_deep_as_it_is_wide(settings, obj) -> None:
    """Bars about 30 mm square stood on end, seen face-on through the noise model (seed 0 of
    the extended set). A sliver of a side face and stragglers at the silhouette spanned 6-20
    mm behind the face, which the box fit took for the bar's depth: the centre lay 9-12 mm
    toward the camera, and the thumb, planned round that thin box, could strike the real
    bar. One face is seen, so its depth is the square footprint's."""
    shot = extended_first_frame(settings, obj)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    target = result.scene.target
    assert target.primitive_hand.kind == "box"
    assert 0.0 in target.primitive_hand.dims["size_observed"]
    truth = np.asarray(shot.truth["objects"][0]["centre_hand"])
    assert np.linalg.norm(target.centre_hand - truth) <= 0.004


@pytest.mark.parametrize("noise", [False, True])
def test_objects_of_one_colour_apart_are_not_joined(settings, noise: bool) -> None:
    """Joining pieces across a gap stops at `split_gap_m`: two cubes of one colour 2.5 cm
    apart stay two objects, with the noise model's shaved voxels between them too."""
    from sim.objects import resolve

    world, _ = build_scene(settings, SceneRequest(objects=("cube",)), "tiny")
    with world:
        world.add_object(resolve("cube"), (0.0, -0.075))  # 5 cm cubes: a 2.5 cm gap
        world.step(300)
        shot = snapshot.take(world, "fixed", noise=noise, seed=0)
    assert settings.perception.split_gap_m < 0.025
    result = run(settings, shot)
    assert result.scene.found
    first, second = shot.truth["objects"][0], shot.truth["objects"][1]
    assert score(result, shot, first["label"]).iou >= 0.9
    k = shot.frame.intrinsics
    target = result.target_mask(k.width, k.height)
    assert np.count_nonzero(target & (shot.mask == second["label"])) == 0


@pytest.mark.parametrize("noise", [False, True])
def test_a_part_held_out_in_front_of_the_object_is_the_objects(settings, noise: bool) -> None:
    """The teddy seen from the front (the perception benchmark's frame): its arms are held
    out in front of its body, their roots hidden behind them, so the nearest voxels of arm
    and body are 18-20 mm apart and the straight gap between them passes in front of the
    teddy's own surface. Each arm has 31-42 voxels, too few to be an object: they were
    neither the target (recall 0.91) nor an obstacle, so the planner knew nothing of them."""
    shot = front_frame(settings, "teddy_vhacd.urdf", noise=noise)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.98
    assert not result.scene.obstacles


def test_a_small_piece_of_the_targets_colour_with_the_table_between_stays_apart(settings) -> None:
    """A 15 mm cube of the cylinder's colour on the table 20 mm beside it, seen from the
    front: too small to be an object by itself (about 25 voxels), within `occluded_gap_m`,
    but the camera sees the table through the gap, so it is not joined to the target."""
    from sim.objects import ObjectSpec, resolve

    cylinder = resolve("cylinder")
    crumb = ObjectSpec("crumb", "box", 0.01, size_m=(0.015, 0.015, 0.015), rgba=cylinder.rgba)
    world, _ = build_scene(settings, SceneRequest(objects=("cylinder",)), "egl")
    with world:
        gap = 0.02
        world.add_object(crumb, (cylinder.radius_m + gap + 0.0075, 0.0))
        world.step(300)
        shot = snapshot.take(world, "front")
    p = settings.perception
    assert p.split_gap_m < gap < p.occluded_gap_m
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    first, second = shot.truth["objects"][0], shot.truth["objects"][1]
    assert score(result, shot, first["label"]).iou >= 0.95
    k = shot.frame.intrinsics
    crumb_pixels = shot.mask == second["label"]
    assert np.count_nonzero(crumb_pixels) > 100  # in view
    target = result.target_mask(k.width, k.height)
    assert np.count_nonzero(target & crumb_pixels) == 0


def _occluded_cylinder(settings):
    """The cylinder seen by the front camera through a floating bar of another colour (a
    finger in front of it): 2 cm tall, across the cylinder's middle, 7 cm nearer the camera."""
    import pybullet as pb

    world, _ = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
    with world:
        c = {"physicsClientId": world.client}
        centre = world.nominal_grasp_centre_world()[:3]
        palm_normal = world.wrist_pose()[:3, 0]  # toward the object and the camera
        half = [0.05, 0.005, 0.01]
        pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **c),
            baseVisualShapeIndex=pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.2, 0.9, 1.0], **c
            ),
            basePosition=(centre + 0.07 * palm_normal).tolist(),
            **c,
        )
        return snapshot.take(world, "front")


def test_an_object_cut_in_two_by_something_in_front_is_one_target(settings) -> None:
    """A bar in front of the cylinder hides a band of it across its middle, 3 cm high: the
    pieces above and below are one target (the camera never saw the gap between them: it lies
    behind the bar), scored against the simulator's mask. With `occluded_gap_m` 0 the target
    is one piece, and the other is an obstacle."""
    shot = _occluded_cylinder(settings)
    cylinder = shot.truth["objects"][0]["label"]
    visible = shot.mask == cylinder
    rows = np.flatnonzero(visible.any(axis=1))
    assert np.any(np.diff(rows) > 5)  # the cylinder's image is in two pieces
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    assert score(result, shot, cylinder).iou >= 0.9
    off = replace(settings, perception=replace(settings.perception, occluded_gap_m=0.0))
    split = run(off, shot)
    assert split.scene.found and score(split, shot, cylinder).iou < 0.7


def test_separate_objects_make_separate_clusters_and_the_seed_picks(settings) -> None:
    from sim.objects import resolve

    world, _ = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
    with world:
        # Both inside the workspace, apart from the cylinder: farther out, and farther along.
        world.add_object(resolve("cube"), (0.0, -0.09))
        world.add_object(resolve("sphere"), (0.085, 0.0))
        world.step(300)
        shot = snapshot.take(world, "fixed")
    result = run(settings, shot)
    assert result.scene.found and len(result.scene.obstacles) == 2
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.95
    for other in shot.truth["objects"][1:]:
        px = np.argwhere((shot.mask == other["label"]) & (shot.frame.depth_m > 0))
        v, u = px[len(px) // 2]
        picked = run(settings, shot, seed_pixel=(int(u), int(v)))
        assert picked.scene.found, picked.scene.reason
        assert score(picked, shot, other["label"]).iou >= 0.9, other["name"]


def test_fingers_in_view_are_not_the_object(settings) -> None:
    """The wrist camera looks along the fingers; curled fingers sit beside the cylinder."""
    world, _ = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
    with world:
        q = world.lower_act + np.array([0.0, 0.0, 0.0, 0.45, 0.45, 0.45, 0.45]) * (
            world.upper_act - world.lower_act
        )
        world.command_hand(q)
        world.step(800)
        shot = snapshot.take(world, "wrist")
    hand_pixels = (shot.mask == 1) & (shot.frame.depth_m > 0)
    assert hand_pixels.sum() > 5000  # the fingers are in sight
    result = run(settings, shot)
    assert result.scene.found
    k = shot.frame.intrinsics
    target = result.target_mask(k.width, k.height)
    assert np.count_nonzero(target & hand_pixels) < 0.01 * target.sum()
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.9


@pytest.mark.parametrize(
    ("obj", "raised_m"), [("cylinder", 0.05), ("cylinder", 0.07), ("block", 0.07)]
)
def test_the_open_hand_in_view_is_not_the_support(settings, obj: str, raised_m: float) -> None:
    """The front camera faces the palm: the open fingers are a flat patch in the workspace.
    With the hand held 7 cm above its usual height the table lies below the workspace box,
    and RANSAC took the fingers for the support (normal along the palm's); the planner then
    completed the object down to that plane, at the palm. The support, when there is
    one, is the table: level in the world (the left hand's -y is up)."""
    shot = shoot(settings, (obj,), "front", offset_m=(0.0, 0.0, -raised_m))
    result = run(settings, shot)
    scene = result.scene
    assert scene.found, scene.reason
    plane = scene.support_plane_cam
    # At 5 cm the table still crosses the workspace: it must be found, and level.
    assert plane is not None or raised_m > 0.06
    if plane is not None:
        up_hand = np.asarray(scene.hand_T_cam)[:3, :3] @ np.asarray(plane.normal)
        assert up_hand @ np.array([0.0, -1.0, 0.0]) > np.cos(np.radians(5.0)), up_hand
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.95


def _frame_with(shot, **changes) -> RGBDFrame:
    return replace(shot.frame, **changes)


@pytest.fixture(scope="module")
def base_shot(settings):
    return shoot(settings, ("cylinder",), "front")


@pytest.mark.parametrize(
    ("change", "failure"),
    [
        ({"depth_m": "zeros"}, PerceptionFailure.EMPTY_DEPTH),
        ({"depth_m": "nan"}, PerceptionFailure.EMPTY_DEPTH),
        ({"depth_m": "small"}, PerceptionFailure.BAD_INPUT),
        ({"color": "small"}, PerceptionFailure.BAD_INPUT),
        ({"hand_T_cam": "nan"}, PerceptionFailure.BAD_INPUT),
        ({"hand_T_cam": "scaled"}, PerceptionFailure.BAD_INPUT),
        ({"depth_m": "far"}, PerceptionFailure.NOTHING_IN_WORKSPACE),
    ],
)
def test_bad_frames_give_a_typed_failure(settings, base_shot, change, failure) -> None:
    f = base_shot.frame
    key, kind = next(iter(change.items()))
    value = {
        ("depth_m", "zeros"): np.zeros_like(f.depth_m),
        ("depth_m", "nan"): np.full_like(f.depth_m, np.nan),
        ("depth_m", "small"): f.depth_m[:100, :100],
        ("color", "small"): f.color[:, :10],
        ("hand_T_cam", "nan"): np.full((4, 4), np.nan),
        ("hand_T_cam", "scaled"): f.hand_T_cam @ np.diag([2.0, 2.0, 2.0, 1.0]),
        ("depth_m", "far"): np.full_like(f.depth_m, 2.5),
    }[(key, kind)]
    result = perceive(_frame_with(base_shot, **{key: value}), settings.for_perception())
    assert not result.scene.found
    assert result.scene.failure == failure, result.scene.reason
    assert result.scene.reason


def test_readings_only_outside_the_workspaces_image_are_an_empty_workspace(settings) -> None:
    """The fixed camera's workspace covers a part of its image: with readings only around
    that part, the frame is not empty but the workspace is (the crop is checked first)."""
    from perception import preprocess as pre

    shot = shoot(settings, ("cylinder",), "fixed")
    f = shot.frame
    roi = pre.workspace_roi(
        f.intrinsics, pre.invert(np.asarray(f.hand_T_cam)), settings.for_perception().workspace
    )
    assert roi is not None and roi != (0, f.intrinsics.height, 0, f.intrinsics.width)
    v0, v1, u0, u1 = roi
    depth = np.asarray(f.depth_m, dtype=np.float64).copy()  # float64: the crop converts it
    depth[v0:v1, u0:u1] = np.nan
    result = perceive(_frame_with(shot, depth_m=depth), settings.for_perception())
    assert result.scene.failure == PerceptionFailure.NOTHING_IN_WORKSPACE, result.scene.reason
    # The same frame with its readings is perceived (float64 depth is converted after the crop).
    whole = perceive(
        _frame_with(shot, depth_m=np.asarray(f.depth_m, np.float64)), settings.for_perception()
    )
    assert whole.scene.found, whole.scene.reason


def test_only_the_table_is_no_object(settings) -> None:
    world, _ = build_scene(
        settings, SceneRequest(objects=("cube",), offset_m=(0.6, 0.4, 0)), "tiny"
    )
    with world:
        shot = snapshot.take(world, "front")
    result = run(settings, shot)
    assert not result.scene.found
    assert result.scene.failure in (
        PerceptionFailure.NO_OBJECT,
        PerceptionFailure.NOTHING_IN_WORKSPACE,
    )


@pytest.mark.parametrize("noise", [False, True])
def test_an_empty_table_seen_from_the_wrist_is_no_object(settings, noise: bool) -> None:
    """The wrist-adjacent camera sees only 0.2 m of the table: it is the support all the
    same, not an object (it was taken for one, and detection counted a false positive)."""
    from sim.world import SimWorld, settle_steps

    with SimWorld(settings, "tiny") as world:
        world.step(settle_steps(world.dt))
        assert not world.objects  # truth: nothing on the table
        shot = snapshot.take(world, "wrist", noise=noise, seed=3)
    result = run(settings, shot)
    assert not result.scene.found, result.scene.target.cluster.aabb_hand
    assert result.scene.failure == PerceptionFailure.NO_OBJECT


@pytest.mark.parametrize("camera", ["wrist", "front"])
def test_the_cylinder_near_the_nominal_centre_is_found_from_hand_cameras(settings, camera) -> None:
    """A seeded placement (2.6 cm toward the wrist) whose seeded colour region was a small
    fragment of the cylinder: it crashed perception (an empty target), then was joined to the
    table. Truth: the rendered mask."""
    shot = shoot(settings, ("cylinder",), camera, offset_m=(-0.026, -0.0035, 0.0), yaw_rad=2.1)
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    assert score(result, shot, shot.truth["objects"][0]["label"]).iou >= 0.9


def test_objects_too_small_and_too_large(settings, base_shot) -> None:
    p = settings.for_perception()
    small = replace(p, params=replace(p.params, max_object_extent_m=0.05))
    r = perceive(base_shot.frame, small, hand_shape_for(settings, base_shot.hand_positions_rad))
    assert r.scene.failure == PerceptionFailure.OBJECT_TOO_LARGE
    large = replace(p, params=replace(p.params, min_object_extent_m=0.2))
    r = perceive(base_shot.frame, large, hand_shape_for(settings, base_shot.hand_positions_rad))
    assert r.scene.failure == PerceptionFailure.OBJECT_TOO_SMALL


def test_seed_pixels_off_the_object_or_the_image(settings, base_shot) -> None:
    r = run(settings, base_shot, seed_pixel=(0, 0))
    assert r.scene.failure == PerceptionFailure.SEED_NOT_ON_OBJECT
    r = run(settings, base_shot, seed_pixel=(10_000, 3))
    assert r.scene.failure == PerceptionFailure.BAD_INPUT


# Table 2 trials of the committed evaluation run that dropped the cylinder: seen steeply by
# the fixed camera with the noise model, which drops its sides (seen edge-on), the fit had 2-3
# cm of a 12 cm cylinder, and a 67 mm radius for its 28 mm cap; the centre was 44-65 mm off.
@pytest.mark.parametrize("offset", [(0.0641, -0.0275), (0.06, 0.0)])
def test_a_cylinder_seen_steeply_with_its_sides_dropped_stands_on_the_table(
    settings, offset
) -> None:
    request = SceneRequest(objects=("cylinder",), offset_m=(*offset, 0.0), seed=3)
    world, _ = build_scene(settings, request, "egl")
    with world:
        shot = snapshot.take(world, "fixed", noise=True, seed=3)
    m = shot.mask == shot.truth["objects"][0]["label"]
    assert np.count_nonzero(m & (shot.frame.depth_m > 0)) < 0.75 * m.sum()  # the staged case
    result = run(settings, shot)
    assert result.scene.found, result.scene.reason
    t = result.scene.target
    err = np.linalg.norm(t.centre_hand - np.asarray(shot.truth["objects"][0]["centre_hand"]))
    assert err < 0.006, f"centre off by {err * 1e3:.1f} mm"
    prim = t.primitive_hand
    assert prim.kind == "cylinder"
    assert prim.dims["height_m"] == pytest.approx(0.12, abs=0.005)
    assert prim.dims["radius_m"] == pytest.approx(0.028, abs=0.006)


def _floating_cylinder():
    from perception.types import Primitive

    # 3 cm of a 28 mm cylinder whose bottom floats 9 cm above the support (z = 0 here).
    return Primitive(
        "cylinder",
        np.array([0.0, 0.0, 0.105]),
        np.eye(3),
        {"radius_m": 0.028, "height_m": 0.03},
        0.0005,
    )


@pytest.mark.parametrize(("through", "extended"), [(0.0, True), (0.1, True), (0.5, False)])
def test_the_support_completion_extends_only_what_the_camera_cannot_have_seen(
    through: float, extended: bool
) -> None:
    """Beyond `support_completion_max_m` the column down to the table is added only when at
    most `seen_through_max_share` of it was seen through (here a stub of the depth test)."""
    from perception.pipeline import _stand_on_support

    asked = []

    def seen_through(points):
        asked.append(points)
        return len(points), round(through * len(points))

    view = np.array([0.5, 0.0, 0.6])
    out = _stand_on_support(
        _floating_cylinder(), np.array([0.0, 0.0, 1.0]), 0.0, 0.015, view, seen_through, 0.15
    )
    (pts,) = asked
    assert np.all(pts[:, 2] < 0.09) and np.all(pts[:, 2] > 0.0)  # the column below it
    assert np.all((pts[:, :2] @ (view[:2] / np.linalg.norm(view[:2]))) > 0)  # facing the camera
    if extended:
        assert out.dims["height_m"] == pytest.approx(0.12)
        assert out.centre[2] == pytest.approx(0.06)
    else:
        assert out.dims["height_m"] == pytest.approx(0.03)
