"""The fingers' pads resist a twist as a soft contact patch does (`sim.finger_spinning_friction_m`).

Truth is Coulomb's law for a patch: a ball pressed on the palm by its weight N stays put under
a torque about the contact normal below c * mu * N (c the pad's coefficient, mu the ball's
friction; pybullet combines spinning friction as pad x object), and spins up above it. With
c = 0 the touch is a point, and any twist turns the ball.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from config import GraspdSettings
from sim.world import SimWorld

BALL_RADIUS_M = 0.012
BALL_MASS_KG = 0.2
BALL_INERTIA = 0.4 * BALL_MASS_KG * BALL_RADIUS_M**2  # a solid ball's, about any axis
# On the palm's collision box (config/urdf: its face off the palm at hand x = 15 mm, spanning
# y -34..36 mm and z 20..112 mm), toward the pinky and the fingers, clear of the thumb's base.
PALM_FACE_HAND = np.array([0.015, 0.015, 0.085])


def _ball_on_the_palm(world: SimWorld, mu: float) -> int:
    """The hand held palm up, high over the table, and a ball resting on the palm's middle."""
    pose = np.eye(4)
    # Hand x (off the palm) up; z (the fingers) along world x.
    pose[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]).T
    pose[:3, 3] = [0.0, 0.0, 0.5]
    world.place_hand(pose)
    top = pose[:3, :3] @ PALM_FACE_HAND + pose[:3, 3]
    c = world.client
    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=BALL_RADIUS_M, physicsClientId=c)
    ball = pb.createMultiBody(
        BALL_MASS_KG, shape, basePosition=top + [0.0, 0.0, BALL_RADIUS_M], physicsClientId=c
    )
    pb.changeDynamics(ball, -1, lateralFriction=mu, physicsClientId=c)
    world.step(300)  # at rest on the palm
    (touch,) = pb.getContactPoints(ball, world.hand, physicsClientId=c)
    assert touch[4] == -1, "the ball rests on something other than the palm"
    return ball


def _twist_under_torque(
    world: SimWorld, ball: int, torque_nm: float, seconds: float
) -> tuple[float, float]:
    """The ball's turn (deg) about the vertical, the contact normal, and its spin rate there
    at the end (rad/s), with `torque_nm` about it all along. (The held hand is not exactly
    level: the ball also starts to roll, slowly, and that turn is about a level axis.)"""
    c = world.client
    turned = 0.0
    for _ in range(round(seconds / world.dt)):
        pb.applyExternalTorque(ball, -1, [0.0, 0.0, torque_nm], pb.WORLD_FRAME, physicsClientId=c)
        world.step()
        spin = pb.getBaseVelocity(ball, physicsClientId=c)[1][2]
        turned += spin * world.dt
    return float(np.degrees(turned)), float(spin)


def _bound_nm(settings: GraspdSettings, coefficient_m: float) -> float:
    return coefficient_m * settings.sim.object_friction * BALL_MASS_KG * settings.sim.gravity_m_s2


@pytest.mark.parametrize("fraction", [0.5, 0.8])
def test_a_pad_holds_a_twist_below_its_torsional_friction(
    settings: GraspdSettings, fraction: float
) -> None:
    c = settings.sim.finger_spinning_friction_m
    assert c > 0.0
    with SimWorld(settings, "tiny") as world:
        ball = _ball_on_the_palm(world, settings.sim.object_friction)
        turned, _ = _twist_under_torque(world, ball, fraction * _bound_nm(settings, c), 0.5)
        assert abs(turned) < 0.5, turned


def test_a_twist_past_the_torsional_friction_spins_the_ball_up_by_what_is_left(
    settings: GraspdSettings,
) -> None:
    """Twice the bound: friction takes one bound, and the rest spins the ball up at
    torque / inertia (a solid ball: 2/5 m r^2)."""
    bound = _bound_nm(settings, settings.sim.finger_spinning_friction_m)
    with SimWorld(settings, "tiny") as world:
        ball = _ball_on_the_palm(world, settings.sim.object_friction)
        _, spin = _twist_under_torque(world, ball, 2.0 * bound, 0.1)
    assert spin == pytest.approx(bound / BALL_INERTIA * 0.1, rel=0.15)


def test_point_contacts_hold_no_twist(settings: GraspdSettings) -> None:
    """The idealisation the pads replace: with the coefficient at 0 the same small twist that a
    pad holds turns the ball."""
    point = replace(settings, sim=replace(settings.sim, finger_spinning_friction_m=0.0))
    torque = 0.5 * _bound_nm(settings, settings.sim.finger_spinning_friction_m)
    with SimWorld(point, "tiny") as world:
        ball = _ball_on_the_palm(world, settings.sim.object_friction)
        turned, _ = _twist_under_torque(world, ball, torque, 0.5)
    # Unresisted, the torque would turn it 829 deg in the 0.5 s (torque / inertia); it turns
    # 700: the solver's lateral friction at the single point takes a little of it.
    free = np.degrees(0.5 * torque / BALL_INERTIA * 0.5**2)
    assert turned > 0.5 * free, (turned, free)
