"""What a HAL ``read()`` returns: one device sample with units, clocks and status.

Angles follow :mod:`rl_hil.plants.qube`: θ positive counter-clockwise seen from above, α = 0
upright. The encoders count from their power-up position, the arm at θ = 0 and the pendulum hanging,
so the HAL maps pendulum counts c to α = π + 2π c / N (N = 2048 counts/rev); hanging reads α = π.
For the DC-motor speed loop (inertia disc), the arm encoder is the motor shaft and the pendulum
counts stay 0.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class StatusFlags:
    """Status bits the board reports with every sample."""

    amplifier_on: bool = False
    amplifier_fault: bool = False
    watchdog_tripped: bool = False
    """No valid command for the watchdog timeout: the board turned the amplifier off itself."""
    stall: bool = False
    """Voltage applied but the arm encoder did not move: stalled motor or stuck encoder."""

    def faults(self) -> tuple[str, ...]:
        """Names of the fault bits that are set (empty when healthy)."""
        names = ("amplifier_fault", "watchdog_tripped", "stall")
        return tuple(name for name in names if getattr(self, name))


@dataclass(frozen=True, slots=True)
class DeviceSample:
    """One sample of the board, decoded and checked.

    ``sequence`` and ``device_time_s`` are unwrapped on the host (the wire carries 8-bit and 24-bit
    rolling values), so they increase monotonically over a session.
    """

    sequence: int
    """The board's 8-bit sample sequence unwrapped on the host (gaps included, monotonic)."""
    device_time_s: float
    """Device clock when the sample was taken [s] (unwrapped, starts near 0 at device start)."""
    host_time_s: float
    """``time.monotonic()`` when the HAL assembled the sample [s]."""
    arm_counts: int
    pendulum_counts: int
    arm_angle_rad: float
    """θ [rad]."""
    pendulum_angle_rad: float
    """α [rad], 0 upright, π hanging."""
    arm_velocity_rad_s: float
    """θ̇ estimated by the HAL from the counts [rad/s]."""
    pendulum_velocity_rad_s: float
    """α̇ estimated by the HAL from the counts [rad/s]."""
    velocity_valid: bool
    """False for one velocity window after a gap in the samples (the estimate then spans the gap)."""
    motor_current_a: float
    """Armature current [A] as the board measures it."""
    age_s: float
    """Transport age: arrival (host clock) minus sample time (device clock), less the smallest such
    difference seen since open, so the unknown offset between the clocks cancels [s]. Grows when
    frames are held up somewhere between the board and the HAL."""
    flags: StatusFlags
    last_command_counter: int
    """Rolling counter of the last command the board applied (8 bit)."""

    @property
    def state(self) -> tuple[float, float, float, float]:
        """(θ, α, θ̇, α̇): the plant state layout of :mod:`rl_hil.plants.qube`."""
        return (self.arm_angle_rad, self.pendulum_angle_rad, self.arm_velocity_rad_s, self.pendulum_velocity_rad_s)
