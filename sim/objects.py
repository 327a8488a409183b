"""The object catalogue: the paper's cylinder and block, a sphere, a cube, and any URDF or
mesh by path (pybullet_data's objects and random_urdfs included).

Sizes are chosen graspable by the O7: its power grasp closes around 50-70 mm, its pinch to a
few millimetres. Each object has a mass, a friction and a known pose (ground truth)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet_data
from scipy.spatial.transform import Rotation

Kind = Literal["cylinder", "box", "sphere", "urdf", "mesh"]


@dataclass(frozen=True)
class ObjectSpec:
    """What to put on the table. Primitive dimensions in metres; `path` for urdf/mesh."""

    name: str
    kind: Kind
    mass_kg: float | None  # None: a URDF's own mass
    radius_m: float = 0.0
    height_m: float = 0.0
    size_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path: Path | None = None
    mesh_scale: float = 1.0
    rgba: tuple[float, float, float, float] = (0.85, 0.35, 0.2, 1.0)
    up: str = "+z"  # which of its own axes stands up on the table

    def up_rotation(self) -> np.ndarray:
        """The rotation that turns the object's `up` axis to the world's +z (a quarter or
        half turn; identity for +z)."""
        sign = -1.0 if self.up[0] == "-" else 1.0
        axis = "xyz".index(self.up[1])
        if axis == 2:
            return np.eye(3) if sign > 0 else np.diag([1.0, -1.0, -1.0])
        # A quarter turn about the third axis of (up, z): +x up -> about y by -90 deg, etc.
        about = np.cross(np.eye(3)[axis] * sign, [0.0, 0.0, 1.0])
        return Rotation.from_rotvec(about * (np.pi / 2)).as_matrix()

    def shape_truth(self) -> dict[str, object]:
        """The `shape` entry of truth.json."""
        if self.kind == "cylinder":
            return {"kind": "cylinder", "radius": self.radius_m, "height": self.height_m}
        if self.kind == "box":
            return {"kind": "box", "size": list(self.size_m)}
        if self.kind == "sphere":
            return {"kind": "sphere", "radius": self.radius_m}
        return {"kind": self.kind, "path": str(self.path)}


CATALOGUE: dict[str, ObjectSpec] = {
    # The paper's objects: a cylinder (smooth, symmetric) and a rectangular block (edges, faces).
    "cylinder": ObjectSpec(
        "cylinder", "cylinder", 0.20, radius_m=0.028, height_m=0.12, rgba=(0.85, 0.35, 0.2, 1.0)
    ),
    "block": ObjectSpec(
        "block", "box", 0.20, size_m=(0.045, 0.06, 0.11), rgba=(0.2, 0.45, 0.85, 1.0)
    ),
    "sphere": ObjectSpec("sphere", "sphere", 0.15, radius_m=0.035, rgba=(0.3, 0.75, 0.35, 1.0)),
    "cube": ObjectSpec("cube", "box", 0.10, size_m=(0.05, 0.05, 0.05), rgba=(0.9, 0.75, 0.2, 1.0)),
    # Everyday shapes for the evaluation's extended set: a drinks can, a slim bottle, a tall
    # carton, a wide box.
    "can": ObjectSpec(
        "can", "cylinder", 0.30, radius_m=0.033, height_m=0.115, rgba=(0.75, 0.1, 0.15, 1.0)
    ),
    "slim_cylinder": ObjectSpec(
        "slim_cylinder", "cylinder", 0.15, radius_m=0.021, height_m=0.13, rgba=(0.3, 0.6, 0.6, 1.0)
    ),
    "tall_box": ObjectSpec(
        "tall_box", "box", 0.20, size_m=(0.05, 0.05, 0.13), rgba=(0.55, 0.35, 0.75, 1.0)
    ),
    "wide_block": ObjectSpec(
        "wide_block", "box", 0.25, size_m=(0.06, 0.068, 0.10), rgba=(0.4, 0.7, 0.3, 1.0)
    ),
}

MESH_SUFFIXES = (".obj", ".stl")
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
MESH_DEFAULT_MASS_KG = 0.1


def resolve(spec: str, mass_kg: float | None = None) -> ObjectSpec:
    """A catalogue name, a URDF path (absolute, relative, or inside pybullet_data, e.g.
    `duck_vhacd.urdf` or `random_urdfs/003/003.urdf`) or a mesh file (.obj/.stl), whose
    units may be scaled to metres with a suffix: `duck.obj@0.05`. A last suffix `^+y` stands
    the object on the table with its own +y axis up (any of +-x, +-y, +-z; default +z)."""
    from dataclasses import replace

    up = "+z"
    if "^" in spec and not Path(spec).is_file():
        spec, _, up = spec.rpartition("^")
        if up not in UP_AXES:
            raise ValueError(f"up axis {up!r}: expected one of {', '.join(UP_AXES)}")
    scale = 1.0
    if "@" in spec and not Path(spec).is_file():
        spec, _, scale_text = spec.rpartition("@")
        try:
            scale = float(scale_text)
        except ValueError:
            scale = -1.0
        if not (0.0 < scale < 1e3):
            raise ValueError(f"mesh scale {scale_text!r}: expected a positive number")
    if spec in CATALOGUE:
        out = replace(CATALOGUE[spec], up=up)
        return out if mass_kg is None else replace(out, mass_kg=mass_kg)
    path = Path(spec).expanduser()
    if not path.is_file():
        candidate = Path(pybullet_data.getDataPath()) / spec
        if not candidate.is_file():
            known = ", ".join(CATALOGUE)
            raise ValueError(
                f"unknown object {spec!r}: not a catalogue name ({known}), nor a URDF or mesh "
                "file (also looked inside pybullet_data)"
            )
        path = candidate
    suffix = path.suffix.lower()
    if suffix == ".urdf":
        kind: Kind = "urdf"
    elif suffix in MESH_SUFFIXES:
        kind = "mesh"
    else:
        raise ValueError(f"{path}: objects load from .urdf, .obj or .stl files")
    name = path.stem
    if kind == "mesh" and mass_kg is None:
        mass_kg = MESH_DEFAULT_MASS_KG
    if kind != "mesh" and scale != 1.0:
        raise ValueError(f"{path}: a scale applies to mesh files only")
    return ObjectSpec(name, kind, mass_kg, path=path.resolve(), mesh_scale=scale, up=up)
