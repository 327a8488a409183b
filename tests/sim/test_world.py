"""The simulated hand, wrist and objects behave like the devices they stand in for."""

from __future__ import annotations

import numpy as np
import pybullet_data
import pytest
from scipy.spatial.transform import Rotation

from config import GraspdSettings, urdf_path
from config.urdf_read import read_joints
from sim.cameras import render
from sim.devices import SimCamera, SimHand, SimWrist
from sim.objects import CATALOGUE, resolve
from sim.scene import SceneRequest, build_scene
from sim.world import SimWorld

# pybullet's iterative solver (50 iterations, as configured for real-time speed) lets a
# velocity motor in the thumb's coupled chain overshoot its target by up to about 3 %
# (150 iterations bring it under 0.5 % at half the step rate).
SPEED_SLACK = 1.04
MIMIC = {
    j.name: (j.mimic_of, j.multiplier)
    for j in read_joints(urdf_path("left")).values()
    if j.mimic_of
}


def frac(world: SimWorld, fractions) -> np.ndarray:
    return world.lower_act + np.asarray(fractions) * (world.upper_act - world.lower_act)


@pytest.mark.parametrize(
    "fractions",
    [
        [0.0, 0.0, 0.0, 0.8, 0.6, 0.9, 0.4],  # fingers curl, thumb open
        [0.7, 0.5, 0.8, 0.0, 0.0, 0.0, 0.0],  # thumb into opposition, fingers open
    ],
)
def test_joint_commands_are_reached_at_bounded_speed_with_mimics_coupled(
    empty_world: SimWorld, settings: GraspdSettings, fractions: list[float]
) -> None:
    hand = SimHand(empty_world)
    target = frac(empty_world, fractions)
    hand.command(target)
    limit = settings.actuators.max_velocity_rad_s
    top = 0.0
    for _ in range(1200):
        empty_world.step()
        top = max(top, float(np.abs(hand.state().velocities_rad_s).max()))
    st = hand.state()
    assert np.allclose(st.positions_rad, target, atol=2e-3)
    assert top <= limit * SPEED_SLACK
    assert top >= 0.9 * limit  # the move was long enough to run at the limit
    full = dict(zip(st.joint_names, st.full_positions_rad, strict=True))
    for name, (master, mult) in MIMIC.items():
        assert full[name] == pytest.approx(mult * full[master], abs=2e-3), name


def test_bad_commands_are_refused_and_change_nothing(empty_world: SimWorld) -> None:
    hand = SimHand(empty_world)
    before = empty_world.targets
    for bad in (np.full(7, np.nan), np.zeros(6), [0, 0, 0, np.inf, 0, 0, 0]):
        with pytest.raises(ValueError):
            hand.command(np.asarray(bad, dtype=float))
    with pytest.raises(ValueError):
        hand.set_force_limits([1.0, 1.0, -1.0, 1.0, 1.0])
    assert np.array_equal(empty_world.targets, before)
    # Out-of-range targets clamp to the limits.
    hand.command(np.full(7, 10.0))
    assert np.array_equal(empty_world.targets, empty_world.upper_act)


def test_wrist_reaches_commanded_pose_within_its_speed_bound(
    empty_world: SimWorld, settings: GraspdSettings
) -> None:
    wrist = SimWrist(empty_world)
    start = wrist.pose()
    goal = start.copy()
    goal[:3, 3] += [0.04, -0.03, 0.05]
    goal[:3, :3] = Rotation.from_euler("z", 0.3).as_matrix() @ start[:3, :3]
    wrist.command_pose(goal)
    dt = empty_world.dt
    prev, v_top, w_top = start, 0.0, 0.0
    for _ in range(1500):
        empty_world.step()
        cur = wrist.pose()
        v_top = max(v_top, np.linalg.norm(cur[:3, 3] - prev[:3, 3]) / dt)
        rel = Rotation.from_matrix(cur[:3, :3] @ prev[:3, :3].T)
        w_top = max(w_top, np.linalg.norm(rel.as_rotvec()) / dt)
        prev = cur
    final = wrist.pose()
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) < 1e-3
    angle = np.linalg.norm(Rotation.from_matrix(final[:3, :3] @ goal[:3, :3].T).as_rotvec())
    assert angle < 0.01
    assert v_top <= settings.sim.wrist_max_speed_m_s * 1.05
    assert w_top <= settings.sim.wrist_max_angular_speed_rad_s * 1.05
    with pytest.raises(ValueError):
        wrist.command_pose(np.diag([1.0, 1.0, -1.0, 1.0]))


def test_grip_force_limit_sets_the_squeeze(settings: GraspdSettings) -> None:
    """Fingers closing on a fixed cylinder press it with the torque their force limit sets:
    at fixed contact geometry the contact force is proportional to the joint torque."""
    import pybullet as pb

    forces = {}
    for limit in (2.0, 6.0):
        world, placed = build_scene(settings, SceneRequest(objects=("cylinder",)), "tiny")
        with world:
            pb.changeDynamics(placed[0].body, -1, mass=0.0, physicsClientId=world.client)
            hand = SimHand(world)
            hand.set_force_limits([limit] * 5)
            hand.command(frac(world, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]))
            world.step(1500)
            st = hand.state()
            forces[limit] = st.contact_n[1:]
            # Stalled on the cylinder, short of the commanded full curl.
            assert np.all(st.positions_rad[3:] < 0.8 * world.upper_act[3:])
    assert np.all(forces[2.0] > 0.5), forces
    assert np.allclose(forces[6.0] / forces[2.0], 3.0, rtol=0.2), forces


