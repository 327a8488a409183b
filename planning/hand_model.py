"""The O7's kinematics from its URDF, with pinocchio.

graspd speaks in the 7 actuated joints (`config.o7.ACTUATED_JOINTS` order); pinocchio's model
has all 17 revolute joints. The mimic couplings are linear with zero offsets, so the full
configuration is `q_full = C @ q_act` with a constant 17x7 matrix C, and a frame Jacobian with
respect to the actuated joints is the chain rule `J_full @ C`.

All poses are `hand_T_frame`: 4x4 transforms mapping points from the frame into the hand frame
(`hand_base_link`: +x out of the palm face, +z along the fingers).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from config.o7 import ACTUATED_JOINTS, FINGER_ACTUATED, FINGERS, TIP_FRAMES
from config.urdf_read import read_collisions, read_joints, robot_name
from perception.hand_mask import HandShape

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class FingerChain:
    """One finger's sub-chain: its actuated joints (indices into q_act), every revolute joint
    and link from the palm to the tip, and its fingertip frame."""

    name: str
    actuated: tuple[str, ...]
    actuated_index: tuple[int, ...]
    joints: tuple[str, ...]
    links: tuple[str, ...]
    tip_frame: str
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]

    @property
    def dof(self) -> int:
        return len(self.actuated)


class HandModel:
    """Forward kinematics and Jacobians of one O7 hand. Not thread-safe (one pinocchio Data)."""

    def __init__(self, urdf: Path | str, side: str | None = None) -> None:
        self.urdf_path = Path(urdf)
        name = robot_name(self.urdf_path)
        self.side = side or ("right" if "right" in name else "left")
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self.data = self.model.createData()
        urdf_joints = read_joints(self.urdf_path)

        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.actuated_joint_names: tuple[str, ...] = ACTUATED_JOINTS
        missing = [j for j in ACTUATED_JOINTS if j not in self.joint_names]
        if missing or self.model.nq != len(self.joint_names):
            raise ValueError(f"{urdf}: not an O7 model (missing actuated joints {missing})")

        act_col = {n: i for i, n in enumerate(ACTUATED_JOINTS)}
        coupling = np.zeros((self.model.nq, len(ACTUATED_JOINTS)))
        for name in self.joint_names:
            j = urdf_joints[name]
            row = self.model.joints[self.model.getJointId(name)].idx_q
            if j.mimic_of is None:
                if name not in act_col:
                    raise ValueError(f"{urdf}: joint {name} is neither actuated nor a mimic")
                coupling[row, act_col[name]] = 1.0
            else:
                if abs(j.offset) > 0.0:
                    raise ValueError(f"{urdf}: mimic joint {name} has a non-zero offset")
                coupling[row, act_col[j.mimic_of]] = j.multiplier
        self.coupling = coupling
        self.coupling.setflags(write=False)
        self._q_row = {
            n: self.model.joints[self.model.getJointId(n)].idx_q for n in self.joint_names
        }
        self._master_rows = np.array([self._q_row[n] for n in ACTUATED_JOINTS])

        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.lower_act = self.lower[self._master_rows].copy()
        self.upper_act = self.upper[self._master_rows].copy()
        self.velocity_limit_act = self.model.velocityLimit[self._master_rows].copy()

        self._frame_id = {
            f.name: i
            for i, f in enumerate(self.model.frames)
            if f.type in (pin.FrameType.BODY,) and f.name != "universe"
        }
        self.frame_names: tuple[str, ...] = tuple(self._frame_id)
        self.fingers: dict[str, FingerChain] = {f: self._chain(f, urdf_joints) for f in FINGERS}
        self._tip_ids = [self._frame_id[TIP_FRAMES[f]] for f in FINGERS]
        self._shapes = _local_shapes(self.urdf_path)

    @classmethod
    def from_urdf(cls, urdf: Path | str, side: str | None = None) -> HandModel:
        return cls(urdf, side)

    def _chain(self, finger: str, urdf_joints) -> FingerChain:
        tip = TIP_FRAMES[finger]
        by_child = {j.child: j for j in urdf_joints.values()}
        links, joints = [], []
        link = tip
        while link in by_child:
            j = by_child[link]
            if j.type == "revolute":
                joints.append(j.name)
            if link != tip:
                links.append(link)
            link = j.parent
        actuated = FINGER_ACTUATED[finger]
        index = tuple(ACTUATED_JOINTS.index(a) for a in actuated)
        return FingerChain(
            name=finger,
            actuated=actuated,
            actuated_index=index,
            joints=tuple(reversed(joints)),
            links=tuple(reversed(links)),
            tip_frame=tip,
            lower_rad=tuple(float(self.lower_act[i]) for i in index),
            upper_rad=tuple(float(self.upper_act[i]) for i in index),
        )

    # --- configurations -------------------------------------------------------------------

    def full_q(self, q_act: np.ndarray) -> np.ndarray:
        """All 17 joint angles (pinocchio order) from the 7 actuated ones."""
        return self.coupling @ np.asarray(q_act, dtype=float)

    def actuated_q(self, q_full: np.ndarray) -> np.ndarray:
        """The 7 actuated angles of a full configuration (the masters of each coupling)."""
        return np.asarray(q_full, dtype=float)[self._master_rows].copy()

    def full_q_by_name(self, q_act: np.ndarray) -> dict[str, float]:
        q = self.full_q(q_act)
        return {n: float(q[self._q_row[n]]) for n in self.joint_names}

    def q_from_names(self, positions: dict[str, float]) -> np.ndarray:
        """An actuated vector from a name-keyed mapping; every actuated joint must be named."""
        unknown = sorted(set(positions) - set(ACTUATED_JOINTS))
        missing = [n for n in ACTUATED_JOINTS if n not in positions]
        if unknown or missing:
            raise KeyError(f"actuated joints: unknown {unknown}, missing {missing}")
        return np.array([float(positions[n]) for n in ACTUATED_JOINTS])

    def q_to_names(self, q_act: np.ndarray) -> dict[str, float]:
        return {n: float(v) for n, v in zip(ACTUATED_JOINTS, q_act, strict=True)}

    def clamp(self, q_act: np.ndarray) -> np.ndarray:
        return np.clip(q_act, self.lower_act, self.upper_act)

    def within_limits(self, q_act: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q_act)
        return bool(np.all(q >= self.lower_act - tol) and np.all(q <= self.upper_act + tol))

    def neutral(self) -> np.ndarray:
        """The open hand: every actuated joint at its lower limit."""
        return self.lower_act.copy()

    # --- kinematics -----------------------------------------------------------------------

    def _fk(self, q_act: np.ndarray) -> None:
        # No memo of the last q: comparing arrays costs more than pinocchio's FK (about 0.6 us).
        pin.forwardKinematics(self.model, self.data, self.coupling @ np.asarray(q_act, float))

    def frame_pose(self, q_act: np.ndarray, frame: str) -> np.ndarray:
        """hand_T_frame (4x4) of a link or fingertip frame."""
        self._fk(q_act)
        return pin.updateFramePlacement(self.model, self.data, self._frame_id[frame]).homogeneous

    def frame_poses(self, q_act: np.ndarray) -> dict[str, np.ndarray]:
        """hand_T_frame of every link and fingertip frame."""
        self._fk(q_act)
        pin.updateFramePlacements(self.model, self.data)
        return {n: self.data.oMf[i].homogeneous for n, i in self._frame_id.items()}

    def frame_position(self, q_act: np.ndarray, frame: str) -> np.ndarray:
        self._fk(q_act)
        return pin.updateFramePlacement(self.model, self.data, self._frame_id[frame]).translation

    def frame_poses_of(self, q_act: np.ndarray, frames: tuple[str, ...]) -> np.ndarray:
        """(k, 4, 4) hand_T_frame of the named frames, one FK: cheaper than `frame_poses`
        when a search needs only one finger's links."""
        self._fk(q_act)
        update = pin.updateFramePlacement
        return np.array(
            [update(self.model, self.data, self._frame_id[f]).homogeneous for f in frames]
        )

    def link_capsules(
        self, links: tuple[str, ...]
    ) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        """The capsules (a cylinder with its end sphere, or a sphere) of the named links, each
        as (index into `links`, segment start, segment end, radius) in its link's frame."""
        index = {link: i for i, link in enumerate(links)}
        return [
            (index[link], a, b, r)
            for link, kind, a, b, r, _, _ in self._shapes
            if kind == "capsule" and link in index
        ]

    def fingertip_positions(self, q_act: np.ndarray) -> np.ndarray:
        """(5, 3) fingertip positions in the hand frame, in `config.o7.FINGERS` order."""
        self._fk(q_act)
        update = pin.updateFramePlacement
        return np.array([update(self.model, self.data, i).translation for i in self._tip_ids])

    def hand_shape(self, q_act: np.ndarray) -> HandShape:
        """The URDF's collision primitives posed at q_act, in the hand frame: capsules for the
        phalanges (cylinder plus end sphere) and the wrist, boxes for the palm."""
        poses = self.frame_poses(q_act)
        caps_a, caps_b, radii, box_T, box_half = [], [], [], [], []
        for link, kind, a, b, r, T_local, half in self._shapes:
            T = poses[link]
            if kind == "box":
                box_T.append(T @ T_local)
                box_half.append(half)
            else:
                caps_a.append(T[:3, :3] @ a + T[:3, 3])
                caps_b.append(T[:3, :3] @ b + T[:3, 3])
                radii.append(r)
        return HandShape(
            np.array(caps_a),
            np.array(caps_b),
            np.array(radii),
            np.array(box_T).reshape(-1, 4, 4),
            np.array(box_half).reshape(-1, 3),
        )

    def frame_jacobian(self, q_act: np.ndarray, frame: str) -> np.ndarray:
        """(6, 7) Jacobian [linear; angular] of a frame's origin, hand-frame axes, with respect
        to the actuated joints."""
        q = self.full_q(q_act)
        J = pin.computeFrameJacobian(self.model, self.data, q, self._frame_id[frame], _LWA)
        return J @ self.coupling

    def fingertip_jacobian(self, q_act: np.ndarray, finger: str) -> np.ndarray:
        """(3, 7) position Jacobian of a fingertip with respect to the actuated joints."""
        return self.frame_jacobian(q_act, TIP_FRAMES[finger])[:3]

    def finger_jacobian(self, q_act: np.ndarray, finger: str) -> np.ndarray:
        """(3, dof) position Jacobian of a fingertip with respect to its own actuated joints."""
        chain = self.fingers[finger]
        return self.fingertip_jacobian(q_act, finger)[:, chain.actuated_index]


def _rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    return pin.rpy.rpyToMatrix(*rpy)


def _local_shapes(urdf: Path) -> list[tuple]:
    """Each collision primitive in its link frame: capsules as segment ends and a radius
    (a sphere is a capsule of zero length), boxes as link_T_box and half extents."""
    out = []
    for shape in read_collisions(urdf):
        R = _rpy_matrix(shape.rpy)
        c = np.asarray(shape.xyz)
        if shape.kind == "box":
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, c
            out.append((shape.link, "box", None, None, 0.0, T, np.asarray(shape.size) / 2))
        elif shape.kind == "cylinder":
            half = R @ np.array([0.0, 0.0, shape.length / 2])
            out.append((shape.link, "capsule", c - half, c + half, shape.radius, None, None))
        elif shape.kind == "sphere":
            out.append((shape.link, "capsule", c, c, shape.radius, None, None))
    return out
