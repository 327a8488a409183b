"""The pybullet world: the O7 on a simulated wrist above a table, objects, ground truth.

World frame: z up, table top at z = 0, x forward. The hand starts in the handshake pose
(fingers along +x, thumb up, palm facing the workspace) at `sim.hand_base_nominal_m`.

The wrist is a kinematic carrier standing in for the user's arm: a fixed constraint between
the hand base and the world whose target moves toward the commanded pose at bounded linear and
angular speed, with a bounded force. pybullet has no mimic joints, so every physics step sets
each coupled joint's position target to its multiplier times its master's measured angle
(which held grasped objects better than gear constraints: field notes). The 7 actuated joints
are position-controlled with the configured speed limit and a torque limit that the grip force
sets, like the O7's own firmware.

Lock-step: a caller steps the world (`step`), faster than real time. Not thread-safe.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation, Slerp

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS, FINGER_ACTUATED, FINGERS, TIP_FRAMES
from config.urdf_read import read_joints
from drivers.types import HandState, JointFault
from sim._quiet import stdout_to_stderr
from sim.objects import ObjectSpec
from sim.transforms import HANDSHAKE_LEFT, HANDSHAKE_RIGHT, invert, matrix, pos_quat

HAND_LABEL = 1
# The simulated servo: velocity command = gain * position error (1/s), clipped to the limit.
SERVO_GAIN_1_S = 60.0
MIMIC_SPEED_MARGIN = 1.2
TABLE_COLOUR = (0.55, 0.45, 0.35, 1.0)


@dataclass(frozen=True)
class SceneObject:
    """An object in the world. `label` is its value in the ground-truth mask; `local_centre`
    the centre of its own bounding box in its frame; `link_T_com` pybullet's base offset."""

    spec: ObjectSpec
    body: int
    label: int
    local_centre: np.ndarray
    link_T_com: np.ndarray


@dataclass(frozen=True)
class Settled:
    """How a scene's objects came to rest (`SimWorld.settle_to_rest`): the simulated
    `seconds` they were left, whether every one was at rest by then (False:
    `sim.settle.max_s` ran out first, or one fell off the table), and whether one touched
    the hand on the way (set down into it, or fallen against it: the fingers may have been
    pushed off their commands, and the object has come to rest somewhere it was not set)."""

    seconds: float
    at_rest: bool
    hand_touched: bool = False


_EYE3 = np.eye(3)


