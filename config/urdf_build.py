"""The project's own LinkerHand O7 URDFs, written from the public fact sheet.

The joint table below is the O7 v3 left hand from `linkerhand-o7.md`; the right hand is its exact
mirror in the hand frame's x-z plane (y negated), derived here rather than typed twice, so the
public files' left/right inconsistencies cannot creep in. Collision and visual geometry are
primitives sized from the segment lengths: a cylinder along every phalanx with a sphere at its
far end (a capsule, in shapes every consumer reads: urdfdom/pinocchio, FCL and pybullet), a box
palm and a short wrist cylinder. Actuator limits (velocity, effort) come from `[actuators]` in
the config. Regenerate with `graspd urdf write` after changing them; a test keeps them in step.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from config.paths import Side, urdf_path

Vec3 = tuple[float, float, float]

FINGERS = ("index", "middle", "ring", "pinky")
# Fingertip offset in the distal frame, from the earlier O7 model (fact sheet).
FINGER_TIP_XYZ: Vec3 = (-0.0147, 0.0043, 0.0225)
# The thumb gets "the same distance beyond the IP joint", along its last segment's direction.
_THUMB_IP_XYZ: Vec3 = (-0.00017064, 0.0, 0.038665)
TIP_DISTANCE_M = math.sqrt(sum(c * c for c in FINGER_TIP_XYZ))

# Radii of the phalanx capsules (metres): the O7's fingers are about 16 mm wide, the thumb 18 mm.
FINGER_RADIUS_M = 0.008
THUMB_RADIUS_M = 0.009
# Plastic shell with motors inside: a uniform density that gives plausible phalanx masses
# (index proximal about 11 g) and a palm of about 0.3 kg with its motors.
LINK_DENSITY_KG_M3 = 1500.0
PALM_MASS_KG = 0.30
PALM_SIZE_M: Vec3 = (0.030, 0.070, 0.092)  # x thickness, y width, z height
PALM_CENTRE_M: Vec3 = (0.0, 0.001, 0.066)  # 20..112 mm above the base, below the MCPs
TIP_FRAME_MASS_KG = 1e-4
WRIST_RADIUS_M = 0.025
WRIST_LENGTH_M = 0.020


@dataclass(frozen=True)
class JointSpec:
    name: str
    parent: str
    child: str
    xyz: Vec3
    rpy: Vec3
    axis: Vec3 | None  # None: a fixed joint
    upper: float = 0.0  # lower limits are all 0 on the O7
    mimic_of: str | None = None
    multiplier: float = 1.0


def _unit(v: Vec3) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


THUMB_TIP_XYZ: Vec3 = tuple(float(c) for c in TIP_DISTANCE_M * _unit(_THUMB_IP_XYZ))  # type: ignore[assignment]


def left_joints() -> list[JointSpec]:
    """The O7 v3 left hand, as the fact sheet gives it, plus the five fixed fingertip frames."""
    # fmt: off
    j = [
        JointSpec("thumb_cmc_roll", "hand_base_link", "thumb_metacarpals_base1",
                  (-0.0116, -0.018174, 0.061651), (0.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 1.1339),
        JointSpec("thumb_cmc_yaw", "thumb_metacarpals_base1", "thumb_metacarpals_base2",
                  (0.0358, 0.00065771, 0.0001518), (0.22683, 0.0, 0.0), (0.0, 0.0, 1.0), 1.9189),
        JointSpec("thumb_cmc_pitch", "thumb_metacarpals_base2", "thumb_metacarpals",
                  (0.00456, -0.015168, -0.0019302), (0.0, -0.9163, 1.8628), (0.0, 1.0, 0.0),
                  0.5146),
        JointSpec("thumb_mcp", "thumb_metacarpals", "thumb_proximal",
                  (0.0061722, 0.0, 0.047968), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                  0.5146 * 1.3898, "thumb_cmc_pitch", 1.3898),
        JointSpec("thumb_ip", "thumb_proximal", "thumb_distal",
                  _THUMB_IP_XYZ, (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                  0.5146 * 1.5085, "thumb_cmc_pitch", 1.5085),
        JointSpec("thumb_tip_joint", "thumb_distal", "thumb_tip",
                  THUMB_TIP_XYZ, (0.0, 0.0, 0.0), None),
    ]
    mcp_xyz = {
        "index": (0.0022097, -0.027177, 0.12685),
        "middle": (0.0022097, -0.0081771, 0.13185),
        "ring": (0.0022097, 0.010823, 0.12685),
        "pinky": (0.0022097, 0.029823, 0.12185),
    }
    for f in FINGERS:
        mcp = f"{f}_mcp_pitch"
        j += [
            JointSpec(mcp, "hand_base_link", f"{f}_proximal", mcp_xyz[f], (0.0, 0.0, 0.0),
                      (0.0, 1.0, 0.0), 1.3607),
            JointSpec(f"{f}_pip", f"{f}_proximal", f"{f}_middle", (-0.0010861, 0.0, 0.035634),
                      (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.3607 * 1.3462, mcp, 1.3462),
            JointSpec(f"{f}_dip", f"{f}_middle", f"{f}_distal", (-0.0052857, 0.0, 0.025703),
                      (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 1.3607 * 0.4615, mcp, 0.4615),
            JointSpec(f"{f}_tip_joint", f"{f}_distal", f"{f}_tip", FINGER_TIP_XYZ,
                      (0.0, 0.0, 0.0), None),
        ]
    # fmt: on
    return j


def mirror_joint(j: JointSpec) -> JointSpec:
    """Reflect a joint in the x-z plane: S = diag(1, -1, 1) conjugates every rotation.

    S Rz(y) Ry(p) Rx(r) S = Rz(-y) Ry(p) Rx(-r), and a rotation about axis a by q becomes a
    rotation about -S a by q, so origins negate y, rpy negate roll and yaw, axes negate x and z.
    """
    x, y, z = j.xyz
    r, p, yaw = j.rpy
    axis = None if j.axis is None else (-j.axis[0], j.axis[1], -j.axis[2])
    return replace(j, xyz=(x, -y, z), rpy=(-r + 0.0, p, -yaw + 0.0), axis=axis)


def joints(side: Side) -> list[JointSpec]:
    base = left_joints()
    return base if side == "left" else [mirror_joint(j) for j in base]


def _fmt(v: float) -> str:
    v = 0.0 if abs(v) < 1e-15 else v
    return f"{v:.10g}"


def _vec(v) -> str:
    return " ".join(_fmt(float(c)) for c in v)


def _rpy_from_matrix(R: np.ndarray) -> Vec3:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(math.cos(pitch)) < 1e-9:
        return (math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0)
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +z onto `direction` (unit); its spin about the axis is irrelevant for
    the axisymmetric shapes it orients."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


@dataclass(frozen=True)
class Capsule:
    """A phalanx: cylinder from the link origin to `end` (link frame), sphere at `end`."""

    end: Vec3
    radius: float


def _capsules(side_joints: list[JointSpec], fingertip_radius: float) -> dict[str, Capsule]:
    """Each movable link's capsule runs from its origin to its child joint (or fingertip)."""
    child_of = {j.parent: j for j in side_joints if j.parent != "hand_base_link"}
    caps = {}
    for j in side_joints:
        if j.axis is None:
            continue
        nxt = child_of.get(j.child)
        if nxt is None:
            continue
        radius = THUMB_RADIUS_M if j.child.startswith("thumb") else FINGER_RADIUS_M
        if nxt.axis is None:  # the distal link ends in the fingertip sphere
            radius = fingertip_radius
        caps[j.child] = Capsule(nxt.xyz, radius)
    return caps


