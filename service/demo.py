"""`make demo`: graspd end to end, as a user would run it.

1. The kinematic model: the configured O7 closes from open to a power grasp; fingertip
   positions and the raw O7 position frames per step; a picture of the hand.
2. The daemon in simulated-hardware mode, driven over zenoh like `graspctl` would: `graspd
   run --sim` starts on a free loopback port (its simulator, perception worker and planning
   process with it), this process connects as a client, saves the camera's view, asks for a
   grasp of the paper's cylinder and prints the daemon's events as they come (plan timings,
   the latency to the first joint command, each finger's confirmed contact). Then, as the
   user's arm, it lifts the wrist 10 cm and holds 5 s, judges from the simulator's ground
   truth whether the cylinder stayed in the hand, lowers it, releases, reports the control
   loop's timing, draws the grasp's timeline and stops the daemon with SIGTERM.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from config import GraspdSettings
from config.o7 import ACTUATED_JOINTS, FINGERS
from drivers.o7_units import CAN_ORDER, PositionMap
from planning.hand_model import HandModel

# Fraction of each actuated joint's range at the end of the kinematic closing motion.
_CLOSED_FRACTION = np.array([0.85, 0.35, 0.9, 0.8, 0.8, 0.8, 0.8])
_LIFT_M = 0.10
_HOLD_S = 5.0
_SLIP_BOUND_M = 0.02
_START_S = 240.0  # generous: the daemon's workers and simulator start in 10-30 s
_GRASP_S = 90.0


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


def _timeline_picture(states: list[dict], events: list[dict], path: Path) -> None:
    """Joint commands and positions, and the contact signals, over the grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = [s for s in states if s.get("positions_rad") and s.get("contacts")]
    if not states:
        return
    t0 = states[0]["stamp_ns"]
    t = np.array([(s["stamp_ns"] - t0) / 1e9 for s in states])
    fig, (ax_q, ax_c) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    colours = plt.cm.tab10(np.arange(len(ACTUATED_JOINTS)))
    for j, c in zip(ACTUATED_JOINTS, colours, strict=True):
        ax_q.plot(t, [s["positions_rad"][j] for s in states], color=c, lw=1.5, label=j)
        ax_q.plot(t, [s["targets_rad"][j] for s in states], color=c, lw=0.8, ls="--")
    ax_q.set_ylabel("joint (rad): measured, commanded --")
    ax_q.legend(fontsize=7, ncol=4, loc="upper left")
    for f in FINGERS:
        ax_c.plot(t, [s["contacts"][f] for s in states], lw=1.4, label=f)
    ax_c.set_ylabel("contact signal c_i(t) (N)")
    ax_c.set_xlabel("time (s)")
    ax_c.legend(fontsize=8, ncol=5, loc="upper left")
    for e in events:
        if e["event"] in ("plan", "closing", "holding", "release", "released"):
            x = (e["stamp_ns"] - t0) / 1e9
            if 0 <= x <= t[-1]:
                for ax in (ax_q, ax_c):
                    ax.axvline(x, color="0.5", lw=0.8, ls=":")
                ax_q.text(x, ax_q.get_ylim()[1], e["event"], fontsize=7, rotation=90, va="top")
    fig.suptitle("graspd demo: the daemon grasps the cylinder, the arm lifts it, release")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _say(event: dict, t0: float) -> None:
    kind = event["event"]
    extra = ""
    if kind == "plan":
        timings = event.get("timings_ms", {})
        extra = (
            f"{event.get('plan_mode')} grasp, fingers {', '.join(event.get('fingers', []))}; "
            f"planned in {timings.get('total', float('nan')):.1f} ms"
        )
    elif kind == "first_command":
        extra = f"grasp request -> first joint command {event['latency_ms']:.1f} ms"
    elif kind in (
        "grip",
        "grip_lost",
        "grip_back",
        "fault",
        "worker_lost",
        "control",
        "gave_up",
        "out_of_reach",
        "recovered",
        "device_back",
    ):
        extra = str(event.get("detail") or event.get("reason") or event.get("kind") or "")
        if kind in ("out_of_reach", "gave_up") and event.get("release_first") is True:
            extra += " (release the grip and ask again before moving the hand)"
    print(f"  {time.monotonic() - t0:6.2f} s  {kind:<14} {extra}")


def _object_world(status: dict, world_T_hand: np.ndarray) -> np.ndarray:
    return world_T_hand @ np.asarray(status["objects"][0]["hand_T_obj"])


def _save_camera_view(client, out_dir: Path) -> None:
    from drivers import wire

    frames: list = []
    sub = client.z.declare_subscriber(
        client.keys.camera_frame, lambda s: frames.append(s.payload.to_bytes())
    )
    try:
        client.wait_for(lambda: frames[-1] if frames else None, 30.0)
    finally:
        sub.undeclare()
    frame = wire.decode_frame(frames[-1])
    path = out_dir / "camera_front.png"
    _camera_picture(frame, path)
    print(f"  camera frame {frame.intrinsics.width}x{frame.intrinsics.height} -> {path}")


