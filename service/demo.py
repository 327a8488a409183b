"""`make demo`: the best end-to-end run graspd has so far.

1. The kinematic model: the configured O7 closes from open to a power grasp; fingertip
   positions and the raw O7 position frames per step; a picture of the hand.
2. The simulated hardware driven over zenoh: the real-time simulator starts in its own process
   with the paper's cylinder in the grasp region and connects to this process's zenoh endpoint
   (loopback, a free port), as hardware would connect to the daemon. Over the wire this
   process reads a camera frame (saved as a frame directory and a picture), perceives the
   cylinder and plans a grasp of it (perception and the grasp planner, wrist fixed), runs the
   plan's waypoints through the 1 kHz control loop (Ruckig, safety holds, 100 Hz to the
   hand), hands over to grip
   control (`service.control.grip`: close to contact, press with the force limit, tighten on
   slip), lifts the wrist 10 cm and holds, then reports contact forces and, from the
   simulator's ground truth, whether the cylinder stayed put in the hand. The daemon (issue 6)
   will run this through its control loop and a zenoh API.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from config import GraspdSettings
from config.o7 import FINGERS
from drivers import wire
from drivers.frame_dir import write_frame_dir
from drivers.o7_units import CAN_ORDER, PositionMap
from planning.hand_model import HandModel
from service.control.grip import GripController
from service.control.loop import ControlLoop, EventKind
from service.sim_process import spawn_simulator, stop_process

# Fraction of each actuated joint's range at the end of the kinematic closing motion.
_CLOSED_FRACTION = np.array([0.85, 0.35, 0.9, 0.8, 0.8, 0.8, 0.8])
_LIFT_M = 0.10
_HOLD_S = 3.0
_WAIT_S = 60.0  # generous: the simulator starts in a few seconds
_SLIP_BOUND_M = 0.02


def _skeleton(model: HandModel, q: np.ndarray) -> dict[str, np.ndarray]:
    poses = model.frame_poses(q)
    lines = {}
    for f in FINGERS:
        chain = model.fingers[f]
        pts = [poses[link][:3, 3] for link in chain.links] + [poses[chain.tip_frame][:3, 3]]
        lines[f] = np.array(pts)
    return lines


def _hand_picture(
    model: HandModel, settings: GraspdSettings, qs: list[np.ndarray], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 6))
    views = [
        (0, 2, "side view (x out of the palm, z along the fingers)"),
        (1, 2, "palm view (y across the palm, z along the fingers)"),
    ]
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, len(qs)))
    ws = settings.workspace
    centre = np.asarray(ws.nominal_grasp_centre_m)
    for ax, (i, j, title) in zip(axes, views, strict=True):
        for q, colour in zip(qs, colours, strict=True):
            for line in _skeleton(model, q).values():
                ax.plot(line[:, i], line[:, j], "-o", color=colour, ms=2.5, lw=1.6)
        lo, hi = np.asarray(ws.crop_min_m), np.asarray(ws.crop_max_m)
        ax.add_patch(
            plt.Rectangle(
                (lo[i], lo[j]),
                hi[i] - lo[i],
                hi[j] - lo[j],
                fill=False,
                ls="--",
                color="0.6",
                label="workspace crop",
            )
        )
        ax.plot(centre[i], centre[j], "r+", ms=14, mew=2, label="nominal grasp centre")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(
        f"LinkerHand O7 ({model.side}) closing from open (purple) to a power grasp "
        "(yellow), hand frame",
        fontsize=11,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def kinematic_part(settings: GraspdSettings, out_dir: Path, steps: int) -> None:
    model = HandModel.from_urdf(settings.hand.urdf, settings.hand.side)
    raw_map = PositionMap.from_urdf(settings.hand.urdf)
    closed = model.lower_act + _CLOSED_FRACTION * (model.upper_act - model.lower_act)
    qs = [model.neutral() + s * (closed - model.neutral()) for s in np.linspace(0, 1, steps)]
    print(
        f"graspd demo: {model.side} O7 from {model.urdf_path.name}, "
        f"{len(model.joint_names)} joints ({len(model.actuated_joint_names)} actuated)"
    )
    print(
        f"{'step':>4}  "
        + "  ".join(f"{f + ' tip (mm)':>20}" for f in FINGERS)
        + "  raw position frame (CAN order)"
    )
    for k, q in enumerate(qs):
        tips = model.fingertip_positions(q) * 1000.0
        cells = "  ".join(f"{t[0]:6.1f} {t[1]:6.1f} {t[2]:6.1f}" for t in tips)
        print(f"{k:>4}  {cells}  {list(raw_map.to_raw(q))}")
    print(f"raw order: {', '.join(CAN_ORDER)} (255 = open, 0 = closed)")
    picture = out_dir / "hand_closing.png"
    _hand_picture(model, settings, qs, picture)
    print(f"picture: {picture}")


def _free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _camera_picture(frame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    axes[0].imshow(frame.color)
    axes[0].set_title(f"camera '{frame.meta.get('camera')}' over zenoh: colour", fontsize=10)
    im = axes[1].imshow(np.where(frame.depth_m > 0, frame.depth_m, np.nan), cmap="viridis")
    fig.colorbar(im, ax=axes[1], label="depth (m)", fraction=0.046)
    axes[1].set_title("depth", fontsize=10)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plan(settings: GraspdSettings, frame, positions_rad: np.ndarray):
    """Perception and the grasp planner (wrist fixed, inline) on the camera's frame."""
    from config.o7 import ACTUATED_JOINTS
    from perception.pipeline import perceive
    from planning.grasp_types import PlanRequest
    from planning.planner import GraspPlanner
    from service.perceive_cli import hand_model, hand_shape_for

    joints = dict(zip(ACTUATED_JOINTS, np.asarray(positions_rad).tolist(), strict=True))
    scene = perceive(frame, settings.for_perception(), hand_shape_for(settings, joints)).scene
    model = hand_model(settings)
    planner = GraspPlanner(
        settings.for_planning(),
        model=model,
        leaf_size=settings.perception.bvh_leaf_size,
        point_radius_m=settings.perception.voxel_size_m / 2,
    )
    plan = planner.plan(scene, model.clamp(np.asarray(positions_rad)), PlanRequest())
    if plan.ok:
        print(
            f"  perceived in {scene.timings_ms.get('total', float('nan')):.1f} ms, planned in "
            f"{plan.timings_ms['total']:.1f} ms ({plan.mode}); contacts:"
        )
        for f, fp in plan.fingers.items():
            where = (
                "open"
                if fp.contact_hand is None
                else f"{fp.link} at ({', '.join(f'{v * 1e3:.0f}' for v in fp.contact_hand)}) mm"
            )
            print(f"    {f:<7} {where}")
    return plan