def _cylinder_inertia(mass: float, radius: float, length: float) -> np.ndarray:
    i_axis = 0.5 * mass * radius**2
    i_perp = mass * (3 * radius**2 + length**2) / 12.0
    return np.diag([i_perp, i_perp, i_axis])


def _origin(parent: ET.Element, xyz, rpy=(0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(xyz), rpy=_vec(rpy))


def _add_shape(link: ET.Element, tag: str, xyz, rpy, shape: str, **dims: float) -> None:
    for kind in ("visual", "collision"):
        el = ET.SubElement(link, kind, name=f"{link.get('name')}_{tag}")
        _origin(el, xyz, rpy)
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, shape, **{k: _fmt(v) for k, v in dims.items()})
        if kind == "visual":
            ET.SubElement(el, "material", name="o7_grey")


def _add_inertial(link: ET.Element, mass: float, com, inertia: np.ndarray) -> None:
    el = ET.SubElement(link, "inertial")
    _origin(el, com)
    ET.SubElement(el, "mass", value=_fmt(mass))
    ET.SubElement(
        el,
        "inertia",
        ixx=_fmt(inertia[0, 0]),
        ixy=_fmt(inertia[0, 1]),
        ixz=_fmt(inertia[0, 2]),
        iyy=_fmt(inertia[1, 1]),
        iyz=_fmt(inertia[1, 2]),
        izz=_fmt(inertia[2, 2]),
    )