def _grasp(client, cid: str, force: str) -> dict:
    """Ask for a grasp; print its events until it holds or gives up; the last one."""
    import json

    t0 = time.monotonic()
    seen = len(client.events)
    print(f"  grasp over zenoh ({client.base}/cmd/grasp, id {cid}):")
    print(f"  {0.0:6.2f} s  reply          {json.dumps(client.grasp(id=cid, force=force))}")
    while True:
        event = client.wait_event(lambda e: True, _GRASP_S, seen)
        seen = client.events.index(event, seen) + 1
        if event.get("id") == cid or event["event"] in (
            "fault",
            "worker_lost",
            "recovered",
            "device_back",
        ):
            _say(event, t0)
        if event.get("id") == cid and event["event"] in ("holding", "gave_up", "out_of_reach"):
            return event
        if event["event"] == "fault" and not _recovers_by_itself(event):
            return event
        if event["event"] == "device_back":  # back elsewhere: the fault stays
            return event


def _recovers_by_itself(fault: dict) -> bool:
    """A stale spell (the machine or the link stalled) is a fault the daemon recovers from by
    itself once the hand's state flows again in place: the grasp goes on (`recovered`)."""
    return str(fault.get("detail", "")).startswith("stale_state")


def _lift_and_judge(client, settings: GraspdSettings, start: np.ndarray) -> bool:
    """Lift 10 cm, hold, and judge by the simulator's truth whether the cylinder stayed."""
    before = client.next_sim_status()
    lifted = start.copy()
    lifted[2, 3] += _LIFT_M
    client.move_wrist_to(lifted)
    up = client.next_sim_status()
    time.sleep(_HOLD_S)
    after = client.next_sim_status()
    in_hand = [np.asarray(s["objects"][0]["hand_T_obj"])[:3, 3] for s in (up, after)]
    drift = float(np.linalg.norm(in_hand[1] - in_hand[0]))
    z0 = _object_world(before, start)[2, 3]
    rise = float(_object_world(after, client.wrist_pose())[2, 3] - z0)
    contacts = client.latest_state()["contacts"]
    touching = [f for f, c in contacts.items() if c >= settings.grip.contact_threshold_n]
    print(
        f"  lifted {_LIFT_M * 100:.0f} cm, held {_HOLD_S:.0f} s (the simulator's truth): the "
        f"cylinder rose {rise * 100:.1f} cm and moved {drift * 1000:.1f} mm in the hand"
    )
    print("  contact " + ", ".join(f"{f} {contacts[f]:.1f} N" for f in FINGERS))
    return drift < _SLIP_BOUND_M and rise > 0.8 * _LIFT_M and len(touching) >= 3


def _report_timing(client) -> None:
    telemetry = client.wait_for(lambda: client.telemetry[-1] if client.telemetry else None, 10.0)
    loop, stages = telemetry["loop"], telemetry["stages"]
    print(
        f"  control loop at {loop['rate_hz']:.0f} Hz, last {loop['window_ticks']} ticks: lateness "
        f"p50 {loop['p50_us']:.0f} us, p99 {loop['p99_us']:.0f} us, max {loop['max_us']:.0f} us; "
        f"{loop['overruns']} overruns since start; perception {stages['perception_ms']['median']} "
        "ms median (`graspd bench control --daemon` measures these on a quiet machine)"
    )


def daemon_part(settings: GraspdSettings, out_dir: Path) -> bool:
    from service.daemon.client import (
        DaemonClient,
        free_endpoint,
        start_daemon,
        stop_daemon,
        wait_ready,
    )

    endpoint = free_endpoint()
    log = out_dir / "daemon.log"
    print(f"\nthe daemon: `graspd run --sim` on {endpoint} (log: {log})")
    with log.open("w") as log_file:
        proc = start_daemon(endpoint, stderr=log_file)
        client = None
        try:
            t_start = time.monotonic()
            client = DaemonClient(endpoint, settings.hand.side, settings.zenoh.key_prefix, _START_S)
            p = wait_ready(client, proc, _START_S)["processes"]
            print(
                f"  ready in {time.monotonic() - t_start:.1f} s: daemon {p['daemon']}, simulator "
                f"{p['simulator']}, perception {p['perception']}, planner {p['planner']} "
                f"(pool {p['planner_pool']})"
            )
            _save_camera_view(client, out_dir)
            start = client.wrist_pose()
            n_events, n_states = len(client.events), len(client.states)
            end = _grasp(client, "demo-grasp", settings.grip.default_level)
            if end["event"] != "holding":
                print(f"  result: NOT HELD ({end['event']})")
                return False
            held = _lift_and_judge(client, settings, start)
            client.move_wrist_to(start)
            n = len(client.events)
            client.command("release", id="demo-release")
            client.wait_event(
                lambda e: e.get("id") == "demo-release" and e["event"] == "released", _GRASP_S, n
            )
            print("  released: the hand opened (only `release` opens it)")
            _report_timing(client)
            picture = out_dir / "grasp_timeline.png"
            _timeline_picture(client.states[n_states:], client.events[n_events:], picture)
            print(f"  timeline: {picture}")
            print("  result: " + ("HELD" if held else "DROPPED"))
            return held
        finally:
            if client is not None:
                client.close()
            print(f"  daemon stopped (SIGTERM, exit code {stop_daemon(proc)})")


def run(settings: GraspdSettings, out_dir: Path, steps: int) -> int:
    out_dir.mkdir(parents=True, exist_ok=True)
    kinematic_part(settings, out_dir, steps)
    return 0 if daemon_part(settings, out_dir) else 1
