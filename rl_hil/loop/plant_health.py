"""The plant node's health as plain data: what its ``diagnostics`` message says, without ROS.

:func:`plant_status` is the part whose change is reported at once (the node also reports every
``diagnostics_period_s``); :func:`plant_health` is the level, message and key–value pairs of the one
DiagnosticStatus the node publishes. Levels are diagnostic_msgs/DiagnosticStatus's; the message
is the first that applies, in this order:

=========  ==================================================  ====================================
level      when                                                message
=========  ==================================================  ====================================
ERROR      the device loop faulted, or the board reports a     the fault, or ``device reports …``
           fault bit (amplifier fault, watchdog, stall)
ERROR      the last transition failed                          its error
WARN       the gate disarmed itself (stopped command stream,   ``disarmed (<why>): writing 0 V
           policy cutoff)                                      until ~/arm``
WARN       no fresh commands: the gate writes 0 V              ``no fresh commands: writing 0 V``
OK         otherwise                                           the lifecycle state
=========  ==================================================  ====================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rl_hil.hal.sample import StatusFlags
from rl_hil.safety.command_gate import CommandGate

OK, WARN, ERROR = 0, 1, 2
"""diagnostic_msgs/DiagnosticStatus levels (bytes 0, 1, 2)."""


@dataclass(frozen=True)
class PlantStatus:
    """What a change of is reported at once."""

    lifecycle_state: str
    faulted: bool
    zeroing: bool
    """The gate writes 0 V on every sample (no fresh commands)."""
    amplifier_on: bool
    board_faults: tuple[str, ...]
    disarmed: str
    """Why the gate disarmed itself (empty: armed, or not running)."""


@dataclass(frozen=True)
class PlantHealth:
    """One DiagnosticStatus's content: ``level`` (:data:`OK`, :data:`WARN`, :data:`ERROR`), ``message``, ``values``."""

    level: int
    message: str
    values: dict[str, Any]


def plant_status(
    lifecycle_state: str, fault: str, gate: CommandGate | None, active: bool, board_flags: StatusFlags | None
) -> PlantStatus:
    """The status of a plant whose loop runs ``active``ly with ``gate`` (None: not configured);
    ``board_flags``: the newest sample's status bits (None: no device loop)."""
    running = gate is not None and active
    flags = board_flags if board_flags is not None else StatusFlags()
    return PlantStatus(
        lifecycle_state=lifecycle_state,
        faulted=bool(fault),
        zeroing=gate.should_zero() if running else False,
        amplifier_on=flags.amplifier_on,
        board_faults=flags.faults(),
        disarmed=(gate.disarmed or "") if running else "",
    )


def plant_health(status: PlantStatus, fault: str, last_error: str, counters: dict[str, Any]) -> PlantHealth:
    """Level and message (the table in the module docstring) and the values: the status, then
    ``counters`` in their order."""
    if fault or status.board_faults:
        level, message = ERROR, fault or f"device reports {', '.join(status.board_faults)}"
    elif last_error:
        level, message = ERROR, last_error
    elif status.disarmed:
        level, message = WARN, f"disarmed ({status.disarmed}): writing 0 V until ~/arm"
    elif status.zeroing:
        level, message = WARN, "no fresh commands: writing 0 V"
    else:
        level, message = OK, status.lifecycle_state
    values: dict[str, Any] = {
        "lifecycle_state": status.lifecycle_state,
        "fault": fault,
        "last_error": last_error,
        "amplifier_on": status.amplifier_on,
        "board_faults": ",".join(status.board_faults),
        "zeroing": status.zeroing,
        "disarmed": status.disarmed,
        **counters,
    }
    return PlantHealth(level, message, values)


def prefixed(prefix: str, counters: dict[str, Any]) -> dict[str, Any]:
    """``counters`` with ``prefix`` before each name (``gate_accepted``, ``link_frames_sent``, …)."""
    return {f"{prefix}{key}": value for key, value in counters.items()}


def describe_error(error: BaseException) -> str:
    """``Type: message`` of ``error`` and of up to two causes (python-can hides the serial error there)."""
    parts, seen = [], 0
    current: BaseException | None = error
    while current is not None and seen < 3:
        parts.append(f"{type(current).__name__}: {current}")
        current, seen = current.__cause__ or current.__context__, seen + 1
    return " <- ".join(parts)