def _palm_link(robot: ET.Element, side: Side) -> None:
    sy = 1.0 if side == "left" else -1.0
    link = ET.SubElement(robot, "link", name="hand_base_link")
    cx, cy, cz = PALM_CENTRE_M
    _add_shape(link, "palm", (cx, sy * cy, cz), (0, 0, 0), "box", size=0.0)
    # ElementTree wants string attributes; the box size is a vector, set it after the fact.
    for box in link.iter("box"):
        box.set("size", _vec(PALM_SIZE_M))
    _add_shape(
        link,
        "wrist",
        (0.0, 0.0, WRIST_LENGTH_M / 2),
        (0, 0, 0),
        "cylinder",
        radius=WRIST_RADIUS_M,
        length=WRIST_LENGTH_M,
    )
    sx, syy, sz = PALM_SIZE_M
    inertia = PALM_MASS_KG / 12.0 * np.diag([syy**2 + sz**2, sx**2 + sz**2, sx**2 + syy**2])
    _add_inertial(link, PALM_MASS_KG, (cx, sy * cy, cz), inertia)


def _phalanx_link(robot: ET.Element, name: str, cap: Capsule | None) -> None:
    link = ET.SubElement(robot, "link", name=name)
    if cap is None:
        # A fingertip frame has no body of its own, but simulators give a link without an
        # inertial a mass of 1 kg: give it a negligible one.
        _add_inertial(link, TIP_FRAME_MASS_KG, (0.0, 0.0, 0.0), np.eye(3) * 1e-9)
        return
    end = np.asarray(cap.end)
    length = float(np.linalg.norm(end))
    R = _z_to(end)
    rpy = _rpy_from_matrix(R)
    _add_shape(link, "shaft", end / 2, rpy, "cylinder", radius=cap.radius, length=length)
    _add_shape(link, "knuckle", end, (0, 0, 0), "sphere", radius=cap.radius)
    mass = LINK_DENSITY_KG_M3 * (
        math.pi * cap.radius**2 * length + 4.0 / 3.0 * math.pi * cap.radius**3
    )
    inertia = R @ _cylinder_inertia(mass, cap.radius, length) @ R.T
    _add_inertial(link, mass, end / 2, inertia)


def build_urdf(
    side: Side, max_velocity_rad_s: float, max_effort_nm: float, fingertip_radius_m: float
) -> str:
    """The URDF text of one hand."""
    side_joints = joints(side)
    caps = _capsules(side_joints, fingertip_radius_m)
    robot = ET.Element("robot", name=f"linkerhand_o7_{side}")
    robot.append(
        ET.Comment(
            " Generated by `graspd urdf write` (config/urdf_build.py) from the LinkerHand O7 v3"
            " fact sheet. Do not edit by hand. Velocity and effort limits are config"
            " assumptions. "
        )
    )
    material = ET.SubElement(robot, "material", name="o7_grey")
    ET.SubElement(material, "color", rgba="0.62 0.64 0.68 1")
    _palm_link(robot, side)
    for j in side_joints:
        _phalanx_link(robot, j.child, caps.get(j.child))
    for j in side_joints:
        kind = "fixed" if j.axis is None else "revolute"
        el = ET.SubElement(robot, "joint", name=j.name, type=kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        _origin(el, j.xyz, j.rpy)
        if j.axis is None:
            continue
        ET.SubElement(el, "axis", xyz=_vec(j.axis))
        velocity = max_velocity_rad_s * j.multiplier
        ET.SubElement(
            el,
            "limit",
            lower="0",
            upper=_fmt(j.upper),
            effort=_fmt(max_effort_nm),
            velocity=_fmt(velocity),
        )
        if j.mimic_of is not None:
            ET.SubElement(el, "mimic", joint=j.mimic_of, multiplier=_fmt(j.multiplier), offset="0")
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdfs(
    max_velocity_rad_s: float,
    max_effort_nm: float,
    fingertip_radius_m: float,
    out_dir: Path | None = None,
) -> list[Path]:
    """Write both hands' URDFs (into the config package unless `out_dir` is given)."""
    written = []
    for side in ("left", "right"):
        path = urdf_path(side) if out_dir is None else Path(out_dir) / urdf_path(side).name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(build_urdf(side, max_velocity_rad_s, max_effort_nm, fingertip_radius_m))
        written.append(path)
    return written
