"""The typed settings graspd runs on, one frozen dataclass per TOML table.

Fields declare type and range only; values come from `graspd.toml` (the one source of truth),
validated by `config.loader`. `perception/` and `planning/` receive the views built by
`GraspdSettings.for_perception()` and `.for_planning()` and nothing else of the service.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from config.loader import bounds, build, load_raw

Vec3 = tuple[float, float, float]
Problems = Iterable[tuple[str, str]]

CAMERA_MOUNTS = ("front", "wrist", "top", "fixed")


def _norm(v: Vec3) -> float:
    return math.sqrt(sum(c * c for c in v))


@dataclass(frozen=True)
class HandSettings:
    side: Literal["left", "right"]
    urdf_left: Path
    urdf_right: Path
    fingertip_radius_m: float = field(metadata=bounds(gt=0.0, le=0.03))

    @property
    def urdf(self) -> Path:
        return self.urdf_left if self.side == "left" else self.urdf_right

    def check(self) -> Problems:
        for key in ("urdf_left", "urdf_right"):
            path: Path = getattr(self, key)
            if not path.is_file():
                yield key, f"no such URDF file: {path}"


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of each of the 7 actuated joints; Ruckig enforces them, the driver clips."""

    measured: bool
    max_velocity_rad_s: float = field(metadata=bounds(gt=0.0, le=50.0))
    max_acceleration_rad_s2: float = field(metadata=bounds(gt=0.0, le=5000.0))
    max_jerk_rad_s3: float = field(metadata=bounds(gt=0.0, le=1e6))
    max_effort_nm: float = field(metadata=bounds(gt=0.0, le=20.0))
    max_fingertip_force_n: float = field(metadata=bounds(gt=0.0, le=50.0))


@dataclass(frozen=True)
class WorkspaceSettings:
    """The reachable workspace, a box in the hand frame, and the nominal grasp centre in it."""

    crop_min_m: Vec3 = field(metadata=bounds(ge=-1.0, le=1.0))
    crop_max_m: Vec3 = field(metadata=bounds(ge=-1.0, le=1.0))
    nominal_grasp_centre_m: Vec3 = field(metadata=bounds(ge=-1.0, le=1.0))

    def check(self) -> Problems:
        for i, axis in enumerate("xyz"):
            if self.crop_min_m[i] >= self.crop_max_m[i]:
                yield f"crop_max_m[{i}]", f"must exceed crop_min_m[{i}] along {axis}"
            c = self.nominal_grasp_centre_m[i]
            if not self.crop_min_m[i] <= c <= self.crop_max_m[i]:
                yield f"nominal_grasp_centre_m[{i}]", "must lie inside the crop box"


@dataclass(frozen=True)
class CameraMount:
    """Where a camera sits: `frame = "hand"` moves with the hand (positions for the left hand;
    the right hand's are mirrored, y negated); `frame = "world"` is fixed in the world, relative
    to the hand base's nominal position, world axes."""

    frame: Literal["hand", "world"]
    position_m: Vec3 = field(metadata=bounds(ge=-3.0, le=3.0))
    look_at_m: Vec3 = field(metadata=bounds(ge=-3.0, le=3.0))
    up: Vec3

    def check(self) -> Problems:
        view = tuple(a - b for a, b in zip(self.look_at_m, self.position_m, strict=True))
        if _norm(view) < 1e-3:
            yield "look_at_m", "must differ from position_m"
            return
        if _norm(self.up) < 1e-9:
            yield "up", "must be a non-zero vector"
            return
        cos = abs(sum(a * b for a, b in zip(view, self.up, strict=True))) / (
            _norm(view) * _norm(self.up)
        )
        if cos > 0.999:
            yield "up", "must not be parallel to the viewing direction"


@dataclass(frozen=True)
class CameraSettings:
    mount: Literal["front", "wrist", "top", "fixed"]
    width: int = field(metadata=bounds(ge=16, le=4096))
    height: int = field(metadata=bounds(ge=16, le=4096))
    vertical_fov_deg: float = field(metadata=bounds(gt=1.0, lt=179.0))
    near_m: float = field(metadata=bounds(gt=0.0))
    far_m: float = field(metadata=bounds(gt=0.0))
    frame_rate_hz: float = field(metadata=bounds(gt=0.0, le=240.0))
    depth_scale_m: float = field(metadata=bounds(gt=0.0, le=0.01))
    mounts: dict[str, CameraMount]

    def check(self) -> Problems:
        if self.far_m <= self.near_m:
            yield "far_m", "must exceed near_m"
        for name in CAMERA_MOUNTS:
            if name not in self.mounts:
                yield f"mounts.{name}", "missing (every placement must be defined)"
        extra = sorted(set(self.mounts) - set(CAMERA_MOUNTS))
        if extra:
            yield f"mounts.{extra[0]}", f"unknown placement (known: {', '.join(CAMERA_MOUNTS)})"


