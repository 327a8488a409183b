"""The simulated RGB-D cameras: the paper's three hand-mounted placements (front of the palm,
adjacent to the wrist, above the hand; they move with the hand) and its world-fixed rig camera.

A frame carries colour, metric depth along the optical axis (0 = no reading), the intrinsics
exact for the renderer that drew it, and `hand_T_cam`; the ground-truth label mask comes beside
it. The two renderers sample pixels differently (field notes): EGL at pixel centres (the usual
convention), the tiny renderer at pixel corners; in OpenCV terms (pixel (u, v) at integer
coordinates is its centre) that is cx = W/2 - 1/2, cy = H/2 - 1/2 for EGL and cx = W/2,
cy = H/2 - 1 for the tiny renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from config import GraspdSettings
from config.schema import CameraMount, CameraSettings
from drivers.types import CameraIntrinsics, RGBDFrame
from sim._quiet import stdout_to_stderr
from sim.noise import apply_depth_noise
from sim.transforms import invert, look_at
from sim.world import HAND_LABEL, SimWorld

_MIRROR_Y = np.diag([1.0, -1.0, 1.0])
# OpenCV camera axes (x right, y down, z forward) -> OpenGL's (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def intrinsics(cam: CameraSettings, renderer: str) -> CameraIntrinsics:
    w, h = cam.width, cam.height
    fy = (h / 2) / math.tan(math.radians(cam.vertical_fov_deg) / 2)
    if renderer == "egl":
        cx, cy = w / 2 - 0.5, h / 2 - 0.5
    else:
        cx, cy = w / 2, h / 2 - 1.0
    return CameraIntrinsics(w, h, fy, fy, cx, cy)


def _mount_for_side(mount: CameraMount, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mount positions are given for the left hand (and its world); the right's are mirrored."""
    vecs = [np.asarray(v, dtype=float) for v in (mount.position_m, mount.look_at_m, mount.up)]
    if side == "right":
        vecs = [_MIRROR_Y @ v for v in vecs]
    return vecs[0], vecs[1], vecs[2]


def world_T_camera(
    world: SimWorld, mount_name: str, cam: CameraSettings | None = None
) -> np.ndarray:
    """Where a placement's camera is now: hand mounts follow the hand; "fixed" stays put,
    placed relative to the hand base's nominal position."""
    mount = (cam or world.settings.camera).mounts[mount_name]
    eye, target, up = _mount_for_side(mount, world.settings.hand.side)
    if mount.frame == "hand":
        return world.wrist_pose() @ look_at(eye, target, up)
    base = world.world_T_hand_nominal[:3, 3]
    return look_at(base + eye, base + target, up)


@dataclass(frozen=True, eq=False)
class RenderedView:
    frame: RGBDFrame
    mask: np.ndarray  # (H, W) uint16 labels: 0 background and table, 1 hand, 2.. objects
    world_T_cam: np.ndarray


def render(world: SimWorld, mount_name: str, cam: CameraSettings | None = None) -> RenderedView:
    """Render one frame from a placement, with its ground-truth label mask."""
    cam = cam or world.settings.camera
    world_T_cam = world_T_camera(world, mount_name, cam)
    view = invert(world_T_cam @ _CV_TO_GL)
    proj = pb.computeProjectionMatrixFOV(
        cam.vertical_fov_deg, cam.width / cam.height, cam.near_m, cam.far_m
    )
    renderer = pb.ER_BULLET_HARDWARE_OPENGL if world.renderer == "egl" else pb.ER_TINY_RENDERER
    with stdout_to_stderr():  # the EGL plugin prints on its first frame
        _, _, rgba, depth_buf, seg = pb.getCameraImage(
            cam.width,
            cam.height,
            view.flatten(order="F").tolist(),
            proj,
            renderer=renderer,
            physicsClientId=world.client,
        )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
    d = np.asarray(depth_buf, dtype=np.float64).reshape(cam.height, cam.width)
    near, far = cam.near_m, cam.far_m
    depth = (far * near / (far - (far - near) * d)).astype(np.float32)
    depth[d >= 1.0 - 1e-7] = 0.0  # nothing hit before the far plane: no reading
    seg = np.asarray(seg, dtype=np.int64).reshape(cam.height, cam.width)
    mask = np.zeros(seg.shape, dtype=np.uint16)
    mask[seg == world.hand] = HAND_LABEL
    for obj in world.objects:
        mask[seg == obj.body] = obj.label
    hand_T_cam = invert(world.wrist_pose()) @ world_T_cam
    frame = RGBDFrame(
        stamp_ns=world.sim_time_ns,
        color=np.ascontiguousarray(rgba[:, :, :3]),
        depth_m=depth,
        intrinsics=intrinsics(cam, world.renderer),
        hand_T_cam=hand_T_cam,
        meta={"renderer": world.renderer, "camera": mount_name, "source": "sim"},
    )
    return RenderedView(frame, mask, world_T_cam)


def with_depth_noise(
    frame: RGBDFrame, settings: GraspdSettings, rng: np.random.Generator
) -> RGBDFrame:
    """The frame as an RGB-D camera would have measured it (the configured noise model)."""
    depth = apply_depth_noise(
        frame.depth_m, frame.intrinsics, settings.sim.noise, rng, settings.camera.depth_scale_m
    )
    return RGBDFrame(
        frame.stamp_ns,
        frame.color,
        depth,
        frame.intrinsics,
        frame.hand_T_cam,
        {**frame.meta, "noise": "realsense"},
    )
