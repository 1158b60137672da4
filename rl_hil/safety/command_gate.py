"""Plant-side acceptance of voltage commands (docs/ros2.md, "Plant node"). Pure: no ROS, no clock.

The plant node tells the gate of every sample it publishes (``on_sample(stamp_ns)``) and of every
command it receives (``on_command(stamp_ns, volts)``); stamps are the device time of a sample in
integer nanoseconds, and a command carries the stamp of the sample it answers. Freshness is decided
by stamps against stamps, never against a host clock.

The node first drops every command that does not prove it comes from the armed policy
(:mod:`rl_hil.safety.command_auth`: counted there, never given to the gate, so a forged command
can neither move the motor nor use up a sample's one answer).

**Arming** (``require_arm``, on by default). The gate starts disarmed: every command is rejected
(``disarmed``) and :meth:`CommandGate.should_zero` holds, so the node writes 0 V on every sample.
Only :meth:`CommandGate.arm` — the supervisor's explicit call, after it activated (or re-armed) the
policy — lets commands through. The gate disarms itself, latched until the next arm, when

- ``command_stream_gap``: no command was accepted for more than ``max_command_gap_s`` of device time
  (between the newest sample and the one the last accepted command answered; the clock starts at
  the first command accepted after arming, so the supervisor may arm before the policy's first
  command has come through discovery; none within :data:`FIRST_COMMAND_WITHIN_S` of the arming
  disarms too, so an arm nobody took up does not wait for a sender forever): a stream that stopped
  and resumes is not trusted again without the supervisor;
- ``invalid_command``: the sender asked for NaN/inf volts or more than ``voltage_limit_v`` (the
  node gives the gate only commands that proved their sender, so this is the armed policy itself
  broken, not a stranger): 0 V stays until the supervisor arms again;
- ``policy_cutoff``: the sender says it is latched on a cutoff (``on_command(..., sender_cutoff=True)``):
  a cutoff anywhere reaches the plant, and the plant stays at 0 V even if the policy's latch were
  cleared behind the supervisor's back.

A command is **accepted** only if all of these hold; otherwise it is **rejected** for the first
reason that applies (:data:`REJECT_REASONS`):

==================  ===============================================================================
reason              the command ...
==================  ===============================================================================
``malformed``       has a stamp that is not an integer >= 0 or a voltage that is not a real number
                    (the node also reports messages of the wrong shape here, ``on_malformed``)
``non_finite``      asks for NaN or ±inf volts
``over_limit``      asks for |V| > ``voltage_limit_v`` (never clamped: the policy clamps, so a
                    larger value means a misconfigured or broken sender)
``disarmed``        arrives while the gate is disarmed (see above)
``late``            answers a sample more than ``command_max_age_s`` of device time older than the
                    newest published sample (or one that old that the gate no longer tracks)
``unknown_stamp``   answers no sample the gate was told of (a future stamp, or none published yet)
``duplicate``       answers a sample that already had a command (accepted or rejected)
``out_of_order``    answers a sample older than the one the last accepted command answered (applying
                    it would put an older decision on the motor after a newer one)
==================  ===============================================================================

**A rejected command applies 0 V.** The last accepted voltage was chosen for an older state, and a
sender that now sends garbage is not to be trusted with it either; 0 V is the state every other
layer falls back to (policy cutoffs, the board's watchdog).

Missing commands: when a sample arrives and the previous newest sample got no command, that sample
counts as missing. After ``missing_commands_to_zero`` consecutive missing samples (reset by the next
accepted command) :meth:`CommandGate.should_zero` is true: the node writes 0 V itself on every
sample, which also keeps feeding the board's watchdog, until a fresh command is accepted.

Every voltage the gate returns is finite, within ±``voltage_limit_v``, and 0 unless the command was
accepted. The gate is not thread-safe; the node serializes calls.
"""

from __future__ import annotations

import math
import numbers
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import NamedTuple

from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import check_range, parameter
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

REJECT_REASONS = (
    "malformed", "non_finite", "over_limit", "disarmed", "late", "unknown_stamp", "duplicate", "out_of_order",
)  # fmt: skip
"""Why a command was rejected, in the order the checks run."""

ACCEPTED = "accepted"

FIRST_COMMAND_WITHIN_S = 5.0
"""Device time after an arm within which the first command must be accepted [s] (discovery of a
just-activated policy took up to 2 s here under load)."""
_FIRST_COMMAND_NS = round(FIRST_COMMAND_WITHIN_S * 1e9)

DISARM_REASONS = ("not_armed", "command_stream_gap", "invalid_command", "policy_cutoff")
"""Why the gate is disarmed: never armed since it was made (or reset), or what disarmed it."""

