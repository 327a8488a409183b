"""Joint facts read from a URDF with the standard library, for the rooms that must not load
pinocchio (the drivers' raw mapping, the simulator's mimic coupling)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic_of: str | None
    multiplier: float
    offset: float


def read_joints(path: Path | str) -> dict[str, UrdfJoint]:
    """Every joint of the URDF, keyed by name, in file order."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ValueError(f"cannot read URDF {path}: {exc}") from None
    out = {}
    for el in root.iter("joint"):
        limit = el.find("limit")
        mimic = el.find("mimic")

        def num(node: ET.Element | None, key: str, default: float = 0.0) -> float:
            return float(node.get(key, default)) if node is not None else default

        joint = UrdfJoint(
            name=el.get("name", ""),
            type=el.get("type", ""),
            parent=el.find("parent").get("link", ""),  # type: ignore[union-attr]
            child=el.find("child").get("link", ""),  # type: ignore[union-attr]
            lower=num(limit, "lower"),
            upper=num(limit, "upper"),
            velocity=num(limit, "velocity"),
            effort=num(limit, "effort"),
            mimic_of=mimic.get("joint") if mimic is not None else None,
            multiplier=num(mimic, "multiplier", 1.0),
            offset=num(mimic, "offset", 0.0),
        )
        out[joint.name] = joint
    return out


def robot_name(path: Path | str) -> str:
    return ET.parse(path).getroot().get("name", "")


@dataclass(frozen=True)
class UrdfShape:
    """One collision element: `kind` box | cylinder | sphere, its origin in the link frame,
    and its dimensions (box: size; cylinder: radius, length; sphere: radius)."""

    link: str
    kind: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0


def read_collisions(path: Path | str) -> list[UrdfShape]:
    """The primitive collision geometry of every link (meshes are skipped)."""
    root = ET.parse(path).getroot()

    def vec(text: str | None) -> tuple[float, float, float]:
        a, b, c = (float(v) for v in (text or "0 0 0").split())
        return (a, b, c)

    shapes = []
    for link in root.iter("link"):
        for col in link.iter("collision"):
            origin = col.find("origin")
            xyz = vec(origin.get("xyz") if origin is not None else None)
            rpy = vec(origin.get("rpy") if origin is not None else None)
            geom = col.find("geometry")
            if geom is None:
                continue
            name = link.get("name", "")
            for shape in geom:
                if shape.tag == "box":
                    shapes.append(UrdfShape(name, "box", xyz, rpy, size=vec(shape.get("size"))))
                elif shape.tag == "cylinder":
                    shapes.append(
                        UrdfShape(
                            name,
                            "cylinder",
                            xyz,
                            rpy,
                            radius=float(shape.get("radius", 0)),
                            length=float(shape.get("length", 0)),
                        )
                    )
                elif shape.tag == "sphere":
                    shapes.append(
                        UrdfShape(name, "sphere", xyz, rpy, radius=float(shape.get("radius", 0)))
                    )
    return shapes
