"""The device YAML files in config/devices/ load into the configs they document, and a board file's
every key is a declared setting, typed and in range (nested sections too)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import yaml

from rl_hil.board.virtual_qube import RealStyleConfig, VirtualQube, VirtualQubeConfig
from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.config.parameters import check_values, declared, mappings, sections
from rl_hil.hal.device import DeviceConfig, create_device
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil.plants.qube import profile
from rl_hil_sim_bridge.main import load_config

DEVICES = Path(__file__).resolve().parents[1] / "config" / "devices"
BOARD_FILES = sorted(path.name for path in DEVICES.glob("virtual_qube*.yaml"))


def check_board_values(values: dict[str, Any], cls: type = VirtualQubeConfig, owner: str = "") -> int:
    """Check every key of a board mapping against ``cls``'s declarations and its sections'; the
    number of values checked."""
    nested = sections(cls)
    # A mapping field (a rig's plant parameters) is checked by its dataclass: test_board_configs_load.
    own = {key: value for key, value in values.items() if key not in nested and key not in mappings(cls)}
    checked = len(check_values(declared(cls), own, owner=owner or cls.__name__))
    for key, section in nested.items():
        if key in values:
            assert isinstance(values[key], dict), f"{owner}: {key} must be a mapping"
            checked += check_board_values(values[key], section, f"{owner} {key}")
    return checked


def test_every_board_field_is_a_declared_setting_or_a_section():
    for cls in (VirtualQubeConfig, *sections(VirtualQubeConfig).values()):
        names = {p.name for p in declared(cls)} | set(sections(cls)) | set(mappings(cls))
        assert names == {f.name for f in dataclasses.fields(cls)}, cls.__name__
    assert set(sections(VirtualQubeConfig)) == {"real_style", "faults"}


@pytest.mark.parametrize("name", BOARD_FILES)
def test_board_file_sets_only_declared_settings_in_range(name):
    values = yaml.safe_load((DEVICES / name).read_text()) or {}
    assert isinstance(values, dict)
    check_board_values(values, owner=f"config/devices/{name}")


def test_a_board_describes_its_rig_as_a_profile_and_parameters():
    config = from_mapping(
        VirtualQubeConfig,
        {"real_style": {"enabled": True, "profile": "courseware", "parameters": {"arm_damping_nms": 2.7e-4}}},
    )
    board = VirtualQube(config)
    assert board.params == dataclasses.replace(profile("courseware"), arm_damping_nms=2.7e-4)
    disabled = from_mapping(VirtualQubeConfig, {"real_style": {"parameters": {"arm_damping_nms": 2.7e-4}}})
    assert VirtualQube(disabled).params == profile("tutorial")  # the board's own profile, as with real_style off


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"arm_dampin": 1e-3}, r"RealStyleConfig.parameters: QubeParameters has no field\(s\) \['arm_dampin'\]"),
        ({"arm_damping_nms": "7e-4"}, "RealStyleConfig.parameters: QubeParameters.arm_damping_nms must be a number"),
        ({"profile": "tutorial"}, "the base profile is real_style.profile"),
        ([1, 2], "must be a mapping of QubeParameters fields"),
    ],
)
def test_a_bad_rig_parameter_is_refused_by_name(parameters, message):
    with pytest.raises(ConfigError, match=message):
        from_mapping(VirtualQubeConfig, {"real_style": {"parameters": parameters}})


@pytest.mark.parametrize("name", BOARD_FILES)
def test_board_file_sets_no_setting_to_its_default(name):
    values = yaml.safe_load((DEVICES / name).read_text()) or {}
    config = load_config(DEVICES / name, start_real_style=False)
    for key, value in values.items():
        if key in sections(VirtualQubeConfig):
            section = getattr(config, key)
            defaults = type(section)()
            for inner in value:
                if (key, inner) == ("real_style", "profile"):
                    continue  # a real-style board names the profile its rig is built on, default or not
                assert getattr(section, inner) != getattr(defaults, inner), f"{name}: {key}.{inner} repeats its default"
        else:
            assert getattr(config, key) != getattr(VirtualQubeConfig(), key), f"{name}: {key} repeats its default"


def test_a_board_file_key_that_is_not_declared_or_out_of_range_is_refused():
    with pytest.raises(ConfigError, match="unknown parameter.*watchdog_timeout_ms"):
        check_board_values({"watchdog_timeout_s": 0.05, "watchdog_timeout_ms": 50})
    with pytest.raises(ConfigError, match=r"faults: unknown parameter.*drop_rate"):
        check_board_values({"faults": {"drop_rate": 0.1}})
    with pytest.raises(ConfigError, match=r"real_style.*transport_delay_s must lie in \[0, inf\)"):
        check_board_values({"real_style": {"transport_delay_s": -0.01}})
    assert check_board_values({"seed": 3, "faults": {"bus_off_after_s": float("inf")}}) == 2


@pytest.mark.parametrize("name", BOARD_FILES)
def test_board_configs_load(name):
    config = load_config(DEVICES / name, start_real_style=False)
    VirtualQube(config)  # builds
    if name == "virtual_qube.yaml":
        assert config == VirtualQubeConfig()  # the tutorial's plant is the board at its defaults
    if name == "virtual_qube_infeasible_example.yaml":  # RealStyleConfig's defaults, written out
        assert config.real_style == RealStyleConfig(enabled=True)


def test_host_slcan_config_loads():
    values = yaml.safe_load((DEVICES / "hal_slcan.yaml").read_text())
    device = create_device(values)
    assert isinstance(device.config, DeviceConfig) and device.config.can.interface == "slcan"
    for key, value in SLCAN_BUS_KWARGS.items():
        assert (device.config.can.bitrate if key == "bitrate" else device.config.can.options[key]) == value
