"""One grasp trial in the simulator: perceive -> plan -> execute -> judge (`graspd trial`).

The world runs lock-step (`sim.world.SimWorld`, one 1 ms physics step per control tick, as
fast as the machine allows) and is driven through the daemon's own parts: the supervisor
(`service.supervisor`) decides, the control loop (`service.control.loop`, ticked with the
simulator's clock) streams Ruckig-limited joint commands to the simulated hand, and grip
control (`service.control.grip`, at the daemon's grip rate) closes and holds. Frames are
rendered and perceived at `eval.camera_rate_hz` of simulated time, as the daemon's simulator
renders them; the planner runs in this process. While perception or the planner computes, the
world waits (lock-step): the latencies reported are their wall times on this machine plus the
simulated time between them (`timings_ms`, docs/evaluation.md).

After the grasp the wrist, standing in for the person's arm, lifts the object `eval.lift_m`
over `eval.lift_s`, holds `eval.hold_s`, then shakes (`service.eval.judge` for the verdict).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS, FINGERS
from service.api import ApiError, Command, GraspArgs
from service.control.grip import GripController
from service.control.loop import ControlEvent, ControlLoop, EventKind
from service.control.poses import pose_reached
from service.daemon.messages import TargetRef
from service.eval.approach import APPROACHES, place_above
from service.eval.judge import KNOCK_PHASES, Carry, GraspOutcome, Knock, Verdict, judge, tilt_deg
from service.eval.metrics import segmentation_score
from service.supervisor import GRIPPING, Action, Mode, PlannerLost, Supervisor

CAMERAS = ("front", "wrist", "top", "fixed")
NOISE = ("none", "realsense")
WRIST = ("fixed", "planned")
# Clutter comes from the catalogue (a seeded choice per object).
CLUTTER_OBJECTS = ("cube", "sphere", "block", "cylinder")
_SAMPLE_EVERY_S = 0.01  # the carried object's track is sampled this often
_RECENT_FRAMES = 8  # perceived frames kept for scoring the one the executed plan used


@dataclass(frozen=True)
class TrialSpec:
    """What to try. `offset_range_m`: the target is set down at a seeded random offset within
    this of the nominal grasp centre, on the table, away from the palm (Table 2's protocol);
    `yaw_range_deg`: at a seeded yaw within +/- this; `clutter`: this many catalogue objects
    around it; `force`: a grip level name or newtons (None: the configured default);
    `approach`: where the person holds the hand (`service.eval.approach`)."""

    object: str = "cylinder"
    camera: str = "front"
    seed: int = 0
    offset_range_m: float = 0.0
    yaw_range_deg: float = 0.0
    noise: str = "none"
    wrist: str = "fixed"
    clutter: int = 0
    mass_kg: float | None = None
    force: str | float | None = None
    shake: bool = True
    approach: str = "side"

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise ValueError(f"camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")
        if self.noise not in NOISE:
            raise ValueError(f"noise must be none or realsense, got {self.noise!r}")
        if self.wrist not in WRIST:
            raise ValueError(f"wrist must be fixed or planned, got {self.wrist!r}")
        if self.approach not in APPROACHES:
            raise ValueError(
                f"approach must be one of {', '.join(APPROACHES)}, got {self.approach!r}"
            )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not (math.isfinite(self.offset_range_m) and 0.0 <= self.offset_range_m <= 0.3):
            raise ValueError(f"offset range must be 0-0.3 m, got {self.offset_range_m!r}")
        if not (math.isfinite(self.yaw_range_deg) and 0.0 <= self.yaw_range_deg <= 180.0):
            raise ValueError(f"yaw range must be 0-180 degrees, got {self.yaw_range_deg!r}")
        if not (isinstance(self.clutter, int) and 0 <= self.clutter <= 4):
            raise ValueError(f"clutter must be 0-4 objects, got {self.clutter!r}")
        if self.mass_kg is not None and not (
            math.isfinite(self.mass_kg) and 0.0 < self.mass_kg <= 5.0
        ):
            raise ValueError(f"mass must be in (0, 5] kg, got {self.mass_kg!r}")


@dataclass(frozen=True)
class TrialResult:
    """Everything a trial measured, JSON-ready through `as_dict`."""

    spec: TrialSpec
    success: bool
    failure: str | None
    grade: str
    detail: str
    offset_m: tuple[float, float]
    yaw_rad: float
    objects: tuple[str, ...]
    segmentation: dict[str, float] | None  # precision, recall, iou of the planned frame
    centre_error_mm: float | None  # perceived target centre vs the truth
    contact_centring_mm: float | None  # mean over fingers: planned vs measured at first touch
    contact_centring_per_finger_mm: dict[str, float]
    contact_centring_settled_mm: float | None  # the same with the grip settled (pressed on)
    eta_empty: float | None
    timings_ms: dict[str, float]
    plan: dict[str, Any]
    slip_mm: float | None  # the object's largest movement in the hand during the hold
    lift_shift_mm: float | None  # its movement in the hand during the lift (reported)
    guided_moves_mm: list[list[float]]  # the person's moves when told out_of_reach (world)
    guided_reasks: int  # times the person let go and asked again from the open hand
    shake_ok: bool | None
    shake_failure: str | None
    shake_slip_mm: float | None
    knocked_over: dict[str, Any] | None  # `Knock` (phase, t_s, tilt_deg, bound_deg), or None
    settled: dict[str, Any] | None  # how the objects came to rest when set down (`Settled`)
    final_world_T_obj: list[list[float]]
    final_hand_T_obj: list[list[float]]
    events: tuple[str, ...]
    sim_s: float
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["spec"] = asdict(self.spec)
        return out


@dataclass(frozen=True, eq=False)
class PerceivedScene:
    """A perceived scene as the supervisor sees it (the daemon's `SceneRef`), holding the
    `SceneModel` itself for the planner in this process."""

    stamp_ns: int
    target: TargetRef | None
    seed_pixel: tuple[int, int] | None
    model: Any


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """A perceived frame kept for pictures: the colour image, the predicted and true masks,
    the scene, and the camera geometry."""

    color: np.ndarray
    predicted: np.ndarray
    truth: np.ndarray
    scene: Any
    intrinsics: Any
    hand_T_cam: np.ndarray


# A disturbance for staged tests: called every physics step with the world, the phase
# ("grasp", "release" and "guide" when told to move, "lift", "hold", "shake") and the phase's
# elapsed simulated seconds.
Disturb = Callable[[Any, str, float], None]


def scene_layout(settings: GraspdSettings, spec: TrialSpec, attempt: int = 0):
    """The seeded `SceneRequest` of a trial (attempt > 0: a re-draw after an overlap)."""
    from sim.scene import SceneRequest

    rng = np.random.default_rng([spec.seed, attempt, 20261213])
    offset = (0.0, 0.0)
    if spec.offset_range_m > 0.0:
        # Uniform over a half disc on the table, away from the palm (the palm faces -y for the
        # left hand in the handshake pose, +y for the right): the object stands where a
        # person would set it down in front of the hand, never through it.
        r = spec.offset_range_m * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, 0.0)
        if settings.hand.side == "right":
            a = -a
        offset = (r * math.cos(a), r * math.sin(a))
    yaw = math.radians(rng.uniform(-spec.yaw_range_deg, spec.yaw_range_deg))
    clutter = tuple(str(rng.choice(CLUTTER_OBJECTS)) for _ in range(spec.clutter))
    return SceneRequest(
        objects=(spec.object, *clutter),
        offset_m=(offset[0], offset[1], 0.0),
        yaw_rad=yaw,
        mass_kg=spec.mass_kg,
        seed=int(rng.integers(2**31)),
        hand_clearance_m=settings.eval.clearance_m,
    )


LAYOUT_DRAWS = 25
# Past LAYOUT_DRAWS, the first draw is set down this much farther from the palm at a time, at
# most LAYOUT_PUSHES times.
LAYOUT_PUSH_M = 0.005
LAYOUT_PUSHES = 12


def _pushed_from_palm(settings: GraspdSettings, request, distance_m: float):
    """`request` with its target `distance_m` farther along the palm's normal (world -y for
    the left hand in the handshake pose, +y for the right)."""
    away = -1.0 if settings.hand.side == "left" else 1.0
    x, y, z = request.offset_m
    return replace(request, offset_m=(x, y + away * distance_m, z))


def build_trial_world(settings: GraspdSettings, spec: TrialSpec, renderer: str | None = None):
    """The world of a trial: its seeded layout, re-drawn (seeded) while an object would stand
    within `eval.clearance_m` of the hand (a person sets an object down clear of the hand),
    touches the hand while it settles, or does not come to rest on the table
    (`SimWorld.settle_to_rest`).
    An object too large for any of LAYOUT_DRAWS draws to keep clear (wide_block at some
    yaws) is set down as the first draw, farther from the palm in LAYOUT_PUSH_M steps, as a
    person would. With `spec.approach == "above"` the hand is held palm down over the target
    (`service.eval.approach.place_above`, which raises ValueError where it cannot), and a
    layout is drawn again while another object would stand within `eval.clearance_m` of it."""
    import pybullet as pb

    from sim.scene import build_scene

    draws = [scene_layout(settings, spec, a) for a in range(LAYOUT_DRAWS)]
    pushes = [
        _pushed_from_palm(settings, draws[0], k * LAYOUT_PUSH_M)
        for k in range(1, LAYOUT_PUSHES + 1)
    ]
    for request in draws + pushes:
        world, placed = build_scene(settings, request, renderer)
        others = placed
        if spec.approach == "above":
            # The person turns the hand over the target, which it then stands exactly
            # `above_clearance_m` from; the others must keep clear of the hand there.
            try:
                place_above(world, placed[0], settings, spec.camera)
            except BaseException:
                world.close()
                raise
            others = placed[1:]
        # A layout whose objects do not come to rest on the table (a clutter object can fall
        # off it), or one of which touched the hand on the way (set down into it: the
        # fingers are knocked off their commands, and the trial would begin with a fault),
        # is set down again, as a person would.
        settled = world.settled
        clear = settled is not None and settled.at_rest and not settled.hand_touched
        clear = clear and all(
            not pb.getClosestPoints(
                world.hand, obj.body, settings.eval.clearance_m, physicsClientId=world.client
            )
            for obj in others
        )
        if clear:
            return world, placed, request
        world.close()
    raise ValueError(
        f"no layout of {spec.object!r} comes to rest clear of the hand in {LAYOUT_DRAWS} draws, "
        f"nor the first set down up to {LAYOUT_PUSHES * LAYOUT_PUSH_M * 1e3:.0f} mm farther off"
    )


def _force_of(settings: GraspdSettings, force: str | float | None) -> float:
    g = settings.grip
    if force is None:
        return g.levels_n[g.default_level]
    if isinstance(force, str):
        if force not in g.levels_n:
            raise ValueError(f"unknown grip level {force!r} (known: {', '.join(g.levels_n)})")
        return g.levels_n[force]
    f = float(force)
    if not (math.isfinite(f) and 0.0 < f <= settings.actuators.max_fingertip_force_n):
        raise ValueError(f"force must be in (0, {settings.actuators.max_fingertip_force_n}] N")
    return f


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


@dataclass
class _Record:
    """What the run collects on the way."""

    events: list[dict[str, Any]] = field(default_factory=list)
    frames: dict[int, dict[str, Any]] = field(default_factory=dict)  # by stamp
    compute_s: float = 0.0  # wall seconds the world waited for perception and planning
    first_frame_v: float | None = None  # virtual time (sim + compute) of the first frame
    plan_v: float | None = None
    first_command_v: float | None = None
    plans: list[dict[str, Any]] = field(default_factory=list)
    executed: Any = None  # the plan being executed (the last accepted)
    executed_stamp: int | None = None
    executed_model: str | None = None  # the primitive its target model had ("none": points)
    plan_world_T_hand: np.ndarray | None = None
    table_contact_s: float | None = None
    terminal: dict[str, Any] | None = None
    first_touch: dict[str, np.ndarray] = field(default_factory=dict)  # finger -> world point
    lift_shift_m: float | None = None  # the object's movement in the hand during the lift
    guided_moves: list[list[float]] = field(default_factory=list)  # world mm, as told
    reasks: int = 0  # released and asked again before moving (`_ask_again_open`)
    knocked: Knock | None = None  # the target tipped over before it was held


class _Trial:
    def __init__(
        self,
        settings: GraspdSettings,
        spec: TrialSpec,
        world,
        placed,
        disturb: Disturb | None,
        keep_frames: bool,
    ) -> None:
        from planning.planner import GraspPlanner
        from service.perceive_cli import hand_model
        from sim.devices import SimHand

        self.s = settings
        self.spec = spec
        self.world = world
        self.target = placed[0]
        self.disturb = disturb
        self.keep_frames = keep_frames
        self.kept: list[FrameRecord] = []
        self.rec = _Record()
        self.model = hand_model(settings)
        lo, hi = self.model.lower_act, self.model.upper_act
        self.open_q = lo.copy()
        self.hand = SimHand(world)
        # The depth noise is seeded per trial, as `sim.devices.SimCamera` seeds it per camera.
        noisy = spec.noise == "realsense"
        self.noise_rng = np.random.default_rng(spec.seed) if noisy else None
        self.control = ControlLoop(
            self.hand, settings, lo, hi, on_event=self._on_control, clock_ns=self._now
        )
        self.grip = GripController(settings.grip, lo, hi)
        self.grip_on = False
        self.force_sent: list[float] | None = None
        self.sup = Supervisor(settings.supervisor, self.open_q)
        self.planner = GraspPlanner(
            settings.for_planning(),
            model=self.model,
            leaf_size=settings.perception.bvh_leaf_size,
            point_radius_m=settings.perception.voxel_size_m / 2,
        )
        self.psettings = settings.for_perception()
        self.control_events: list[ControlEvent] = []
        self.recent: dict[int, tuple[Any, np.ndarray, Any]] = {}
        self.pinned: tuple[Any, np.ndarray, Any] | None = None  # the executed plan's frame
        self.pending_plan: tuple[int, Any] | None = None
        self.wrist_path: list[np.ndarray] = []
        self.wrist_attempt = 0
        self.wrist_deadline_ns = 0
        self.wrist_waypoints = 0
        self.next_frame_ns = 0
        self.frame_period_ns = int(1e9 / settings.eval.camera_rate_hz)
        self.grip_every = max(1, round(1.0 / (settings.daemon.grip_rate_hz * world.dt)))
        self.watchdog_every = max(1, round(1.0 / (settings.daemon.watchdog_rate_hz * world.dt)))
        self.t0_ns = world.sim_time_ns
        self.steps = 0
        self.rest_R = world.object_pose(self.target)[:3, :3].copy()  # settled, as set down
        self.sample_every = max(1, round(_SAMPLE_EVERY_S / world.dt))  # steps

    # --- clocks ------------------------------------------------------------------------------

    def _now(self) -> int:
        return self.world.sim_time_ns

    def _t(self) -> float:
        return (self.world.sim_time_ns - self.t0_ns) / 1e9

    def _virtual(self) -> float:
        """Seconds as a real-time system would have lived them: simulated time plus the wall
        time the world waited for computation."""
        return self._t() + self.rec.compute_s

    # --- the daemon's parts ------------------------------------------------------------------

    def _on_control(self, event: ControlEvent) -> None:
        self.control_events.append(event)

    def _do(self, actions: list[Action]) -> None:
        for a in actions:
            try:
                self._act(a)
            except Exception as exc:  # as the daemon: a failed action holds and faults
                self.control.hold()
                if a.kind not in ("event", "hold", "stop_wrist"):
                    detail = f"{a.kind}: {type(exc).__name__}: {exc}"
                    self._do(self.sup.on_action_failed(a.kind, detail))

    def _act(self, action: Action) -> None:
        kind, data = action.kind, action.data
        loop = self.control
        if kind == "event":
            self.rec.events.append({"t_s": round(self._t(), 4), **data})
            if data["event"] in ("gave_up", "out_of_reach", "fault") and self.rec.terminal is None:
                self.rec.terminal = dict(data)
        elif kind == "plan":
            self.grip_on = False
            self._plan(data)
        elif kind == "follow":
            self.grip_on = False
            loop.acknowledge()
            loop.follow(data["waypoints"], tag=data["tag"], guard_contact=data["guard"])
        elif kind == "wrist":
            self._stop_wrist(command=False)
            path = np.asarray(data["poses"])
            start = self.world.wrist_pose()
            self.wrist_path = [start @ p for p in path[1:]]
            self.wrist_waypoints = len(self.wrist_path)
            self.wrist_attempt = int(data["attempt"])
            self._next_wrist_waypoint()
        elif kind == "stop_wrist":
            self._stop_wrist(command=True)
        elif kind == "grip":
            q_grasp, fingers, force_n, limit = data
            self.grip.close(q_grasp, fingers, force_n, limit)
            self.grip_on = True
        elif kind == "tighten":
            for line in self.grip.tighten():
                self.rec.events.append(
                    {"t_s": round(self._t(), 4), "event": "tighten", "detail": line}
                )
        elif kind == "hold":
            loop.hold(release_blocked=data == "release_blocked")
            self._stop_wrist(command=True)
        elif kind == "open":
            self.grip_on = False
            loop.set_target(np.asarray(data), check_tracking=False)
        elif kind == "acknowledge":
            loop.acknowledge()
        elif kind in ("seed", "preshape"):
            pass  # no seed pixel in a trial; no preshape command is sent
        else:
            raise ValueError(f"unknown action {kind!r}")

    def _plan(self, data: dict[str, Any]) -> None:
        from planning.grasp_types import PlanRequest

        q_start = np.clip(self.control.commanded, self.model.lower_act, self.model.upper_act)
        request = PlanRequest(
            wrist=data["wrist"],
            relaxation=int(data["relaxation"]),
            seed=self.spec.seed * 100 + int(data["attempt"]),
        )
        t0 = time.perf_counter()
        scene = data["scene"].model
        try:
            result = self.planner.plan(scene, q_start, request)
        except Exception as exc:  # as the daemon's planning process reports it: plan_error
            text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            result = replace(PlannerLost(f"the planner failed: {text}"), code="plan_error")
        wall = time.perf_counter() - t0
        self.rec.compute_s += wall
        self.rec.plans.append(
            {
                "attempt": int(data["attempt"]),
                "ok": bool(result.ok),
                "code": None if result.ok else result.code,
                "reason": "" if result.ok else result.reason,
                "wall_ms": round(wall * 1e3, 3),
                "timings_ms": {
                    k: round(float(v), 3) for k, v in getattr(result, "timings_ms", {}).items()
                },
                "relaxation": int(data["relaxation"]),
                "mode": getattr(result, "mode", None),
            }
        )
        if result.ok:
            self.rec.executed = result
            self.rec.executed_stamp = int(scene.stamp_ns)
            target = scene.target
            self.rec.executed_model = None if target is None else str(target.primitive_hand.kind)
            # Pinned: the kept frames roll over (8 of them, 1.6 s at 5 Hz) before the grasp
            # ends, and this is the one the trial is scored on.
            self.pinned = self.recent.get(int(scene.stamp_ns))
            self.rec.plan_world_T_hand = self.world.wrist_pose()
            if self.rec.plan_v is None:
                self.rec.plan_v = self._virtual()
        self.pending_plan = (int(data["attempt"]), result)

    def _next_wrist_waypoint(self) -> None:
        if self.wrist_path:
            self.world.command_wrist(self.wrist_path[0])
            timeout = self.s.daemon.wrist_waypoint_timeout_s
            self.wrist_deadline_ns = self._now() + int(timeout * 1e9)

    def _stop_wrist(self, command: bool) -> None:
        if self.wrist_path and command:
            self.world.command_wrist(self.world.wrist_pose())
        self.wrist_path = []

    def _wrist_step(self) -> None:
        if not self.wrist_path:
            return
        d = self.s.daemon
        if pose_reached(
            self.world.wrist_pose(), self.wrist_path[0], d.wrist_reached_m, d.wrist_reached_rad
        ):
            self.wrist_path.pop(0)
            if self.wrist_path:
                self._next_wrist_waypoint()
            else:
                self._do(self.sup.on_wrist(True, "", self._now(), self.wrist_attempt))
            return
        if self._now() > self.wrist_deadline_ns:
            k = self.wrist_waypoints - len(self.wrist_path) + 1
            self.wrist_path = []
            why = f"waypoint {k} of {self.wrist_waypoints} not reached in time"
            self._do(self.sup.on_wrist(False, why, self._now(), self.wrist_attempt))

    def _grip_step(self) -> None:
        if not self.grip_on:
            return
        mode = self.sup.mode
        if mode not in GRIPPING and mode != Mode.FAULT:
            self.grip_on = False
            return
        state = self.control.last_state
        if state is None:
            return
        out = self.grip.update(state)
        if self.sup.mode == Mode.CLOSING:
            self._record_touches()
        force = [round(float(f), 3) for f in out.force_n]
        if force != self.force_sent:
            self.hand.set_force_limits(force)
            self.force_sent = force
        if mode in GRIPPING:
            self.control.set_target(out.targets_rad, check_tracking=False)
        self._do(self.sup.on_grip(out, self._now()))

    # --- perception --------------------------------------------------------------------------

    def _frame(self) -> None:
        from perception.pipeline import perceive
        from service.perceive_cli import hand_shape_for
        from sim.cameras import render, with_depth_noise

        t0 = time.perf_counter()
        view = render(self.world, self.spec.camera)
        frame = view.frame
        if self.noise_rng is not None:
            frame = with_depth_noise(frame, self.world.settings, self.noise_rng)
        render_s = time.perf_counter() - t0
        if self.rec.first_frame_v is None:
            self.rec.first_frame_v = self._virtual()
        state = self.world.hand_state()
        hand = hand_shape_for(
            self.s, dict(zip(ACTUATED_JOINTS, state.positions_rad.tolist(), strict=True))
        )
        t1 = time.perf_counter()
        result = perceive(frame, self.psettings, hand)
        perceive_s = time.perf_counter() - t1
        self.rec.compute_s += perceive_s
        scene = result.scene
        truth_mask = view.mask == self.target.label
        info: dict[str, Any] = {
            "render_ms": render_s * 1e3,
            "perceive_ms": perceive_s * 1e3,
            "found": scene.found,
            "failure": None if scene.failure is None else scene.failure.value,
        }
        if scene.found:
            hand_T_world = np.linalg.inv(self.world.wrist_pose())
            centre = (
                hand_T_world
                @ self.world.object_pose(self.target)
                @ np.append(self.target.local_centre, 1.0)
            )
            info["centre_error_mm"] = float(
                np.linalg.norm(np.asarray(scene.target.centre_hand) - centre[:3]) * 1e3
            )
            info["eta_empty"] = float(scene.target.eta_empty)
            # The pixel mask costs 0.1-0.5 s: it is scored afterwards, for the frame the
            # executed plan was made on (`score_frame`); the recent frames are kept for that.
            self.recent[int(scene.stamp_ns)] = (result, truth_mask, frame)
            while len(self.recent) > _RECENT_FRAMES:
                self.recent.pop(next(iter(self.recent)))
        self.rec.frames[int(scene.stamp_ns)] = info
        target = None
        if scene.target is not None:
            # As the daemon's perception worker summarises it: the centre in the world too,
            # so that the supervisor's "has it moved" check holds while the wrist moves.
            centre = np.asarray(scene.target.centre_hand, dtype=float)
            world_T_hand = self.world.wrist_pose()
            target = TargetRef(centre, world_T_hand[:3, :3] @ centre + world_T_hand[:3, 3])
        perceived = PerceivedScene(int(scene.stamp_ns), target, None, scene)
        self._do(self.sup.on_scene(perceived, self._now()))

    # --- the run -----------------------------------------------------------------------------

    def _step(self, phase: str, phase_t: float) -> None:
        """One control period and one physics step, with everything due in it."""
        now = self._now()
        if (
            now >= self.next_frame_ns
            and self.sup.mode != Mode.IDLE
            and (phase == "grasp" or self.s.eval.perceive_while_carrying)
        ):
            self.next_frame_ns = now + self.frame_period_ns
            self._frame()
        if self.pending_plan is not None:
            attempt, result = self.pending_plan
            self.pending_plan = None
            self._do(self.sup.on_plan(attempt, result, self._now()))
        self.control.tick()
        events, self.control_events = self.control_events, []
        for e in events:
            if e.kind == EventKind.MOTION_STARTED:
                if self.rec.first_command_v is None:
                    self.rec.first_command_v = self._virtual()
                continue
            self._do(self.sup.on_control(e, self._now()))
        if self.steps % self.grip_every == 0:
            self._grip_step()
        self._wrist_step()
        if self.steps % self.watchdog_every == 0:
            self._do(self.sup.on_tick(self._now()))
        if self.disturb is not None:
            self.disturb(self.world, phase, phase_t)
        self.world.step(1)
        self.steps += 1
        if self.rec.table_contact_s is None and self.world.hand_touches_table():
            self.rec.table_contact_s = self._t()
        if phase in KNOCK_PHASES and self.steps % self.sample_every == 0:
            self._watch_tilt(phase)

    def _watch_tilt(self, phase: str) -> None:
        """The first moment the target lay tipped past `eval.knocked_over_deg` from where it
        stood, touching no part of the hand. An object turned in the closing fingers is not
        knocked over: at 4353a2a, which did not ask, 11 of Table 1's blocks, one cylinder and
        7 slim cylinders turned past 45 deg as the fingers closed, and were held. Propped on
        them at a slant, it is knocked over once they let go and it falls."""
        if self.rec.knocked is not None:
            return
        tilt = tilt_deg(self.rest_R, self.world.object_pose(self.target)[:3, :3])
        if tilt > self.s.eval.knocked_over_deg and not self.world.hand_touches(self.target.body):
            bound = self.s.eval.knocked_over_deg
            self.rec.knocked = Knock(phase, round(self._t(), 3), round(tilt, 1), bound)

    def grasp(self) -> GraspOutcome:
        self.control.begin(self.world.hand_state())
        fixed = self.spec.wrist == "fixed"
        moves_left = self.s.eval.guided_moves if fixed else 0
        reasks_left = self.s.eval.guided_reasks if fixed else 0
        while True:
            outcome = self._grasp_once()
            if outcome.failure != "out_of_reach" or moves_left <= 0:
                return outcome
            told = self.rec.terminal or {}
            if told.get("release_first") is True and reasks_left > 0:
                # The advice was measured with the fingers on the object they had just pushed
                # (and hid from the camera): of 17 such moves in the 9c238b0 run, 1 ended held.
                # The person lets go and asks again; the hand has not moved, so no move is spent.
                reasks_left -= 1
                self._ask_again_open()
            else:
                moves_left -= 1
                self._move_as_told(told)
            if self.rec.terminal is not None:  # a fault while the hand opened or moved
                return self._failed(self.rec.terminal)

    def _ask_again_open(self) -> None:
        """The person releases the grip, and the next grasp command (a new request, timed
        from its own first frame) measures the object with the hand open."""
        self.rec.terminal = None
        self.rec.reasks += 1
        self._release_before_moving()
        self.rec.first_frame_v = self.rec.first_command_v = None

    def _move_as_told(self, event: dict[str, Any]) -> None:
        """The person follows an `out_of_reach` answer: the hand moves by its offset (hand
        frame), at most `guided_max_move_m`, smoothly over `guided_move_s`, and comes to rest;
        then the next grasp command is a new request, timed from its own first frame."""
        e = self.s.eval
        self.rec.terminal = None
        self._release_before_moving()
        if self.rec.terminal is not None:  # a fault while the hand opened
            return
        start = self.world.wrist_pose()
        move = start[:3, :3] @ np.asarray(event.get("offset_m", (0.0, 0.0, 0.0)), dtype=float)
        length = float(np.linalg.norm(move))
        if length > e.guided_max_move_m:
            move *= e.guided_max_move_m / length
        # A person sees the table and does not drive the hand into it, whatever the advice.
        # The hand moves without turning, so a move down shrinks its gap by as much.
        move[2] = max(move[2], min(0.0, e.guided_table_clearance_m - self.world.hand_table_gap_m()))
        self.rec.guided_moves.append([round(float(v) * 1e3, 1) for v in move])

        def moved(t: float) -> np.ndarray:
            pose = start.copy()
            pose[:3, 3] += move * _min_jerk(t / e.guided_move_s)
            return pose

        self._carry("guide", e.guided_move_s, moved, [])
        # The new request's latency is its own (the first may have moved the fingers already).
        self.rec.first_frame_v = self.rec.first_command_v = None

    def _release_before_moving(self) -> None:
        """Before moving the hand, the person lets go of what the fingers touched: a failed
        closing leaves them resting on the object, and a hand moved like that drags it along.
        Only an explicit `release` opens the hand (docs/design.md), so the person sends one
        and waits for the opening to end (a hand already open ends it at once)."""
        _, actions = self.sup.on_command(Command("release", "person", None), self._now())
        self._do(actions)
        limit = self.s.eval.grasp_timeout_s
        start = self._t()
        while self.sup.mode == Mode.RELEASING and self._t() - start < limit:
            self._step("release", self._t() - start)

    def _grasp_once(self) -> GraspOutcome:
        args = GraspArgs(None, self.spec.wrist, _force_of(self.s, self.spec.force))
        try:
            _, actions = self.sup.on_command(Command("grasp", "trial", args), self._now())
        except ApiError as exc:  # refused: a fault since the last answer (say, while moving)
            return GraspOutcome(False, "fault", str(exc))
        self._do(actions)
        limit = self.s.eval.grasp_timeout_s
        start = self._t()
        while self._t() - start < limit:
            self._step("grasp", self._t() - start)
            if self.sup.mode == Mode.HOLDING:
                return GraspOutcome(
                    True,
                    target_fingers=tuple(self.world.finger_contacts_with(self.target.body)),
                    table_contact_s=self.rec.table_contact_s,
                )
            if self.rec.terminal is not None:
                return self._failed(self.rec.terminal)
        return GraspOutcome(
            False, "timeout", f"no verdict within {limit:.0f} s (mode {self.sup.mode})"
        )

    def _failed(self, event: dict[str, Any]) -> GraspOutcome:
        kind = event["event"]
        if kind == "out_of_reach":
            return GraspOutcome(False, "out_of_reach", str(event.get("reason", "")))
        if kind == "fault":
            return GraspOutcome(False, "fault", str(event.get("detail", "")))
        why = str(event.get("reason", ""))
        if "usable scene" in why or "no_object_model" in why:
            code = "not_detected"
        elif "grip failed" in why:
            code = "grip_failed"
        elif "halted" in why or "refused" in why or "wrist stopped" in why or "moved" in why:
            code = "execution_halted"
        elif "stalled" in why:
            code = "fault"
        else:
            code = "no_plan"
        return GraspOutcome(False, code, why)

    def _hand_p_obj(self) -> np.ndarray:
        hand_T_world = np.linalg.inv(self.world.wrist_pose())
        p = self.world.object_pose(self.target) @ np.append(self.target.local_centre, 1.0)
        return (hand_T_world @ p)[:3]

    def _obj_z(self) -> float:
        return float(self.world.object_pose(self.target)[2, 3])

    def _carry(
        self,
        phase: str,
        seconds: float,
        wrist_at: Callable[[float], np.ndarray] | None,
        track: list,
    ) -> None:
        every = self.sample_every
        n = max(1, round(seconds / self.world.dt))
        for k in range(n):
            t = k * self.world.dt
            if wrist_at is not None:
                self.world.command_wrist(wrist_at(t))
            self._step(phase, t)
            if k % every == 0 or k == n - 1:
                track.append((self._t(), self._hand_p_obj()))

    def _carry_of(self, track: list, z0: float, lift_rise_m: float | None = None) -> Carry:
        in_hand = bool(self.world.finger_contacts_with(self.target.body))
        on_table = self.world.touches(self.target.body, self.world.table)
        return Carry(
            np.array([t for t, _ in track]),
            np.array([p for _, p in track]),
            self._obj_z() - z0,
            in_hand,
            on_table,
            lift_rise_m,
        )

    def carry(self) -> tuple[Carry, Carry | None]:
        e = self.s.eval
        start = self.world.wrist_pose()
        z0 = self._obj_z()
        track: list = [(self._t(), self._hand_p_obj())]

        def lifted(t: float) -> np.ndarray:
            pose = start.copy()
            pose[2, 3] += e.lift_m * _min_jerk(t / e.lift_s)
            return pose

        self._carry("lift", e.lift_s, lifted, track)
        # The measure is the movement during the hold; how far the object settled in
        # the grip while the table's support went away (it tilts about the grip) is reported.
        self.rec.lift_shift_m = float(np.linalg.norm(track[-1][1] - track[0][1]))
        lift_rise = self._obj_z() - z0
        track = [track[-1]]
        top = lifted(e.lift_s)
        self._carry("hold", e.hold_s, lambda t: top, track)
        hold = self._carry_of(track, z0, lift_rise)
        if not self.spec.shake:
            return hold, None
        w = 2 * math.pi * e.shake_frequency_hz
        per_axis = e.shake_cycles / e.shake_frequency_hz
        for axis in range(3):

            def shaken(t: float, axis: int = axis) -> np.ndarray:
                pose = top.copy()
                # 1 - cos: from rest to rest (a sine would start with a step in speed).
                pose[axis, 3] += e.shake_amplitude_m * (1.0 - math.cos(w * t))
                return pose

            self._carry("shake", per_axis, shaken, track)
        return hold, self._carry_of(track, z0)

    def score_frame(self, stamp: int | None) -> dict[str, float] | None:
        """Segmentation precision, recall and IoU of a kept frame (None if not kept)."""
        kept = self.recent.get(stamp) if stamp is not None else None
        pinned = self.pinned
        if kept is None and pinned is not None and int(pinned[0].scene.stamp_ns) == stamp:
            kept = pinned
        if kept is None:
            return None
        result, truth_mask, frame = kept
        k = frame.intrinsics
        predicted = result.target_mask(k.width, k.height)
        score = segmentation_score(predicted, truth_mask, frame.depth_m > 0)
        if self.keep_frames:
            self.kept.append(
                FrameRecord(frame.color, predicted, truth_mask, result.scene, k, frame.hand_T_cam)
            )
        return {"precision": score.precision, "recall": score.recall, "iou": score.iou}

    def _record_touches(self) -> None:
        """The measured contact centroid of each finger on the target when grip control first
        feels it (the moment the plan's q_grasp describes: the first touch)."""
        from service.control.grip import Phase

        for f in FINGERS:
            if f in self.rec.first_touch or self.grip.phase(f) != Phase.HOLDING:
                continue
            centroid = _centroids(self.world.finger_contacts_with(self.target.body)).get(f)
            if centroid is not None:
                self.rec.first_touch[f] = centroid

    def contact_centring(self, settled: bool) -> dict[str, float]:
        """Per touching finger: the planned contact (in the world, from the plan's hand frame)
        against the force-weighted centroid of that finger's measured contacts on the target,
        at its first touch, or (`settled`) with the grip settled."""
        plan, T = self.rec.executed, self.rec.plan_world_T_hand
        if plan is None or T is None:
            return {}
        if settled:
            measured = _centroids(self.world.finger_contacts_with(self.target.body))
        else:
            measured = self.rec.first_touch
        out = {}
        for f, fp in plan.fingers.items():
            if not fp.touching or fp.contact_hand is None or f not in measured:
                continue
            planned = T[:3, :3] @ np.asarray(fp.contact_hand) + T[:3, 3]
            out[f] = float(np.linalg.norm(planned - measured[f]) * 1e3)
        return out


def _touching(plan, field: str, digits: int) -> dict[str, list[float]]:
    """Per touching finger of the plan, its FingerPlan `field` (a 3-vector), rounded."""
    if plan is None:
        return {}
    out = {}
    for f, fp in plan.fingers.items():
        value = getattr(fp, field)
        if fp.touching and value is not None:
            out[f] = np.round(value, digits).tolist()
    return out


def _centroids(contacts: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    out = {}
    for f, (pts, forces) in contacts.items():
        w = forces if forces.sum() > 0 else np.ones(len(forces))
        out[f] = (pts * w[:, None]).sum(axis=0) / w.sum()
    return out


def _ik_ms(model, plan, settings: GraspdSettings) -> float | None:
    """The mean DLS IK time per touching finger (`service.bench.planning_bench.ik_solve_ms`)."""
    from service.bench.planning_bench import ik_solve_ms

    times = list(ik_solve_ms(model, plan, settings.for_planning()).values())
    return float(np.mean(times)) if times else None


def run_trial(
    settings: GraspdSettings,
    spec: TrialSpec,
    *,
    renderer: str | None = None,
    disturb: Disturb | None = None,
    keep_frames: bool = False,
) -> tuple[TrialResult, list[FrameRecord]]:
    """Run one trial (see the module docstring). Raises ValueError for a spec that cannot be
    built (an unknown object); every failure of the grasp itself is a result."""
    from planning import ik

    t_wall = time.perf_counter()
    world, placed, request = build_trial_world(settings, spec, renderer)
    with world:
        trial = _Trial(settings, spec, world, placed, disturb, keep_frames)
        ik.prepare(trial.model)
        outcome = trial.grasp()
        hold = shake = None
        centring: dict[str, float] = {}
        centring_settled: dict[str, float] = {}
        if outcome.held:
            centring = trial.contact_centring(settled=False)
            centring_settled = trial.contact_centring(settled=True)
            if "thumb" in outcome.target_fingers and len(outcome.target_fingers) >= 2:
                hold, shake = trial.carry()
        verdict: Verdict = judge(
            GraspOutcome(
                outcome.held,
                outcome.failure,
                outcome.detail,
                outcome.target_fingers,
                trial.rec.table_contact_s,
                trial.rec.knocked,
            ),
            hold,
            shake,
            settings.eval,
        )
        rec = trial.rec
        frame = rec.frames.get(rec.executed_stamp) if rec.executed_stamp is not None else None
        if frame is None and rec.frames:
            frame = next(iter(rec.frames.values()))
        plan = rec.executed
        timings: dict[str, float] = {}
        if frame is not None:
            timings["render"] = frame["render_ms"]
            timings["perception"] = frame["perceive_ms"]
        ok_plans = [p for p in rec.plans if p["ok"]]
        if rec.plans:
            # Every attempt counts: the failed and timed-out ones are the slow ones.
            timings["planning_all_attempts"] = sum(p["wall_ms"] for p in rec.plans)
            timings["planning_slowest_attempt"] = max(p["wall_ms"] for p in rec.plans)
        if ok_plans:
            timings["planning"] = ok_plans[-1]["wall_ms"]
            for stage, ms in ok_plans[-1]["timings_ms"].items():
                timings[f"plan_{stage}"] = ms
        if plan is not None:
            ik_ms = _ik_ms(trial.model, plan, settings)
            if ik_ms is not None:
                timings["ik_per_finger"] = ik_ms
        if rec.first_frame_v is not None and rec.first_command_v is not None:
            timings["first_frame_to_first_command"] = (
                rec.first_command_v - rec.first_frame_v
            ) * 1e3
        world_T_obj = world.object_pose(trial.target)
        hand_T_obj = np.linalg.inv(world.wrist_pose()) @ world_T_obj
        result = TrialResult(
            spec=spec,
            success=verdict.success,
            failure=verdict.failure,
            grade=verdict.grade,
            detail=verdict.detail,
            offset_m=(float(request.offset_m[0]), float(request.offset_m[1])),
            yaw_rad=float(request.yaw_rad),
            objects=tuple(request.objects),
            segmentation=trial.score_frame(rec.executed_stamp),
            centre_error_mm=None if frame is None else frame.get("centre_error_mm"),
            contact_centring_mm=float(np.mean(list(centring.values()))) if centring else None,
            contact_centring_per_finger_mm=centring,
            contact_centring_settled_mm=(
                float(np.mean(list(centring_settled.values()))) if centring_settled else None
            ),
            eta_empty=None if frame is None else frame.get("eta_empty"),
            timings_ms={k: round(float(v), 3) for k, v in timings.items()},
            plan={
                "attempts": len(rec.plans),
                "mode": getattr(plan, "mode", None),
                "wrist": getattr(plan, "wrist", None),
                "relaxation": getattr(plan, "relaxation", None),
                "fingers": []
                if plan is None
                else [f for f, fp in plan.fingers.items() if fp.touching],
                "failures": [p["code"] for p in rec.plans if not p["ok"]],
                "model": rec.executed_model,
                # Touching fingers whose contact lies on perceived points (else on the
                # model's envelope where the camera saw nothing).
                "seen": []
                if plan is None
                else [f for f, fp in plan.fingers.items() if fp.touching and fp.seen],
                "contacts_hand": _touching(plan, "contact_hand", 6),
                "normals_hand": _touching(plan, "normal_hand", 4),
            },
            slip_mm=verdict.slip_mm,
            lift_shift_mm=None if rec.lift_shift_m is None else rec.lift_shift_m * 1e3,
            guided_moves_mm=list(rec.guided_moves),
            guided_reasks=rec.reasks,
            shake_ok=verdict.shake_ok,
            shake_failure=verdict.shake_failure,
            shake_slip_mm=verdict.shake_slip_mm,
            knocked_over=None if rec.knocked is None else asdict(rec.knocked),
            settled=None if trial.world.settled is None else asdict(trial.world.settled),
            final_world_T_obj=np.round(world_T_obj, 6).tolist(),
            final_hand_T_obj=np.round(hand_T_obj, 6).tolist(),
            events=tuple(
                e["event"]
                + (
                    f" ({e.get('reason') or e.get('detail') or e.get('why') or ''})"
                    if e["event"]
                    in (
                        "gave_up",
                        "fault",
                        "planning",
                        "grip",
                        "replanning on the next scene",
                        "out_of_reach",
                        "grip_lost",
                        "grip_back",
                    )
                    else ""
                )
                for e in rec.events
            ),
            sim_s=round(trial._t(), 3),
            wall_s=round(time.perf_counter() - t_wall, 3),
        )
        return result, trial.kept
