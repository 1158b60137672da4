"""The plant node's parameter values checked and turned into what configure opens: the device's and
the gate's configurations, the rate, the joint names, the files (ROS-free; the node reads the values
with :func:`rl_hil_nodes.parameters.values` and passes them here).

The parameters themselves are declared in :mod:`rl_hil.loop.node_parameters` (``PLANT_NODE_PARAMETERS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import from_values
from rl_hil.hal.device import CanConfig, DeviceConfig, QuanserConfig, create_device
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil.loop.node_parameters import PLANT_BACKENDS
from rl_hil.safety.command_gate import CommandGateConfig
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V


@dataclass(frozen=True)
class PlantSettings:
    """The checked parameters: what configure opens and how the loop runs."""

    device: DeviceConfig
    gate: CommandGateConfig
    control_rate_hz: float
    joint_names: tuple[str, str]
    hardware_id: str
    open_timeout_s: float
    diagnostics_period_s: float
    slcan_port_file: str = ""
    command_log_file: str = ""
    command_key_file: str = ""

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


def settings_from_parameters(values: dict[str, Any], slcan_port: str = "") -> PlantSettings:
    """Check the parameter values and build the device and gate configurations. Raises ConfigError
    naming the parameter. For backend slcan the port is ``slcan_port`` (the argument: what the
    caller read from ``slcan_port_file``), else the parameter ``slcan_port``."""
    backend = values["backend"]
    if backend not in PLANT_BACKENDS:
        raise ConfigError(f"parameter backend must be one of {PLANT_BACKENDS}, got {backend!r}")
    names = tuple(values["joint_names"])
    if len(names) != 2 or not all(isinstance(n, str) and n for n in names) or names[0] == names[1]:
        raise ConfigError(f"parameter joint_names must be two distinct names [arm, pendulum], got {list(names)!r}")
    rate = float(values["control_rate_hz"])
    common = {
        "voltage_limit_v": values["voltage_limit_v"],
        "read_timeout_s": values["read_timeout_s"],
        "max_sample_age_s": values["max_sample_age_s"],
    }
    if not values["voltage_limit_v"] > 0.0:
        raise ConfigError(f"parameter voltage_limit_v must be > 0 V, got {values['voltage_limit_v']!r}")
    try:
        if backend == "sim":
            state = list(values["sim_initial_state"])
            if len(state) != 4 or not all(math.isfinite(x) for x in state):
                raise ConfigError(f"parameter sim_initial_state must be 4 finite numbers, got {state!r}")
            sim = {
                "step_s": 1.0 / rate,
                "state_rate_hz": rate,
                "initial_state": tuple(state),
                "profile": values["sim_profile"],
                "voltage_limit_v": VOLTAGE_LIMIT_V,
                "real_style": {"enabled": bool(values["sim_real_style"])},
            }
            device = DeviceConfig(backend="sim", sim=sim, **common)
            hardware_id = "sim"
        elif backend == "quanser":
            # The reader task runs on the board's clock at the control rate.
            quanser = from_values(QuanserConfig, {**values, "sample_rate_hz": rate})
            device = DeviceConfig(backend="quanser", quanser=quanser, **common)
            hardware_id = f"quanser:{quanser.board_type}:{quanser.board_identifier}"
        elif backend == "can":
            can = CanConfig(interface=values["can_interface"], channel=values["can_channel"])
            device = DeviceConfig(backend="can", can=can, **common)
            hardware_id = f"can:{can.interface}:{can.channel}"
        else:
            port = slcan_port or values["slcan_port"]
            if not port and not values["slcan_port_file"]:
                raise ConfigError("backend slcan needs parameter slcan_port or slcan_port_file")
            # Until the port file appears the port is unknown; the other checks still run now.
            port = port or "(from slcan_port_file)"
            can = CanConfig(interface="slcan", channel=port, options=dict(SLCAN_BUS_KWARGS))
            device = DeviceConfig(backend="can", can=can, **common)
            hardware_id = f"slcan:{port}"
        # The sim backend checks its plant options when made, not when opened.
        if backend == "sim":
            create_device(device)
        gate = from_values(CommandGateConfig, values)
    except ConfigError as error:
        raise ConfigError(f"bad parameters for backend {backend}: {error}") from None
    return PlantSettings(
        device=device,
        gate=gate,
        control_rate_hz=rate,
        joint_names=names,  # type: ignore[arg-type]
        hardware_id=hardware_id,
        open_timeout_s=float(values["device_open_timeout_s"]),
        diagnostics_period_s=float(values["diagnostics_period_s"]),
        slcan_port_file=values["slcan_port_file"] if backend == "slcan" else "",
        command_log_file=str(values.get("command_log_file", "")),
        command_key_file=str(values.get("command_key_file", "")),
    )