# RANSAC's score matrix (sample points x candidate planes) at most this many doubles: 80 MB.
_MAX_PLANE_SCORE_CELLS = 10_000_000


@dataclass(frozen=True)
class PerceptionParams:
    bilateral_kernel_px: int = field(metadata=bounds(ge=1, le=15))
    bilateral_sigma_depth_m: float = field(metadata=bounds(gt=0.0, le=1.0))
    bilateral_sigma_space_px: float = field(metadata=bounds(gt=0.0, le=20.0))
    voxel_size_m: float = field(metadata=bounds(gt=0.0, le=0.05))
    outlier_neighbours: int = field(metadata=bounds(ge=2, le=200))
    outlier_std_ratio: float = field(metadata=bounds(gt=0.0, le=10.0))
    outlier_radius_cells: int = field(metadata=bounds(ge=1, le=6))
    plane_distance_m: float = field(metadata=bounds(gt=0.0, le=0.05))
    plane_iterations: int = field(metadata=bounds(ge=10, le=10000))
    plane_score_points: int = field(metadata=bounds(ge=50, le=1_000_000))
    region_radius_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    region_colour_threshold: float = field(metadata=bounds(gt=0.0, le=2.0))
    split_gap_m: float = field(metadata=bounds(ge=0.0, le=0.05))
    occluded_gap_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    hand_mask_margin_m: float = field(metadata=bounds(ge=0.0, le=0.05))
    mask_grow_px: int = field(metadata=bounds(ge=0, le=50))
    plane_min_extent_m: float = field(metadata=bounds(gt=0.0, le=5.0))
    primitive_max_rms_m: float = field(metadata=bounds(gt=0.0, le=0.05))
    support_completion_max_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    seen_through_tolerance_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    seen_through_max_share: float = field(metadata=bounds(ge=0.0, le=1.0))
    seed: int = field(metadata=bounds(ge=0))
    normal_radius_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    normal_max_neighbours: int = field(metadata=bounds(ge=3, le=200))
    bvh_leaf_size: int = field(metadata=bounds(ge=1, le=1024))
    min_object_points: int = field(metadata=bounds(ge=3))
    min_object_extent_m: float = field(metadata=bounds(gt=0.0))
    max_object_extent_m: float = field(metadata=bounds(gt=0.0, le=1.0))

    def check(self) -> Problems:
        if self.bilateral_kernel_px % 2 == 0:
            yield "bilateral_kernel_px", f"must be odd, got {self.bilateral_kernel_px}"
        score_cells = self.plane_score_points * self.plane_iterations
        if score_cells > _MAX_PLANE_SCORE_CELLS:
            yield (
                "plane_score_points",
                f"times plane_iterations is {score_cells}, more than {_MAX_PLANE_SCORE_CELLS}: "
                "RANSAC scores every candidate on every sample point in one matrix "
                f"({score_cells * 8 / 1e6:.0f} MB a frame)",
            )
        if self.max_object_extent_m <= self.min_object_extent_m:
            yield "max_object_extent_m", "must exceed min_object_extent_m"


@dataclass(frozen=True)
class ScoringWeights:
    """Eq. 17, s = -alpha d_min + beta phi - gamma kappa (d_min in metres), and eq. 16's w_theta."""

    alpha: float = field(metadata=bounds(ge=0.0))
    beta: float = field(metadata=bounds(ge=0.0))
    gamma: float = field(metadata=bounds(ge=0.0))
    w_theta: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True)
class RRTStarSettings:
    goal_bias: float = field(metadata=bounds(ge=0.0, le=1.0))
    step_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    rewire_k: int = field(metadata=bounds(ge=1, le=100))
    max_nodes: int = field(metadata=bounds(ge=2, le=100000))
    seed: int = field(metadata=bounds(ge=0))
    improve_ms: float = field(metadata=bounds(ge=0.0, le=10000.0))


