"""The device YAML files in config/devices/ load into the configs they document."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.hal.device import DeviceConfig, create_device
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil_sim_bridge.main import load_config

DEVICES = Path(__file__).resolve().parents[1] / "config" / "devices"


@pytest.mark.parametrize("name", sorted(path.name for path in DEVICES.glob("virtual_qube*.yaml")))
def test_board_configs_load(name):
    config = load_config(DEVICES / name, start_real_style=False)
    VirtualQube(config)  # builds
    if name == "virtual_qube.yaml":
        assert config == type(config)()  # documents the defaults exactly
    if name == "virtual_qube_real_style.yaml":
        assert config.real_style.enabled and config.real_style.profile == "courseware"


def test_host_slcan_config_loads():
    values = yaml.safe_load((DEVICES / "hal_slcan.yaml").read_text())
    device = create_device(values)
    assert isinstance(device.config, DeviceConfig) and device.config.can.interface == "slcan"
    for key, value in SLCAN_BUS_KWARGS.items():
        assert (device.config.can.bitrate if key == "bitrate" else device.config.can.options[key]) == value