def _reached(events) -> bool | None:
    for e in events:
        if e.is_fault:
            raise RuntimeError(f"the control loop holds on a fault: {e.kind}: {e.detail}")
    return any(e.kind == EventKind.TARGET_REACHED for e in events) or None


class _Gripping:
    """Grip control at the hand's 100 Hz: state in, targets and force limits out."""

    def __init__(self, hand, grip: GripController, loop: ControlLoop) -> None:
        self.hand, self.grip, self.loop = hand, grip, loop
        self._force: list[float] | None = None

    def step(self):
        out = self.grip.update(self.hand.state())
        force = out.force_n.tolist()
        if force != self._force:
            self.hand.set_force_limits(force)
            self._force = force
        self.loop.set_target(out.targets_rad)
        faults = sorted(self.loop.faults)
        if faults:
            raise RuntimeError(f"the control loop holds on a fault: {faults}")
        for event in out.events:
            print(f"    grip: {event}")
        return out

    def run_until(self, done, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done(self.step()):
            if time.monotonic() > deadline:
                raise TimeoutError("the grip did not get there in time")
            time.sleep(0.01)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.step()
            time.sleep(0.01)


def _wait(predicate, timeout_s: float = _WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value is not None:
            return value
        time.sleep(0.05)
    raise TimeoutError("the simulator did not answer in time")


def sim_part(settings: GraspdSettings, out_dir: Path) -> bool:
    from service.remote_devices import RemoteCamera, RemoteHand, RemoteWrist
    from service.zenoh_io import session

    endpoint = _free_endpoint()
    zs = replace(settings.zenoh, listen=endpoint)
    keys = wire.DeviceKeys(zs.key_prefix)
    log = out_dir / "simulator.log"
    print(f"\nsimulated hardware over zenoh: starting `graspd sim run` -> {endpoint} (log: {log})")
    statuses: list[dict] = []
    with session(zs.session_config()) as z, log.open("w") as log_file:
        proc = spawn_simulator(endpoint, ("cylinder",), "front", subprocess.DEVNULL, log_file)
        status_sub = z.declare_subscriber(
            keys.sim_status, lambda s: statuses.append(json.loads(s.payload.to_bytes()))
        )
        loop: ControlLoop | None = None
        hand, camera, wrist = (
            RemoteHand(z, keys),
            RemoteCamera(z, keys, _WAIT_S),
            RemoteWrist(z, keys),
        )
        try:
            hand.wait_state(_WAIT_S)
            frame = camera.read()
            frame_dir = write_frame_dir(
                out_dir / "frame_front", frame, depth_scale=settings.camera.depth_scale_m
            )
            _camera_picture(frame, out_dir / "camera_front.png")
            print(
                f"  camera frame {frame.intrinsics.width}x{frame.intrinsics.height} "
                f"({frame.meta.get('renderer')} renderer) -> {frame_dir}, "
                f"{out_dir / 'camera_front.png'}"
            )
            plan = _plan(settings, frame, hand.state().positions_rad)
            if not plan.ok:
                print(f"  no plan: {plan.code}: {plan.reason}")
                return False
            force = settings.grip.levels_n[settings.grip.default_level]
            hand.set_force_limits([force] * 5)
            threshold = settings.grip.contact_threshold_n
            limits = PositionMap.from_urdf(settings.hand.urdf)
            lo, hi = limits.lower_rad, limits.upper_rad
            # The control loop (1 kHz, Ruckig, its safety checks; 100 Hz to the hand) starts
            # by holding the hand where it is, then runs the plan's waypoints: the thumb's
            # path to the pre-shape, then the touch.
            events: list = []
            loop = ControlLoop(hand, settings, lo, hi, on_event=events.append)
            loop.start()
            loop.follow([*plan.thumb_path[1:], plan.q_grasp])
            _wait(lambda: _reached(events))
            # Grip control from here on: close to contact, then press with the force limit
            # (and tighten on slip) at the hand's 100 Hz, through the lift and the hold.
            grip = GripController(settings.grip, np.asarray(lo), np.asarray(hi))
            grip.close(
                plan.q_grasp, tuple(f for f, fp in plan.fingers.items() if fp.touching), force
            )
            gripping = _Gripping(hand, grip, loop)
            gripping.run_until(lambda out: out.holding, _WAIT_S)
            gripping.run_for(1.0)
            contact = hand.state().contact_n
            print(
                f"  closed ({settings.grip.default_level}, {force} N per finger): contact "
                + ", ".join(f"{f} {c:.1f} N" for f, c in zip(FINGERS, contact, strict=True))
            )
            start = wrist.pose()
            lifted = start.copy()
            lifted[2, 3] += _LIFT_M
            wrist.command_pose(lifted)
            gripping.run_until(
                lambda out: np.linalg.norm(wrist.pose()[:3, 3] - lifted[:3, 3]) < 2e-3, _WAIT_S
            )
            count = len(statuses)
            _wait(lambda: statuses[-1] if len(statuses) > count else None)
            before = np.asarray(statuses[-1]["objects"][0]["hand_T_obj"])
            gripping.run_for(_HOLD_S)
            count = len(statuses)
            after_status = _wait(lambda: statuses[-1] if len(statuses) > count else None)
            after = np.asarray(after_status["objects"][0]["hand_T_obj"])
            slip = float(np.linalg.norm(after[:3, 3] - before[:3, 3]))
            held = slip < _SLIP_BOUND_M and bool(
                np.count_nonzero(hand.state().contact_n >= threshold) >= 3
            )
            print(
                f"  lifted {_LIFT_M * 100:.0f} cm and held {_HOLD_S:.0f} s: cylinder moved "
                f"{slip * 1000:.1f} mm in the hand; contact "
                + ", ".join(f"{c:.1f}" for c in hand.state().contact_n)
                + " N"
            )
            print(
                f"  real-time factor {after_status['recent_realtime_factor']:.2f} (last "
                f"second; {after_status['realtime_factor']:.2f} since start), "
                f"{after_status['frames']} frames, hand touches table: "
                f"{after_status['hand_touches_table']}"
            )
            print(
                "  result: " + ("HELD" if held else "DROPPED") + " (perceived, planned, "
                "streamed, gripped; the daemon itself comes with issue 6)"
            )
            return held
        finally:
            if loop is not None:
                loop.stop()  # the hand keeps its last targets: it holds
            status_sub.undeclare()
            for device in (hand, camera, wrist):
                device.close()
            stop_process(proc, _WAIT_S)


def run(settings: GraspdSettings, out_dir: Path, steps: int) -> int:
    out_dir.mkdir(parents=True, exist_ok=True)
    kinematic_part(settings, out_dir, steps)
    return 0 if sim_part(settings, out_dir) else 1
