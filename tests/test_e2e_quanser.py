"""End to end on a Quanser board: the plant node on ``backend: quanser`` drives the virtual QUBE-Servo 2
USB behind the HIL SDK double (``tests/doubles``), every part its own process, as in
``tests/test_e2e_cutoffs.py`` (whose run fixture and board record these tests share; the kills of the
policy and plant nodes run there for both boards). Here: a raised fault input of the board, and
``rl-hil bringup`` swinging up and holding on it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")

from test_e2e_cutoffs import PERIOD_S, RELAXED, TOLERANT, assert_zero_within, start_run  # noqa: E402, F401

from rl_hil_nodes.bringup import RunFailed  # noqa: E402
from rl_hil_nodes.run_description import BOARD_PRIORITY  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


FAULT_INPUT_S = 2 * PERIOD_S + 0.020
"""A fault input of the Quanser board raised: the next sample carries it (one period at most), the
plant node's read raises, and it writes 0 V with the amplifier off at once. Two periods, plus 20 ms."""


@pytest.mark.parametrize("fault_input", ["amplifier_fault"])  # each input's flag: tests/test_quanser_backend.py
def test_a_raised_fault_input_of_the_quanser_board_is_zero_volts_and_a_fault_within_two_periods(start_run, fault_input):  # noqa: F811 - the fixture imported above
    run = start_run({"amplifier_fault": 179, "stall_error": 180}[fault_input], board="quanser",
                    **TOLERANT, policy_node=RELAXED)  # fmt: skip
    run.watch(0.5)
    run.rig.set_input(fault_input, True)
    with pytest.raises(RunFailed, match="plant_node"):
        run.bringup.supervise(5.0)  # the plant node's fault (diagnostics ERROR) ends the run
    assert (
        run.bringup.plant_fault is not None
        and ("stall" if "stall" in fault_input else fault_input) in run.bringup.plant_fault
    )
    record = run.stop()
    raised = [t for t, event in json.loads((run.bringup.run_dir / "device.json").read_text())["hil"]["watchdog"]
              if event == f"input {fault_input} raised"]  # fmt: skip
    assert record.nonzero(0.0, raised[0]), "no voltage was applied before the fault"
    assert_zero_within(record, raised[0], FAULT_INPUT_S, f"{fault_input} input raised")
    reported = record.device_time(run.plant_error_at) - raised[0]
    print(f"{fault_input} input raised: the plant node's fault on diagnostics {reported * 1e3:.1f} ms after")
    assert reported <= FAULT_INPUT_S, f"the fault reached diagnostics {reported * 1e3:.1f} ms after the input"


def test_rl_hil_bringup_swings_up_and_holds_on_a_quanser_board(tmp_path, quanser_board):
    """``rl-hil bringup`` with ``plant_node: {backend: quanser}`` (config/bringup_quanser.yaml) on the
    SDK double: swung up and held to the end, no cutoff, the bag complete (``--expect-upright``)."""
    rig = quanser_board(stats_json=tmp_path / "board.json", realtime_priority=BOARD_PRIORITY)
    config = yaml.safe_load((ROOT / "config/bringup_quanser.yaml").read_text())
    (tmp_path / "bringup.yaml").write_text(yaml.safe_dump({**config, "output_dir": str(tmp_path / "runs")}))
    argv = [sys.executable, "-m", "rl_hil.cli", "bringup", "--config", str(tmp_path / "bringup.yaml"),
            "--duration", "8", "--domain-id", "181", "--expect-upright"]  # fmt: skip
    # A session of its own: on a timeout the bringup and every process it started are killed.
    bringup = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = bringup.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(bringup.pid, signal.SIGKILL)
        stdout, stderr = bringup.communicate()
    done = subprocess.CompletedProcess(argv, bringup.returncode, stdout, stderr)
    board = rig.stop()
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads(next((tmp_path / "runs").glob("run-*/bringup.json")).read_text())
    assert summary["metrics"]["time_to_upright_s"] < 5.0 and summary["metrics"]["held_to_end"]
    assert summary["config"]["plant_node"]["backend"] == "quanser" and "virtual_qube" not in summary["exit_codes"]
    hil = board["hil"]
    assert 0 < hil["max_abs_voltage_written_v"] <= 12.0  # the project's limit, never the amplifier's 15 V
    assert not board["amplifier_on"] and hil["state"]["analog_out_v"] == 0.0  # 0 V, amplifier off at the end
    assert [event for _, event in hil["watchdog"]][0] == "started 0.05 s"  # the board's own 50 ms watchdog
    assert "expired" not in [event for _, event in hil["watchdog"]]
    print(f"\nquanser bringup: upright at {summary['metrics']['time_to_upright_s']:.2f} s, "
          f"max |theta| {summary['metrics']['max_abs_theta_deg']:.0f} deg")  # fmt: skip
