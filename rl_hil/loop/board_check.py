"""The first-run check of a board (``rl-hil check-board``): are its signs, zero and current what rl_hil
assumes, before any policy drives it?

Two steps on an open :class:`~rl_hil.hal.device.Device`:

1. :func:`watch_encoders` — the amplifier off, the encoders are read while the user turns the arm
   and the pendulum by hand; each sample goes to a callback (the command prints counts and degrees)
   and the ranges seen are returned. The user confirms: θ grows as the arm turns counter-clockwise
   seen from above; α reads 180° hanging (the zero taken at open) and 0° upright.
2. :func:`pulse_test` — only after that confirmation: short, small voltage pulses (+V, rest, −V,
   rest; default ±1 V for 0.3 s) with every policy cutoff armed (:class:`~rl_hil.safety.cutoffs.SafetyMonitor`,
   the arm limit at ±90°) and the HAL's own checks. Each pulse must turn the arm its way (at least
   ``min_motion_deg``) and the measured current must follow the voltage's sign. Any surprise — the
   arm turning the wrong way, not turning, the current not following, a cutoff, a fault of the
   board — ends the test at once at 0 V with the amplifier off; nothing more is applied.

Pure of I/O besides the device: the command does the printing, the prompts and the file.
Angles in degrees in the results, θ counter-clockwise positive seen from above, α = 0 upright.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from rl_hil.config.parameters import check_range, parameter
from rl_hil.hal.errors import HalError
from rl_hil.hal.sample import DeviceSample
from rl_hil.safety.cutoffs import SafetyLimits, SafetyMonitor


@dataclass(frozen=True)
class BoardCheckOptions:
    """How ``rl-hil check-board`` tests a board."""

    hand_s: float = parameter(
        20.0, "how long the encoders are shown while the rig is turned by hand", unit="s", low=0.0, high=600.0
    )
    pulse_v: float = parameter(1.0, "the test pulses' voltage (+ then −)", unit="V", low=0.2, high=3.0)
    pulse_s: float = parameter(0.3, "length of each pulse, and of the rest after it", unit="s", low=0.05, high=2.0)
    arm_limit_deg: float = parameter(
        90.0, "|θ| beyond this during the pulses cuts off", unit="deg", low=10.0, high=150.0
    )
    min_motion_deg: float = parameter(
        2.0, "a pulse must turn the arm at least this much, its way", unit="deg", low=0.1, high=45.0
    )
    min_current_a: float = parameter(
        0.002, "the mean current of a pulse must have its sign and at least this size", unit="A", low=0.0, high=1.0
    )

    def __post_init__(self) -> None:
        check_range(self)


@dataclass
class EncoderRanges:
    """What the encoders showed while the rig was turned by hand."""

    samples: int = 0
    arm_counts: tuple[int, int] = (0, 0)
    pendulum_counts: tuple[int, int] = (0, 0)
    arm_deg: tuple[float, float] = (0.0, 0.0)
    pendulum_deg: tuple[float, float] = (0.0, 0.0)
    """α seen [deg], 180 hanging."""


@dataclass
class PulseResult:
    volts: float
    arm_change_deg: float
    mean_current_a: float
    moved_its_way: bool
    current_follows: bool


@dataclass
class PulseTest:
    """The pulses' outcome: ``passed``, or the surprise that stopped it (``stopped``)."""

    pulses: list[PulseResult] = field(default_factory=list)
    stopped: str = ""
    """Why the test ended early at 0 V (empty: it ran to the end)."""
    max_abs_arm_deg: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.stopped and len(self.pulses) == 2

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "passed": self.passed}


def watch_encoders(
    device: Any, seconds: float, show: Callable[[DeviceSample], None], done: Callable[[], bool] = lambda: False
) -> EncoderRanges:
    """Read for ``seconds`` (or until ``done()``), the amplifier off; ``show`` each sample."""
    device.disable()
    ranges = EncoderRanges()
    end = time.monotonic() + seconds
    samples: list[DeviceSample] = []
    while time.monotonic() < end and not done():
        sample = device.read()
        device.disable()  # keep the board fed at 0 V, amplifier off
        show(sample)
        samples.append(sample)
    if samples:

        def span(values: list[float]) -> tuple[Any, Any]:
            return min(values), max(values)

        ranges.samples = len(samples)
        ranges.arm_counts = span([s.arm_counts for s in samples])
        ranges.pendulum_counts = span([s.pendulum_counts for s in samples])
        ranges.arm_deg = span([math.degrees(s.arm_angle_rad) for s in samples])
        ranges.pendulum_deg = span([math.degrees(s.pendulum_angle_rad) for s in samples])
    return ranges


