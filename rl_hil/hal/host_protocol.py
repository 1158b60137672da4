"""Host side of the wire protocol: commands out with a rolling counter, samples in, checked.

Pure (no bus, no clock of its own): the backends pass frames and times in. One implementation for
every backend, so the in-process simulation and a CAN adapter reject and count the same things.

A sample is the pair STATE_ENCODERS + STATE_STATUS carrying the same sequence number. A frame that
fails its checksum, has the wrong length or an unknown id is counted in ``rejected`` and dropped; a
pair whose sequence is repeated or older than the last accepted one (a duplicated or reordered
frame) is counted in ``stale`` and dropped; a jump forward is accepted and the skipped samples are
counted in ``lost``. Nothing that fails a check ever reaches the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rl_hil.hal import protocol
from rl_hil.hal.errors import ProtocolError
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil.hal.velocity import WindowedVelocity


@dataclass
class LinkCounters:
    """What the host side saw of the wire (monotonic counts since open)."""

    commands_sent: int = 0
    frames_received: int = 0
    samples: int = 0
    rejected: int = 0
    """Frames dropped as malformed: checksum, length, id, reserved bits."""
    stale: int = 0
    """Samples dropped as repeated or older than the last accepted (reordered)."""
    lost: int = 0
    """Samples that never arrived (gaps in the sequence)."""
    unpaired: int = 0
    """Half samples dropped because their partner frame never came."""
    late: int = 0
    """Samples refused by ``read`` as older than ``max_sample_age_s``."""
    timeouts: int = 0
    """``read`` calls that ended without a valid sample."""
    heartbeats: int = 0
    device_overruns: int = 0
    """Latest overrun count the device reported in its heartbeat (saturating at 255)."""
    device_rejected: int = 0
    """Latest count of commands the device rejected, from its heartbeat (saturating at 255)."""
    last_error: str = ""

    def as_dict(self) -> dict[str, int | str]:
        return dict(self.__dict__)


class CommandSequencer:
    """Builds COMMAND frames with a rolling 8-bit counter (so the device can spot repeats)."""

    def __init__(self) -> None:
        self.counter = 0

    def frame(self, voltage_v: float, amplifier_enable: bool) -> tuple[int, bytes]:
        self.counter = (self.counter + 1) & 0xFF
        return protocol.encode(protocol.Command(voltage_v, amplifier_enable, self.counter))


@dataclass
class _Unwrapper:
    """Unwraps a rolling counter of ``modulus`` into a monotonic integer."""

    modulus: int
    value: int | None = None

    def unwrap(self, raw: int) -> int:
        if self.value is None:
            self.value = raw
        else:
            self.value += (raw - self.value) % self.modulus
        return self.value


@dataclass
class SampleAssembler:
    """Turns received frames into checked :class:`DeviceSample` s."""

    counts_per_rev: int = protocol.COUNTS_PER_REV
    velocity_window_s: float = 0.01
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self) -> None:
        self._rad_per_count = 2.0 * math.pi / self.counts_per_rev
        self._arm_velocity = WindowedVelocity(self.counts_per_rev, self.velocity_window_s)
        self._pendulum_velocity = WindowedVelocity(self.counts_per_rev, self.velocity_window_s)
        self._sequence = protocol.CounterCheck()
        self._clock = _Unwrapper(protocol.TIMESTAMP_WRAP_US)
        self._sample_number = _Unwrapper(256)
        self._clock_offset = math.inf
        self._encoders: protocol.EncoderState | None = None
        self._status: protocol.StatusState | None = None

    def reset(self) -> None:
        counters = self.counters
        self.__post_init__()
        self.counters = counters

    def feed(self, arbitration_id: int, data: bytes, host_time_s: float) -> DeviceSample | None:
        """Process one received frame; returns a sample when this frame completes one."""
        c = self.counters
        c.frames_received += 1
        try:
            message = protocol.decode(arbitration_id, bytes(data))
        except ProtocolError as error:
            c.rejected += 1
            c.last_error = str(error)
            return None
        if isinstance(message, protocol.Heartbeat):
            c.heartbeats += 1
            c.device_overruns = message.overruns
            c.device_rejected = message.rx_rejected
            return None
        if isinstance(message, protocol.Command):
            c.rejected += 1  # our own command echoed back, or a second host on the bus
            c.last_error = "unexpected COMMAND frame from the device side"
            return None
        if isinstance(message, protocol.EncoderState):
            encoders, status = message, self._status
        else:
            encoders, status = self._encoders, message
        if encoders is not None and status is not None and encoders.sequence == status.sequence:
            # A stored half of another sample (its partner was lost) is dropped with the pair.
            c.unpaired += (self._encoders is not None and self._encoders is not encoders) + (
                self._status is not None and self._status is not status
            )
            self._encoders = self._status = None
        else:
            # Half a sample: keep it until its partner arrives; a half that is replaced was unpaired.
            if isinstance(message, protocol.EncoderState):
                c.unpaired += self._encoders is not None
                self._encoders = message
            else:
                c.unpaired += self._status is not None
                self._status = message
            return None
        missing_before = self._sequence.missing
        verdict = self._sequence.check(encoders.sequence)
        if verdict in (protocol.Verdict.REPEATED, protocol.Verdict.STALE):
            c.stale += 1
            return None
        c.lost += self._sequence.missing - missing_before
        c.samples += 1
        time_s = self._clock.unwrap(status.timestamp_us) * 1e-6
        self._clock_offset = min(self._clock_offset, host_time_s - time_s)
        rad = self._rad_per_count
        return DeviceSample(
            sequence=self._sample_number.unwrap(encoders.sequence),
            device_time_s=time_s,
            host_time_s=host_time_s,
            arm_counts=encoders.arm_counts,
            pendulum_counts=encoders.pendulum_counts,
            arm_angle_rad=encoders.arm_counts * rad,
            pendulum_angle_rad=math.pi + encoders.pendulum_counts * rad,
            arm_velocity_rad_s=self._arm_velocity.update(time_s, encoders.arm_counts),
            pendulum_velocity_rad_s=self._pendulum_velocity.update(time_s, encoders.pendulum_counts),
            motor_current_a=status.current_a,
            age_s=host_time_s - time_s - self._clock_offset,
            flags=StatusFlags(status.amplifier_on, status.amplifier_fault, status.watchdog_tripped, status.stall),
            last_command_counter=status.last_command_counter,
        )