class SimWorld:
    def __init__(self, settings: GraspdSettings, renderer: str | None = None) -> None:
        self.settings = settings
        sim = settings.sim
        with stdout_to_stderr():
            self.client = pb.connect(pb.DIRECT)
        self._c = {"physicsClientId": self.client}
        self.renderer = self._load_renderer(renderer or sim.renderer)
        pb.setGravity(0, 0, -sim.gravity_m_s2, **self._c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=sim.time_step_s, numSolverIterations=sim.solver_iterations, **self._c
        )
        self.dt = sim.time_step_s
        self.steps = 0
        self.objects: list[SceneObject] = []
        self.settled: Settled | None = None  # set by settle_to_rest
        self._table = self._make_table()
        self._load_hand()

    # --- set-up ---------------------------------------------------------------------------

    def _load_renderer(self, wanted: str) -> str:
        """EGL (Mesa's software GL here) when its plugin loads; it must load before any body,
        or bodies render invisible. Otherwise pybullet's tiny CPU renderer."""
        if wanted in ("auto", "egl"):
            import pkgutil

            loader = pkgutil.get_loader("eglRenderer")
            if loader is not None:
                with stdout_to_stderr():
                    plugin = pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin", **self._c)
                if plugin >= 0:
                    return "egl"
            if wanted == "egl":
                raise RuntimeError("the EGL renderer plugin did not load (sim.renderer = 'egl')")
        return "tiny"

    def _make_table(self) -> int:
        sx, sy, sz = self.settings.sim.table_size_m
        half = [sx / 2, sy / 2, sz / 2]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **self._c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_COLOUR, **self._c)
        base = self.settings.sim.hand_base_nominal_m
        body = pb.createMultiBody(0.0, col, vis, [base[0] + 0.15, base[1], -sz / 2], **self._c)
        pb.changeDynamics(body, -1, lateralFriction=self.settings.sim.table_friction, **self._c)
        return body

    def _load_hand(self) -> None:
        s = self.settings
        R = HANDSHAKE_LEFT if s.hand.side == "left" else HANDSHAKE_RIGHT
        self.world_T_hand_nominal = np.eye(4)
        self.world_T_hand_nominal[:3, :3] = R
        self.world_T_hand_nominal[:3, 3] = s.sim.hand_base_nominal_m
        pos, quat = pos_quat(self.world_T_hand_nominal)
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        with stdout_to_stderr():
            self.hand = pb.loadURDF(str(s.hand.urdf), pos, quat, flags=flags, **self._c)
        info = pb.getDynamicsInfo(self.hand, -1, **self._c)
        self._hand_link_T_com = matrix(info[3], info[4])
        n = pb.getNumJoints(self.hand, **self._c)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {"hand_base_link": -1}
        for i in range(n):
            ji = pb.getJointInfo(self.hand, i, **self._c)
            self._link_index[ji[12].decode()] = i
            if ji[2] == pb.JOINT_REVOLUTE:
                self._joint_index[ji[1].decode()] = i
        urdf = read_joints(s.hand.urdf)
        self.joint_names: tuple[str, ...] = tuple(self._joint_index)
        self._revolute = [self._joint_index[j] for j in self.joint_names]
        self._act = [self._joint_index[j] for j in ACTUATED_JOINTS]
        self.lower_act = np.array([urdf[j].lower for j in ACTUATED_JOINTS])
        self.upper_act = np.array([urdf[j].upper for j in ACTUATED_JOINTS])
        # Rows into the revolute-joint vectors: actuated joints, coupled joints, their masters.
        rows = {name: r for r, name in enumerate(self.joint_names)}
        mimics = [j for j in urdf.values() if j.type == "revolute" and j.mimic_of is not None]
        self._act_rows = np.array([rows[j] for j in ACTUATED_JOINTS])
        self._mimic_rows = np.array([rows[j.name] for j in mimics])
        self._mimic_master_rows = np.array([rows[j.mimic_of] for j in mimics])
        self._mimic_master_act = np.array([ACTUATED_JOINTS.index(j.mimic_of) for j in mimics])
        self._mimic_mult = np.array([j.multiplier for j in mimics])
        # Each finger's links, for contact signals; the thumb's tip frame lives on its distal.
        self._finger_links = {
            f: {
                self._link_index[j.child]
                for j in urdf.values()
                if j.child.startswith(f"{f}_") and j.child in self._link_index
            }
            for f in FINGERS
        }
        self._finger_of_link = {
            link: k for k, f in enumerate(FINGERS) for link in self._finger_links[f]
        }
        a = s.actuators
        for i in range(-1, n):
            pb.changeDynamics(
                self.hand,
                i,
                lateralFriction=s.sim.finger_friction,
                spinningFriction=s.sim.finger_spinning_friction_m,
                frictionAnchor=s.sim.friction_anchor,
                **self._c,
            )
        for i in self._revolute:
            # Disable the default velocity motors; the position motors below replace them.
            pb.setJointMotorControl2(self.hand, i, pb.VELOCITY_CONTROL, force=0.0, **self._c)
        self._v_limit = np.full(len(self.joint_names), a.max_velocity_rad_s)
        # A coupled joint moves `multiplier` times as fast as its master; let it keep up.
        self._v_limit[self._mimic_rows] *= self._mimic_mult * MIMIC_SPEED_MARGIN
        self._lever_m = self._finger_levers()
        self._effort = np.full(len(ACTUATED_JOINTS), a.max_effort_nm)
        self._effort_full = np.zeros(len(self.joint_names))
        self._targets = self.lower_act.copy()
        self._apply_actuated_targets()
        com_T = self.world_T_hand_nominal @ self._hand_link_T_com
        cpos, cquat = pos_quat(com_T)
        self._wrist = pb.createConstraint(
            self.hand,
            -1,
            -1,
            -1,
            pb.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            cpos,
            childFrameOrientation=cquat,
            **self._c,
        )
        pb.changeConstraint(self._wrist, cpos, cquat, maxForce=s.sim.wrist_max_force_n, **self._c)
        self._wrist_set = self.world_T_hand_nominal.copy()
        self._wrist_target = self.world_T_hand_nominal.copy()
        self._wrist_moving = False

    def _finger_levers(self) -> np.ndarray:
        """Distance from each actuated joint to its finger's tip at the open pose: grip force
        (N at the tip) times this is the joint torque the firmware limit corresponds to."""
        levers = np.zeros(len(ACTUATED_JOINTS))
        for f, joints in FINGER_ACTUATED.items():
            tip = np.array(
                pb.getLinkState(
                    self.hand,
                    self._link_index[TIP_FRAMES[f]],
                    computeForwardKinematics=True,
                    **self._c,
                )[4]
            )
            for j in joints:
                joint_pos = np.array(
                    pb.getLinkState(
                        self.hand, self._joint_index[j], computeForwardKinematics=True, **self._c
                    )[4]
                )
                levers[ACTUATED_JOINTS.index(j)] = np.linalg.norm(tip - joint_pos)
        return levers

    # --- objects --------------------------------------------------------------------------

    def add_object(
        self,
        spec: ObjectSpec,
        xy_offset_m: Sequence[float] = (0.0, 0.0),
        yaw_rad: float = 0.0,
        world_T_obj: np.ndarray | None = None,
    ) -> SceneObject:
        """Put an object in the world. By default it stands on the table with its bounding
        box centred (in x, y) under the nominal grasp centre, shifted by `xy_offset_m`."""
        body = self._spawn(spec)
        pb.resetBasePositionAndOrientation(body, [0, 0, 0], [0, 0, 0, 1], **self._c)
        info = pb.getDynamicsInfo(body, -1, **self._c)
        link_T_com = matrix(info[3], info[4])
        # pybullet places bodies by their centre of mass; the object frame is the link frame.
        self._set_link_pose(body, link_T_com, np.eye(4))
        lo, hi = (np.array(v) for v in pb.getAABB(body, -1, **self._c))
        local_centre = (lo + hi) / 2
        if world_T_obj is None:
            centre = self.nominal_grasp_centre_world()
            world_T_obj = np.eye(4)
            world_T_obj[:3, :3] = Rotation.from_euler("z", yaw_rad).as_matrix() @ spec.up_rotation()
            c_rot = world_T_obj[:3, :3] @ local_centre
            world_T_obj[:3, 3] = [
                centre[0] + xy_offset_m[0] - c_rot[0],
                centre[1] + xy_offset_m[1] - c_rot[1],
                0.0,
            ]
            self._set_link_pose(body, link_T_com, world_T_obj)
            lo, _ = pb.getAABB(body, -1, **self._c)
            world_T_obj[2, 3] = 0.0005 - lo[2]  # rest just above the table top
        self._set_link_pose(body, link_T_com, world_T_obj)
        dyn = {
            "lateralFriction": self.settings.sim.object_friction,
            "frictionAnchor": self.settings.sim.friction_anchor,
        }
        if spec.mass_kg is not None:
            dyn["mass"] = spec.mass_kg
        pb.changeDynamics(body, -1, **dyn, **self._c)
        obj = SceneObject(spec, body, HAND_LABEL + 1 + len(self.objects), local_centre, link_T_com)
        self.objects.append(obj)
        return obj

    def _spawn(self, spec: ObjectSpec) -> int:
        c = self._c
        if spec.kind == "urdf":
            with stdout_to_stderr():
                return pb.loadURDF(str(spec.path), **c)
        if spec.kind == "cylinder":
            col = pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=spec.radius_m, height=spec.height_m, **c
            )
            vis = pb.createVisualShape(
                pb.GEOM_CYLINDER,
                radius=spec.radius_m,
                length=spec.height_m,
                rgbaColor=spec.rgba,
                **c,
            )
        elif spec.kind == "box":
            half = [v / 2 for v in spec.size_m]
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **c)
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=spec.rgba, **c)
        elif spec.kind == "sphere":
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=spec.radius_m, **c)
            vis = pb.createVisualShape(
                pb.GEOM_SPHERE, radius=spec.radius_m, rgbaColor=spec.rgba, **c
            )
        else:
            scale = [spec.mesh_scale] * 3
            col = pb.createCollisionShape(
                pb.GEOM_MESH, fileName=str(spec.path), meshScale=scale, **c
            )
            vis = pb.createVisualShape(
                pb.GEOM_MESH, fileName=str(spec.path), meshScale=scale, rgbaColor=spec.rgba, **c
            )
        if col < 0 or vis < 0:
            raise ValueError(f"{spec.name}: pybullet could not build its shape")
        return pb.createMultiBody(spec.mass_kg or 0.1, col, vis, **c)

    def _set_link_pose(self, body: int, link_T_com: np.ndarray, world_T_link: np.ndarray) -> None:
        pos, quat = pos_quat(world_T_link @ link_T_com)
        pb.resetBasePositionAndOrientation(body, pos, quat, **self._c)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], **self._c)

    def place_object(self, obj: SceneObject, world_T_obj: np.ndarray) -> None:
        """Put an object at a pose (its own frame), at rest."""
        self._set_link_pose(obj.body, obj.link_T_com, np.asarray(world_T_obj, dtype=float))

    def object_pose(self, obj: SceneObject) -> np.ndarray:
        """world_T_obj (the object's own frame, not its centre of mass)."""
        pos, quat = pb.getBasePositionAndOrientation(obj.body, **self._c)
        return matrix(pos, quat) @ invert(obj.link_T_com)

    def nominal_grasp_centre_world(self) -> np.ndarray:
        c = np.append(self.settings.workspace.nominal_grasp_centre_m, 1.0)
        return (self.world_T_hand_nominal @ c)[:3]

    # --- stepping -------------------------------------------------------------------------

    @property
    def sim_time_ns(self) -> int:
        return round(self.steps * self.dt * 1e9)

    def step(self, n: int = 1) -> None:
        """Advance physics by n steps, coupling mimic joints and moving the wrist each step."""
        for _ in range(n):
            self._drive_joints()
            self._advance_wrist()
            pb.stepSimulation(**self._c)
            self.steps += 1

    def settle_to_rest(self, bodies: Sequence[int]) -> Settled:
        """Step until every body in `bodies` has stayed under both of `sim.settle`'s rest
        speeds for its `rest_hold_s` (at least `min_s`, at most `max_s` of simulated time),
        as a person waits for what they set down to stop before reaching for it. Speeds are
        read at every step: a bar rocking on its base is still for an instant at each turn
        of its swing, and only a stillness that lasts the hold counts. A body that falls off
        the table ends the wait, not at rest. Records and returns the outcome (`settled`),
        with whether any of them touched the hand meanwhile."""
        s = self.settings.sim.settle
        rate = math.radians(s.rest_rate_deg_s)
        table_top = pb.getAABB(self._table, **self._c)[1][2]
        least, hold, most = (round(v / self.dt) for v in (s.min_s, s.rest_hold_s, s.max_s))
        n = calm = 0
        at_rest = touched = False
        while n < most and not at_rest:
            self.step()
            n += 1
            touched = touched or any(self.hand_touches(b) for b in bodies)
            if any(pb.getAABB(b, **self._c)[1][2] < table_top for b in bodies):
                break  # fell off the table: it will not come to rest on it
            still = all(self._is_still(b, s.rest_speed_m_s, rate) for b in bodies)
            calm = calm + 1 if still else 0
            at_rest = n >= least and calm >= hold
        self.settled = Settled(round(n * self.dt, 6), at_rest, touched)
        return self.settled

    def _is_still(self, body: int, speed_m_s: float, rate_rad_s: float) -> bool:
        v, w = pb.getBaseVelocity(body, **self._c)
        return math.hypot(*v) < speed_m_s and math.hypot(*w) < rate_rad_s

    def _drive_joints(self) -> None:
        """The simulated firmware's servo, every physics step: each joint's velocity motor
        tracks `gain * (target - q)`, clipped to the speed limit, with the torque limit as its
        force. Speed stays bounded (a position motor's maxVelocity overshoots in pybullet), and
        a target inside an object squeezes it with the torque limit, like the O7's current
        limit. Coupled joints track their multiplier times their master's measured angle."""
        states = pb.getJointStates(self.hand, self._revolute, **self._c)
        q = np.fromiter((st[0] for st in states), float, len(states))
        v = np.empty_like(q)
        v_act = np.clip(
            SERVO_GAIN_1_S * (self._targets - q[self._act_rows]),
            -self._v_limit[self._act_rows],
            self._v_limit[self._act_rows],
        )
        v[self._act_rows] = v_act
        # A coupled joint follows its master's commanded speed (feed-forward, so the two
        # motors do not fight through the linkage) plus a correction of the coupling error.
        error = self._mimic_mult * q[self._mimic_master_rows] - q[self._mimic_rows]
        v[self._mimic_rows] = np.clip(
            self._mimic_mult * v_act[self._mimic_master_act] + SERVO_GAIN_1_S * error,
            -self._v_limit[self._mimic_rows],
            self._v_limit[self._mimic_rows],
        )
        pb.setJointMotorControlArray(
            self.hand,
            self._revolute,
            pb.VELOCITY_CONTROL,
            targetVelocities=v.tolist(),
            forces=self._effort_full.tolist(),
            **self._c,
        )

    def _advance_wrist(self) -> None:
        """Move the carrier's set point toward the target by at most the speed bounds."""
        if not self._wrist_moving:
            return
        sim = self.settings.sim
        cur, tgt = self._wrist_set, self._wrist_target
        dp = tgt[:3, 3] - cur[:3, 3]
        dist = float(np.linalg.norm(dp))
        # The rotation angle by the trace (a Rotation per step costs 0.1 ms at 1 kHz).
        cos = (float(np.trace(tgt[:3, :3] @ cur[:3, :3].T)) - 1.0) / 2.0
        angle = math.acos(min(1.0, max(-1.0, cos)))
        if dist < 1e-9 and angle < 1e-9:
            self._wrist_moving = False
            return
        frac = 1.0
        if dist > 0:
            frac = min(frac, sim.wrist_max_speed_m_s * self.dt / dist)
        if angle > 0:
            frac = min(frac, sim.wrist_max_angular_speed_rad_s * self.dt / angle)
        new = np.eye(4)
        new[:3, 3] = cur[:3, 3] + frac * dp
        if angle < 1e-9:
            new[:3, :3] = tgt[:3, :3]  # a translation (a lift, a shake): no Slerp to build
        else:
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix([cur[:3, :3], tgt[:3, :3]]))
            new[:3, :3] = slerp([frac]).as_matrix()[0]
        self._wrist_set = new
        pos, quat = pos_quat(new @ self._hand_link_T_com)
        pb.changeConstraint(self._wrist, pos, quat, maxForce=sim.wrist_max_force_n, **self._c)

    # --- hand -----------------------------------------------------------------------------

    def command_hand(self, positions_rad: Sequence[float]) -> None:
        """Targets for the 7 actuated joints, clamped to their limits; NaN is refused."""
        q = np.asarray(positions_rad, dtype=float)
        if q.shape != (len(ACTUATED_JOINTS),) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 7 finite joint targets, got {q!r}")
        self._targets = np.clip(q, self.lower_act, self.upper_act)
        self._apply_actuated_targets()

    def _apply_actuated_targets(self) -> None:
        # Each coupled joint carries its master's torque limit (one motor drives the linkage).
        self._effort_full[self._act_rows] = self._effort
        self._effort_full[self._mimic_rows] = self._effort[self._mimic_master_act]

    def set_force_limits(self, force_n: Sequence[float]) -> None:
        """Grip force per finger (FINGERS order), newtons at the tip -> joint torque limits."""
        f = np.asarray(force_n, dtype=float)
        if f.shape != (len(FINGERS),) or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValueError(f"expected 5 finite, non-negative forces, got {f!r}")
        top = self.settings.actuators.max_fingertip_force_n
        for finger, force in zip(FINGERS, np.minimum(f, top), strict=True):
            for j in FINGER_ACTUATED[finger]:
                k = ACTUATED_JOINTS.index(j)
                self._effort[k] = min(
                    self.settings.actuators.max_effort_nm, force * self._lever_m[k]
                )
        self._apply_actuated_targets()

    @property
    def targets(self) -> np.ndarray:
        return self._targets.copy()

    def contact_forces(self) -> np.ndarray:
        """c_i(t): the summed normal force (N) between each finger's links and anything that
        is not the hand. The whole finger counts: a finger closing on an object often touches
        it with a middle phalanx first (the O7's tactile matrices play this part)."""
        out = np.zeros(len(FINGERS))
        for cp in pb.getContactPoints(bodyA=self.hand, **self._c):
            if cp[2] != self.hand:
                k = self._finger_of_link.get(cp[3])
                if k is not None:
                    out[k] += cp[9]
        return out

    def finger_contacts_with(self, body: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each finger's contact points on `body` (world frame, on the body's surface) and
        their normal forces (N): the measured contacts a trial compares with the plan's."""
        found: dict[str, tuple[list, list]] = {}
        for cp in pb.getContactPoints(bodyA=self.hand, bodyB=body, **self._c):
            k = self._finger_of_link.get(cp[3])
            if k is not None:
                pts, forces = found.setdefault(FINGERS[k], ([], []))
                pts.append(cp[6])
                forces.append(cp[9])
        return {
            f: (np.array(p, dtype=float), np.array(n, dtype=float)) for f, (p, n) in found.items()
        }

    def touches(self, a: int, b: int) -> bool:
        """Whether two bodies (objects, the table: `table`) are in contact."""
        return bool(pb.getContactPoints(bodyA=a, bodyB=b, **self._c))

    @property
    def table(self) -> int:
        return self._table

    def hand_touches(self, body: int) -> bool:
        return bool(pb.getContactPoints(bodyA=self.hand, bodyB=body, **self._c))

    def hand_touches_table(self) -> bool:
        return self.hand_touches(self._table)

    def hand_gap_m(self, body: int, horizon_m: float = 0.5) -> float:
        """The hand's true distance to a body (0 when touching), by the closest points of
        their collision shapes; `horizon_m` when farther."""
        points = pb.getClosestPoints(self.hand, body, horizon_m, **self._c)
        return max(0.0, min((p[8] for p in points), default=horizon_m))

    def hand_table_gap_m(self, horizon_m: float = 0.5) -> float:
        """The hand's true distance to the table (`hand_gap_m`). (The links' bounding boxes
        put the handshake hand's lowest point 3 mm below where its geometry is.)"""
        return self.hand_gap_m(self._table, horizon_m)

    def hand_state(self) -> HandState:
        states = pb.getJointStates(self.hand, self._revolute, **self._c)
        full_q = np.array([s[0] for s in states])
        full_v = np.array([s[1] for s in states])
        pick = [self.joint_names.index(j) for j in ACTUATED_JOINTS]
        return HandState(
            stamp_ns=self.sim_time_ns,
            positions_rad=full_q[pick],
            velocities_rad_s=full_v[pick],
            joint_names=self.joint_names,
            full_positions_rad=full_q,
            full_velocities_rad_s=full_v,
            contact_n=self.contact_forces(),
            faults=(JointFault.NONE,) * len(ACTUATED_JOINTS),
        )

    def link_pose(self, link: str) -> np.ndarray:
        """world_T_link of a hand link or fingertip frame."""
        i = self._link_index[link]
        if i == -1:
            return self.wrist_pose()
        st = pb.getLinkState(self.hand, i, computeForwardKinematics=True, **self._c)
        return matrix(st[4], st[5])

    # --- wrist ----------------------------------------------------------------------------

    def command_wrist(self, world_T_hand: np.ndarray) -> None:
        T = np.asarray(world_T_hand, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("world_T_hand must be a finite 4x4 transform")
        R = T[:3, :3]
        # (A cheap check: the carrier is commanded every physics step in the trials.)
        if float(np.abs(R @ R.T - _EYE3).max()) > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError("world_T_hand's rotation is not a proper rotation")
        self._wrist_target = T.copy()
        self._wrist_moving = True

    def place_hand(self, world_T_hand: np.ndarray) -> None:
        """Set the hand's pose at once (scene set-up, before any contact); the carrier then
        holds it there."""
        self.command_wrist(world_T_hand)
        self._wrist_set = self._wrist_target.copy()
        com = self._wrist_set @ self._hand_link_T_com
        pos, quat = pos_quat(com)
        pb.resetBasePositionAndOrientation(self.hand, pos, quat, **self._c)
        pb.changeConstraint(
            self._wrist, pos, quat, maxForce=self.settings.sim.wrist_max_force_n, **self._c
        )

    def wrist_pose(self) -> np.ndarray:
        """world_T_hand as the hand base actually is."""
        pos, quat = pb.getBasePositionAndOrientation(self.hand, **self._c)
        return matrix(pos, quat) @ invert(self._hand_link_T_com)

    @property
    def wrist_target(self) -> np.ndarray:
        return self._wrist_target.copy()

    # --- life cycle -----------------------------------------------------------------------

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            with stdout_to_stderr():
                pb.disconnect(self.client)
        self.client = None  # type: ignore[assignment]

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def settle_steps(dt: float, seconds: float = 0.3) -> int:
    return max(1, math.ceil(seconds / dt))
