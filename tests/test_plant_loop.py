"""The plant's device loop without ROS (rl_hil.loop.plant_loop): a publish that blocks delays only the
publisher thread, so the board keeps being written and its watchdog stays fed; commands reach the
device; a failing publish is a fault that ends at 0 V. Boards: the in-process sim (simulated clock,
the loop paces itself) and the virtual QUBE on python-can's virtual bus in real time (its watchdog
counts wall-clock time, as a real board's does)."""

from __future__ import annotations

import threading
import time
import uuid

import pytest
from conftest import wait_for

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.hal.device import CanConfig, DeviceConfig, create_device
from rl_hil.loop.plant_loop import LatestMailbox, PlantLoop
from rl_hil.safety.command_gate import CommandGate, CommandGateConfig
from rl_hil_sim_bridge.links import PythonCanLink
from rl_hil_sim_bridge.runner import RealTimeRunner

BLOCK_S = 0.2
"""How long the blocking publish blocks: four times the board's 50 ms watchdog."""


class BlockingOnce:
    """A publish_sample that blocks ``BLOCK_S`` on its ``block_at``-th call, and records the loop's
    writes when the block began and ended."""

    def __init__(self, block_at: int = 20) -> None:
        self.block_at = block_at
        self.calls = 0
        self.loop: PlantLoop | None = None
        self.writes_at_block: tuple[int, int] | None = None
        self.blocked = threading.Event()

    def writes(self) -> int:
        return self.loop.zeros_written + self.loop.commands_written

    def __call__(self, sample) -> None:
        self.calls += 1
        if self.calls == self.block_at:
            self.blocked.set()
            before = self.writes()
            time.sleep(BLOCK_S)  # as a Fast DDS publish blocked by a joining participant (GIL released)
            self.writes_at_block = (before, self.writes())


class Faults:
    def __init__(self) -> None:
        self.seen: list[tuple[BaseException, str]] = []

    def __call__(self, error: BaseException, where: str) -> None:
        self.seen.append((error, where))


def make_loop(device, publish, faults, rate_hz: float, simulated_clock: bool, **gate) -> PlantLoop:
    gate_config = CommandGateConfig(require_arm=False, **gate)
    loop = PlantLoop(device, CommandGate(gate_config), 1.0 / rate_hz, publish, faults, simulated_clock=simulated_clock)
    if isinstance(publish, BlockingOnce):
        publish.loop = loop
    return loop


@pytest.fixture
def sim_device():
    rate = 100.0
    device = create_device(DeviceConfig(backend="sim", sim={"step_s": 1.0 / rate, "state_rate_hz": rate}))
    device.open()
    device.enable()
    yield device, rate
    device.close()


def test_a_publish_that_blocks_200_ms_does_not_stop_the_device_being_written(sim_device):
    device, rate = sim_device
    publish, faults = BlockingOnce(), Faults()
    loop = make_loop(device, publish, faults, rate, simulated_clock=True)  # no commands: the gate's 0 V each sample
    loop.start()
    try:
        wait_for(lambda: publish.writes_at_block is not None, 10.0, "the blocking publish to return")
        wait_for(lambda: publish.calls > publish.block_at + 5, 5.0, "publishing to go on after the block")
    finally:
        assert loop.stop(timeout_s=2.0)
    before, after = publish.writes_at_block
    expected = BLOCK_S * rate
    print(f"\n{after - before} writes during a {BLOCK_S * 1e3:.0f} ms publish ({expected:.0f} periods); "
          f"{loop.samples_overwritten} samples overwritten")  # fmt: skip
    assert after - before >= 0.5 * expected  # the machine has slow phases; none writes nothing
    assert loop.samples_overwritten >= 1  # the samples read meanwhile replaced each other
    board = device.device
    assert not faults.seen and board.counters.watchdog_trips == 0 and board.amplifier_on


def test_commands_are_written_to_the_device_and_a_failed_publish_ends_at_zero_volts(sim_device):
    device, rate = sim_device
    board = device.device
    faults = Faults()
    stamps: list[int] = []

    def publish(sample) -> None:
        stamps.append(round(sample.device_time_s * 1e9))
        if len(stamps) == 30:
            raise RuntimeError("rcl refused the publish")

    loop = make_loop(device, publish, faults, rate, simulated_clock=True, command_max_age_s=0.05)
    loop.start()
    try:
        wait_for(lambda: len(stamps) >= 5, 5.0, "samples")
        loop.command(stamps[-1], 1.5)
        wait_for(lambda: board.applied_voltage_v == pytest.approx(1.5), 5.0, "the board to apply 1.5 V")
        assert loop.commands_written >= 1
        wait_for(lambda: faults.seen, 5.0, "the failed publish to be a fault")
    finally:
        loop.stop(timeout_s=2.0)
    (error, where), = faults.seen
    assert where == "joint_states publish" and "refused" in str(error)
    assert not board.amplifier_on and board.applied_voltage_v == 0.0 and not loop.running


def test_the_mailbox_keeps_the_newest_and_counts_what_it_replaced():
    box = LatestMailbox()
    assert box.take(0.001) is None
    for item in (1, 2, 3):
        box.put(item)
    assert box.take(0.001) == 3 and box.overwritten == 2
    assert box.take(0.001) is None


@pytest.mark.realtime  # the board on the wall clock in this process: make test-realtime
def test_the_real_time_board_watchdog_stays_fed_through_a_blocked_publish(stall_monitor):
    """Over python-can's virtual bus the board runs on the wall clock: a device thread that published
    itself would leave it 200 ms without a command, four times its watchdog."""
    rate = 250.0
    channel = f"loop-{uuid.uuid4().hex}"
    model = VirtualQube({"state_rate_hz": rate})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(30.0)
    device = create_device(DeviceConfig(backend="can", can=CanConfig(interface="virtual", channel=channel)))
    try:
        device.open()
        device.read(timeout=5.0)
        device.enable()
        publish, faults = BlockingOnce(block_at=50), Faults()
        loop = make_loop(device, publish, faults, rate, simulated_clock=False)
        loop.start()
        try:
            wait_for(lambda: publish.writes_at_block is not None, 10.0, "the blocking publish to return")
            time.sleep(0.1)
        finally:
            assert loop.stop(timeout_s=2.0)
        before, after = publish.writes_at_block
        print(f"\n{after - before} writes during a {BLOCK_S * 1e3:.0f} ms publish at {rate:g} Hz; "
              f"watchdog trips {model.counters.watchdog_trips}")  # fmt: skip
        assert not faults.seen
        assert model.counters.watchdog_trips == 0 and model.amplifier_on
        assert after - before >= 0.5 * BLOCK_S * rate
    finally:
        device.close()
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()