@dataclass(frozen=True)
class IKSettings:
    """Damped least squares, dq = J^T (J J^T + damping^2 I)^-1 e, clamped to the joint limits."""

    damping: float = field(metadata=bounds(gt=0.0, le=1.0))
    tolerance_m: float = field(metadata=bounds(gt=0.0, le=0.01))
    max_iterations: int = field(metadata=bounds(ge=1, le=10000))
    max_step_rad: float = field(metadata=bounds(gt=0.0, le=3.2))


@dataclass(frozen=True)
class WristSettings:
    """Where the hand goes for a grasp (`planning.wrist`) and how its path there is searched."""

    palm_gap_m: float = field(metadata=bounds(ge=0.0, le=0.05))
    table_clearance_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    approach_clearance_m: float = field(metadata=bounds(gt=0.0, le=0.3))
    search_margin_m: float = field(metadata=bounds(ge=0.0, le=0.5))
    yaw_weight_m_per_rad: float = field(metadata=bounds(gt=0.0, le=1.0))
    edge_resolution_m: float = field(metadata=bounds(gt=0.0, le=0.05))
    step_m: float = field(metadata=bounds(gt=0.0, le=0.5))


@dataclass(frozen=True)
class GraspSelection:
    """Whole-hand selection (`planning.planner`): what makes a set of finger contacts a grasp,
    how far the search for one goes, and what the fallback and relaxation levels change."""

    reach_tolerance_m: float = field(metadata=bounds(ge=0.0, le=0.2))
    max_reach_offset_m: float = field(metadata=bounds(ge=0.0, le=0.5))
    min_curl_contacts: int = field(metadata=bounds(ge=1, le=4))
    opposition_max_angle_deg: float = field(metadata=bounds(ge=0.0, le=90.0))
    hang_tolerance_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    thumb_press_max_cos: float = field(metadata=bounds(ge=-1.0, le=1.0))
    touch_tolerance_m: float = field(metadata=bounds(gt=0.0, le=0.02))
    unseen_depth_m: float = field(metadata=bounds(ge=0.0, le=0.3))
    thumb_roll_steps: int = field(metadata=bounds(ge=1, le=100))
    thumb_pitch_steps: int = field(metadata=bounds(ge=1, le=100))
    max_combinations: int = field(metadata=bounds(ge=1, le=100000))
    preshape_backoff_rad: float = field(metadata=bounds(ge=0.0, le=3.2))
    resting_tolerance_rad: float = field(metadata=bounds(ge=0.0, le=0.2))
    resting_overlap_m: float = field(metadata=bounds(ge=0.0, le=0.02))
    rim_depth_m: float = field(metadata=bounds(ge=0.0, le=0.05))
    rim_radius_m: float = field(metadata=bounds(ge=0.0, le=0.05))
    top_edge_thumb_min_fingers: int = field(metadata=bounds(ge=0, le=4))
    precision_max_extent_m: float = field(metadata=bounds(ge=0.0, le=0.3))
    relaxed_scale: float = field(metadata=bounds(ge=1.0, le=10.0))
    job_grace_ms: float = field(metadata=bounds(ge=0.0, le=10000.0))


@dataclass(frozen=True)
class PlanningParams:
    finger_separation_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    clearance_margin_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    candidates_per_finger: int = field(metadata=bounds(ge=1, le=1000))
    pool_workers: int = field(metadata=bounds(ge=1, le=64))
    pool_hang_s: float = field(metadata=bounds(ge=0.0, le=60.0))
    pool_respawn_nice: int = field(metadata=bounds(ge=0, le=19))
    scoring: ScoringWeights
    rrt: RRTStarSettings
    ik: IKSettings
    wrist: WristSettings
    grasp: GraspSelection


@dataclass(frozen=True)
class Budgets:
    """Time budgets the stages are held to (hard limits; the benchmark targets are tighter)."""

    perception_ms: float = field(metadata=bounds(gt=0.0, le=10000.0))
    finger_plan_ms: float = field(metadata=bounds(gt=0.0, le=10000.0))
    hand_plan_ms: float = field(metadata=bounds(gt=0.0, le=10000.0))
    wrist_plan_ms: float = field(metadata=bounds(gt=0.0, le=10000.0))
    ik_ms: float = field(metadata=bounds(gt=0.0, le=1000.0))
    relaxed_plan_scale: float = field(metadata=bounds(ge=1.0, le=10.0))

    def check(self) -> Problems:
        if self.finger_plan_ms > self.hand_plan_ms:
            yield "finger_plan_ms", "must not exceed hand_plan_ms (fingers plan within the hand's"
            " budget)"


