"""``rl-hil check-board`` on the virtual QUBE-Servo 2 USB behind the HIL SDK double: the encoders, then
±1 V pulses with every cutoff armed; a rig wired the other way is stopped at 0 V after its first
pulse; without the SDK, or with a config that names no real board, one line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import yaml

from rl_hil.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config/bringup_quanser.yaml"


def config_with(tmp_path: Path, **plant_node) -> Path:
    config = yaml.safe_load(SHIPPED.read_text())
    config["plant_node"] = {**config["plant_node"], **plant_node}
    path = tmp_path / "bringup.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_the_check_passes_on_a_rig_wired_as_rl_hil_assumes(tmp_path, quanser_board, capsys):
    board = quanser_board()
    code = main(["check-board", str(SHIPPED), "--hand-s", "0.5", "--yes", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    record = json.loads((tmp_path / "check_board.json").read_text())
    pulses = record["pulses"]
    assert pulses["passed"] and [p["volts"] for p in pulses["pulses"]] == [1.0, -1.0]
    assert all(
        p["arm_change_deg"] * p["volts"] >= 2.0 and p["mean_current_a"] * p["volts"] > 0 for p in pulses["pulses"]
    )
    assert pulses["max_abs_arm_deg"] < 90.0 and record["confirmed_by_user"] is False  # --yes: no one confirmed
    assert record["encoders"]["samples"] > 10 and record["serial_number"] == "DOUBLE-0001"
    state = board.state()
    assert state["max_abs_voltage_written_v"] == 1.0  # only the pulses' 1 V ever reached the board
    assert state["analog_out_v"] == 0.0 and not state["amplifier_on"] and not state["session_open"]
    assert "rl-hil identify" in out  # the next step


def test_a_rig_that_turns_against_the_voltage_is_stopped_at_zero_after_one_pulse(tmp_path, quanser_board, capsys):
    board = quanser_board()
    # The motor wired the other way round (as the backend's flipped sign makes the double behave).
    code = main(["check-board", str(config_with(tmp_path, motor_voltage_sign=-1)), "--hand-s", "0.2", "--yes",
                 "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 1 and "turned the arm" in out and "motor_voltage_sign" in out
    record = json.loads((tmp_path / "check_board.json").read_text())
    assert len(record["pulses"]["pulses"]) == 1 and not record["pulses"]["passed"]
    assert record["pulses"]["pulses"][0]["arm_change_deg"] < 0  # it turned the wrong way, and that was the end
    state = board.state()
    assert state["analog_out_v"] == 0.0 and not state["amplifier_on"] and state["max_abs_voltage_written_v"] == 1.0


def test_a_config_without_a_real_board_is_refused(tmp_path, capsys):
    path = tmp_path / "bringup.yaml"
    path.write_text(yaml.safe_dump({"plant_node": {"backend": "sim"}}))
    assert main(["check-board", str(path), "--yes"]) == 2
    assert "check-board is for a real board" in capsys.readouterr().err


def test_without_the_sdk_check_board_says_so_in_one_line(tmp_path):
    # A fresh process without the double on its path: Quanser's SDK is not installed here.
    done = subprocess.run([sys.executable, "-m", "rl_hil.cli", "check-board", str(SHIPPED), "--yes", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Quanser's HIL SDK" in lines[0] and "quanser.hardware" in lines[0]
