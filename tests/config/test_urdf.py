"""The project's O7 URDFs: the fact sheet's joints, the config's limits, sound geometry.

Expected values are typed here from linkerhand-o7.md, not imported from the generator."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from config import load_settings, urdf_path
from config.urdf_build import build_urdf
from config.urdf_read import read_joints

SIDES = ("left", "right")
FINGERS = ("index", "middle", "ring", "pinky")
ACTUATED_UPPER = {
    "thumb_cmc_roll": 1.1339,
    "thumb_cmc_yaw": 1.9189,
    "thumb_cmc_pitch": 0.5146,
    **{f"{f}_mcp_pitch": 1.3607 for f in FINGERS},
}
MIMIC = {
    "thumb_mcp": ("thumb_cmc_pitch", 1.3898),
    "thumb_ip": ("thumb_cmc_pitch", 1.5085),
    **{f"{f}_pip": (f"{f}_mcp_pitch", 1.3462) for f in FINGERS},
    **{f"{f}_dip": (f"{f}_mcp_pitch", 0.4615) for f in FINGERS},
}
# Mimic upper limits as the fact sheet prints them, to 4 digits (multiplier x master upper).
MIMIC_UPPER_ROUNDED = {
    "thumb_mcp": 0.7152,
    "thumb_ip": 0.7763,
    **{f"{f}_pip": 1.8317 for f in FINGERS},
    **{f"{f}_dip": 0.628 for f in FINGERS},
}
TIPS = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip")


@pytest.fixture(scope="module")
def settings():
    return load_settings(env={})


@pytest.mark.parametrize("side", SIDES)
def test_shipped_urdf_is_up_to_date(side: str, settings) -> None:
    a, h = settings.actuators, settings.hand
    expected = build_urdf(side, a.max_velocity_rad_s, a.max_effort_nm, h.fingertip_radius_m)
    assert urdf_path(side).read_text() == expected, "run `graspd urdf write`"


@pytest.mark.parametrize("side", SIDES)
def test_joints_limits_and_mimics_match_fact_sheet(side: str, settings) -> None:
    joints = read_joints(urdf_path(side))
    revolute = {n: j for n, j in joints.items() if j.type == "revolute"}
    assert len(revolute) == 17
    assert set(revolute) == set(ACTUATED_UPPER) | set(MIMIC)
    for name, upper in ACTUATED_UPPER.items():
        j = revolute[name]
        assert (j.lower, j.upper, j.mimic_of) == (0.0, upper, None)
        assert j.velocity == settings.actuators.max_velocity_rad_s
        assert j.effort == settings.actuators.max_effort_nm
    mimics = {n: j for n, j in revolute.items() if j.mimic_of}
    assert len(mimics) == 10
    for name, (master, mult) in MIMIC.items():
        j = mimics[name]
        assert (j.mimic_of, j.multiplier, j.offset) == (master, mult, 0.0)
        assert j.upper == pytest.approx(mult * ACTUATED_UPPER[master], abs=1e-12)
        assert j.upper == pytest.approx(MIMIC_UPPER_ROUNDED[name], abs=1e-4)  # sheet truncates
        # Coupled joints move `mult` times as fast as their master.
        assert j.velocity == pytest.approx(mult * settings.actuators.max_velocity_rad_s)
    fixed = {j.child for j in joints.values() if j.type == "fixed"}
    assert fixed == set(TIPS)


def test_public_file_defects_not_copied() -> None:
    left, right = read_joints(urdf_path("left")), read_joints(urdf_path("right"))
    # The public right hand has index_dip upper 0.638 against 0.628 on the left.
    assert right["index_dip"].upper == left["index_dip"].upper
    for side in SIDES:
        root = ET.parse(urdf_path(side)).getroot()
        links = {el.get("name") for el in root.iter("link")}
        joints = {el.get("name") for el in root.iter("joint")}
        # The public left file names a joint like its child link (middle DIP).
        assert not links & joints
        assert root.get("name") == f"linkerhand_o7_{side}"


@pytest.mark.parametrize("side", SIDES)
def test_fingertip_spheres_have_the_configured_radius(side: str, settings) -> None:
    root = ET.parse(urdf_path(side)).getroot()
    joints = read_joints(urdf_path(side))
    for tip in TIPS:
        distal = next(j.parent for j in joints.values() if j.child == tip)
        link = next(el for el in root.iter("link") if el.get("name") == distal)
        spheres = [float(s.get("radius")) for c in link.iter("collision") for s in c.iter("sphere")]
        assert spheres == [settings.hand.fingertip_radius_m]
        # The sphere sits on the tip frame's origin.
        tip_xyz = (
            next(el for el in root.iter("joint") if el.find("child").get("link") == tip)
            .find("origin")
            .get("xyz")
        )
        sphere_xyz = (
            next(c for c in link.iter("collision") if c.find(".//sphere") is not None)
            .find("origin")
            .get("xyz")
        )
        assert np.allclose(
            [float(v) for v in tip_xyz.split()], [float(v) for v in sphere_xyz.split()]
        )


@pytest.mark.parametrize("side", SIDES)
def test_every_body_has_geometry_and_physical_inertia(side: str) -> None:
    root = ET.parse(urdf_path(side)).getroot()
    total = 0.0
    for link in root.iter("link"):
        name = link.get("name")
        inertial = link.find("inertial")
        assert inertial is not None, f"{name}: no inertial (simulators would give it 1 kg)"
        mass = float(inertial.find("mass").get("value"))
        total += mass
        i = inertial.find("inertia")
        inertia = np.array(
            [
                [float(i.get(a)) for a in row]
                for row in (("ixx", "ixy", "ixz"), ("ixy", "iyy", "iyz"), ("ixz", "iyz", "izz"))
            ]
        )
        eig = np.linalg.eigvalsh(inertia)
        assert mass > 0 and np.all(eig > 0), name
        # Principal moments of a real body obey the triangle inequality.
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), name
        if name in TIPS:
            assert mass < 1e-3 and link.find("collision") is None
        else:
            assert link.find("collision") is not None and link.find("visual") is not None, name
    # The O7 weighs about half a kilogram; the model must be of that order.
    assert 0.3 < total < 1.0


@pytest.mark.parametrize("side", SIDES)
def test_open_hand_has_no_self_penetration(side: str) -> None:
    """pybullet, an independent collision engine, finds no overlap at the open pose between
    links that are not parent and child."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(
            str(urdf_path(side)),
            useFixedBase=True,
            physicsClientId=cid,
            flags=pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
        )
        assert pb.getNumJoints(body, physicsClientId=cid) == 22
        pb.performCollisionDetection(physicsClientId=cid)
        deep = [
            (c[3], c[4], c[8])
            for c in pb.getContactPoints(body, body, physicsClientId=cid)
            if c[8] < -5e-4
        ]
        assert deep == []
    finally:
        pb.disconnect(cid)
