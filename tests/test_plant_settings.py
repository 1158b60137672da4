"""The plant node's parameter values → what configure opens, without ROS (rl_hil.loop.plant_settings)."""

from __future__ import annotations

import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import defaults
from rl_hil.loop.node_parameters import PLANT_NODE_PARAMETERS
from rl_hil.loop.plant_settings import settings_from_parameters
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V


def values(**changes):
    return {**defaults(PLANT_NODE_PARAMETERS), **changes}


def test_the_defaults_open_the_in_process_board_at_the_control_rate():
    settings = settings_from_parameters(values())
    assert settings.device.backend == "sim" and settings.hardware_id == "sim"
    assert settings.device.sim["voltage_limit_v"] == VOLTAGE_LIMIT_V
    assert settings.period_s == pytest.approx(1.0 / settings.control_rate_hz)
    assert settings.slcan_port_file == ""


def test_slcan_takes_the_port_read_from_the_port_file_over_the_parameter():
    settings = settings_from_parameters(values(backend="slcan", slcan_port_file="/run/qube.port"), slcan_port="/dev/pts/7")
    assert settings.device.can.channel == "/dev/pts/7" and settings.hardware_id == "slcan:/dev/pts/7"
    assert settings.slcan_port_file == "/run/qube.port"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"backend": "usb"}, "parameter backend must be one of"),
        ({"joint_names": ("arm_joint", "arm_joint")}, "two distinct names"),
        ({"voltage_limit_v": 0.0}, "voltage_limit_v must be > 0"),
        ({"sim_initial_state": (0.0, float("nan"), 0.0, 0.0)}, "4 finite numbers"),
        ({"backend": "slcan"}, "needs parameter slcan_port or slcan_port_file"),
    ],
)
def test_a_bad_value_is_refused_naming_the_parameter(changes, message):
    with pytest.raises(ConfigError, match=message):
        settings_from_parameters(values(**changes))