CATALOGUE_AND_FILES = [
    "duck.obj@0.05",
    *CATALOGUE,
    "duck_vhacd.urdf",
    "teddy_vhacd.urdf",
    *(f"random_urdfs/{n:03d}/{n:03d}.urdf" for n in (0, 17, 256, 731, 999)),
]


@pytest.mark.parametrize("spec", CATALOGUE_AND_FILES)
def test_objects_load_render_and_appear_in_the_mask(settings: GraspdSettings, spec: str) -> None:
    world, placed = build_scene(settings, SceneRequest(objects=(spec,)), "tiny")
    with world:
        view = render(world, "fixed")
        pose = world.object_pose(placed[0])
    assert np.count_nonzero(view.mask == placed[0].label) > 100
    assert np.count_nonzero(view.mask == 1) > 100  # the hand has its own label
    assert pose[2, 3] > -0.01  # resting on the table, not through it


def test_objects_resolve_by_name_path_and_inside_pybullet_data(tmp_path) -> None:
    assert resolve("cylinder").kind == "cylinder"
    assert resolve("block", mass_kg=0.5).mass_kg == 0.5
    full = resolve(f"{pybullet_data.getDataPath()}/duck_vhacd.urdf")
    assert full.kind == "urdf" and full == resolve("duck_vhacd.urdf")
    with pytest.raises(ValueError, match="unknown object"):
        resolve("teapot")
    bad = tmp_path / "thing.txt"
    bad.write_text("x")
    with pytest.raises(ValueError, match=r"\.urdf, \.obj or \.stl"):
        resolve(str(bad))


@pytest.mark.parametrize("clearance", [0.0, 0.01])
def test_clutter_is_set_down_clear_of_the_hand(settings: GraspdSettings, clearance: float) -> None:
    """The first layout of block clutter2 #0 in the matrix: at its seeded angles a sphere
    stood in the hand, was knocked across the table and fell off it. The ring is turned
    until both spheres stand clear. The truth, by the simulator: at the hand-over every
    sphere stands on the table where it was set down (its bounding box centre over the
    ring, within 1 mm), the fingers are at their commands, and nothing touches the hand."""
    import pybullet as pb

    from sim.scene import CLUTTER_SPACING_M

    offset = (0.0067513483591678854, -0.006503546633714431, 0.0)
    request = SceneRequest(
        objects=("block", "sphere", "sphere"),
        offset_m=offset,
        yaw_rad=-0.2546371106697361,
        seed=1961575499,
        hand_clearance_m=clearance,
    )
    world, placed = build_scene(settings, request, "tiny")
    with world:
        assert world.settled is not None and world.settled.at_rest
        target_xy = np.array(world.nominal_grasp_centre_world()[:2]) + offset[:2]
        top = pb.getAABB(world.table, physicsClientId=world.client)[1][2]
        for p in placed[1:]:
            lo, hi = (np.array(v) for v in pb.getAABB(p.body, physicsClientId=world.client))
            assert lo[2] == pytest.approx(top, abs=2e-3)
            from_target = float(np.linalg.norm((lo[:2] + hi[:2]) / 2 - target_xy))
            assert from_target == pytest.approx(CLUTTER_SPACING_M, abs=1e-3)
            gaps = pb.getClosestPoints(world.hand, p.body, 1.0, physicsClientId=world.client)
            assert min(g[8] for g in gaps) > clearance
        assert np.abs(world.hand_state().positions_rad - world.targets).max() < 0.01
        assert not world.settled.hand_touched


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf"), "1cm"])
def test_a_bad_hand_clearance_is_refused_before_any_world_is_built(
    settings: GraspdSettings, bad: object
) -> None:
    request = SceneRequest(objects=("cylinder", "sphere"), hand_clearance_m=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="hand_clearance_m must be a finite number >= 0"):
        build_scene(settings, request, "tiny")


def test_clutter_objects_get_their_own_labels(settings: GraspdSettings) -> None:
    world, placed = build_scene(
        settings, SceneRequest(objects=("cylinder", "cube", "sphere"), seed=3), "tiny"
    )
    with world:
        view = render(world, "fixed")
    labels = [o.label for o in placed]
    assert len(set(labels)) == 3 and 1 not in labels
    for label in labels:
        assert np.count_nonzero(view.mask == label) > 50


def test_camera_device_noise_is_seeded(settings: GraspdSettings) -> None:
    world, _ = build_scene(settings, SceneRequest(), "tiny")
    with world:
        clean = SimCamera(world, "front").read().depth_m
        a = SimCamera(world, "front", noise=True, seed=5).read().depth_m
        b = SimCamera(world, "front", noise=True, seed=5).read().depth_m
        c = SimCamera(world, "front", noise=True, seed=6).read().depth_m
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    both = (clean > 0) & (a > 0)
    err = a[both] - clean[both]
    assert 1e-4 < float(np.std(err)) < 5e-3
    assert np.count_nonzero(a == 0) > np.count_nonzero(clean == 0)  # dropouts