@dataclass(frozen=True)
class ControlSettings:
    rate_hz: float = field(metadata=bounds(gt=0.0, le=1000.0))
    spin_us: float = field(metadata=bounds(ge=0.0, le=5000.0))
    switch_interval_us: float = field(metadata=bounds(ge=10.0, le=5000.0))
    sched_fifo: bool
    fifo_priority: int = field(metadata=bounds(ge=1, le=99))
    hand_command_rate_hz: float = field(metadata=bounds(gt=0.0, le=1000.0))
    tracking_error_max_rad: float = field(metadata=bounds(gt=0.0, le=3.2))
    tracking_lag_s: float = field(metadata=bounds(ge=0.0, le=1.0))
    stale_state_ms: float = field(metadata=bounds(gt=0.0, le=10000.0))

    def check(self) -> Problems:
        if self.hand_command_rate_hz > self.rate_hz:
            yield "hand_command_rate_hz", "must not exceed rate_hz"


@dataclass(frozen=True)
class GripSettings:
    """Grip control: contact is c_i(t) >= contact_threshold_n (the paper's c_thresh)."""

    contact_threshold_n: float = field(metadata=bounds(gt=0.0, le=50.0))
    default_level: str
    levels_n: dict[str, float] = field(metadata=bounds(gt=0.0, le=50.0))
    slip_step_n: float = field(metadata=bounds(ge=0.0, le=20.0))
    fault_force_scale: float = field(metadata=bounds(gt=0.0, le=1.0))
    press_rad: float = field(metadata=bounds(gt=0.0, le=1.5))
    slip_ticks: int = field(metadata=bounds(ge=1, le=1000))
    missed_tolerance_rad: float = field(metadata=bounds(gt=0.0, le=0.5))
    reach_rad: float = field(metadata=bounds(gt=0.0, le=3.0))
    settled_speed_rad_s: float = field(metadata=bounds(gt=0.0, le=10.0))
    close_timeout_updates: int = field(metadata=bounds(ge=1, le=100000))
    min_fingers: int = field(metadata=bounds(ge=2, le=5))

    def check(self) -> Problems:
        if not self.levels_n:
            yield "levels_n", "must name at least one level"
        elif self.default_level not in self.levels_n:
            known = ", ".join(sorted(self.levels_n))
            yield "default_level", f"must be one of the levels_n ({known})"


def _endpoint_host(endpoint: str) -> str | None:
    """The host of a zenoh locator like tcp/127.0.0.1:7447 (None when it has no host part)."""
    _, _, rest = endpoint.partition("/")
    host, _, _ = rest.rpartition(":")
    return host.strip("[]") or None


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ZenohSettings:
    mode: Literal["peer", "client"]
    listen: str
    connect: tuple[str, ...]
    key_prefix: str
    lease_ms: int = field(metadata=bounds(ge=100, le=60000))
    allow_remote: bool

    def check(self) -> Problems:
        for key, endpoint in [("listen", self.listen)] + [
            (f"connect[{i}]", e) for i, e in enumerate(self.connect)
        ]:
            if not endpoint.startswith(("tcp/", "udp/", "tls/", "quic/", "unixsock-stream/")):
                yield key, f"must be a zenoh locator like tcp/127.0.0.1:7447, got {endpoint!r}"
                continue
            host = _endpoint_host(endpoint)
            if endpoint.startswith("unixsock-stream/") or host is None:
                continue
            if not self.allow_remote and not _is_loopback(host):
                yield (
                    key,
                    (
                        f"{endpoint} is not on the loopback; remote access needs"
                        " zenoh.allow_remote = true (and TLS with access control)"
                    ),
                )
        if "*" in self.key_prefix or self.key_prefix.strip("/") != self.key_prefix:
            yield "key_prefix", "must be a plain key expression without wildcards or edge slashes"

    def session_config(self) -> dict[str, Any]:
        """The daemon's zenoh session config (a JSON5-compatible dict): it listens on its
        endpoint, connects where told, and never scouts (no multicast, no gossip)."""
        return {
            "mode": self.mode,
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": [self.listen]},
            "connect": {"endpoints": list(self.connect)},
            "transport": {"link": {"tx": {"lease": self.lease_ms}}},
        }

    def device_config(self, endpoint: str | None = None) -> dict[str, Any]:
        """A device's session (the real-time simulator): a peer that connects to the daemon's
        endpoint and keeps retrying until it answers, listens nowhere, never scouts."""
        return {
            "mode": "peer",
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": []},
            "connect": {"endpoints": [endpoint or self.listen]},
            "transport": {"link": {"tx": {"lease": self.lease_ms}}},
        }

    def client_config(self, endpoint: str | None = None, timeout_ms: int = 1000) -> dict[str, Any]:
        """A client's session config: connects to the daemon's endpoint only, fails after
        `timeout_ms` when nothing answers there, listens nowhere, never scouts."""
        return {
            "mode": "client",
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "listen": {"endpoints": []},
            "connect": {"endpoints": [endpoint or self.listen], "timeout_ms": timeout_ms},
            "transport": {"link": {"tx": {"lease": self.lease_ms}}},
        }


