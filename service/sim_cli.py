"""`graspd sim snapshot|view`: one frame of a simulated scene, as files or as a picture."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from config import GraspdSettings
from service.cli_common import EXIT_CONFIG

CAMERAS = ("front", "wrist", "top", "fixed")


def add_parser(sub: argparse._SubParsersAction, add_config_args: Callable, func: Callable) -> None:
    p = sub.add_parser(
        "sim",
        help="the simulated world: snapshots, pictures, the real-time simulator",
        description="Build a scene in the pybullet world. snapshot and view render one "
        "camera in lock-step; run serves the world in real time over zenoh.",
    )
    p.add_argument(
        "action",
        choices=["snapshot", "view", "run"],
        help="snapshot: write a frame directory and print its path; "
        "view: save a PNG picture of the scene and the camera's view; "
        "run: the real-time simulator, serving hand, wrist and camera over zenoh",
    )
    p.add_argument(
        "--object",
        action="append",
        dest="objects",
        metavar="SPEC",
        help="a catalogue name (cylinder, block, sphere, cube), a URDF (also inside "
        "pybullet_data, e.g. duck_vhacd.urdf, random_urdfs/003/003.urdf) or a mesh with an "
        "optional scale to metres (duck.obj@0.05); repeat for clutter (the first is the "
        "target). Default: cylinder",
    )
    p.add_argument("--camera", choices=CAMERAS, help="placement (default: camera.mount)")
    p.add_argument("--out", type=Path, help="snapshot: the frame directory; view: the PNG file")
    p.add_argument(
        "--connect",
        metavar="LOCATOR",
        help="run: the daemon's zenoh endpoint to connect to (default: zenoh.listen)",
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="run: stop after this much simulated time (default: until SIGTERM)",
    )
    p.add_argument("--seed", type=int, default=0, help="seeds noise and clutter placement")
    p.add_argument(
        "--noise",
        choices=["none", "realsense"],
        default=None,
        help="depth noise model (default: sim.noise.enabled)",
    )
    p.add_argument(
        "--offset",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        default=(0.0, 0.0, 0.0),
        help="the target's displacement from the nominal grasp centre, world axes, "
        "metres (z moves the hand instead: objects stand on the table)",
    )
    p.add_argument("--yaw", type=float, default=0.0, help="the target's yaw, radians")
    p.add_argument("--mass", type=float, help="the target's mass, kg")
    p.add_argument("--renderer", choices=["auto", "egl", "tiny"], help="default: sim.renderer")
    add_config_args(p)
    p.set_defaults(func=func)


def run(args: argparse.Namespace, settings: GraspdSettings) -> int:
    from sim import snapshot as snap
    from sim.scene import SceneRequest, build_scene
    from sim.view import save_view

    if args.action in ("snapshot", "view") and args.out is None:
        print(f"graspd sim {args.action}: --out is required", file=sys.stderr)
        return EXIT_CONFIG
    camera = args.camera or settings.camera.mount
    noise = settings.sim.noise.enabled if args.noise is None else args.noise == "realsense"
    request = SceneRequest(
        objects=tuple(args.objects or ("cylinder",)),
        offset_m=tuple(args.offset),
        yaw_rad=args.yaw,
        mass_kg=args.mass,
        seed=args.seed,
    )
    if args.action == "run":
        return _serve(args, settings, request, camera, noise)
    try:
        world, _ = build_scene(settings, request, args.renderer)
    except ValueError as exc:
        print(f"graspd sim: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    with world:
        if args.action == "view":
            print(save_view(world, camera, args.out))
            return 0
        shot = snap.take(world, camera, noise=noise, seed=args.seed)
        path = snap.write(shot, args.out, settings)
    target = shot.truth["objects"][0]
    print(path)
    print(
        json.dumps(
            {
                "camera": camera,
                "renderer": shot.truth["renderer"],
                "target": target["name"],
                "visible_pixels": target["visible_pixels"],
            }
        ),
        file=sys.stderr,
    )
    return 0


def _serve(
    args: argparse.Namespace, settings: GraspdSettings, request, camera: str, noise: bool
) -> int:
    import signal
    import threading

    from service.sim_server import SimServer
    from service.zenoh_io import session

    try:
        server = SimServer(settings, request, camera, noise, args.renderer)
    except ValueError as exc:
        print(f"graspd sim: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    endpoint = args.connect or settings.zenoh.listen
    print(
        f"graspd sim: serving the simulated O7 ({server.world.renderer} renderer, camera "
        f"{camera}) to {endpoint} under {server.keys.prefix}/dev/",
        file=sys.stderr,
    )
    try:
        with session(settings.zenoh.device_config(endpoint)) as z:
            stats = server.serve(z, stop, args.duration)
    finally:
        server.close()
    print(json.dumps(stats.as_dict()))
    return 0