MAX_COMMAND_AGE_S = 1.0
"""Upper bound of ``command_max_age_s``: a command answering a sample older than this is never
worth applying, and the bound keeps the set of tracked samples small (1000 at 1 kHz)."""


@dataclass(frozen=True)
class CommandGateConfig:
    """The gate's rules; the plant node's parameters of the same names (docs/parameters.md)."""

    voltage_limit_v: float = parameter(
        VOLTAGE_LIMIT_V, "largest |V| a command may ask for (> 0), and the HAL clamp", unit="V", low=0.0, high=VOLTAGE_LIMIT_V
    )
    command_max_age_s: float = parameter(
        0.02,
        "a command may answer a sample at most this much device time older than the newest published sample; "
        "0 accepts only commands answering the newest",
        unit="s",
        low=0.0,
        high=MAX_COMMAND_AGE_S,
    )
    missing_commands_to_zero: int = parameter(
        1, "consecutive samples without a command after which the node writes 0 V itself", low=1, high=1000
    )
    require_arm: bool = parameter(
        True,
        "commands pass only after ~/arm (CommandGate.arm, the supervisor's call), and the gate disarms itself "
        "(see Arming); false: armed from the start and never disarmed (a plant driven by hand)",
    )
    max_command_gap_s: float = parameter(
        0.05,
        "longest device time without an accepted command before the gate disarms (the board's 50 ms watchdog)",
        unit="s",
        low=0.001,
        high=MAX_COMMAND_AGE_S,
    )

    def __post_init__(self) -> None:
        check_range(self)
        if self.voltage_limit_v <= 0.0:
            raise ConfigError(f"CommandGateConfig.voltage_limit_v must be > 0, got {self.voltage_limit_v!r}")


class GateDecision(NamedTuple):
    """What to do with one command: ``volts`` is what the node writes to the device [V]."""

    accepted: bool
    volts: float
    reason: str
    """``"accepted"`` or one of :data:`REJECT_REASONS`."""


@dataclass
class GateCounters:
    """Counts since the gate was made (or :meth:`CommandGate.reset`)."""

    samples: int = 0
    """Samples the gate was told of (in order)."""
    samples_out_of_order: int = 0
    """``on_sample`` calls whose stamp was not newer than the newest (ignored)."""
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    missing: int = 0
    """Samples that had no command by the time the next sample arrived."""
    consecutive_missing: int = 0
    """Missing samples since the last accepted command."""
    arms: int = 0
    """Successful :meth:`CommandGate.arm` calls."""
    disarms: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DISARM_REASONS[1:], 0))
    """Times the gate disarmed itself, per reason."""

    @property
    def late(self) -> int:
        return self.rejected["late"]

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, int]:
        """Flat counters (``rejected_<reason>`` per reason), e.g. for diagnostics key/values."""
        flat = {
            "samples": self.samples,
            "samples_out_of_order": self.samples_out_of_order,
            "accepted": self.accepted,
            "rejected": self.rejected_total,
            "late": self.late,
            "missing": self.missing,
            "consecutive_missing": self.consecutive_missing,
        }
        flat.update({f"rejected_{reason}": count for reason, count in self.rejected.items()})
        flat["arms"] = self.arms
        flat.update({f"disarmed_{reason}": count for reason, count in self.disarms.items()})
        return flat