@dataclass(frozen=True)
class CanSettings:
    interface: Literal["socketcan", "virtual", "pcan"]
    channel: str
    bitrate: int = field(metadata=bounds(ge=10_000, le=1_000_000))
    frame_gap_us: float = field(metadata=bounds(ge=0.0, le=100_000.0))
    position_pause_ms: float = field(metadata=bounds(ge=0.0, le=1000.0))
    sensor_poll_ms: float = field(metadata=bounds(gt=0.0, le=60_000.0))
    reply_timeout_ms: float = field(metadata=bounds(gt=0.0, le=10_000.0))
    dead_after_errors: int = field(metadata=bounds(ge=1, le=1000))


@dataclass(frozen=True)
class DepthNoiseSettings:
    """An RGB-D-like depth noise model for the simulated cameras (off by default)."""

    enabled: bool
    seed: int = field(metadata=bounds(ge=0))
    sigma_base_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    sigma_quadratic_per_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    grazing_angle_deg: float = field(metadata=bounds(gt=0.0, le=90.0))
    grazing_dropout: float = field(metadata=bounds(ge=0.0, le=1.0))
    edge_jump_m: float = field(metadata=bounds(gt=0.0, le=1.0))
    edge_dropout: float = field(metadata=bounds(ge=0.0, le=1.0))
    disparity_step_px: float = field(metadata=bounds(ge=0.0, le=1.0))
    baseline_m: float = field(metadata=bounds(gt=0.0, le=1.0))


@dataclass(frozen=True)
class SettleSettings:
    """How long a scene's objects are left to come to rest after they are set down
    (`sim.world.SimWorld.settle_to_rest`)."""

    min_s: float = field(metadata=bounds(ge=0.0, le=10.0))
    max_s: float = field(metadata=bounds(gt=0.0, le=60.0))
    rest_speed_m_s: float = field(metadata=bounds(gt=0.0, le=0.1))
    rest_rate_deg_s: float = field(metadata=bounds(gt=0.0, le=90.0))
    rest_hold_s: float = field(metadata=bounds(ge=0.0, le=10.0))

    def check(self) -> Problems:
        if self.min_s > self.max_s:
            yield "min_s", "must not exceed max_s"
        if self.rest_hold_s > self.max_s:
            yield "rest_hold_s", "must not exceed max_s (no object could be seen at rest)"


