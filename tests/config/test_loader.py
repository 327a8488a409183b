"""The typed loader: the shipped config loads; every malformed case names its key and why."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config import ConfigError, load_settings
from config.loader import build
from config.paths import DEFAULT_CONFIG, URDF_DIR
from config.schema import CameraMount, GraspdSettings

NO_ENV: dict[str, str] = {}


def load_text(tmp_path: Path, text: str, **kw) -> GraspdSettings:
    path = tmp_path / "site.toml"
    path.write_text(text)
    return load_settings(path, env=kw.pop("env", NO_ENV), **kw)


def test_shipped_config_loads_into_frozen_sections() -> None:
    s = load_settings(env=NO_ENV)
    assert s.hand.side == "left"
    assert s.hand.urdf == URDF_DIR / "linkerhand_o7_left.urdf"
    assert s.zenoh.listen == "tcp/127.0.0.1:7447"
    assert set(s.camera.mounts) == {"front", "wrist", "top", "fixed"}
    assert s.planning.scoring.alpha > 0 and s.grip.default_level in s.grip.levels_n
    # The fact sheet gives no actuator figures: the shipped file must say they are assumptions.
    assert s.actuators.measured is False
    assert "ASSUMPTION" in DEFAULT_CONFIG.read_text()
    with pytest.raises(AttributeError):
        s.hand.side = "right"  # type: ignore[misc]


def test_package_views_carry_only_their_settings() -> None:
    s = load_settings(env=NO_ENV)
    p = s.for_perception()
    assert p.params is s.perception and p.workspace is s.workspace
    assert p.budget_ms == s.budgets.perception_ms
    q = s.for_planning()
    assert q.params.scoring == s.planning.scoring and q.hand is s.hand
    assert q.actuators is s.actuators and q.budgets is s.budgets


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("[hand]\nsidee = 'left'\n", "hand.sidee", "unknown key"),
        ("[bogus]\nx = 1\n", "bogus", "unknown key"),
        ("[planning.scoring]\ndelta = 1.0\n", "planning.scoring.delta", "unknown key"),
        ("[hand]\nside = 'middle'\n", "hand.side", "must be one of 'left', 'right'"),
        ("[planning.scoring]\nalpha = -1.0\n", "planning.scoring.alpha", "must be >= 0"),
        ("[planning.scoring]\nbeta = 'high'\n", "planning.scoring.beta", "must be a number"),
        ("[planning.scoring]\ngamma = nan\n", "planning.scoring.gamma", "finite"),
        ("[actuators]\nmax_velocity_rad_s = inf\n", "actuators.max_velocity_rad_s", "finite"),
        ("[actuators]\nmax_velocity_rad_s = 0\n", "actuators.max_velocity_rad_s", "must be > 0"),
        ("[actuators]\nmeasured = 1\n", "actuators.measured", "true or false"),
        ("[perception]\nbvh_leaf_size = 2.5\n", "perception.bvh_leaf_size", "integer"),
        ("[perception]\nbvh_leaf_size = true\n", "perception.bvh_leaf_size", "integer"),
        ("[perception]\nbilateral_kernel_px = 4\n", "perception.bilateral_kernel_px", "odd"),
        (
            "[perception]\nplane_score_points = 200000\n",
            "perception.plane_score_points",
            "times plane_iterations",
        ),
        ("[workspace]\ncrop_min_m = [0.0, 0.0]\n", "workspace.crop_min_m", "3 elements"),
        ("[workspace]\ncrop_min_m = [0.0, 'a', 0.0]\n", "workspace.crop_min_m[1]", "number"),
        (
            "[workspace]\ncrop_max_m = [0.3, 0.1, 0.3]\ncrop_min_m = [0.3, -0.1, 0.0]\n",
            "workspace.crop_max_m[0]",
            "must exceed",
        ),
        (
            "[workspace]\nnominal_grasp_centre_m = [0.5, 0.0, 0.1]\n",
            "workspace.nominal_grasp_centre_m[0]",
            "inside the crop box",
        ),
        ("[camera]\nmount = 'chest'\n", "camera.mount", "must be one of"),
        ("[camera]\nwidth = 8\n", "camera.width", "must be >= 16"),
        ("[camera]\nfar_m = 0.01\n", "camera.far_m", "must exceed near_m"),
        (
            "[camera.mounts.front]\nlook_at_m = [0.24, 0.0, 0.14]\n",
            "camera.mounts.front.look_at_m",
            "must differ",
        ),
        (
            "[camera.mounts.extra]\nframe = 'hand'\nposition_m = [0.0, 0.0, 0.0]\n"
            "look_at_m = [1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\n",
            "camera.mounts.extra",
            "unknown placement",
        ),
        (
            "[camera.mounts.top]\nposition_m = [0.05, -0.22, 0.14]\nup = [0.0, 1.0, 0.0]\n",
            "camera.mounts.top.up",
            "parallel",
        ),
        ("[grip]\ndefault_level = 'crushing'\n", "grip.default_level", "must be one of"),
        ("[grip.levels_n]\nfirm = 12.0\n", "grip.levels_n.firm", "exceeds"),
        ("[grip.levels_n]\nfirm = -1.0\n", "grip.levels_n.firm", "must be > 0"),
        ("[budgets]\nfinger_plan_ms = 500.0\n", "budgets.finger_plan_ms", "hand_plan_ms"),
        ("[control]\nrate_hz = 2000.0\n", "control.rate_hz", "must be <= 1000"),
        ("[zenoh]\nlisten = 'tcp/192.168.1.5:7447'\n", "zenoh.listen", "not on the loopback"),
        ("[zenoh]\nconnect = ['tcp/10.0.0.1:7447']\n", "zenoh.connect[0]", "loopback"),
        ("[zenoh]\nlisten = '127.0.0.1:7447'\n", "zenoh.listen", "zenoh locator"),
        ("[zenoh]\nkey_prefix = 'graspd/*'\n", "zenoh.key_prefix", "wildcards"),
        ("[can]\ninterface = 'kvaser'\n", "can.interface", "must be one of"),
        ("[can]\nbitrate = 5000000\n", "can.bitrate", "must be <= 1000000"),
        ("[hand]\nurdf_left = 'missing.urdf'\n", "hand.urdf_left", "no such URDF"),
        ("[hand]\nfingertip_radius_m = 'r'\n", "hand.fingertip_radius_m", "number"),
        ("hand = 3\n", "hand", "must be a table"),
        ("[eval]\nshake_amplitude_m = 0.05\n", "eval.shake_amplitude_m", "exceeds sim."),
        ("[eval]\nslip_bound_m = 0.0\n", "eval.slip_bound_m", "must be > 0"),
        ("[grip]\nsettled_speed_rad_s = -1.0\n", "grip.settled_speed_rad_s", "must be > 0"),
        ("[sim.settle]\nmin_s = 5.0\nmax_s = 2.0\n", "sim.settle.min_s", "must not exceed max_s"),
        ("[sim.settle]\nrest_hold_s = 3.0\nmax_s = 2.0\n", "sim.settle.rest_hold_s", "max_s"),
        ("[sim.settle]\nrest_speed_m_s = 0.0\n", "sim.settle.rest_speed_m_s", "must be > 0"),
    ],
)
def test_malformed_config_names_key_and_reason(
    tmp_path: Path, text: str, key: str, reason: str
) -> None:
    with pytest.raises(ConfigError) as err:
        load_text(tmp_path, text)
    assert err.value.key == key
    assert reason in err.value.reason
    assert str(err.value).startswith(f"{key}: ")


def test_remote_endpoint_allowed_only_when_asked(tmp_path: Path) -> None:
    s = load_text(tmp_path, "[zenoh]\nlisten = 'tcp/192.168.1.5:7447'\nallow_remote = true\n")
    assert s.zenoh.listen == "tcp/192.168.1.5:7447"


def test_missing_key_is_named() -> None:
    data = {"frame": "hand", "position_m": [0, 0, 0], "up": [0, 0, 1]}
    with pytest.raises(ConfigError) as err:
        build(CameraMount, data, "camera.mounts.front")
    assert err.value.key == "camera.mounts.front.look_at_m"
    assert err.value.reason == "missing"


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_text(tmp_path, "[hand\nside = 'left'\n")
    with pytest.raises(ConfigError, match="no such config file"):
        load_settings(tmp_path / "absent.toml", env=NO_ENV)


def test_site_file_changes_only_what_it_names(tmp_path: Path) -> None:
    base = load_settings(env=NO_ENV)
    s = load_text(tmp_path, "[planning.scoring]\nalpha = 7\n")
    assert s.planning.scoring.alpha == 7.0 and isinstance(s.planning.scoring.alpha, float)
    assert s.planning.scoring.beta == base.planning.scoring.beta
    assert s.camera == base.camera


def test_relative_paths_resolve_against_the_file_that_names_them(tmp_path: Path) -> None:
    urdf = tmp_path / "hands" / "my_left.urdf"
    urdf.parent.mkdir()
    urdf.write_text((URDF_DIR / "linkerhand_o7_left.urdf").read_text())
    s = load_text(tmp_path, "[hand]\nurdf_left = 'hands/my_left.urdf'\n")
    assert s.hand.urdf_left == urdf.resolve()
    assert s.hand.urdf_right == URDF_DIR / "linkerhand_o7_right.urdf"


def test_environment_and_cli_overrides(tmp_path: Path) -> None:
    s = load_settings(env={"GRASPD_HAND_SIDE": "right", "GRASPD_CAN_INTERFACE": "virtual"})
    assert s.hand.side == "right" and s.can.interface == "virtual"
    assert s.hand.urdf.name == "linkerhand_o7_right.urdf"
    s = load_settings(
        env={"GRASPD_ZENOH_ENDPOINT": "tcp/127.0.0.1:17447"},
        overrides=[
            "planning.rrt.max_nodes=99",
            "camera.mount=top",
            "workspace.crop_min_m=[-0.01, -0.1, 0.0]",
        ],
    )
    assert s.zenoh.listen == "tcp/127.0.0.1:17447"
    assert s.planning.rrt.max_nodes == 99 and s.camera.mount == "top"
    assert s.workspace.crop_min_m == (-0.01, -0.1, 0.0)
    # Overrides apply after the environment, and are validated like a file.
    with pytest.raises(ConfigError) as err:
        load_settings(env={"GRASPD_HAND_SIDE": "up"})
    assert err.value.key == "hand.side"
    with pytest.raises(ConfigError) as err:
        load_settings(env=NO_ENV, overrides=["planning.rrt.goal_bias=2"])
    assert err.value.key == "planning.rrt.goal_bias"
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        load_settings(env=NO_ENV, overrides=["planning.rrt.goal_bias"])


@settings(max_examples=60, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6)))
def test_goal_bias_accepted_exactly_on_its_range(value: float) -> None:
    # goal_bias is a probability: [0, 1], finite. The loader must agree for every number.
    valid = math.isfinite(value) and 0.0 <= value <= 1.0
    try:
        s = load_settings(env=NO_ENV, overrides=[f"planning.rrt.goal_bias={value!r}"])
    except ConfigError as err:
        assert not valid, f"{value} rejected: {err}"
        assert err.key == "planning.rrt.goal_bias"
    else:
        assert valid, f"{value} accepted"
        assert s.planning.rrt.goal_bias == float(value)
