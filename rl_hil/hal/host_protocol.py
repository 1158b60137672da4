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

from rl_hil.hal.errors import ProtocolError
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil.hal.velocity import WindowedVelocity
from rl_hil.wire import protocol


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
    """Samples refused by ``read`` as older than ``max_sample_age_s``, by transport age or because
    they reflect no command sent within that time."""
    commands_unacknowledged: int = 0
    """Commands the board never echoed in a returned sample: lost on the way, or replaced by a
    newer one before the board took a sample (both show as a gap in the echoed counter)."""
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


MAX_CLOCK_SKEW = 500e-6
"""Largest rate difference between the board's clock and the host's that ``age_s`` absorbs
(crystals are within ±100 ppm): without it a slow board clock would make every sample look
later and later until reads fail."""


@dataclass
class SampleAssembler:
    """Turns received frames into checked :class:`DeviceSample` s.

    Order comes from the 24-bit device time stamp (16.8 s of range), not the 8-bit sequence, so a
    gap of any length below that is told apart from a reordered frame. The 8-bit sequence pairs
    the two frames of a sample and counts the samples lost in a gap.
    """

    counts_per_rev: int = protocol.COUNTS_PER_REV
    velocity_window_s: float = 0.01
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self) -> None:
        self._arm_velocity = WindowedVelocity(self.counts_per_rev, self.velocity_window_s)
        self._pendulum_velocity = WindowedVelocity(self.counts_per_rev, self.velocity_window_s)
        self._last_stamp_us: int | None = None
        self._time_us = 0
        self._last_sequence = 0
        self._sample_number = 0
        self._period_s = math.inf
        self._clock_offset = math.inf
        self._last_host_s = 0.0
        self._encoders: protocol.EncoderState | None = None
        self._status: protocol.StatusState | None = None

    def reset(self) -> None:
        counters = self.counters
        self.__post_init__()
        self.counters = counters

    def rebase_clock(self) -> None:
        """The board's time was renumbered against the host's (a backend that restarted its board's
        sampling and shortened a long idle gap): the next sample sets the clocks' offset anew."""
        self._clock_offset = math.inf

    def _order(self, status: protocol.StatusState, sequence: int) -> bool:
        """Place the sample in time; False (counted stale) if it is not newer than the last."""
        c = self.counters
        stamp = status.timestamp_us
        if self._last_stamp_us is None:
            self._last_stamp_us, self._time_us, self._last_sequence = stamp, stamp, sequence
            self._sample_number = sequence
            return True
        step_us = (stamp - self._last_stamp_us) % protocol.TIMESTAMP_WRAP_US
        if step_us == 0 or step_us >= protocol.TIMESTAMP_WRAP_US // 2:
            c.stale += 1  # repeated, or older than the last accepted: a duplicated or late frame
            return False
        steps = (sequence - self._last_sequence) % 256
        dt = step_us * 1e-6
        if steps == 1:
            self._period_s = min(self._period_s, dt)
        elif math.isfinite(self._period_s):
            # The 8-bit sequence wraps every 256 samples; the time stamp says how many wraps.
            steps += 256 * max(0, round((dt / self._period_s - steps) / 256))
        c.lost += max(0, steps - 1)
        self._sample_number += max(1, steps)
        self._last_stamp_us, self._last_sequence = stamp, sequence
        self._time_us += step_us
        return True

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
        if not self._order(status, encoders.sequence):
            return None
        c.samples += 1
        time_s = self._time_us * 1e-6
        drift = MAX_CLOCK_SKEW * max(0.0, host_time_s - self._last_host_s) if math.isfinite(self._clock_offset) else 0.0
        self._clock_offset = min(self._clock_offset + drift, host_time_s - time_s)
        self._last_host_s = host_time_s
        arm_angle, pendulum_angle = protocol.encoder_angles(
            encoders.arm_counts, encoders.pendulum_counts, self.counts_per_rev
        )
        arm_rate, arm_valid = self._arm_velocity.update(time_s, encoders.arm_counts)
        pendulum_rate, pendulum_valid = self._pendulum_velocity.update(time_s, encoders.pendulum_counts)
        return DeviceSample(
            sequence=self._sample_number,
            device_time_s=time_s,
            host_time_s=host_time_s,
            arm_counts=encoders.arm_counts,
            pendulum_counts=encoders.pendulum_counts,
            arm_angle_rad=float(arm_angle),
            pendulum_angle_rad=float(pendulum_angle),
            arm_velocity_rad_s=arm_rate,
            pendulum_velocity_rad_s=pendulum_rate,
            velocity_valid=arm_valid and pendulum_valid,
            motor_current_a=status.current_a,
            age_s=host_time_s - time_s - self._clock_offset,
            flags=StatusFlags(status.amplifier_on, status.amplifier_fault, status.watchdog_tripped, status.stall),
            last_command_counter=status.last_command_counter,
        )