def pulse_test(device: Any, options: BoardCheckOptions, rate_hz: float) -> PulseTest:
    """+V, rest, −V, rest (``pulse_s`` each) with every cutoff armed; 0 V, amplifier off at the end
    and at the first surprise. The device must be open; it is enabled here."""
    result = PulseTest()
    limits = SafetyLimits(
        arm_limit_deg=options.arm_limit_deg, voltage_band_v=options.pulse_v + 0.01, saturation_v=options.pulse_v
    )
    monitor = SafetyMonitor(limits)
    steps = max(1, round(options.pulse_s * rate_hz))
    try:
        device.enable()
        monitor.start(time.monotonic())
        if _rest(device, monitor, 1, result, rate_hz) is None:
            return result
        theta0 = device.last_sample.arm_angle_rad
        for volts in (options.pulse_v, -options.pulse_v):
            pulse = _pulse(device, monitor, volts, steps, theta0, options, result)
            if pulse is None:
                return result
            result.pulses.append(pulse)
            if not pulse.moved_its_way:
                result.stopped = (
                    f"{volts:+.1f} V turned the arm {pulse.arm_change_deg:+.1f} deg (expected at least "
                    f"{math.copysign(options.min_motion_deg, volts):+.1f} deg)"
                )
                return result
            if not pulse.current_follows:
                result.stopped = (
                    f"{volts:+.1f} V drew a mean current of {pulse.mean_current_a * 1e3:+.1f} mA (expected its sign, "
                    f"at least {options.min_current_a * 1e3:.1f} mA)"
                )
                return result
            if _rest(device, monitor, steps, result, rate_hz) is None:
                return result
            theta0 = device.last_sample.arm_angle_rad
        return result
    except HalError as error:
        result.stopped = f"the board faulted: {error}"
        return result
    finally:
        try:
            device.disable()
        except HalError:
            pass  # the device's close and the board's watchdog still take it to 0 V


def _step(device: Any, monitor: SafetyMonitor, volts: float, result: PulseTest) -> DeviceSample | None:
    """One sample, one decided command; None (and ``result.stopped``) on a cutoff."""
    sample = device.read()
    result.max_abs_arm_deg = max(result.max_abs_arm_deg, abs(math.degrees(sample.arm_angle_rad)))
    monitor.begin_sample(round(sample.device_time_s * 1e9), time.monotonic())
    monitor.check_state(*sample.state)
    decision = monitor.finish_sample(volts / monitor.limits.saturation_v, volts, time.monotonic())
    device.write_voltage(decision.command_v)
    if decision.cutoff is not None:
        device.write_voltage(0.0)
        result.stopped = f"cutoff {decision.cutoff} {monitor.latch_detail}".strip()
        return None
    return sample


def _pulse(
    device: Any,
    monitor: SafetyMonitor,
    volts: float,
    steps: int,
    theta0: float,
    options: BoardCheckOptions,
    result: PulseTest,
) -> PulseResult | None:
    currents = []
    change = 0.0
    for _ in range(steps):
        sample = _step(device, monitor, volts, result)
        if sample is None:
            return None
        currents.append(sample.motor_current_a)
        change = math.degrees(sample.arm_angle_rad - theta0)
        if change * volts < -options.min_motion_deg:  # the wrong way, already: stop now
            break
    mean = sum(currents[1:]) / max(1, len(currents) - 1)  # the first sample predates the pulse
    return PulseResult(
        volts=volts,
        arm_change_deg=change,
        mean_current_a=mean,
        moved_its_way=change * math.copysign(1.0, volts) >= options.min_motion_deg,
        current_follows=mean * math.copysign(1.0, volts) >= options.min_current_a,
    )


SETTLED_RAD_S = 0.3
"""|θ̇| below which the arm counts as at rest between pulses (0.3 rad/s: the velocity's quantization
at 100 Hz), for ``SETTLED_SAMPLES`` samples in a row."""
SETTLED_SAMPLES = 5
SETTLE_MAX_S = 3.0


def _rest(device: Any, monitor: SafetyMonitor, steps: int, result: PulseTest, rate_hz: float) -> bool | None:
    """0 V for ``steps`` samples, then until the arm is at rest (so that the next pulse starts from
    rest and its motion is its own, not the last one's coasting); None if it does not come to rest."""
    still = 0
    for i in range(steps + round(SETTLE_MAX_S * rate_hz)):
        sample = _step(device, monitor, 0.0, result)
        if sample is None:
            return None
        still = still + 1 if abs(sample.arm_velocity_rad_s) < SETTLED_RAD_S else 0
        if i >= steps and still >= SETTLED_SAMPLES:
            return True
    device.write_voltage(0.0)
    result.stopped = f"the arm did not come to rest at 0 V within {SETTLE_MAX_S:g} s"
    return None
