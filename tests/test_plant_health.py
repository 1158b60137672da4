"""rl_hil.loop.plant_health: the plant node's diagnostics as plain data — the level and message
that apply first, the values in a fixed order, and the status whose change is reported at once."""

from __future__ import annotations

import pytest

from rl_hil.hal.sample import StatusFlags
from rl_hil.loop.plant_health import ERROR, OK, WARN, describe_error, plant_health, plant_status, prefixed
from rl_hil.safety.command_gate import CommandGate, CommandGateConfig


def status(**changes):
    base = {"lifecycle_state": "active", "fault": "", "gate": CommandGate(CommandGateConfig(require_arm=False)),
            "active": True, "board_flags": StatusFlags(amplifier_on=True)}  # fmt: skip
    return plant_status(**(base | changes))


@pytest.mark.parametrize(
    ("fault", "last_error", "flags", "require_arm", "expected"),
    [
        ("HalError: timeout", "", StatusFlags(amplifier_on=True), False, (ERROR, "HalError: timeout")),
        (
            "",
            "",
            StatusFlags(watchdog_tripped=True, stall=True),
            False,
            (ERROR, "device reports watchdog_tripped, stall"),
        ),
        ("", "configure failed: x", StatusFlags(amplifier_on=True), False, (ERROR, "configure failed: x")),
        ("", "", StatusFlags(amplifier_on=True), True, (WARN, "disarmed (not_armed): writing 0 V until ~/arm")),
    ],
)
def test_the_first_condition_that_applies_sets_level_and_message(fault, last_error, flags, require_arm, expected):
    gate = CommandGate(CommandGateConfig(require_arm=require_arm))
    health = plant_health(status(fault=fault, gate=gate, board_flags=flags), fault, last_error, {})
    assert (health.level, health.message) == expected


def test_an_armed_gate_without_fresh_commands_warns_and_a_healthy_one_says_its_state():
    gate = CommandGate(CommandGateConfig(require_arm=False))
    gate.on_sample(1_000)
    gate.on_sample(2_000)  # the sample at 1 us went unanswered
    assert gate.should_zero()
    health = plant_health(status(gate=gate), "", "", {})
    assert (health.level, health.message) == (WARN, "no fresh commands: writing 0 V")
    gate.on_command(2_000, 1.0)
    health = plant_health(status(gate=gate), "", "", {})
    assert (health.level, health.message) == (OK, "active")


def test_an_inactive_plant_is_neither_zeroing_nor_disarmed():
    gate = CommandGate(CommandGateConfig(require_arm=True))
    seen = status(lifecycle_state="inactive", gate=gate, active=False, board_flags=None)
    assert (seen.zeroing, seen.disarmed, seen.amplifier_on, seen.board_faults) == (False, "", False, ())
    assert plant_health(seen, "", "", {}).message == "inactive"
    assert status(gate=None).zeroing is False


def test_values_list_the_status_then_the_counters_in_their_order():
    counters = {"samples_published": 7, **prefixed("gate_", {"accepted": 3, "rejected": 1})}
    health = plant_health(status(), "", "", counters)
    assert list(health.values) == ["lifecycle_state", "fault", "last_error", "amplifier_on", "board_faults",
                                   "zeroing", "disarmed", "samples_published", "gate_accepted", "gate_rejected"]  # fmt: skip
    assert health.values["gate_accepted"] == 3 and health.values["amplifier_on"] is True


def test_a_status_change_compares_unequal_and_a_repeat_equal():
    assert status() == status()
    assert status(board_flags=StatusFlags(amplifier_on=False)) != status()


def test_an_error_is_described_with_its_causes():
    try:
        try:
            raise OSError("device reports readiness to read but returned no data")
        except OSError as cause:
            raise RuntimeError("slcan read failed") from cause
    except RuntimeError as error:
        text = describe_error(error)
    assert text == "RuntimeError: slcan read failed <- OSError: device reports readiness to read but returned no data"