@dataclass(frozen=True)
class SimSettings:
    """The pybullet world standing in for the hand, the wrist and the cameras."""

    time_step_s: float = field(metadata=bounds(gt=0.0, le=0.01))
    solver_iterations: int = field(metadata=bounds(ge=1, le=1000))
    gravity_m_s2: float = field(metadata=bounds(ge=0.0, le=20.0))
    renderer: Literal["auto", "egl", "tiny"]
    hand_base_nominal_m: Vec3 = field(metadata=bounds(ge=-2.0, le=2.0))
    table_size_m: Vec3 = field(metadata=bounds(gt=0.0, le=5.0))
    finger_friction: float = field(metadata=bounds(ge=0.0, le=10.0))
    finger_spinning_friction_m: float = field(metadata=bounds(ge=0.0, le=0.02))
    object_friction: float = field(metadata=bounds(ge=0.0, le=10.0))
    table_friction: float = field(metadata=bounds(ge=0.0, le=10.0))
    friction_anchor: bool
    wrist_max_speed_m_s: float = field(metadata=bounds(gt=0.0, le=5.0))
    wrist_max_angular_speed_rad_s: float = field(metadata=bounds(gt=0.0, le=20.0))
    wrist_max_force_n: float = field(metadata=bounds(gt=0.0, le=10000.0))
    realtime_camera_rate_hz: float = field(metadata=bounds(gt=0.0, le=240.0))
    realtime_max_lag_s: float = field(metadata=bounds(gt=0.0, le=10.0))
    settle: SettleSettings
    noise: DepthNoiseSettings


@dataclass(frozen=True)
class PerceptionSettings:
    """What `perception/` receives."""

    params: PerceptionParams
    workspace: WorkspaceSettings
    budget_ms: float


@dataclass(frozen=True)
class PlanningSettings:
    """What `planning/` receives."""

    params: PlanningParams
    workspace: WorkspaceSettings
    hand: HandSettings
    actuators: ActuatorLimits
    budgets: Budgets


@dataclass(frozen=True)
class SupervisorSettings:
    """The supervisor's watchdog (`service.supervisor`)."""

    scene_fresh_ms: float = field(metadata=bounds(gt=0.0, le=60000.0))
    max_replans: int = field(metadata=bounds(ge=0, le=20))
    moved_bound_m: float = field(metadata=bounds(gt=0.0, le=0.5))
    moved_frames: int = field(metadata=bounds(ge=1, le=100))
    plan_late_ms: float = field(metadata=bounds(gt=0.0, le=60000.0))
    slip_bound_m: float = field(metadata=bounds(gt=0.0, le=0.5))
    slip_frames: int = field(metadata=bounds(ge=1, le=100))
    give_up_after_ms: float = field(metadata=bounds(gt=0.0, le=600000.0))


@dataclass(frozen=True)
class DaemonSettings:
    """The daemon's processes and publications (`service.daemon`)."""

    state_rate_hz: float = field(metadata=bounds(ge=1.0, le=1000.0))
    telemetry_period_s: float = field(metadata=bounds(gt=0.0, le=60.0))
    grip_rate_hz: float = field(metadata=bounds(gt=0.0, le=1000.0))
    watchdog_rate_hz: float = field(metadata=bounds(gt=0.0, le=1000.0))
    start_timeout_s: float = field(metadata=bounds(gt=0.0, le=600.0))
    worker_heartbeat_s: float = field(metadata=bounds(gt=0.0, le=60.0))
    worker_hang_s: float = field(metadata=bounds(gt=0.0, le=600.0))
    plan_hang_s: float = field(metadata=bounds(gt=0.0, le=600.0))
    restart_backoff_s: float = field(metadata=bounds(ge=0.0, le=60.0))
    stop_timeout_s: float = field(metadata=bounds(gt=0.0, le=120.0))
    wrist_reached_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    wrist_reached_rad: float = field(metadata=bounds(gt=0.0, le=1.0))
    wrist_waypoint_timeout_s: float = field(metadata=bounds(gt=0.0, le=600.0))
    resume_min_contacts: int = field(metadata=bounds(ge=1, le=5))
    nice: int = field(metadata=bounds(ge=-20, le=19))
    perception_nice: int = field(metadata=bounds(ge=-20, le=19))
    sim_nice: int = field(metadata=bounds(ge=-20, le=19))
    sim_objects: tuple[str, ...]
    sim_camera: str

    def check(self) -> Problems:
        if self.worker_hang_s <= self.worker_heartbeat_s:
            yield "worker_hang_s", "must exceed worker_heartbeat_s (a live worker beats faster)"
        if not self.sim_objects:
            yield "sim_objects", "must name at least one object (the first is the target)"
        if self.sim_camera not in ("default", "front", "wrist", "top", "fixed"):
            yield "sim_camera", "must be default (camera.mount), front, wrist, top or fixed"


@dataclass(frozen=True)
class ApiSettings:
    """The zenoh command API's limits (`service.api`)."""

    max_payload_bytes: int = field(metadata=bounds(ge=64, le=1048576))
    max_id_chars: int = field(metadata=bounds(ge=1, le=256))
    id_cache: int = field(metadata=bounds(ge=1, le=100000))


