"""Which voltage commands reach the plant's gate, and the count of those that do not.

The plant node decodes each ``voltage_command`` (``(stamp_ns, volts, tag)``, or None for a message
it cannot read) and hands it to :meth:`CommandIntake.take`, on its command thread:

1. the plant is not active, or the command answers the joint state sent just before enable (the
   node's first sample, published with the amplifier off): ignored (``ignored_inactive``);
2. with a command key, a command that does not prove it comes from the armed policy
   (:class:`rl_hil.safety.command_auth.CommandVerifier`: no tag, a bad tag, a replayed sequence) is
   ignored (``unauthenticated``): it neither moves the motor nor uses up the answer of the sample it
   names. Without a key the tag's cutoff flag is still read (it can only take the motor to 0 V);
3. the rest go to the loop (``PlantLoop.command`` or ``command_malformed``), whose gate decides.
"""

from __future__ import annotations

from typing import Protocol

from rl_hil.safety.command_auth import FLAG_CUTOFF, CommandVerifier, parse_tag

Command = tuple[int, float, str]
"""(stamp [ns] of the sample it answers, volts [V], tag: the sender's proof, ``frame_id``)."""


class CommandSink(Protocol):
    """What :meth:`CommandIntake.take` hands a command to (``rl_hil.loop.plant_loop.PlantLoop``)."""

    def command(self, stamp_ns: int, volts: float, sender_cutoff: bool = False) -> None: ...

    def command_malformed(self) -> None: ...


class CommandIntake:
    """The filter in front of the gate (the module docstring); its counters cover one configure."""

    def __init__(self) -> None:
        self.verifier: CommandVerifier | None = None
        """Checks each command's proof of sender (None: no key, unsigned commands taken)."""
        self.active = False
        """Commands are taken only while the plant is active (the device loop runs)."""
        self.pre_enable_stamp_ns = -1
        """Stamp [ns] of the joint state published just before enable: an answer to it is ignored."""
        self.received = 0
        """Command messages taken from the subscription, whatever became of them."""
        self.ignored_inactive = 0
        """Commands that arrived while the plant was not active (dropped before the gate)."""
        self.unauthenticated = 0
        """Commands whose proof of sender failed (since the last configure); never reach the gate."""

    def configure(self, key: bytes | None) -> None:
        """A device just opened with the command key ``key`` (None: take unsigned commands). The
        verifier is kept when the key is the same (a cleanup and configure within one run): its
        record of the sequence numbers taken is what refuses a command captured before."""
        previous = self.verifier
        if key is None:
            self.verifier = None
        elif previous is None or previous.key != key:
            self.verifier = CommandVerifier(key)
        self.unauthenticated = 0
        self.pre_enable_stamp_ns = -1  # a device just opened: its stamps start again

    def take(self, command: Command | None, loop: CommandSink | None) -> None:
        """One decoded command (None: malformed) through the filter to ``loop`` (None: no loop)."""
        self.received += 1
        stamp_ns, volts, tag = command if command is not None else (-1, float("nan"), "")
        if not self.active or (command is not None and stamp_ns == self.pre_enable_stamp_ns):
            self.ignored_inactive += 1
            return
        flags = 0
        verifier = self.verifier
        if verifier is not None:
            outcome, flags = verifier.verify(stamp_ns, volts, tag) if command is not None else ("no_tag", 0)
            if outcome != "authentic":
                self.unauthenticated += 1
                return
        elif command is not None:
            parsed = parse_tag(tag)  # unsigned mode: a cutoff flag can only take the motor to 0 V
            flags = parsed.flags if parsed is not None else 0
        if loop is None:
            return
        if command is not None:
            loop.command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
        else:
            loop.command_malformed()
