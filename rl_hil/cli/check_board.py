"""``rl-hil check-board CONFIG``: the first run of a real board (:mod:`rl_hil.loop.board_check`).

CONFIG is the bringup config the rig will run with (``config/bringup_quanser.yaml``): its
``plant_node`` parameters (backend, board, signs, limits) open the board exactly as the plant node
will. Then:

1. the encoders, the amplifier off: counts and degrees are shown while you turn the arm and the
   pendulum by hand (``--hand-s``; Enter ends it early); you confirm that θ grows counter-clockwise
   seen from above and that α reads 180° hanging;
2. only after you confirm: ±``--pulse-v`` pulses with every cutoff armed and the arm limit at ±90°;
   the arm must turn each pulse's way and the current follow; any surprise stops at 0 V;
3. ``DIR/check_board.json`` holds what it saw (``--out``), and the next step is printed.

``--yes`` answers every question with yes (scripts, tests: nothing confirms the hand step then,
which the record says). Exit 0: every check passed; 1: a check failed or a question was answered
no (the motor is at 0 V, the amplifier off); 2: the config, the SDK or the board could not be used.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from rl_hil.cli.arguments import add_out

REAL_BACKENDS = ("quanser", "slcan", "can")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "config", type=Path, metavar="CONFIG", help="the bringup config of the rig (its plant_node parameters)"
    )
    add_out(parser, "check_board.json, what the check saw", default=Path("out/check_board"))
    parser.add_argument("--hand-s", type=float, default=20.0, help="seconds the encoders are shown (Enter: go on)")
    parser.add_argument("--pulse-v", type=float, default=1.0, help="test pulse voltage (+ then -) [V]")
    parser.add_argument("--yes", action="store_true", help="answer every question yes (no one confirms the hand step)")


def _plant_values(config: dict[str, Any]) -> dict[str, Any]:
    from rl_hil.config.parameters import check_values, defaults
    from rl_hil.loop.node_parameters import PLANT_NODE_PARAMETERS

    values = defaults(PLANT_NODE_PARAMETERS)
    plant = config.get("plant_node") or {}
    if not isinstance(plant, dict):
        raise ValueError("plant_node must be a mapping of the plant node's parameters")
    values.update(check_values(PLANT_NODE_PARAMETERS, plant, owner="plant_node"))
    if "control_rate_hz" in config:
        values["control_rate_hz"] = float(config["control_rate_hz"])
    if values["backend"] not in REAL_BACKENDS:
        raise ValueError(
            f"plant_node.backend is {values['backend']!r}: check-board is for a real board ({', '.join(REAL_BACKENDS)})"
        )
    return values


def _ask(question: str, assume_yes: bool) -> bool:
    if assume_yes:
        print(f"{question} [y/N] y (--yes)")
        return True
    try:
        return input(f"{question} [y/N] ").strip().lower() in ("y", "yes")
    except EOFError:
        return False


def _enter_pressed() -> bool:
    """Whether a line is waiting on stdin (a terminal), without blocking."""
    try:
        ready, _, _ = select.select([sys.stdin], [], [], 0.0)
    except (OSError, ValueError):
        return False
    if ready:
        sys.stdin.readline()
        return True
    return False


def run(args: argparse.Namespace) -> int:
    from rl_hil.config.checks import ConfigError
    from rl_hil.hal.device import create_device
    from rl_hil.hal.errors import HalError
    from rl_hil.loop.board_check import BoardCheckOptions, pulse_test, watch_encoders
    from rl_hil.loop.plant_settings import settings_from_parameters

    try:
        config = yaml.safe_load(args.config.read_text()) or {}
        if not isinstance(config, dict):
            raise ValueError("expected a mapping of BringupConfig fields")
        values = _plant_values(config)
        settings = settings_from_parameters(values)
        options = BoardCheckOptions(hand_s=args.hand_s, pulse_v=args.pulse_v)
    except (OSError, yaml.YAMLError, ValueError, ConfigError) as error:
        print(f"rl-hil check-board: {args.config}: {error}", file=sys.stderr)
        return 2
    record: dict[str, Any] = {"config": str(args.config), "hardware_id": settings.hardware_id,
                              "options": vars(options), "confirmed_by_user": not args.yes}  # fmt: skip
    device = create_device(settings.device)
    try:
        device.open()
    except HalError as error:
        print(f"rl-hil check-board: {error}", file=sys.stderr)
        return 2
    code = 1
    try:
        record["serial_number"] = getattr(device, "serial_number", "")
        print(f"opened {settings.hardware_id} {record['serial_number']}".rstrip())
        print("The zero is where the rig is now: the arm's position is θ = 0; the pendulum must hang at rest.")
        print(f"Turn the arm, then the pendulum, by hand ({options.hand_s:g} s; Enter to go on):")
        last_print = [0.0]
        tty = sys.stdout.isatty()

        def show(sample: Any) -> None:
            now = time.monotonic()
            if now - last_print[0] < (0.1 if tty else 1.0):
                return
            last_print[0] = now
            line = (f"  arm {sample.arm_counts:+6d} counts {math.degrees(sample.arm_angle_rad):+8.1f} deg   "
                    f"pendulum {sample.pendulum_counts:+6d} counts {math.degrees(sample.pendulum_angle_rad):+8.1f} deg")  # fmt: skip
            print(line, end="\r" if tty else "\n", flush=True)

        ranges = watch_encoders(device, options.hand_s, show, _enter_pressed if tty else lambda: False)
        print()
        record["encoders"] = vars(ranges)
        print(f"seen: arm {ranges.arm_deg[0]:+.1f}..{ranges.arm_deg[1]:+.1f} deg, "
              f"pendulum {ranges.pendulum_deg[0]:+.1f}..{ranges.pendulum_deg[1]:+.1f} deg (180 hanging)")  # fmt: skip
        if not _ask("Did θ grow as the arm turned counter-clockwise (seen from above)?", args.yes):
            print("Set plant_node.arm_encoder_sign to -1 (or back to 1) in the config and run the check again.")
            record["stopped"] = "arm encoder sign not confirmed"
            return 1
        if not _ask("Did α grow as the pendulum turned the way the arm did, and read 0 deg upright?", args.yes):
            print("Set plant_node.pendulum_encoder_sign to -1 (or back to 1) and run the check again.")
            record["stopped"] = "pendulum encoder sign not confirmed"
            return 1
        question = (f"Apply ±{options.pulse_v:g} V pulses of {options.pulse_s:g} s with every cutoff armed "
                    f"(arm limit ±{options.arm_limit_deg:g} deg)? Keep hands clear.")  # fmt: skip
        if not _ask(question, args.yes):
            record["stopped"] = "voltage test declined"
            return 1
        result = pulse_test(device, options, settings.control_rate_hz)
        record["pulses"] = result.as_dict()
        for pulse in result.pulses:
            print(
                f"  {pulse.volts:+.1f} V: arm {pulse.arm_change_deg:+.1f} deg, mean current {pulse.mean_current_a * 1e3:+.1f} mA"
            )
        if not result.passed:
            print(f"surprise: {result.stopped}; stopped at 0 V, amplifier off")
            if (
                result.pulses
                and not result.pulses[-1].moved_its_way
                and result.pulses[-1].arm_change_deg * result.pulses[-1].volts < 0
            ):
                print(
                    "The arm turned against the voltage: with the encoder sign confirmed, set plant_node.motor_voltage_sign to -1."
                )
            return 1
        print("check passed: signs, zero and current are as rl_hil assumes.")
        print("Next: log a short run and identify the rig's own profile:\n"
              f"  rl-hil bringup --config {args.config} --duration 20 --out out/bringup\n"
              "  rl-hil identify out/bringup/run-*/bag --policy models/ppo_qube/policy.npz --out out/identify")  # fmt: skip
        code = 0
        return code
    except HalError as error:
        print(f"surprise: the board faulted: {error}; stopped at 0 V")
        record["stopped"] = f"the board faulted: {error}"
        return 1
    finally:
        device.close()
        record["exit"] = code
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "check_board.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
        print(f"record: {args.out / 'check_board.json'}")