@dataclass(frozen=True)
class EvalSettings:
    """The evaluation's trials and their judge (`service.eval`, docs/evaluation.md)."""

    lift_m: float = field(metadata=bounds(gt=0.0, le=0.5))
    lift_s: float = field(metadata=bounds(gt=0.0, le=10.0))
    hold_s: float = field(metadata=bounds(ge=0.0, le=60.0))
    slip_bound_m: float = field(metadata=bounds(gt=0.0, le=0.2))
    shake_amplitude_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    shake_frequency_hz: float = field(metadata=bounds(gt=0.0, le=10.0))
    shake_cycles: int = field(metadata=bounds(ge=1, le=20))
    grasp_timeout_s: float = field(metadata=bounds(gt=0.0, le=300.0))
    camera_rate_hz: float = field(metadata=bounds(gt=0.0, le=60.0))
    perceive_while_carrying: bool
    offset_range_m: float = field(metadata=bounds(ge=0.0, le=0.3))
    heavy_mass_kg: float = field(metadata=bounds(gt=0.0, le=5.0))
    clearance_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    detection_iou: float = field(metadata=bounds(gt=0.0, le=1.0))
    workers: int = field(metadata=bounds(ge=0, le=256))
    trial_stall_s: float = field(metadata=bounds(gt=0.0, le=7200.0))
    guided_moves: int = field(metadata=bounds(ge=0, le=10))
    guided_reasks: int = field(metadata=bounds(ge=0, le=10))
    guided_max_move_m: float = field(metadata=bounds(gt=0.0, le=0.5))
    guided_move_s: float = field(metadata=bounds(gt=0.0, le=10.0))
    guided_table_clearance_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    above_clearance_m: float = field(metadata=bounds(gt=0.0, le=0.1))
    camera_table_clearance_m: float = field(metadata=bounds(ge=0.0, le=0.1))
    knocked_over_deg: float = field(metadata=bounds(gt=0.0, lt=180.0))


@dataclass(frozen=True)
class GraspdSettings:
    hand: HandSettings
    actuators: ActuatorLimits
    workspace: WorkspaceSettings
    camera: CameraSettings
    perception: PerceptionParams
    planning: PlanningParams
    budgets: Budgets
    control: ControlSettings
    grip: GripSettings
    zenoh: ZenohSettings
    api: ApiSettings
    supervisor: SupervisorSettings
    daemon: DaemonSettings
    can: CanSettings
    sim: SimSettings
    eval: EvalSettings
    source: str = ""

    def check(self) -> Problems:
        # The shake's peak speed must stay within what the simulated arm can do, else the
        # carrier clips it and the hand feels less than the stated acceleration.
        e = self.eval
        peak = 2 * math.pi * e.shake_frequency_hz * e.shake_amplitude_m
        if peak > self.sim.wrist_max_speed_m_s:
            yield (
                "eval.shake_amplitude_m",
                f"peak wrist speed 2 pi f A = {peak:.2f} m/s exceeds sim.wrist_max_speed_m_s "
                f"({self.sim.wrist_max_speed_m_s} m/s): lower the amplitude or the frequency",
            )
        top = self.actuators.max_fingertip_force_n
        for name, force in self.grip.levels_n.items():
            if force > top:
                yield (
                    f"grip.levels_n.{name}",
                    (f"{force} N exceeds actuators.max_fingertip_force_n ({top} N)"),
                )

    def for_perception(self) -> PerceptionSettings:
        return PerceptionSettings(self.perception, self.workspace, self.budgets.perception_ms)

    def for_planning(self) -> PlanningSettings:
        return PlanningSettings(
            self.planning, self.workspace, self.hand, self.actuators, self.budgets
        )


def load_settings(
    path: Path | str | None = None,
    overrides: Iterable[str] = (),
    env: Mapping[str, str] | None = None,
) -> GraspdSettings:
    """Shipped `graspd.toml`, merged with `path`, GRASPD_* environment variables and
    `overrides` ("section.key=value", TOML values), validated. Raises ConfigError."""
    raw = load_raw(path, overrides, env)
    settings: GraspdSettings = build(GraspdSettings, raw.tree, "", raw.dirs)
    return replace(settings, source=raw.source)