class CommandGate:
    """Decides which voltage commands reach the motor. See the module docstring for the rules."""

    def __init__(self, config: CommandGateConfig | None = None):
        self.config = config if config is not None else CommandGateConfig()
        if not isinstance(self.config, CommandGateConfig):
            raise ConfigError("CommandGate config must be a CommandGateConfig")
        self._max_age_ns = round(self.config.command_max_age_s * 1e9)
        self._max_gap_ns = round(self.config.max_command_gap_s * 1e9)
        self.reset()

    def reset(self) -> None:
        """Forget samples and counters (a new session: the node re-activates)."""
        self.counters = GateCounters()
        self._answered: OrderedDict[int, bool] = OrderedDict()
        """Tracked samples (stamp ns → has had a command), oldest first, within the age window."""
        self._newest_ns: int | None = None
        self._last_accepted_ns: int | None = None
        self._disarmed: str | None = "not_armed" if self.config.require_arm else None
        self._trusted_since_ns: int | None = None
        """The newest stamp an accepted command answered since arming (the gap clock), or None."""
        self._sender_cutoff = False
        """The newest command from the sender said it is latched on a cutoff."""
        self._armed_at_ns: int | None = None
        """The newest sample stamp when the gate was last armed."""

    @property
    def newest_stamp_ns(self) -> int | None:
        return self._newest_ns

    @property
    def disarmed(self) -> str | None:
        """Why commands do not pass (:data:`DISARM_REASONS`), or None when armed."""
        return self._disarmed

    def arm(self) -> tuple[bool, str]:
        """The supervisor lets the sender's commands through (each still under the freshness rules);
        (ok, message). Refused while the sender says it is latched (re-arm the policy first)."""
        if self._sender_cutoff:
            return False, "refused: the policy says it is latched on a cutoff; re-arm the policy first"
        was = self._disarmed
        self._disarmed = None
        self._trusted_since_ns = None
        self._armed_at_ns = self._newest_ns
        self.counters.arms += 1
        self.counters.consecutive_missing = 0
        return True, "armed" if was is None else f"armed (was disarmed: {was})"

    def _disarm(self, reason: str) -> None:
        """Disarm (latched until :meth:`arm`) where arming is in force; without ``require_arm``
        the gate never disarms, and its other rules are all there is."""
        if self._disarmed is None and self.config.require_arm:
            self._disarmed = reason
            self.counters.disarms[reason] += 1

    def on_sample(self, stamp_ns: int) -> bool:
        """A sample stamped ``stamp_ns`` was published. Returns False (and ignores it) if the stamp
        is not newer than the newest one: the HAL's stamps increase strictly, so that is a bug."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, numbers.Integral) or stamp_ns < 0:
            raise ValueError(f"a sample stamp must be an integer number of nanoseconds >= 0, got {stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        c = self.counters
        if self._newest_ns is not None and stamp_ns <= self._newest_ns:
            c.samples_out_of_order += 1
            return False
        if self._newest_ns is not None and not self._answered.get(self._newest_ns, True):
            c.missing += 1
            c.consecutive_missing += 1
        c.samples += 1
        self._newest_ns = stamp_ns
        since = self._trusted_since_ns
        if self._disarmed is None and since is not None and stamp_ns - since > self._max_gap_ns:
            self._disarm("command_stream_gap")
        armed_at = self._armed_at_ns
        if self._disarmed is None and since is None and armed_at is not None and stamp_ns - armed_at > _FIRST_COMMAND_NS:
            self._disarm("command_stream_gap")
        self._answered[stamp_ns] = False
        oldest_allowed = stamp_ns - self._max_age_ns
        while self._answered:
            first = next(iter(self._answered))
            if first >= oldest_allowed:
                break
            del self._answered[first]
        return True

    def on_command(self, stamp_ns: object, volts: object, sender_cutoff: bool = False) -> GateDecision:
        """A command answering the sample stamped ``stamp_ns`` [ns] asks for ``volts`` [V];
        ``sender_cutoff``: its (authentic) sender says it is latched on a cutoff — the gate disarms
        until the next :meth:`arm`, which it refuses while the newest command says so."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, numbers.Integral) or stamp_ns < 0:
            return self._reject("malformed")
        if isinstance(volts, bool) or not isinstance(volts, numbers.Real):
            return self._reject("malformed")
        stamp_ns = int(stamp_ns)
        v = float(volts)
        # A command naming a tracked sample uses up that sample's one answer, whatever its fate,
        # so a second command for it is a duplicate even when the first was rejected.
        tracked = stamp_ns in self._answered
        duplicate = tracked and self._answered[stamp_ns]
        if tracked:
            self._answered[stamp_ns] = True
        if not math.isfinite(v):
            self._disarm("invalid_command")
            return self._reject("non_finite")
        if abs(v) > self.config.voltage_limit_v:
            self._disarm("invalid_command")
            return self._reject("over_limit")
        self._sender_cutoff = bool(sender_cutoff)
        if sender_cutoff:
            self._disarm("policy_cutoff")
        if self._disarmed is not None:
            return self._reject("disarmed")
        newest = self._newest_ns
        if newest is not None and stamp_ns <= newest and newest - stamp_ns > self._max_age_ns:
            return self._reject("late")
        if not tracked:
            # Within the window (or newer than the newest) yet never published: not ours.
            return self._reject("unknown_stamp")
        if duplicate:
            return self._reject("duplicate")
        if self._last_accepted_ns is not None and stamp_ns < self._last_accepted_ns:
            return self._reject("out_of_order")
        self._last_accepted_ns = stamp_ns
        self._trusted_since_ns = stamp_ns if self._trusted_since_ns is None else max(self._trusted_since_ns, stamp_ns)
        self.counters.accepted += 1
        self.counters.consecutive_missing = 0
        return GateDecision(True, v, ACCEPTED)

    def on_malformed(self) -> GateDecision:
        """A command message the node could not read (wrong shape, wrong joint): rejected, 0 V."""
        return self._reject("malformed")

    def should_zero(self) -> bool:
        """Whether the node must write 0 V itself now: disarmed, or too many consecutive missing commands."""
        return self._disarmed is not None or self.counters.consecutive_missing >= self.config.missing_commands_to_zero

    def _reject(self, reason: str) -> GateDecision:
        self.counters.rejected[reason] += 1
        return GateDecision(False, 0.0, reason)
